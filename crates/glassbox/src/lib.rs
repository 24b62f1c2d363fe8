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
//! * [`adaptation`]: the Governor and the Governor in the loop; [`estimation`]: state estimators;
//! * [`driver`]: the controller of a car, everything between a measurement and a command (the
//!   estimator, the Governor's inputs, delay compensation, the NMPC, fallbacks), for every
//!   control law;
//! * [`simulation`]: the closed loop (plant, measurements, faults, metrics, the record) and
//!   recorded trajectories;
//! * [`experiments`]: scenarios, the Phase II study, benchmark routines;
//! * [`audit`]: which specialist made which entry of the Jacobian the solver used;
//! * [`util`]: random numbers, SIMD dispatch, statistics, a dot product.
//!
//! The library never prints.
//!
//! # Driving a car with the adaptive ensemble NMPC
//!
//! ```no_run
//! use glassbox::prelude::*;
//!
//! # fn main() -> glassbox::Result<()> {
//! let car = CarParams::orca();
//! let track = Track::builtin();
//! // the 8 hybrid MLP specialists, blended on one graph; the weights are the OCP's parameters
//! let set = load_tier(&car, Tier::Hybrid, "models/orca/hybrid".as_ref())?;
//! let ocp = Ocp::ensemble(car.clone(), &set.refs(), OcpSettings::default())?;
//! let solver = Sqp::new(&ocp, SqpSettings::rti(), RiccatiQp::default())?;
//! let governor = Adaptation::for_ocp(&ocp, &car)?;
//! let controller = Controller::new(ocp, solver, MpcSettings { v_ref: 1.0 });
//! let mpc = AdaptiveMpc::new(controller, governor)?;
//! // the controller of the car: estimator, Governor, delay compensation, NMPC, fallback
//! let mut driver = Driver::new(Law::Adaptive(Box::new(mpc)), DriverSettings::default())?;
//! let mut x = start_state(&track, 1.0);
//! for k in 0..500 {
//!     let u = driver.step(k as f64 * 0.02, &track, &x).command.u; // the critical path
//!     driver.prepare(); // while the car moves
//!     x = Integrator::Rkf45.step(|s| vehicle::derivative(&car, &Regime::WET, s, &u), &x, 0.02);
//! }
//! # Ok(())
//! # }
//! ```
//!
//! `examples/adaptive_lap.rs` drives a whole wet lap this way and prints what the Governor
//! learned; [`experiments::scenario::ExperimentSpec`] runs the same experiments as
//! `glassbox simulate`.

#![warn(missing_docs)]

pub mod adaptation;
pub mod audit;
pub mod control;
pub mod driver;
pub mod error;
pub mod estimation;
pub mod experiments;
#[cfg(feature = "fuzzing")]
pub mod fuzzing;
pub mod simulation;
pub mod specialist;
pub mod track;
pub mod training;
pub mod util;
pub mod vehicle;

pub use error::{Error, Result};

/// What a library user needs to drive a car: the model, the track, the specialists, the OCP and
/// its solvers, the controller, the Governor and the adaptive MPC, the simulator.
pub mod prelude {
    pub use crate::adaptation::governor::GovernorSettings;
    pub use crate::adaptation::{output_scales, Adaptation, AdaptiveMpc, AdaptiveStep, GovernorStatus};
    pub use crate::control::controller::{Controller, MpcSettings, StepReport};
    pub use crate::control::factory::SolverSpec;
    pub use crate::control::mpcc::{Mpcc, MpccSettings, Objective};
    pub use crate::control::ocp::{Ocp, OcpSettings};
    pub use crate::control::qp::clarabel::ClarabelQp;
    pub use crate::control::qp::riccati::RiccatiQp;
    pub use crate::control::solver::{NmpcSolver, Params, SolveInfo, SolveStatus};
    pub use crate::control::sqp::{Sqp, SqpSettings};
    pub use crate::driver::{Driver, DriverReport, DriverSettings, Law};
    pub use crate::experiments::scenario::{ControllerKind, ExperimentSpec, Scenario};
    pub use crate::simulation::{run, start_state, Run, SimConfig, Summary};
    pub use crate::specialist::tier::{load_tier, SpecialistSet, Tier};
    pub use crate::specialist::{OperatingBox, Specialist};
    pub use crate::track::Track;
    pub use crate::vehicle::{self, CarParams, Integrator, Regime, NU, NX};
    pub use crate::{Error, Result};
}
