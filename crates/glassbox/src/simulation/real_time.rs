//! Real time: a plant that does not wait for the controller.
//!
//! The paper's protocol is synchronous: the plant stops while the controller computes
//! ([`Latency::None`], the default). With a latency `L` the input computed from the measurement
//! at `t_k` reaches the plant at `t_k + L`; the previous input is held until then, so over the
//! sample `[t_k, t_k + Ts)` the plant sees the old input for `min(L, Ts)` and the new one after.
//! A controller that is still busy at a sample does not start a new solve: it starts at the first
//! sample after its input went out (`L > Ts` means it cannot run every sample). The Governor is
//! cheap (microseconds) and runs at every sample regardless, on the input actually applied over
//! the sample (the time average of the two, exact for the duty cycle, which enters the dynamics
//! linearly, and to `O(dδ^2)` for the steering angle, which moves at most `Ts` times its rate limit
//! per sample).
//!
//! * [`Latency::Fixed`]: a deterministic latency (a measured worst case, say): reproducible.
//! * [`Latency::Measured`]: the solve's own wall time on this machine: what this computer would
//!   do in the car, not reproducible from run to run.
//!
//! **Delay compensation** predicts the state at `t_k + L` from the measurement with the
//! controller's own model and the input that will be in force until then, and solves from the
//! prediction ([`crate::control::controller::Controller::predict`]), as racing stacks do. Under
//! `measured` the prediction horizon is the previous solve's latency (the current one is not
//! known before the solve).
//!
//! A **deadline** bounds each solve's wall time (the SQP returns its current iterate with status
//! `deadline`): under a latency it defaults to the sample time.

use serde::Serialize;

pub use crate::driver::real_time::{Latency, RealTime};

/// What a run's real-time behaviour was (the summary's `real_time`).
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize)]
pub struct RealTimeSummary {
    /// `none`, `measured` or `20 ms`.
    pub latency: String,
    /// Whether the controller solved from the predicted state.
    pub delay_compensation: bool,
    /// The solver's deadline, ms (`null`: none).
    pub deadline_ms: Option<f64>,
    /// Samples at which the controller started a solve.
    pub solves: usize,
    /// Samples at which it was still busy with an earlier one.
    pub busy_samples: usize,
    /// The largest latency, ms (the solve's wall time under `measured`).
    pub max_latency_ms: f64,
    /// The mean latency, ms.
    pub mean_latency_ms: f64,
    /// Solves cut by the deadline.
    pub deadline_hits: usize,
    /// Whether the same command gives the same run (not under `measured`, nor when a deadline
    /// cut a solve: both depend on this machine's speed).
    pub reproducible: bool,
}
