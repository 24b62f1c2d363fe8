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

/// When the input computed from a measurement reaches the plant.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Latency {
    /// Synchronous: the plant waits for the controller (the paper's protocol).
    None,
    /// A fixed latency, s.
    Fixed(f64),
    /// The solve's own wall time.
    Measured,
}

impl Latency {
    /// Parses `none`, `measured` or a latency in milliseconds (`20`, `5.5`); `run_s` is the run's
    /// length, which a latency may not exceed. Errors name `field` and the value.
    pub fn parse(text: &str, field: &str, run_s: f64) -> Result<Self, crate::Error> {
        match text.trim() {
            "none" => Ok(Latency::None),
            "measured" => Ok(Latency::Measured),
            t => {
                let ms: f64 = t.parse().map_err(|_| {
                    crate::Error::setting(field, text, "none, measured, or a latency in ms (e.g. 20)")
                })?;
                let l = Latency::Fixed(ms * 1e-3);
                l.validate(field, run_s)?;
                Ok(l)
            }
        }
    }

    /// Checks a fixed latency: finite, `>= 0` and shorter than the run (`run_s`).
    pub fn validate(&self, field: &str, run_s: f64) -> Result<(), crate::Error> {
        if let Latency::Fixed(l) = *self {
            if !(l.is_finite() && l >= 0.0) {
                return Err(crate::Error::setting(field, l * 1e3, "a finite latency >= 0 ms"));
            }
            if l >= run_s {
                return Err(crate::Error::setting(
                    field,
                    l * 1e3,
                    format!(
                        "shorter than the run ({:.0} ms): no input would ever reach the plant",
                        run_s * 1e3
                    ),
                ));
            }
        }
        Ok(())
    }

    /// `none`, `measured` or `20 ms`.
    pub fn name(&self) -> String {
        match self {
            Latency::None => "none".into(),
            Latency::Measured => "measured".into(),
            Latency::Fixed(l) => format!("{} ms", l * 1e3),
        }
    }

    /// Whether runs are reproducible (every mode but `measured`).
    pub fn reproducible(&self) -> bool {
        !matches!(self, Latency::Measured)
    }
}

/// The real-time settings of a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RealTime {
    /// When the input reaches the plant.
    pub latency: Latency,
    /// Solve from the state predicted at the time the input will be applied.
    pub delay_compensation: bool,
}

impl Default for RealTime {
    fn default() -> Self {
        RealTime { latency: Latency::None, delay_compensation: false }
    }
}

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
