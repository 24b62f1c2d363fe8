//! Simulation: the synchronous closed loop (plant, measurements, faults, metrics, the record) and
//! recorded reference trajectories.

mod closed_loop;
pub mod reference;

pub use closed_loop::*;
