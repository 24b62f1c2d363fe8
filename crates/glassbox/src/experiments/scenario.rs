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

use crate::adaptation::governor::GovernorSettings;
use crate::adaptation::{self, Adaptation, AdaptiveMpc};
use crate::control::controller::{Controller, MpcSettings};
use crate::control::factory::SolverSpec;
use crate::control::ocp::{Ocp, OcpSettings};
use crate::simulation::{self, Driver, MeasurementNoise, Run, Shift, SimConfig};
use crate::specialist::tier::{SpecialistSet, Tier};
use crate::specialist::NoiseSpec;
use crate::track::Track;
use crate::vehicle::{CarParams, Integrator, Regime};
use serde::Serialize;

/// Which controller drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    Adaptive,
    Frozen,
    Physics,
    Oracle,
}

impl ControllerKind {
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        match text.trim() {
            "adaptive" => Ok(Self::Adaptive),
            "frozen" => Ok(Self::Frozen),
            "physics" => Ok(Self::Physics),
            "oracle" => Ok(Self::Oracle),
            other => Err(crate::Error::unknown("controller", other, "adaptive, frozen, physics, oracle")),
        }
    }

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

/// The plant's regime shift.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scenario {
    Wet,
    Fleet,
    Nominal,
    Grip,
}

impl Scenario {
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        match text.trim() {
            "wet" => Ok(Self::Wet),
            "fleet" => Ok(Self::Fleet),
            "nominal" => Ok(Self::Nominal),
            "grip" => Ok(Self::Grip),
            other => Err(crate::Error::unknown("scenario", other, "wet, fleet, nominal, grip")),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Wet => "wet",
            Self::Fleet => "fleet",
            Self::Nominal => "nominal",
            Self::Grip => "grip",
        }
    }

    /// The regime after the shift (before it: nominal).
    pub fn after(self) -> Regime {
        match self {
            Self::Wet => Regime::WET,
            Self::Fleet => Regime::FLEET,
            Self::Nominal => Regime::NOMINAL,
            Self::Grip => Regime::GRIP,
        }
    }
}

/// The reference speed of the scenarios: 1.0 m/s for the 1:43 cars, 2.5 m/s for f1tenth on the
/// track scaled by 4.3 (docs/closed-loop.md). Lateral acceleration in a hairpin is `v^2 / r`: at
/// 4.3 x 1.5 = 6.45 m/s the f1tenth car would need 48 m/s^2 in the 0.86 m hairpins, 4.7 times its
/// tyres' ~10.3 m/s^2, and spins out whatever the model; at 2.5 m/s it needs 7.3 m/s^2 (71% of
/// its grip, like the 1:43 car's 56% at 1.0 m/s) and stays inside its specialists' box (vx from
/// 2.15 m/s).
pub fn default_v_ref(car: &CarParams) -> f64 {
    if car.name == "f1tenth" {
        2.5
    } else {
        1.0
    }
}

/// One lap of `track` at `v_ref`, rounded to 0.1 s: the default shift time (and half the default
/// duration).
pub fn lap_time(track: &Track, v_ref: f64) -> f64 {
    (track.length() / v_ref * 10.0).round() / 10.0
}

/// Settings of one closed-loop experiment.
#[derive(Clone, Debug, Serialize)]
pub struct ScenarioSettings {
    pub scenario: Scenario,
    pub controller: ControllerKind,
    pub tier: Tier,
    pub v_ref: f64,
    /// Time of the regime shift, s (in `(0, duration)`).
    pub shift_at: f64,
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
    pub integrator: Integrator,
    /// Faults injected into the run (not into the warm-up).
    pub faults: crate::simulation::Faults,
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
        }
    }

    /// Checks every value; the error names the setting.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let bad = |field: &str, v: f64, range: &str| Err(crate::Error::setting(field, v, range));
        if !(self.duration.is_finite() && self.duration > 0.0 && self.duration <= 3600.0) {
            return bad("scenario.duration", self.duration, "in (0, 3600] s");
        }
        if !(self.shift_at.is_finite() && self.shift_at > 0.0 && self.shift_at < self.duration) {
            return bad(
                "scenario.shift_at",
                self.shift_at,
                &format!("inside the run, in (0, {}) s", self.duration),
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
    pub car: CarParams,
    pub physics: Ocp,
    pub ensemble: Option<Ocp>,
    pub set: Option<SpecialistSet>,
    pub solver: SolverSpec,
    pub governor: GovernorSettings,
}

impl Experiment {
    /// Builds the OCPs (the ensemble one when `set` is given).
    pub fn new(car: CarParams, set: Option<SpecialistSet>, solver: SolverSpec) -> Result<Self, crate::Error> {
        solver.validate()?;
        let physics = Ocp::physics(car.clone(), OcpSettings::default())?;
        let ensemble = match &set {
            Some(s) => Some(solver.ensemble_ocp(car.clone(), &s.refs())?),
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

    fn config(&self, s: &ScenarioSettings, regime_after: Regime, duration: f64, seed: u64) -> SimConfig {
        let noise = s.noise_spec().map(|n| MeasurementNoise { sigma: n.sigma, target: n.target, seed });
        SimConfig {
            car: self.car.clone(),
            regime: Regime::NOMINAL,
            shift: Some(Shift { at: s.shift_at.min(duration), regime: regime_after }),
            integrator: s.integrator,
            duration,
            v0: s.v_ref,
            noise,
            settle_s: s.settle_s,
            faults: s.faults,
        }
    }

    /// The Governor's estimate on nominal driving: the adaptive controller, from uniform weights,
    /// drives the nominal plant for `warmup_s`; its final weights. (With `warmup_s = 0`: uniform.)
    pub fn nominal_weights(&self, s: &ScenarioSettings, track: &Track) -> Result<Vec<f64>, crate::Error> {
        let ocp = self.ensemble_ocp()?;
        let n = ocp.np;
        let uniform = vec![1.0 / n as f64; n];
        if s.warmup_s == 0.0 {
            return Ok(uniform);
        }
        let mut cfg = self.config(s, Regime::NOMINAL, s.warmup_s, s.seed ^ 0x9e37_79b9_7f4a_7c15);
        cfg.shift = None;
        cfg.faults = crate::simulation::Faults::default();
        let adaptation = Adaptation::new(ocp, self.governor.clone(), &uniform)?;
        let solver = self.solver.build(ocp)?;
        let ctrl = Controller::new(ocp.clone(), solver, MpcSettings { v_ref: s.v_ref });
        let mut driver = Driver::Adaptive(Box::new(AdaptiveMpc::new(ctrl, adaptation)?));
        simulation::run(&cfg, track, &mut driver, |_| {});
        let Driver::Adaptive(m) = driver else { unreachable!() };
        Ok(m.weights().to_vec())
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
        let cfg = self.config(s, s.scenario.after(), s.duration, s.seed);
        let mpc = MpcSettings { v_ref: s.v_ref };
        match s.controller {
            ControllerKind::Physics | ControllerKind::Oracle => {
                let solver = self.solver.build(&self.physics)?;
                let ctrl = Controller::new(self.physics.clone(), solver, mpc);
                let mut driver = if s.controller == ControllerKind::Physics {
                    Driver::Physics(ctrl, Regime::NOMINAL)
                } else {
                    Driver::Oracle(ctrl)
                };
                Ok(simulation::run(&cfg, track, &mut driver, on_step))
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
                let mut adaptation = Adaptation::new(ocp, self.governor.clone(), w0)?;
                adaptation.adapt = s.controller == ControllerKind::Adaptive;
                let solver = self.solver.build(ocp)?;
                let ctrl = Controller::new(ocp.clone(), solver, mpc);
                let mut driver = Driver::Adaptive(Box::new(AdaptiveMpc::new(ctrl, adaptation)?));
                Ok(simulation::run(&cfg, track, &mut driver, on_step))
            }
        }
    }
}
