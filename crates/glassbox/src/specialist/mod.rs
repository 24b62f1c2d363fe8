//! Specialists: models of the accelerations `(vx', vy', omega')` of one regime, as functions of
//! `z = (vx, vy, omega, D, delta)` (the kinematic rows are shared and exact, see
//! [`crate::vehicle::kinematics_with`]).
//!
//! Four kinds behind one trait ([`Specialist`]): the exact model at a regime (Tier 1, the
//! ceiling), the same with measurement noise (Tier 2: the noise is on the measured state the
//! Governor and the controller see, [`NoiseSpec`]), and MLPs trained Adam-only (Tier 3a) or
//! Adam then L-BFGS (Tier 3b). Every specialist evaluates on `f64` and builds its graph on
//! [`sx`], so the blended model stays one traceable expression.

pub mod mlp;
pub mod operating_box;
pub mod provenance;
pub mod store;
pub mod tier;

pub use mlp::{Dense, Mlp, Normalization};
pub use operating_box::OperatingBox;

use crate::vehicle::{self, CarParams, Regime, NV, NZ};
use serde::{Deserialize, Serialize};
use sx::{Graph, Scalar, Sx};

/// What a specialist is.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpecialistKind {
    /// Tier 1: the ground-truth model at its regime.
    Ode,
    /// Tier 2: the ground-truth model, its inputs measured with noise.
    NoisyOde,
    /// Tier 3a: an MLP trained with Adam.
    MlpAdam,
    /// Tier 3b: an MLP trained with Adam, then L-BFGS.
    MlpHybrid,
}

/// A model of the accelerations of one regime.
pub trait Specialist {
    /// Which kind it is (ODE, noisy ODE, MLP).
    fn kind(&self) -> SpecialistKind;
    /// The regime it was made for.
    fn regime(&self) -> Regime;
    /// `(vx', vy', omega')` at `z`.
    fn eval(&self, z: &[f64; NZ]) -> [f64; NV];
    /// The same on the graph (the caller chooses the scope).
    fn eval_sx(&self, g: &Graph, z: &[Sx; NZ]) -> [Sx; NV];
}

/// Tier 1: the exact single-track model at a regime.
#[derive(Clone, Debug, PartialEq)]
pub struct OdeSpecialist {
    /// The car.
    pub car: CarParams,
    /// The regime it models.
    pub regime: Regime,
}

impl Specialist for OdeSpecialist {
    fn kind(&self) -> SpecialistKind {
        SpecialistKind::Ode
    }
    fn regime(&self) -> Regime {
        self.regime
    }
    fn eval(&self, z: &[f64; NZ]) -> [f64; NV] {
        vehicle::accelerations(&self.car, &self.regime, z)
    }
    fn eval_sx(&self, _g: &Graph, z: &[Sx; NZ]) -> [Sx; NV] {
        vehicle::accelerations(&self.car, &self.regime.cast(), z)
    }
}

/// Where Tier 2's measurement noise enters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseTarget {
    /// Only the Governor's transitions.
    Governor,
    /// The Governor's transitions and the controller's measurement.
    GovernorAndController,
}

/// Gaussian measurement noise: standard deviation `sigma` in the units of each state (the
/// paper's 0.05), on the states the target sees.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseSpec {
    /// Standard deviation, in each state's units.
    pub sigma: f64,
    /// Who sees the noisy measurement.
    pub target: NoiseTarget,
}

impl Default for NoiseSpec {
    fn default() -> Self {
        NoiseSpec { sigma: 0.05, target: NoiseTarget::Governor }
    }
}

/// Tier 2: the exact model at a regime; its noise is a property of the measurements it is fed
/// ([`NoiseSpec`]), applied by the caller.
#[derive(Clone, Debug, PartialEq)]
pub struct NoisyOdeSpecialist {
    /// The exact model.
    pub ode: OdeSpecialist,
    /// The noise of its measurements.
    pub noise: NoiseSpec,
}

impl Specialist for NoisyOdeSpecialist {
    fn kind(&self) -> SpecialistKind {
        SpecialistKind::NoisyOde
    }
    fn regime(&self) -> Regime {
        self.ode.regime
    }
    fn eval(&self, z: &[f64; NZ]) -> [f64; NV] {
        self.ode.eval(z)
    }
    fn eval_sx(&self, g: &Graph, z: &[Sx; NZ]) -> [Sx; NV] {
        self.ode.eval_sx(g, z)
    }
}

/// Tier 3: a trained MLP (`5 -> 64 -> 64 -> 64 -> 3`, tanh, Z-scored inputs and outputs).
#[derive(Clone, Debug, PartialEq)]
pub struct MlpSpecialist {
    /// The network.
    pub mlp: Mlp,
    /// The regime it was trained on.
    pub regime: Regime,
    /// [`SpecialistKind::MlpAdam`] or [`SpecialistKind::MlpHybrid`].
    pub kind: SpecialistKind,
}

impl Specialist for MlpSpecialist {
    fn kind(&self) -> SpecialistKind {
        self.kind
    }
    fn regime(&self) -> Regime {
        self.regime
    }
    fn eval(&self, z: &[f64; NZ]) -> [f64; NV] {
        let y = self.mlp.forward(z);
        [y[0], y[1], y[2]]
    }
    fn eval_sx(&self, g: &Graph, z: &[Sx; NZ]) -> [Sx; NV] {
        let y = self.mlp.forward_sx(g, z);
        [y[0], y[1], y[2]]
    }
}

/// A specialist with a fault: it returns NaN wherever `vx > vx_max` (fault injection, `simulate
/// --faults specialist-nan=I@VX`). On the graph: `Psi + 1e-300 sqrt(vx_max - vx)`, which is the
/// inner specialist's value to the last bit below the threshold and NaN above it.
pub struct FaultySpecialist {
    /// The specialist it wraps.
    pub inner: Box<dyn Specialist + Send + Sync>,
    /// Above this `vx` it returns NaN.
    pub vx_max: f64,
}

impl Specialist for FaultySpecialist {
    fn kind(&self) -> SpecialistKind {
        self.inner.kind()
    }
    fn regime(&self) -> Regime {
        self.inner.regime()
    }
    fn eval(&self, z: &[f64; NZ]) -> [f64; NV] {
        let y = self.inner.eval(z);
        let poison = 1e-300 * (self.vx_max - z[0]).sqrt();
        [y[0] + poison, y[1] + poison, y[2] + poison]
    }
    fn eval_sx(&self, g: &Graph, z: &[Sx; NZ]) -> [Sx; NV] {
        let y = self.inner.eval_sx(g, z);
        let poison = (Sx::from(self.vx_max) - z[0]).sqrt() * 1e-300;
        [y[0] + poison, y[1] + poison, y[2] + poison]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ode_specialist_on_the_graph_equals_f64() {
        let s = OdeSpecialist { car: CarParams::orca(), regime: Regime::FLEET };
        let g = Graph::new();
        let zs = g.symbols("z", NZ);
        let z: [Sx; NZ] = std::array::from_fn(|i| zs[i]);
        let y = s.eval_sx(&g, &z);
        let f = sx::Function::compile("ode", &g, &zs, &y).unwrap();
        let point = [1.2, 0.1, -2.0, 0.6, 0.2];
        let mut out = [0.0; NV];
        f.eval(&point, &mut out, &mut f.workspace()).unwrap();
        let want = s.eval(&point);
        for i in 0..NV {
            assert!(
                (out[i] - want[i]).abs() <= 1e-12 * (1.0 + want[i].abs()),
                "{i}: {} vs {}",
                out[i],
                want[i]
            );
        }
    }
}
