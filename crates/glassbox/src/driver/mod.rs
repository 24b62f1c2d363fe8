//! The controller of a car: everything between a measurement and a command, one type for every
//! control law the study compares, driven the same way by the simulator, a user's own loop, the
//! Python package and the C interface.
//!
//! A [`Driver`] owns the state estimator (none, the EKF, or the joint state and weight filter, which
//! the Governor re-seeds after a reset), which state the Governor and its regressors see, the
//! weight source of the solve (the Governor, the joint filter, or fixed), delay compensation, the
//! NMPC with its deadline and fallback, and the solver's and the Governor's preparation. Per sample:
//!
//! 1. [`Driver::step`] (the critical path): the estimator's feedback on the measurement, the
//!    Governor's feedback, and (when the controller is free, [`Latency`]) the solve from the
//!    estimate, or from its prediction at the time the command will reach the wheels under delay
//!    compensation; returns the command and the sample's [`DriverReport`];
//! 2. the command goes to the car;
//! 3. [`Driver::prepare`] (off the critical path, while the car moves): the estimator's
//!    prediction, the Governor's preparation of the transition that starts now, and the solver's
//!    preparation of the next solve.
//!
//! The control laws ([`Law`]): the physics NMPC at a fixed regime, the oracle (the physics NMPC at
//! the plant's true regime, which the plant tells it, [`Driver::tell_regime`]), and the ensemble
//! NMPC with the Governor (adapting, or frozen). Nothing allocates in `step` or `prepare`, and
//! nothing is printed; what happened is in the report.

pub mod actuation;
pub mod novelty;
pub mod real_time;
pub mod speed;

pub use actuation::Actuation;
pub use novelty::{Novelty, NoveltyMonitor, NoveltySettings};
pub use real_time::{Latency, RealTime};
pub use speed::{GripSpeed, SpeedCeiling, SpeedChoice};

use crate::adaptation::{AdaptiveMpc, GovernorStatus};
use crate::control::controller::{Controller, StepReport};
use crate::control::solver::{NmpcSolver, SolveInfo};
use crate::estimation::{Ekf, EkfSettings, JointEkf, JointSettings};
use crate::track::Track;
use crate::vehicle::{self, Regime, NU, NV, NX};
use serde::Serialize;

/// Who drives: the control law.
pub enum Law<S: NmpcSolver> {
    /// The physics model at a fixed regime.
    Physics(Controller<S>, Regime),
    /// The physics model at the plant's true regime, told at every sample
    /// ([`Driver::tell_regime`]): the oracle.
    Oracle(Controller<S>),
    /// The ensemble with the Governor (adapting, or frozen when `adaptation.adapt` is false).
    Adaptive(Box<AdaptiveMpc<S>>),
}

impl<S: NmpcSolver> Law<S> {
    /// The NMPC controller.
    pub fn controller(&self) -> &Controller<S> {
        match self {
            Law::Physics(c, _) | Law::Oracle(c) => c,
            Law::Adaptive(m) => &m.controller,
        }
    }

    /// The NMPC controller, mutably.
    pub fn controller_mut(&mut self) -> &mut Controller<S> {
        match self {
            Law::Physics(c, _) | Law::Oracle(c) => c,
            Law::Adaptive(m) => &mut m.controller,
        }
    }
}

/// Which state estimator a controller takes, as a user chooses it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorChoice {
    /// The joint filter on noisy measurements with the consistent Governor, else none.
    #[default]
    Auto,
    /// The controller sees the measurement (the paper's protocol).
    None,
    /// The EKF on the controller's own model.
    Ekf,
    /// The joint state and weight filter for the adaptive controller (the EKF for the others).
    Joint,
}

impl EstimatorChoice {
    /// `auto`, `none`, `ekf` or `joint`.
    pub fn name(self) -> &'static str {
        match self {
            EstimatorChoice::Auto => "auto",
            EstimatorChoice::None => "none",
            EstimatorChoice::Ekf => "ekf",
            EstimatorChoice::Joint => "joint",
        }
    }

    /// The estimator called `name`; the error lists the valid names.
    pub fn parse(name: &str) -> Result<Self, crate::Error> {
        use EstimatorChoice::*;
        [Auto, None, Ekf, Joint]
            .into_iter()
            .find(|k| k.name() == name.trim())
            .ok_or_else(|| crate::Error::unknown("estimator", name, "auto, none, ekf, joint"))
    }
}

/// What the Governor regresses on when the controller has an EKF.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GovernorInput {
    /// The raw measurement (noisy, but independent of the blend).
    #[default]
    Raw,
    /// The estimate (smooth, but partly the blend's own prediction).
    Filtered,
    /// The specialists at the estimate, the velocity changes from the measurement.
    Regressors,
}

impl GovernorInput {
    /// `raw`, `filtered` or `regressors`.
    pub fn name(self) -> &'static str {
        match self {
            GovernorInput::Raw => "raw",
            GovernorInput::Filtered => "filtered",
            GovernorInput::Regressors => "regressors",
        }
    }

    /// The input called `name`; the error lists the valid names.
    pub fn parse(name: &str) -> Result<Self, crate::Error> {
        use GovernorInput::*;
        [Raw, Filtered, Regressors]
            .into_iter()
            .find(|k| k.name() == name.trim())
            .ok_or_else(|| crate::Error::unknown("governor input", name, "raw, filtered, regressors"))
    }
}

/// The controller's settings beside its law: estimation, what the Governor sees, real time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriverSettings {
    /// Latency and delay compensation (synchronous by default).
    pub real_time: RealTime,
    /// A state estimator between the sensors and the controller (`None`: the controller sees the
    /// measurement, the paper's protocol). The Governor regresses on the raw measurement either
    /// way unless told otherwise (docs/closed-loop.md).
    pub estimator: Option<EkfSettings>,
    /// The adaptive controller's estimator in place of [`DriverSettings::estimator`] and of the
    /// Governor's weights: the joint state and weight filter (`None`: the Governor sets the
    /// weights). A frozen blend keeps its weights and the EKF.
    pub joint: Option<JointSettings>,
    /// With the EKF: the Governor regresses on the estimate instead of the raw measurement.
    pub governor_on_estimate: bool,
    /// With the EKF: the Governor evaluates the specialists at the estimate and takes the
    /// velocity changes from the raw measurement ([`crate::adaptation::Adaptation::prepare_with`]).
    pub governor_regressors_on_estimate: bool,
    /// The window test of whether the library explains the car ([`novelty`]).
    pub novelty: NoveltySettings,
    /// The tracking controller's speed ceiling from the grip it believes ([`speed`]; `None`: the
    /// reference speed as given, the paper's protocol).
    pub grip_speed: Option<GripSpeed>,
    /// Opt-in: where the library does not explain the car, plan with the best affine blend of
    /// the Governor's window (weights summing to 1, each at least `min_weight`) instead of the
    /// hull's: the model then leaves the specialists' convex hull along their own directions
    /// (`None`, the default: the hull, every model a mix of verified specialists).
    pub extrapolation: Option<Extrapolation>,
}

/// The opt-in extrapolation beyond the library's hull ([`DriverSettings::extrapolation`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Extrapolation {
    /// The lowest weight a specialist may take (negative: the blend leaves the hull).
    pub min_weight: f64,
}

impl Default for Extrapolation {
    fn default() -> Self {
        Extrapolation { min_weight: -1.0 }
    }
}

impl DriverSettings {
    /// Checks every value; the error names the setting (also after deserialising: serde checks
    /// only the types).
    pub fn validate(&self) -> Result<(), crate::Error> {
        if let Some(e) = &self.estimator {
            e.validate()?;
        }
        if let Some(j) = &self.joint {
            j.validate()?;
        }
        self.novelty.validate()?;
        if let Some(g) = &self.grip_speed {
            g.validate()?;
        }
        if let Some(e) = &self.extrapolation {
            if !(e.min_weight.is_finite() && (-10.0..=0.0).contains(&e.min_weight)) {
                return Err(crate::Error::setting("extrapolation.min_weight", e.min_weight, "in [-10, 0]"));
            }
        }
        if let Latency::Fixed(l) = self.real_time.latency {
            if !(l.is_finite() && l >= 0.0) {
                return Err(crate::Error::setting("real_time.latency", l * 1e3, "a finite latency >= 0 ms"));
            }
        }
        Ok(())
    }
}

/// The plant's regime as the oracle is told it: over the sample that ended, now, and over the
/// coming one (for the preparation of the next solve).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Told {
    /// Over the sample that ended at this measurement.
    pub last: Regime,
    /// At this measurement.
    pub now: Regime,
    /// At the next measurement.
    pub next: Regime,
}

/// What the controller's model predicted for the transition that ended at this measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Prediction {
    /// Nothing to compare (the first sample, or the Governor rejected the transition).
    None,
    /// The model's accelerations `(dvx, dvy, domega)/dt` at the transition's start.
    Model([f64; NV]),
    /// The oracle's model is the plant's: the prediction is exact by construction.
    Exact,
}

/// What one sample did.
#[derive(Clone, Copy, Debug)]
pub struct DriverReport {
    /// The command, the solve's status, info and fallback, the reference. When the controller was
    /// busy with an earlier solve, the input in force and a zero-iteration info.
    pub command: StepReport,
    /// A solve started at this sample (false: busy with an earlier one under a latency).
    pub solved: bool,
    /// When the command reaches the wheels after the measurement, s (NaN when busy).
    pub latency_s: f64,
    /// What the Governor did with the transition that ended at this measurement.
    pub governor: GovernorStatus,
    /// The model's prediction of that transition.
    pub prediction: Prediction,
    /// That transition's start as the Governor saw it: state and the input over the sample.
    pub transition: Option<([f64; NX], [f64; NU])>,
    /// The regime `(mu, mass, drag)` the controller's model stands for (the blend's implied one).
    pub belief: [f64; 3],
    /// The effective grip `mu / mass` of the model.
    pub belief_grip: f64,
    /// Specialists with a non-zero weight in the solve (0 without an ensemble).
    pub active: usize,
    /// The estimator's estimate the controller solved from (`None`: no estimator, or a non-finite
    /// estimate, when it took the measurement).
    pub estimate: Option<[f64; NX]>,
    /// The EKF's estimate as the run records it (NaN without the EKF; the joint filter records
    /// none).
    pub ekf_estimate: [f64; NX],
    /// The joint filter reset its covariance at this sample.
    pub covariance_reset: bool,
    /// Whether the library explains the car ([`novelty`]; [`Novelty::NONE`] without a Governor).
    pub novelty: Novelty,
    /// The reference speed the solve tracked, m/s (below the one asked for where the believed
    /// grip cannot carry it, [`speed`]).
    pub v_ref: f64,
}

/// The controller of a car around a control law ([module docs](self)).
pub struct Driver<S: NmpcSolver> {
    law: Law<S>,
    settings: DriverSettings,
    ekf: Option<Ekf>,
    joint: Option<JointEkf>,
    warnings: Vec<String>,
    told: Option<Told>,
    monitor: NoveltyMonitor,
    /// The speed ceiling (built at the first sample, on its track) and the speed asked for.
    ceiling: Option<SpeedCeiling>,
    v_asked: f64,
    /// The extrapolated blend's weights (opt-in), sized once.
    extrapolated: Vec<f64>,
    /// The controller's account of the input at the wheels.
    actuation: Actuation,
    /// The Governor's last transition start (state, input).
    prev: Option<([f64; NX], [f64; NU])>,
    busy_until: f64,
    last_latency: f64,
    last_report: Option<StepReport>,
    /// The model parameters handed to the estimator and the predictor.
    model: Vec<f64>,
    /// This sample, between `step` and `prepare`: its time, the Governor's state, the
    /// regressors' state, whether it solved, and its command.
    t: f64,
    x_gov: [f64; NX],
    x_reg: Option<[f64; NX]>,
    solved: bool,
    u: [f64; NU],
    excitation: (usize, f64),
}

impl<S: NmpcSolver> Driver<S> {
    /// The controller of `law` with `settings`. A joint filter the law cannot take (not adaptive,
    /// or settings the filter refuses) leaves the Governor in charge, and
    /// [`Driver::warnings`] says so.
    pub fn new(law: Law<S>, settings: DriverSettings) -> Result<Self, crate::Error> {
        settings.validate()?;
        Ok(Self::build(law, settings))
    }

    /// The physics NMPC at `regime`, synchronous, without an estimator (the default settings).
    pub fn physics(controller: Controller<S>, regime: Regime) -> Self {
        Self::build(Law::Physics(controller, regime), DriverSettings::default())
    }

    fn build(law: Law<S>, settings: DriverSettings) -> Self {
        let ocp = &law.controller().ocp;
        let ekf = settings.estimator.map(|s| Ekf::new(ocp, s));
        let mut warnings = Vec::new();
        let joint = match (&law, settings.joint) {
            (Law::Adaptive(m), Some(js)) if m.adaptation.adapt => match JointEkf::new(ocp, js, m.weights()) {
                Ok(j) => Some(j),
                Err(e) => {
                    warnings.push(format!("joint filter not used, the Governor set the weights: {e}"));
                    None
                }
            },
            _ => None,
        };
        if let Law::Adaptive(m) = &law {
            if m.adaptation.adapt && !m.adaptation.governor.window_test_on() {
                warnings.push(
                    "the library records no validation error of its specialists: the window test of whether it explains the car is off (docs/beyond-the-library.md)".into(),
                );
            }
        }
        let model = vec![0.0; ocp.np];
        let actuation = Actuation::new(law.controller().u_prev());
        let v_asked = law.controller().settings.v_ref;
        let np = ocp.np;
        Driver {
            law,
            settings,
            ekf,
            joint,
            warnings,
            told: None,
            monitor: NoveltyMonitor::new(settings.novelty),
            ceiling: None,
            v_asked,
            extrapolated: vec![0.0; np],
            actuation,
            prev: None,
            busy_until: f64::NEG_INFINITY,
            last_latency: 0.0,
            last_report: None,
            model,
            t: 0.0,
            x_gov: [0.0; NX],
            x_reg: None,
            solved: false,
            u: [0.0; NU],
            excitation: (0, f64::NAN),
        }
    }

    /// The control law.
    pub fn law(&self) -> &Law<S> {
        &self.law
    }

    /// The NMPC controller.
    pub fn controller(&self) -> &Controller<S> {
        self.law.controller()
    }

    /// The settings.
    pub fn settings(&self) -> &DriverSettings {
        &self.settings
    }

    /// What construction gave up (a joint filter not used), for the run's summary.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The estimator's name (`ekf`, `joint`; `None` without one).
    pub fn estimator_name(&self) -> Option<&'static str> {
        if self.joint.is_some() {
            Some("joint")
        } else if self.ekf.is_some() {
            Some("ekf")
        } else {
            None
        }
    }

    /// The blend weights of the last solve (empty without an ensemble).
    pub fn weights(&self) -> &[f64] {
        match &self.law {
            Law::Adaptive(m) => m.weights(),
            _ => &[],
        }
    }

    /// The specialists' regimes, in weight order (empty without an ensemble).
    pub fn regimes(&self) -> &[Regime] {
        match &self.law {
            Law::Adaptive(m) => m.regimes(),
            _ => &[],
        }
    }

    /// Specialists taken out of the blend for non-finite plans.
    pub fn quarantined(&self) -> usize {
        match &self.law {
            Law::Adaptive(m) => m.adaptation.quarantined().iter().filter(|q| **q).count(),
            _ => 0,
        }
    }

    /// The Governor's excitation after the last preparation: the directions its window separates
    /// and the condition number (`(0, NaN)` without a Governor).
    pub fn excitation(&self) -> (usize, f64) {
        self.excitation
    }

    /// The normalised estimation error squared of the current estimate against `truth` (a
    /// simulator's diagnostic; NaN without an estimator).
    pub fn nees(&self, truth: &[f64; NX]) -> f64 {
        if let Some(j) = &self.joint {
            crate::estimation::nees(&j.state(), &j.state_covariance(), truth)
        } else if let Some(f) = &self.ekf {
            crate::estimation::nees(f.estimate(), f.covariance(), truth)
        } else {
            f64::NAN
        }
    }

    /// Tells the oracle the plant's regime (ignored by the other laws).
    pub fn tell_regime(&mut self, told: Told) {
        self.told = Some(told);
    }

    /// Makes the next solve fail (a test of the fallback).
    pub fn inject_solver_failure(&mut self) {
        self.law.controller_mut().inject_failure = true;
    }

    /// One sample at time `t` with the measurement `y` (the Governor and the controller see the
    /// same).
    pub fn step(&mut self, t: f64, track: &Track, y: &[f64; NX]) -> DriverReport {
        self.step_with(t, track, y, y)
    }

    /// One sample at time `t` where the controller sees `y_ctrl` and the Governor `y_gov` (e.g. a
    /// noise-free state for the controller and a noisy one for the Governor, Tier 2's `governor`
    /// target). Follow it by [`Driver::prepare`] once the command is sent.
    pub fn step_with(
        &mut self,
        t: f64,
        track: &Track,
        y_ctrl: &[f64; NX],
        y_gov: &[f64; NX],
    ) -> DriverReport {
        let ts = self.law.controller().ocp.settings.ts;
        let (mut x_ctrl, mut x_gov) = (*y_ctrl, *y_gov);
        let mut estimate = None;
        let mut covariance_reset = false;
        self.x_reg = None;
        // the estimator: predict over the last sample with the controller's model, correct by the
        // measurement; the controller solves from the estimate
        if let Some(j) = &mut self.joint {
            // the feedback: its prediction was prepared at the end of the last sample
            let before = j.resets;
            j.feedback(&x_ctrl);
            covariance_reset = j.resets > before;
            // after a reset the Governor's window, which reacts within it, re-seeds the weights
            if j.reacquiring() {
                if let Law::Adaptive(m) = &self.law {
                    j.reseed_weights(m.adaptation.weights());
                }
            }
            let est = j.state();
            if est.iter().all(|v| v.is_finite()) {
                x_ctrl = est;
                estimate = Some(est);
            }
        } else if let Some(f) = &mut self.ekf {
            let u_last = self.prev.map_or(self.actuation.u, |(_, u)| u);
            match &self.law {
                Law::Physics(_, r) => self.model.copy_from_slice(&[r.mu, r.mass, r.drag]),
                Law::Oracle(_) => {
                    let r = self.told.map_or(Regime::NOMINAL, |t| t.last);
                    self.model.copy_from_slice(&[r.mu, r.mass, r.drag]);
                }
                Law::Adaptive(m) => self.model.copy_from_slice(m.weights()),
            }
            f.step(&self.law.controller().ocp, &u_last, &self.model, &x_ctrl);
            let est = *f.estimate();
            if est.iter().all(|v| v.is_finite()) {
                x_ctrl = est;
                self.x_reg = self.settings.governor_regressors_on_estimate.then_some(est);
                if self.settings.governor_on_estimate {
                    x_gov = est;
                }
                estimate = Some(est);
            }
        }
        let ekf_estimate = self.ekf.as_ref().map_or([f64::NAN; NX], |f| *f.estimate());
        // an input due by now has reached the wheels (a latency that is a multiple of Ts)
        self.actuation.arrive(t, ts);
        let rt = self.settings.real_time;
        let synchronous = rt.latency == Latency::None;
        let free = synchronous || self.busy_until <= t + 1e-9 * ts;
        // what the controller solves from: the measurement, or (delay compensation) its
        // prediction at the time the input will reach the plant, under the input in force until then
        let horizon = match rt.latency {
            Latency::Fixed(l) => l,
            Latency::Measured => self.last_latency,
            Latency::None => 0.0,
        };
        let compensate = rt.delay_compensation && horizon > 0.0 && x_ctrl.iter().all(|v| v.is_finite());
        let u_in_force = self.actuation.u;
        let physics_step = |ctrl: &mut Controller<S>, r: &Regime| {
            let p = [r.mu, r.mass, r.drag];
            let x0 = if compensate { ctrl.predict(&x_ctrl, &u_in_force, &p, horizon) } else { x_ctrl };
            ctrl.step(track, &x0, &p)
        };
        let fixed = |r: &Regime| ([r.mu, r.mass, r.drag], r.mu / r.mass);
        if let (Some(g), None) = (self.settings.grip_speed, &self.ceiling) {
            self.ceiling = Some(SpeedCeiling::new(g, &self.law.controller().ocp.car, track));
        }
        let (ceiling, v_asked) = (&mut self.ceiling, self.v_asked);
        // the speed the believed grip carries, as the reference's ceiling
        let mut limit = move |ctrl: &mut Controller<S>, grip: f64, unexplained: bool| {
            if let Some(c) = ceiling.as_mut() {
                ctrl.settings.v_ref = v_asked.min(c.update(grip, unexplained, ts));
            }
        };
        let transition = self.prev;
        let mut governor = GovernorStatus::Idle;
        let mut prediction = Prediction::None;
        let mut novelty = Novelty::NONE;
        let started = std::time::Instant::now();
        let (solved, (belief, belief_grip), active) = match &mut self.law {
            // the physics controllers at a regime: solve (from the prediction when compensating)
            Law::Physics(ctrl, r) => {
                if let Some((xp, up)) = transition {
                    let z = vehicle::dynamic_input(&xp, &up);
                    prediction = Prediction::Model(vehicle::accelerations(&ctrl.ocp.car, r, &z));
                }
                let r = *r;
                limit(ctrl, r.mu / r.mass, false);
                (free.then(|| physics_step(ctrl, &r)), fixed(&r), 0)
            }
            Law::Oracle(ctrl) => {
                if transition.is_some() {
                    prediction = Prediction::Exact;
                }
                let now = self.told.map_or(Regime::NOMINAL, |t| t.now);
                limit(ctrl, now.mu / now.mass, false);
                (free.then(|| physics_step(ctrl, &now)), fixed(&now), 0)
            }
            Law::Adaptive(m) => {
                // the Governor runs at every sample; the solver when it is free
                let (status, predicted) = m.feedback(&x_gov);
                governor = status;
                if m.adaptation.adapt {
                    let fit = m.adaptation.governor.window_fit();
                    let unexplained = self.monitor.update(&fit);
                    novelty = Novelty {
                        statistic: self.monitor.statistic(&fit),
                        hull_ratio: fit.ratio(),
                        unexplained,
                        ..Novelty::NONE
                    };
                    if unexplained {
                        (novelty.beyond, novelty.beyond_grip) =
                            Regime::implied(m.adaptation.governor.affine_weights(), m.regimes());
                    }
                }
                if let (Some(p), Some(_)) = (predicted, transition) {
                    prediction = Prediction::Model(p);
                }
                // the grip believed: the blend's, or where the data point beyond the hull, less
                let (_, mut grip) = Regime::implied(m.adaptation.weights(), m.regimes());
                let beyond =
                    (novelty.unexplained && novelty.beyond_grip > 0.0).then_some(novelty.beyond_grip);
                if let Some(b) = beyond {
                    grip = grip.min(b);
                }
                limit(&mut m.controller, grip, novelty.unexplained);
                // the racer's friction limit: where the data point below the blend's grip, theirs
                m.controller.sqp.cap_grip(beyond);
                let joint = &self.joint;
                let model = &mut self.model;
                // the opt-in extrapolation: the affine blend, clipped below and renormalised
                let extrapolate = match self.settings.extrapolation {
                    Some(e) if novelty.unexplained => {
                        let w = &mut self.extrapolated;
                        w.copy_from_slice(m.adaptation.governor.affine_weights());
                        for v in w.iter_mut() {
                            *v = v.max(e.min_weight);
                        }
                        let sum: f64 = w.iter().sum();
                        let ok = sum > 0.0 && w.iter().all(|v| v.is_finite());
                        if ok {
                            w.iter_mut().for_each(|v| *v /= sum);
                        }
                        ok
                    }
                    _ => false,
                };
                let extrapolated = &self.extrapolated;
                let rep = free.then(|| {
                    let x0 = if compensate {
                        model.copy_from_slice(m.adaptation.weights());
                        m.controller.predict(&x_ctrl, &u_in_force, model, horizon)
                    } else {
                        x_ctrl
                    };
                    match joint {
                        _ if extrapolate => m.solve_with_weights(track, &x0, extrapolated).0,
                        Some(j) => m.solve_with_weights(track, &x0, j.weights()).0,
                        None => m.solve(track, &x0).0,
                    }
                });
                let active = m.weights().iter().filter(|w| **w != 0.0).count();
                (rep, m.implied_regime(), active)
            }
        };
        // when this sample's command reaches the wheels
        let latency_s = match (solved.is_some(), rt.latency) {
            (false, _) => f64::NAN,
            (true, Latency::None) => 0.0,
            (true, Latency::Fixed(l)) => l,
            (true, Latency::Measured) => started.elapsed().as_secs_f64(),
        };
        let command = match solved {
            Some(r) => {
                self.actuation.send(t, latency_s, r.u);
                if latency_s > 0.0 {
                    self.busy_until = t + latency_s;
                    self.last_latency = latency_s;
                }
                self.last_report = Some(r);
                r
            }
            None => {
                // busy: the first sample is always free, so there is a last report
                let mut r = self.last_report.unwrap_or_else(|| StepReport::held(self.actuation.u));
                r.info = SolveInfo::start();
                r.u = self.actuation.u;
                r
            }
        };
        self.t = t;
        self.x_gov = x_gov;
        self.solved = solved.is_some();
        self.u = command.u;
        let v_ref = self.law.controller().settings.v_ref;
        DriverReport {
            command,
            solved: self.solved,
            latency_s,
            governor,
            prediction,
            transition,
            belief,
            belief_grip,
            active,
            estimate,
            ekf_estimate,
            covariance_reset,
            novelty,
            v_ref,
        }
    }

    /// The preparation after the sample's command went out, while the car moves: the solver's
    /// preparation of the next solve, the estimator's prediction, and the Governor's preparation
    /// of the transition that starts now, under the input the wheels see over the coming sample
    /// (the time average of the held and the arriving one under a latency).
    pub fn prepare(&mut self) {
        let ts = self.law.controller().ocp.settings.ts;
        let t = self.t;
        let synchronous = self.settings.real_time.latency == Latency::None;
        if self.solved {
            match &mut self.law {
                Law::Physics(ctrl, r) => ctrl.prepare(&[r.mu, r.mass, r.drag]),
                Law::Oracle(ctrl) => {
                    let r = self.told.map_or(Regime::NOMINAL, |t| t.next);
                    ctrl.prepare(&[r.mu, r.mass, r.drag]);
                }
                Law::Adaptive(_) => {}
            }
        }
        let u_gov = if synchronous { self.u } else { self.actuation.mean(t, ts) };
        if let Law::Adaptive(m) = &mut self.law {
            if let Some(j) = &mut self.joint {
                // the joint filter's preparation: its prediction under the input now applied
                j.prepare(&m.controller.ocp, &u_gov);
            }
            match self.x_reg.take() {
                Some(xr) => m.prepare_with(&self.x_gov, &xr, &u_gov),
                None => m.prepare(&self.x_gov, &u_gov),
            }
            self.excitation = m.adaptation.governor.excitation();
        }
        self.prev = Some((self.x_gov, u_gov));
        self.actuation.end_sample(t, ts);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_round_trip_through_json_and_refuse_unknown_fields() {
        let s = DriverSettings {
            real_time: RealTime { latency: Latency::Fixed(0.03), delay_compensation: true },
            estimator: Some(EkfSettings::with_measurement_sigma(0.05)),
            joint: Some(JointSettings::with_measurement_sigma(0.05)),
            governor_on_estimate: false,
            governor_regressors_on_estimate: true,
            novelty: NoveltySettings { raise: 5.0, ..Default::default() },
            grip_speed: Some(GripSpeed::default()),
            extrapolation: Some(Extrapolation { min_weight: -0.5 }),
        };
        let json = serde_json::to_string(&s).unwrap();
        let back: DriverSettings = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
        back.validate().unwrap();
        assert_eq!(serde_json::from_str::<DriverSettings>("{}").unwrap(), DriverSettings::default());
        assert!(serde_json::from_str::<DriverSettings>(r#"{"estimater": null}"#).is_err());
        // a bad value is found by validate, by name
        let bad =
            DriverSettings { real_time: RealTime { latency: Latency::Fixed(-1.0), ..s.real_time }, ..s };
        assert!(bad.validate().unwrap_err().to_string().contains("real_time.latency"));
    }
}
