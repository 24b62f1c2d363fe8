//! The simulated plant: the ground-truth single-track model at the plant's regime (which may
//! switch once, [`Shift`]), integrated over each sample with the input held, and its measurement
//! (Gaussian noise, [`MeasurementNoise`], and faults); [`Plant`] is the car of one run, for the
//! closed loop ([`super::run`]) or a user's own loop around a [`crate::driver::Driver`].

use super::conditions::{Change, Condition, TyreShape};
use super::faults::{FaultCounts, Faults};
use crate::control::mpcc::Objective;
use crate::driver::{Actuation, Told};
use crate::specialist::NoiseTarget;
use crate::track::Track;
use crate::util::rng::Rng;
use crate::vehicle::{self, CarParams, Integrator, Regime, NU, NV, NX};
use serde::Serialize;

/// A change of the plant's conditions ([`Condition`]): a step, a ramp or a patch of the track, to
/// a regime and a tyre, from the time `at`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Shift {
    /// Time of the shift, s.
    pub at: f64,
    /// The regime from then on (at the ramp's end; on the patch).
    pub regime: Regime,
    /// How it comes: a step (the named scenarios), a ramp or a patch.
    #[serde(skip_serializing_if = "Change::is_step")]
    pub change: Change,
    /// The tyre from then on (the car's own by default).
    #[serde(skip_serializing_if = "TyreShape::is_nominal")]
    pub tyre: TyreShape,
}

impl Shift {
    /// A step at `at` to `regime` (the named scenarios).
    pub fn step(at: f64, regime: Regime) -> Self {
        Shift { at, regime, change: Change::Step, tyre: TyreShape::default() }
    }

    /// A shift at `at` to `condition`.
    pub fn to(at: f64, condition: &Condition) -> Self {
        Shift { at, regime: condition.regime, change: condition.change, tyre: condition.tyre }
    }

    /// The condition it brings.
    pub fn condition(&self) -> Condition {
        Condition { regime: self.regime, change: self.change, tyre: self.tyre }
    }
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

/// Configuration of a run: the plant's side only (the controller's settings are its own,
/// [`crate::driver::DriverSettings`]).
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
            objective: Default::default(),
            operating_box: None,
        }
    }

    /// The plant's regime at time `t` and arc length `s` (m; a patch depends on it).
    pub fn regime_at(&self, t: f64, s: f64) -> Regime {
        self.regime_with(self.shift, t, s).0
    }

    /// The plant's regime at time `t` and arc length `s` with the shift `shift` (the one a run
    /// resolved), and whether the shift's tyre is on.
    pub fn regime_with(&self, shift: Option<Shift>, t: f64, s: f64) -> (Regime, bool) {
        match shift {
            Some(sh) => sh.condition().at(&self.regime, sh.at, t, s),
            None => (self.regime, false),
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

/// The sensors' reading at one sample: what the controller sees and what the Governor sees (the
/// same unless only the Governor's measurement is noisy), and whether the controller's next
/// solve is to fail (an injected fault).
#[derive(Clone, Copy, Debug)]
pub struct Measurement {
    /// The controller's measurement.
    pub controller: [f64; NX],
    /// The Governor's measurement.
    pub governor: [f64; NX],
    /// An injected solver failure at this sample ([`crate::driver::Driver::inject_solver_failure`]).
    pub fail_solve: bool,
}

/// What the plant did over one sample ([`Plant::advance`]).
#[derive(Clone, Copy, Debug)]
pub struct PlantStep {
    /// The sample's time, s.
    pub t: f64,
    /// The true state at `t` (before the sample's motion).
    pub x: [f64; NX],
    /// The plant's regime over the sample.
    pub regime: Regime,
    /// The true state's projection on the track: arc length and lateral offset.
    pub s: f64,
    /// The lateral offset, m (positive to the left).
    pub lateral: f64,
    /// Distance driven along the track so far, m.
    pub progress: f64,
    /// Whether the regime shift has come by `t`.
    pub shifted: bool,
    /// The input at the wheels at the end of the sample.
    pub u_end: [f64; NU],
}

/// The car of one run: its true state, its regime schedule (the shift; when racing, after the
/// first lap), its sensors (noise and faults) and its wheels (the input held, and the one on its
/// way under a latency). Per sample: [`Plant::measure`], hand the measurement to the controller,
/// [`Plant::actuate`] with its command, [`Plant::advance`].
pub struct Plant {
    cfg: SimConfig,
    track: Track,
    ts: f64,
    k: usize,
    x: [f64; NX],
    rng: Rng,
    frng: Rng,
    counts: FaultCounts,
    last_meas: ([f64; NX], [f64; NX]),
    delayed: Option<[f64; NU]>,
    wheels: Actuation,
    shift: Option<Shift>,
    progress: f64,
    /// The arc length of the last sample's start (`None` before the first sample).
    last_s: Option<f64>,
    /// The current state's projection on the track (a patch's regime depends on it).
    here: crate::track::Projection,
    /// The car with the shift's tyre (the car's own when the shift keeps it).
    shifted_car: CarParams,
}

impl Plant {
    /// The plant of `cfg` on `track`, sampled every `ts` s, starting at [`start_state`] with the
    /// input `u0` at the wheels.
    pub fn new(cfg: &SimConfig, track: &Track, ts: f64, u0: [f64; NU]) -> Self {
        // the shift in force: at its time, or (racing) when the first lap is completed
        let shift = match cfg.shift {
            Some(sh) if cfg.objective == Objective::Race => Some(Shift { at: f64::INFINITY, ..sh }),
            other => other,
        };
        let x = start_state(track, cfg.v0);
        let here = track.project([x[0], x[1]], None);
        let shifted_car = cfg.shift.map_or(cfg.car.clone(), |sh| sh.tyre.apply(&cfg.car));
        Plant {
            here,
            shifted_car,
            rng: Rng::new(cfg.noise.map_or(0, |n| n.seed)),
            frng: Rng::new(cfg.faults.seed ^ 0xfa17_5eed),
            cfg: cfg.clone(),
            track: track.clone(),
            ts,
            k: 0,
            x,
            counts: FaultCounts::default(),
            last_meas: (x, x),
            delayed: None,
            wheels: Actuation::new(u0),
            shift,
            progress: 0.0,
            last_s: None,
        }
    }

    /// The current sample's time, s.
    pub fn time(&self) -> f64 {
        self.k as f64 * self.ts
    }

    /// Samples taken.
    pub fn samples(&self) -> usize {
        self.k
    }

    /// The true state.
    pub fn state(&self) -> &[f64; NX] {
        &self.x
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The shift as resolved so far (racing: at the first completed lap; `at` infinite before).
    pub fn shift(&self) -> Option<Shift> {
        self.shift
    }

    /// The faults injected so far.
    pub fn fault_counts(&self) -> FaultCounts {
        self.counts
    }

    /// The plant's regime at time `t` and arc length `s` (the shift as resolved so far).
    pub fn regime_at(&self, t: f64, s: f64) -> Regime {
        self.cfg.regime_with(self.shift, t, s).0
    }

    /// The car's arc length on the track now, m.
    pub fn arc_length(&self) -> f64 {
        self.here.s
    }

    /// What the oracle is told at this sample: the regime over the last sample, now and over the
    /// next (where the car will be then: its arc length advanced by its speed).
    pub fn told(&self) -> Told {
        let (t, ts, s) = (self.time(), self.ts, self.here.s);
        let s_next = (s + self.x[3] * ts).rem_euclid(self.track.length());
        let s_last = self.last_s.unwrap_or(s);
        Told {
            last: self.regime_at(t - ts, s_last),
            now: self.regime_at(t, s),
            next: self.regime_at(t + ts, s_next),
        }
    }

    /// The true accelerations over the sample that ended now at the point `(x, u)` (a
    /// prediction's reference).
    pub fn true_accelerations(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NV] {
        let z = vehicle::dynamic_input(x, u);
        let s_last = self.last_s.unwrap_or(self.here.s);
        let (regime, tyre) = self.cfg.regime_with(self.shift, self.time() - self.ts, s_last);
        let car = if tyre { &self.shifted_car } else { &self.cfg.car };
        vehicle::accelerations(car, &regime, &z)
    }

    /// The sample's start: an input due by now has reached the wheels; the sensors' reading of
    /// the current state: noise, then faults (NaN bursts, stale measurements, spikes; uniform
    /// draws in a fixed order, whichever faults are on).
    pub fn measure(&mut self) -> Measurement {
        let (k, ts, x) = (self.k, self.ts, self.x);
        self.wheels.arrive(self.time(), ts);
        let (mut y_ctrl, mut y_gov) = match self.cfg.noise {
            Some(n) if n.sigma > 0.0 => {
                let y = add_noise(&x, n.sigma, &mut self.rng);
                match n.target {
                    NoiseTarget::Governor => (x, y),
                    NoiseTarget::GovernorAndController => (y, y),
                }
            }
            _ => (x, x),
        };
        let mut fail_solve = false;
        if self.cfg.faults.any() {
            let f = &self.cfg.faults;
            let (u_drop, u_spike, u_fail) = (self.frng.uniform(), self.frng.uniform(), self.frng.uniform());
            let period = (f.nan_period_s / ts).round().max(1.0) as usize;
            if f.nan_burst > 0 && k >= period && k % period < f.nan_burst {
                let v = if (k / period) % 2 == 1 { f64::NAN } else { f64::INFINITY };
                y_ctrl = [v; NX];
                y_gov = [v; NX];
                self.counts.nan_measurements += 1;
            } else if k > 0 && u_drop < f.drop_rate {
                (y_ctrl, y_gov) = self.last_meas;
                self.counts.dropped_measurements += 1;
            } else if u_spike < f.spike_rate {
                let y = add_noise(&y_ctrl, f.spike_sigma, &mut self.frng);
                (y_ctrl, y_gov) = (y, y);
                self.counts.noise_spikes += 1;
            }
            if u_fail < f.solver_failure_rate {
                fail_solve = true;
                self.counts.injected_solver_failures += 1;
            }
            self.last_meas = (y_ctrl, y_gov);
        }
        Measurement { controller: y_ctrl, governor: y_gov, fail_solve }
    }

    /// The controller's command `u`, sent at this sample, reaches the wheels `latency_s` later
    /// (at once when 0; one sample late with an actuator-delay fault). Call it only for a
    /// sample at which the controller solved.
    pub fn actuate(&mut self, u: &[f64; NU], latency_s: f64) {
        let u = if self.cfg.faults.actuator_delay {
            self.counts.delayed_inputs += 1;
            self.delayed.replace(*u).unwrap_or(*u)
        } else {
            *u
        };
        self.wheels.send(self.time(), latency_s, u);
    }

    /// The sample's end: the true state's progress along the track (racing: the shift comes with
    /// the first completed lap), then the motion over the sample, the held input first and the
    /// arriving one from its arrival. Returns what the record needs of the sample.
    pub fn advance(&mut self) -> PlantStep {
        let (t, ts, x) = (self.time(), self.ts, self.x);
        let switch = self.wheels.switch(t, ts);
        let u_end = self.wheels.at_end(t, ts);
        let pr = self.here;
        if let Some(ls) = self.last_s {
            let l = self.track.length();
            let mut ds = pr.s - ls;
            if ds < -0.5 * l {
                ds += l;
            } else if ds > 0.5 * l {
                ds -= l;
            }
            if ds.is_finite() {
                self.progress += ds;
            }
        }
        self.last_s = Some(pr.s);
        if let Some(sh) = &mut self.shift {
            if sh.at == f64::INFINITY && self.progress >= self.track.length() {
                sh.at = t + ts;
            }
        }
        let shifted = self.shift.is_some_and(|s| t >= s.at);
        let (regime, tyre) = self.cfg.regime_with(self.shift, t, pr.s);
        let car = if tyre { &self.shifted_car } else { &self.cfg.car };
        let integrator = self.cfg.integrator;
        let f = |u: [f64; NU]| move |x: &[f64; NX]| vehicle::derivative(car, &regime, x, &u);
        self.x = match switch {
            Some((tau, un)) => {
                let mut x = x;
                if tau > 0.0 {
                    x = integrator.step(f(self.wheels.u), &x, tau);
                }
                integrator.step(f(un), &x, ts - tau)
            }
            None => integrator.step(f(self.wheels.u), &x, ts),
        };
        self.wheels.end_sample(t, ts);
        self.k += 1;
        self.here = self.track.project([self.x[0], self.x[1]], self.last_s);
        PlantStep { t, x, regime, s: pr.s, lateral: pr.lateral, progress: self.progress, shifted, u_end }
    }
}
