//! What a run measured: the RMSE of `vx - v_ref`, of `vy` and of the cross-track position error
//! before and after the shift, the steps off the track, the share of samples outside the
//! specialists' training box, the model's one-step prediction error and the adaptation time.

use super::faults::FaultCounts;
use super::plant::SimConfig;
use super::record::{f64_or_nan, Sample};
use crate::adaptation::GovernorStatus;
use crate::control::controller::StepReport;
use crate::track::Track;
use crate::vehicle::NV;
use serde::Serialize;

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
    /// End time, s.
    pub to_s: f64,
    /// Samples in the window.
    pub samples: usize,
    /// RMSE over the window.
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

impl Verdict {
    /// The name used in JSON and in the CLI's text (`completed`, `left_track`, `diverged`).
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Completed => "completed",
            Verdict::LeftTrack => "left_track",
            Verdict::Diverged => "diverged",
        }
    }
}

/// How well the state estimator tracked the truth over a run.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct EstimationSummary {
    /// `ekf` or `joint`.
    pub estimator: String,
    /// Samples with an estimate.
    pub samples: usize,
    /// RMS of the estimate's position error, m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub position_rmse_m: f64,
    /// RMS error per state `(X, Y, psi, vx, vy, omega)`.
    #[serde(deserialize_with = "crate::simulation::record::array_or_nan")]
    pub state_rmse: [f64; 6],
    /// Mean normalised estimation error squared (6 for a consistent filter).
    #[serde(deserialize_with = "f64_or_nan")]
    pub nees_mean: f64,
    /// The joint filter's covariance resets and the times they came at, s (absent for the EKF).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance_resets: Option<Vec<f64>>,
}

/// Summary statistics of a run.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Summary {
    /// How the run ended.
    pub verdict: Verdict,
    /// Samples taken.
    pub steps: usize,
    /// Arc length driven along the centre line, m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub progress_m: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    /// Laps driven (progress over the track's length).
    pub laps: f64,
    /// Solves whose plan was not usable (a QP failure, a non-finite iterate, invalid input, an
    /// external solver's failure): the controller fell back to its last good plan.
    pub failures: usize,
    /// Solves by status (`solved`, `max_iterations`, `deadline`, ...): `max_iterations` and
    /// `deadline` return a usable plan that did not reach the tolerance.
    #[serde(default)]
    pub solve_status: std::collections::BTreeMap<String, usize>,
    /// Latency, delay compensation and the deadline ([`super::real_time`]).
    #[serde(default)]
    pub real_time: Option<super::real_time::RealTimeSummary>,
    /// The state estimator's error against the truth (`null` without one).
    #[serde(default)]
    pub estimation: Option<EstimationSummary>,
    /// Samples whose input came from the last good plan.
    pub fallbacks: usize,
    /// Over the whole run.
    pub rmse: Rmse,
    /// From `settle_s` to the shift.
    pub pre_shift: Window,
    /// From the shift to the end.
    pub post_shift: Window,
    /// Time of the shift, s (`null` without one).
    pub shift_at_s: Option<f64>,
    /// Samples with |cross-track| beyond the track's half-width (0 when the width is unknown: see
    /// `track_half_width_m` and `warnings`).
    pub off_track_steps: usize,
    /// The half-width the off-track check used, m (`null`: the track has no width, no check).
    #[serde(default)]
    pub track_half_width_m: Option<f64>,
    /// What the reader of the numbers must know (no off-track check, an empty window, ...).
    #[serde(default)]
    pub warnings: Vec<String>,
    /// The regime the controller's model implies (`sum_i w_i theta_i`: mu, mass, drag, then the
    /// effective grip `sum_i w_i mu_i / mass_i`), mean over the pre- and the post-shift window.
    #[serde(default)]
    pub belief_pre: Option<[f64; 4]>,
    /// The same after the shift.
    #[serde(default)]
    pub belief_post: Option<[f64; 4]>,
    /// Each completed lap's time, s: lap `j` ends when the progress along the centre line first
    /// reaches `(j + 1)` track lengths ([`lap_times`]); a run shorter than a lap has none.
    #[serde(default)]
    pub lap_times_s: Vec<f64>,
    /// Mean and largest speed `sqrt(vx^2 + vy^2)` of the car over the run, m/s.
    #[serde(default)]
    pub speed_mean_mps: Option<f64>,
    /// See `speed_mean_mps`.
    #[serde(default)]
    pub speed_max_mps: Option<f64>,
    /// How far the car got beyond the track's half-width at its worst, m (0 on the track; `null`
    /// when the track has no width).
    #[serde(default)]
    pub boundary_violation_max_m: Option<f64>,
    /// The largest |implied mu - true mu| from the settle time to the shift.
    #[serde(default)]
    pub belief_mu_max_error_pre: Option<f64>,
    /// The largest |implied mu - true mu| from `mu_adaptation_time_s` on (`null` if it never
    /// adapts).
    #[serde(default)]
    pub belief_mu_max_error_post: Option<f64>,
    /// Seconds after the shift from which the implied mu stays within 0.05 of the plant's, on a
    /// moving median over 0.2 s (a corner spike shorter than 0.1 s does not reset it); `null` if
    /// it never does.
    #[serde(default)]
    pub mu_adaptation_time_s: Option<f64>,
    /// When the library first did not explain the car (the window test's flag,
    /// [`crate::driver::novelty`]), s; absent when it always did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unexplained_from_s: Option<f64>,
    /// The fraction of the samples flagged (absent when none was).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unexplained_fraction: Option<f64>,
    /// Where the data pointed over the flagged samples: the mean of the best affine blend's
    /// implied `(mu, mass, drag)` (absent when none was flagged).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unexplained_regime: Option<[f64; 3]>,
    /// When the controller first tracked a lower speed than asked for, because the grip it
    /// believed could not carry it ([`crate::driver::speed`]), s; absent when it never did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slowed_from_s: Option<f64>,
    /// The lowest reference speed tracked then, m/s (absent as `slowed_from_s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v_ref_min_mps: Option<f64>,
    /// Mean number of specialists with a non-zero weight per solve (ensemble only).
    #[serde(default)]
    pub active_specialists_mean: Option<f64>,
    #[serde(deserialize_with = "f64_or_nan")]
    /// Largest |cross-track| error, m.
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
    /// Mean normalised one-step prediction error after the shift.
    pub prediction_error_post: f64,
    /// Blend weights at the last sample before the shift and at the end (ensemble only).
    pub weights_pre_shift: Option<Vec<f64>>,
    /// Blend weights at the end (ensemble only).
    pub weights_final: Option<Vec<f64>>,
    /// Governor transitions rejected (non-finite measurements).
    pub governor_rejected: usize,
    /// Transitions that surprised the blend and cut the Governor's window
    /// ([`GovernorStatus::Surprised`]; records written before it read as 0).
    #[serde(default)]
    pub governor_surprises: usize,
    /// The faults injected (all 0 without `--faults`; records written before it existed read as 0).
    #[serde(default)]
    pub faults: FaultCounts,
    /// Solve time per sample, ms.
    pub solve_ms: Percentiles,
    /// SQP iterations per sample.
    pub iterations: Percentiles,
    /// Mean time split per solve, ms.
    pub breakdown_ms: Breakdown,
    /// The racing metrics (`null`, and left out, for the tracking objective).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub race: Option<RaceSummary>,
}

/// The racing metrics of a run ([`crate::control::mpcc::Objective::Race`]).
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct RaceSummary {
    /// The laps that ended before the shift (the first from the start line at the start speed), s.
    pub laps_pre_shift_s: Vec<f64>,
    /// The laps that started at or after the shift, s.
    pub laps_post_shift_s: Vec<f64>,
    /// Mean of `laps_post_shift_s` (`null` without a full lap after the shift).
    pub lap_post_shift_mean_s: Option<f64>,
    /// Solves whose plan used a slack (above 1e-6: track in m, friction in m/s^2).
    pub slack_solves: usize,
    /// Largest track slack of a plan, m beyond the border shrunk by the margin.
    pub track_slack_max_m: f64,
    /// Largest friction slack of a plan, m/s^2 beyond the lateral-acceleration limit.
    pub friction_slack_max_mps2: f64,
    /// The distance from each border the racer kept, m (the oracle's is smaller by the settings'
    /// `shift_margin`; `null` in records made before it was kept).
    #[serde(default)]
    pub margin_m: Option<f64>,
    /// The laps against a racing line given to the run (`simulate --line`; left out without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub line: Option<crate::track::line_file::LineComparison>,
}

impl RaceSummary {
    /// The racing metrics from the run's lap times, its shift time, its sample time and the
    /// solves' reports. A lap counts as post-shift when it started at most 2.5 samples before
    /// the shift (the shift comes with the sample after the one that crossed the line, at most
    /// two samples after the interpolated crossing).
    pub fn of(lap_times: &[f64], shift_at: Option<f64>, ts: f64, reports: &[StepReport]) -> Self {
        let (mut pre, mut post, mut start) = (Vec::new(), Vec::new(), 0.0);
        for &lap in lap_times {
            match shift_at {
                Some(s) if start >= s - 2.5 * ts => post.push(lap),
                _ => pre.push(lap),
            }
            start += lap;
        }
        let slack = |i: usize| reports.iter().map(|r| r.info.slack[i]).fold(0.0, f64::max);
        RaceSummary {
            lap_post_shift_mean_s: (!post.is_empty()).then(|| post.iter().sum::<f64>() / post.len() as f64),
            laps_pre_shift_s: pre,
            laps_post_shift_s: post,
            slack_solves: reports.iter().filter(|r| r.info.slack.iter().any(|s| *s > 1e-6)).count(),
            track_slack_max_m: slack(0),
            friction_slack_max_mps2: slack(1),
            // the experiment knows the racer's settings and sets it
            margin_m: None,
            line: None,
        }
    }
}

impl Summary {
    /// The summary as `summary.json` holds it; without `timings`, the wall-clock fields
    /// (`solve_ms`, `breakdown_ms`) left out, so that the rest is reproducible bit for bit.
    pub fn to_json(&self, timings: bool) -> serde_json::Value {
        let mut v = serde_json::to_value(self).expect("serialisable");
        if !timings {
            if let Some(o) = v.as_object_mut() {
                o.remove("solve_ms");
                o.remove("breakdown_ms");
            }
        }
        v
    }
}

#[derive(Clone, Copy, Debug, Default, Serialize, serde::Deserialize)]
/// Median, 95th percentile and maximum of a sample.
pub struct Percentiles {
    #[serde(deserialize_with = "f64_or_nan")]
    /// Median ([`crate::util::stats::median`]).
    pub median: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    /// 95th percentile.
    pub p95: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    /// Maximum.
    pub max: f64,
}

impl Percentiles {
    /// Of a sample (sorted internally).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Percentiles::default();
        }
        let (median, p95, max) = crate::util::stats::percentiles(values);
        Percentiles { median, p95, max }
    }
}

#[derive(Clone, Copy, Debug, Default, Serialize, serde::Deserialize)]
/// Mean time split of a solve, ms.
pub struct Breakdown {
    #[serde(deserialize_with = "f64_or_nan")]
    /// Function and derivative evaluation.
    pub eval: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    /// QP solves.
    pub qp: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    /// Everything else.
    pub other: f64,
    #[serde(default, deserialize_with = "f64_or_nan")]
    /// The preparations the solves' QPs came from (between samples, not in the solve time).
    pub preparation: f64,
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
            bd.preparation += i.time.preparation_s * 1e3 / n;
        }
        bd
    }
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

/// RMSE of a window of samples (NaN, written `null`, for an empty window).
fn rmse(samples: &[&Sample], v_ref: f64) -> Rmse {
    if samples.is_empty() {
        return Rmse { vx: f64::NAN, vy: f64::NAN, position: f64::NAN };
    }
    let n = samples.len() as f64;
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

/// The implied mu counts as adapted within this of the plant's.
pub const MU_TOLERANCE: f64 = 0.05;

/// Mean belief `(mu, mass, drag, grip)` over a window (`None` when empty or not finite).
fn belief_mean(w: &[&Sample]) -> Option<[f64; 4]> {
    if w.is_empty() {
        return None;
    }
    let mut m = [0.0; 4];
    for s in w {
        for (d, v) in s.belief.iter().chain([&s.belief_grip]).enumerate() {
            m[d] += v / w.len() as f64;
        }
    }
    m.iter().all(|v| v.is_finite()).then_some(m)
}

/// Median of the implied mu minus the true one over the 10 samples (0.2 s) ending at each sample.
fn mu_error_median(samples: &[Sample]) -> Vec<f64> {
    let mut out = Vec::with_capacity(samples.len());
    let mut buf: Vec<f64> = Vec::with_capacity(10);
    for k in 0..samples.len() {
        buf.clear();
        buf.extend(samples[k.saturating_sub(9)..=k].iter().map(|s| s.belief[0] - s.truth[0]));
        out.push(crate::util::stats::median(&buf));
    }
    out
}

/// Seconds after the shift from which the moving median of `implied mu - true mu` stays within
/// `tol` to the end of the run.
pub fn mu_adaptation_time(samples: &[Sample], shift_at: f64, tol: f64) -> Option<f64> {
    let k_shift = samples.iter().position(|s| s.t >= shift_at)?;
    if !samples[k_shift].belief[0].is_finite() {
        return None;
    }
    let med = mu_error_median(samples);
    let within = |k: usize| med[k].abs() <= tol; // false for NaN
    let k = match (k_shift..samples.len()).rev().find(|&k| !within(k)) {
        None => k_shift,
        Some(k) => k + 1,
    };
    (k < samples.len()).then(|| samples[k].t - samples[k_shift].t)
}

/// The largest |implied mu - true mu| before the shift (from `settle_s`) and after it (from the
/// moment the implied mu has adapted, `shift_at + adapted`; NaN if it never did), raw samples.
/// `None` for a run without a belief.
fn belief_mu_max_error(
    samples: &[Sample],
    settle_s: f64,
    shift_at: Option<f64>,
    adapted: Option<f64>,
) -> Option<[f64; 2]> {
    if samples.first().is_none_or(|s| !s.belief[0].is_finite()) {
        return None;
    }
    let err = |s: &Sample| (s.belief[0] - s.truth[0]).abs();
    let end = shift_at.unwrap_or(f64::INFINITY);
    let pre = samples.iter().filter(|s| s.t >= settle_s && s.t < end).map(err).fold(0.0, f64::max);
    let post = match (shift_at, adapted) {
        (Some(at), Some(dt)) => samples.iter().filter(|s| s.t >= at + dt - 1e-9).map(err).fold(0.0, f64::max),
        (Some(_), None) => f64::NAN,
        (None, _) => 0.0,
    };
    Some([pre, post])
}

/// Samples in the Governor's window (the adaptation time's moving RMS).
const ADAPT_WINDOW: usize = 20;

/// The prediction error counts as recovered below this, whatever its pre-shift level.
pub const ADAPT_FLOOR: f64 = 1e-3;

/// The adaptation time: seconds after the shift from which the moving RMS (over
/// `ADAPT_WINDOW` = 20 samples) of the prediction error stays within `max(2 level, ADAPT_FLOOR)`,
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

/// The car's speed `sqrt(vx^2 + vy^2)` at a sample.
fn speed(s: &Sample) -> f64 {
    s.x[3].hypot(s.x[4])
}

/// Lap times from a run's cumulative progress along the centre line (`progress[k]` at time
/// `t[k]`, from 0 at the start): lap `j` ends at the first time the progress reaches `(j + 1)
/// length`, interpolated linearly between the two samples around it, and lasts from the end of
/// lap `j - 1` (the first from `t[0]`). Driving backwards and forwards over the line counts once.
pub fn lap_times(t: &[f64], progress: &[f64], length: f64) -> Vec<f64> {
    let mut out = Vec::new();
    if !(length.is_finite() && length > 0.0) || t.len() != progress.len() || t.is_empty() {
        return out;
    }
    let mut start = t[0];
    let mut target = length;
    for k in 1..t.len() {
        while progress[k] >= target && progress[k - 1] < target {
            let frac = (target - progress[k - 1]) / (progress[k] - progress[k - 1]);
            let end = t[k - 1] + frac * (t[k] - t[k - 1]);
            out.push(end - start);
            start = end;
            target += length;
        }
        // a lap crossed before the sample (a jump over several lengths) is caught by the loop
    }
    out
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn summarize(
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
    // over the solves (under a latency the controller may be busy at a sample and start none)
    let solved = || samples.iter().filter(|s| !s.latency_ms.is_nan());
    let solve: Vec<f64> = solved().map(|s| s.solve_ms).collect();
    let iters: Vec<f64> = solved().map(|s| s.iterations as f64).collect();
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
    let mu_adapted = cfg.shift.and_then(|sh| mu_adaptation_time(samples, sh.at, MU_TOLERANCE));
    let mu_max_error = belief_mu_max_error(samples, cfg.settle_s, cfg.shift.map(|s| s.at), mu_adapted);
    Summary {
        verdict,
        steps: samples.len(),
        // set by the caller, which tracks the arc length
        progress_m: 0.0,
        laps: 0.0,
        failures: reports.iter().filter(|r| !r.status.usable()).count(),
        solve_status: {
            let mut m = std::collections::BTreeMap::new();
            for r in reports {
                *m.entry(r.status.as_str().to_string()).or_insert(0) += 1;
            }
            m
        },
        real_time: None,
        estimation: None,
        fallbacks: samples.iter().filter(|s| s.fallback).count(),
        rmse: rmse(&all, v_ref),
        pre_shift: window(&pre, cfg.settle_s, shift_at),
        post_shift: window(&post, shift_at, end),
        shift_at_s: cfg.shift.map(|s| s.at),
        off_track_steps,
        track_half_width_m: half_width,
        warnings: {
            let mut w = Vec::new();
            if half_width.is_none() {
                w.push(format!(
                    "the track `{}` has no width: off-track steps were not counted (0 means unknown)",
                    track.name()
                ));
            }
            for (name, win) in [("pre-shift", &pre), ("post-shift", &post)] {
                if win.is_empty() {
                    w.push(format!("the {name} window holds no samples: its RMSE is null"));
                }
            }
            w
        },
        max_abs_cross_track_m: max_abs,
        // set by the caller, which tracks the arc length
        lap_times_s: Vec::new(),
        speed_mean_mps: Some(finite_mean(samples.iter().map(speed))).filter(|v| v.is_finite()),
        speed_max_mps: samples.iter().map(speed).filter(|v| v.is_finite()).reduce(f64::max),
        boundary_violation_max_m: half_width.map(|h| (max_abs - h).max(0.0)),
        out_of_box_fraction: samples.iter().filter(|s| !s.in_box).count() as f64
            / samples.len().max(1) as f64,
        adaptation_time_s: cfg.shift.and_then(|s| adaptation_time(samples, s.at, cfg.settle_s, ts)),
        prediction_error_pre: finite_mean(pre.iter().map(|s| s.prediction_error)),
        prediction_error_post: finite_mean(post.iter().map(|s| s.prediction_error)),
        weights_pre_shift: k_pre.and_then(weights_at),
        weights_final: samples.len().checked_sub(1).and_then(weights_at),
        belief_pre: belief_mean(&pre),
        belief_post: belief_mean(&post),
        mu_adaptation_time_s: mu_adapted,
        unexplained_from_s: samples.iter().find(|s| s.unexplained).map(|s| s.t),
        unexplained_fraction: samples
            .iter()
            .any(|s| s.unexplained)
            .then(|| samples.iter().filter(|s| s.unexplained).count() as f64 / samples.len() as f64),
        unexplained_regime: {
            let flagged: Vec<&Sample> =
                samples.iter().filter(|s| s.unexplained && s.beyond.iter().all(|v| v.is_finite())).collect();
            (!flagged.is_empty()).then(|| {
                let n = flagged.len() as f64;
                std::array::from_fn(|i| flagged.iter().map(|s| s.beyond[i]).sum::<f64>() / n)
            })
        },
        slowed_from_s: samples.iter().find(|s| s.v_ref < v_ref * (1.0 - 1e-9)).map(|s| s.t),
        v_ref_min_mps: samples
            .iter()
            .any(|s| s.v_ref < v_ref * (1.0 - 1e-9))
            .then(|| samples.iter().map(|s| s.v_ref).filter(|v| v.is_finite()).fold(f64::INFINITY, f64::min)),
        belief_mu_max_error_pre: mu_max_error.map(|e| e[0]),
        belief_mu_max_error_post: mu_max_error.map(|e| e[1]).filter(|e| e.is_finite()),
        active_specialists_mean: (nw > 0)
            .then(|| samples.iter().map(|s| s.active as f64).sum::<f64>() / samples.len().max(1) as f64),
        governor_rejected: samples.iter().filter(|s| s.governor == GovernorStatus::Rejected).count(),
        governor_surprises: samples.iter().filter(|s| s.governor == GovernorStatus::Surprised).count(),
        faults: FaultCounts::default(),
        solve_ms: Percentiles::of(&solve),
        iterations: Percentiles::of(&iters),
        breakdown_ms: Breakdown::mean_ms(reports.iter().map(|r| &r.info)),
        race: None,
    }
}
