//! The simulated plant: the ground-truth single-track model at the plant's regime (which may
//! switch once, [`Shift`]), integrated over each sample with the input held, and its measurement
//! (Gaussian noise, [`MeasurementNoise`]).

use super::faults::Faults;
use crate::specialist::NoiseTarget;
use crate::track::Track;
use crate::util::rng::Rng;
use crate::vehicle::{CarParams, Integrator, Regime, NX};
use serde::Serialize;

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
    /// Standard deviation, in each state's units.
    pub sigma: f64,
    /// Who sees the noisy measurement.
    pub target: NoiseTarget,
    /// Seed of the noise.
    pub seed: u64,
}

/// Configuration of a run.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// The car.
    pub car: CarParams,
    /// The plant's regime (before the shift).
    pub regime: Regime,
    /// The regime shift, if any.
    pub shift: Option<Shift>,
    /// The plant's integrator.
    pub integrator: Integrator,
    /// Simulated time, s.
    pub duration: f64,
    /// Initial forward speed, m/s.
    pub v0: f64,
    /// Measurement noise, if any.
    pub noise: Option<MeasurementNoise>,
    /// The pre-shift window starts here (the start-up is not part of it), s.
    pub settle_s: f64,
    /// Injected faults (none by default).
    pub faults: Faults,
    /// Latency and delay compensation (synchronous by default).
    pub real_time: super::real_time::RealTime,
    /// A state estimator between the sensors and the controller (`None`: the controller sees the
    /// measurement, the paper's protocol). The Governor regresses on the raw measurement either
    /// way (docs/closed-loop.md).
    pub estimator: Option<crate::estimation::EkfSettings>,
    /// The adaptive controller's estimator in place of [`SimConfig::estimator`] and of the
    /// Governor's weights: the joint state and weight filter ([`crate::estimation::joint`];
    /// `None`: the Governor sets the weights).
    pub joint: Option<crate::estimation::JointSettings>,
    /// With an estimator: the Governor regresses on the estimate instead of the raw measurement.
    pub governor_on_estimate: bool,
    /// With an estimator: the Governor evaluates the specialists at the estimate and takes the
    /// velocity changes from the raw measurement ([`crate::adaptation::Adaptation::prepare_with`]).
    pub governor_regressors_on_estimate: bool,
    /// What the controller optimises. Racing ([`Objective::Race`]): the shift comes when the car
    /// completes its first lap (the first sample whose progress reaches the track's length), not
    /// at [`Shift::at`], since the lap time depends on the controller (the summary reports the
    /// time it came at; none when no lap was completed), and the summary carries the racing
    /// metrics ([`super::metrics::RaceSummary`]).
    ///
    /// [`Objective::Race`]: crate::control::mpcc::Objective::Race
    pub objective: crate::control::mpcc::Objective,
    /// The specialists' operating box, for the time spent outside it (`None`: the car's
    /// tracking box, [`crate::specialist::OperatingBox::for_car`]).
    pub operating_box: Option<crate::specialist::OperatingBox>,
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
            real_time: Default::default(),
            estimator: None,
            joint: None,
            governor_on_estimate: false,
            governor_regressors_on_estimate: false,
            objective: Default::default(),
            operating_box: None,
        }
    }

    /// The plant's regime at time `t`.
    pub fn regime_at(&self, t: f64) -> Regime {
        self.regime_with(self.shift, t)
    }

    /// The plant's regime at time `t` with the shift `shift` (the one a run resolved).
    pub fn regime_with(&self, shift: Option<Shift>, t: f64) -> Regime {
        match shift {
            Some(s) if t >= s.at => s.regime,
            _ => self.regime,
        }
    }

    /// Number of samples of the run.
    pub fn steps(&self, ts: f64) -> usize {
        (self.duration / ts).round() as usize
    }
}

/// Where a run starts: on the centre line at `s = 0`, aligned with it, at speed `v0`.
pub fn start_state(track: &Track, v0: f64) -> [f64; NX] {
    let p = track.position(0.0);
    [p[0], p[1], track.heading(0.0), v0, 0.0, 0.0]
}

pub(crate) fn add_noise(x: &[f64; NX], sigma: f64, rng: &mut Rng) -> [f64; NX] {
    std::array::from_fn(|i| x[i] + sigma * rng.normal())
}
