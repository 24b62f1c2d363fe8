//! Synchronous closed-loop simulation: the plant waits for the controller.
//!
//! The plant is the ground-truth single-track model at the plant's regime, integrated with RKF45
//! (or RK4 with sub-steps) over each sample with the input held. The regime may switch once
//! ([`Shift`](super::Shift)); measurements may carry Gaussian noise
//! ([`MeasurementNoise`](super::MeasurementNoise)).
//!
//! Every sample: measure (with noise and faults), let the [`Driver`] act on the measurement (the
//! adaptive one through [`AdaptiveMpc::step_with`]: Governor feedback, solve, preparation), apply,
//! integrate. The metrics are taken on the true state ([`super::metrics`]).

use super::faults::FaultCounts;
use super::metrics::{prediction_error, summarize, Summary};
use super::plant::{add_noise, start_state, SimConfig};
use super::record::Sample;
use crate::adaptation::{AdaptiveMpc, GovernorStatus};
use crate::control::controller::{Controller, StepReport};
use crate::control::solver::NmpcSolver;
use crate::specialist::NoiseTarget;
use crate::specialist::OperatingBox;
use crate::track::Track;
use crate::util::rng::Rng;
use crate::vehicle::{self, Regime, NU, NX};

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
        let fixed = |r: &Regime| ([r.mu, r.mass, r.drag], r.mu / r.mass);
        let mut excitation = (0, f64::NAN);
        let (rep, (belief, belief_grip), active) = match driver {
            Driver::Physics(ctrl, r) => {
                if let Some((z, truth)) = truth(&prev) {
                    pred = prediction_error(&vehicle::accelerations(&cfg.car, r, &z), &truth, &scales);
                }
                (ctrl.step(track, &x_ctrl, &[r.mu, r.mass, r.drag]), fixed(r), 0)
            }
            Driver::Oracle(ctrl) => {
                if prev.is_some() {
                    pred = 0.0;
                }
                (ctrl.step(track, &x_ctrl, &[regime.mu, regime.mass, regime.drag]), fixed(&regime), 0)
            }
            Driver::Adaptive(m) => {
                let st = m.step_with(track, &x_ctrl, &x_gov);
                status = st.governor;
                if let (Some(p), Some((_, truth))) = (st.predicted, truth(&prev)) {
                    pred = prediction_error(&p, &truth, &scales);
                }
                weights.extend_from_slice(m.weights());
                let active = m.weights().iter().filter(|w| **w != 0.0).count();
                excitation = m.adaptation.governor.excitation();
                (st.report, m.implied_regime(), active)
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
            belief,
            belief_grip,
            truth: [regime.mu, regime.mass, regime.drag],
            active,
            excitation_rank: excitation.0,
            excitation_cond: excitation.1,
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
    let regimes = match driver {
        Driver::Adaptive(m) => m.regimes().to_vec(),
        _ => Vec::new(),
    };
    Run { samples, weights, n_weights: nw, summary, regimes }
}
