//! The structure-exploiting backend: a primal-dual interior-point method (Mehrotra
//! predictor-corrector) whose Newton systems are solved by a Riccati recursion over the stages.
//!
//! Every finite bound and general-constraint side is one inequality row `a' z_k <= h` of the stage
//! variables `z_k = (x_k, u_k)`, with slack `s >= 0` and multiplier `lambda >= 0`. With
//! `W = diag(lambda / s)` the Newton system of the perturbed KKT conditions is, after eliminating
//! slacks and multipliers, the KKT system of an equality-constrained LQ problem with stage
//! Hessians `H_k + G_k' W_k G_k`, solved exactly by the backward recursion
//!
//! ```text
//! P_N = Q~_N
//! R^_k = R~_k + B_k' P_{k+1} B_k,   S^_k = S~_k + B_k' P_{k+1} A_k,   K_k = -R^_k^{-1} S^_k
//! P_k = Q~_k + A_k' P_{k+1} A_k + S^_k' K_k
//! ```
//!
//! and a forward sweep, O(N (nx + nu)^3) per iteration on dense stage blocks. The factorisation is
//! shared by the predictor and the corrector (only the right-hand side changes). The recursion
//! needs `R^_k` positive definite (a convex QP whose reduced Hessian is positive definite).
//!
//! Primal infeasibility is detected by a Farkas certificate: when the multipliers grow without
//! bound, their direction `(pi, lambda) / |(pi, lambda)|` is checked to satisfy
//! `E' pi + G' lambda ~ 0` with a positive value of `pi' (E z - e) + lambda' (G z - h)`, which no
//! feasible point allows.
//!
//! All memory is allocated when the solver is built (or when the QP's dimensions change).

use super::ipm::RowIterate;
use super::{Dims, OcpQp, QpSolution, QpSolver, QpStatus};
use crate::util::linalg::dot;
use serde::{Deserialize, Serialize};

/// Settings of the Riccati interior-point method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RiccatiSettings {
    /// Interior-point iteration limit.
    pub max_iter: usize,
    /// Tolerance on the stationarity, equality and inequality residuals, relative to
    /// `1 + |data|_inf` of the corresponding right-hand side.
    pub tol: f64,
    /// Tolerance on the complementarity of every row, `max_i s_i lambda_i`. The largest (not the
    /// mean) matters where a bound is weakly active (zero multiplier at the solution): there the
    /// distance to the bound falls only like the square root of the complementarity.
    pub tol_comp: f64,
    /// Fraction of the step to the boundary that is taken (`< 1`).
    pub tau: f64,
    /// Start from the previous solution's primal point (the slacks and multipliers are reset).
    /// Consecutive QPs of an SQP or of closed-loop RTI are close: it saves about a quarter of
    /// the iterations there (`glassbox bench solve`).
    pub warm_start: bool,
    /// Complementarity `s_i lambda_i` of a warm-started initial point (a cold start uses 1): the
    /// previous solution is near-optimal, so the barrier starts small. On the NMPC's QPs 1e-4
    /// takes the median from 6 to 4 iterations, with a longer tail (p95 12 -> 15).
    pub warm_start_mu: f64,
    /// Before iterating, check that the QP is strictly convex on the dynamics (the recursion
    /// succeeds without barrier terms) and report [`QpStatus::NonConvex`] otherwise, instead of
    /// converging to a saddle point. Costs one factorisation; skipped for QPs marked
    /// [`OcpQp::hessian_psd`].
    pub check_convexity: bool,
    /// A solve that is not warm-started starts from the primal point the caller left in the
    /// [`QpSolution`] (`x`, `u`; `x_0` is taken from the data) instead of zero states, inputs at
    /// mid-bounds and the rolled-out dynamics. The racing controller puts its linearisation
    /// point there, which lies on the linearised track; alone it saves no iterations there, with
    /// [`bound_multipliers_from_gradient`](Self::bound_multipliers_from_gradient) it does
    /// (docs/racing.md, "Real time").
    pub primal_guess: bool,
    /// Complementarity `s_i lambda_i` of a cold initial point.
    pub cold_start_mu: f64,
    /// Cold multipliers of input-bound rows at least the pressure the cost gradient puts on the
    /// bound at the initial point, `lambda >= max(0, -sign (r + R u + S x)_j)`, instead of
    /// `mu / s` alone. An input with a large linear cost (an L1 slack weight of 1000) then starts
    /// near its multiplier at the solution instead of three orders below it, where the first
    /// iterations take steps of 1-10 %.
    pub bound_multipliers_from_gradient: bool,
}

impl Default for RiccatiSettings {
    fn default() -> Self {
        RiccatiSettings {
            max_iter: 50,
            tol: 1e-9,
            tol_comp: 1e-12,
            tau: 0.995,
            warm_start: true,
            warm_start_mu: 1e-4,
            check_convexity: true,
            primal_guess: false,
            cold_start_mu: 1.0,
            bound_multipliers_from_gradient: false,
        }
    }
}

impl RiccatiSettings {
    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), crate::Error> {
        if self.max_iter == 0 {
            return Err(crate::Error::setting("riccati.max_iter", 0, "at least 1"));
        }
        for (name, v) in [
            ("tol", self.tol),
            ("tol_comp", self.tol_comp),
            ("warm_start_mu", self.warm_start_mu),
            ("cold_start_mu", self.cold_start_mu),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::Error::setting(format!("riccati.{name}"), v, "finite and positive"));
            }
        }
        if !(self.tau > 0.0 && self.tau < 1.0) {
            return Err(crate::Error::setting("riccati.tau", self.tau, "in (0, 1)"));
        }
        Ok(())
    }
}

/// Residuals at the end of the last solve.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct RiccatiInfo {
    /// Interior-point iterations of the last solve.
    pub iterations: usize,
    /// `|H z + g + E' pi + G' lambda|_inf`.
    pub res_stat: f64,
    /// `|E z - e|_inf` (dynamics).
    pub res_eq: f64,
    /// `|G z + s - h|_inf`.
    pub res_ineq: f64,
    /// `s' lambda / m`.
    pub mu: f64,
}

/// What an inequality row constrains (`a' z_k` up to its sign).
#[derive(Clone, Copy, Debug)]
enum Kind {
    /// State component `x_k[j]`.
    X(usize),
    /// Input component `u_k[j]`.
    U(usize),
    /// General constraint `C_k[i] x_k + D_k[i] u_k`.
    G(usize),
}

#[derive(Clone, Copy, Debug)]
struct Row {
    kind: Kind,
    /// `+1` for an upper bound, `-1` for a lower bound.
    sign: f64,
    h: f64,
}

/// The Riccati interior-point OCP-QP solver (see the module docs).
#[derive(Default)]
pub struct RiccatiQp {
    /// Tolerances and iteration limit.
    pub settings: RiccatiSettings,
    info: RiccatiInfo,
    ws: Option<Workspace>,
}

impl RiccatiQp {
    /// A solver with checked settings.
    pub fn new(settings: RiccatiSettings) -> Result<Self, crate::Error> {
        settings.validate()?;
        Ok(RiccatiQp { settings, info: RiccatiInfo::default(), ws: None })
    }

    /// A solver for QPs of size `dims`, its workspace allocated now.
    pub fn with_dims(settings: RiccatiSettings, dims: Dims) -> Result<Self, crate::Error> {
        let mut s = Self::new(settings)?;
        s.ws = Some(Workspace::new(dims));
        Ok(s)
    }

    /// Residuals and iterations of the last solve.
    pub fn info(&self) -> RiccatiInfo {
        self.info
    }
}

impl QpSolver for RiccatiQp {
    fn name(&self) -> &'static str {
        "riccati"
    }

    fn accepts_indefinite_hessian(&self) -> bool {
        true
    }

    fn solve(&mut self, qp: &OcpQp, sol: &mut QpSolution) -> QpStatus {
        if self.ws.as_ref().is_none_or(|w| w.dims != qp.dims) {
            self.ws = Some(Workspace::new(qp.dims));
        }
        let ws = self.ws.as_mut().expect("just built");
        let (set, info) = (&self.settings, &mut self.info);
        let status = match (qp.dims.nx, qp.dims.nu) {
            // the NMPC's augmented QP, and small shapes, unrolled by the compiler
            (8, 2) => solve_simd(ws, Fixed::<8, 2>, set, qp, sol, info),
            // the racing QP (crate::control::mpcc)
            (10, 5) => solve_simd(ws, Fixed::<10, 5>, set, qp, sol, info),
            (6, 2) => solve_simd(ws, Fixed::<6, 2>, set, qp, sol, info),
            (nx, nu) => solve_simd(ws, Dynamic { nx, nu }, set, qp, sol, info),
        };
        sol.status = status;
        sol.iterations = self.info.iterations;
        sol.objective = qp.objective(&sol.x, &sol.u);
        status
    }
}

/// Everything the method needs, allocated once per size.
struct Workspace {
    dims: Dims,
    rows: Vec<Row>,
    /// Rows of stage `k` are `rows[row_start[k]..row_start[k + 1]]`, `k = 0..N`.
    row_start: Vec<usize>,
    // iterate
    x: Vec<f64>,
    u: Vec<f64>,
    pi: Vec<f64>,
    /// Slacks, multipliers and their directions, one per inequality row.
    ip: RowIterate,
    // residuals: dynamics, inequalities, and the gradient H z + g + G' lambda (without E' pi)
    re: Vec<f64>,
    gx: Vec<f64>,
    gu: Vec<f64>,
    // factorisation: P_k (k = 0..N), K_k, Cholesky factors of R^_k
    p_mat: Vec<f64>,
    k_mat: Vec<f64>,
    l_mat: Vec<f64>,
    // per-stage scratch
    qt: Vec<f64>,
    st: Vec<f64>,
    rt: Vec<f64>,
    pa: Vec<f64>,
    pb: Vec<f64>,
    // right-hand side and direction
    p_vec: Vec<f64>,
    kff: Vec<f64>,
    v: Vec<f64>,
    gxh: Vec<f64>,
    guh: Vec<f64>,
    dx: Vec<f64>,
    du: Vec<f64>,
    pi_plus: Vec<f64>,
    /// Whether `x`/`u` hold a previous solution (warm start).
    have_previous: bool,
}

impl Workspace {
    fn new(dims: Dims) -> Self {
        let Dims { n, nx, nu, ng } = dims;
        let max_rows = 2 * ((n + 1) * nx + n * nu + n * ng);
        let z = |len: usize| vec![0.0; len];
        Workspace {
            dims,
            rows: Vec::with_capacity(max_rows),
            row_start: vec![0; n + 2],
            x: z((n + 1) * nx),
            u: z(n * nu),
            pi: z(n * nx),
            ip: RowIterate::with_capacity(max_rows),
            re: z(n * nx),
            gx: z((n + 1) * nx),
            gu: z(n * nu),
            p_mat: z((n + 1) * nx * nx),
            k_mat: z(n * nu * nx),
            l_mat: z(n * nu * nu),
            qt: z(nx * nx),
            st: z(nu * nx),
            rt: z(nu * nu),
            pa: z(nx * nx),
            pb: z(nx * nx.max(nu)),
            p_vec: z((n + 1) * nx),
            kff: z(n * nu),
            v: z(nx.max(nu)),
            gxh: z((n + 1) * nx),
            guh: z(n * nu),
            dx: z((n + 1) * nx),
            du: z(n * nu),
            pi_plus: z(n * nx),
            have_previous: false,
        }
    }

    /// Collects the inequality rows of `qp` (within the capacity reserved at construction).
    fn collect_rows(&mut self, qp: &OcpQp) -> bool {
        let Dims { n, nx, nu, ng } = self.dims;
        self.rows.clear();
        let mut consistent = true;
        let mut push = |rows: &mut Vec<Row>, kind: Kind, lb: f64, ub: f64| {
            if lb > ub {
                consistent = false;
            }
            if ub < f64::INFINITY {
                rows.push(Row { kind, sign: 1.0, h: ub });
            }
            if lb > f64::NEG_INFINITY {
                rows.push(Row { kind, sign: -1.0, h: -lb });
            }
        };
        for k in 0..=n {
            self.row_start[k] = self.rows.len();
            if k > 0 {
                for j in 0..nx {
                    push(&mut self.rows, Kind::X(j), qp.x_lb[k * nx + j], qp.x_ub[k * nx + j]);
                }
            }
            if k < n {
                for j in 0..nu {
                    push(&mut self.rows, Kind::U(j), qp.u_lb[k * nu + j], qp.u_ub[k * nu + j]);
                }
                for i in 0..ng {
                    push(&mut self.rows, Kind::G(i), qp.g_lb[k * ng + i], qp.g_ub[k * ng + i]);
                }
            }
        }
        self.row_start[n + 1] = self.rows.len();
        let m = self.rows.len();
        self.ip.reset(m);
        consistent
    }

    /// `a' z_k` of row `r` at stage `k` (with its sign).
    #[inline(always)]
    fn row_dot<D: StageDims>(qp: &OcpQp, d: D, k: usize, r: &Row, xk: &[f64], uk: &[f64]) -> f64 {
        let (nx, nu, ng) = (d.nx(), d.nu(), qp.dims.ng);
        let v = match r.kind {
            Kind::X(j) => xk[j],
            Kind::U(j) => uk[j],
            Kind::G(i) => {
                let c = &qp.cg[(k * ng + i) * nx..(k * ng + i + 1) * nx];
                let d = &qp.dg[(k * ng + i) * nu..(k * ng + i + 1) * nu];
                dot(c, xk) + dot(d, uk)
            }
        };
        r.sign * v
    }

    /// `g_k += coef a` for row `r` at stage `k`.
    #[inline(always)]
    fn row_axpy<D: StageDims>(
        qp: &OcpQp,
        d: D,
        k: usize,
        r: &Row,
        coef: f64,
        gx: &mut [f64],
        gu: &mut [f64],
    ) {
        let (nx, nu, ng) = (d.nx(), d.nu(), qp.dims.ng);
        let c = coef * r.sign;
        match r.kind {
            Kind::X(j) => gx[j] += c,
            Kind::U(j) => gu[j] += c,
            Kind::G(i) => {
                let cr = &qp.cg[(k * ng + i) * nx..(k * ng + i + 1) * nx];
                let dr = &qp.dg[(k * ng + i) * nu..(k * ng + i + 1) * nu];
                for (g, a) in gx.iter_mut().zip(cr) {
                    *g += c * a;
                }
                for (g, a) in gu.iter_mut().zip(dr) {
                    *g += c * a;
                }
            }
        }
    }

    /// Slacks and multipliers at `x`, `u`: the previous solution (warm), the caller's primal guess
    /// already in `x`, `u` (`given`), or a cold primal point made here.
    #[inline(always)]
    fn initial_point<D: StageDims>(&mut self, settings: &RiccatiSettings, qp: &OcpQp, d: D, given: bool) {
        let (n, nx, nu) = (self.dims.n, d.nx(), d.nu());
        let warm = settings.warm_start && self.have_previous;
        if !warm && !given {
            self.x.fill(0.0);
            self.u.fill(0.0);
            // inputs at the middle of their finite bounds
            for i in 0..n * nu {
                let (lb, ub) = (qp.u_lb[i], qp.u_ub[i]);
                self.u[i] = match (lb.is_finite(), ub.is_finite()) {
                    (true, true) => 0.5 * (lb + ub),
                    (true, false) => lb.max(0.0),
                    (false, true) => ub.min(0.0),
                    (false, false) => 0.0,
                };
            }
            // states by rolling the dynamics forward
            qp.roll_out(&self.u, &mut self.x);
        }
        self.x[..nx].copy_from_slice(&qp.x0);
        self.pi.fill(0.0);
        // slacks at the row's distance to its bound, kept away from zero; multipliers
        // balanced to a common complementarity
        let mu0 = if warm { settings.warm_start_mu } else { settings.cold_start_mu };
        let from_gradient = !warm && settings.bound_multipliers_from_gradient;
        for k in 0..=n {
            let xk = &self.x[k * nx..(k + 1) * nx];
            let uk = if k < n { &self.u[k * nu..(k + 1) * nu] } else { &[][..] };
            for r in self.row_start[k]..self.row_start[k + 1] {
                let row = &self.rows[r];
                let gap = row.h - Self::row_dot(qp, d, k, row, xk, uk);
                self.ip.s[r] = gap.max(1e-2 * (1.0 + row.h.abs())).max(1e-2);
                self.ip.lam[r] = mu0 / self.ip.s[r];
                if let (true, Kind::U(j)) = (from_gradient, row.kind) {
                    // (r + R u + S x)_j: what the bound's multiplier balances at stationarity
                    let i = k * nu + j;
                    let g = qp.r[i]
                        + dot(&qp.r_mat[i * nu..(i + 1) * nu], uk)
                        + dot(&qp.s_mat[i * nx..(i + 1) * nx], xk);
                    self.ip.lam[r] = self.ip.lam[r].max(-row.sign * g);
                }
            }
        }
    }

    /// Residuals at the iterate; returns `(stationarity, equality, inequality)` infinity norms.
    #[inline(always)]
    fn residuals<D: StageDims>(&mut self, qp: &OcpQp, d: D) -> (f64, f64, f64) {
        let (n, nx, nu) = (self.dims.n, d.nx(), d.nu());
        let (mut rd, mut rei, mut rii) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..n {
            let xk = &self.x[k * nx..(k + 1) * nx];
            let uk = &self.u[k * nu..(k + 1) * nu];
            for i in 0..nx {
                let a = &qp.a[(k * nx + i) * nx..(k * nx + i + 1) * nx];
                let b = &qp.b[(k * nx + i) * nu..(k * nx + i + 1) * nu];
                let r = qp.c[k * nx + i] + dot(a, xk) + dot(b, uk) - self.x[(k + 1) * nx + i];
                self.re[k * nx + i] = r;
                rei = rei.max(r.abs());
            }
        }
        // gradient of the cost and of lambda' G z
        for k in 0..=n {
            let xk = &self.x[k * nx..(k + 1) * nx];
            let gx = &mut self.gx[k * nx..(k + 1) * nx];
            let qm = &qp.q_mat[k * nx * nx..(k + 1) * nx * nx];
            for i in 0..nx {
                gx[i] = qp.q[k * nx + i] + dot(&qm[i * nx..(i + 1) * nx], xk);
            }
            if k < n {
                let uk = &self.u[k * nu..(k + 1) * nu];
                let sm = &qp.s_mat[k * nu * nx..(k + 1) * nu * nx];
                let rm = &qp.r_mat[k * nu * nu..(k + 1) * nu * nu];
                let gu = &mut self.gu[k * nu..(k + 1) * nu];
                for i in 0..nu {
                    gu[i] = qp.r[k * nu + i]
                        + dot(&rm[i * nu..(i + 1) * nu], uk)
                        + dot(&sm[i * nx..(i + 1) * nx], xk);
                }
                for j in 0..nx {
                    let mut acc = 0.0;
                    for i in 0..nu {
                        acc += sm[i * nx + j] * uk[i];
                    }
                    gx[j] += acc;
                }
            }
            let uk = if k < n { &self.u[k * nu..(k + 1) * nu] } else { &[][..] };
            let gu = if k < n { &mut self.gu[k * nu..(k + 1) * nu] } else { &mut [][..] };
            for r in self.row_start[k]..self.row_start[k + 1] {
                let row = &self.rows[r];
                let res = Self::row_dot(qp, d, k, row, xk, uk) + self.ip.s[r] - row.h;
                self.ip.ri[r] = res;
                rii = rii.max(res.abs());
                Self::row_axpy(qp, d, k, row, self.ip.lam[r], gx, gu);
            }
        }
        // stationarity: add E' pi (x_{k+1} enters stage k's dynamics with -I)
        rd = rd.max(stationarity(qp, d, &self.gx, &self.gu, &self.pi, &mut self.v));
        (rd, rei, rii)
    }

    /// Backward Riccati factorisation of the Newton matrix with `W = lambda / s` (`W = 0` without
    /// `barrier`). Returns `false` when a reduced Hessian `R^_k` is not positive definite.
    #[inline(always)]
    fn factorize<D: StageDims>(&mut self, qp: &OcpQp, d: D, barrier: bool) -> bool {
        let (n, nx, nu, ng) = (self.dims.n, d.nx(), d.nu(), self.dims.ng);
        // P_N = Q_N + G_N' W G_N
        {
            let p = &mut self.p_mat[n * nx * nx..(n + 1) * nx * nx];
            p.copy_from_slice(&qp.q_mat[n * nx * nx..(n + 1) * nx * nx]);
            for r in self.row_start[n]..self.row_start[n + 1] {
                let w = if barrier { self.ip.lam[r] / self.ip.s[r] } else { 0.0 };
                if let Kind::X(j) = self.rows[r].kind {
                    p[j * nx + j] += w;
                }
            }
        }
        for k in (0..n).rev() {
            // stage Hessian with the barrier terms
            self.qt.copy_from_slice(&qp.q_mat[k * nx * nx..(k + 1) * nx * nx]);
            self.st.copy_from_slice(&qp.s_mat[k * nu * nx..(k + 1) * nu * nx]);
            self.rt.copy_from_slice(&qp.r_mat[k * nu * nu..(k + 1) * nu * nu]);
            for r in self.row_start[k]..self.row_start[k + 1] {
                let w = if barrier { self.ip.lam[r] / self.ip.s[r] } else { 0.0 };
                match self.rows[r].kind {
                    Kind::X(j) => self.qt[j * nx + j] += w,
                    Kind::U(j) => self.rt[j * nu + j] += w,
                    Kind::G(i) => {
                        let c = &qp.cg[(k * ng + i) * nx..(k * ng + i + 1) * nx];
                        let d = &qp.dg[(k * ng + i) * nu..(k * ng + i + 1) * nu];
                        for a in 0..nx {
                            if c[a] != 0.0 {
                                for b in 0..nx {
                                    self.qt[a * nx + b] += w * c[a] * c[b];
                                }
                            }
                        }
                        for a in 0..nu {
                            if d[a] != 0.0 {
                                for b in 0..nx {
                                    self.st[a * nx + b] += w * d[a] * c[b];
                                }
                                for b in 0..nu {
                                    self.rt[a * nu + b] += w * d[a] * d[b];
                                }
                            }
                        }
                    }
                }
            }
            let (p_lo, p_hi) = self.p_mat.split_at_mut((k + 1) * nx * nx);
            let blocks = Step {
                a: &qp.a[k * nx * nx..(k + 1) * nx * nx],
                b: &qp.b[k * nx * nu..(k + 1) * nx * nu],
                pn: &p_hi[..nx * nx],
                qt: &self.qt,
                st: &mut self.st,
                rt: &mut self.rt,
                lk: &mut self.l_mat[k * nu * nu..(k + 1) * nu * nu],
                kk: &mut self.k_mat[k * nu * nx..(k + 1) * nu * nx],
                pk: if k > 0 { Some(&mut p_lo[k * nx * nx..]) } else { None },
                pa: &mut self.pa,
                pb: &mut self.pb,
            };
            if !riccati_step(d.nx(), d.nu(), blocks) {
                return false;
            }
        }
        true
    }

    /// Newton direction for the complementarity right-hand side `rc` (in `self.ip.rc`), with the
    /// factorisation of the last [`Self::factorize`].
    #[inline(always)]
    fn direction<D: StageDims>(&mut self, qp: &OcpQp, d: D) {
        let (n, nx, nu) = (self.dims.n, d.nx(), d.nu());
        // modified gradient g + G' lambda + G' ((lambda r_i - r_c) / s)
        self.gxh.copy_from_slice(&self.gx);
        self.guh.copy_from_slice(&self.gu);
        for k in 0..=n {
            let gx = &mut self.gxh[k * nx..(k + 1) * nx];
            let gu = if k < n { &mut self.guh[k * nu..(k + 1) * nu] } else { &mut [][..] };
            for r in self.row_start[k]..self.row_start[k + 1] {
                let coef = (self.ip.lam[r] * self.ip.ri[r] - self.ip.rc[r]) / self.ip.s[r];
                Self::row_axpy(qp, d, k, &self.rows[r], coef, gx, gu);
            }
        }
        // backward: p_N = g_N; v = P_{k+1} b_k + p_{k+1}; s = g_u + B' v; kff = -R^^{-1} s;
        // p_k = g_x + A' v + K' s
        self.p_vec[n * nx..].copy_from_slice(&self.gxh[n * nx..]);
        for k in (0..n).rev() {
            let pn = &self.p_mat[(k + 1) * nx * nx..(k + 2) * nx * nx];
            let bk = &self.re[k * nx..(k + 1) * nx];
            for i in 0..nx {
                self.v[i] = dot(&pn[i * nx..(i + 1) * nx], bk) + self.p_vec[(k + 1) * nx + i];
            }
            let b = &qp.b[k * nx * nu..(k + 1) * nx * nu];
            let mut sv = [0.0; MAX_NU];
            sv[..nu].copy_from_slice(&self.guh[k * nu..(k + 1) * nu]);
            atv_acc(&mut sv[..nu], b, &self.v, nx, nu);
            let kf = &mut self.kff[k * nu..(k + 1) * nu];
            for j in 0..nu {
                kf[j] = -sv[j];
            }
            chol_solve(&self.l_mat[k * nu * nu..(k + 1) * nu * nu], nu, kf);
            if k == 0 {
                break;
            }
            let a = &qp.a[k * nx * nx..(k + 1) * nx * nx];
            let kk = &self.k_mat[k * nu * nx..(k + 1) * nu * nx];
            let pv = &mut self.p_vec[k * nx..(k + 1) * nx];
            pv.copy_from_slice(&self.gxh[k * nx..(k + 1) * nx]);
            atv_acc(pv, a, &self.v, nx, nx);
            atv_acc(pv, kk, &sv[..nu], nu, nx);
        }
        // forward sweep
        self.dx[..nx].fill(0.0);
        for k in 0..n {
            let kk = &self.k_mat[k * nu * nx..(k + 1) * nu * nx];
            let (dxk, dxn) = self.dx.split_at_mut((k + 1) * nx);
            let dxk = &dxk[k * nx..];
            for i in 0..nu {
                self.du[k * nu + i] = self.kff[k * nu + i] + dot(&kk[i * nx..(i + 1) * nx], dxk);
            }
            let duk = &self.du[k * nu..(k + 1) * nu];
            for i in 0..nx {
                let a = &qp.a[(k * nx + i) * nx..(k * nx + i + 1) * nx];
                let b = &qp.b[(k * nx + i) * nu..(k * nx + i + 1) * nu];
                dxn[i] = self.re[k * nx + i] + dot(a, dxk) + dot(b, duk);
            }
            let pn = &self.p_mat[(k + 1) * nx * nx..(k + 2) * nx * nx];
            for i in 0..nx {
                self.pi_plus[k * nx + i] =
                    dot(&pn[i * nx..(i + 1) * nx], &dxn[..nx]) + self.p_vec[(k + 1) * nx + i];
            }
        }
        // slacks and multipliers
        for k in 0..=n {
            let dxk = &self.dx[k * nx..(k + 1) * nx];
            let duk = if k < n { &self.du[k * nu..(k + 1) * nu] } else { &[][..] };
            for r in self.row_start[k]..self.row_start[k + 1] {
                let ds = -self.ip.ri[r] - Self::row_dot(qp, d, k, &self.rows[r], dxk, duk);
                self.ip.ds[r] = ds;
                self.ip.dl[r] = (-self.ip.rc[r] - self.ip.lam[r] * ds) / self.ip.s[r];
            }
        }
    }

    /// Whether the multipliers' direction certifies primal infeasibility (module docs).
    #[inline(always)]
    fn infeasibility_certificate<D: StageDims>(&self, qp: &OcpQp, d: D) -> bool {
        let (n, nx, nu) = (self.dims.n, d.nx(), d.nu());
        let scale = self.ip.lam.iter().chain(&self.pi).fold(0.0f64, |m, v| m.max(v.abs()));
        if scale < 1e6 {
            return false;
        }
        // E' pi + G' lambda, normalised, must vanish ...
        let mut gx = [0.0; MAX_NX * 2];
        let (gx, t) = gx.split_at_mut(MAX_NX);
        let mut gu = [0.0; MAX_NU];
        let mut res = 0.0f64;
        for k in 0..=n {
            gx[..nx].fill(0.0);
            gu[..nu].fill(0.0);
            for r in self.row_start[k]..self.row_start[k + 1] {
                let gus = if k < n { &mut gu[..nu] } else { &mut [][..] };
                Self::row_axpy(qp, d, k, &self.rows[r], self.ip.lam[r], &mut gx[..nx], gus);
            }
            res = res.max(stage_stationarity(qp, d, k, &gx[..nx], &gu[..nu], &self.pi, &mut t[..nx]));
        }
        // ... while pi' (E z - e) + lambda' (G z - h) stays positive
        let mut value = 0.0;
        for (p, r) in self.pi.iter().zip(&self.re) {
            value += p * r;
        }
        for r in 0..self.rows.len() {
            value += self.ip.lam[r] * (self.ip.ri[r] - self.ip.s[r]);
        }
        let zmax = self.x.iter().chain(&self.u).fold(1.0f64, |m, v| m.max(v.abs()));
        res / scale <= 1e-6 && value / scale > 1e-6 * zmax.max(1.0) + res / scale * zmax
    }

    /// Solves with the stage sizes `d` (compile-time constants for the common shapes).
    #[inline(always)]
    fn solve_with<D: StageDims>(
        &mut self,
        d: D,
        settings: &RiccatiSettings,
        qp: &OcpQp,
        sol: &mut QpSolution,
        info: &mut RiccatiInfo,
    ) -> QpStatus {
        *info = RiccatiInfo::default();
        let (finite, bounds_ok) = (qp.data_is_finite(), qp.bounds_are_valid());
        if !finite {
            return QpStatus::NonFinite;
        }
        if !bounds_ok || !self.collect_rows(qp) {
            self.have_previous = false;
            return QpStatus::Infeasible;
        }
        if self.dims.nu > MAX_NU || self.dims.nx > MAX_NX {
            return QpStatus::Failed;
        }
        let (n, nx, nu) = (self.dims.n, d.nx(), d.nu());
        // residual scales
        let inf_norm = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let g_scale = 1.0 + inf_norm(&qp.q).max(inf_norm(&qp.r));
        let e_scale = 1.0 + inf_norm(&qp.c).max(inf_norm(&qp.x0));
        let h_scale = 1.0 + self.rows.iter().fold(0.0f64, |m, r| m.max(r.h.abs()));
        // convex on the dynamics? (the Riccati recursion without barrier terms; a PSD Hessian
        // with a positive definite barrier-augmented R^ needs no check)
        if settings.check_convexity && !qp.hessian_psd && !self.factorize(qp, d, false) {
            self.have_previous = false;
            return QpStatus::NonConvex;
        }
        let given = settings.primal_guess
            && !(settings.warm_start && self.have_previous)
            && sol.x.len() == self.x.len()
            && sol.u.len() == self.u.len()
            && sol.x.iter().chain(&sol.u).all(|v| v.is_finite());
        if given {
            self.x.copy_from_slice(&sol.x);
            self.u.copy_from_slice(&sol.u);
        }
        self.initial_point(settings, qp, d, given);
        let m = self.rows.len();
        let mut status = QpStatus::MaxIterations;
        for it in 0..=settings.max_iter {
            let (rd, re, ri) = self.residuals(qp, d);
            let mu = if m > 0 { dot(&self.ip.s, &self.ip.lam) / m as f64 } else { 0.0 };
            let comp_max = self.ip.comp_max();
            *info = RiccatiInfo { iterations: it, res_stat: rd, res_eq: re, res_ineq: ri, mu };
            if !(rd.is_finite() && re.is_finite() && ri.is_finite() && mu.is_finite()) {
                status = QpStatus::NonFinite;
                break;
            }
            if rd <= settings.tol * g_scale
                && re <= settings.tol * e_scale
                && ri <= settings.tol * h_scale
                && comp_max <= settings.tol_comp
            {
                status = QpStatus::Solved;
                break;
            }
            if self.infeasibility_certificate(qp, d) {
                status = QpStatus::Infeasible;
                break;
            }
            if it == settings.max_iter {
                break;
            }
            if !self.factorize(qp, d, true) {
                status = QpStatus::Failed;
                break;
            }
            // predictor (affine scaling), then the corrector
            self.ip.affine_rhs();
            self.direction(qp, d);
            if m > 0 {
                self.ip.corrector_rhs(mu, settings.tol_comp);
                self.direction(qp, d);
            }
            let alpha = (settings.tau * self.ip.max_step()).min(1.0);
            let alpha = if m == 0 { 1.0 } else { alpha };
            for i in 0..(n + 1) * nx {
                self.x[i] += alpha * self.dx[i];
            }
            for i in 0..n * nu {
                self.u[i] += alpha * self.du[i];
            }
            for i in 0..n * nx {
                self.pi[i] += alpha * (self.pi_plus[i] - self.pi[i]);
            }
            self.ip.step(alpha);
        }
        sol.x.copy_from_slice(&self.x);
        sol.u.copy_from_slice(&self.u);
        sol.pi.copy_from_slice(&self.pi);
        self.have_previous = status == QpStatus::Solved;
        status
    }
}

/// [`Workspace::solve_with`] compiled for AVX2 when the CPU has it ([`crate::util::simd`]).
#[inline(always)]
fn solve_simd<D: StageDims>(
    ws: &mut Workspace,
    d: D,
    settings: &RiccatiSettings,
    qp: &OcpQp,
    sol: &mut QpSolution,
    info: &mut RiccatiInfo,
) -> QpStatus {
    crate::util::simd::with_avx2(|| ws.solve_with(d, settings, qp, sol, info))
}

/// State and input sizes of the stages: compile-time constants ([`Fixed`]) let the compiler
/// unroll and vectorise the small dense kernels; [`Dynamic`] serves every other shape with the
/// same code.
pub(super) trait StageDims: Copy {
    fn nx(self) -> usize;
    fn nu(self) -> usize;
}

/// The blocks of one backward step at stage `k`: `A_k`, `B_k`, `P_{k+1}`, the barrier-augmented
/// `Q~_k` and (overwritten with `S^_k`, `R^_k`) `S~_k`, `R~_k`; outputs the Cholesky factor of
/// `R^_k`, `K_k` and (for `k > 0`) `P_k`; `pa`, `pb` are scratch.
struct Step<'a> {
    a: &'a [f64],
    b: &'a [f64],
    pn: &'a [f64],
    qt: &'a [f64],
    st: &'a mut [f64],
    rt: &'a mut [f64],
    lk: &'a mut [f64],
    kk: &'a mut [f64],
    pk: Option<&'a mut [f64]>,
    pa: &'a mut [f64],
    pb: &'a mut [f64],
}

/// One backward step of the recursion (see the module docs); `false` if `R^_k` is not positive
/// definite.
#[inline(always)]
fn riccati_step(nx: usize, nu: usize, s: Step<'_>) -> bool {
    let Step { a, b, pn, qt, st, rt, lk, kk, pk, pa, pb } = s;
    // P A = (A' P)' and B' P, by rows of A and B: their structural zeros (the linearised
    // dynamics are sparse) are skipped
    p_times_a(pa, pb, a, pn, nx);
    pb[..nu * nx].fill(0.0);
    at_b_acc(&mut pb[..nu * nx], b, pn, nx, nu, nx);
    // R^ = R~ + (B' P) B, S^ = S~ + B' (P A)
    ab_acc(rt, &pb[..nu * nx], b, nu, nx, nu);
    at_b_acc(st, b, pa, nx, nu, nx);
    lk.copy_from_slice(rt);
    if !cholesky(lk, nu) {
        return false;
    }
    // K = -R^^{-1} S^, all columns at once by rows
    for (k, s) in kk.iter_mut().zip(st.iter()) {
        *k = -s;
    }
    chol_solve_rows(lk, nu, kk, nx);
    // P_k = Q~ + A' P A + S^' K, symmetrised
    if let Some(pk) = pk {
        pk.copy_from_slice(qt);
        at_b_acc(pk, a, pa, nx, nx, nx);
        at_b_acc(pk, st, kk, nu, nx, nx);
        symmetrise(pk, nx);
    }
    true
}

/// `P A` into `pa` as `(A' P)'` (`A' P` left in `scratch`): by rows of `A`, whose structural
/// zeros (the linearised dynamics are sparse) are skipped.
#[inline(always)]
pub(super) fn p_times_a(pa: &mut [f64], scratch: &mut [f64], a: &[f64], p: &[f64], nx: usize) {
    scratch[..nx * nx].fill(0.0);
    at_b_acc(&mut scratch[..nx * nx], a, p, nx, nx, nx);
    for i in 0..nx {
        for j in 0..nx {
            pa[i * nx + j] = scratch[j * nx + i];
        }
    }
}

/// Replaces the symmetric `n x n` matrix `p` by `(p + p') / 2` (rounding keeps the recursions'
/// products from being exactly symmetric).
#[inline(always)]
pub(super) fn symmetrise(p: &mut [f64], n: usize) {
    for i in 0..n {
        for j in 0..i {
            let m = 0.5 * (p[i * n + j] + p[j * n + i]);
            p[i * n + j] = m;
            p[j * n + i] = m;
        }
    }
}

#[derive(Clone, Copy)]
pub(super) struct Fixed<const NX: usize, const NU: usize>;

impl<const NX: usize, const NU: usize> StageDims for Fixed<NX, NU> {
    #[inline(always)]
    fn nx(self) -> usize {
        NX
    }
    #[inline(always)]
    fn nu(self) -> usize {
        NU
    }
}

#[derive(Clone, Copy)]
pub(super) struct Dynamic {
    pub(super) nx: usize,
    pub(super) nu: usize,
}

impl StageDims for Dynamic {
    #[inline(always)]
    fn nx(self) -> usize {
        self.nx
    }
    #[inline(always)]
    fn nu(self) -> usize {
        self.nu
    }
}

/// Largest input and state dimensions (stack scratch of the recursion).
pub(super) const MAX_NU: usize = 16;
pub(super) const MAX_NX: usize = 64;

/// `y += A' x` for row-major `A` (l x m), by contiguous rows, skipping zeros of `x`.
#[inline(always)]
pub(super) fn atv_acc(y: &mut [f64], a: &[f64], x: &[f64], l: usize, m: usize) {
    for p in 0..l {
        let xp = x[p];
        if xp != 0.0 {
            for (yi, ai) in y.iter_mut().zip(&a[p * m..(p + 1) * m]) {
                *yi += ai * xp;
            }
        }
    }
}

/// `C += A' B` for row-major `A` (l x m) and `B` (l x n), by contiguous rows.
#[inline(always)]
pub(super) fn at_b_acc(c: &mut [f64], a: &[f64], b: &[f64], l: usize, m: usize, n: usize) {
    for p in 0..l {
        let bp = &b[p * n..(p + 1) * n];
        for i in 0..m {
            let api = a[p * m + i];
            if api != 0.0 {
                for (cj, bj) in c[i * n..(i + 1) * n].iter_mut().zip(bp) {
                    *cj += api * bj;
                }
            }
        }
    }
}

/// `|[g_x; g_u] + E_k' pi|_inf` at stage `k` (the `x_k` part for `k >= 1`, the `u_k` part for
/// `k < N`), with `t` as scratch of length `nx`.
#[inline(always)]
fn stage_stationarity<D: StageDims>(
    qp: &OcpQp,
    d: D,
    k: usize,
    gx: &[f64],
    gu: &[f64],
    pi: &[f64],
    t: &mut [f64],
) -> f64 {
    let (n, nx, nu) = (qp.dims.n, d.nx(), d.nu());
    let mut rd = 0.0f64;
    if k > 0 {
        // x_k enters stage k-1's dynamics with -I and stage k's with A_k
        for j in 0..nx {
            t[j] = gx[j] - pi[(k - 1) * nx + j];
        }
        if k < n {
            atv_acc(t, &qp.a[k * nx * nx..(k + 1) * nx * nx], &pi[k * nx..(k + 1) * nx], nx, nx);
        }
        rd = t.iter().fold(rd, |m, v| m.max(v.abs()));
    }
    if k < n {
        let tu = &mut t[..nu];
        tu.copy_from_slice(gu);
        atv_acc(tu, &qp.b[k * nx * nu..(k + 1) * nx * nu], &pi[k * nx..(k + 1) * nx], nx, nu);
        rd = tu.iter().fold(rd, |m, v| m.max(v.abs()));
    }
    rd
}

/// `|H z + g + G' lambda + E' pi|_inf` over all stages, given the first three terms in `gx`, `gu`.
#[inline(always)]
fn stationarity<D: StageDims>(qp: &OcpQp, d: D, gx: &[f64], gu: &[f64], pi: &[f64], t: &mut [f64]) -> f64 {
    let (n, nx, nu) = (qp.dims.n, d.nx(), d.nu());
    let mut rd = 0.0f64;
    for k in 0..=n {
        let gu_k = if k < n { &gu[k * nu..(k + 1) * nu] } else { &[][..] };
        rd = rd.max(stage_stationarity(qp, d, k, &gx[k * nx..(k + 1) * nx], gu_k, pi, t));
    }
    rd
}

/// `C += A B` for row-major `A` (m x l) and `B` (l x n), skipping zeros of `A`.
#[inline(always)]
pub(super) fn ab_acc(c: &mut [f64], a: &[f64], b: &[f64], m: usize, l: usize, n: usize) {
    for i in 0..m {
        let ci = &mut c[i * n..(i + 1) * n];
        for p in 0..l {
            let aip = a[i * l + p];
            if aip != 0.0 {
                let bp = &b[p * n..(p + 1) * n];
                for j in 0..n {
                    ci[j] += aip * bp[j];
                }
            }
        }
    }
}

/// In-place lower Cholesky factor of a symmetric `n x n` matrix (row-major; the lower triangle is
/// overwritten); `false` if not positive definite (or a pivot is not finite).
#[inline(always)]
pub(crate) fn cholesky(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for p in 0..j {
            d -= a[j * n + p] * a[j * n + p];
        }
        // (also rejects NaN and infinity)
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for p in 0..j {
                v -= a[i * n + p] * a[j * n + p];
            }
            a[i * n + j] = v / d;
        }
    }
    true
}

/// Solves `L L' x = b` in place with the factor of [`cholesky`].
#[inline(always)]
pub(crate) fn chol_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut v = b[i];
        for p in 0..i {
            v -= l[i * n + p] * b[p];
        }
        b[i] = v / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut v = b[i];
        for p in i + 1..n {
            v -= l[p * n + i] * b[p];
        }
        b[i] = v / l[i * n + i];
    }
}

/// Solves `L L' X = B` in place for the `n x m` row-major `B`, with the factor of [`cholesky`]:
/// the substitutions of [`chol_solve`] on every column at once, as row operations (contiguous,
/// vectorisable). Each column sees the operations of [`chol_solve`] in the same order: the same
/// bits.
#[inline(always)]
fn chol_solve_rows(l: &[f64], n: usize, b: &mut [f64], m: usize) {
    for i in 0..n {
        let (done, rest) = b.split_at_mut(i * m);
        let bi = &mut rest[..m];
        for p in 0..i {
            let lip = l[i * n + p];
            for (v, bp) in bi.iter_mut().zip(&done[p * m..(p + 1) * m]) {
                *v -= lip * bp;
            }
        }
        let d = l[i * n + i];
        for v in bi.iter_mut() {
            *v /= d;
        }
    }
    for i in (0..n).rev() {
        let (head, later) = b.split_at_mut((i + 1) * m);
        let bi = &mut head[i * m..];
        for p in i + 1..n {
            let lpi = l[p * n + i];
            let q = p - i - 1;
            for (v, bp) in bi.iter_mut().zip(&later[q * m..(q + 1) * m]) {
                *v -= lpi * bp;
            }
        }
        let d = l[i * n + i];
        for v in bi.iter_mut() {
            *v /= d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row-wise multi-right-hand-side solve gives the bits of the column-by-column one.
    #[test]
    fn row_solves_equal_column_solves_bit_for_bit() {
        let mut rng = crate::util::rng::Rng::new(11);
        for n in 1..=6 {
            for m in [1, 3, 10] {
                // L L' = A' A + I, well conditioned
                let a: Vec<f64> = (0..n * n).map(|_| rng.uniform() - 0.5).collect();
                let mut h = vec![0.0; n * n];
                for i in 0..n {
                    for j in 0..n {
                        h[i * n + j] = (0..n).map(|p| a[p * n + i] * a[p * n + j]).sum::<f64>()
                            + if i == j { 1.0 } else { 0.0 };
                    }
                }
                assert!(cholesky(&mut h, n));
                let b: Vec<f64> = (0..n * m).map(|_| rng.uniform() - 0.5).collect();
                let mut rows = b.clone();
                chol_solve_rows(&h, n, &mut rows, m);
                for j in 0..m {
                    let mut col: Vec<f64> = (0..n).map(|i| b[i * m + j]).collect();
                    chol_solve(&h, n, &mut col);
                    for i in 0..n {
                        assert_eq!(rows[i * m + j].to_bits(), col[i].to_bits(), "n {n} m {m} ({i}, {j})");
                    }
                }
            }
        }
    }

    /// The code compiled for the compile-time sizes (8, 2) and for run-time sizes gives the same
    /// bits.
    #[test]
    fn fixed_and_dynamic_paths_agree_bit_for_bit() {
        let dims = Dims { n: 6, nx: 8, nu: 2, ng: 1 };
        let mut rng = crate::util::rng::Rng::new(11);
        let mut qp = OcpQp::new(dims);
        for (i, v) in qp.a.iter_mut().enumerate() {
            // sparse like the NMPC's: some structural zeros
            *v = if i % 3 == 0 { 0.0 } else { 0.3 * rng.normal() } + if i % 9 == 0 { 1.0 } else { 0.0 };
        }
        for v in qp.b.iter_mut() {
            *v = rng.normal();
        }
        for k in 0..=dims.n {
            for i in 0..8 {
                qp.q_mat[k * 64 + i * 9] = 1.0 + rng.uniform();
                qp.q[k * 8 + i] = rng.normal();
            }
        }
        for k in 0..dims.n {
            for i in 0..2 {
                qp.r_mat[k * 4 + i * 3] = 0.5;
                qp.u_lb[k * 2 + i] = -0.3;
                qp.u_ub[k * 2 + i] = 0.3;
            }
            qp.cg[k * 8 + 7] = -1.0;
            qp.dg[k * 2 + 1] = 1.0;
            qp.g_lb[k] = -0.1;
            qp.g_ub[k] = 0.1;
        }
        let set = RiccatiSettings::default();
        let run = |fixed: bool| {
            let mut ws = Workspace::new(dims);
            let (mut sol, mut info) = (QpSolution::new(dims), RiccatiInfo::default());
            let st = if fixed {
                ws.solve_with(Fixed::<8, 2>, &set, &qp, &mut sol, &mut info)
            } else {
                ws.solve_with(Dynamic { nx: 8, nu: 2 }, &set, &qp, &mut sol, &mut info)
            };
            (st, sol)
        };
        let (sa, a) = run(true);
        let (sb, b) = run(false);
        assert_eq!(sa, QpStatus::Solved);
        assert_eq!(sa, sb);
        let bits =
            |s: &QpSolution| s.x.iter().chain(&s.u).chain(&s.pi).map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.iterations, b.iterations);
    }
}
