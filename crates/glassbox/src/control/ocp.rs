//! The NMPC's optimal control problem, built once on the symbolic graph.
//!
//! Horizon `H`, sample time `Ts`, explicit-Euler multiple shooting
//! `x_{k+1} = F(x_k, u_k; p) = x_k + Ts f(x_k, u_k; p)` (the paper's; with `M` substeps, `M` Euler
//! steps of `Ts / M` under the held input, [`OcpSettings::substeps`]), cost
//!
//! ```text
//! J = ||p_H - r_H||^2_P + sum_{k=0}^{H-1} ( ||p_{k+1} - r_{k+1}||^2_Q + ||u_k - u_{k-1}||^2_R ),
//! u_{-1} = u_prev,
//! ```
//!
//! with `p` the position `(X, Y)`, `Q = q_pos I`, `P = p_terminal I` (DESIGN: `P = Q`), `R =
//! diag(R_D, R_delta)`, input bounds, and the steering-rate limit `|delta_k - delta_{k-1}| <=
//! rate Ts`. Everything that changes between samples is a parameter: `x_0`, `u_prev`, the reference
//! and the model parameters `p`. Changing a parameter never rebuilds anything.
//!
//! Two models ([`ModelKind`]):
//!
//! * physics: the single-track model, `p` = the regime scales `(mu, mass, drag)`;
//! * ensemble: `f(x, u; w) = [kinematics(x); sum_i w_i Psi_i(z)]`, `z = (vx, vy, omega, D, delta)`,
//!   `p = w` the blend weights of `N` frozen specialists. Each specialist is built in its own scope
//!   `specialist[i]` and is a gate of every tape: a specialist whose weight is exactly 0 is skipped in
//!   evaluation (the sparse ensemble), with the results of the full evaluation.
//!
//! The stage function and its Jacobians `A = dF/dx`, `B = dF/du` are one compiled tape evaluated
//! over all stages in a single lane-batched call.

use crate::specialist::{Specialist, SpecialistKind};
use crate::vehicle::{self, CarParams, Regime, NU, NV, NX, NZ};
use serde::{Deserialize, Serialize};
use std::time::Instant;
use sx::{Function, Gate, Graph, Sx, Workspace, LANES};

/// The longest horizon an OCP takes (its stages are evaluated in chunks of [`LANES`]).
pub const MAX_HORIZON: usize = 200;

/// Settings of the OCP (the paper's values by default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OcpSettings {
    /// Shooting stages `H` (at most [`MAX_HORIZON`]; up to 16 are one lane-batched evaluation).
    pub horizon: usize,
    /// Sample time `Ts`, s.
    pub ts: f64,
    /// Position weight `Q = q_pos I`.
    pub q_pos: f64,
    /// Terminal position weight `P = p_terminal I`.
    pub p_terminal: f64,
    /// Input-rate weights `(R_D, R_delta)`.
    pub r: [f64; 2],
    /// Explicit-Euler steps per stage `M` (at most [`MAX_SUBSTEPS`]): `F` is `M` steps of
    /// `Ts / M` with the input held, one graph, so its Jacobians stay exact. 1 is the paper's
    /// discretisation, centimetres off the plant at racing speeds (docs/racing.md, "The
    /// prediction"). A record written before the setting existed holds none and reads as 1.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub substeps: usize,
}

fn one() -> usize {
    1
}

fn is_one(m: &usize) -> bool {
    *m == 1
}

/// The most Euler steps a stage may take ([`OcpSettings::substeps`]).
pub const MAX_SUBSTEPS: usize = 16;

impl Default for OcpSettings {
    fn default() -> Self {
        OcpSettings { horizon: 15, ts: 0.02, q_pos: 10.0, p_terminal: 10.0, r: [0.1, 1.0], substeps: 1 }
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
        let bad = |f: &str, v: f64| crate::Error::setting(format!("ocp.{f}"), v, "finite and positive");
        if self.horizon == 0 || self.horizon > MAX_HORIZON {
            return Err(crate::Error::setting(
                "ocp.horizon",
                self.horizon,
                format!("in 1..={MAX_HORIZON} stages"),
            ));
        }
        if self.substeps == 0 || self.substeps > MAX_SUBSTEPS {
            return Err(crate::Error::setting(
                "ocp.substeps",
                self.substeps,
                format!("in 1..={MAX_SUBSTEPS} Euler steps per stage"),
            ));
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
    /// The blend of specialists with their weights as parameters.
    Ensemble {
        /// Kind and regime of each specialist, in weight order.
        specialists: Vec<(SpecialistKind, Regime)>,
    },
}

impl ModelKind {
    /// `physics` or `ensemble`.
    pub fn name(&self) -> &'static str {
        match self {
            ModelKind::Physics => "physics",
            ModelKind::Ensemble { .. } => "ensemble",
        }
    }
}

/// What the stage Hessian tape holds: the curvature `d^2 (lambda' F) / d(x, u)^2` of the whole
/// dynamics, of its kinematic rows only, or nothing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HessianTape {
    /// Every row: the exact Lagrangian Hessian (IPOPT's exact mode needs it).
    Full,
    /// The kinematic rows `X, Y, psi` only (a structured Gauss-Newton: the specialists' curvature is
    /// dropped, that of the heading kept). The positions the cost weighs depend on the heading
    /// through `cos psi`, `sin psi`: without that curvature the SQP converges linearly (10
    /// iterations median, 30 at the limit on a lap, against 5); with it as fast as with the full
    /// Hessian, for a tape 100x cheaper than the full one through 8 MLPs.
    Kinematic,
    /// No stage Hessian tape (Gauss-Newton only).
    None,
}

/// The ensemble stage model on a graph: `F(x, u; w) = x + Ts [kinematics(x); sum_i w_i Psi_i(z)]`
/// with each specialist in its scope `specialist[i]` (with `M` substeps, `M` such steps of `Ts /
/// M`, every specialist evaluated at each substep's `z` in its one scope, so that its gate covers
/// all of them). What [`Ocp::ensemble`] compiles, and what the audit differentiates and exports.
pub struct EnsembleGraph {
    /// The stage state `x` (6 symbols).
    pub x: Vec<Sx>,
    /// The stage input `u` (2 symbols).
    pub u: Vec<Sx>,
    /// The weights (symbols `w_0..`).
    pub w: Vec<Sx>,
    /// `z = (vx, vy, omega, D, delta)`, views of `x` and `u`.
    pub z: [Sx; NZ],
    /// `F`, 6 outputs.
    pub next: Vec<Sx>,
    /// Each specialist's accelerations at the stage's `z` (the first substep's).
    pub psi: Vec<[Sx; NV]>,
    /// One gate per specialist.
    pub gates: Vec<Gate>,
}

impl EnsembleGraph {
    /// Builds the stage model of `specialists` on `g` with sample time `ts` in `substeps` Euler
    /// steps ([`OcpSettings::substeps`]).
    pub fn build(g: &Graph, specialists: &[&dyn Specialist], ts: f64, substeps: usize) -> Self {
        let n = specialists.len();
        let x = g.symbols("x", NX);
        let u = g.symbols("u", NU);
        let w = g.symbols("w", n);
        let z: [Sx; NZ] = [x[3], x[4], x[5], u[0], u[1]];
        let scopes: Vec<String> = (0..n).map(|i| format!("specialist[{i}]")).collect();
        let m = substeps.max(1);
        let h = ts / m as f64;
        let mut xs: [Sx; NX] = std::array::from_fn(|i| x[i]);
        let mut psi = Vec::with_capacity(n);
        for step in 0..m {
            let zj: [Sx; NZ] = if step == 0 { z } else { [xs[3], xs[4], xs[5], u[0], u[1]] };
            let mut acc = [Sx::ZERO; NV];
            for (i, s) in specialists.iter().enumerate() {
                let p = g.scope(&scopes[i], || s.eval_sx(g, &zj));
                for d in 0..NV {
                    acc[d] += w[i] * p[d];
                }
                if step == 0 {
                    psi.push(p);
                }
            }
            let f = vehicle::kinematics_with(&xs, acc);
            xs = std::array::from_fn(|i| xs[i] + f[i] * h);
        }
        let gates = scopes.into_iter().zip(&w).map(|(scope, &weight)| Gate { scope, weight }).collect();
        EnsembleGraph { x, u, w, z, next: xs.to_vec(), psi, gates }
    }

    /// The blended accelerations `sum_i w_i Psi_i(z)` (rows 3..6 of `f`).
    pub fn blend(&self) -> [Sx; NV] {
        let mut acc = [Sx::ZERO; NV];
        for (p, wi) in self.psi.iter().zip(&self.w) {
            for d in 0..NV {
                acc[d] += *wi * p[d];
            }
        }
        acc
    }
}

/// Most specialists an ensemble OCP takes (one tape gate each).
pub const MAX_SPECIALISTS: usize = 64;

/// Outputs of the stage tape: `F` (6), `A` (6 x 6, row-major), `B` (6 x 2, row-major).
pub const STAGE_OUT: usize = NX + NX * NX + NX * NU;

/// The OCP: settings, car, and the compiled stage functions.
#[derive(Clone)]
pub struct Ocp {
    /// Horizon, sample time and weights.
    pub settings: OcpSettings,
    /// The car whose kinematics the OCP shares.
    pub car: CarParams,
    /// Physics (regime parameters) or ensemble (weights).
    pub model: ModelKind,
    /// Number of model parameters.
    pub np: usize,
    /// `[x, u, p] -> [F, A, B]`.
    pub stage: Function,
    /// `[x, u, p] -> F` (for line searches).
    pub stage_value: Function,
    /// `[x, u, p, lambda] -> lower triangle of d^2 (lambda' F) / d(x, u)^2` (36 entries, row by
    /// row): the dynamics' share of the exact Lagrangian Hessian. Always built for the physics
    /// model; for an ensemble only on request ([`Ocp::ensemble_with_hessian`]): through 8 MLPs it
    /// costs 3.4x the `F, A, B` tape per evaluation and most of the build time, and the native
    /// solvers use the Gauss-Newton Hessian there (exact for the least-squares cost).
    pub stage_hessian: Option<Function>,
    /// What [`Ocp::stage_hessian`] holds.
    pub hessian: HessianTape,
    /// An ensemble with the full tape also carries the kinematic rows' tape
    /// ([`HessianTape::Kinematic`], 100x cheaper): the SQP starts with it and takes the full one
    /// only when a solve has not converged after a few iterations
    /// ([`crate::control::sqp::SqpSettings::full_hessian_after`]).
    pub kinematic_hessian: Option<Function>,
    /// Ensemble only: `z -> [Psi_0(z), ..., Psi_{N-1}(z)]` (`3 N` outputs, specialist-major), the
    /// specialists' own accelerations for the Governor (not gated: it needs every one).
    pub specialist_values: Option<Function>,
    /// Structural nonzeros of the stage Jacobians `A` (6 x 6) and `B` (6 x 2), from the graph's
    /// sparsity.
    pub stage_jacobian_nnz: [usize; 2],
    /// Time to build the graph and compile, ms.
    pub build_ms: f64,
    /// Where the build time went.
    pub build: BuildTimes,
    /// Graph nodes of the stage model.
    pub graph_nodes: usize,
}

/// Build time of an OCP by phase, ms.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct BuildTimes {
    /// The model graph.
    pub graph_ms: f64,
    /// Jacobian and Lagrangian Hessian (graph -> graph).
    pub derivatives_ms: f64,
    /// Compilation of the tapes.
    pub compile_ms: f64,
    /// Structural nonzeros of the stage Jacobian (set by the build, copied to the OCP).
    #[serde(skip)]
    pub stage_jacobian_nnz: [usize; 2],
}

impl Ocp {
    /// The physics OCP for `car`.
    pub fn physics(car: CarParams, settings: OcpSettings) -> Result<Self, crate::Error> {
        Self::physics_with(car, settings, None)
    }

    /// The physics OCP with the regime scales as parameters (`fixed = None`, `np = 3`) or as the
    /// constants `fixed` (`np = 0`).
    fn physics_with(
        car: CarParams,
        settings: OcpSettings,
        fixed: Option<Regime>,
    ) -> Result<Self, crate::Error> {
        settings.validate()?;
        let start = Instant::now();
        let g = Graph::new();
        let x = g.symbols("x", NX);
        let u = g.symbols("u", NU);
        let (p, regime) = match fixed {
            Some(r) => (Vec::new(), r.cast()),
            None => {
                let p = g.symbols("regime", 3);
                let regime = Regime { mu: p[0], mass: p[1], drag: p[2] };
                (p, regime)
            }
        };
        let us: [Sx; NU] = [u[0], u[1]];
        let h = settings.ts / settings.substeps as f64;
        let mut xs: [Sx; NX] = std::array::from_fn(|i| x[i]);
        for _ in 0..settings.substeps {
            let f = g.scope("physics", || vehicle::derivative(&car, &regime, &xs, &us));
            xs = std::array::from_fn(|i| xs[i] + f[i] * h);
        }
        let next: Vec<Sx> = xs.to_vec();
        let graph_ms = start.elapsed().as_secs_f64() * 1e3;
        let ([stage, stage_value], [stage_hessian, _], mut build) =
            compile_stage(&g, &x, &u, &p, &next, &[], HessianTape::Full, false)?;
        build.graph_ms = graph_ms;
        Ok(Ocp {
            settings,
            car,
            model: ModelKind::Physics,
            np: p.len(),
            stage,
            stage_value,
            stage_hessian,
            hessian: HessianTape::Full,
            kinematic_hessian: None,
            specialist_values: None,
            stage_jacobian_nnz: build.stage_jacobian_nnz,
            build_ms: start.elapsed().as_secs_f64() * 1e3,
            build,
            graph_nodes: g.len(),
        })
    }

    /// The ensemble OCP for `car` with the blend of `specialists` (at least 1, at most
    /// [`MAX_SPECIALISTS`]); the parameters are their weights, in this order. Its stage Hessian
    /// holds the kinematic rows' curvature ([`HessianTape::Kinematic`]).
    pub fn ensemble(
        car: CarParams,
        specialists: &[&dyn Specialist],
        settings: OcpSettings,
    ) -> Result<Self, crate::Error> {
        Self::ensemble_with(car, specialists, settings, HessianTape::Kinematic)
    }

    /// [`Ocp::ensemble`] with the full stage Lagrangian Hessian (IPOPT's exact Hessian).
    pub fn ensemble_with_hessian(
        car: CarParams,
        specialists: &[&dyn Specialist],
        settings: OcpSettings,
    ) -> Result<Self, crate::Error> {
        Self::ensemble_with(car, specialists, settings, HessianTape::Full)
    }

    /// The ensemble OCP with the given stage Hessian tape.
    pub fn ensemble_with(
        car: CarParams,
        specialists: &[&dyn Specialist],
        settings: OcpSettings,
        hessian: HessianTape,
    ) -> Result<Self, crate::Error> {
        settings.validate()?;
        let n = specialists.len();
        if n == 0 || n > MAX_SPECIALISTS {
            return Err(crate::Error::setting(
                "ocp.specialists",
                n,
                format!("1 to {MAX_SPECIALISTS} specialists"),
            ));
        }
        let start = Instant::now();
        let g = Graph::with_capacity(1 << 18);
        let EnsembleGraph { x, u, w, z, next, psi, gates } =
            EnsembleGraph::build(&g, specialists, settings.ts, settings.substeps);
        let psi_all: Vec<Sx> = psi.iter().flatten().copied().collect();
        let graph_ms = start.elapsed().as_secs_f64() * 1e3;
        let ([stage, stage_value], [stage_hessian, kinematic_hessian], mut build) =
            compile_stage(&g, &x, &u, &w, &next, &gates, hessian, hessian == HessianTape::Full)?;
        build.graph_ms = graph_ms;
        let tc = Instant::now();
        let values = Function::compile("specialist_values", &g, &z, &psi_all)
            .map_err(crate::Error::compile("the specialists' values"))?;
        build.compile_ms += tc.elapsed().as_secs_f64() * 1e3;
        let specialists = specialists.iter().map(|s| (s.kind(), s.regime())).collect();
        Ok(Ocp {
            settings,
            car,
            model: ModelKind::Ensemble { specialists },
            np: n,
            stage,
            stage_value,
            stage_hessian,
            hessian,
            kinematic_hessian,
            specialist_values: Some(values),
            stage_jacobian_nnz: build.stage_jacobian_nnz,
            build_ms: start.elapsed().as_secs_f64() * 1e3,
            build,
            graph_nodes: g.len(),
        })
    }

    /// The physics OCP with the regime as constants instead of parameters (`np = 0`): what a
    /// user of a graph without parameters rebuilds after every regime change (the paper's "JIT"
    /// baseline of Phase I).
    pub fn physics_fixed(
        car: CarParams,
        regime: Regime,
        settings: OcpSettings,
    ) -> Result<Self, crate::Error> {
        Self::physics_with(car, settings, Some(regime))
    }

    /// Number of shooting stages `H`.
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

/// The stage tapes of [`compile_stage`]: `[stage, stage_value]`, `[stage_hessian,
/// kinematic_hessian]` and the derivative and compile times.
type StageTapes = ([Function; 2], [Option<Function>; 2], BuildTimes);

/// Compiles `[x, u, p] -> [F, dF/dx, dF/du]`, `[x, u, p] -> F` and the stage Lagrangian Hessian
/// of the rows `hessian` says (and, with `also_kinematic`, the kinematic rows' one beside it),
/// every tape with the `gates`; returns them with their derivative and compile times.
#[allow(clippy::too_many_arguments)]
pub(crate) fn compile_stage(
    g: &Graph,
    x: &[Sx],
    u: &[Sx],
    p: &[Sx],
    next: &[Sx],
    gates: &[Gate],
    hessian: HessianTape,
    also_kinematic: bool,
) -> Result<StageTapes, crate::Error> {
    let mut times = BuildTimes::default();
    let t0 = Instant::now();
    let mut xu = x.to_vec();
    xu.extend_from_slice(u);
    let jac = g.jacobian(next, &xu); // 6 x 8: [A | B]
    times.stage_jacobian_nnz = [g.jacobian_sparsity(next, x).nnz(), g.jacobian_sparsity(next, u).nnz()];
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
    let mut hin = inputs.clone();
    let lam = g.symbols("lambda", NX);
    hin.extend_from_slice(&lam);
    // the lower triangle of d^2 (lambda' F) / d(x, u)^2 over the first `rows` rows (the tape's
    // multipliers of the others are unused)
    let lower = |rows: usize| {
        let hess = g.lagrangian_hessian(Sx::ZERO, Sx::ZERO, &next[..rows], &lam[..rows], &xu);
        let mut lower = Vec::with_capacity(STAGE_HESS);
        for i in 0..NX + NU {
            for j in 0..=i {
                lower.push(hess.get(i, j));
            }
        }
        lower
    };
    let full = match hessian {
        HessianTape::Full => Some(lower(NX)),
        HessianTape::Kinematic => Some(lower(3)),
        HessianTape::None => None,
    };
    let kinematic = (also_kinematic && hessian == HessianTape::Full).then(|| lower(3));
    times.derivatives_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    let err = |e: sx::SxError| crate::Error::Compile { what: "the stage function".into(), source: e };
    let stage = Function::compile_gated("stage", g, &inputs, &outs, gates).map_err(err)?;
    let value = Function::compile_gated("stage_value", g, &inputs, next, gates).map_err(err)?;
    let tape = |name: &str, lower: Option<Vec<Sx>>| -> Result<Option<Function>, crate::Error> {
        lower.map(|l| Function::compile_gated(name, g, &hin, &l, gates).map_err(err)).transpose()
    };
    let hessian = tape("stage_hessian", full)?;
    let kinematic = tape("kinematic_hessian", kinematic)?;
    times.compile_ms = t1.elapsed().as_secs_f64() * 1e3;
    Ok(([stage, value], [hessian, kinematic], times))
}

/// Buffers for lane-batched stage evaluation (allocated once).
pub struct StageEval {
    /// Packed stage inputs: per chunk of [`LANES`] stages, input-major over the lanes.
    pub inputs: Vec<f64>,
    /// Packed outputs (`F`, `A`, `B` per lane), per chunk.
    pub outputs: Vec<f64>,
    /// `F` per lane, per chunk ([`StageEval::eval_value`]).
    pub values: Vec<f64>,
    /// Outputs of the stage tape.
    n_out: usize,
    ws: Workspace,
    ws_value: Workspace,
    /// One stage's inputs and `F`, and the scalar workspace of `stage_value` ([`StageEval::value_one`]).
    in_one: Vec<f64>,
    out_one: [f64; NX],
    ws_one: Workspace,
}

impl StageEval {
    /// Buffers for the stage tape of `ocp`: its stages in chunks of [`LANES`] lanes, one
    /// lane-batched call per chunk.
    pub fn new(ocp: &Ocp) -> Self {
        let chunks = ocp.horizon().div_ceil(LANES);
        StageEval {
            inputs: vec![0.0; chunks * ocp.stage.n_inputs() * LANES],
            outputs: vec![0.0; chunks * ocp.stage.n_outputs() * LANES],
            values: vec![0.0; chunks * NX * LANES],
            n_out: ocp.stage.n_outputs(),
            ws: ocp.stage.lane_workspace(),
            ws_value: ocp.stage_value.lane_workspace(),
            in_one: vec![0.0; ocp.stage_value.n_inputs()],
            out_one: [0.0; NX],
            ws_one: ocp.stage_value.workspace(),
        }
    }

    /// `F(x, u; p)` of one stage (a scalar evaluation: a warm start's last stage, a rollout).
    pub fn value_one(&mut self, ocp: &Ocp, x: &[f64], u: &[f64], p: &[f64]) -> [f64; NX] {
        self.in_one[..NX].copy_from_slice(&x[..NX]);
        self.in_one[NX..NX + NU].copy_from_slice(&u[..NU]);
        self.in_one[NX + NU..].copy_from_slice(p);
        ocp.stage_value
            .eval(&self.in_one, &mut self.out_one, &mut self.ws_one)
            .expect("buffers sized by new()");
        self.out_one
    }

    /// Shifts a plan (`x_0..x_H`, `u_0..u_{H-1}`) one stage ahead, the warm start of the next
    /// sample: `x_k <- x_{k+1}`, `u_k <- u_{k+1}`, the last input repeated and the last state
    /// propagated with it, `x_H = F(x_{H-1}, u_{H-1}; p)`.
    pub fn shift_plan(&mut self, ocp: &Ocp, x: &mut [f64], u: &mut [f64], p: &[f64]) {
        let h = ocp.horizon();
        x.copy_within(NX.., 0);
        u.copy_within(NU.., 0);
        if h >= 2 {
            // (one stage: its input is the last one already)
            let ul = [u[(h - 2) * NU], u[(h - 2) * NU + 1]];
            u[(h - 1) * NU..].copy_from_slice(&ul);
        }
        let last = self.value_one(ocp, &x[(h - 1) * NX..], &u[(h - 1) * NU..], p);
        x[h * NX..].copy_from_slice(&last);
    }

    /// Loads stage `k`'s `(x_k, u_k)` and the parameters into lane `k % LANES` of chunk `k /
    /// LANES`; unused lanes repeat the last stage.
    pub fn load(&mut self, x: &[f64], u: &[f64], p: &[f64], stages: usize) {
        pack_stages(&mut self.inputs, NX + NU + p.len(), (x, u, p), stages);
    }

    /// `F`, `A`, `B` at all loaded stages.
    pub fn eval(&mut self, ocp: &Ocp) {
        eval_chunks(&ocp.stage, &self.inputs, &mut self.outputs, &mut self.ws);
    }

    /// `F`, `A`, `B` at all loaded stages, and `F` also where [`StageEval::value`] reads it.
    pub fn eval_with_value(&mut self, ocp: &Ocp) {
        self.eval(ocp);
        for (v, o) in self.values.chunks_mut(NX * LANES).zip(self.outputs.chunks(self.n_out * LANES)) {
            v.copy_from_slice(&o[..NX * LANES]);
        }
    }

    /// `F` only.
    pub fn eval_value(&mut self, ocp: &Ocp) {
        eval_chunks(&ocp.stage_value, &self.inputs, &mut self.values, &mut self.ws_value);
    }

    /// Output `o` of stage `k` from [`StageEval::eval`].
    #[inline]
    pub fn out(&self, o: usize, k: usize) -> f64 {
        self.outputs[((k / LANES) * self.n_out + o) * LANES + k % LANES]
    }

    /// Writes stage `k`'s linearisation at its loaded point `(x_k, u_k)` into a QP's stage blocks
    /// (row-major, the rows `0..NX` of a possibly augmented state): `A_k` into `a` (`a_cols`
    /// columns), `B_k` into `b` (`b_cols` columns) and `c_k = F - A_k x_k - B_k u_k` into `c`.
    pub fn linearize_into(
        &self,
        k: usize,
        (xk, uk): (&[f64], &[f64]),
        (a, a_cols): (&mut [f64], usize),
        (b, b_cols): (&mut [f64], usize),
        c: &mut [f64],
    ) {
        for i in 0..NX {
            let mut ci = self.out(i, k);
            for j in 0..NX {
                let aij = self.out(NX + i * NX + j, k);
                a[i * a_cols + j] = aij;
                ci -= aij * xk[j];
            }
            for j in 0..NU {
                let bij = self.out(NX + NX * NX + i * NU + j, k);
                b[i * b_cols + j] = bij;
                ci -= bij * uk[j];
            }
            c[i] = ci;
        }
    }

    /// `F_i` of stage `k` from [`StageEval::eval_value`].
    #[inline]
    pub fn value(&self, i: usize, k: usize) -> f64 {
        self.values[(k / LANES) * NX * LANES + i * LANES + k % LANES]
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
    /// Buffers for `ocp`'s stage Hessian; `None` when the OCP was built without it.
    pub fn new(ocp: &Ocp) -> Option<Self> {
        ocp.stage_hessian.as_ref().map(|f| Self::for_tape(f, ocp.horizon()))
    }

    /// Buffers for the stage Hessian tape `f` (the OCP's, or its kinematic one) over `horizon`
    /// stages.
    pub fn for_tape(f: &Function, horizon: usize) -> Self {
        let chunks = horizon.div_ceil(LANES);
        StageHessEval {
            inputs: vec![0.0; chunks * f.n_inputs() * LANES],
            outputs: vec![0.0; chunks * STAGE_HESS * LANES],
            ws: f.lane_workspace(),
        }
    }

    /// Evaluates `ocp`'s stage Hessian at stage `k`'s `(x_k, u_k)` with multiplier `lambda_k =
    /// sign * lam[k * stride..][..NX]` for every stage `k < stages` (unused lanes repeat the last
    /// stage).
    pub fn eval(
        &mut self,
        ocp: &Ocp,
        point: (&[f64], &[f64], &[f64]),
        lam: &[f64],
        stride: usize,
        sign: f64,
        stages: usize,
    ) {
        let f = ocp.stage_hessian.as_ref().expect("new() checked that the OCP has its Hessian");
        self.eval_tape(f, point, lam, stride, sign, stages);
    }

    /// [`StageHessEval::eval`] of the tape `f` (the one these buffers were made for).
    pub fn eval_tape(
        &mut self,
        f: &Function,
        (x, u, p): (&[f64], &[f64], &[f64]),
        lam: &[f64],
        stride: usize,
        sign: f64,
        stages: usize,
    ) {
        let nin = NX + NU + p.len();
        let n_in = f.n_inputs();
        pack_stages(&mut self.inputs, n_in, (x, u, p), stages);
        // the multipliers follow the stage inputs and the parameters
        for (c, inputs) in self.inputs.chunks_mut(n_in * LANES).enumerate() {
            for l in 0..LANES {
                let k = (c * LANES + l).min(stages - 1);
                for i in 0..NX {
                    inputs[(nin + i) * LANES + l] = sign * lam[k * stride + i];
                }
            }
        }
        eval_chunks(f, &self.inputs, &mut self.outputs, &mut self.ws);
    }

    /// Packed lower-triangle entry `idx` (`< STAGE_HESS`) of stage `k`'s Hessian.
    #[inline]
    pub fn packed(&self, idx: usize, k: usize) -> f64 {
        self.outputs[(k / LANES) * STAGE_HESS * LANES + idx * LANES + k % LANES]
    }

    /// Entry `(a, b)` (either order) of stage `k`'s Hessian, `a, b < NX + NU` over `(x, u)`.
    #[inline]
    pub fn get(&self, a: usize, b: usize, k: usize) -> f64 {
        self.packed(hessian_index(a, b), k)
    }
}

/// Packs stage `k`'s `(x_k, u_k)` and the parameters `p` into lane `k % LANES` of chunk `k /
/// LANES` of `inputs` (`n_in` inputs per lane, input-major within a chunk, the stage inputs
/// first); the lanes after the last stage repeat it.
fn pack_stages(inputs: &mut [f64], n_in: usize, (x, u, p): (&[f64], &[f64], &[f64]), stages: usize) {
    for (c, inputs) in inputs.chunks_mut(n_in * LANES).enumerate() {
        for l in 0..LANES {
            let k = (c * LANES + l).min(stages - 1);
            for i in 0..NX {
                inputs[i * LANES + l] = x[k * NX + i];
            }
            for i in 0..NU {
                inputs[(NX + i) * LANES + l] = u[k * NU + i];
            }
            for (i, v) in p.iter().enumerate() {
                inputs[(NX + NU + i) * LANES + l] = *v;
            }
        }
    }
}

/// Evaluates the tape `f` on every chunk of [`LANES`] lanes of `inputs` into `outputs` (both
/// sized for the same number of chunks).
fn eval_chunks(f: &Function, inputs: &[f64], outputs: &mut [f64], ws: &mut Workspace) {
    let (n_in, n_out) = (f.n_inputs() * LANES, f.n_outputs() * LANES);
    for (i, o) in inputs.chunks(n_in).zip(outputs.chunks_mut(n_out)) {
        f.eval_lanes(i, o, ws).expect("buffers sized for the tape's chunks");
    }
}

/// Index of entry `(a, b)` (either order) in a stage Hessian's packed lower triangle (row by row,
/// [`STAGE_HESS`] entries).
#[inline]
pub fn hessian_index(a: usize, b: usize) -> usize {
    let (a, b) = if a >= b { (a, b) } else { (b, a) };
    a * (a + 1) / 2 + b
}
