//! The dynamic single-track ("bicycle") model with Pacejka tyres, written once over [`Scalar`].
//!
//! State `x = [X, Y, psi, vx, vy, omega]` (position in the world frame, heading, body-frame velocities
//! and yaw rate), input `u = [D, delta]` (duty cycle, steering angle).
//!
//! ```text
//! X'     = vx cos psi - vy sin psi
//! Y'     = vx sin psi + vy cos psi
//! psi'   = omega
//! vx'    = (Frx - Ffy sin delta)/m + vy omega
//! vy'    = (Fry + Ffy cos delta)/m - vx omega
//! omega' = (Ffy lf cos delta - Fry lr)/Iz
//! Frx    = (Cm1 - Cm2 vx) D - Cr0 - Cr2 vx^2
//! alpha_f = delta - atan2(lf omega + vy, |vx|),   alpha_r = atan2(lr omega - vy, |vx|)
//! Ffy    = Df sin(Cf atan(Bf alpha_f)),           Fry = Dr sin(Cr atan(Br alpha_r))
//! ```
//!
//! The full Pacejka variant ([`TireModel::Full`], used by `orca-dd`) shifts the slip angle by `Sh`,
//! adds the curvature factor `E` and the vertical shift `Sv`:
//! `F = Sv + D sin(C atan(B a - E (B a - atan(B a))))` with `a = alpha + Sh`.
//!
//! The same generic functions serve the simulator (f64), the physics NMPC and the ODE specialists
//! (symbolic, through [`sx::Sx`]) and the data generator.

pub mod integrator;
mod params;

pub use integrator::Integrator;
pub use params::{CarParams, InputLimits, Tire, TireModel, CAR_NAMES};

use sx::Scalar;

/// Number of states.
pub const NX: usize = 6;
/// Number of inputs.
pub const NU: usize = 2;
/// Number of dynamic (velocity) states, the outputs of a specialist.
pub const NV: usize = 3;
/// Length of a specialist input `z = (vx, vy, omega, D, delta)`.
pub const NZ: usize = 5;

/// The specialists' input `z = (vx, vy, omega, D, delta)` of a state and an input: the
/// accelerations do not depend on `X, Y, psi`.
pub fn dynamic_input<S: Copy>(x: &[S; NX], u: &[S; NU]) -> [S; NZ] {
    [x[3], x[4], x[5], u[0], u[1]]
}

/// A regime: multiplicative scales of the nominal parameters.
///
/// `mu` scales the peak tyre forces (`Df`, `Dr`, and the vertical shifts `Svf`, `Svr`), `mass` scales
/// `m` and `Iz` together, `drag` scales `Cr2`. Nominal is `(1, 1, 1)`. Generic over the scalar so that
/// the physics NMPC can take the regime as a symbolic parameter.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Regime<S = f64> {
    /// Friction scale (of `Df`, `Dr`, `Svf`, `Svr`).
    pub mu: S,
    /// Mass scale (of `m` and `Iz`).
    pub mass: S,
    /// Drag scale (of `Cr2`).
    pub drag: S,
}

impl Regime<f64> {
    /// The nominal regime `(1, 1, 1)`.
    pub const NOMINAL: Regime<f64> = Regime { mu: 1.0, mass: 1.0, drag: 1.0 };
    /// Wet track: friction halves.
    pub const WET: Regime<f64> = Regime { mu: 0.5, mass: 1.0, drag: 1.0 };
    /// Fleet heterogeneity: wet, heavier and draggier.
    pub const FLEET: Regime<f64> = Regime { mu: 0.5, mass: 1.2, drag: 1.4 };
    /// Phase I adaptation step: friction 1.0 -> 1.25.
    pub const GRIP: Regime<f64> = Regime { mu: 1.25, mass: 1.0, drag: 1.0 };

    /// The regime a blend with weights `w` over `regimes` implies: `sum_i w_i theta_i` of
    /// `(mu, mass, drag)`, and the effective grip `sum_i w_i mu_i / mass_i` (what the lateral
    /// accelerations scale with, so what the data determine best). Zero weights are skipped.
    pub fn implied<'a>(w: &[f64], regimes: impl IntoIterator<Item = &'a Regime>) -> ([f64; 3], f64) {
        let (mut r, mut grip) = ([0.0; 3], 0.0);
        for (w, g) in w.iter().zip(regimes) {
            if *w != 0.0 {
                r[0] += w * g.mu;
                r[1] += w * g.mass;
                r[2] += w * g.drag;
                grip += w * g.mu / g.mass;
            }
        }
        (r, grip)
    }

    /// Largest scale a regime field takes (a friction of 10 times the nominal tyres' is not a race
    /// car any more).
    pub const MAX_SCALE: f64 = 10.0;

    /// Parses `mu=0.5,mass=1.2,drag=1.4` (any subset; missing fields stay nominal). Each value
    /// must be finite and in `(0, 10]`; a field given twice is refused.
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        let bad = |part: &str, expected: String| crate::Error::setting("regime", part, expected);
        let mut r = Self::NOMINAL;
        for (key, value) in crate::util::list::key_values(text, "regime")? {
            let part = format!("{key}={}", value.unwrap_or(""));
            let value = value.ok_or_else(|| bad(&part, "key=value".into()))?;
            let v: f64 = value.parse().map_err(|_| bad(&part, format!("a number for `{key}`")))?;
            if !(v.is_finite() && v > 0.0 && v <= Self::MAX_SCALE) {
                return Err(bad(&part, format!("a finite value in (0, {}]", Self::MAX_SCALE)));
            }
            match key {
                "mu" => r.mu = v,
                "mass" => r.mass = v,
                "drag" => r.drag = v,
                other => return Err(crate::Error::unknown("regime field", other, "mu, mass, drag")),
            }
        }
        Ok(r)
    }

    /// The regime as the scalar type of a model evaluation.
    pub fn cast<S: Scalar>(&self) -> Regime<S> {
        Regime { mu: S::cst(self.mu), mass: S::cst(self.mass), drag: S::cst(self.drag) }
    }
}

impl Default for Regime<f64> {
    fn default() -> Self {
        Self::NOMINAL
    }
}

/// Lateral tyre force of one axle for slip angle `alpha` and peak-force scale `mu`.
#[inline]
fn tire_force<S: Scalar>(model: TireModel, t: &Tire, mu: S, alpha: S) -> S {
    match model {
        TireModel::Simplified => mu * t.d * (((alpha * t.b).atan()) * t.c).sin(),
        TireModel::Full => {
            let a = alpha + t.sh;
            let ba = a * t.b;
            let inner = ba - (ba - ba.atan()) * t.e;
            mu * (S::cst(t.sv) + ((inner.atan()) * t.c).sin() * t.d)
        }
    }
}

/// The accelerations `(vx', vy', omega')` for `z = (vx, vy, omega, D, delta)` at a regime.
///
/// This is what a specialist approximates: it does not depend on the position or heading.
#[inline]
pub fn accelerations<S: Scalar>(car: &CarParams, regime: &Regime<S>, z: &[S; NZ]) -> [S; NV] {
    let [vx, vy, omega, duty, delta] = *z;
    let m = regime.mass * car.m;
    let iz = regime.mass * car.iz;
    let avx = vx.abs();
    let alpha_f = delta - (omega * car.lf + vy).atan2(avx);
    let alpha_r = (omega * car.lr - vy).atan2(avx);
    let ffy = tire_force(car.tire_model, &car.front, regime.mu, alpha_f);
    let fry = tire_force(car.tire_model, &car.rear, regime.mu, alpha_r);
    let frx = (S::cst(car.cm1) - vx * car.cm2) * duty - car.cr0 - regime.drag * car.cr2 * vx * vx;
    let (sd, cd) = (delta.sin(), delta.cos());
    [
        (frx - ffy * sd) / m + vy * omega,
        (fry + ffy * cd) / m - vx * omega,
        (ffy * cd * car.lf - fry * car.lr) / iz,
    ]
}

/// The full state derivative `x' = f(x, u)` at a regime.
#[inline]
pub fn derivative<S: Scalar>(car: &CarParams, regime: &Regime<S>, x: &[S; NX], u: &[S; NU]) -> [S; NX] {
    let [_, _, _, vx, vy, omega] = *x;
    let [a_vx, a_vy, a_om] = accelerations(car, regime, &[vx, vy, omega, u[0], u[1]]);
    kinematics_with(x, [a_vx, a_vy, a_om])
}

/// Assembles `x'` from the analytic kinematics and given accelerations `(vx', vy', omega')`.
///
/// Specialists only model the accelerations; the kinematic rows are shared and exact.
#[inline]
pub fn kinematics_with<S: Scalar>(x: &[S; NX], acc: [S; NV]) -> [S; NX] {
    let [_, _, psi, vx, vy, omega] = *x;
    let (sp, cp) = (psi.sin(), psi.cos());
    [vx * cp - vy * sp, vx * sp + vy * cp, omega, acc[0], acc[1], acc[2]]
}

/// Mirrors a state about the vehicle's longitudinal axis in a world frame whose X axis is the
/// mirror line: `(X, -Y, -psi, vx, -vy, -omega)`. The single-track model without tyre shifts is
/// invariant under this map together with `(D, -delta)`.
pub fn mirror_state(x: &[f64; NX]) -> [f64; NX] {
    [x[0], -x[1], -x[2], x[3], -x[4], -x[5]]
}

/// Mirrors an input: `(D, -delta)`.
pub fn mirror_input(u: &[f64; NU]) -> [f64; NU] {
    [u[0], -u[1]]
}

#[cfg(test)]
mod tests;
