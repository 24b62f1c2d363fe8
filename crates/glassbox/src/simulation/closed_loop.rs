//! Closed-loop simulation: the plant side of the loop, with a [`Driver`] at the wheel.
//! Synchronous by default (the plant waits for the controller, the paper's protocol), or with a
//! latency ([`super::real_time`]: the plant moves on while the controller computes).
//!
//! The plant is the ground-truth single-track model at the plant's regime, integrated with RKF45
//! (or RK4 with sub-steps) over each sample with the input held. The regime may switch once
//! ([`Shift`](super::Shift)); measurements may carry Gaussian noise
//! ([`MeasurementNoise`](super::MeasurementNoise)) and faults ([`super::faults`]).
//!
//! Every sample: measure (with noise and faults), hand the measurement to the driver
//! ([`Driver::step`]: everything from the measurement to the command is the controller's,
//! [`crate::driver`]), send the command (at once, or to arrive after its latency), let the driver
//! prepare, integrate, record. The metrics are taken on the true state ([`super::metrics`]).

use super::faults::FaultCounts;
use super::metrics::{prediction_error, summarize, Summary};
use super::plant::{Plant, SimConfig};
use super::real_time::{Latency, RealTimeSummary};
use super::record::Sample;
use crate::control::controller::StepReport;
use crate::control::mpcc::Objective;
use crate::control::solver::NmpcSolver;
use crate::driver::{Driver, Prediction};
use crate::specialist::OperatingBox;
use crate::track::Track;
use crate::vehicle::{self, Regime, NX};

/// A closed-loop run.
pub struct Run {
    /// One sample per control step.
    pub samples: Vec<Sample>,
    /// Blend weights per sample (`samples.len() x n_weights`, row-major; empty for physics).
    pub weights: Vec<f64>,
    /// Blend weights per sample (0 without an ensemble).
    pub n_weights: usize,
    /// The run's metrics.
    pub summary: Summary,
    /// The specialists' regimes, in weight order (empty without an ensemble).
    pub regimes: Vec<Regime>,
}

/// What the closed loop reports after every sample (progress, and samples written as they come).
pub struct Step<'a> {
    /// Samples done, of `total`.
    pub done: usize,
    /// Samples in the run.
    pub total: usize,
    /// The sample just taken, and its blend weights (empty without an ensemble).
    pub sample: &'a Sample,
    /// The blend weights of that sample (empty without an ensemble).
    pub weights: &'a [f64],
}

/// Runs the closed loop of the plant of `cfg` with `driver` at the wheel; `on_step` sees every
/// step (progress reporting, samples written as they come).
pub fn run<S: NmpcSolver>(
    cfg: &SimConfig,
    track: &Track,
    driver: &mut Driver<S>,
    mut on_step: impl FnMut(Step<'_>),
) -> Run {
    let ts = driver.controller().ocp.settings.ts;
    let v_ref = driver.controller().settings.v_ref;
    let steps = cfg.steps(ts);
    let nw = driver.weights().len();
    let scales = crate::specialist::operating_box::nominal_output_scales(&cfg.car);
    let bx = cfg.operating_box.unwrap_or_else(|| OperatingBox::for_car(&cfg.car));
    let mut plant = Plant::new(cfg, track, ts, driver.controller().u_prev());
    let mut samples = Vec::with_capacity(steps);
    let mut weights = Vec::with_capacity(steps * nw);
    let mut reports: Vec<StepReport> = Vec::with_capacity(steps);
    // the progress at every sample, for the lap times
    let mut progress_at: Vec<f64> = Vec::with_capacity(steps);
    let mut non_finite_solves = 0;
    let mut diverged = false;
    let synchronous = driver.settings().real_time.latency == Latency::None;
    let mut joint_resets: Vec<f64> = Vec::new();
    let mut estimation = EstimationErrors::default();
    for k in 0..steps {
        let t = plant.time();
        // the sensors, then the controller (the oracle is told the regime) from the measurement
        // to the command
        let m = plant.measure();
        if m.fail_solve {
            driver.inject_solver_failure();
        }
        driver.tell_regime(plant.told());
        let d = driver.step_with(t, track, &m.controller, &m.governor);
        if let Some(est) = d.estimate {
            let e: [f64; NX] = std::array::from_fn(|i| est[i] - plant.state()[i]);
            estimation.add(&e, driver.nees(plant.state()));
        }
        if d.covariance_reset {
            joint_resets.push(t);
        }
        // how well the model predicted the transition that ended here, against the plant's truth
        let pred = match (d.prediction, d.transition) {
            (Prediction::Model(p), Some((xp, up))) => {
                prediction_error(&p, &plant.true_accelerations(&xp, &up), &scales)
            }
            (Prediction::Exact, Some(_)) => 0.0,
            _ => f64::NAN,
        };
        weights.extend_from_slice(driver.weights());
        let rep = d.command;
        if d.solved {
            plant.actuate(&rep.u, d.latency_s);
        }
        // the controller prepares while the plant moves
        driver.prepare();
        let excitation = driver.excitation();
        let p = plant.advance();
        progress_at.push(p.progress);
        let z = vehicle::dynamic_input(&p.x, &rep.u);
        samples.push(Sample {
            t,
            x: p.x,
            u: if synchronous { rep.u } else { p.u_end },
            reference: rep.reference,
            cross_track: p.lateral,
            solve_ms: rep.info.time.total_s * 1e3,
            iterations: rep.info.iterations,
            qp_iterations: rep.info.qp_iterations,
            preparation_ms: rep.info.time.preparation_s * 1e3,
            status: rep.status,
            fallback: rep.fallback,
            governor: d.governor,
            prediction_error: pred,
            shifted: p.shifted,
            in_box: bx.contains(&z, 0.0),
            lin_x: rep.linearization.0,
            lin_u: rep.linearization.1,
            belief: d.belief,
            belief_grip: d.belief_grip,
            truth: [p.regime.mu, p.regime.mass, p.regime.drag],
            active: d.active,
            excitation_rank: excitation.0,
            excitation_cond: excitation.1,
            latency_ms: d.latency_s * 1e3,
            estimate: d.ekf_estimate,
            novelty: d.novelty.statistic,
            novelty_hull: d.novelty.hull_ratio,
            unexplained: d.novelty.unexplained,
            beyond: d.novelty.beyond,
            v_ref: d.v_ref,
        });
        if d.solved {
            reports.push(rep);
            if rep.status == crate::control::solver::SolveStatus::NonFinite {
                non_finite_solves += 1;
            }
        }
        let last = samples.last().expect("pushed above");
        on_step(Step { done: k + 1, total: steps, sample: last, weights: &weights[weights.len() - nw..] });
        if !plant.state().iter().all(|v| v.is_finite()) {
            diverged = true;
            break;
        }
    }
    // the summary's windows around the shift that came (none: no lap was completed)
    let resolved;
    let cfg = if cfg.objective == Objective::Race {
        resolved = SimConfig { shift: plant.shift().filter(|s| s.at.is_finite()), ..cfg.clone() };
        &resolved
    } else {
        cfg
    };
    let mut summary = summarize(cfg, track, v_ref, &samples, &weights, nw, &reports, diverged);
    summary.faults = FaultCounts {
        non_finite_solves,
        quarantined_specialists: driver.quarantined(),
        ..plant.fault_counts()
    };
    summary.real_time = Some(real_time_summary(
        &samples,
        &reports,
        driver.settings().real_time,
        driver.controller().sqp.deadline_s(),
    ));
    summary.estimation = driver.estimator_name().map(|name| {
        let mut e = estimation.summary();
        if name == "joint" {
            e.estimator = "joint".into();
            e.covariance_resets = Some(std::mem::take(&mut joint_resets));
        }
        e
    });
    summary.warnings.extend(driver.warnings().iter().cloned());
    let progress = progress_at.last().copied().unwrap_or(0.0);
    summary.progress_m = progress;
    summary.laps = progress / track.length();
    let times: Vec<f64> = samples.iter().map(|s| s.t).collect();
    summary.lap_times_s =
        super::metrics::lap_times(&times[..progress_at.len()], &progress_at, track.length());
    if cfg.objective == Objective::Race {
        summary.race =
            Some(super::metrics::RaceSummary::of(&summary.lap_times_s, summary.shift_at_s, ts, &reports));
    }
    Run { samples, weights, n_weights: nw, summary, regimes: driver.regimes().to_vec() }
}

/// The run's real-time summary from its samples, its solve reports (one per sample at which the
/// controller was free) and the solver's deadline.
fn real_time_summary(
    samples: &[Sample],
    reports: &[StepReport],
    rt: super::real_time::RealTime,
    deadline_s: Option<f64>,
) -> RealTimeSummary {
    let lat: Vec<f64> = samples.iter().map(|s| s.latency_ms).filter(|l| l.is_finite()).collect();
    let deadline_hits =
        reports.iter().filter(|r| r.status == crate::control::solver::SolveStatus::Deadline).count();
    RealTimeSummary {
        latency: rt.latency.name(),
        delay_compensation: rt.delay_compensation,
        deadline_ms: deadline_s.map(|d| d * 1e3),
        solves: reports.len(),
        busy_samples: samples.len() - reports.len(),
        max_latency_ms: lat.iter().copied().fold(0.0, f64::max),
        mean_latency_ms: lat.iter().sum::<f64>() / lat.len().max(1) as f64,
        deadline_hits,
        reproducible: rt.latency.reproducible() && deadline_hits == 0,
    }
}

/// Running sums of the estimator's errors against the truth.
#[derive(Default)]
struct EstimationErrors {
    n: usize,
    sq: [f64; NX],
    nees: f64,
}

impl EstimationErrors {
    fn add(&mut self, e: &[f64; NX], nees: f64) {
        self.n += 1;
        for i in 0..NX {
            self.sq[i] += e[i] * e[i];
        }
        self.nees += nees;
    }

    fn summary(&self) -> super::metrics::EstimationSummary {
        let n = self.n.max(1) as f64;
        let rmse = self.sq.map(|s| (s / n).sqrt());
        super::metrics::EstimationSummary {
            estimator: "ekf".into(),
            samples: self.n,
            position_rmse_m: ((self.sq[0] + self.sq[1]) / n).sqrt(),
            state_rmse: rmse,
            nees_mean: self.nees / n,
            covariance_resets: None,
        }
    }
}
