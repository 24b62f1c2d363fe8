//! A reference speed the grip can carry: the tracking controller's speed ceiling.
//!
//! A car at speed `v` in a corner of radius `r` needs the lateral acceleration `v^2 / r`; its tyres
//! give about `g a_max` where `a_max = (D_f + D_r) / m` is the nominal car's peak (the peak
//! lateral forces over the mass) and `g = mu / mass` the effective grip of the regime (the forces
//! scale with `mu`, the acceleration with `1 / mass`). So on a track whose tightest corner has the
//! radius `r_min` the speed that uses the fraction `u` of the grip there is
//!
//! ```text
//! v_max(g) = sqrt(u a_max r_min g),
//! ```
//!
//! and the controller tracks `min(v_ref, v_max(g))` with `g` what it believes: the blend's grip,
//! or, where the library does not explain the car ([`super::novelty`]), the smaller of that and
//! the grip the data point to (beyond the hull), with a margin (the blend the controller plans with
//! is wrong there, [`GripSpeed::unexplained`]). The ceiling falls at once and rises at most by
//! `rise` m/s per second, so that a grip that comes back is tested gently. `u` defaults to 1.15:
//! the MPC cuts the hairpins inside the track's width, so its path's radius is above the centre
//! line's, and at 1.15 the wet car (grip 0.5) keeps the study's 1 m/s on ETHZ while mu 0.35 and
//! 0.25 are slowed to 0.85 and 0.72 m/s (docs/beyond-the-library.md has the measurements).

use crate::track::Track;
use crate::vehicle::CarParams;
use serde::Serialize;

/// How the tracking controller chooses its speed, as a user says it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpeedChoice {
    /// `grip` with the consistent Governor on the tracking objective; `fixed` for the paper's
    /// protocol (its Governor) and for racing (the MPCC has its own friction limit).
    #[default]
    Auto,
    /// The reference speed as given (the paper's protocol).
    Fixed,
    /// The reference speed as a ceiling under the speed the believed grip carries.
    Grip,
}

impl SpeedChoice {
    /// `auto`, `fixed` or `grip`.
    pub fn name(self) -> &'static str {
        match self {
            SpeedChoice::Auto => "auto",
            SpeedChoice::Fixed => "fixed",
            SpeedChoice::Grip => "grip",
        }
    }

    /// The choice called `name`; the error lists the valid names.
    pub fn parse(name: &str) -> Result<Self, crate::Error> {
        use SpeedChoice::*;
        [Auto, Fixed, Grip]
            .into_iter()
            .find(|k| k.name() == name.trim())
            .ok_or_else(|| crate::Error::unknown("speed", name, "auto, fixed, grip"))
    }
}

/// The grip-aware speed ceiling's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GripSpeed {
    /// The fraction `u` of the grip used in the tightest corner.
    pub utilisation: f64,
    /// The most the ceiling rises per second, m/s^2.
    pub rise: f64,
    /// The fraction of `utilisation` used while the library does not explain the car: its blend
    /// is then wrong in the corners, so the car keeps a margin on the grip the data point to
    /// (ETHZ, mu 0.25: at the full utilisation the car left the track by 2 mm for 11 samples, at
    /// 0.85 it does not).
    pub unexplained: f64,
}

impl Default for GripSpeed {
    fn default() -> Self {
        GripSpeed { utilisation: 1.15, rise: 0.5, unexplained: 0.85 }
    }
}

impl GripSpeed {
    /// Checks every value; the error names the setting.
    pub fn validate(&self) -> Result<(), crate::Error> {
        if !(self.utilisation.is_finite() && self.utilisation > 0.0 && self.utilisation <= 10.0) {
            return Err(crate::Error::setting("grip_speed.utilisation", self.utilisation, "in (0, 10]"));
        }
        if !(self.unexplained.is_finite() && self.unexplained > 0.0 && self.unexplained <= 1.0) {
            return Err(crate::Error::setting("grip_speed.unexplained", self.unexplained, "in (0, 1]"));
        }
        if !(self.rise.is_finite() && self.rise > 0.0 && self.rise <= 1e3) {
            return Err(crate::Error::setting("grip_speed.rise", self.rise, "in (0, 1000] m/s^2"));
        }
        Ok(())
    }

    /// `u a_max r_min` of `car` on `track`, m^2/s^2: the squared speed the nominal grip carries.
    pub fn reach(&self, car: &CarParams, track: &Track) -> f64 {
        let a_max = (car.front.d + car.rear.d) / car.m;
        self.utilisation * a_max * track.min_radius()
    }
}

/// The ceiling's state: the reach on the track, the ceiling in force.
#[derive(Clone, Copy, Debug)]
pub struct SpeedCeiling {
    settings: GripSpeed,
    reach: f64,
    ceiling: f64,
}

impl SpeedCeiling {
    /// A ceiling with `settings` for `car` on `track`.
    pub fn new(settings: GripSpeed, car: &CarParams, track: &Track) -> Self {
        SpeedCeiling { settings, reach: settings.reach(car, track), ceiling: f64::INFINITY }
    }

    /// The speed the grip `g` carries, m/s.
    pub fn carried(&self, grip: f64) -> f64 {
        (self.reach * grip.max(0.0)).sqrt()
    }

    /// The ceiling after a sample of `ts` s at the believed grip `grip` (a non-finite grip keeps
    /// it); `unexplained`: the library does not explain the car, keep the margin
    /// ([`GripSpeed::unexplained`]).
    pub fn update(&mut self, grip: f64, unexplained: bool, ts: f64) -> f64 {
        if grip.is_finite() {
            let margin = if unexplained { self.settings.unexplained } else { 1.0 };
            let v = self.carried(grip * margin);
            self.ceiling = v.min(self.ceiling + self.settings.rise * ts);
        }
        self.ceiling
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ceiling_follows_the_square_root_of_the_grip_and_rises_slowly() {
        let car = CarParams::orca();
        let track = Track::builtin();
        let s = GripSpeed::default();
        let mut c = SpeedCeiling::new(s, &car, &track);
        let a_max = (car.front.d + car.rear.d) / car.m;
        let want = (s.utilisation * a_max * track.min_radius() * 0.25).sqrt();
        assert!((c.carried(0.25) - want).abs() < 1e-12);
        assert!((c.carried(1.0) / c.carried(0.25) - 2.0).abs() < 1e-12, "sqrt of the grip");
        // falls at once, rises by rise * ts per sample
        let low = c.update(0.25, false, 0.02);
        assert_eq!(low, c.carried(0.25));
        assert!((c.update(1.0, false, 0.02) - (low + 0.5 * 0.02)).abs() < 1e-12);
        assert_eq!(c.update(f64::NAN, false, 0.02), low + 0.5 * 0.02, "a non-finite grip keeps it");
        let margin = c.update(0.25, true, 0.02);
        assert!((margin - c.carried(0.25 * s.unexplained)).abs() < 1e-12, "the margin when unexplained");
        assert!(GripSpeed { utilisation: 0.0, ..s }
            .validate()
            .unwrap_err()
            .to_string()
            .contains("utilisation"));
    }
}
