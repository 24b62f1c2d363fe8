//! The NMPC solver interface, shared by every backend: the parameters of one solve, its outcome
//! (a status and a time split), and the [`NmpcSolver`] trait the controller drives.
//!
//! One status set for all solvers, as acados has: the native SQP/RTI ([`super::sqp`]) and IPOPT
//! (`super::ipopt`, feature `ipopt`) depend on this module only, never on each other.

use crate::control::ocp::Ocp;
use crate::control::qp::QpStatus;
use crate::vehicle::{NU, NX};
use serde::Serialize;

/// How a solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// Converged to the KKT tolerance (RTI: its one QP solved).
    Solved,
    /// The iteration limit was reached; the iterate is returned.
    MaxIterations,
    /// The solve's time budget ran out (`SqpSettings::deadline_s`); the iterate is returned.
    Deadline,
    /// A QP failed; the plan is not usable.
    QpFailure,
    /// The iterate became non-finite.
    NonFinite,
    /// A parameter (initial state, previous input, reference, model parameter) was not finite.
    InvalidInput,
    /// An external NLP solver (IPOPT) failed: infeasible, restoration failure, ...
    SolverFailure,
}

impl SolveStatus {
    /// Whether the plan is usable (converged, or stopped early at a feasible iterate: the
    /// iteration limit or the deadline); otherwise the controller falls back.
    pub fn usable(self) -> bool {
        matches!(self, SolveStatus::Solved | SolveStatus::MaxIterations | SolveStatus::Deadline)
    }

    /// The name used in JSON and CSV output (`solved`, `max_iterations`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            SolveStatus::Solved => "solved",
            SolveStatus::MaxIterations => "max_iterations",
            SolveStatus::Deadline => "deadline",
            SolveStatus::QpFailure => "qp_failure",
            SolveStatus::NonFinite => "non_finite",
            SolveStatus::InvalidInput => "invalid_input",
            SolveStatus::SolverFailure => "solver_failure",
        }
    }
}

/// Where the time of a solve went, seconds.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct TimeSplit {
    /// Function and derivative evaluation (the tape).
    pub eval_s: f64,
    /// QP solves.
    pub qp_s: f64,
    /// Everything else (QP assembly, line search bookkeeping).
    pub other_s: f64,
    /// The whole solve.
    pub total_s: f64,
    /// The preparation this solve's first QP was linearised in, before the measurement
    /// ([`NmpcSolver::prepare`]: the racing RTI's); not part of `total_s`, 0 without one.
    pub preparation_s: f64,
}

impl std::ops::AddAssign for TimeSplit {
    fn add_assign(&mut self, o: Self) {
        self.eval_s += o.eval_s;
        self.qp_s += o.qp_s;
        self.other_s += o.other_s;
        self.total_s += o.total_s;
        self.preparation_s += o.preparation_s;
    }
}

/// Outcome of one solve.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SolveInfo {
    /// How the solve ended.
    pub status: SolveStatus,
    /// SQP iterations (1 for RTI).
    pub iterations: usize,
    /// Interior-point iterations of all QPs.
    pub qp_iterations: usize,
    /// The last QP's status.
    pub qp_status: QpStatus,
    /// KKT residual at the returned iterate.
    pub kkt: f64,
    /// NLP objective at the returned iterate.
    pub objective: f64,
    /// Where the time went.
    pub time: TimeSplit,
    /// Iterations whose QP used the exact Hessian.
    pub exact_hessian_iterations: usize,
    /// Full steps accepted after a second-order correction.
    pub second_order_corrections: usize,
    /// Iterations that evaluated the full stage Hessian tape (an OCP with both tapes; the others
    /// take the kinematic rows' curvature, with the specialists' share kept from the last
    /// evaluation, see [`crate::control::sqp::SqpSettings::curvature_refresh`]).
    pub full_hessian_iterations: usize,
    /// Trial points the line search evaluated (the merit at each), second-order corrections
    /// included.
    pub merit_evaluations: usize,
    /// The largest slacks of the soft constraints in the returned plan: the racing OCP's track
    /// (m beyond the shrunk border) and friction limit (m/s^2), [`crate::control::mpcc`]; 0 for
    /// the tracking OCP, which has none.
    pub slack: [f64; 2],
}

impl SolveInfo {
    /// A solve that has not iterated yet (status `solved` until it says otherwise).
    pub fn start() -> Self {
        SolveInfo {
            status: SolveStatus::Solved,
            iterations: 0,
            qp_iterations: 0,
            qp_status: QpStatus::Solved,
            kkt: f64::INFINITY,
            objective: f64::NAN,
            time: TimeSplit::default(),
            exact_hessian_iterations: 0,
            second_order_corrections: 0,
            full_hessian_iterations: 0,
            merit_evaluations: 0,
            slack: [0.0; 2],
        }
    }
}

/// The parameters of one solve.
#[derive(Clone, Debug)]
pub struct Params<'a> {
    /// The measured initial state.
    pub x0: &'a [f64; NX],
    /// The input applied at the previous sample (for the rate cost and limit).
    pub u_prev: &'a [f64; NU],
    /// `r_1..r_H`.
    pub reference: &'a [[f64; 2]],
    /// Model parameters (regime scales or weights).
    pub model: &'a [f64],
}

impl Params<'_> {
    /// Whether every parameter is finite and the reference covers the horizon `h`.
    pub fn is_valid(&self, h: usize) -> bool {
        self.x0.iter().chain(self.u_prev).chain(self.model).all(|v| v.is_finite())
            && self.reference.len() >= h
            && self.reference[..h].iter().all(|r| r[0].is_finite() && r[1].is_finite())
    }
}

/// What the controller needs of an NMPC solver: solve warm started from its plan, expose and shift
/// the plan, forget it.
pub trait NmpcSolver {
    /// Solves warm started from the current plan.
    fn solve(&mut self, ocp: &Ocp, p: &Params<'_>) -> SolveInfo;
    /// States `x_0..x_H`, inputs `u_0..u_{H-1}`.
    fn plan(&self) -> (&[f64], &[f64]);
    /// Shifts the plan one sample ahead (warm start of the next solve).
    fn shift(&mut self, ocp: &Ocp, model: &[f64]);
    /// Forgets the plan (the next solve starts cold).
    fn reset(&mut self);
    /// `sqp/clarabel`, `rti/clarabel`, `ipopt/exact`, ...
    fn name(&self) -> String;
    /// Stage 0's `(x_0, u_0)` of the last linearisation, if the solver has one.
    fn linearization(&self) -> Option<([f64; NX], [f64; NU])> {
        None
    }
    /// The wall-time budget of a solve, s, if the solver has one.
    fn deadline_s(&self) -> Option<f64> {
        None
    }
    /// The preparation of the next solve, between samples (acados' RTI preparation phase): the
    /// linearisation at the shifted plan with the model parameters `model` the next solve is
    /// expected to take. A solve whose parameters differ linearises again itself. Default:
    /// nothing (every solve linearises at its measurement).
    fn prepare(&mut self, _ocp: &Ocp, _model: &[f64]) {}
    /// A cap on the grip `mu / mass` the plan may use beyond its model's (`None`: the model's
    /// own), for a controller that knows its model overstates the grip
    /// ([`crate::driver::novelty`]). Default: ignored (the tracking solvers have no friction
    /// limit; their speed is capped instead, [`crate::driver::speed`]).
    fn cap_grip(&mut self, _grip: Option<f64>) {}
}

impl<S: NmpcSolver + ?Sized> NmpcSolver for Box<S> {
    fn solve(&mut self, ocp: &Ocp, p: &Params<'_>) -> SolveInfo {
        (**self).solve(ocp, p)
    }
    fn plan(&self) -> (&[f64], &[f64]) {
        (**self).plan()
    }
    fn shift(&mut self, ocp: &Ocp, model: &[f64]) {
        (**self).shift(ocp, model)
    }
    fn reset(&mut self) {
        (**self).reset()
    }
    fn name(&self) -> String {
        (**self).name()
    }
    fn cap_grip(&mut self, grip: Option<f64>) {
        (**self).cap_grip(grip)
    }
    fn linearization(&self) -> Option<([f64; NX], [f64; NU])> {
        (**self).linearization()
    }
    fn deadline_s(&self) -> Option<f64> {
        (**self).deadline_s()
    }
    fn prepare(&mut self, ocp: &Ocp, model: &[f64]) {
        (**self).prepare(ocp, model)
    }
}
