//! Native SQP in two modes: converged (`Sqp`, to a KKT tolerance, with an l1-merit backtracking
//! line search) and real-time iteration (`Rti`, one QP per sample).
//!
//! Hessian: the cost is linear least squares, so the Gauss-Newton Hessian is its exact Hessian
//! and only the curvature of the dynamics, `sum_k d^2 (pi_k' F_k)`, is dropped. With a QP backend
//! that accepts indefinite Hessians (the Riccati recursion: it needs only the reduced Hessian
//! positive definite) that curvature is added from the stage Lagrangian-Hessian tape at the
//! current multipliers (exact Hessian, locally quadratic convergence). An ensemble OCP with both
//! tapes gives the kinematic rows' curvature for the first
//! [`SqpSettings::full_hessian_after`] iterations and the full one after; the full tape (3-4x the
//! cost of `F, A, B` through 8 MLPs) is evaluated only every
//! [`SqpSettings::curvature_refresh`]-th iteration, and its specialists' share `H_full - H_kin`
//! is kept in between and carried, shifted by a stage, into the next sample's solve
//! ([`SqpSettings::carry_curvature`]), where it joins the kinematic rows' curvature from the
//! first iteration: `H = H_kin(z) + (H_full - H_kin)(z_last, lambda_last)`. If a QP is then not
//! convex, the proximal weight is raised (a `delta I`, as IPOPT's inertia correction) up to
//! 10 times before the iteration falls back to Gauss-Newton. Each iteration
//! linearises the shooting constraints at the
//! iterate, `x_{k+1} = F_k + A_k (x_k - xbar_k) + B_k (u_k - ubar_k)`, and solves the QP in the
//! variables themselves. The QP's state is augmented with the previous input, `[x_k, u_{k-1}]`, so
//! that the input-rate cost and the steering-rate limit are stage-wise (OCP-QP form).
//!
//! Convergence: at a fixed point of the iteration the QP's optimality conditions are the NLP's, so
//! the reported KKT residual is `max(|input step|_inf, |defects|_inf)` at the iterate (the states
//! follow from the inputs through the dynamics). In a flat valley, where the step converges slowly
//! and the objective has, a feasible iterate whose predicted first-order decrease is below
//! `decrease_tol` relative to the objective has converged too.
//!
//! Globalisation (converged mode): an l1-merit backtracking line search (non-monotone, with a
//! second-order correction), the adaptive proximal weight, and a box trust region on the inputs:
//! after a shortened step the QP's input bounds are intersected with `u +- r range` at half the
//! step that was cut, widened again after full steps that reach it. A solve ends at the KKT
//! tolerance, the iteration limit, or its deadline.

use crate::control::ocp::{hessian_index, Ocp, StageEval, StageHessEval, STAGE_HESS};
use crate::control::qp::{Dims, OcpQp, QpSolution, QpSolver, QpStatus};
use crate::control::solver::{NmpcSolver, Params, SolveInfo, SolveStatus, TimeSplit};
use crate::vehicle::{NU, NX};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Which stage curvature an iteration's QP carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Curvature {
    /// The kinematic rows' (or, without that tape, the full one).
    Kinematic,
    /// The full tape's, evaluated at this iterate.
    Full,
    /// The kinematic rows' at this iterate plus the specialists' share kept from the last full
    /// evaluation.
    Lagged,
}

/// Regularisations of a non-convex exact-Hessian QP (the proximal weight times 3 each, from at
/// least [`REG_FLOOR`]) before the iteration falls back to Gauss-Newton.
const REGULARISATIONS: usize = 10;
/// The smallest proximal weight a regularisation starts from.
const REG_FLOOR: f64 = 1e-6;

/// QP state dimension: the car's state and the previous input.
pub const NXA: usize = NX + NU;

/// SQP or RTI.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Iterate to the KKT tolerance.
    Sqp,
    /// One QP per sample (real-time iteration).
    Rti,
}

/// Which Hessian the QPs use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HessianKind {
    /// `Exact` when the QP backend accepts indefinite Hessians, `GaussNewton` otherwise.
    Auto,
    /// Gauss-Newton: the cost's Hessian only.
    GaussNewton,
    /// Gauss-Newton plus the dynamics' curvature at the current multipliers.
    Exact,
}

/// Settings of the native solver.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SqpSettings {
    /// Converged or RTI.
    pub mode: Mode,
    /// Iteration limit of `Sqp` (RTI does one).
    pub max_iter: usize,
    /// KKT tolerance of `Sqp`.
    pub tol: f64,
    /// Smallest line-search step before giving up on decrease.
    pub min_step: f64,
    /// Initial proximal (Levenberg-Marquardt) weight on the step, per unit of each state and
    /// input: the QP minimises `J + prox |z - zbar|^2`. It keeps steps of the linearised, partly
    /// unweighted problem (heading, velocities) modest and does not change the solution (a fixed
    /// point has zero step). Adapted within a solve: divided by 3 after a full step that contracted
    /// (with the exact Hessian: after any full step), multiplied by 4 otherwise (within
    /// `[1e-9, 1e3]`, at least `1e-7` after an increase).
    pub prox: f64,
    /// Gauss-Newton or exact Hessian (see the module docs).
    pub hessian: HessianKind,
    /// With an OCP that carries both stage Hessian tapes (an ensemble with the full tape, see
    /// [`crate::control::ocp::Ocp::kinematic_hessian`]): iterations with the kinematic rows'
    /// curvature only before the full Hessian is taken. Most solves converge within them at a
    /// hundredth of the tape cost; far from the reference the specialists' curvature matters and
    /// the structured Hessian only converges linearly.
    pub full_hessian_after: usize,
    /// After [`SqpSettings::full_hessian_after`]: the specialists' share of the curvature (the
    /// full tape minus the kinematic one) is evaluated at every `curvature_refresh`-th iteration
    /// and kept for those in between, where only the kinematic rows' curvature is re-evaluated at
    /// the iterate (1: the full tape at every iteration). The Hessian only shapes the steps, not
    /// the fixed point: the solution is the same, and the full tape costs 3-4x the `F, A, B` one.
    pub curvature_refresh: usize,
    /// Keep the specialists' share of the curvature from one solve to the next, shifted by a stage
    /// as the plan and the multipliers are ([`Sqp::shift`]), and use it with the kinematic rows'
    /// curvature in the first iterations too: consecutive samples of a corner need the same
    /// curvature, and they converge in the iterations they spent on the kinematic Hessian.
    pub carry_curvature: bool,
    /// Convergence in a flat valley: a feasible iterate whose step predicts a first-order
    /// decrease `|grad J . d|` below `decrease_tol max(|J|, 1e-6)` has converged in objective even if
    /// the step itself is still above `tol`.
    pub decrease_tol: f64,
    /// Wall-time budget of one solve, s (`None`: none). Before each iteration after the first the
    /// solver checks that the slowest iteration so far still fits in what is left; if not it
    /// returns the current iterate with [`SolveStatus::Deadline`]. The iterate is a convex
    /// combination of QP solutions and the warm start, so it satisfies the input bounds and the
    /// steering-rate limit; the first iteration always runs (a sample is never lost).
    pub deadline_s: Option<f64>,
    /// The line search evaluates the full step's trial point with the `F, A, B` tape instead of
    /// `F` alone; when the full step is accepted (most iterations), the next iteration linearises
    /// there without evaluating again. It saves one `F` evaluation per accepted full step and
    /// costs the difference for a rejected one and for the last iteration's (the iterates are the
    /// same; `F` from the two tapes can differ in the last bits).
    #[serde(default = "yes")]
    pub reuse_trial: bool,
    /// The proximal weight is carried from one solve to the next, as it is from one iteration to
    /// the next within a solve: a solve starts from the weight the last one ended with (after a
    /// [`Sqp::reset`], or the first solve: [`SqpSettings::prox`]). RTI, one iteration per sample,
    /// otherwise starts every sample at `prox` again and stops 5% above the converged optimum
    /// (ETHZ adaptive run, median); carried, the weight falls as the samples' steps contract.
    #[serde(default = "yes")]
    pub carry_prox: bool,
    /// RTI's advanced step (Nurkanovic et al.'s AS-RTI, as acados's `as_rti_level`): in the
    /// preparation between samples ([`NmpcSolver::prepare`]), one damped SQP iteration on the
    /// problem of the predicted next state (the model from the last measurement under the
    /// applied input, the last reference shifted by one), so that the feedback's one QP starts
    /// from a plan that is nearly optimal for where the car will be. Off by default (plain RTI,
    /// the study's); docs/nmpc.md gives the measured gap.
    #[serde(default)]
    pub advanced_step: bool,
}

fn yes() -> bool {
    true
}

impl Default for SqpSettings {
    fn default() -> Self {
        SqpSettings {
            mode: Mode::Sqp,
            max_iter: 50,
            tol: 1e-6,
            min_step: 1e-4,
            prox: 1e-3,
            hessian: HessianKind::Auto,
            full_hessian_after: 5,
            curvature_refresh: 3,
            carry_curvature: true,
            decrease_tol: 1e-7,
            deadline_s: None,
            reuse_trial: true,
            carry_prox: true,
            advanced_step: false,
        }
    }
}

impl SqpSettings {
    /// The RTI settings (one QP per sample).
    pub fn rti() -> Self {
        SqpSettings { mode: Mode::Rti, ..Self::default() }
    }

    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), crate::Error> {
        if self.max_iter == 0 {
            return Err(crate::Error::setting("sqp.max_iter", 0, "at least 1"));
        }
        if self.curvature_refresh == 0 {
            return Err(crate::Error::setting("sqp.curvature_refresh", 0, "at least 1 (1: every iteration)"));
        }
        if !(self.prox.is_finite() && self.prox >= 0.0) {
            return Err(crate::Error::setting("sqp.prox", self.prox, "finite and >= 0"));
        }
        if !(self.tol.is_finite() && self.tol > 0.0) {
            return Err(crate::Error::setting("sqp.tol", self.tol, "finite and positive"));
        }
        if !(self.decrease_tol.is_finite() && self.decrease_tol >= 0.0) {
            return Err(crate::Error::setting("sqp.decrease_tol", self.decrease_tol, "finite and >= 0"));
        }
        if let Some(d) = self.deadline_s {
            if !(d.is_finite() && d > 0.0) {
                return Err(crate::Error::setting("sqp.deadline_s", d, "finite and positive (seconds)"));
            }
        }
        Ok(())
    }
}

/// The native SQP/RTI solver: workspace allocated once per OCP.
pub struct Sqp<Q: QpSolver> {
    /// The settings it was built with.
    pub settings: SqpSettings,
    qp: OcpQp,
    sol: QpSolution,
    qp_solver: Q,
    eval: StageEval,
    /// The stage Hessian's buffers (exact-Hessian mode only), and those of the kinematic tape
    /// the first iterations use when the OCP has both.
    hess: Option<StageHessEval>,
    hess_kin: Option<StageHessEval>,
    /// The specialists' share of the curvature at the last full-tape evaluation (full minus
    /// kinematic, packed lower triangles, stage-major), kept between refreshes.
    spec_curv: Vec<f64>,
    have_spec: bool,
    /// The dynamics' curvature goes into the QPs.
    exact: bool,
    /// Multiplier estimates of the dynamics `x_{k+1} = F_k`, `H x NX`, and whether they are set.
    lam: Vec<f64>,
    have_lam: bool,
    /// Iterate: `x_0..x_H` and `u_0..u_{H-1}`.
    x: Vec<f64>,
    u: Vec<f64>,
    /// Trial point of the line search, and the QP's states without the augmented inputs.
    xt: Vec<f64>,
    xq: Vec<f64>,
    ut: Vec<f64>,
    /// Defects `F(x_k, u_k) - x_{k+1}` at the iterate.
    defect: Vec<f64>,
    /// The proximal weight the last solve ended with ([`SqpSettings::carry_prox`]).
    prox_carried: Option<f64>,
    /// The advanced step's data ([`SqpSettings::advanced_step`]): the last feedback's measured
    /// state, applied input and reference, and the predicted problem's reference.
    last_x0: [f64; NX],
    last_u0: [f64; NU],
    last_reference: Vec<[f64; 2]>,
    predicted_reference: Vec<[f64; 2]>,
    have_last: bool,
    initialized: bool,
    /// Stage 0's point of the last linearisation (the `A_0`, `B_0` of the last QP).
    lin0: ([f64; NX], [f64; NU]),
    mu: f64,
    /// Merits of the last accepted iterates (non-monotone line search).
    merits: [f64; 3],
    /// `eval` holds `F, A, B` at the current iterate (the line search's accepted full step).
    linearised: bool,
    /// Merit evaluations of this solve.
    merit_evaluations: usize,
    /// Second-order correction: its QP solution, the defects it shifts by, and its counters.
    sol_soc: QpSolution,
    soc_shift: Vec<f64>,
    soc_qp_s: f64,
    soc_qp_iterations: usize,
    soc_accepted: usize,
    /// The last line search's `grad J . d` and `J` (the predicted first-order decrease).
    last_decrease: (f64, f64),
}

impl<Q: QpSolver> Sqp<Q> {
    /// A solver for `ocp` with the QP backend `qp_solver`.
    pub fn new(ocp: &Ocp, settings: SqpSettings, qp_solver: Q) -> Result<Self, crate::Error> {
        settings.validate()?;
        let has_tape = ocp.stage_hessian.is_some();
        let exact = match settings.hessian {
            HessianKind::Auto => qp_solver.accepts_indefinite_hessian() && has_tape,
            HessianKind::GaussNewton => false,
            HessianKind::Exact if !has_tape => {
                return Err(crate::Error::setting(
                    "sqp.hessian",
                    "exact",
                    "an OCP with a stage Hessian (Ocp::ensemble_with_hessian)",
                ))
            }
            HessianKind::Exact if qp_solver.accepts_indefinite_hessian() => true,
            HessianKind::Exact => {
                return Err(crate::Error::setting(
                    "sqp.hessian",
                    "exact",
                    format!(
                        "a QP backend that accepts indefinite Hessians (riccati), not {}",
                        qp_solver.name()
                    ),
                ))
            }
        };
        let h = ocp.horizon();
        let dims = Dims { n: h, nx: NXA, nu: NU, ng: 1 };
        let mut qp = OcpQp::new(dims);
        let s = &ocp.settings;
        let lim = ocp.limits();
        let (lo, hi) = input_box(&lim);
        // the cost blocks (Q, S, R, q, r) are written by `fill_dynamics` at every iteration
        for k in 0..h {
            for i in 0..NU {
                // the augmented state copies the input
                qp.b[k * NXA * NU + (NX + i) * NU + i] = 1.0;
                qp.u_lb[k * NU + i] = lo[i];
                qp.u_ub[k * NU + i] = hi[i];
            }
            // steering rate: delta_k - delta_{k-1}
            qp.cg[k * NXA + NX + 1] = -1.0;
            qp.dg[k * NU + 1] = 1.0;
            qp.g_lb[k] = -lim.steer_rate * s.ts;
            qp.g_ub[k] = lim.steer_rate * s.ts;
        }
        Ok(Sqp {
            settings,
            sol: QpSolution::new(dims),
            qp,
            qp_solver,
            eval: StageEval::new(ocp),
            hess: if exact { StageHessEval::new(ocp) } else { None },
            hess_kin: match (&ocp.kinematic_hessian, exact) {
                (Some(f), true) => Some(StageHessEval::for_tape(f, ocp.horizon())),
                _ => None,
            },
            spec_curv: vec![0.0; h * STAGE_HESS],
            have_spec: false,
            exact,
            lam: vec![0.0; h * NX],
            have_lam: false,
            x: vec![0.0; (h + 1) * NX],
            u: vec![0.0; h * NU],
            xt: vec![0.0; (h + 1) * NX],
            xq: vec![0.0; (h + 1) * NX],
            ut: vec![0.0; h * NU],
            defect: vec![0.0; h * NX],
            initialized: false,
            prox_carried: None,
            last_x0: [0.0; NX],
            last_u0: [0.0; NU],
            last_reference: vec![[0.0; 2]; h],
            predicted_reference: vec![[0.0; 2]; h],
            have_last: false,
            lin0: ([f64::NAN; NX], [f64::NAN; NU]),
            mu: 1.0,
            merits: [f64::NEG_INFINITY; 3],
            linearised: false,
            merit_evaluations: 0,
            sol_soc: QpSolution::new(dims),
            soc_shift: vec![0.0; h * NX],
            soc_qp_s: 0.0,
            soc_qp_iterations: 0,
            soc_accepted: 0,
            last_decrease: (0.0, 0.0),
        })
    }

    /// Whether the QPs carry the dynamics' curvature (see [`HessianKind`]).
    pub fn exact_hessian(&self) -> bool {
        self.exact
    }

    /// The QP backend's name.
    pub fn qp_name(&self) -> &'static str {
        self.qp_solver.name()
    }

    /// The QP of the last iteration (for inspection and for recording QP benchmarks).
    pub fn qp(&self) -> &OcpQp {
        &self.qp
    }

    /// The QP backend.
    pub fn qp_solver(&self) -> &Q {
        &self.qp_solver
    }

    /// The QP backend, mutable (e.g. to take what a recording backend kept).
    pub fn qp_solver_mut(&mut self) -> &mut Q {
        &mut self.qp_solver
    }

    /// Stage 0's `(x_0, u_0)` at the last linearisation: the point of the `A_0`, `B_0` in the
    /// last QP (for the audit of a closed-loop run).
    pub fn linearization(&self) -> ([f64; NX], [f64; NU]) {
        self.lin0
    }

    /// The current plan: states `x_0..x_H`, inputs `u_0..u_{H-1}`.
    pub fn plan(&self) -> (&[f64], &[f64]) {
        (&self.x, &self.u)
    }

    /// Sets the initial guess (e.g. a plan from elsewhere).
    pub fn set_guess(&mut self, x: &[f64], u: &[f64]) {
        self.x.copy_from_slice(x);
        self.u.copy_from_slice(u);
        self.initialized = true;
    }

    /// Forgets the warm start: the next solve starts from a rollout of `u_prev`.
    pub fn reset(&mut self) {
        self.initialized = false;
        self.have_lam = false;
        self.have_spec = false;
        self.prox_carried = None;
        self.have_last = false;
    }

    /// The advanced step's preparation ([`SqpSettings::advanced_step`]; nothing otherwise, or
    /// before a feedback): one damped SQP iteration on the predicted next problem, at the
    /// shifted plan.
    pub fn prepare(&mut self, ocp: &Ocp, model: &[f64]) {
        let h = ocp.horizon();
        if !(self.settings.advanced_step
            && self.settings.mode == Mode::Rti
            && self.have_last
            && self.initialized)
            || model.len() != ocp.np
        {
            return;
        }
        let x0 = self.eval.value_one(ocp, &self.last_x0, &self.last_u0, model);
        if !x0.iter().all(|v| v.is_finite()) {
            return;
        }
        // the reference one sample on: shifted, its last point extrapolated
        self.predicted_reference[..h - 1].copy_from_slice(&self.last_reference[1..]);
        let last = self.last_reference[h - 1];
        let before = if h > 1 { self.last_reference[h - 2] } else { last };
        self.predicted_reference[h - 1] = [2.0 * last[0] - before[0], 2.0 * last[1] - before[1]];
        let (u0, reference) = (self.last_u0, std::mem::take(&mut self.predicted_reference));
        let (mode, max_iter) = (self.settings.mode, self.settings.max_iter);
        self.settings.mode = Mode::Sqp;
        self.settings.max_iter = 1;
        let _ = self.solve(ocp, &Params { x0: &x0, u_prev: &u0, reference: &reference, model });
        self.settings.mode = mode;
        self.settings.max_iter = max_iter;
        self.predicted_reference = reference;
    }

    /// Shifts the plan by one stage (warm start for the next sample): `u_k <- u_{k+1}`,
    /// `x_k <- x_{k+1}`, the last input repeated and the last state propagated with it.
    pub fn shift(&mut self, ocp: &Ocp, model: &[f64]) {
        self.eval.shift_plan(ocp, &mut self.x, &mut self.u, model);
        self.lam.copy_within(NX.., 0);
        self.spec_curv.copy_within(STAGE_HESS.., 0);
    }

    /// Rollout of the model from `x0` with constant input `u`.
    fn rollout(&mut self, ocp: &Ocp, x0: &[f64; NX], u: &[f64; NU], model: &[f64]) {
        let h = ocp.horizon();
        self.x[..NX].copy_from_slice(x0);
        for k in 0..h {
            self.u[k * NU..(k + 1) * NU].copy_from_slice(u);
        }
        // one stage at a time (stage k's input is x_k), scalar evaluations
        for k in 0..h {
            let next = self.eval.value_one(ocp, &self.x[k * NX..], &self.u[k * NU..], model);
            self.x[(k + 1) * NX..(k + 2) * NX].copy_from_slice(&next);
        }
    }

    /// Solves the OCP for the parameters `p`, warm started from the current plan.
    pub fn solve(&mut self, ocp: &Ocp, p: &Params<'_>) -> SolveInfo {
        let start = Instant::now();
        let h = ocp.horizon();
        let mut t = TimeSplit::default();
        let mut info = SolveInfo::start();
        if !p.is_valid(h) {
            info.status = SolveStatus::InvalidInput;
            info.time.total_s = start.elapsed().as_secs_f64();
            return info;
        }
        if !self.initialized {
            let te = Instant::now();
            self.rollout(ocp, p.x0, p.u_prev, p.model);
            t.eval_s += te.elapsed().as_secs_f64();
            self.initialized = true;
        }
        // the measured state replaces the plan's first state
        self.x[..NX].copy_from_slice(p.x0);
        self.qp.x0[..NX].copy_from_slice(p.x0);
        self.qp.x0[NX..].copy_from_slice(p.u_prev);
        let max_iter = if self.settings.mode == Mode::Rti { 1 } else { self.settings.max_iter };
        let mut status = SolveStatus::MaxIterations;
        let mut prox = match (self.settings.carry_prox, self.prox_carried) {
            (true, Some(p)) => p,
            _ => self.settings.prox,
        };
        let mut last_step = f64::INFINITY;
        let mut last_alpha = 1.0;
        let mut radius = 1.0;
        self.mu = 1e-3;
        self.merits = [f64::NEG_INFINITY; 3];
        self.soc_accepted = 0;
        self.merit_evaluations = 0;
        // a linearisation left by the last solve is not at this solve's (new) first state
        self.linearised = false;
        if !self.settings.carry_curvature {
            self.have_spec = false;
        }
        let mut slowest = 0.0f64;
        for it in 0..max_iter {
            let t_it = Instant::now();
            if let Some(d) = self.settings.deadline_s {
                if it > 0 && start.elapsed().as_secs_f64() + slowest > d {
                    status = SolveStatus::Deadline;
                    break;
                }
            }
            info.iterations = it + 1;
            // linearise at the iterate
            let te = Instant::now();
            self.lin0.0.copy_from_slice(&self.x[..NX]);
            self.lin0.1.copy_from_slice(&self.u[..NU]);
            if !self.linearised {
                self.eval.load(&self.x, &self.u, p.model, h);
                self.eval.eval(ocp);
            }
            self.linearised = false;
            t.eval_s += te.elapsed().as_secs_f64();
            self.fill_dynamics(ocp, p.reference, h, prox);
            let curvature = self.exact && self.have_lam;
            let mut curv = Curvature::Kinematic;
            if curvature {
                let te = Instant::now();
                let point = (&self.x[..], &self.u[..], p.model);
                let after = self.settings.full_hessian_after;
                curv = match (&mut self.hess_kin, &ocp.kinematic_hessian, &mut self.hess) {
                    (Some(he), Some(f), _) if it < after => {
                        he.eval_tape(f, point, &self.lam, NX, 1.0, h);
                        if self.have_spec && self.settings.carry_curvature {
                            Curvature::Lagged
                        } else {
                            Curvature::Kinematic
                        }
                    }
                    (Some(he), Some(f), Some(hf)) => {
                        he.eval_tape(f, point, &self.lam, NX, 1.0, h);
                        if !self.have_spec || (it - after).is_multiple_of(self.settings.curvature_refresh) {
                            hf.eval(ocp, point, &self.lam, NX, 1.0, h);
                            for k in 0..h {
                                for idx in 0..STAGE_HESS {
                                    self.spec_curv[k * STAGE_HESS + idx] =
                                        hf.packed(idx, k) - he.packed(idx, k);
                                }
                            }
                            info.full_hessian_iterations += 1;
                            self.have_spec = true;
                            Curvature::Full
                        } else {
                            Curvature::Lagged
                        }
                    }
                    (_, _, Some(hf)) => {
                        hf.eval(ocp, point, &self.lam, NX, 1.0, h);
                        Curvature::Full
                    }
                    _ => Curvature::Kinematic,
                };
                t.eval_s += te.elapsed().as_secs_f64();
                self.add_curvature(h, curv);
            }
            if self.settings.mode == Mode::Sqp {
                self.trust_region(ocp, h, radius);
            }
            let tq = Instant::now();
            let mut qs = self.qp_solver.solve(&self.qp, &mut self.sol);
            info.qp_iterations += self.sol.iterations;
            if qs == QpStatus::Infeasible && radius < 1.0 {
                // the trust region cut the feasible set off (an iterate off the rate limit)
                radius = 1.0;
                self.trust_region(ocp, h, radius);
                qs = self.qp_solver.solve(&self.qp, &mut self.sol);
                info.qp_iterations += self.sol.iterations;
            }
            // not convex with the curvature: regularise it (the proximal weight is delta I on
            // the Hessian, as IPOPT's inertia correction), then fall back to Gauss-Newton
            let mut tries = 0;
            while curvature && qs == QpStatus::NonConvex && tries < REGULARISATIONS {
                tries += 1;
                prox = (prox * 3.0).max(REG_FLOOR);
                self.fill_dynamics(ocp, p.reference, h, prox);
                self.add_curvature(h, curv);
                qs = self.qp_solver.solve(&self.qp, &mut self.sol);
                info.qp_iterations += self.sol.iterations;
            }
            if curvature && qs != QpStatus::Solved && qs != QpStatus::Infeasible {
                // this iteration is Gauss-Newton
                self.fill_dynamics(ocp, p.reference, h, prox);
                qs = self.qp_solver.solve(&self.qp, &mut self.sol);
                info.qp_iterations += self.sol.iterations;
            } else if curvature {
                info.exact_hessian_iterations += 1;
            }
            t.qp_s += tq.elapsed().as_secs_f64();
            info.qp_status = qs;
            if qs != QpStatus::Solved {
                status =
                    if qs == QpStatus::NonFinite { SolveStatus::NonFinite } else { SolveStatus::QpFailure };
                break;
            }
            // step and KKT measure at the iterate
            let mut step: f64 = 0.0;
            let mut ustep: f64 = 0.0;
            for k in 0..h {
                for i in 0..NU {
                    ustep = ustep.max((self.sol.u[k * NU + i] - self.u[k * NU + i]).abs());
                }
                for i in 0..NX {
                    step = step.max((self.sol.x[(k + 1) * NXA + i] - self.x[(k + 1) * NX + i]).abs());
                }
            }
            step = step.max(ustep);
            let infeas = self.defect.iter().fold(0.0f64, |m, d| m.max(d.abs()));
            // the inputs are the decisions; the states follow from them through the dynamics
            info.kkt = ustep.max(infeas);
            let alpha = if self.settings.mode == Mode::Rti {
                1.0
            } else {
                let te = Instant::now();
                self.soc_qp_s = 0.0;
                self.soc_qp_iterations = 0;
                let a = self.line_search(ocp, p, h);
                t.eval_s += te.elapsed().as_secs_f64() - self.soc_qp_s;
                t.qp_s += self.soc_qp_s;
                info.qp_iterations += self.soc_qp_iterations;
                a
            };
            // Levenberg-Marquardt adaptation: damp more when the step was shortened or, for
            // Gauss-Newton (which neglects the dynamics' curvature and may not contract), did
            // not contract
            let contracted = step <= 0.7 * last_step || (curvature && alpha == 1.0);
            prox = if alpha == 1.0 && contracted {
                // with the exact Hessian the proximal term only regularises: let it vanish fast,
                // but not right after a shortened step (the model was not trusted there)
                let div = if last_alpha < 1.0 {
                    2.0
                } else if curvature {
                    10.0
                } else {
                    3.0
                };
                (prox / div).max(1e-9)
            } else {
                (prox * 4.0).clamp(1e-7, 1e3)
            };
            last_step = step;
            last_alpha = alpha;
            // the input trust region: shrink to half the step that was cut, widen after a full
            // step that reached it
            let lim = ocp.limits();
            let scaled = ustep_scaled(&self.sol.u, &self.u, &lim);
            radius = if alpha < 1.0 {
                (0.5 * scaled).max(1e-3)
            } else if scaled >= 0.9 * radius {
                (2.0 * radius).min(1.0)
            } else {
                radius
            };
            for k in 0..h {
                for i in 0..NX {
                    let v = &mut self.lam[k * NX + i];
                    *v += alpha * (self.sol.pi[k * NXA + i] - *v);
                }
            }
            self.have_lam = true;
            for k in 0..h {
                for i in 0..NU {
                    let v = &mut self.u[k * NU + i];
                    *v += alpha * (self.sol.u[k * NU + i] - *v);
                }
                for i in 0..NX {
                    let v = &mut self.x[(k + 1) * NX + i];
                    *v += alpha * (self.sol.x[(k + 1) * NXA + i] - *v);
                }
            }
            if self.settings.mode == Mode::Rti {
                status = SolveStatus::Solved;
                break;
            }
            // converged: the step is below the tolerance, or (a flat valley, where the step
            // converges slowly but the objective has) the step is feasible and the first-order
            // decrease it predicts is below `decrease_tol` relative to the objective (relative
            // down to 1e-6: a car on its reference has an objective near 0, where 1 + |J| would
            // make the test absolute and stop it short)
            let (gd, j) = self.last_decrease;
            let flat =
                infeas <= self.settings.tol && gd.abs() <= self.settings.decrease_tol * j.abs().max(1e-6);
            if info.kkt <= self.settings.tol || flat {
                status = SolveStatus::Solved;
                break;
            }
            slowest = slowest.max(t_it.elapsed().as_secs_f64());
        }
        if !(self.x.iter().chain(&self.u).all(|v| v.is_finite())) {
            status = SolveStatus::NonFinite;
        }
        if prox.is_finite() && status != SolveStatus::NonFinite {
            self.prox_carried = Some(prox);
        }
        if self.settings.mode == Mode::Rti && self.settings.advanced_step {
            // what the next preparation predicts from (the input the plan applies now)
            self.last_x0.copy_from_slice(p.x0);
            self.last_u0.copy_from_slice(&self.u[..NU]);
            self.last_reference.copy_from_slice(p.reference);
            self.have_last = status == SolveStatus::Solved;
        }
        info.status = status;
        info.second_order_corrections = self.soc_accepted;
        info.merit_evaluations = self.merit_evaluations;
        info.objective = ocp.cost(&self.x, &self.u, p.u_prev, p.reference);
        t.total_s = start.elapsed().as_secs_f64();
        t.other_s = (t.total_s - t.eval_s - t.qp_s).max(0.0);
        info.time = t;
        info
    }

    /// The QP's input bounds: the car's limits intersected with the trust region `u +- radius *
    /// range` (`radius = 1` leaves the limits as they are).
    fn trust_region(&mut self, ocp: &Ocp, h: usize, radius: f64) {
        let (lo, hi) = input_box(&ocp.limits());
        for k in 0..h {
            for i in 0..NU {
                let j = k * NU + i;
                let r = radius * (hi[i] - lo[i]);
                self.qp.u_lb[j] = if radius >= 1.0 { lo[i] } else { lo[i].max(self.u[j] - r) };
                self.qp.u_ub[j] = if radius >= 1.0 { hi[i] } else { hi[i].min(self.u[j] + r) };
            }
        }
    }

    /// Writes `A_k`, `B_k`, `b_k` of the augmented QP from the stage evaluation, the defects, and
    /// the linear terms of the proximal weight, `-2 prox zbar`.
    fn fill_dynamics(&mut self, ocp: &Ocp, reference: &[[f64; 2]], h: usize, prox: f64) {
        let s = &ocp.settings;
        // Gauss-Newton: the cost's Hessian plus the proximal term, PSD by construction
        self.qp.hessian_psd = true;
        self.qp.q_mat.fill(0.0);
        self.qp.s_mat.fill(0.0);
        self.qp.r_mat.fill(0.0);
        for k in 1..=h {
            let w = s.position_weight(k, h);
            let q = &mut self.qp.q_mat[k * NXA * NXA..(k + 1) * NXA * NXA];
            for i in 0..NX {
                let wi = if i < 2 { w } else { 0.0 };
                q[i * NXA + i] = 2.0 * (wi + prox);
                let r = if i < 2 { -2.0 * w * reference[k - 1][i] } else { 0.0 };
                self.qp.q[k * NXA + i] = r - 2.0 * prox * self.x[k * NX + i];
            }
            if k < h {
                // (u_k - u_{k-1})' R (u_k - u_{k-1}), u_{k-1} the augmented state
                for i in 0..NU {
                    q[(NX + i) * NXA + NX + i] = 2.0 * s.r[i];
                }
            }
        }
        for k in 0..h {
            for i in 0..NU {
                self.qp.r_mat[k * NU * NU + i * NU + i] = 2.0 * (s.r[i] + prox);
                self.qp.s_mat[k * NU * NXA + i * NXA + NX + i] = -2.0 * s.r[i];
                self.qp.r[k * NU + i] = -2.0 * prox * self.u[k * NU + i];
            }
        }
        let e = &self.eval;
        for k in 0..h {
            e.linearize_into(
                k,
                (&self.x[k * NX..(k + 1) * NX], &self.u[k * NU..(k + 1) * NU]),
                (&mut self.qp.a[k * NXA * NXA..(k + 1) * NXA * NXA], NXA),
                (&mut self.qp.b[k * NXA * NU..(k + 1) * NXA * NU], NU),
                &mut self.qp.c[k * NXA..k * NXA + NX],
            );
            for i in 0..NX {
                self.defect[k * NX + i] = e.out(i, k) - self.x[(k + 1) * NX + i];
            }
        }
    }

    /// Adds the dynamics' curvature `d^2 (lam_k' F_k)` (in `self.hess`) to the QP's stage
    /// Hessians, with the linear terms that centre it at the iterate: the QP is written in the
    /// variables, so `1/2 (z - zbar)' H (z - zbar)` adds `-H zbar` to the gradient.
    fn add_curvature(&mut self, h: usize, curv: Curvature) {
        self.qp.hessian_psd = false;
        let (Some(e), spec) = (match curv {
            Curvature::Full => (self.hess.as_ref(), None),
            Curvature::Kinematic => (self.hess_kin.as_ref().or(self.hess.as_ref()), None),
            Curvature::Lagged => (self.hess_kin.as_ref(), Some(&self.spec_curv)),
        }) else {
            return;
        };
        let get = |i: usize, j: usize, k: usize| {
            e.get(i, j, k) + spec.map_or(0.0, |s| s[k * STAGE_HESS + hessian_index(i, j)])
        };
        for k in 0..h {
            let xk = &self.x[k * NX..(k + 1) * NX];
            let uk = &self.u[k * NU..(k + 1) * NU];
            let zbar = |j: usize| if j < NX { xk[j] } else { uk[j - NX] };
            for i in 0..NX + NU {
                let mut g = 0.0;
                for j in 0..NX + NU {
                    g += get(i, j, k) * zbar(j);
                }
                if i < NX {
                    if k > 0 {
                        self.qp.q[k * NXA + i] -= g;
                    }
                } else {
                    self.qp.r[k * NU + i - NX] -= g;
                }
            }
            for i in 0..NX {
                for j in 0..NX {
                    self.qp.q_mat[k * NXA * NXA + i * NXA + j] += get(i, j, k);
                }
            }
            for i in 0..NU {
                for j in 0..NX {
                    self.qp.s_mat[k * NU * NXA + i * NXA + j] += get(NX + i, j, k);
                }
                for j in 0..NU {
                    self.qp.r_mat[k * NU * NU + i * NU + j] += get(NX + i, NX + j, k);
                }
            }
        }
    }

    /// Merit `J + mu |defects|_1`; returns the accepted step length.
    fn line_search(&mut self, ocp: &Ocp, p: &Params<'_>, h: usize) -> f64 {
        let pi_max = self.sol.pi.chunks(NXA).flat_map(|c| c[..NX].iter()).fold(0.0f64, |m, v| m.max(v.abs()));
        self.mu = self.mu.max(1.1 * pi_max + 1e-3);
        let l1 = |d: &[f64]| d.iter().map(|v| v.abs()).sum::<f64>();
        let j0 = ocp.cost(&self.x, &self.u, p.u_prev, p.reference);
        let phi0 = j0 + self.mu * l1(&self.defect);
        // non-monotone reference (Grippo-Lampariello-Lucidi): the worst of the last merits, so that
        // a full step that raises the merit once (the Maratos effect) is still taken
        let phi_ref = self.merits.iter().copied().fold(phi0, f64::max);
        // directional derivative of the merit along the step d: grad J . d - mu |c|_1, with
        // grad J . d = J(z + d) - J(z) - d'Hd/2 exactly (J is quadratic)
        for k in 0..=h {
            self.xq[k * NX..(k + 1) * NX].copy_from_slice(&self.sol.x[k * NXA..k * NXA + NX]);
        }
        let jqp = ocp.cost(&self.xq, &self.sol.u, p.u_prev, p.reference);
        let s = &ocp.settings;
        let mut half_dhd = 0.0;
        for k in 0..h {
            let w = s.position_weight(k + 1, h);
            for i in 0..2 {
                half_dhd += w * (self.xq[(k + 1) * NX + i] - self.x[(k + 1) * NX + i]).powi(2);
            }
            for i in 0..NU {
                let d = self.sol.u[k * NU + i] - self.u[k * NU + i];
                let dp = if k == 0 { 0.0 } else { self.sol.u[(k - 1) * NU + i] - self.u[(k - 1) * NU + i] };
                half_dhd += s.r[i] * (d - dp).powi(2);
            }
        }
        let dphi = (jqp - j0 - half_dhd) - self.mu * l1(&self.defect);
        self.last_decrease = (jqp - j0 - half_dhd, j0);
        let mut alpha = 1.0;
        loop {
            for k in 0..h {
                for i in 0..NU {
                    self.ut[k * NU + i] =
                        self.u[k * NU + i] + alpha * (self.sol.u[k * NU + i] - self.u[k * NU + i]);
                }
            }
            self.xt[..NX].copy_from_slice(&self.x[..NX]);
            for k in 0..h {
                for i in 0..NX {
                    let xi = self.x[(k + 1) * NX + i];
                    self.xt[(k + 1) * NX + i] = xi + alpha * (self.sol.x[(k + 1) * NXA + i] - xi);
                }
            }
            let full = alpha == 1.0 && self.settings.reuse_trial;
            self.merit_evaluations += 1;
            let phi = merit(&mut self.eval, ocp, p, self.mu, &self.xt, &self.ut, full);
            // (a relative 1e-12 allowance for rounding once the merit has converged)
            let noise = 1e-12 * (1.0 + phi0.abs());
            if (phi.is_finite() && phi <= phi_ref + 1e-4 * alpha * dphi + noise)
                || alpha <= self.settings.min_step
            {
                self.merits.rotate_right(1);
                self.merits[0] = phi0;
                // the trial point is the next iterate (x + 1 (x_qp - x), as the update computes it)
                self.linearised = full;
                return alpha;
            }
            if alpha == 1.0 && self.second_order_correction(ocp, p, h, phi_ref + 1e-4 * dphi + noise) {
                self.merits.rotate_right(1);
                self.merits[0] = phi0;
                return 1.0;
            }
            alpha *= 0.5;
        }
    }

    /// Second-order correction of a rejected full step (against the Maratos effect): the QP again
    /// with its dynamics shifted by the defects at the trial point (in `self.eval`), `c(z) <-
    /// c(z + d) - A d`, which bends the step back onto the constraints to second order. If the
    /// corrected point's merit is below `accept`, it replaces the QP solution and `true` is
    /// returned; otherwise the QP and its solution are restored.
    fn second_order_correction(&mut self, ocp: &Ocp, p: &Params<'_>, h: usize, accept: f64) -> bool {
        for k in 0..h {
            for i in 0..NX {
                let d = self.eval.value(i, k) - self.xt[(k + 1) * NX + i];
                self.soc_shift[k * NX + i] = d;
                self.qp.c[k * NXA + i] += d;
            }
        }
        let tq = Instant::now();
        let qs = self.qp_solver.solve(&self.qp, &mut self.sol_soc);
        self.soc_qp_s += tq.elapsed().as_secs_f64();
        self.soc_qp_iterations += self.sol_soc.iterations;
        for k in 0..h {
            for i in 0..NX {
                self.qp.c[k * NXA + i] -= self.soc_shift[k * NX + i];
            }
        }
        if qs != QpStatus::Solved {
            return false;
        }
        self.xt[..NX].copy_from_slice(&self.x[..NX]);
        for k in 0..h {
            self.xt[(k + 1) * NX..(k + 2) * NX]
                .copy_from_slice(&self.sol_soc.x[(k + 1) * NXA..(k + 1) * NXA + NX]);
        }
        self.merit_evaluations += 1;
        let phi = merit(&mut self.eval, ocp, p, self.mu, &self.xt, &self.sol_soc.u, false);
        if phi.is_finite() && phi <= accept {
            std::mem::swap(&mut self.sol, &mut self.sol_soc);
            self.soc_accepted += 1;
            true
        } else {
            false
        }
    }
}

/// The input box `(lower, upper)` of `(D, delta)`: the duty range and the steering limit.
fn input_box(lim: &crate::vehicle::InputLimits) -> ([f64; NU], [f64; NU]) {
    ([lim.duty[0], -lim.steer], [lim.duty[1], lim.steer])
}

/// The largest input step `|u_qp - u|` relative to each input's range.
fn ustep_scaled(uq: &[f64], u: &[f64], lim: &crate::vehicle::InputLimits) -> f64 {
    let (lo, hi) = input_box(lim);
    uq.iter()
        .zip(u)
        .enumerate()
        .fold(0.0f64, |m, (j, (a, b))| m.max((a - b).abs() / (hi[j % NU] - lo[j % NU])))
}

/// The l1 merit `J(x, u) + mu |F(x_k, u_k) - x_{k+1}|_1` of a trial point (its defects stay in
/// `eval`'s values). With `full`, `F` comes from the `F, A, B` tape, whose outputs then hold the
/// linearisation at the trial point.
fn merit(eval: &mut StageEval, ocp: &Ocp, p: &Params<'_>, mu: f64, x: &[f64], u: &[f64], full: bool) -> f64 {
    let h = ocp.horizon();
    eval.load(x, u, p.model, h);
    if full {
        eval.eval_with_value(ocp);
    } else {
        eval.eval_value(ocp);
    }
    let mut c1 = 0.0;
    for k in 0..h {
        for i in 0..NX {
            c1 += (eval.value(i, k) - x[(k + 1) * NX + i]).abs();
        }
    }
    ocp.cost(x, u, p.u_prev, p.reference) + mu * c1
}

impl<Q: QpSolver> NmpcSolver for Sqp<Q> {
    fn solve(&mut self, ocp: &Ocp, p: &Params<'_>) -> SolveInfo {
        Sqp::solve(self, ocp, p)
    }
    fn plan(&self) -> (&[f64], &[f64]) {
        Sqp::plan(self)
    }
    fn shift(&mut self, ocp: &Ocp, model: &[f64]) {
        Sqp::shift(self, ocp, model)
    }
    fn reset(&mut self) {
        Sqp::reset(self)
    }
    fn name(&self) -> String {
        let mode = if self.settings.mode == Mode::Rti { "rti" } else { "sqp" };
        format!("{mode}/{}", self.qp_name())
    }
    fn linearization(&self) -> Option<([f64; NX], [f64; NU])> {
        Some(Sqp::linearization(self))
    }
    fn deadline_s(&self) -> Option<f64> {
        self.settings.deadline_s
    }
    fn prepare(&mut self, ocp: &Ocp, model: &[f64]) {
        Sqp::prepare(self, ocp, model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_names_match_the_json_names() {
        use SolveStatus::*;
        for s in [Solved, MaxIterations, Deadline, QpFailure, NonFinite, InvalidInput, SolverFailure] {
            assert_eq!(serde_json::to_value(s).unwrap(), serde_json::Value::from(s.as_str()));
        }
    }
}
