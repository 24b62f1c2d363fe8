//! Simulation: the synchronous closed loop and what it records.
//!
//! * [`plant`]: the ground-truth car, its regime shift and its measurement;
//! * [`conditions`]: what the plant becomes at the shift (a step, a ramp, a patch; the tyre);
//! * [`faults`]: faults injected into a run;
//! * [`closed_loop`]: the loop itself, the plant's side, with a [`crate::driver::Driver`] at the
//!   wheel;
//! * [`real_time`]: a plant that does not wait (latency, delay compensation);
//! * [`metrics`]: the summary of a run (RMSE before and after the shift, off-track steps, ...);
//! * [`record`]: the per-sample record, its CSV writer and reader;
//! * [`reference`](mod@reference): recorded trajectories (BayesRace) and their re-simulation;
//! * [`replay`]: the OCP instances of a recorded run, for timing and comparing solvers.

pub mod closed_loop;
pub mod conditions;
pub mod faults;
pub mod metrics;
pub mod plant;
pub mod real_time;
pub mod record;
pub mod reference;
pub mod replay;

pub use closed_loop::{run, Run, Step};
pub use conditions::{Change, Condition, TyreShape};
pub use faults::{FaultCounts, Faults};
pub use metrics::{
    adaptation_time, lap_times, prediction_error, Breakdown, Percentiles, RaceSummary, Rmse, Summary,
    Verdict, Window, ADAPT_FLOOR,
};
pub use plant::{start_state, Measurement, MeasurementNoise, Plant, PlantStep, Shift, SimConfig};
pub use real_time::{Latency, RealTime, RealTimeSummary};
pub use record::{csv_header, csv_row, to_csv, Sample};
