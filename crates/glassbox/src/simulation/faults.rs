//! Faults injected into a closed-loop run (`simulate --faults`): NaN/inf measurement bursts,
//! dropped measurements, reported solver failures, noise spikes, an actuator delay and a
//! specialist that returns NaN; each drawn from a seeded generator so that the run stays
//! deterministic.

use serde::Serialize;

/// Faults injected into a closed-loop run (`simulate --faults`), each drawn from its own seeded
/// generator so that the run stays deterministic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Faults {
    /// Every `nan_period_s` seconds, `nan_burst` samples whose measurement is NaN (odd bursts)
    /// or +inf (even bursts); 0: none.
    pub nan_burst: usize,
    /// Period of the NaN bursts, s.
    pub nan_period_s: f64,
    /// Probability that a sample's measurement is dropped: the previous one is seen again (stale).
    pub drop_rate: f64,
    /// Probability that a solve is reported failed (the controller must fall back).
    pub solver_failure_rate: f64,
    /// Probability of a measurement noise spike, and its standard deviation in each state's units.
    pub spike_rate: f64,
    /// Standard deviation of a noise spike, in each state's units.
    pub spike_sigma: f64,
    /// The input computed at sample k is applied at sample k + 1 (one-sample actuator delay).
    pub actuator_delay: bool,
    /// A specialist that returns NaN where `vx` exceeds a threshold: `(index, vx)` (applied when
    /// the specialists are built; see `specialist::FaultySpecialist`).
    pub specialist_nan: Option<(usize, f64)>,
    /// Seed of the fault draws.
    pub seed: u64,
}

impl Faults {
    /// Parses `nan=3@2.0,drop=0.05,fail=0.02,spike=0.01:0.5,delay,specialist-nan=3@1.08,seed=1`
    /// (any subset, comma separated, each fault once; `none` or empty: no fault). Every value is
    /// range checked.
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        let mut f = Faults { seed: 1, nan_period_s: 2.0, ..Faults::default() };
        let rate = |k: &str, v: &str| -> Result<f64, crate::Error> {
            let r: f64 =
                v.parse().map_err(|_| crate::Error::setting("faults", format!("{k}={v}"), "a number"))?;
            if !(0.0..=1.0).contains(&r) {
                return Err(crate::Error::setting("faults", format!("{k}={v}"), "a rate in [0, 1]"));
            }
            Ok(r)
        };
        if text.trim() == "none" {
            return Ok(f);
        }
        for (k, v) in crate::util::list::key_values(text, "faults")? {
            let v = v.unwrap_or("");
            match k {
                "nan" => {
                    let (n, p) = v.split_once('@').unwrap_or((v, "2.0"));
                    f.nan_burst = n
                        .parse()
                        .map_err(|_| crate::Error::setting("faults", format!("nan={v}"), "N@PERIOD_S"))?;
                    f.nan_period_s = p
                        .parse()
                        .map_err(|_| crate::Error::setting("faults", format!("nan={v}"), "N@PERIOD_S"))?;
                    if f.nan_burst > 1000 || !(f.nan_period_s.is_finite() && f.nan_period_s >= 0.1) {
                        return Err(crate::Error::setting(
                            "faults",
                            format!("nan={v}"),
                            "N in 0..=1000, PERIOD_S >= 0.1",
                        ));
                    }
                }
                "drop" => f.drop_rate = rate(k, v)?,
                "fail" => f.solver_failure_rate = rate(k, v)?,
                "spike" => {
                    let (r, sg) = v.split_once(':').unwrap_or((v, "0.5"));
                    f.spike_rate = rate(k, r)?;
                    f.spike_sigma = sg
                        .parse()
                        .map_err(|_| crate::Error::setting("faults", format!("spike={v}"), "RATE:SIGMA"))?;
                    if !(f.spike_sigma.is_finite() && (0.0..=100.0).contains(&f.spike_sigma)) {
                        return Err(crate::Error::setting(
                            "faults",
                            format!("spike={v}"),
                            "SIGMA in [0, 100]",
                        ));
                    }
                }
                "delay" => f.actuator_delay = true,
                "specialist-nan" => {
                    let (i, vx) = v.split_once('@').ok_or(crate::Error::setting(
                        "faults",
                        format!("specialist-nan={v}"),
                        "INDEX@VX",
                    ))?;
                    let i: usize = i.parse().map_err(|_| {
                        crate::Error::setting("faults", format!("specialist-nan={v}"), "an integer INDEX")
                    })?;
                    let vx: f64 = vx.parse().map_err(|_| {
                        crate::Error::setting("faults", format!("specialist-nan={v}"), "a number VX")
                    })?;
                    if !vx.is_finite() {
                        return Err(crate::Error::setting(
                            "faults",
                            format!("specialist-nan={v}"),
                            "a finite VX",
                        ));
                    }
                    f.specialist_nan = Some((i, vx));
                }
                "seed" => {
                    f.seed = v
                        .parse()
                        .map_err(|_| crate::Error::setting("faults", format!("seed={v}"), "an integer"))?
                }
                other => {
                    return Err(crate::Error::unknown(
                        "fault",
                        other,
                        "nan=N@S, drop=P, fail=P, spike=P:SIGMA, delay, specialist-nan=I@VX, seed=N",
                    ))
                }
            }
        }
        Ok(f)
    }

    /// Whether any fault is on.
    pub fn any(&self) -> bool {
        self.nan_burst > 0
            || self.drop_rate > 0.0
            || self.solver_failure_rate > 0.0
            || self.spike_rate > 0.0
            || self.actuator_delay
            || self.specialist_nan.is_some()
    }
}

/// How many faults a run saw.
#[derive(Clone, Copy, Debug, Default, Serialize, serde::Deserialize)]
pub struct FaultCounts {
    /// Samples whose measurement was NaN or infinite.
    pub nan_measurements: usize,
    /// Samples whose measurement was dropped (the previous one seen again).
    pub dropped_measurements: usize,
    /// Solves reported failed by injection.
    pub injected_solver_failures: usize,
    /// Samples with a noise spike.
    pub noise_spikes: usize,
    /// Samples whose input was the previous sample's (actuator delay).
    pub delayed_inputs: usize,
    /// Solves that ended non-finite (e.g. a specialist's NaN).
    pub non_finite_solves: usize,
    /// Specialists taken out of the blend because they returned NaN (at a measured state or on
    /// the plan of a failed solve).
    pub quarantined_specialists: usize,
}
