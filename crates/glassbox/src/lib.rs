//! glassbox: a white-box adaptive nonlinear MPC for race cars.
//!
//! A library of regime-specific specialist models is blended on the simplex with weights estimated
//! online by a small QP (the Governor); the blended dynamics drive an NMPC. The blended model stays
//! an explicit symbolic graph ([`sx`]), so every derivative the solver uses can be traced to the
//! specialists that make it up.
//!
//! The layers, bottom up (dependencies flow one way, from experiments down to the model):
//! * [`vehicle`]: the dynamic single-track model (generic over [`sx::Scalar`]), parameter sets,
//!   regimes and integrators; [`track`]: race tracks, projection and the NMPC reference;
//! * [`specialist`]: the specialist models (trait, ODE and MLP specialists, the operating box, the
//!   store and its provenance, tiers); [`training`]: data, trainer, library selection, diagnostics;
//! * [`control`]: the OCP on the graph, its QPs, the solver interface and backends (SQP, RTI,
//!   IPOPT), the solver factory and the controller;
//! * [`adaptation`]: the Governor and the Governor in the loop;
//! * [`simulation`]: the closed loop (plant, measurements, faults, metrics, the record) and
//!   recorded trajectories;
//! * [`experiments`]: scenarios, the Phase II study, benchmark routines;
//! * [`audit`]: which specialist made which entry of the Jacobian the solver used;
//! * [`util`]: random numbers, SIMD dispatch, statistics, a dot product.
//!
//! The library never prints.

pub mod adaptation;
pub mod audit;
pub mod control;
pub mod error;
pub mod experiments;
#[doc(hidden)]
pub mod fuzzing;
pub mod simulation;
pub mod specialist;
pub mod track;
pub mod training;
pub mod util;
pub mod vehicle;

pub use error::{Error, Result};
