//! The adaptive closed loop as an experiment: a scenario (the plant's regime shift), a tier of
//! specialists and a controller, run on a track (DESIGN 2.7).
//!
//! Controllers ([`ControllerKind`]):
//! * `adaptive`: the ensemble NMPC with the Governor on;
//! * `frozen`: the same ensemble with the weights frozen at the Governor's estimate on nominal
//!   driving (the paper's baseline), made before the run by a nominal warm-up;
//! * `physics`: the physics NMPC at the nominal regime (what a non-adaptive user has);
//! * `oracle`: the physics NMPC at the plant's true regime, switched at the shift (the ceiling).
//!
//! Scenarios ([`Scenario`]): `wet` (mu 1 -> 0.5), `fleet` (mu 0.5, mass 1.2, drag 1.4),
//! `nominal` (no shift) and `grip` (mu 1 -> 1.25). The plant starts at the nominal regime on the
//! centre line at `v_ref`, and switches at `shift_at`.
//!
//! Defaults (docs/closed-loop.md): `v_ref` = 1.0 m/s for the 1:43 car (2.5 m/s for f1tenth), the
//! shift after one lap at `v_ref` and one more lap after it, so that the pre- and post-shift
//! windows cover the same track. At 1.5 m/s the physics NMPC that knows `mu = 0.5` spins out in the
//! 0.2 m hairpins (they need ~11 m/s^2 of lateral acceleration; the wet tyres give ~4.5); at 1.0
//! m/s it holds both tracks in every scenario.

use crate::adaptation::governor::{GovernorKind, GovernorSettings};
use crate::adaptation::{self, Adaptation, AdaptiveMpc};
use crate::control::controller::{Controller, MpcSettings};
use crate::control::factory::{BoxedSolver, QpKind, SolverKind, SolverSpec};
use crate::control::ocp::{Ocp, OcpSettings};
use crate::driver::{Driver, DriverSettings, EstimatorChoice, GovernorInput, Law};
use crate::simulation::{self, Condition, MeasurementNoise, Plant, Run, Shift, SimConfig};
use crate::specialist::tier::{SpecialistSet, Tier};
use crate::specialist::NoiseSpec;
use crate::track::Track;
use crate::vehicle::{CarParams, Integrator, Regime};
use serde::Serialize;

/// Which controller drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// The ensemble with the Governor on.
    Adaptive,
    /// The ensemble with the weights frozen at their nominal estimate.
    Frozen,
    /// The physics model at the nominal regime.
    Physics,
    /// The physics model at the plant's true regime.
    Oracle,
}

impl ControllerKind {
    /// Parses `adaptive`, `frozen`, `physics` or `oracle`.
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        match text.trim() {
            "adaptive" => Ok(Self::Adaptive),
            "frozen" => Ok(Self::Frozen),
            "physics" => Ok(Self::Physics),
            "oracle" => Ok(Self::Oracle),
            other => Err(crate::Error::unknown("controller", other, "adaptive, frozen, physics, oracle")),
        }
    }

    /// The name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Adaptive => "adaptive",
            Self::Frozen => "frozen",
            Self::Physics => "physics",
            Self::Oracle => "oracle",
        }
    }

    /// Whether it drives with the ensemble of specialists.
    pub fn uses_ensemble(self) -> bool {
        matches!(self, Self::Adaptive | Self::Frozen)
    }
}

/// The plant's regime shift: a named one of the study, or any [`Condition`] (a step to any
/// regime, a ramp, a patch of the track, a tyre). Written in files and on the command line by its
/// name (`wet`, `mu=0.35,mass=1.3`, `ramp:mu=1->0.4:5`, `patch:mu=0.5:s=6..11`), which is also how
/// it is serialised.
#[derive(Clone, Copy, Debug)]
pub enum Scenario {
    /// Friction 1 -> 0.5.
    Wet,
    /// Friction 0.5, mass 1.2, drag 1.4.
    Fleet,
    /// No shift.
    Nominal,
    /// Friction 1 -> 1.25.
    Grip,
    /// Any other condition ([`crate::simulation::conditions`]).
    Condition(Condition),
}

impl Scenario {
    /// The named scenarios, in the study's order.
    pub const NAMED: [Scenario; 4] = [Scenario::Wet, Scenario::Fleet, Scenario::Nominal, Scenario::Grip];

    /// Parses `wet`, `fleet`, `nominal`, `grip`, or a condition ([`Condition::parse`]: any text
    /// with `=` in it).
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        let text = text.trim();
        if let Some(s) = Self::NAMED.into_iter().find(|s| s.name() == text) {
            return Ok(s);
        }
        if text.contains('=') {
            return Condition::parse(text).map(Self::Condition);
        }
        Err(crate::Error::unknown(
            "scenario",
            text,
            "wet, fleet, nominal, grip, or a condition: mu=0.35,mass=1.3 (a step), ramp:mu=1->0.4:5, patch:mu=0.5:s=6..11, b=1.2 or c=0.8 (the tyre)",
        ))
    }

    /// The name used in files and on the command line.
    pub fn name(&self) -> std::borrow::Cow<'static, str> {
        match self {
            Self::Wet => "wet".into(),
            Self::Fleet => "fleet".into(),
            Self::Nominal => "nominal".into(),
            Self::Grip => "grip".into(),
            Self::Condition(c) => c.name().into(),
        }
    }

    /// The regime after the shift (before it: nominal; at a ramp's end; on a patch).
    pub fn after(&self) -> Regime {
        self.condition().regime
    }

    /// What the plant becomes at the shift.
    pub fn condition(&self) -> Condition {
        match self {
            Self::Wet => Condition::step(Regime::WET),
            Self::Fleet => Condition::step(Regime::FLEET),
            Self::Nominal => Condition::step(Regime::NOMINAL),
            Self::Grip => Condition::step(Regime::GRIP),
            Self::Condition(c) => *c,
        }
    }

    /// The order of the study's tables: the named ones first, then the conditions by name.
    fn rank(&self) -> usize {
        Self::NAMED.iter().position(|s| s.name() == self.name()).unwrap_or(Self::NAMED.len())
    }
}

impl PartialEq for Scenario {
    fn eq(&self, other: &Self) -> bool {
        self.name() == other.name()
    }
}

impl Eq for Scenario {}

impl std::hash::Hash for Scenario {
    fn hash<H: std::hash::Hasher>(&self, h: &mut H) {
        self.name().hash(h)
    }
}

impl PartialOrd for Scenario {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Scenario {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.rank(), self.name()).cmp(&(other.rank(), other.name()))
    }
}

impl Serialize for Scenario {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Scenario {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        Scenario::parse(&text).map_err(serde::de::Error::custom)
    }
}

/// The reference speed of the scenarios: 1.0 m/s for the 1:43 cars, 2.5 m/s for f1tenth on the
/// track scaled by 4.3 (docs/closed-loop.md). Lateral acceleration in a hairpin is `v^2 / r`: at
/// 4.3 x 1.5 = 6.45 m/s the f1tenth car would need 48 m/s^2 in the 0.86 m hairpins, 4.7 times its
/// tyres' ~10.3 m/s^2, and spins out whatever the model; at 2.5 m/s it needs 7.3 m/s^2 (71% of
/// its grip, like the 1:43 car's 56% at 1.0 m/s) and stays inside its specialists' box (vx from
/// 2.15 m/s).
pub fn default_v_ref(car: &CarParams) -> f64 {
    car.v_ref
}

/// One lap of `track` at `v_ref`, rounded to 0.1 s: the default shift time (and half the default
/// duration).
pub fn lap_time(track: &Track, v_ref: f64) -> f64 {
    (track.length() / v_ref * 10.0).round() / 10.0
}

/// The shift time and duration of a run on `track` at `v_ref`, from what was given: the duration
/// defaults to two laps, the shift to one lap, but at most halfway between the settle time
/// ([`ScenarioSettings::settle_s`], where the pre-shift window starts) and the end, so that a short
/// run keeps both windows. `simulate` and `study` both resolve their times here.
pub fn run_times(
    track: &Track,
    v_ref: f64,
    settle_s: f64,
    shift_at: Option<f64>,
    duration: Option<f64>,
) -> (f64, f64) {
    let lap = lap_time(track, v_ref);
    let duration = duration.unwrap_or(2.0 * lap);
    let halfway = settle_s + 0.5 * (duration - settle_s);
    let shift_at = shift_at.unwrap_or(if lap <= halfway { lap } else { (halfway * 50.0).round() / 50.0 });
    (shift_at, duration)
}

/// Settings of one closed-loop experiment.
#[derive(Clone, Debug, Serialize)]
pub struct ScenarioSettings {
    /// The plant's regime shift.
    pub scenario: Scenario,
    /// Who drives.
    pub controller: ControllerKind,
    /// The specialists of the ensemble.
    pub tier: Tier,
    /// Reference speed, m/s.
    pub v_ref: f64,
    /// Time of the regime shift, s (in `(0, duration)`).
    pub shift_at: f64,
    /// Simulated time, s.
    pub duration: f64,
    /// Seeds the measurement noise (and nothing else).
    pub seed: u64,
    /// Measurement noise; `None`: the tier's (Tier 2: [`NoiseSpec::default`] on the Governor and
    /// the controller; others: none).
    pub noise: Option<NoiseSpec>,
    /// Seconds of nominal driving from which the frozen (and the adaptive controller's initial)
    /// weights are estimated.
    pub warmup_s: f64,
    /// The pre-shift window starts here, s.
    pub settle_s: f64,
    #[serde(skip)]
    /// The plant's integrator.
    pub integrator: Integrator,
    /// Faults injected into the run (not into the warm-up).
    pub faults: crate::simulation::Faults,
    /// Latency and delay compensation of the run (not of the warm-up, which is synchronous).
    pub real_time: crate::simulation::RealTime,
    /// The state estimator between the sensors and the controller (`None`: raw measurements).
    pub estimator: Option<crate::estimation::EkfSettings>,
    /// The adaptive controller's joint state and weight filter in place of the Governor's weights
    /// (with [`ScenarioSettings::estimator`] for the physics controllers).
    pub joint: Option<crate::estimation::JointSettings>,
    /// With an estimator: the Governor regresses on the estimate, not the raw measurement.
    pub governor_on_estimate: bool,
    /// With an estimator: the Governor's regressors at the estimate, its velocity changes raw.
    pub governor_regressors_on_estimate: bool,
    /// The tracking controller's grip-aware speed ceiling (`None`: `v_ref` as given, the paper's
    /// protocol and the study's; [`crate::driver::speed`]).
    pub grip_speed: Option<crate::driver::GripSpeed>,
    /// Opt-in: plan beyond the hull where the library does not explain the car
    /// ([`crate::driver::DriverSettings::extrapolation`]).
    pub extrapolation: Option<crate::driver::Extrapolation>,
}

impl ScenarioSettings {
    /// The defaults on `track` for `car`: v_ref, shift after one lap, two laps in all.
    pub fn defaults(car: &CarParams, track: &Track) -> Self {
        let v_ref = default_v_ref(car);
        let lap = lap_time(track, v_ref);
        ScenarioSettings {
            scenario: Scenario::Wet,
            controller: ControllerKind::Adaptive,
            tier: Tier::Hybrid,
            v_ref,
            shift_at: lap,
            duration: 2.0 * lap,
            seed: 1,
            noise: None,
            warmup_s: 4.0,
            settle_s: 1.0,
            integrator: Integrator::Rkf45,
            faults: crate::simulation::Faults::default(),
            real_time: crate::simulation::RealTime::default(),
            estimator: None,
            joint: None,
            governor_on_estimate: false,
            governor_regressors_on_estimate: false,
            grip_speed: None,
            extrapolation: None,
        }
    }

    /// Checks every value; the error names the setting.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let bad = |field: &str, v: f64, range: &str| Err(crate::Error::setting(field, v, range));
        if !(self.duration.is_finite() && self.duration > 0.0 && self.duration <= 3600.0) {
            return bad("scenario.duration", self.duration, "in (0, 3600] s");
        }
        // both windows must hold samples: the pre-shift one runs from settle_s to the shift
        let ts = crate::control::ocp::OcpSettings::default().ts;
        if self.settle_s.is_finite() && self.duration < self.settle_s + 2.0 * ts {
            // (named here, not as a shift outside the run: a run this short has no room for one)
            return bad(
                "scenario.duration",
                self.duration,
                &format!(
                    "at least {:.2} s: the pre-shift window starts at {} s (after the start-up), and it and the post-shift one must hold a sample",
                    self.settle_s + 2.0 * ts,
                    self.settle_s
                ),
            );
        }
        if !(self.shift_at.is_finite() && self.shift_at > 0.0 && self.shift_at < self.duration) {
            return bad(
                "scenario.shift_at",
                self.shift_at,
                &format!("inside the run, in (0, {}) s", self.duration),
            );
        }
        if self.shift_at < self.settle_s + ts {
            return bad(
                "scenario.shift_at",
                self.shift_at,
                &format!(
                    "at least {:.2} s: the pre-shift window starts at {} s (after the start-up) and must hold a sample",
                    self.settle_s + ts,
                    self.settle_s
                ),
            );
        }
        if self.duration < self.shift_at + ts {
            return bad(
                "scenario.duration",
                self.duration,
                &format!("at least {:.2} s: the post-shift window must hold a sample", self.shift_at + ts),
            );
        }
        if !(self.v_ref.is_finite() && self.v_ref > 0.0 && self.v_ref <= 100.0) {
            return bad("scenario.v_ref", self.v_ref, "in (0, 100] m/s");
        }
        if !(self.warmup_s.is_finite() && self.warmup_s >= 0.0 && self.warmup_s <= 600.0) {
            return bad("scenario.warmup_s", self.warmup_s, "in [0, 600] s");
        }
        if let Some(n) = self.noise {
            if !(n.sigma.is_finite() && n.sigma >= 0.0 && n.sigma <= 10.0) {
                return bad("scenario.noise.sigma", n.sigma, "in [0, 10]");
            }
        }
        Ok(())
    }

    /// The EKF for the controller's sensors: the noise in effect, unless only the Governor's
    /// measurement is noisy.
    pub fn ekf(&self) -> crate::estimation::EkfSettings {
        crate::estimation::EkfSettings::with_measurement_sigma(self.controller_noise_sigma())
    }

    /// The estimator `auto` stands for (the default): on noisy measurements with the consistent
    /// Governor the joint filter, whose blend holds still where the Governor's chases the noise
    /// (tier 2, nominal, 10 seeds on each track: largest weight spread 0.08-0.16 against
    /// 0.77-0.80, docs/closed-loop.md, "The joint filter"); else `none` (exact measurements, and
    /// the paper's protocol: its Governor reads the raw measurement). Other names as given.
    pub fn resolve_estimator(
        choice: EstimatorChoice,
        governor: GovernorKind,
        noisy: bool,
    ) -> EstimatorChoice {
        match choice {
            EstimatorChoice::Auto if noisy && governor == GovernorKind::Consistent => EstimatorChoice::Joint,
            EstimatorChoice::Auto => EstimatorChoice::None,
            other => other,
        }
    }

    /// Whether the measurements in effect are noisy (any sigma above 0).
    pub fn noisy(&self) -> bool {
        self.noise_spec().is_some_and(|n| n.sigma > 0.0)
    }

    /// Sets the state estimator by name, `auto` ([`ScenarioSettings::resolve_estimator`] for
    /// `governor` and the measurement noise in effect), `none`, `ekf` or `joint` (the joint filter
    /// for the adaptive controller, the EKF for the others), for the measurement noise in effect.
    pub fn set_estimator(
        &mut self,
        choice: EstimatorChoice,
        governor: GovernorKind,
    ) -> Result<(), crate::Error> {
        let choice = Self::resolve_estimator(choice, governor, self.noisy());
        (self.estimator, self.joint) = match choice {
            EstimatorChoice::None | EstimatorChoice::Auto => (None, None),
            EstimatorChoice::Ekf | EstimatorChoice::Joint => {
                let e = self.ekf();
                e.validate()?;
                let j = (choice == EstimatorChoice::Joint).then(|| self.joint_filter());
                if let Some(j) = &j {
                    j.validate()?;
                }
                (Some(e), j)
            }
        };
        Ok(())
    }

    /// The joint filter's settings for the measurement noise in effect.
    pub fn joint_filter(&self) -> crate::estimation::JointSettings {
        crate::estimation::JointSettings::with_measurement_sigma(self.controller_noise_sigma())
    }

    /// The noise on the controller's measurement (0 where only the Governor's is noisy).
    fn controller_noise_sigma(&self) -> f64 {
        self.noise_spec()
            .filter(|n| n.target == crate::specialist::NoiseTarget::GovernorAndController)
            .map_or(0.0, |n| n.sigma)
    }

    /// The measurement noise in effect.
    pub fn noise_spec(&self) -> Option<NoiseSpec> {
        self.noise.or(self.tier.noisy().then_some(NoiseSpec {
            sigma: 0.05,
            target: crate::specialist::NoiseTarget::GovernorAndController,
        }))
    }
}

/// What an experiment builds once and reuses for every run: the physics OCP, and the ensemble
/// OCP of a specialist set.
pub struct Experiment {
    /// The car.
    pub car: CarParams,
    /// The physics OCP (regime as parameters).
    pub physics: Ocp,
    /// The ensemble OCP of `set`.
    pub ensemble: Option<Ocp>,
    /// The specialists.
    pub set: Option<SpecialistSet>,
    /// The solver every run uses.
    pub solver: SolverSpec,
    /// The Governor's settings (the car's output scales).
    pub governor: GovernorSettings,
}

impl Experiment {
    /// The Governor of a run with settings `s`: [`Experiment::governor`], for noisy measurements
    /// [`GovernorSettings::on_noisy_measurements`].
    pub fn governor_for(&self, s: &ScenarioSettings) -> GovernorSettings {
        if s.noisy() {
            self.governor.on_noisy_measurements()
        } else {
            self.governor.clone()
        }
    }

    /// The Governor of scenario `s` on the ensemble OCP, starting at `initial`, told the size of
    /// its specialists' errors ([`SpecialistSet::model_error`]).
    pub fn adaptation(&self, s: &ScenarioSettings, initial: &[f64]) -> Result<Adaptation, crate::Error> {
        let mut adaptation = Adaptation::new(self.ensemble_ocp()?, self.governor_for(s), initial)?;
        if let Some(set) = &self.set {
            adaptation.set_library(set);
        }
        // the window test's floor: the noise on the velocities the Governor differences
        if let Some(n) = s.noise_spec().filter(|n| n.sigma > 0.0) {
            adaptation.governor.set_measurement_noise([n.sigma; 3]);
        }
        Ok(adaptation)
    }

    /// The solver of the oracle: the racer keeps the smaller margin of a controller that is told
    /// the regime ([`MpccSettings::told_the_regime`]); the tracking solver is everyone's.
    ///
    /// [`MpccSettings::told_the_regime`]: crate::control::mpcc::MpccSettings::told_the_regime
    fn oracle_solver(&self) -> SolverSpec {
        SolverSpec { race: self.solver.race.as_ref().map(|r| r.told_the_regime()), ..self.solver.clone() }
    }

    /// The distance from the borders the racer of `controller` keeps, m (`None` when tracking).
    pub fn race_margin(&self, controller: ControllerKind) -> Option<f64> {
        let race = self.solver.race.as_ref()?;
        Some(if controller == ControllerKind::Oracle { race.told_the_regime().margin } else { race.margin })
    }

    /// Builds the OCPs (the ensemble one when `set` is given) with the default OCP settings.
    pub fn new(car: CarParams, set: Option<SpecialistSet>, solver: SolverSpec) -> Result<Self, crate::Error> {
        Self::with_ocp(car, set, solver, OcpSettings::default())
    }

    /// [`Experiment::new`] with OCP settings `ocp` (e.g. another horizon).
    pub fn with_ocp(
        car: CarParams,
        set: Option<SpecialistSet>,
        solver: SolverSpec,
        ocp: OcpSettings,
    ) -> Result<Self, crate::Error> {
        solver.validate()?;
        let physics = Ocp::physics(car.clone(), ocp.clone())?;
        let ensemble = match &set {
            Some(s) => Some(solver.ensemble_ocp_with(car.clone(), &s.refs(), ocp)?),
            None => None,
        };
        let governor =
            GovernorSettings { scales: adaptation::output_scales(&car), ..GovernorSettings::default() };
        Ok(Experiment { car, physics, ensemble, set, solver, governor })
    }

    fn ensemble_ocp(&self) -> Result<&Ocp, crate::Error> {
        self.ensemble
            .as_ref()
            .ok_or_else(|| crate::Error::Unsupported("this controller needs a specialist library".into()))
    }

    fn config(&self, s: &ScenarioSettings, after: &Condition, duration: f64, seed: u64) -> SimConfig {
        let noise = s.noise_spec().map(|n| MeasurementNoise { sigma: n.sigma, target: n.target, seed });
        SimConfig {
            car: self.car.clone(),
            regime: Regime::NOMINAL,
            shift: Some(Shift::to(s.shift_at.min(duration), after)),
            integrator: s.integrator,
            duration,
            v0: s.v_ref,
            noise,
            settle_s: s.settle_s,
            faults: s.faults,
            objective: self.solver.objective(),
            operating_box: self.set.as_ref().map(|set| set.operating_box),
        }
    }

    /// The controller's settings of a run with settings `s` beside its law.
    fn driver_settings(s: &ScenarioSettings) -> DriverSettings {
        DriverSettings {
            real_time: s.real_time,
            estimator: s.estimator,
            joint: s.joint,
            governor_on_estimate: s.governor_on_estimate,
            governor_regressors_on_estimate: s.governor_regressors_on_estimate,
            novelty: Default::default(),
            grip_speed: s.grip_speed,
            extrapolation: s.extrapolation,
        }
    }

    /// Where the Governor starts before the warm-up: the paper's Governor at uniform weights; the
    /// consistent one at the library's nominal specialist (the car starts on a nominal track, so
    /// the blend starts at the model of that regime and moves only when the data say so), uniform
    /// when the library has none.
    pub fn prior_weights(&self) -> Result<Vec<f64>, crate::Error> {
        let ocp = self.ensemble_ocp()?;
        let n = ocp.np;
        let nominal =
            self.set.as_ref().and_then(|set| set.regimes.iter().position(|r| *r == Regime::NOMINAL));
        Ok(match (self.governor.kind, nominal) {
            (GovernorKind::Consistent, Some(i)) => (0..n).map(|k| if k == i { 1.0 } else { 0.0 }).collect(),
            _ => vec![1.0 / n as f64; n],
        })
    }

    /// The Governor's estimate on nominal driving: the adaptive controller, from uniform weights,
    /// drives the nominal plant for `warmup_s`; its final weights. (With `warmup_s = 0`: uniform.)
    pub fn nominal_weights(&self, s: &ScenarioSettings, track: &Track) -> Result<Vec<f64>, crate::Error> {
        let ocp = self.ensemble_ocp()?;
        let prior = self.prior_weights()?;
        if s.warmup_s == 0.0 {
            return Ok(prior);
        }
        let mut cfg =
            self.config(s, &Condition::step(Regime::NOMINAL), s.warmup_s, s.seed ^ 0x9e37_79b9_7f4a_7c15);
        cfg.shift = None;
        cfg.faults = crate::simulation::Faults::default();
        let adaptation = self.adaptation(s, &prior)?;
        // synchronous and without a deadline: the warm-up is reproducible
        let solver = SolverSpec { deadline_s: None, ..self.solver.clone() }.build_on(ocp, track)?;
        let ctrl = Controller::new(ocp.clone(), solver, MpcSettings { v_ref: s.v_ref });
        let law = Law::Adaptive(Box::new(AdaptiveMpc::new(ctrl, adaptation)?));
        let settings = DriverSettings { real_time: Default::default(), ..Self::driver_settings(s) };
        let mut driver = Driver::new(law, settings)?;
        simulation::run(&cfg, track, &mut driver, |_| {});
        Ok(driver.weights().to_vec())
    }

    /// The controller of one experiment ([`Driver`]: its law, estimator, real time); `initial`
    /// are the ensemble's starting (and, frozen, fixed) weights (`None`: from
    /// [`Experiment::nominal_weights`]).
    pub fn driver(
        &self,
        s: &ScenarioSettings,
        track: &Track,
        initial: Option<&[f64]>,
    ) -> Result<Driver<BoxedSolver>, crate::Error> {
        let mpc = MpcSettings { v_ref: s.v_ref };
        let law = match s.controller {
            ControllerKind::Physics | ControllerKind::Oracle => {
                let solver = if s.controller == ControllerKind::Oracle {
                    self.oracle_solver().build_on(&self.physics, track)?
                } else {
                    self.solver.build_on(&self.physics, track)?
                };
                let ctrl = Controller::new(self.physics.clone(), solver, mpc);
                if s.controller == ControllerKind::Physics {
                    Law::Physics(ctrl, Regime::NOMINAL)
                } else {
                    Law::Oracle(ctrl)
                }
            }
            ControllerKind::Adaptive | ControllerKind::Frozen => {
                let ocp = self.ensemble_ocp()?;
                let owned;
                let w0 = match initial {
                    Some(w) => w,
                    None => {
                        owned = self.nominal_weights(s, track)?;
                        &owned
                    }
                };
                let mut adaptation = self.adaptation(s, w0)?;
                adaptation.adapt = s.controller == ControllerKind::Adaptive;
                let solver = self.solver.build_on(ocp, track)?;
                let ctrl = Controller::new(ocp.clone(), solver, mpc);
                Law::Adaptive(Box::new(AdaptiveMpc::new(ctrl, adaptation)?))
            }
        };
        Driver::new(law, Self::driver_settings(s))
    }

    /// The plant of one experiment with settings `s` on `track`, for the controller `driver`
    /// (its sample time and first input).
    pub fn plant<S: crate::control::solver::NmpcSolver>(
        &self,
        s: &ScenarioSettings,
        track: &Track,
        driver: &Driver<S>,
    ) -> Plant {
        let cfg = self.config(s, &s.scenario.condition(), s.duration, s.seed);
        Plant::new(&cfg, track, driver.controller().ocp.settings.ts, driver.controller().u_prev())
    }

    /// Runs one experiment; `initial` are the ensemble's starting (and, frozen, fixed) weights
    /// (from [`Experiment::nominal_weights`]). `on_step` sees every sample.
    pub fn run(
        &self,
        s: &ScenarioSettings,
        track: &Track,
        initial: Option<&[f64]>,
        on_step: impl FnMut(simulation::Step<'_>),
    ) -> Result<Run, crate::Error> {
        s.validate()?;
        let cfg = self.config(s, &s.scenario.condition(), s.duration, s.seed);
        let mut driver = self.driver(s, track, initial)?;
        let mut run = simulation::run(&cfg, track, &mut driver, on_step);
        if let Some(race) = run.summary.race.as_mut() {
            race.margin_m = self.race_margin(s.controller);
        }
        Ok(run)
    }
}

/// One closed-loop experiment as a user describes it, by the same names and defaults as
/// `glassbox simulate`: what [`ExperimentSpec::prepare`] turns into a track, settings and the
/// built OCPs. Serialised, with every default resolved ([`Prepared::spec`]), it is the run's
/// `run.json`: enough to redo or audit the run from any folder.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExperimentSpec {
    /// Parameter set: `orca`, `orca-dd` or `f1tenth`.
    pub car: String,
    /// A track folder or file, or `builtin` ([`Track::load`]).
    pub track: String,
    /// Scale of the track; `None`: [`CarParams::track_scale`].
    pub track_scale: Option<f64>,
    /// Width of the track, m (after scaling), for a track whose files give none (a centre line
    /// without borders); `None`: the track's own, and a track without one is refused (off-track
    /// detection needs it).
    pub track_width: Option<f64>,
    /// Who drives.
    pub controller: ControllerKind,
    /// The specialists of the ensemble.
    pub tier: Tier,
    /// The specialist library folder (needed by the ensemble controllers; tiers 1 and 2 take its
    /// regimes).
    pub library: Option<std::path::PathBuf>,
    /// The plant's regime shift.
    pub scenario: Scenario,
    /// Time of the shift, s; `None`: one lap at `v_ref` (at most half the duration).
    pub shift_at: Option<f64>,
    /// Simulated time, s; `None`: two laps at `v_ref`.
    pub duration: Option<f64>,
    /// Reference speed, m/s; `None`: [`default_v_ref`].
    pub v_ref: Option<f64>,
    /// Seeds the measurement noise.
    pub seed: u64,
    /// Measurement noise for any tier; `None`: the tier's (0.05 for tier 2, none otherwise).
    pub noise_sigma: Option<f64>,
    /// Who sees the noisy measurement.
    pub noise_target: crate::specialist::NoiseTarget,
    /// `sqp`, `rti`, `ipopt` or `ipopt-lbfgs`.
    pub solver: SolverKind,
    /// QP backend of `sqp`/`rti`: `riccati`, `condensed`, `active-set` or `clarabel`.
    pub qp: QpKind,
    /// The plant's integrator: `rkf45`, `rk4` or `rk4:N`.
    pub integrator: String,
    /// Faults to inject ([`crate::simulation::Faults::parse`]); empty: none.
    pub faults: String,
    /// The Governor's proximal weight; `None`: the default of `governor`.
    pub rho: Option<f64>,
    /// Which Governor: the consistent one (default) or the paper's.
    pub governor: GovernorKind,
    /// Most specialists in the blend; `None`: the Governor's default (3; all for the paper's).
    pub support: Option<usize>,
    /// Weights below this are zeroed; `None`: the Governor's default (0.02; 0 for the paper's).
    pub threshold: Option<f64>,
    /// Samples per Governor regression row ([`GovernorSettings::span`]); `None`: 1.
    pub governor_span: Option<usize>,
    /// Transitions in the Governor's window ([`GovernorSettings::window`]); `None`: 20.
    pub governor_window: Option<usize>,
    /// Weight of the Governor's regime prior ([`GovernorSettings::regime_prior`]); `None`: the
    /// Governor's default (0: off).
    pub regime_prior: Option<f64>,
    /// The most the specialists' own errors may move the Governor's weights
    /// ([`GovernorSettings::error_move`]); `None`: the Governor's default (0.1; 0 for the paper's).
    pub error_move: Option<f64>,
    /// The surprise that cuts the Governor's window ([`GovernorSettings::surprise`]); `None`: the
    /// Governor's default (0.1; 0 for the paper's, and on noisy measurements).
    pub surprise: Option<f64>,
    /// Shooting stages of the NMPC ([`OcpSettings::horizon`]); `None`: 15, the paper's.
    pub horizon: Option<usize>,
    /// Euler steps per shooting stage ([`OcpSettings::substeps`]); `None`: 1, the paper's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub substeps: Option<usize>,
    /// What the NMPC optimises: `track` (the centre line at `v_ref`, the paper's protocol) or
    /// `race` (progress within the track and tyre limits, [`crate::control::mpcc`]; the shift
    /// comes when the first lap is completed).
    pub objective: crate::control::mpcc::Objective,
    /// Racing: the MPCC's settings (weights, margin, friction use); `None`: the car's defaults
    /// ([`MpccSettings::for_car`](crate::control::mpcc::MpccSettings::for_car)).
    pub race: Option<crate::control::mpcc::MpccSettings>,
    /// When the input reaches the plant: `none` (synchronous, the paper's protocol), `measured`
    /// (the solve's wall time) or a latency in ms ([`crate::simulation::real_time`]).
    pub latency: String,
    /// Solve from the state predicted at the time the input will be applied.
    pub delay_compensation: bool,
    /// Wall-time budget of each solve, ms; `None`: the sample time under a latency, none without.
    pub deadline_ms: Option<f64>,
    /// RTI's advanced step ([`SqpSettings::advanced_step`](crate::control::sqp::SqpSettings::advanced_step)):
    /// the tracking `rti` prepares each solve on the predicted next state.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub advanced_step: bool,
    /// The state estimator: `auto` ([`ScenarioSettings::resolve_estimator`]: `joint` on noisy
    /// measurements with the consistent Governor, else `none`), `none` (the controller sees the
    /// measurement, the paper's Tier 2),
    /// `ekf` ([`crate::estimation::ekf`], measurement noise from the tier) or `joint` (the
    /// adaptive controller's state and weights in one filter, [`crate::estimation::joint`]; the
    /// physics controllers take the `ekf`).
    pub estimator: EstimatorChoice,
    /// What the Governor regresses on with an estimator: `raw` (the measurement; default),
    /// `filtered` (the estimate), or `regressors` (the specialists evaluated at the estimate, the
    /// velocity changes from the measurement: no errors-in-variables bias, docs/real-time.md).
    pub governor_input: GovernorInput,
    /// The tracking controller's speed: `auto` (`grip` with the consistent Governor on the
    /// tracking objective, else `fixed`), `fixed` (`v_ref` as given, the paper's protocol) or
    /// `grip` (`v_ref` as a ceiling under the speed the believed grip carries,
    /// [`crate::driver::speed`]).
    pub speed: crate::driver::SpeedChoice,
    /// Opt-in: where the library does not explain the car, the adaptive controller plans with
    /// the best affine blend of its window (the model leaves the specialists' hull;
    /// [`crate::driver::DriverSettings::extrapolation`]). Off by default: the paper's blend stays
    /// inside the hull on purpose.
    pub extrapolate: bool,
}

impl Default for ExperimentSpec {
    fn default() -> Self {
        ExperimentSpec {
            car: "orca".into(),
            track: "builtin".into(),
            track_scale: None,
            track_width: None,
            controller: ControllerKind::Adaptive,
            tier: Tier::Hybrid,
            library: None,
            scenario: Scenario::Wet,
            shift_at: None,
            duration: None,
            v_ref: None,
            seed: 1,
            noise_sigma: None,
            noise_target: crate::specialist::NoiseTarget::GovernorAndController,
            solver: SolverKind::Sqp,
            qp: QpKind::Riccati,
            integrator: "rkf45".into(),
            faults: String::new(),
            rho: None,
            governor: GovernorKind::Consistent,
            support: None,
            threshold: None,
            governor_span: None,
            governor_window: None,
            regime_prior: None,
            error_move: None,
            surprise: None,
            horizon: None,
            substeps: None,
            objective: crate::control::mpcc::Objective::Track,
            race: None,
            latency: "none".into(),
            delay_compensation: false,
            deadline_ms: None,
            advanced_step: false,
            estimator: EstimatorChoice::Auto,
            governor_input: GovernorInput::Raw,
            speed: crate::driver::SpeedChoice::Auto,
            extrapolate: false,
        }
    }
}

/// An experiment ready to run: the loaded track, the checked settings, the built OCPs, and the
/// spec with every default resolved.
pub struct Prepared {
    /// The track, scaled.
    pub track: Track,
    /// The run's settings.
    pub settings: ScenarioSettings,
    /// The OCPs and the specialists.
    pub experiment: Experiment,
    /// What was asked for, defaults resolved (the library path absolute): `run.json`.
    pub spec: ExperimentSpec,
}

/// A racing line a run is compared with ([`Prepared::racing_line`]).
pub struct RunLine {
    /// The line.
    pub line: crate::track::raceline::RacingLine,
    /// What it was planned for (`line.json`).
    pub record: crate::track::line_file::LineRecord,
}

impl Prepared {
    /// The racing line in `dir` (as `glassbox track line` wrote it), checked against this run's
    /// track and car ([`crate::track::line_file::read`]); a tracking run is refused (it follows
    /// the centre line).
    pub fn racing_line(&self, dir: &std::path::Path) -> Result<RunLine, crate::Error> {
        if self.experiment.solver.race.is_none() {
            return Err(crate::Error::setting(
                "experiment.objective",
                "track",
                "race with a racing line (a tracking run follows the centre line)",
            ));
        }
        let (line, record) = crate::track::line_file::read(dir, &self.track, &self.spec.car)?;
        Ok(RunLine { line, record })
    }

    /// Puts `run`'s laps against `line` into its racing summary
    /// ([`crate::track::line_file::LineComparison`]).
    pub fn compare_to_line(&self, run: &mut simulation::Run, line: &RunLine) {
        let t: Vec<f64> = run.samples.iter().map(|s| s.t).collect();
        let xy: Vec<[f64; 2]> = run.samples.iter().map(|s| [s.x[0], s.x[1]]).collect();
        let laps = run.summary.lap_times_s.clone();
        if let Some(race) = run.summary.race.as_mut() {
            race.line = crate::track::line_file::LineComparison::of(
                &line.line,
                line.record.regime,
                &self.track,
                &t,
                &xy,
                &laps,
            );
        }
    }

    /// Runs `controller` as `glassbox simulate` does: an ensemble controller starts from
    /// `initial`, by default the Governor's estimate on nominal driving
    /// ([`Experiment::nominal_weights`]). Returns the run and the initial weights it used;
    /// `on_step` sees every sample.
    pub fn run(
        &self,
        controller: ControllerKind,
        initial: Option<&[f64]>,
        on_step: impl FnMut(simulation::Step<'_>),
    ) -> Result<(Run, Option<Vec<f64>>), crate::Error> {
        let initial = match (controller.uses_ensemble(), initial) {
            (false, _) => None,
            (true, Some(w)) => Some(w.to_vec()),
            (true, None) => Some(self.experiment.nominal_weights(&self.settings, &self.track)?),
        };
        let mut s = self.settings.clone();
        s.controller = controller;
        let run = self.experiment.run(&s, &self.track, initial.as_deref(), on_step)?;
        Ok((run, initial))
    }

    /// The controller `glassbox simulate` drives for the spec's controller, built the same way
    /// (an ensemble controller from the Governor's estimate on nominal driving unless `initial`
    /// is given): hand it measurements from any plant, a car's or [`Prepared::plant`].
    pub fn controller(&self, initial: Option<&[f64]>) -> Result<Driver<BoxedSolver>, crate::Error> {
        self.settings.validate()?;
        self.experiment.driver(&self.settings, &self.track, initial)
    }

    /// The plant `glassbox simulate` runs the spec's controller `driver` against: the same
    /// regime schedule, noise, faults and integrator.
    pub fn plant<S: crate::control::solver::NmpcSolver>(&self, driver: &Driver<S>) -> Plant {
        self.experiment.plant(&self.settings, &self.track, driver)
    }
}

impl ExperimentSpec {
    /// Checks everything before any work, loads the track and (when one of `controllers` drives
    /// the ensemble) the library, and builds the OCPs. Errors name the field.
    pub fn prepare(&self, controllers: &[ControllerKind]) -> Result<Prepared, crate::Error> {
        use crate::specialist::{tier, NoiseSpec};
        let car = CarParams::by_name(&self.car)?;
        let default_horizon = match self.objective {
            crate::control::mpcc::Objective::Track => OcpSettings::default().horizon,
            crate::control::mpcc::Objective::Race => crate::control::mpcc::RACE_HORIZON,
        };
        let ocp_settings = OcpSettings {
            horizon: self.horizon.unwrap_or(default_horizon),
            substeps: self.substeps.unwrap_or(1),
            ..OcpSettings::default()
        };
        ocp_settings.validate()?;
        let integrator = Integrator::parse(&self.integrator).map_err(|e| match e {
            crate::Error::Setting { value, expected, .. } => {
                crate::Error::setting("experiment.integrator", value, expected)
            }
            other => other,
        })?;
        if integrator == Integrator::Euler {
            return Err(crate::Error::setting(
                "experiment.integrator",
                &self.integrator,
                "rkf45 or rk4 (euler is the controller's discretisation, not a plant)",
            ));
        }
        let mut solver = SolverSpec::new(self.solver, self.qp);
        solver.validate()?;
        let scale = self.track_scale.unwrap_or(car.track_scale());
        let mut track = Track::load_for(&self.track, &car, Some(scale))?;
        match (self.track_width, track.width()) {
            // the track's own width, as a run.json records it: the track as it is
            (Some(w), Some(own)) if w == own => {}
            (Some(w), _) => {
                if !(w.is_finite() && w > 0.0 && w <= 100.0) {
                    return Err(crate::Error::setting("experiment.track_width", w, "in (0, 100] m"));
                }
                track = track.with_uniform_width(w)?;
            }
            (None, Some(_)) => {}
            (None, None) => {
                return Err(crate::Error::setting(
                    "experiment.track_width",
                    "none",
                    format!(
                        "the track's width in m: `{}` has no borders and no width column, and off-track \
                         detection needs one",
                        self.track
                    ),
                ))
            }
        }
        if self.objective == crate::control::mpcc::Objective::Race {
            let race = self.race.clone().unwrap_or_else(|| crate::control::mpcc::MpccSettings::for_car(&car));
            race.validate(&track)?;
            solver.race = Some(race);
        } else if self.race.is_some() {
            return Err(crate::Error::setting(
                "experiment.race",
                "settings",
                "none with the track objective (experiment.objective: race)",
            ));
        }
        let mut s = ScenarioSettings::defaults(&car, &track);
        s.scenario = self.scenario;
        s.controller = self.controller;
        s.tier = self.tier;
        s.integrator = integrator;
        s.seed = self.seed;
        if let Some(v) = self.v_ref {
            let top = car.top_speed();
            if !(v.is_finite() && v > 0.0 && v <= top) {
                return Err(crate::Error::setting(
                    "scenario.v_ref",
                    v,
                    format!("in (0, {top:.1}] m/s (the {} car's top speed at full duty)", car.name),
                ));
            }
            s.v_ref = v;
        }
        // a track so small at this scale that a lap takes under ten samples is no track to drive
        // (its default times would round to nothing)
        let lap = track.length() / s.v_ref;
        let ts = OcpSettings::default().ts;
        if lap < 10.0 * ts {
            return Err(crate::Error::setting(
                "experiment.track_scale",
                scale,
                format!(
                    "a scale at which a lap takes at least {:.1} s at {} m/s (here the track is {:.3e} m long)",
                    10.0 * ts,
                    s.v_ref,
                    track.length()
                ),
            ));
        }
        (s.shift_at, s.duration) = run_times(&track, s.v_ref, s.settle_s, self.shift_at, self.duration);
        let target = self.noise_target;
        if let Some(sigma) = self.noise_sigma {
            s.noise = Some(NoiseSpec { sigma, target });
        } else if self.tier.noisy() {
            s.noise = Some(NoiseSpec { target, ..NoiseSpec::default() });
        }
        s.faults = crate::simulation::Faults::parse(&self.faults)?;
        s.validate()?;
        s.scenario.condition().check_on(track.length())?;
        let latency = crate::simulation::Latency::parse(&self.latency, "experiment.latency", s.duration)?;
        s.real_time = crate::simulation::RealTime { latency, delay_compensation: self.delay_compensation };
        if self.delay_compensation && latency == crate::simulation::Latency::None {
            return Err(crate::Error::setting(
                "experiment.delay_compensation",
                true,
                "a latency to compensate (experiment.latency: measured or ms)",
            ));
        }
        let ts = OcpSettings::default().ts;
        let native = self.solver.native();
        let deadline_ms = match (self.deadline_ms, latency) {
            (Some(d), _) => {
                if !(d.is_finite() && d > 0.0 && d <= 1e6) {
                    return Err(crate::Error::setting("experiment.deadline_ms", d, "finite, in (0, 1e6] ms"));
                }
                Some(d)
            }
            (None, crate::simulation::Latency::None) => None,
            (None, _) if native => Some(ts * 1e3),
            (None, _) => None,
        };
        if let (Some(d), false) = (deadline_ms, native) {
            return Err(crate::Error::setting(
                "experiment.deadline_ms",
                d,
                "none with IPOPT (the deadline is the native SQP's)",
            ));
        }
        solver.deadline_s = deadline_ms.map(|d| d * 1e-3);
        // checked with the rest of the solver's settings by Experiment::with_ocp
        solver.advanced_step = self.advanced_step;
        s.set_estimator(self.estimator, self.governor)?;
        use crate::driver::SpeedChoice;
        let racing = self.objective == crate::control::mpcc::Objective::Race;
        let speed = match self.speed {
            SpeedChoice::Auto if self.governor == GovernorKind::Consistent && !racing => SpeedChoice::Grip,
            SpeedChoice::Auto => SpeedChoice::Fixed,
            SpeedChoice::Grip if racing => {
                return Err(crate::Error::setting(
                    "experiment.speed",
                    "grip",
                    "fixed or auto when racing (the MPCC's friction limit sets its speed)",
                ))
            }
            other => other,
        };
        s.grip_speed = (speed == SpeedChoice::Grip).then(crate::driver::GripSpeed::default);
        s.extrapolation = self.extrapolate.then(crate::driver::Extrapolation::default);
        (s.governor_on_estimate, s.governor_regressors_on_estimate) =
            match (self.governor_input, s.estimator.is_some()) {
                (GovernorInput::Raw, _) => (false, false),
                (GovernorInput::Filtered, true) => (true, false),
                (GovernorInput::Regressors, true) => (false, true),
                (input, false) => {
                    return Err(crate::Error::setting(
                        "experiment.governor_input",
                        input.name(),
                        "an estimator to filter (experiment.estimator: ekf)",
                    ))
                }
            };
        if let Some(rho) = self.rho {
            if !(rho.is_finite() && (0.0..=1e6).contains(&rho)) {
                return Err(crate::Error::setting("governor.rho", rho, "in [0, 1e6]"));
            }
        }
        let needs_library = controllers.iter().chain([&self.controller]).any(|c| c.uses_ensemble());
        let (set, library) = if needs_library {
            let dir = self.library.as_ref().ok_or_else(|| {
                crate::Error::Unsupported(format!(
                    "the {} controller needs a specialist library (experiment.library)",
                    self.controller.name()
                ))
            })?;
            let mut set = tier::load_tier(&car, self.tier, dir)?;
            if let Some((i, vx)) = s.faults.specialist_nan {
                set.inject_nan(i, vx)?;
            }
            let abs = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone());
            (Some(set), Some(abs))
        } else {
            (None, None)
        };
        let mut experiment = Experiment::with_ocp(car.clone(), set, solver, ocp_settings)?;
        experiment.governor = GovernorSettings::of(self.governor, experiment.governor.scales);
        if let Some(k) = self.support {
            experiment.governor.support = k;
        }
        if let Some(t) = self.threshold {
            experiment.governor.threshold = t;
        }
        if let Some(m) = self.governor_span {
            experiment.governor.span = m;
        }
        if let Some(w) = self.governor_window {
            experiment.governor.window = w;
        }
        if let Some(l) = self.regime_prior {
            experiment.governor.regime_prior = l;
        }
        if let Some(d) = self.error_move {
            experiment.governor.error_move = d;
        }
        if let Some(t) = self.surprise {
            experiment.governor.surprise = t;
        }
        if let Some(set) = &experiment.set {
            let n = set.specialists.len();
            // the default support limit fits a library smaller than it (one given is checked)
            if self.support.is_none() && experiment.governor.support != usize::MAX {
                experiment.governor.support = experiment.governor.support.min(n);
            }
            experiment.governor.validate(n)?;
        }
        if let Some(rho) = self.rho {
            experiment.governor.rho = rho;
        }
        let track_path = if self.track == "builtin" {
            self.track.clone()
        } else {
            std::fs::canonicalize(&self.track).map_or(self.track.clone(), |p| p.display().to_string())
        };
        let spec = ExperimentSpec {
            track: track_path,
            track_scale: Some(scale),
            track_width: track.width(),
            library,
            shift_at: Some(s.shift_at),
            duration: Some(s.duration),
            v_ref: Some(s.v_ref),
            noise_sigma: s.noise.map(|n| n.sigma),
            rho: Some(experiment.governor.rho),
            regime_prior: Some(experiment.governor.regime_prior),
            error_move: Some(experiment.governor.error_move),
            surprise: Some(experiment.governor.surprise),
            race: experiment.solver.race.clone(),
            deadline_ms,
            speed,
            ..self.clone()
        };
        Ok(Prepared { track, settings: s, experiment, spec })
    }
}

/// The version of [`RunManifest`]'s format.
pub const RUN_MANIFEST_VERSION: u32 = 1;

/// `run.json`: what a run folder holds and how each run in it was made, so that the folder
/// describes itself (`glassbox audit --run` reads it from anywhere).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct RunManifest {
    /// [`RUN_MANIFEST_VERSION`].
    pub version: u32,
    /// The runs, in the order they were made.
    pub runs: Vec<RunEntry>,
}

/// One run of a [`RunManifest`].
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct RunEntry {
    /// The run's name (its controller: `adaptive`, `frozen`, ...).
    pub name: String,
    /// Its samples and summary, relative to the folder.
    pub samples: String,
    /// Its summary file, relative to the folder.
    pub summary: String,
    /// How it was made, every default resolved.
    pub spec: ExperimentSpec,
    /// The initial (and, frozen, fixed) blend weights; `None` for the physics controllers.
    pub initial_weights: Option<Vec<f64>>,
}

impl RunManifest {
    /// Reads `dir/run.json`; the error names the file.
    pub fn load(dir: &std::path::Path) -> Result<Self, crate::Error> {
        let path = dir.join("run.json");
        let text = std::fs::read_to_string(&path).map_err(|e| crate::Error::io(&path, e))?;
        let m: RunManifest =
            serde_json::from_str(&text).map_err(|e| crate::Error::invalid(&path, e.to_string()))?;
        if m.version != RUN_MANIFEST_VERSION {
            return Err(crate::Error::invalid(
                &path,
                format!("format version {}, this glassbox reads {RUN_MANIFEST_VERSION}", m.version),
            ));
        }
        Ok(m)
    }

    /// The run called `name`, or the only one when `name` is `None`.
    pub fn entry(&self, name: Option<&str>) -> Result<&RunEntry, crate::Error> {
        let names = || self.runs.iter().map(|r| r.name.as_str()).collect::<Vec<_>>().join(", ");
        match name {
            Some(n) => {
                self.runs.iter().find(|r| r.name == n).ok_or_else(|| crate::Error::unknown("run", n, names()))
            }
            None if self.runs.len() == 1 => Ok(&self.runs[0]),
            None => Err(crate::Error::setting(
                "audit.run_name",
                "none",
                format!("one of the folder's {} runs: {}", self.runs.len(), names()),
            )),
        }
    }
}

/// A controller's configuration as a user hands it over: an [`ExperimentSpec`] (any subset of its
/// fields; the rest default), or a recorded `run.json` ([`RunManifest`]), whose run `name` (or
/// only run) gives its spec and its initial weights, so that the same controller is built again.
/// The library defaults to the shipped one for the car and tier, as `glassbox simulate` does.
/// Errors name the field whose value does not fit, or the run.
pub fn controller_config(
    json: &str,
    name: Option<&str>,
) -> Result<(ExperimentSpec, Option<Vec<f64>>), crate::Error> {
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| crate::Error::invalid("settings", e.to_string()))?;
    let (mut spec, initial) = if value.get("runs").is_some() {
        let m: RunManifest = serde_json::from_value(value)
            .map_err(|e| crate::Error::invalid("settings (run.json)", e.to_string()))?;
        if m.version != RUN_MANIFEST_VERSION {
            return Err(crate::Error::setting(
                "settings.version",
                m.version,
                format!("{RUN_MANIFEST_VERSION}, the run.json format this glassbox reads"),
            ));
        }
        let e = m.entry(name)?;
        (e.spec.clone(), e.initial_weights.clone())
    } else {
        if let Some(n) = name {
            return Err(crate::Error::setting("run", n, "a run name only with a run.json (its `runs`)"));
        }
        (ExperimentSpec::from_json(json)?, None)
    };
    if spec.library.is_none() {
        let racing = spec.objective == crate::control::mpcc::Objective::Race;
        spec.library = Some(crate::specialist::tier::default_library_dir_for(&spec.car, spec.tier, racing));
    }
    Ok((spec, initial))
}

impl ExperimentSpec {
    /// An experiment from a JSON object of its fields (any subset; unknown names refused). The
    /// error names the field whose value does not fit (each field is tried alone against the
    /// defaults to find it).
    pub fn from_json(json: &str) -> Result<Self, crate::Error> {
        serde_json::from_str(json).map_err(|e| {
            let text = e.to_string();
            let culprit =
                serde_json::from_str::<serde_json::Map<String, serde_json::Value>>(json).ok().and_then(|m| {
                    m.into_iter().find(|(k, v)| {
                        let one = serde_json::Value::Object([(k.clone(), v.clone())].into_iter().collect());
                        serde_json::from_value::<ExperimentSpec>(one).is_err()
                    })
                });
            let message = text.split(" at line").next().unwrap_or("").to_string();
            match culprit {
                Some((k, v)) if !text.starts_with("unknown field") => {
                    crate::Error::setting(format!("settings.{k}"), v, format!("a valid value ({message})"))
                }
                _ => crate::Error::invalid("settings", text),
            }
        })
    }
}
