//! glassbox: a white-box adaptive nonlinear MPC for race cars.
//!
//! A library of regime-specific specialist models is blended on the simplex with weights estimated
//! online by a small QP (the Governor); the blended dynamics drive an NMPC. The blended model stays
//! an explicit symbolic graph ([`sx`]), so every derivative the solver uses can be traced to the
//! specialists that make it up.
//!
//! Modules:
//! * [`vehicle`]: the dynamic single-track model (generic over [`sx::Scalar`]), parameter sets,
//!   regimes and integrators;
//! * [`track`]: race tracks, their smooth arc-length parametrisation, projection and the NMPC
//!   reference;
//! * [`ocp`]: the NMPC's optimal control problem, built once on the graph;
//! * [`qp`]: OCP-QPs in stage form and their solvers ([`qp::clarabel`]);
//! * [`sqp`]: the native SQP (Gauss-Newton) and RTI; `ipopt` (feature `ipopt`): IPOPT by FFI;
//! * [`mpc`]: the controller (reference, warm start, fallback) and the [`mpc::NmpcSolver`] trait;
//! * [`sim`]: synchronous closed-loop simulation;
//! * [`governor`]: the Governor, blend weights on the simplex from recent transitions;
//! * [`adaptation`]: the Governor in the loop, its weights injected into the ensemble OCP;
//! * [`scenario`]: the adaptive closed loop as an experiment (scenario, tier, controller);
//! * [`audit`]: which specialist made which entry of the Jacobian the solver used;
//! * [`study`]: Phase II, the closed-loop plasticity study: plan, runs, statistics, the table;
//! * [`reference`](mod@reference): recorded closed-loop trajectories and their re-simulation;
//! * [`specialist`]: specialist models (the MLP, generic over the scalar);
//! * [`rng`]: a small deterministic random number generator;
//! * [`bench`](mod@bench): benchmark routines (the CLI prints their results);
//! * [`svg`]: minimal SVG figures (the library writes strings; the CLI writes files).
//!
//! The library never prints.

pub mod adaptation;
pub mod audit;
pub mod bench;
pub mod error;
#[doc(hidden)]
pub mod fuzzing;
pub mod governor;
#[cfg(feature = "ipopt")]
pub mod ipopt;
pub mod mpc;
pub mod ocp;
pub mod qp;
pub mod reference;
pub mod rng;
pub mod scenario;
pub mod sim;
mod simd;
pub mod specialist;
pub mod sqp;
pub mod study;
pub mod svg;
pub mod track;
pub mod vehicle;

pub use error::{Error, Result};
