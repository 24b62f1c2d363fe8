//! Closed-loop simulation: synchronous by default (the plant waits for the controller, the paper's
//! protocol), or with a latency ([`super::real_time`]: the plant moves on while the controller
//! computes).
//!
//! The plant is the ground-truth single-track model at the plant's regime, integrated with RKF45
//! (or RK4 with sub-steps) over each sample with the input held. The regime may switch once
//! ([`Shift`](super::Shift)); measurements may carry Gaussian noise
//! ([`MeasurementNoise`](super::MeasurementNoise)).
//!
//! Every sample: measure (with noise and faults), filter (with an estimator,
//! [`crate::estimation`]), let the [`Driver`] act on the estimate (the adaptive one through
//! [`AdaptiveMpc`]'s feedback, solve and preparation, the solve only when the controller is free),
//! apply (at once, or when the latency has passed), integrate. The metrics are taken on the true
//! state ([`super::metrics`]).

use super::faults::FaultCounts;
use super::metrics::{prediction_error, summarize, Summary};
use super::plant::{add_noise, start_state, SimConfig};
use super::real_time::{Latency, RealTimeSummary};
use super::record::Sample;
use crate::adaptation::{AdaptiveMpc, GovernorStatus};
use crate::control::controller::{Controller, StepReport};
use crate::control::mpcc::Objective;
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
    let bx = cfg.operating_box.unwrap_or_else(|| OperatingBox::for_car(&cfg.car));
    let mut rng = Rng::new(cfg.noise.map_or(0, |n| n.seed));
    let mut x = start_state(track, cfg.v0);
    let mut samples = Vec::with_capacity(steps);
    let mut weights = Vec::with_capacity(steps * nw);
    let mut reports: Vec<StepReport> = Vec::with_capacity(steps);
    let (mut progress, mut last_s, mut s_true) = (0.0, None::<f64>, None::<f64>);
    // the progress at every sample, for the lap times
    let mut progress_at: Vec<f64> = Vec::with_capacity(steps);
    let mut prev: Option<([f64; NX], [f64; NU])> = None; // the Governor's last measurement and input
    let faulty = cfg.faults.any();
    let mut frng = Rng::new(cfg.faults.seed ^ 0xfa17_5eed);
    let mut counts = FaultCounts::default();
    let mut last_meas = (x, x);
    let mut delayed: Option<[f64; NU]> = None;
    let mut diverged = false;
    // real time: the input at the plant, the one on its way and when it arrives, when the
    // controller is free again, the last solve's latency and report
    let rt = cfg.real_time;
    let synchronous = rt.latency == Latency::None;
    let mut u_plant = driver.controller().u_prev();
    let mut pending: Option<(f64, [f64; NU])> = None;
    let mut busy_until = f64::NEG_INFINITY;
    let mut last_latency = 0.0;
    let mut last_report: Option<StepReport> = None;
    let mut ekf = cfg.estimator.map(|s| crate::estimation::Ekf::new(&driver.controller().ocp, s));
    let mut model = vec![0.0; driver.controller().ocp.np];
    // the adaptive controller's joint state and weight filter (in place of the EKF and of the
    // Governor's weights), starting at the blend the Governor starts from; a frozen blend keeps
    // its weights and the EKF (settings the filter refuses leave the Governor in charge, and the
    // summary says so)
    let (mut joint, joint_error) = match (&*driver, cfg.joint) {
        (Driver::Adaptive(m), Some(js)) if m.adaptation.adapt => {
            match crate::estimation::JointEkf::new(&m.controller.ocp, js, m.weights()) {
                Ok(j) => (Some(j), None),
                Err(e) => (None, Some(format!("joint filter not used, the Governor set the weights: {e}"))),
            }
        }
        _ => (None, None),
    };
    let mut joint_resets: Vec<f64> = Vec::new();
    // the shift in force: at its time, or (racing) when the first lap is completed
    let mut shift = match cfg.shift {
        Some(sh) if cfg.objective == Objective::Race => Some(super::Shift { at: f64::INFINITY, ..sh }),
        other => other,
    };
    let mut estimation = EstimationErrors::default();
    // the estimate the Governor's regressors are evaluated at, this sample (see SimConfig)
    let mut x_reg: Option<[f64; NX]> = None;
    for k in 0..steps {
        let t = k as f64 * ts;
        let regime = cfg.regime_with(shift, t);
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
        // the estimator: predict over the last sample with the controller's model, correct by the
        // measurement; the controller solves from the estimate
        if let Some(j) = &mut joint {
            // the feedback: its prediction was prepared at the end of the last sample
            let before = j.resets;
            j.feedback(&x_ctrl);
            if j.resets > before {
                joint_resets.push(t);
            }
            // after a reset the Governor's window, which reacts within it, re-seeds the weights
            if j.reacquiring() {
                if let Driver::Adaptive(m) = &*driver {
                    j.reseed_weights(m.adaptation.weights());
                }
            }
            let est = j.state();
            if est.iter().all(|v| v.is_finite()) {
                x_ctrl = est;
                let e: [f64; NX] = std::array::from_fn(|i| est[i] - x[i]);
                estimation.add(&e, crate::estimation::nees(&est, &j.state_covariance(), &x));
            }
        } else if let Some(f) = &mut ekf {
            let u_last = prev.map_or(u_plant, |(_, u)| u);
            match &*driver {
                Driver::Physics(_, r) => model.copy_from_slice(&[r.mu, r.mass, r.drag]),
                Driver::Oracle(_) => {
                    let r = cfg.regime_with(shift, t - ts);
                    model.copy_from_slice(&[r.mu, r.mass, r.drag]);
                }
                Driver::Adaptive(m) => model.copy_from_slice(m.weights()),
            }
            f.step(&driver.controller().ocp, &u_last, &model, &x_ctrl);
            let est = *f.estimate();
            if est.iter().all(|v| v.is_finite()) {
                x_ctrl = est;
                x_reg = cfg.governor_regressors_on_estimate.then_some(est);
                if cfg.governor_on_estimate {
                    x_gov = est;
                }
                let e: [f64; NX] = std::array::from_fn(|i| est[i] - x[i]);
                estimation.add(&e, crate::estimation::nees(&est, f.covariance(), &x));
            }
        }
        // the driver sees the measurement, solves (when it is free) and applies
        let mut status = GovernorStatus::Idle;
        let mut pred = f64::NAN;
        let truth = |prev: &Option<([f64; NX], [f64; NU])>| {
            prev.map(|(xp, up)| {
                let z = vehicle::dynamic_input(&xp, &up);
                (z, vehicle::accelerations(&cfg.car, &cfg.regime_with(shift, t - ts), &z))
            })
        };
        let fixed = |r: &Regime| ([r.mu, r.mass, r.drag], r.mu / r.mass);
        let mut excitation = (0, f64::NAN);
        // an input due by now has reached the plant (a latency that is a multiple of Ts)
        if let Some((ta, un)) = pending {
            if ta <= t + 1e-9 * ts {
                u_plant = un;
                pending = None;
            }
        }
        let free = synchronous || busy_until <= t + 1e-9 * ts;
        // what the controller solves from: the measurement, or (delay compensation) its
        // prediction at the time the input will reach the plant, under the input in force until then
        let horizon = match rt.latency {
            Latency::Fixed(l) => l,
            Latency::Measured => last_latency,
            Latency::None => 0.0,
        };
        let compensate = rt.delay_compensation && horizon > 0.0 && x_ctrl.iter().all(|v| v.is_finite());
        let physics_step = |ctrl: &mut Controller<S>, r: &Regime| {
            let p = [r.mu, r.mass, r.drag];
            let x0 = if compensate { ctrl.predict(&x_ctrl, &u_plant, &p, horizon) } else { x_ctrl };
            ctrl.step(track, &x0, &p)
        };
        let started = std::time::Instant::now();
        let (solved, (belief, belief_grip), active) = match driver {
            // the physics controllers at a regime: solve (from the prediction when compensating)
            Driver::Physics(ctrl, r) => {
                if let Some((z, truth)) = truth(&prev) {
                    pred = prediction_error(&vehicle::accelerations(&cfg.car, r, &z), &truth, &scales);
                }
                (free.then(|| physics_step(ctrl, r)), fixed(r), 0)
            }
            Driver::Oracle(ctrl) => {
                if prev.is_some() {
                    pred = 0.0;
                }
                (free.then(|| physics_step(ctrl, &regime)), fixed(&regime), 0)
            }
            Driver::Adaptive(m) => {
                // the Governor runs at every sample; the solver when it is free
                let (governor, predicted) = m.feedback(&x_gov);
                status = governor;
                if let (Some(p), Some((_, truth))) = (predicted, truth(&prev)) {
                    pred = prediction_error(&p, &truth, &scales);
                }
                let rep = free.then(|| {
                    let x0 = if compensate {
                        model.copy_from_slice(m.adaptation.weights());
                        m.controller.predict(&x_ctrl, &u_plant, &model, horizon)
                    } else {
                        x_ctrl
                    };
                    match &joint {
                        Some(j) => m.solve_with_weights(track, &x0, j.weights()).0,
                        None => m.solve(track, &x0).0,
                    }
                });
                weights.extend_from_slice(m.weights());
                let active = m.weights().iter().filter(|w| **w != 0.0).count();
                (rep, m.implied_regime(), active)
            }
        };
        // when this sample's input reaches the plant
        let latency = match (solved.is_some(), rt.latency) {
            (false, _) => f64::NAN,
            (true, Latency::None) => 0.0,
            (true, Latency::Fixed(l)) => l,
            (true, Latency::Measured) => started.elapsed().as_secs_f64(),
        };
        // the physics racers' preparation of the next solve (the adaptive one's follows the
        // Governor's, below; the tracking solvers have none)
        if solved.is_some() {
            match &mut *driver {
                Driver::Physics(ctrl, r) => ctrl.prepare(&[r.mu, r.mass, r.drag]),
                Driver::Oracle(ctrl) => {
                    let r = cfg.regime_with(shift, t + ts);
                    ctrl.prepare(&[r.mu, r.mass, r.drag]);
                }
                Driver::Adaptive(_) => {}
            }
        }
        let rep = match solved {
            Some(r) => {
                // the input that is sent (one sample late with an actuator-delay fault)
                let u = if cfg.faults.actuator_delay {
                    counts.delayed_inputs += 1;
                    delayed.replace(r.u).unwrap_or(r.u)
                } else {
                    r.u
                };
                if latency > 0.0 {
                    pending = Some((t + latency, u));
                    busy_until = t + latency;
                    last_latency = latency;
                } else {
                    u_plant = u;
                }
                last_report = Some(r);
                r
            }
            None => {
                let mut r = last_report.expect("the controller is free at the first sample");
                r.info = crate::control::solver::SolveInfo::start();
                r.u = u_plant;
                r
            }
        };
        // the inputs over [t, t + Ts): the held one until the pending one arrives
        let switch =
            pending.filter(|(ta, _)| *ta < t + ts * (1.0 - 1e-9)).map(|(ta, u)| ((ta - t).max(0.0), u));
        let u_gov = if synchronous {
            rep.u
        } else {
            match switch {
                Some((tau, un)) => std::array::from_fn(|i| (tau * u_plant[i] + (ts - tau) * un[i]) / ts),
                None => u_plant,
            }
        };
        if let Driver::Adaptive(m) = driver {
            if let Some(j) = &mut joint {
                // the joint filter's preparation: its prediction under the input now applied
                j.prepare(&m.controller.ocp, &u_gov);
            }
            match x_reg.take() {
                Some(xr) => m.prepare_with(&x_gov, &xr, &u_gov),
                None => m.prepare(&x_gov, &u_gov),
            }
            excitation = m.adaptation.governor.excitation();
        }
        prev = Some((x_gov, u_gov));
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
        progress_at.push(progress);
        if let Some(sh) = &mut shift {
            if sh.at == f64::INFINITY && progress >= track.length() {
                sh.at = t + ts;
            }
        }
        let z = vehicle::dynamic_input(&x, &rep.u);
        let u_end = switch.map_or(u_plant, |(_, un)| un);
        samples.push(Sample {
            t,
            x,
            u: if synchronous { rep.u } else { u_end },
            reference: rep.reference,
            cross_track: pr.lateral,
            solve_ms: rep.info.time.total_s * 1e3,
            iterations: rep.info.iterations,
            qp_iterations: rep.info.qp_iterations,
            preparation_ms: rep.info.time.preparation_s * 1e3,
            status: rep.status,
            fallback: rep.fallback,
            governor: status,
            prediction_error: pred,
            shifted: shift.is_some_and(|s| t >= s.at),
            in_box: bx.contains(&z, 0.0),
            lin_x: rep.linearization.0,
            lin_u: rep.linearization.1,
            belief,
            belief_grip,
            truth: [regime.mu, regime.mass, regime.drag],
            active,
            excitation_rank: excitation.0,
            excitation_cond: excitation.1,
            latency_ms: latency * 1e3,
            estimate: ekf.as_ref().map_or([f64::NAN; NX], |f| *f.estimate()),
        });
        if solved.is_some() {
            reports.push(rep);
            if rep.status == crate::control::solver::SolveStatus::NonFinite {
                counts.non_finite_solves += 1;
            }
        }
        // the plant moves over the sample: the held input, then the new one when it arrives
        let f = |u: [f64; NU]| move |x: &[f64; NX]| vehicle::derivative(&cfg.car, &regime, x, &u);
        if synchronous {
            x = cfg.integrator.step(f(u_plant), &x, ts);
        } else {
            match switch {
                Some((tau, un)) => {
                    if tau > 0.0 {
                        x = cfg.integrator.step(f(u_plant), &x, tau);
                    }
                    u_plant = un;
                    pending = None;
                    x = cfg.integrator.step(f(u_plant), &x, ts - tau);
                }
                None => x = cfg.integrator.step(f(u_plant), &x, ts),
            }
        }
        let last = samples.last().expect("pushed above");
        on_step(Step { done: k + 1, total: steps, sample: last, weights: &weights[weights.len() - nw..] });
        if !x.iter().all(|v| v.is_finite()) {
            diverged = true;
            break;
        }
    }
    // the summary's windows around the shift that came (none: no lap was completed)
    let resolved;
    let cfg = if cfg.objective == Objective::Race {
        resolved = SimConfig { shift: shift.filter(|s| s.at.is_finite()), ..cfg.clone() };
        &resolved
    } else {
        cfg
    };
    let mut summary = summarize(cfg, track, v_ref, &samples, &weights, nw, &reports, diverged);
    if let Driver::Adaptive(m) = driver {
        counts.quarantined_specialists = m.adaptation.quarantined().iter().filter(|q| **q).count();
    }
    summary.faults = counts;
    summary.real_time = Some(real_time_summary(&samples, &reports, rt, driver.controller().sqp.deadline_s()));
    summary.estimation = (ekf.is_some() || joint.is_some()).then(|| {
        let mut e = estimation.summary();
        if joint.is_some() {
            e.estimator = "joint".into();
            e.covariance_resets = Some(std::mem::take(&mut joint_resets));
        }
        e
    });
    summary.warnings.extend(joint_error);
    summary.progress_m = progress;
    summary.laps = progress / track.length();
    let times: Vec<f64> = samples.iter().map(|s| s.t).collect();
    summary.lap_times_s =
        super::metrics::lap_times(&times[..progress_at.len()], &progress_at, track.length());
    if cfg.objective == Objective::Race {
        summary.race =
            Some(super::metrics::RaceSummary::of(&summary.lap_times_s, summary.shift_at_s, ts, &reports));
    }
    let regimes = match driver {
        Driver::Adaptive(m) => m.regimes().to_vec(),
        _ => Vec::new(),
    };
    Run { samples, weights, n_weights: nw, summary, regimes }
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
