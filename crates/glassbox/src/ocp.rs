//! The NMPC's optimal control problem, built once on the symbolic graph.
//!
//! Horizon `H`, sample time `Ts`, explicit-Euler multiple shooting
//! `x_{k+1} = F(x_k, u_k; p) = x_k + Ts f(x_k, u_k; p)`, cost
//!
//! ```text
//! J = ||p_H - r_H||^2_P + sum_{k=0}^{H-1} ( ||p_{k+1} - r_{k+1}||^2_Q + ||u_k - u_{k-1}||^2_R ),
//! u_{-1} = u_prev,
//! ```
//!
//! with `p` the position `(X, Y)`, `Q = q_pos I`, `P = p_terminal I` (DESIGN: `P = Q`), `R =
//! diag(R_D, R_delta)`, input bounds, and the steering-rate limit `|delta_k - delta_{k-1}| <=
//! rate Ts`. Everything that changes between samples is a parameter: `x_0`, `u_prev`, the reference
//! and the model parameters `p` (regime scales of the physics model; ensemble weights later).
//! Changing a parameter never rebuilds anything.
//!
//! The stage function and its Jacobians `A = dF/dx`, `B = dF/du` are one compiled tape evaluated
//! over all stages in a single lane-batched call.

use crate::vehicle::{self, CarParams, Regime, NU, NX};
use serde::{Deserialize, Serialize};
use std::time::Instant;
use sx::{Function, Graph, Sx, Workspace, LANES};

/// Settings of the OCP (the paper's values by default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OcpSettings {
    pub horizon: usize,
    pub ts: f64,
    /// Position weight `Q = q_pos I`.
    pub q_pos: f64,
    /// Terminal position weight `P = p_terminal I`.
    pub p_terminal: f64,
    /// Input-rate weights `(R_D, R_delta)`.
    pub r: [f64; 2],
}

impl Default for OcpSettings {
    fn default() -> Self {
        OcpSettings { horizon: 15, ts: 0.02, q_pos: 10.0, p_terminal: 10.0, r: [0.1, 1.0] }
    }
}

impl OcpSettings {
    /// Weight of the position error at stage `k` (`1..=h`): `Q`, and `Q + P` at the last stage.
    pub fn position_weight(&self, k: usize, h: usize) -> f64 {
        if k == h {
            self.q_pos + self.p_terminal
        } else {
            self.q_pos
        }
    }

    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let bad = |f: &str, v: f64| crate::Error::Value(format!("ocp.{f} = {v} must be finite and positive"));
        if self.horizon == 0 || self.horizon >= LANES {
            return Err(crate::Error::Value(format!(
                "ocp.horizon = {} must be in 1..={} (the stages are one {LANES}-lane evaluation)",
                self.horizon,
                LANES - 1
            )));
        }
        for (f, v) in [("ts", self.ts), ("q_pos", self.q_pos), ("p_terminal", self.p_terminal)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(f, v));
            }
        }
        for (i, v) in self.r.iter().enumerate() {
            if !(v.is_finite() && *v > 0.0) {
                return Err(bad(&format!("r[{i}]"), *v));
            }
        }
        Ok(())
    }
}

/// Which dynamics the OCP uses.
#[derive(Clone, Debug, PartialEq)]
pub enum ModelKind {
    /// The single-track model with the regime scales `(mu, mass, drag)` as parameters.
    Physics,
}

/// Outputs of the stage tape: `F` (6), `A` (6 x 6, row-major), `B` (6 x 2, row-major).
pub const STAGE_OUT: usize = NX + NX * NX + NX * NU;

/// The OCP: settings, car, and the compiled stage functions.
pub struct Ocp {
    pub settings: OcpSettings,
    pub car: CarParams,
    pub model: ModelKind,
    /// Number of model parameters.
    pub np: usize,
    /// `[x, u, p] -> [F, A, B]`.
    pub stage: Function,
    /// `[x, u, p] -> F` (for line searches).
    pub stage_value: Function,
    /// `[x, u, p, lambda] -> lower triangle of d^2 (lambda' F) / d(x, u)^2` (36 entries, row by
    /// row): the dynamics' share of the exact Lagrangian Hessian.
    pub stage_hessian: Function,
    /// Time to build the graph and compile, ms.
    pub build_ms: f64,
    /// Graph nodes of the stage model.
    pub graph_nodes: usize,
}

impl Ocp {
    /// The physics OCP for `car`.
    pub fn physics(car: CarParams, settings: OcpSettings) -> Result<Self, crate::Error> {
        settings.validate()?;
        let start = Instant::now();
        let g = Graph::new();
        let x = g.symbols("x", NX);
        let u = g.symbols("u", NU);
        let p = g.symbols("regime", 3);
        let regime = Regime { mu: p[0], mass: p[1], drag: p[2] };
        let xs: [Sx; NX] = std::array::from_fn(|i| x[i]);
        let us: [Sx; NU] = [u[0], u[1]];
        let f = g.scope("physics", || vehicle::derivative(&car, &regime, &xs, &us));
        let ts = settings.ts;
        let next: Vec<Sx> = (0..NX).map(|i| xs[i] + f[i] * ts).collect();
        let (stage, stage_value, stage_hessian) = compile_stage(&g, &x, &u, &p, &next)?;
        Ok(Ocp {
            settings,
            car,
            model: ModelKind::Physics,
            np: 3,
            stage,
            stage_value,
            stage_hessian,
            build_ms: start.elapsed().as_secs_f64() * 1e3,
            graph_nodes: g.len(),
        })
    }

    pub fn horizon(&self) -> usize {
        self.settings.horizon
    }

    /// Input bounds and rate limit of the car.
    pub fn limits(&self) -> vehicle::InputLimits {
        self.car.limits
    }

    /// The true cost `J` of a trajectory (`x` holds `x_0..x_H`, `u` holds `u_0..u_{H-1}`, the
    /// reference `r_1..r_H`).
    pub fn cost(&self, x: &[f64], u: &[f64], u_prev: &[f64; 2], reference: &[[f64; 2]]) -> f64 {
        let s = &self.settings;
        let h = s.horizon;
        let mut j = 0.0;
        for k in 0..h {
            let xk = &x[(k + 1) * NX..(k + 2) * NX];
            let w = s.position_weight(k + 1, h);
            j += w * ((xk[0] - reference[k][0]).powi(2) + (xk[1] - reference[k][1]).powi(2));
            let up = if k == 0 { &u_prev[..] } else { &u[(k - 1) * NU..k * NU] };
            for i in 0..NU {
                j += s.r[i] * (u[k * NU + i] - up[i]).powi(2);
            }
        }
        j
    }
}

/// Number of entries of the stage Hessian's lower triangle.
pub const STAGE_HESS: usize = (NX + NU) * (NX + NU + 1) / 2;

/// Compiles `[x, u, p] -> [F, dF/dx, dF/du]`, `[x, u, p] -> F` and the stage Lagrangian Hessian.
pub(crate) fn compile_stage(
    g: &Graph,
    x: &[Sx],
    u: &[Sx],
    p: &[Sx],
    next: &[Sx],
) -> Result<(Function, Function, Function), crate::Error> {
    let mut xu = x.to_vec();
    xu.extend_from_slice(u);
    let jac = g.jacobian(next, &xu); // 6 x 8: [A | B]
    let mut outs = next.to_vec();
    for i in 0..NX {
        for j in 0..NX {
            outs.push(jac.get(i, j));
        }
    }
    for i in 0..NX {
        for j in 0..NU {
            outs.push(jac.get(i, NX + j));
        }
    }
    let mut inputs = xu.clone();
    inputs.extend_from_slice(p);
    let err = |e: sx::SxError| crate::Error::Value(format!("compiling the stage function: {e}"));
    let stage = Function::compile("stage", g, &inputs, &outs).map_err(err)?;
    let value = Function::compile("stage_value", g, &inputs, next).map_err(err)?;
    let lam = g.symbols("lambda", NX);
    let hess = g.lagrangian_hessian(Sx::ZERO, Sx::ZERO, next, &lam, &xu);
    let mut lower = Vec::with_capacity(STAGE_HESS);
    for i in 0..NX + NU {
        for j in 0..=i {
            lower.push(hess.get(i, j));
        }
    }
    let mut hin = inputs.clone();
    hin.extend_from_slice(&lam);
    let hessian = Function::compile("stage_hessian", g, &hin, &lower).map_err(err)?;
    Ok((stage, value, hessian))
}

/// Buffers for lane-batched stage evaluation (allocated once).
pub struct StageEval {
    pub inputs: Vec<f64>,
    pub outputs: Vec<f64>,
    pub values: Vec<f64>,
    ws: Workspace,
    ws_value: Workspace,
}

impl StageEval {
    pub fn new(ocp: &Ocp) -> Self {
        StageEval {
            inputs: vec![0.0; ocp.stage.n_inputs() * LANES],
            outputs: vec![0.0; ocp.stage.n_outputs() * LANES],
            values: vec![0.0; NX * LANES],
            ws: ocp.stage.lane_workspace(),
            ws_value: ocp.stage_value.lane_workspace(),
        }
    }

    /// Loads stage `k`'s `(x_k, u_k)` and the parameters into lane `k`; unused lanes repeat the last
    /// stage.
    pub fn load(&mut self, x: &[f64], u: &[f64], p: &[f64], stages: usize) {
        for l in 0..LANES {
            let k = l.min(stages - 1);
            for i in 0..NX {
                self.inputs[i * LANES + l] = x[k * NX + i];
            }
            for i in 0..NU {
                self.inputs[(NX + i) * LANES + l] = u[k * NU + i];
            }
            for (i, v) in p.iter().enumerate() {
                self.inputs[(NX + NU + i) * LANES + l] = *v;
            }
        }
    }

    /// `F`, `A`, `B` at all loaded stages.
    pub fn eval(&mut self, ocp: &Ocp) {
        ocp.stage.eval_lanes(&self.inputs, &mut self.outputs, &mut self.ws).expect("buffers sized by new()");
    }

    /// `F` only.
    pub fn eval_value(&mut self, ocp: &Ocp) {
        ocp.stage_value
            .eval_lanes(&self.inputs, &mut self.values, &mut self.ws_value)
            .expect("buffers sized by new()");
    }

    /// Output `o` of stage `k` from [`StageEval::eval`].
    #[inline]
    pub fn out(&self, o: usize, k: usize) -> f64 {
        self.outputs[o * LANES + k]
    }

    /// `F_i` of stage `k` from [`StageEval::eval_value`].
    #[inline]
    pub fn value(&self, i: usize, k: usize) -> f64 {
        self.values[i * LANES + k]
    }
}

/// Buffers for the lane-batched stage Lagrangian Hessian `d^2 (lambda_k' F_k) / d(x_k, u_k)^2`
/// (allocated once).
pub struct StageHessEval {
    inputs: Vec<f64>,
    outputs: Vec<f64>,
    ws: Workspace,
}

impl StageHessEval {
    pub fn new(ocp: &Ocp) -> Self {
        StageHessEval {
            inputs: vec![0.0; ocp.stage_hessian.n_inputs() * LANES],
            outputs: vec![0.0; STAGE_HESS * LANES],
            ws: ocp.stage_hessian.lane_workspace(),
        }
    }

    /// Evaluates at stage `k`'s `(x_k, u_k)` with multiplier `lambda_k = sign * lam[k * stride..][..NX]`
    /// for every stage `k < stages` (unused lanes repeat the last stage).
    pub fn eval(
        &mut self,
        ocp: &Ocp,
        (x, u, p): (&[f64], &[f64], &[f64]),
        lam: &[f64],
        stride: usize,
        sign: f64,
        stages: usize,
    ) {
        let nin = NX + NU + p.len();
        for l in 0..LANES {
            let k = l.min(stages - 1);
            for i in 0..NX {
                self.inputs[i * LANES + l] = x[k * NX + i];
                self.inputs[(nin + i) * LANES + l] = sign * lam[k * stride + i];
            }
            for i in 0..NU {
                self.inputs[(NX + i) * LANES + l] = u[k * NU + i];
            }
            for (i, v) in p.iter().enumerate() {
                self.inputs[(NX + NU + i) * LANES + l] = *v;
            }
        }
        ocp.stage_hessian.eval_lanes(&self.inputs, &mut self.outputs, &mut self.ws).expect("sized by new()");
    }

    /// Entry `(a, b)` (either order) of stage `k`'s Hessian, `a, b < NX + NU` over `(x, u)`.
    #[inline]
    pub fn get(&self, a: usize, b: usize, k: usize) -> f64 {
        let (a, b) = if a >= b { (a, b) } else { (b, a) };
        self.outputs[(a * (a + 1) / 2 + b) * LANES + k]
    }
}
