//! Synchronous closed-loop simulation: the plant waits for the controller.
//!
//! The plant is the ground-truth single-track model at the plant's regime, integrated with RKF45
//! (or RK4 with sub-steps) over each sample with the input held. The regime may switch once
//! ([`Shift`]); measurements may carry Gaussian noise ([`MeasurementNoise`]).
//!
//! Every sample: measure, let the model source see the measured transition (the Governor updates
//! the blend weights, [`ModelSource::Ensemble`]), solve, apply, integrate. The metrics are taken
//! on the true state: the RMSE of `vx - v_ref`, of `vy` and of the cross-track position error
//! before and after the shift, the steps off the track, the share of samples outside the
//! specialists' training box, and the model's one-step prediction error.

use crate::adaptation::{AdaptiveMpc, GovernorStatus};
use crate::control::controller::{Controller, StepReport};
use crate::control::solver::NmpcSolver;
use crate::specialist::data::OperatingBox;
use crate::specialist::NoiseTarget;
use crate::track::Track;
use crate::util::rng::Rng;
use crate::vehicle::{self, CarParams, Integrator, Regime, NU, NV, NX};
use serde::Serialize;

/// One logged sample (true state; the measurement may differ when it is noisy).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Sample {
    #[serde(deserialize_with = "f64_or_nan")]
    pub t: f64,
    pub x: [f64; NX],
    pub u: [f64; NU],
    pub reference: [f64; 2],
    /// Cross-track error of the true position, m (positive to the left).
    #[serde(deserialize_with = "f64_or_nan")]
    pub cross_track: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub solve_ms: f64,
    pub iterations: usize,
    pub status: crate::control::solver::SolveStatus,
    pub fallback: bool,
    pub governor: GovernorStatus,
    /// One-step prediction error of the controller's model, normalised (see [`prediction_error`]);
    /// NaN at the first sample.
    #[serde(deserialize_with = "f64_or_nan")]
    pub prediction_error: f64,
    /// The plant runs at the regime after the shift.
    pub shifted: bool,
    /// `z = (vx, vy, omega, D, delta)` is inside the specialists' training box.
    pub in_box: bool,
    /// Stage 0's `(x_0, u_0)` at the solver's last linearisation: where the `A_0`, `B_0` it used
    /// were evaluated (NaN for solvers without one); with the weights, what `glassbox audit --run`
    /// re-evaluates.
    #[serde(deserialize_with = "array_or_nan")]
    pub lin_x: [f64; NX],
    #[serde(deserialize_with = "array_or_nan")]
    pub lin_u: [f64; NU],
}

/// RMSE of `vx - v_ref`, `vy` and the cross-track position error over a window.
#[derive(Clone, Copy, Debug, Default, Serialize, serde::Deserialize)]
pub struct Rmse {
    /// Of `vx - v_ref`, m/s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub vx: f64,
    /// Of `vy`, m/s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub vy: f64,
    /// Of the cross-track error, m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub position: f64,
}

/// The metrics of one window (before or after the shift).
#[derive(Clone, Copy, Debug, Default, Serialize, serde::Deserialize)]
pub struct Window {
    /// Start and end time, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub from_s: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub to_s: f64,
    pub samples: usize,
    pub rmse: Rmse,
}

/// How a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The car stayed on the track for the whole run.
    Completed,
    /// The car left the track (|cross-track| beyond the half-width) at least once.
    LeftTrack,
    /// The state became non-finite: the run was stopped there.
    Diverged,
}

/// Summary statistics of a run.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Summary {
    pub verdict: Verdict,
    pub steps: usize,
    /// Arc length driven along the centre line, m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub progress_m: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub laps: f64,
    /// Solves whose status is not `solved`.
    pub failures: usize,
    /// Samples whose input came from the last good plan.
    pub fallbacks: usize,
    /// Over the whole run.
    pub rmse: Rmse,
    /// From `settle_s` to the shift, and from the shift to the end.
    pub pre_shift: Window,
    pub post_shift: Window,
    /// Time of the shift, s (`null` without one).
    pub shift_at_s: Option<f64>,
    /// Samples with |cross-track| beyond the track's half-width (0 when the width is unknown).
    pub off_track_steps: usize,
    #[serde(deserialize_with = "f64_or_nan")]
    pub max_abs_cross_track_m: f64,
    /// Share of samples whose `z` lies outside the specialists' training box.
    #[serde(deserialize_with = "f64_or_nan")]
    pub out_of_box_fraction: f64,
    /// Seconds after the shift from which the model's one-step prediction error (RMS over the
    /// Governor's window) stays within twice its pre-shift level (at least [`ADAPT_FLOOR`]);
    /// `null` if it never does.
    pub adaptation_time_s: Option<f64>,
    /// Mean normalised one-step prediction error before and after the shift.
    #[serde(deserialize_with = "f64_or_nan")]
    pub prediction_error_pre: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub prediction_error_post: f64,
    /// Blend weights at the last sample before the shift and at the end (ensemble only).
    pub weights_pre_shift: Option<Vec<f64>>,
    pub weights_final: Option<Vec<f64>>,
    /// Governor transitions rejected (non-finite measurements).
    pub governor_rejected: usize,
    /// The faults injected (all 0 without `--faults`; records written before it existed read as 0).
    #[serde(default)]
    pub faults: FaultCounts,
    pub solve_ms: Percentiles,
    pub iterations: Percentiles,
    /// Mean time split per solve, ms.
    pub breakdown_ms: Breakdown,
}

#[derive(Clone, Copy, Debug, Default, Serialize, serde::Deserialize)]
pub struct Percentiles {
    #[serde(deserialize_with = "f64_or_nan")]
    pub median: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub p95: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub max: f64,
}

impl Percentiles {
    /// Of a sample (sorted internally).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Percentiles::default();
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Percentiles { median: at(0.5), p95: at(0.95), max: v[v.len() - 1] }
    }
}

#[derive(Clone, Copy, Debug, Default, Serialize, serde::Deserialize)]
pub struct Breakdown {
    #[serde(deserialize_with = "f64_or_nan")]
    pub eval: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub qp: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub other: f64,
}

impl Breakdown {
    /// The mean time split of some solves, ms.
    pub fn mean_ms<'a>(infos: impl ExactSizeIterator<Item = &'a crate::control::solver::SolveInfo>) -> Self {
        let n = infos.len().max(1) as f64;
        let mut bd = Breakdown::default();
        for i in infos {
            bd.eval += i.time.eval_s * 1e3 / n;
            bd.qp += i.time.qp_s * 1e3 / n;
            bd.other += i.time.other_s * 1e3 / n;
        }
        bd
    }
}

/// A closed-loop run.
pub struct Run {
    pub samples: Vec<Sample>,
    /// Blend weights per sample (`samples.len() x n_weights`, row-major; empty for physics).
    pub weights: Vec<f64>,
    pub n_weights: usize,
    pub summary: Summary,
}

/// A regime shift of the plant.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Shift {
    /// Time of the shift, s.
    pub at: f64,
    /// The regime from then on.
    pub regime: Regime,
}

/// Gaussian measurement noise on the state, standard deviation `sigma` in each state's units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MeasurementNoise {
    pub sigma: f64,
    pub target: NoiseTarget,
    pub seed: u64,
}

/// Faults injected into a closed-loop run (`simulate --faults`), each drawn from its own seeded
/// generator so that the run stays deterministic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Faults {
    /// Every `nan_period_s` seconds, `nan_burst` samples whose measurement is NaN (odd bursts)
    /// or +inf (even bursts); 0: none.
    pub nan_burst: usize,
    pub nan_period_s: f64,
    /// Probability that a sample's measurement is dropped: the previous one is seen again (stale).
    pub drop_rate: f64,
    /// Probability that a solve is reported failed (the controller must fall back).
    pub solver_failure_rate: f64,
    /// Probability of a measurement noise spike, and its standard deviation in each state's units.
    pub spike_rate: f64,
    pub spike_sigma: f64,
    /// The input computed at sample k is applied at sample k + 1 (one-sample actuator delay).
    pub actuator_delay: bool,
    /// A specialist that returns NaN where `vx` exceeds a threshold: `(index, vx)` (applied when
    /// the specialists are built; see `specialist::FaultySpecialist`).
    pub specialist_nan: Option<(usize, f64)>,
    pub seed: u64,
}

impl Faults {
    /// Parses `nan=3@2.0,drop=0.05,fail=0.02,spike=0.01:0.5,delay,specialist-nan=3@1.08,seed=1`
    /// (any subset, comma separated; `none` or empty: no fault). Every value is range checked.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut f = Faults { seed: 1, nan_period_s: 2.0, ..Faults::default() };
        let rate = |k: &str, v: &str| -> Result<f64, String> {
            let r: f64 = v.parse().map_err(|_| format!("--faults {k}={v}: not a number"))?;
            if !(0.0..=1.0).contains(&r) {
                return Err(format!("--faults {k}={v}: a rate must be in [0, 1]"));
            }
            Ok(r)
        };
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty() && *p != "none") {
            let (k, v) = part.split_once('=').unwrap_or((part, ""));
            match k {
                "nan" => {
                    let (n, p) = v.split_once('@').unwrap_or((v, "2.0"));
                    f.nan_burst = n.parse().map_err(|_| format!("--faults nan={v}: expected N@PERIOD_S"))?;
                    f.nan_period_s = p.parse().map_err(|_| format!("--faults nan={v}: expected N@PERIOD_S"))?;
                    if f.nan_burst > 1000 || !(f.nan_period_s.is_finite() && f.nan_period_s >= 0.1) {
                        return Err(format!("--faults nan={v}: N in 0..=1000, PERIOD_S >= 0.1"));
                    }
                }
                "drop" => f.drop_rate = rate(k, v)?,
                "fail" => f.solver_failure_rate = rate(k, v)?,
                "spike" => {
                    let (r, sg) = v.split_once(':').unwrap_or((v, "0.5"));
                    f.spike_rate = rate(k, r)?;
                    f.spike_sigma = sg.parse().map_err(|_| format!("--faults spike={v}: expected RATE:SIGMA"))?;
                    if !(f.spike_sigma.is_finite() && (0.0..=100.0).contains(&f.spike_sigma)) {
                        return Err(format!("--faults spike={v}: SIGMA in [0, 100]"));
                    }
                }
                "delay" => f.actuator_delay = true,
                "specialist-nan" => {
                    let (i, vx) = v.split_once('@').ok_or(format!("--faults specialist-nan={v}: expected INDEX@VX"))?;
                    let i: usize = i.parse().map_err(|_| format!("--faults specialist-nan={v}: INDEX not an integer"))?;
                    let vx: f64 = vx.parse().map_err(|_| format!("--faults specialist-nan={v}: VX not a number"))?;
                    if !vx.is_finite() {
                        return Err(format!("--faults specialist-nan={v}: VX must be finite"));
                    }
                    f.specialist_nan = Some((i, vx));
                }
                "seed" => f.seed = v.parse().map_err(|_| format!("--faults seed={v}: not an integer"))?,
                other => {
                    return Err(format!(
                        "--faults: unknown fault `{other}` (valid: nan=N@S, drop=P, fail=P, spike=P:SIGMA, delay, specialist-nan=I@VX, seed=N)"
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
    pub nan_measurements: usize,
    pub dropped_measurements: usize,
    pub injected_solver_failures: usize,
    pub noise_spikes: usize,
    /// Samples whose input was the previous sample's (actuator delay).
    pub delayed_inputs: usize,
    /// Solves that ended non-finite (e.g. a specialist's NaN).
    pub non_finite_solves: usize,
    /// Specialists taken out of the blend because they returned NaN (at a measured state or on
    /// the plan of a failed solve).
    pub quarantined_specialists: usize,
}

/// Configuration of a run.
#[derive(Clone, Debug)]
pub struct SimConfig {
    pub car: CarParams,
    /// The plant's regime (before the shift).
    pub regime: Regime,
    pub shift: Option<Shift>,
    pub integrator: Integrator,
    pub duration: f64,
    /// Initial forward speed, m/s.
    pub v0: f64,
    pub noise: Option<MeasurementNoise>,
    /// The pre-shift window starts here (the start-up is not part of it), s.
    pub settle_s: f64,
    /// Injected faults (none by default).
    pub faults: Faults,
}

impl SimConfig {
    /// A run at a constant regime, noise-free, with RKF45.
    pub fn steady(car: CarParams, regime: Regime, duration: f64, v0: f64) -> Self {
        SimConfig {
            car,
            regime,
            shift: None,
            integrator: Integrator::Rkf45,
            duration,
            v0,
            noise: None,
            settle_s: 1.0,
            faults: Faults::default(),
        }
    }

    /// The plant's regime at time `t`.
    pub fn regime_at(&self, t: f64) -> Regime {
        match self.shift {
            Some(s) if t >= s.at => s.regime,
            _ => self.regime,
        }
    }

    /// Number of samples of the run.
    pub fn steps(&self, ts: f64) -> usize {
        (self.duration / ts).round() as usize
    }
}

/// Who drives the simulated car: a physics NMPC (at a fixed regime, or the oracle at the plant's
/// true one), or the adaptive ensemble NMPC.
pub enum Driver<S: NmpcSolver> {
    /// The physics model at a fixed regime.
    Physics(Controller<S>, Regime),
    /// The physics model at the plant's true regime (switched at the shift): the oracle.
    Oracle(Controller<S>),
    /// The ensemble with the Governor (adapting, or frozen when `adaptation.adapt` is false).
    Adaptive(Box<AdaptiveMpc<S>>),
}

impl<S: NmpcSolver> Driver<S> {
    /// The NMPC controller.
    pub fn controller(&self) -> &Controller<S> {
        match self {
            Driver::Physics(c, _) | Driver::Oracle(c) => c,
            Driver::Adaptive(m) => &m.controller,
        }
    }

    /// The NMPC controller, mutably.
    pub fn controller_mut(&mut self) -> &mut Controller<S> {
        match self {
            Driver::Physics(c, _) | Driver::Oracle(c) => c,
            Driver::Adaptive(m) => &mut m.controller,
        }
    }
}

/// Reads a float written by `serde_json`, which writes NaN and infinities as `null`: `null`
/// reads back as NaN.
fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    use serde::Deserialize;
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// [`f64_or_nan`] for an array.
fn array_or_nan<'de, D: serde::Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    use serde::Deserialize;
    let v = Vec::<Option<f64>>::deserialize(d)?;
    if v.len() != N {
        return Err(serde::de::Error::invalid_length(v.len(), &"the array's length"));
    }
    Ok(std::array::from_fn(|i| v[i].unwrap_or(f64::NAN)))
}

/// Where a run starts: on the centre line at `s = 0`, aligned with it, at speed `v0`.
pub fn start_state(track: &Track, v0: f64) -> [f64; NX] {
    let p = track.position(0.0);
    [p[0], p[1], track.heading(0.0), v0, 0.0, 0.0]
}

/// One-step prediction error of a model's accelerations `a` against the plant's true
/// accelerations `truth` at the same `z`, normalised as the specialists' validation RMSE: the RMS
/// over `(vx', vy', omega')` of `(a - truth) / scale` with the Governor's output scales (the
/// discretisation is the same for both and drops out; a relative error would blow up where the
/// true accelerations vanish, on straights at constant speed).
pub fn prediction_error(a: &[f64; NV], truth: &[f64; NV], scales: &[f64; NV]) -> f64 {
    let e: f64 = (0..NV).map(|d| ((a[d] - truth[d]) / scales[d]).powi(2)).sum();
    (e / NV as f64).sqrt()
}

fn add_noise(x: &[f64; NX], sigma: f64, rng: &mut Rng) -> [f64; NX] {
    std::array::from_fn(|i| x[i] + sigma * rng.normal())
}

/// What the closed loop reports after every sample (progress, and samples written as they come).
pub struct Step<'a> {
    /// Samples done, of `total`.
    pub done: usize,
    pub total: usize,
    /// The sample just taken, and its blend weights (empty without an ensemble).
    pub sample: &'a Sample,
    pub weights: &'a [f64],
}

/// Runs the closed loop with `driver` at the wheel; `on_step` sees every step (progress
/// reporting, samples written as they come).
pub fn run<S: NmpcSolver>(
    cfg: &SimConfig,
    track: &Track,
    driver: &mut Driver<S>,
    mut on_step: impl FnMut(Step<'_>),
) -> Run {
    let ts = driver.controller().ocp.settings.ts;
    let v_ref = driver.controller().settings.v_ref;
    let steps = cfg.steps(ts);
    let nw = match driver {
        Driver::Adaptive(m) => m.weights().len(),
        _ => 0,
    };
    let scales = crate::adaptation::output_scales(&cfg.car);
    let bx = OperatingBox::for_car(&cfg.car);
    let mut rng = Rng::new(cfg.noise.map_or(0, |n| n.seed));
    let mut x = start_state(track, cfg.v0);
    let mut samples = Vec::with_capacity(steps);
    let mut weights = Vec::with_capacity(steps * nw);
    let mut reports: Vec<StepReport> = Vec::with_capacity(steps);
    let (mut progress, mut last_s, mut s_true) = (0.0, None::<f64>, None::<f64>);
    let mut prev: Option<([f64; NX], [f64; NU])> = None; // the Governor's last measurement and input
    let faulty = cfg.faults.any();
    let mut frng = Rng::new(cfg.faults.seed ^ 0xfa17_5eed);
    let mut counts = FaultCounts::default();
    let mut last_meas = (x, x);
    let mut delayed: Option<[f64; NU]> = None;
    let mut diverged = false;
    for k in 0..steps {
        let t = k as f64 * ts;
        let regime = cfg.regime_at(t);
        // measurements
        let (mut x_ctrl, mut x_gov) = match cfg.noise {
            Some(n) if n.sigma > 0.0 => {
                let y = add_noise(&x, n.sigma, &mut rng);
                match n.target {
                    NoiseTarget::Governor => (x, y),
                    NoiseTarget::GovernorAndController => (y, y),
                }
            }
            _ => (x, x),
        };
        if faulty {
            let f = &cfg.faults;
            // uniform draws in a fixed order, whichever faults are on
            let (u_drop, u_spike, u_fail) = (frng.uniform(), frng.uniform(), frng.uniform());
            let period = (f.nan_period_s / ts).round().max(1.0) as usize;
            if f.nan_burst > 0 && k >= period && k % period < f.nan_burst {
                let v = if (k / period) % 2 == 1 { f64::NAN } else { f64::INFINITY };
                x_ctrl = [v; NX];
                x_gov = [v; NX];
                counts.nan_measurements += 1;
            } else if k > 0 && u_drop < f.drop_rate {
                (x_ctrl, x_gov) = last_meas;
                counts.dropped_measurements += 1;
            } else if u_spike < f.spike_rate {
                let y = add_noise(&x_ctrl, f.spike_sigma, &mut frng);
                (x_ctrl, x_gov) = (y, y);
                counts.noise_spikes += 1;
            }
            if u_fail < f.solver_failure_rate {
                driver.controller_mut().inject_failure = true;
                counts.injected_solver_failures += 1;
            }
            last_meas = (x_ctrl, x_gov);
        }
        // the driver sees the measurement, solves and applies
        let mut status = GovernorStatus::Idle;
        let mut pred = f64::NAN;
        let truth = |prev: &Option<([f64; NX], [f64; NU])>| {
            prev.map(|(xp, up)| {
                let z = vehicle::dynamic_input(&xp, &up);
                (z, vehicle::accelerations(&cfg.car, &cfg.regime_at(t - ts), &z))
            })
        };
        let rep = match driver {
            Driver::Physics(ctrl, r) => {
                if let Some((z, truth)) = truth(&prev) {
                    pred = prediction_error(&vehicle::accelerations(&cfg.car, r, &z), &truth, &scales);
                }
                ctrl.step(track, &x_ctrl, &[r.mu, r.mass, r.drag])
            }
            Driver::Oracle(ctrl) => {
                if prev.is_some() {
                    pred = 0.0;
                }
                ctrl.step(track, &x_ctrl, &[regime.mu, regime.mass, regime.drag])
            }
            Driver::Adaptive(m) => {
                let st = m.step_with(track, &x_ctrl, &x_gov);
                status = st.governor;
                if let (Some(p), Some((_, truth))) = (st.predicted, truth(&prev)) {
                    pred = prediction_error(&p, &truth, &scales);
                }
                weights.extend_from_slice(m.weights());
                st.report
            }
        };
        prev = Some((x_gov, rep.u));
        // metrics on the true state
        let pr = track.project([x[0], x[1]], s_true);
        s_true = Some(pr.s);
        if let Some(ls) = last_s {
            let l = track.length();
            let mut ds = pr.s - ls;
            if ds < -0.5 * l {
                ds += l;
            } else if ds > 0.5 * l {
                ds -= l;
            }
            if ds.is_finite() {
                progress += ds;
            }
        }
        last_s = Some(pr.s);
        let z = vehicle::dynamic_input(&x, &rep.u);
        samples.push(Sample {
            t,
            x,
            u: rep.u,
            reference: rep.reference,
            cross_track: pr.lateral,
            solve_ms: rep.info.time.total_s * 1e3,
            iterations: rep.info.iterations,
            status: rep.status,
            fallback: rep.fallback,
            governor: status,
            prediction_error: pred,
            shifted: cfg.shift.is_some_and(|s| t >= s.at),
            in_box: bx.contains(&z, 0.0),
            lin_x: rep.linearization.0,
            lin_u: rep.linearization.1,
        });
        reports.push(rep);
        if rep.status == crate::control::solver::SolveStatus::NonFinite {
            counts.non_finite_solves += 1;
        }
        // the input that reaches the plant (one sample late with an actuator delay)
        let u = if cfg.faults.actuator_delay {
            counts.delayed_inputs += 1;
            delayed.replace(rep.u).unwrap_or(rep.u)
        } else {
            rep.u
        };
        x = cfg.integrator.step(|x: &[f64; NX]| vehicle::derivative(&cfg.car, &regime, x, &u), &x, ts);
        let last = samples.last().expect("pushed above");
        on_step(Step { done: k + 1, total: steps, sample: last, weights: &weights[weights.len() - nw..] });
        if !x.iter().all(|v| v.is_finite()) {
            diverged = true;
            break;
        }
    }
    let mut summary = summarize(cfg, track, v_ref, &samples, &weights, nw, &reports, diverged);
    if let Driver::Adaptive(m) = driver {
        counts.quarantined_specialists = m.adaptation.quarantined().iter().filter(|q| **q).count();
    }
    summary.faults = counts;
    summary.progress_m = progress;
    summary.laps = progress / track.length();
    Run { samples, weights, n_weights: nw, summary }
}

/// RMSE of a window of samples.
fn rmse(samples: &[&Sample], v_ref: f64) -> Rmse {
    let n = samples.len().max(1) as f64;
    let rms = |f: &dyn Fn(&Sample) -> f64| (samples.iter().map(|s| f(s).powi(2)).sum::<f64>() / n).sqrt();
    Rmse { vx: rms(&|s| s.x[3] - v_ref), vy: rms(&|s| s.x[4]), position: rms(&|s| s.cross_track) }
}

/// Mean of the finite values.
fn finite_mean(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v.filter(|x| x.is_finite()) {
        s += x;
        n += 1;
    }
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// Samples in the Governor's window (the adaptation time's moving RMS).
const ADAPT_WINDOW: usize = 20;
/// The prediction error counts as recovered below this, whatever its pre-shift level.
pub const ADAPT_FLOOR: f64 = 1e-3;

/// The adaptation time: seconds after the shift from which the moving RMS (over
/// [`ADAPT_WINDOW`] samples) of the prediction error stays within `max(2 level, ADAPT_FLOOR)`,
/// `level` the mean moving RMS before the shift, for the rest of the run. `None` if it never does,
/// or only in the last quarter of the post-shift window (a wrong model predicts well on a straight
/// at constant speed: the end of a run alone does not show it adapted).
pub fn adaptation_time(samples: &[Sample], shift_at: f64, settle_s: f64, ts: f64) -> Option<f64> {
    let e: Vec<f64> = samples
        .iter()
        .map(|s| if s.prediction_error.is_finite() { s.prediction_error } else { 0.0 })
        .collect();
    let mut mov = vec![0.0; e.len()];
    let mut acc = 0.0;
    for i in 0..e.len() {
        acc += e[i] * e[i];
        if i >= ADAPT_WINDOW {
            acc -= e[i - ADAPT_WINDOW] * e[i - ADAPT_WINDOW];
        }
        mov[i] = (acc.max(0.0) / (i + 1).min(ADAPT_WINDOW) as f64).sqrt();
    }
    let k_shift = samples.iter().position(|s| s.t >= shift_at)?;
    let level =
        finite_mean(samples[..k_shift].iter().zip(&mov).filter(|(s, _)| s.t >= settle_s).map(|(_, m)| *m));
    let threshold = (2.0 * if level.is_finite() { level } else { 0.0 }).max(ADAPT_FLOOR);
    let k_end = samples.len();
    // the sample after the last one above the threshold
    let k = match (k_shift..k_end).rev().find(|&k| mov[k] > threshold) {
        None => k_shift,
        Some(k) => k + 1,
    };
    (k < k_end && 4 * (k - k_shift) < 3 * (k_end - k_shift)).then(|| (k - k_shift) as f64 * ts)
}

#[allow(clippy::too_many_arguments)]
fn summarize(
    cfg: &SimConfig,
    track: &Track,
    v_ref: f64,
    samples: &[Sample],
    weights: &[f64],
    nw: usize,
    reports: &[StepReport],
    diverged: bool,
) -> Summary {
    let shift_at = cfg.shift.map_or(cfg.duration, |s| s.at);
    let ts = if samples.len() > 1 { samples[1].t - samples[0].t } else { 0.02 };
    let end = samples.last().map_or(0.0, |s| s.t);
    let all: Vec<&Sample> = samples.iter().collect();
    let pre: Vec<&Sample> = samples.iter().filter(|s| s.t >= cfg.settle_s && s.t < shift_at).collect();
    let post: Vec<&Sample> = samples.iter().filter(|s| s.t >= shift_at).collect();
    let window = |w: &[&Sample], from: f64, to: f64| Window {
        from_s: from,
        to_s: to,
        samples: w.len(),
        rmse: rmse(w, v_ref),
    };
    let half_width = track.width().map(|w| 0.5 * w);
    let off_track_steps = half_width
        .map_or(0, |h| samples.iter().filter(|s| s.cross_track.is_nan() || s.cross_track.abs() > h).count());
    let max_abs = samples.iter().map(|s| s.cross_track.abs()).fold(0.0, f64::max);
    let solve: Vec<f64> = samples.iter().map(|s| s.solve_ms).collect();
    let iters: Vec<f64> = samples.iter().map(|s| s.iterations as f64).collect();
    let weights_at =
        |k: usize| (nw > 0 && weights.len() >= (k + 1) * nw).then(|| weights[k * nw..(k + 1) * nw].to_vec());
    let k_pre = samples.iter().rposition(|s| s.t < shift_at);
    let verdict = if diverged {
        Verdict::Diverged
    } else if off_track_steps > 0 {
        Verdict::LeftTrack
    } else {
        Verdict::Completed
    };
    Summary {
        verdict,
        steps: samples.len(),
        // set by the caller, which tracks the arc length
        progress_m: 0.0,
        laps: 0.0,
        failures: samples.iter().filter(|s| s.status != crate::control::solver::SolveStatus::Solved).count(),
        fallbacks: samples.iter().filter(|s| s.fallback).count(),
        rmse: rmse(&all, v_ref),
        pre_shift: window(&pre, cfg.settle_s, shift_at),
        post_shift: window(&post, shift_at, end),
        shift_at_s: cfg.shift.map(|s| s.at),
        off_track_steps,
        max_abs_cross_track_m: max_abs,
        out_of_box_fraction: samples.iter().filter(|s| !s.in_box).count() as f64
            / samples.len().max(1) as f64,
        adaptation_time_s: cfg.shift.and_then(|s| adaptation_time(samples, s.at, cfg.settle_s, ts)),
        prediction_error_pre: finite_mean(pre.iter().map(|s| s.prediction_error)),
        prediction_error_post: finite_mean(post.iter().map(|s| s.prediction_error)),
        weights_pre_shift: k_pre.and_then(weights_at),
        weights_final: samples.len().checked_sub(1).and_then(weights_at),
        governor_rejected: samples.iter().filter(|s| s.governor == GovernorStatus::Rejected).count(),
        faults: FaultCounts::default(),
        solve_ms: Percentiles::of(&solve),
        iterations: Percentiles::of(&iters),
        breakdown_ms: Breakdown::mean_ms(reports.iter().map(|r| &r.info)),
    }
}

/// The samples as CSV (header first); `weights` as in [`Run`], one column per weight. Without
/// `timings` the wall-clock column `solve_ms` is left out, so that two runs compare byte for byte.
pub fn to_csv(samples: &[Sample], weights: &[f64], n_weights: usize, timings: bool) -> String {
    let mut s = csv_header(n_weights, timings);
    for (k, m) in samples.iter().enumerate() {
        s.push_str(&csv_row(m, &weights[k * n_weights..(k + 1) * n_weights], timings));
    }
    s
}

/// The CSV header line (with its newline) of [`to_csv`].
pub fn csv_header(n_weights: usize, timings: bool) -> String {
    use std::fmt::Write;
    let mut s = String::from(
        "t,x,y,psi,vx,vy,omega,D,delta,ref_x,ref_y,cross_track,solve_ms,iterations,status,fallback,\
         governor,prediction_error,shifted,in_box,lin_x,lin_y,lin_psi,lin_vx,lin_vy,lin_omega,lin_D,lin_delta",
    );
    if !timings {
        s = s.replace(",solve_ms,", ",");
    }
    for i in 0..n_weights {
        let _ = write!(s, ",w{i}");
    }
    s.push('\n');
    s
}

/// One CSV line (with its newline) of [`to_csv`]: a sample and its weights.
pub fn csv_row(m: &Sample, weights: &[f64], timings: bool) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let solve = if timings { format!("{:.4},", m.solve_ms) } else { String::new() };
    let _ = write!(
        s,
        "{},{},{},{},{},{},{},{},{},{},{},{},{solve}{},{},{},{},{},{},{}",
        m.t,
        m.x[0],
        m.x[1],
        m.x[2],
        m.x[3],
        m.x[4],
        m.x[5],
        m.u[0],
        m.u[1],
        m.reference[0],
        m.reference[1],
        m.cross_track,
        m.iterations,
        m.status.as_str(),
        m.fallback,
        m.governor.as_str(),
        m.prediction_error,
        m.shifted,
        m.in_box,
    );
    for v in m.lin_x.iter().chain(&m.lin_u).chain(weights) {
        let _ = write!(s, ",{v}");
    }
    s.push('\n');
    s
}
