//! Control: the NMPC's optimal control problem, its QPs and solvers, and the controller.
//!
//! * [`ocp`]: the OCP built once on the graph (physics or ensemble model), its stage tapes;
//! * [`qp`]: OCP-QPs in stage form and their solvers (Riccati interior point, Clarabel);
//! * [`solver`]: the [`NmpcSolver`](solver::NmpcSolver) trait, one status set and time split for
//!   every backend;
//! * [`sqp`]: the native SQP (converged) and RTI; `ipopt` (feature `ipopt`): IPOPT by FFI;
//! * [`mpcc`]: racing, a contouring OCP with progress, track and friction limits, on the same tapes
//!   and QP backends;
//! * [`factory`]: the solver chosen by name, built above both backends;
//! * [`controller`]: reference, warm start and fallback around a solver.

pub mod controller;
pub mod factory;
#[cfg(feature = "ipopt")]
pub mod ipopt;
pub mod mpcc;
pub mod ocp;
pub mod qp;
pub mod solver;
pub mod sqp;
