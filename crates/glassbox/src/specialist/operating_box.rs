//! The specialists' operating box: the range of `z = (vx, vy, omega, D, delta)` they are trained
//! on and trusted in, its probe states, and the output scales that make the three accelerations
//! comparable.

use crate::util::rng::Rng;
use crate::vehicle::{self, CarParams, Regime, NV, NZ};
use serde::{Deserialize, Serialize};

/// Ranges of the dynamic states; the inputs span their limits.
///
/// orca: closed-loop runs of the physics NMPC at 1.5 m/s on the ETHZ and built-in tracks stay
/// within `vx` 0.75..1.6 m/s, `|vy|` <= 0.24 m/s, `|omega|` <= 5.3 rad/s (measured with
/// `glassbox simulate`); the box adds margin on each side. f1tenth: the same box with the speeds
/// scaled by the track scale 4.3 (the yaw rate is scale-free).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OperatingBox {
    /// `vx` range, m/s.
    pub vx: [f64; 2],
    /// `vy` range, m/s.
    pub vy: [f64; 2],
    /// `omega` range, rad/s.
    pub omega: [f64; 2],
    /// Duty-cycle range.
    pub duty: [f64; 2],
    /// Steering range, rad.
    pub steer: [f64; 2],
}

impl OperatingBox {
    /// The box of `car` (the 1:43 box scaled by [`CarParams::track_scale`]).
    pub fn for_car(car: &CarParams) -> Self {
        let s = car.track_scale();
        let l = car.limits;
        OperatingBox {
            vx: [0.5 * s, 2.2 * s],
            vy: [-0.4 * s, 0.4 * s],
            omega: [-7.0, 7.0],
            duty: l.duty,
            steer: [-l.steer, l.steer],
        }
    }

    /// The racing envelope of `car` (`--objective race`): what the ETHZ and built-in racing laps
    /// reach, with margin. Measured on the ORCA car (docs/racing.md): `vx` up to 3.2-3.5 m/s and
    /// down to 0.11 m/s where the racer brakes into the ETHZ hairpin, `|vy|` up to 0.70 m/s,
    /// `|omega|` within 5.3 rad/s; the box takes `vx` 0.15..3.8, `|vy|` <= 0.9 and keeps
    /// `|omega|` <= 7 rad/s, scaled like [`for_car`](Self::for_car).
    pub fn racing(car: &CarParams) -> Self {
        let s = car.track_scale();
        OperatingBox { vx: [0.15 * s, 3.8 * s], vy: [-0.9 * s, 0.9 * s], ..Self::for_car(car) }
    }

    /// A box by name: `tracking` ([`for_car`](Self::for_car)) or `racing` ([`racing`](Self::racing)).
    pub fn by_name(name: &str, car: &CarParams) -> Result<Self, crate::Error> {
        match name.trim() {
            "tracking" => Ok(Self::for_car(car)),
            "racing" => Ok(Self::racing(car)),
            other => Err(crate::Error::unknown("operating box", other, "tracking, racing")),
        }
    }

    /// Checks that every range is finite and not empty; the error names the range.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let names = ["vx", "vy", "omega", "duty", "steer"];
        for (name, r) in names.iter().zip(self.ranges()) {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] < r[1]) {
                return Err(crate::Error::setting(
                    format!("operating_box.{name}"),
                    format!("{r:?}"),
                    "finite, lower below upper",
                ));
            }
        }
        Ok(())
    }

    fn ranges(&self) -> [[f64; 2]; NZ] {
        [self.vx, self.vy, self.omega, self.duty, self.steer]
    }

    /// A uniform sample of `z`.
    pub fn sample(&self, rng: &mut Rng) -> [f64; NZ] {
        let r = self.ranges();
        std::array::from_fn(|i| rng.range(r[i][0], r[i][1]))
    }

    /// Whether `z` is inside the box widened by `margin` (a fraction of each range).
    pub fn contains(&self, z: &[f64; NZ], margin: f64) -> bool {
        self.ranges().iter().zip(z).all(|(r, v)| {
            let w = margin * (r[1] - r[0]);
            *v >= r[0] - w && *v <= r[1] + w
        })
    }
}

/// Probe states: uniform samples of the operating box.
pub fn probe_states(bx: &OperatingBox, n: usize, seed: u64) -> Vec<[f64; NZ]> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| bx.sample(&mut rng)).collect()
}

/// Standard deviations of the nominal model's outputs over `probe` (the residual scales).
pub fn output_scales(car: &CarParams, probe: &[[f64; NZ]]) -> [f64; NV] {
    let ys: Vec<[f64; NV]> = probe.iter().map(|z| vehicle::accelerations(car, &Regime::NOMINAL, z)).collect();
    let std = super::mlp::Normalization::of(&ys).std;
    std::array::from_fn(|d| std[d])
}

/// The nominal model's acceleration scales over 2000 uniform samples of `car`'s tracking box
/// (seed 1): the Governor's residual scales, and the prediction error's.
pub fn nominal_output_scales(car: &CarParams) -> [f64; NV] {
    output_scales(car, &probe_states(&OperatingBox::for_car(car), 2000, 1))
}
