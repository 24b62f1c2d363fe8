//! Quadratic programs of optimal-control form (OCP-QP) and the solvers behind one trait.
//!
//! Stage form, `k = 0..N-1`, with the initial state `x_0` given:
//!
//! ```text
//! min  sum_k 1/2 x_k' Q_k x_k + u_k' S_k x_k + 1/2 u_k' R_k u_k + q_k' x_k + r_k' u_k
//!      + 1/2 x_N' Q_N x_N + q_N' x_N
//! s.t. x_{k+1} = A_k x_k + B_k u_k + b_k
//!      u_lb_k <= u_k <= u_ub_k,   x_lb_k <= x_k <= x_ub_k (k >= 1)
//!      g_lb_k <= C_k x_k + D_k u_k <= g_ub_k
//! ```
//!
//! (terms with `x_0` are constants or shift `r_0` and the stage-0 constraints). Matrices are dense
//! row-major blocks in flat vectors, filled in place by the SQP every iteration. Infinite bounds
//! (`+-inf`) are absent constraints.

pub mod clarabel;
pub mod condensed;
mod ipm;
pub mod riccati;

use serde::Serialize;

/// Dimensions of an OCP-QP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// Horizon (number of stages with inputs).
    pub n: usize,
    /// State dimension per stage.
    pub nx: usize,
    /// Input dimension per stage.
    pub nu: usize,
    /// General constraints per stage.
    pub ng: usize,
}

/// An OCP-QP in stage form (see the module docs).
#[derive(Clone, Debug)]
pub struct OcpQp {
    /// Dimensions.
    pub dims: Dims,
    /// The initial state (fixed).
    pub x0: Vec<f64>,
    /// `A_k` (nx x nx), `k = 0..N-1`.
    pub a: Vec<f64>,
    /// `B_k` (nx x nu).
    pub b: Vec<f64>,
    /// `b_k` (nx).
    pub c: Vec<f64>,
    /// `Q_k` (nx x nx), `k = 0..N` (`Q_0` is unused: `x_0` is fixed).
    pub q_mat: Vec<f64>,
    /// `S_k` (nu x nx), `k = 0..N-1`.
    pub s_mat: Vec<f64>,
    /// `R_k` (nu x nu).
    pub r_mat: Vec<f64>,
    /// `q_k` (nx), `k = 0..N`.
    pub q: Vec<f64>,
    /// `r_k` (nu).
    pub r: Vec<f64>,
    /// Input lower bounds, stage-major.
    pub u_lb: Vec<f64>,
    /// Input upper bounds, stage-major.
    pub u_ub: Vec<f64>,
    /// State bounds, `k = 0..N` (stage 0 unused).
    pub x_lb: Vec<f64>,
    /// State upper bounds, stage-major.
    pub x_ub: Vec<f64>,
    /// `C_k` (ng x nx), `D_k` (ng x nu), bounds (ng), `k = 0..N-1`.
    pub cg: Vec<f64>,
    /// Coefficients of the general constraints on the inputs, stage-major.
    pub dg: Vec<f64>,
    /// General constraints' lower bounds.
    pub g_lb: Vec<f64>,
    /// General constraints' upper bounds.
    pub g_ub: Vec<f64>,
    /// The caller guarantees every stage Hessian `[Q_k S_k'; S_k R_k]` is positive semidefinite
    /// (a Gauss-Newton Hessian): a backend may then skip its convexity check. `false` (check)
    /// unless set.
    pub hessian_psd: bool,
}

impl OcpQp {
    /// A QP of the given size with zero data and no bounds.
    pub fn new(dims: Dims) -> Self {
        let Dims { n, nx, nu, ng } = dims;
        let inf = f64::INFINITY;
        OcpQp {
            dims,
            x0: vec![0.0; nx],
            a: vec![0.0; n * nx * nx],
            b: vec![0.0; n * nx * nu],
            c: vec![0.0; n * nx],
            q_mat: vec![0.0; (n + 1) * nx * nx],
            s_mat: vec![0.0; n * nu * nx],
            r_mat: vec![0.0; n * nu * nu],
            q: vec![0.0; (n + 1) * nx],
            r: vec![0.0; n * nu],
            u_lb: vec![-inf; n * nu],
            u_ub: vec![inf; n * nu],
            x_lb: vec![-inf; (n + 1) * nx],
            x_ub: vec![inf; (n + 1) * nx],
            cg: vec![0.0; n * ng * nx],
            dg: vec![0.0; n * ng * nu],
            g_lb: vec![-inf; n * ng],
            g_ub: vec![inf; n * ng],
            hessian_psd: false,
        }
    }

    /// Whether every matrix and vector of the data (not the bounds) is finite.
    pub fn data_is_finite(&self) -> bool {
        [
            &self.x0,
            &self.a,
            &self.b,
            &self.c,
            &self.q_mat,
            &self.s_mat,
            &self.r_mat,
            &self.q,
            &self.r,
            &self.cg,
            &self.dg,
        ]
        .iter()
        .all(|v| v.iter().all(|x| x.is_finite()))
    }

    /// Whether the bounds are usable: no NaN, no lower bound at `+inf`, no upper bound at `-inf`.
    pub fn bounds_are_valid(&self) -> bool {
        let lower = [&self.u_lb, &self.x_lb, &self.g_lb];
        let upper = [&self.u_ub, &self.x_ub, &self.g_ub];
        lower.iter().all(|v| v.iter().all(|x| !x.is_nan() && *x != f64::INFINITY))
            && upper.iter().all(|v| v.iter().all(|x| !x.is_nan() && *x != f64::NEG_INFINITY))
    }

    /// The states `x_0..x_N` into `x` that the dynamics give from `x_0` under the inputs `u`.
    #[inline(always)]
    pub(crate) fn roll_out(&self, u: &[f64], x: &mut [f64]) {
        let Dims { n, nx, nu, .. } = self.dims;
        x[..nx].copy_from_slice(&self.x0);
        for k in 0..n {
            let (done, next) = x.split_at_mut((k + 1) * nx);
            let xk = &done[k * nx..];
            for i in 0..nx {
                let a = &self.a[(k * nx + i) * nx..(k * nx + i + 1) * nx];
                let b = &self.b[(k * nx + i) * nu..(k * nx + i + 1) * nu];
                next[i] = self.c[k * nx + i]
                    + crate::util::linalg::dot(a, xk)
                    + crate::util::linalg::dot(b, &u[k * nu..(k + 1) * nu]);
            }
        }
    }

    /// Objective value of a candidate `(x_1..x_N, u_0..u_{N-1})` (`x` holds `x_0..x_N`).
    pub fn objective(&self, x: &[f64], u: &[f64]) -> f64 {
        let Dims { n, nx, nu, .. } = self.dims;
        let quad = |m: &[f64], v: &[f64], w: &[f64]| -> f64 {
            let (rows, cols) = (v.len(), w.len());
            let mut s = 0.0;
            for i in 0..rows {
                for j in 0..cols {
                    s += v[i] * m[i * cols + j] * w[j];
                }
            }
            s
        };
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let mut f = 0.0;
        for k in 0..=n {
            let xk = &x[k * nx..(k + 1) * nx];
            if k > 0 {
                f += 0.5 * quad(&self.q_mat[k * nx * nx..(k + 1) * nx * nx], xk, xk)
                    + dot(&self.q[k * nx..(k + 1) * nx], xk);
            }
            if k < n {
                let uk = &u[k * nu..(k + 1) * nu];
                f += quad(&self.s_mat[k * nu * nx..(k + 1) * nu * nx], uk, xk)
                    + 0.5 * quad(&self.r_mat[k * nu * nu..(k + 1) * nu * nu], uk, uk)
                    + dot(&self.r[k * nu..(k + 1) * nu], uk);
            }
        }
        f
    }
}

/// Outcome of a QP solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QpStatus {
    /// Optimal to the tolerance.
    Solved,
    /// The iteration limit was reached.
    MaxIterations,
    /// The QP has no feasible point.
    Infeasible,
    /// A NaN or infinity appeared.
    NonFinite,
    /// The Hessian is not positive definite on the dynamics (the QP has no unique minimiser).
    NonConvex,
    /// Any other failure of the backend.
    Failed,
}

/// Solution of an OCP-QP. Multipliers follow `L = f + pi' (A x + B u + b - x_next) + ...`.
#[derive(Clone, Debug)]
pub struct QpSolution {
    /// `x_0..x_N` (`x_0` copied from the data).
    pub x: Vec<f64>,
    /// `u_0..u_{N-1}`.
    pub u: Vec<f64>,
    /// Dynamics multipliers, `N x nx`.
    pub pi: Vec<f64>,
    /// The QP objective at the solution.
    pub objective: f64,
    /// Interior-point iterations.
    pub iterations: usize,
    /// How the solve ended.
    pub status: QpStatus,
}

impl QpSolution {
    /// A zero solution of the dimensions `d`.
    pub fn new(d: Dims) -> Self {
        QpSolution {
            x: vec![0.0; (d.n + 1) * d.nx],
            u: vec![0.0; d.n * d.nu],
            pi: vec![0.0; d.n * d.nx],
            objective: f64::NAN,
            iterations: 0,
            status: QpStatus::Failed,
        }
    }
}

/// A solver of OCP-QPs: set up once for a size and pattern, then solve many QPs of that form.
pub trait QpSolver {
    /// Solves `qp` into `sol` (allocation-free where the backend allows).
    fn solve(&mut self, qp: &OcpQp, sol: &mut QpSolution) -> QpStatus;
    /// A short name for reports (`clarabel`, `riccati`).
    fn name(&self) -> &'static str;
    /// Whether the backend solves QPs whose Hessian is indefinite as long as the problem is
    /// convex on the dynamics (reduced Hessian positive definite), as a Riccati recursion does;
    /// general conic solvers need a positive semidefinite Hessian.
    fn accepts_indefinite_hessian(&self) -> bool {
        false
    }
}
