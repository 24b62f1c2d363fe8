//! Real time, the controller's side: when its command reaches the plant ([`Latency`]), and
//! whether it solves from the state predicted for that time ([`RealTime::delay_compensation`]).
//! The protocol is described in [`crate::simulation::real_time`].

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
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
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
