//! The condensing backends: the states are eliminated once per QP, and the dense QP in the inputs
//! alone is solved by one of two methods ([`CondensedMethod`]):
//!
//! * the same primal-dual interior-point method as [`super::riccati`] (Mehrotra
//!   predictor-corrector, the same settings [`RiccatiSettings`], the same stopping test;
//!   `--qp condensed`);
//! * Goldfarb and Idnani's dual active-set method (`--qp active-set`), below.
//!
//! With `x_k = xbar_k + Gamma_k u` (`xbar` the free response from `x_0`, `Gamma_{k+1} = [A_k
//! Gamma_k, B_k]`) the OCP-QP becomes `min 1/2 u' H u + g' u` subject to the input bounds and
//! the state bounds and general constraints as dense rows of `u`. `H` is built with the
//! backward recursion of the stage Hessians' propagation
//!
//! ```text
//! P_N = Q_N,   P_k = Q_k + A_k' P_{k+1} A_k
//! H_ij = B_i' P_{i+1} Gamma_{i+1,j} + S_i Gamma_{i,j} + R_i [i = j]   (i >= j)
//! lambda_N = Q_N xbar_N + q_N,   lambda_k = Q_k xbar_k + q_k + A_k' lambda_{k+1}
//! g_j = r_j + S_j xbar_j + B_j' lambda_{j+1}
//! ```
//!
//! `O(N^2 nx^2 nu + N nx^3)` once per QP; each interior-point iteration is then one dense
//! Cholesky factorisation of `H + G' W G` (`O((N nu)^3 / 3)`) where the Riccati recursion costs
//! `O(N (nx + nu)^3)`. For the tracking NMPC (`N = 15`, `nu = 2`, the augmented `nx = 8`) the
//! condensed system has 30 unknowns and most rows are input bounds or the steering-rate rows
//! (two non-zeros each): measured with `glassbox bench qp` and `bench solve --qp condensed`
//! (docs/nmpc.md, "The QP backends"). A long horizon or many inputs (the racer's `N = 40`,
//! `nu = 5`: 200 unknowns) belong to the Riccati recursion.
//!
//! The states follow from the inputs by the dynamics (exactly, up to rounding) and the dynamics
//! multipliers by the adjoint recursion of the stationarity in `x_k`,
//! `pi_{k-1} = Q_k x_k + S_k' u_k + q_k + G_xk' lambda_k + A_k' pi_k`. The Hessian is accepted
//! when `H` (the reduced Hessian) is positive definite, as with the Riccati recursion.
//!
//! The dual active-set method (Goldfarb and Idnani, Math. Programming 27, 1983; the algorithm of
//! quadprog) starts from the unconstrained minimiser `-H^{-1} g` with `J = U^{-1}` (`U' U = H`,
//! the factor that is also the convexity check) and repeatedly adds the most violated row `p`:
//! with `d = J' n_p` the primal direction is `z = J_2 d_2` (the columns of `J` beyond the `q`
//! active rows) and the dual direction `r = R^{-1} d_1`; the step is the smaller of the full step
//! that satisfies row `p` and the partial step at which an active multiplier reaches zero (that
//! row is dropped first). `J' N = [R; 0]` is kept for the active normals `N` by Givens rotations
//! of `J`'s columns on adding (zeroing `d` below `q`) and on dropping (restoring `R`'s triangle),
//! `O((N nu)^2)` each. Every iterate is dual feasible and the dual objective rises, so it ends at
//! the exact solution in finitely many steps; the tracking NMPC's plan touches no bound in most
//! samples, where the QP costs the condensing and one factorisation. The stationarity residual
//! is checked at the end: above the interior point's tolerance, at the step limit, or for a QP
//! it finds infeasible, the interior point solves the QP instead ([`CondensedQp::fallbacks`]).
//! Why our own: Clarabel (the conic solver we use elsewhere) takes 1.2 ms on these QPs (`bench
//! qp`), and the pure-Rust `quadprog` crate (0.0.x, the same method) allocates its result and
//! workspace in every call, takes the constraints as a dense matrix (here 90 rows of one or two
//! non-zeros) and factorises `H` itself, where this one reuses the convexity check's factor; it
//! was not measured here.
//!
//! All memory is allocated when the solver is built (or when the QP's dimensions change).

use super::ipm::RowIterate;
use super::riccati::{
    at_b_acc, atv_acc, p_times_a, symmetrise, Dynamic, Fixed, RiccatiInfo, RiccatiSettings, StageDims,
};
use super::{Dims, OcpQp, QpSolution, QpSolver, QpStatus};
use crate::util::linalg::dot;

/// What an inequality row of the condensed QP constrains.
#[derive(Clone, Copy, Debug)]
enum Kind {
    /// Input `u[i]` (the stage-major index): a bound on one variable.
    Input(usize),
    /// State component `x_k[j]`: dense row `slot`.
    State { j: usize, slot: usize },
    /// General constraint `i` of stage `k`: dense row `slot`.
    General { i: usize, slot: usize },
}

#[derive(Clone, Copy, Debug)]
struct Row {
    kind: Kind,
    /// The stage the row belongs to.
    stage: usize,
    /// `+1` for an upper bound, `-1` for a lower bound.
    sign: f64,
    /// Right-hand side in `u`: `sign a' u <= h`.
    h: f64,
}

/// How the condensed QP is solved.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CondensedMethod {
    /// The Riccati backend's interior point (module docs).
    #[default]
    InteriorPoint,
    /// Goldfarb and Idnani's dual active-set method (module docs), with the interior point as
    /// its fallback.
    DualActiveSet,
}

/// The condensing OCP-QP solver (see the module docs).
#[derive(Default)]
pub struct CondensedQp {
    /// Tolerances, iteration limit and starting point of the interior point (those of the
    /// Riccati backend); the dual active-set method takes its tolerances.
    pub settings: RiccatiSettings,
    /// The method.
    pub method: CondensedMethod,
    info: RiccatiInfo,
    fallbacks: usize,
    ws: Option<Workspace>,
}

impl CondensedQp {
    /// A solver with checked settings.
    pub fn new(settings: RiccatiSettings) -> Result<Self, crate::Error> {
        settings.validate()?;
        Ok(CondensedQp { settings, ..Default::default() })
    }

    /// The dual active-set method with the default settings.
    pub fn active_set() -> Self {
        CondensedQp { method: CondensedMethod::DualActiveSet, ..Default::default() }
    }

    /// Solves of the dual active-set method that ended on the interior point (rounding left its
    /// residual above the tolerance, or its step limit was reached), since the solver was built.
    pub fn fallbacks(&self) -> usize {
        self.fallbacks
    }

    /// A solver for QPs of size `dims`, its workspace allocated now.
    pub fn with_dims(settings: RiccatiSettings, dims: Dims) -> Result<Self, crate::Error> {
        let mut s = Self::new(settings)?;
        s.ws = Some(Workspace::new(dims));
        Ok(s)
    }

    /// Residuals and iterations of the last solve (`res_eq` is 0: the states are rolled out
    /// from the inputs; the dual active-set method's `iterations` are its additions and drops,
    /// `mu` is 0).
    pub fn info(&self) -> RiccatiInfo {
        self.info
    }
}

impl QpSolver for CondensedQp {
    fn name(&self) -> &'static str {
        match self.method {
            CondensedMethod::InteriorPoint => "condensed",
            CondensedMethod::DualActiveSet => "active-set",
        }
    }

    fn accepts_indefinite_hessian(&self) -> bool {
        true
    }

    fn solve(&mut self, qp: &OcpQp, sol: &mut QpSolution) -> QpStatus {
        if self.ws.as_ref().is_none_or(|w| w.dims != qp.dims) {
            self.ws = Some(Workspace::new(qp.dims));
        }
        let ws = self.ws.as_mut().expect("just built");
        let (set, info, m) = (&self.settings, &mut self.info, self.method);
        let (status, fell_back) = crate::util::simd::with_avx2(|| match (qp.dims.nx, qp.dims.nu) {
            // the NMPC's augmented QP, unrolled by the compiler
            (8, 2) => ws.solve(Fixed::<8, 2>, set, m, qp, sol, info),
            (6, 2) => ws.solve(Fixed::<6, 2>, set, m, qp, sol, info),
            (nx, nu) => ws.solve(Dynamic { nx, nu }, set, m, qp, sol, info),
        });
        self.fallbacks += usize::from(fell_back);
        sol.status = status;
        sol.iterations = self.info.iterations;
        sol.objective = qp.objective(&sol.x, &sol.u);
        status
    }
}

/// Everything the method needs, allocated once per size.
struct Workspace {
    dims: Dims,
    /// `N nu`, the unknowns.
    nv: usize,
    // condensing
    xbar: Vec<f64>,
    /// `Gamma_k`, `k = 0..N`, each `nx x nv` row-major (columns `>= k nu` are zero).
    gam: Vec<f64>,
    /// `P_k`, `k = 0..N` (`P_0` unused).
    p_mat: Vec<f64>,
    /// `B_k' P_{k+1}` (nu x nx) and `A_k' P_{k+1}`, scratch.
    m_mat: Vec<f64>,
    /// `P_{k+1} A_k`, scratch.
    pa: Vec<f64>,
    adj: Vec<f64>,
    h: Vec<f64>,
    g: Vec<f64>,
    /// Dense rows (`nv` each) and their non-zero column ranges.
    dense: Vec<f64>,
    range: Vec<(usize, usize)>,
    rows: Vec<Row>,
    // iterate
    u: Vec<f64>,
    /// Slacks, multipliers and their directions, one per inequality row.
    ip: RowIterate,
    // residuals, right-hand sides, direction
    grad: Vec<f64>,
    gh: Vec<f64>,
    du: Vec<f64>,
    kkt: Vec<f64>,
    // the dual active-set method: J = U^{-1} rotated with the active normals, R (upper
    // triangular, J' N = [R; 0]), the active rows and their multipliers
    jmat: Vec<f64>,
    rmat: Vec<f64>,
    active: Vec<usize>,
    is_active: Vec<bool>,
    mult: Vec<f64>,
    dvec: Vec<f64>,
    zvec: Vec<f64>,
    rvec: Vec<f64>,
    /// Whether `u` holds a previous solution (warm start).
    have_previous: bool,
}

impl Workspace {
    fn new(dims: Dims) -> Self {
        let Dims { n, nx, nu, ng } = dims;
        let nv = n * nu;
        let slots = n * nx + n * ng;
        let max_rows = 2 * (n * nu + slots);
        let z = |len: usize| vec![0.0; len];
        Workspace {
            dims,
            nv,
            xbar: z((n + 1) * nx),
            gam: z((n + 1) * nx * nv),
            p_mat: z((n + 1) * nx * nx),
            m_mat: z(nx.max(nu) * nx),
            pa: z(nx * nx),
            adj: z((n + 1) * nx),
            h: z(nv * nv),
            g: z(nv),
            dense: z(slots * nv),
            range: vec![(0, 0); slots],
            rows: Vec::with_capacity(max_rows),
            u: z(nv),
            ip: RowIterate::with_capacity(max_rows),
            grad: z(nv),
            gh: z(nv),
            du: z(nv),
            kkt: z(nv * nv),
            jmat: z(nv * nv),
            rmat: z(nv * nv),
            active: Vec::with_capacity(nv),
            is_active: Vec::with_capacity(max_rows),
            mult: z(nv),
            dvec: z(nv),
            zvec: z(nv),
            rvec: z(nv),
            have_previous: false,
        }
    }

    /// The free response, `Gamma_k`, `H` and `g` of `qp` (module docs).
    #[inline(always)]
    fn condense<D: StageDims>(&mut self, qp: &OcpQp, d: D) {
        let (n, nx, nu) = (self.dims.n, d.nx(), d.nu());
        let nv = self.nv;
        // free response
        self.xbar[..nx].copy_from_slice(&qp.x0);
        for k in 0..n {
            let (done, next) = self.xbar.split_at_mut((k + 1) * nx);
            let xk = &done[k * nx..];
            for i in 0..nx {
                next[i] = qp.c[k * nx + i] + dot(&qp.a[(k * nx + i) * nx..(k * nx + i + 1) * nx], xk);
            }
        }
        // Gamma_{k+1} = [A_k Gamma_k, B_k]: rows of A_k combine rows of Gamma_k (its zeros skipped)
        self.gam[..nx * nv].fill(0.0);
        for k in 0..n {
            let (done, next) = self.gam.split_at_mut((k + 1) * nx * nv);
            let gk = &done[k * nx * nv..];
            let gn = &mut next[..nx * nv];
            gn.fill(0.0);
            let w = k * nu;
            for i in 0..nx {
                let row = &mut gn[i * nv..(i + 1) * nv];
                for p in 0..nx {
                    let a = qp.a[(k * nx + i) * nx + p];
                    if a != 0.0 {
                        for (r, v) in row[..w].iter_mut().zip(&gk[p * nv..p * nv + w]) {
                            *r += a * v;
                        }
                    }
                }
                row[w..w + nu].copy_from_slice(&qp.b[(k * nx + i) * nu..(k * nx + i + 1) * nu]);
            }
        }
        // P_k = Q_k + A_k' P_{k+1} A_k, symmetrised (P_0 is not needed)
        self.p_mat[n * nx * nx..].copy_from_slice(&qp.q_mat[n * nx * nx..]);
        for k in (1..n).rev() {
            let (lo, hi) = self.p_mat.split_at_mut((k + 1) * nx * nx);
            let pn = &hi[..nx * nx];
            let a = &qp.a[k * nx * nx..(k + 1) * nx * nx];
            p_times_a(&mut self.pa, &mut self.m_mat, a, pn, nx);
            let pk = &mut lo[k * nx * nx..];
            pk.copy_from_slice(&qp.q_mat[k * nx * nx..(k + 1) * nx * nx]);
            at_b_acc(pk, a, &self.pa, nx, nx, nx);
            symmetrise(pk, nx);
        }
        // H by block rows i (lower part, columns 0..(i+1) nu), then mirrored
        for i in 0..n {
            let b = &qp.b[i * nx * nu..(i + 1) * nx * nu];
            self.m_mat[..nu * nx].fill(0.0);
            at_b_acc(
                &mut self.m_mat[..nu * nx],
                b,
                &self.p_mat[(i + 1) * nx * nx..(i + 2) * nx * nx],
                nx,
                nu,
                nx,
            );
            let w = (i + 1) * nu;
            let g1 = &self.gam[(i + 1) * nx * nv..(i + 2) * nx * nv];
            let g0 = &self.gam[i * nx * nv..(i + 1) * nx * nv];
            let sm = &qp.s_mat[i * nu * nx..(i + 1) * nu * nx];
            for r in 0..nu {
                let hr = &mut self.h[(i * nu + r) * nv..(i * nu + r + 1) * nv];
                hr[..w].fill(0.0);
                for p in 0..nx {
                    let m = self.m_mat[r * nx + p];
                    if m != 0.0 {
                        for (h, v) in hr[..w].iter_mut().zip(&g1[p * nv..p * nv + w]) {
                            *h += m * v;
                        }
                    }
                    let s = sm[r * nx + p];
                    if s != 0.0 {
                        for (h, v) in hr[..i * nu].iter_mut().zip(&g0[p * nv..p * nv + i * nu]) {
                            *h += s * v;
                        }
                    }
                }
                for c in 0..nu {
                    hr[i * nu + c] += qp.r_mat[(i * nu + r) * nu + c];
                }
            }
        }
        for i in 0..nv {
            for j in 0..i {
                self.h[j * nv + i] = self.h[i * nv + j];
            }
        }
        // gradient by the adjoint of the free response
        for i in 0..nx {
            let qm = &qp.q_mat[(n * nx + i) * nx..(n * nx + i + 1) * nx];
            self.adj[n * nx + i] = qp.q[n * nx + i] + dot(qm, &self.xbar[n * nx..]);
        }
        for k in (0..n).rev() {
            let xk = &self.xbar[k * nx..(k + 1) * nx];
            let (lo, hi) = self.adj.split_at_mut((k + 1) * nx);
            let next = &hi[..nx];
            for j in 0..nu {
                let col = k * nu + j;
                self.g[col] = qp.r[col] + dot(&qp.s_mat[col * nx..(col + 1) * nx], xk);
            }
            atv_acc(&mut self.g[k * nu..(k + 1) * nu], &qp.b[k * nx * nu..(k + 1) * nx * nu], next, nx, nu);
            if k > 0 {
                let ak = &mut lo[k * nx..];
                for i in 0..nx {
                    let qm = &qp.q_mat[(k * nx + i) * nx..(k * nx + i + 1) * nx];
                    ak[i] = qp.q[k * nx + i] + dot(qm, xk);
                }
                atv_acc(ak, &qp.a[k * nx * nx..(k + 1) * nx * nx], next, nx, nx);
            }
        }
    }

    /// The inequality rows in `u` (after [`Self::condense`]); `false` if some bounds cross.
    #[inline(always)]
    fn collect_rows<D: StageDims>(&mut self, qp: &OcpQp, d: D) -> bool {
        let (n, nx, nu, ng) = (self.dims.n, d.nx(), d.nu(), self.dims.ng);
        let nv = self.nv;
        self.rows.clear();
        let mut consistent = true;
        let mut push = |rows: &mut Vec<Row>, kind: Kind, stage: usize, lb: f64, ub: f64, off: f64| {
            consistent &= lb <= ub;
            if ub < f64::INFINITY {
                rows.push(Row { kind, stage, sign: 1.0, h: ub - off });
            }
            if lb > f64::NEG_INFINITY {
                rows.push(Row { kind, stage, sign: -1.0, h: off - lb });
            }
        };
        let mut slot = 0;
        for k in 0..=n {
            if k > 0 {
                for j in 0..nx {
                    let (lb, ub) = (qp.x_lb[k * nx + j], qp.x_ub[k * nx + j]);
                    if lb == f64::NEG_INFINITY && ub == f64::INFINITY {
                        continue;
                    }
                    let row = &mut self.dense[slot * nv..(slot + 1) * nv];
                    row.copy_from_slice(&self.gam[(k * nx + j) * nv..(k * nx + j + 1) * nv]);
                    self.range[slot] = nonzero_range(row);
                    // the row's constant part, a_x' xbar_k
                    let off = self.xbar[k * nx + j];
                    push(&mut self.rows, Kind::State { j, slot }, k, lb, ub, off);
                    slot += 1;
                }
            }
            if k < n {
                for j in 0..nu {
                    let i = k * nu + j;
                    push(&mut self.rows, Kind::Input(i), k, qp.u_lb[i], qp.u_ub[i], 0.0);
                }
                for i in 0..ng {
                    let (lb, ub) = (qp.g_lb[k * ng + i], qp.g_ub[k * ng + i]);
                    if lb == f64::NEG_INFINITY && ub == f64::INFINITY {
                        continue;
                    }
                    let c = &qp.cg[(k * ng + i) * nx..(k * ng + i + 1) * nx];
                    let row = &mut self.dense[slot * nv..(slot + 1) * nv];
                    row.fill(0.0);
                    for (p, cp) in c.iter().enumerate() {
                        if *cp != 0.0 {
                            let gp = &self.gam[(k * nx + p) * nv..(k * nx + p) * nv + k * nu];
                            for (r, v) in row[..k * nu].iter_mut().zip(gp) {
                                *r += cp * v;
                            }
                        }
                    }
                    for (r, d) in row[k * nu..(k + 1) * nu].iter_mut().zip(&qp.dg[(k * ng + i) * nu..]) {
                        *r += d;
                    }
                    self.range[slot] = nonzero_range(row);
                    let off = dot(c, &self.xbar[k * nx..(k + 1) * nx]);
                    push(&mut self.rows, Kind::General { i, slot }, k, lb, ub, off);
                    slot += 1;
                }
            }
        }
        let m = self.rows.len();
        self.ip.reset(m);
        consistent
    }

    /// `a' v` of row `r` (without its sign).
    #[inline(always)]
    fn row_dot(&self, r: &Row, v: &[f64]) -> f64 {
        match r.kind {
            Kind::Input(i) => v[i],
            Kind::State { slot, .. } | Kind::General { slot, .. } => {
                let (lo, hi) = self.range[slot];
                dot(&self.dense[slot * self.nv + lo..slot * self.nv + hi], &v[lo..hi])
            }
        }
    }

    /// `y += coef a` for row `r` (without its sign).
    #[inline(always)]
    fn row_axpy(dense: &[f64], range: &[(usize, usize)], nv: usize, r: &Row, coef: f64, y: &mut [f64]) {
        match r.kind {
            Kind::Input(i) => y[i] += coef,
            Kind::State { slot, .. } | Kind::General { slot, .. } => {
                let (lo, hi) = range[slot];
                for (yi, a) in y[lo..hi].iter_mut().zip(&dense[slot * nv + lo..slot * nv + hi]) {
                    *yi += coef * a;
                }
            }
        }
    }

    /// Slacks and multipliers at `u`: the previous solution (warm), the caller's guess already in
    /// `u` (`given`), or inputs at the middle of their bounds.
    #[inline(always)]
    fn initial_point(&mut self, settings: &RiccatiSettings, qp: &OcpQp, given: bool) {
        let warm = settings.warm_start && self.have_previous;
        if !warm && !given {
            for (i, u) in self.u.iter_mut().enumerate() {
                let (lb, ub) = (qp.u_lb[i], qp.u_ub[i]);
                *u = match (lb.is_finite(), ub.is_finite()) {
                    (true, true) => 0.5 * (lb + ub),
                    (true, false) => lb.max(0.0),
                    (false, true) => ub.min(0.0),
                    (false, false) => 0.0,
                };
            }
        }
        let mu0 = if warm { settings.warm_start_mu } else { settings.cold_start_mu };
        let from_gradient = !warm && settings.bound_multipliers_from_gradient;
        if from_gradient {
            // the condensed gradient H u + g: what an input bound's multiplier balances
            symv(&self.h, self.nv, &self.u, &mut self.grad);
            for (gr, g) in self.grad.iter_mut().zip(&self.g) {
                *gr += g;
            }
        }
        for r in 0..self.rows.len() {
            let row = self.rows[r];
            let gap = row.h - row.sign * self.row_dot(&row, &self.u);
            self.ip.s[r] = gap.max(1e-2 * (1.0 + row.h.abs())).max(1e-2);
            self.ip.lam[r] = mu0 / self.ip.s[r];
            if let (true, Kind::Input(i)) = (from_gradient, row.kind) {
                self.ip.lam[r] = self.ip.lam[r].max(-row.sign * self.grad[i]);
            }
        }
    }

    /// Residuals: `grad = H u + g + G' lambda`, `ri = G u + s - h`; their infinity norms.
    #[inline(always)]
    fn residuals(&mut self) -> (f64, f64) {
        symv(&self.h, self.nv, &self.u, &mut self.grad);
        for (gr, g) in self.grad.iter_mut().zip(&self.g) {
            *gr += g;
        }
        let mut rii = 0.0f64;
        for r in 0..self.rows.len() {
            let row = self.rows[r];
            let res = row.sign * self.row_dot(&row, &self.u) + self.ip.s[r] - row.h;
            self.ip.ri[r] = res;
            rii = rii.max(res.abs());
            Self::row_axpy(
                &self.dense,
                &self.range,
                self.nv,
                &row,
                row.sign * self.ip.lam[r],
                &mut self.grad,
            );
        }
        let rd = self.grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        (rd, rii)
    }

    /// Cholesky factor of `H + G' W G` (`W = lambda / s`; `H` alone without `barrier`) in `kkt`.
    #[inline(always)]
    fn factorize(&mut self, barrier: bool) -> bool {
        let nv = self.nv;
        self.kkt.copy_from_slice(&self.h);
        if barrier {
            for r in 0..self.rows.len() {
                let w = self.ip.lam[r] / self.ip.s[r];
                match self.rows[r].kind {
                    Kind::Input(i) => self.kkt[i * nv + i] += w,
                    Kind::State { slot, .. } | Kind::General { slot, .. } => {
                        let (lo, hi) = self.range[slot];
                        let a = &self.dense[slot * nv..(slot + 1) * nv];
                        // the upper triangle is what the factorisation reads
                        for i in lo..hi {
                            let wa = w * a[i];
                            if wa != 0.0 {
                                for (k, aj) in self.kkt[i * nv + i..i * nv + hi].iter_mut().zip(&a[i..hi]) {
                                    *k += wa * aj;
                                }
                            }
                        }
                    }
                }
            }
        }
        upper_cholesky(&mut self.kkt, nv)
    }

    /// Newton direction for the complementarity right-hand side in `rc`.
    #[inline(always)]
    fn direction(&mut self) {
        self.gh.copy_from_slice(&self.grad);
        for r in 0..self.rows.len() {
            let row = self.rows[r];
            let coef = (self.ip.lam[r] * self.ip.ri[r] - self.ip.rc[r]) / self.ip.s[r];
            Self::row_axpy(&self.dense, &self.range, self.nv, &row, row.sign * coef, &mut self.gh);
        }
        for (d, g) in self.du.iter_mut().zip(&self.gh) {
            *d = -g;
        }
        upper_solve(&self.kkt, self.nv, &mut self.du);
        for r in 0..self.rows.len() {
            let row = self.rows[r];
            let ds = -self.ip.ri[r] - row.sign * self.row_dot(&row, &self.du);
            self.ip.ds[r] = ds;
            self.ip.dl[r] = (-self.ip.rc[r] - self.ip.lam[r] * ds) / self.ip.s[r];
        }
    }

    /// Whether the multipliers' direction certifies primal infeasibility: `G' lambda ~ 0` with
    /// `lambda' (G u - h) > 0` (the dynamics are eliminated).
    #[inline(always)]
    fn infeasibility_certificate(&mut self) -> bool {
        let scale = self.ip.lam.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if scale < 1e6 {
            return false;
        }
        self.gh.fill(0.0);
        let mut value = 0.0;
        for r in 0..self.rows.len() {
            let row = self.rows[r];
            Self::row_axpy(&self.dense, &self.range, self.nv, &row, row.sign * self.ip.lam[r], &mut self.gh);
            value += self.ip.lam[r] * (self.ip.ri[r] - self.ip.s[r]);
        }
        let res = self.gh.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let zmax = self.u.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        res / scale <= 1e-6 && value / scale > 1e-6 * zmax + res / scale * zmax
    }

    /// The states by the dynamics and the dynamics multipliers by the adjoint recursion.
    #[inline(always)]
    fn expand<D: StageDims>(&self, qp: &OcpQp, d: D, sol: &mut QpSolution) {
        let (n, nx, nu, ng) = (self.dims.n, d.nx(), d.nu(), self.dims.ng);
        sol.u.copy_from_slice(&self.u);
        qp.roll_out(&self.u, &mut sol.x);
        // pi_{k-1} = Q_k x_k + q_k + S_k' u_k + (row multipliers on x_k) + A_k' pi_k
        sol.pi.fill(0.0);
        let mut r = self.rows.len();
        for k in (1..=n).rev() {
            let xk = &sol.x[k * nx..(k + 1) * nx];
            let mut t = [0.0; super::riccati::MAX_NX];
            let t = &mut t[..nx];
            for i in 0..nx {
                t[i] = qp.q[k * nx + i] + dot(&qp.q_mat[(k * nx + i) * nx..(k * nx + i + 1) * nx], xk);
            }
            if k < n {
                atv_acc(t, &qp.s_mat[k * nu * nx..(k + 1) * nu * nx], &self.u[k * nu..(k + 1) * nu], nu, nx);
                atv_acc(t, &qp.a[k * nx * nx..(k + 1) * nx * nx], &sol.pi[k * nx..(k + 1) * nx], nx, nx);
            }
            while r > 0 && self.rows[r - 1].stage >= k {
                r -= 1;
                let row = self.rows[r];
                if row.stage != k {
                    continue;
                }
                let l = row.sign * self.ip.lam[r];
                match row.kind {
                    Kind::State { j, .. } => t[j] += l,
                    Kind::General { i, .. } => {
                        for (tp, c) in t.iter_mut().zip(&qp.cg[(k * ng + i) * nx..(k * ng + i + 1) * nx]) {
                            *tp += l * c;
                        }
                    }
                    Kind::Input(_) => {}
                }
            }
            sol.pi[(k - 1) * nx..k * nx].copy_from_slice(t);
        }
    }

    /// `d = J' n_r` for the normal `n_r = -sign a_r` of row `r` (rows of `J`, scaled).
    #[inline(always)]
    fn normal_times_j(&mut self, r: usize) {
        let nv = self.nv;
        let row = self.rows[r];
        self.dvec.fill(0.0);
        // (the rotations fill J below its diagonal: whole rows)
        let acc = |i: usize, c: f64, d: &mut [f64], j: &[f64]| {
            for (dk, jk) in d.iter_mut().zip(&j[i * nv..(i + 1) * nv]) {
                *dk += c * jk;
            }
        };
        match row.kind {
            Kind::Input(i) => acc(i, -row.sign, &mut self.dvec, &self.jmat),
            Kind::State { slot, .. } | Kind::General { slot, .. } => {
                let (lo, hi) = self.range[slot];
                for i in lo..hi {
                    let a = self.dense[slot * nv + i];
                    if a != 0.0 {
                        acc(i, -row.sign * a, &mut self.dvec, &self.jmat);
                    }
                }
            }
        }
    }

    /// Rotates the columns `(k, k + 1)` of `J` by `(c, s)`.
    #[inline(always)]
    fn rotate_j(&mut self, k: usize, c: f64, s: f64) {
        let nv = self.nv;
        for row in self.jmat.chunks_exact_mut(nv) {
            let (a, b) = (row[k], row[k + 1]);
            row[k] = c * a + s * b;
            row[k + 1] = -s * a + c * b;
        }
    }

    /// Drops the `l`-th active row: its column leaves `R`, whose triangle is restored by
    /// rotations of rows that `J`'s columns follow.
    #[inline(always)]
    fn drop_active(&mut self, l: usize) {
        let nv = self.nv;
        let q = self.active.len();
        self.is_active[self.active[l]] = false;
        self.active.remove(l);
        for k in l..q - 1 {
            self.mult[k] = self.mult[k + 1];
            for i in 0..=k + 1 {
                self.rmat[i * nv + k] = self.rmat[i * nv + k + 1];
            }
        }
        for k in l..q - 1 {
            let (a, b) = (self.rmat[k * nv + k], self.rmat[(k + 1) * nv + k]);
            if b == 0.0 {
                continue;
            }
            let h = a.hypot(b);
            let (c, s) = (a / h, b / h);
            for j in k..q - 1 {
                let (x, y) = (self.rmat[k * nv + j], self.rmat[(k + 1) * nv + j]);
                self.rmat[k * nv + j] = c * x + s * y;
                self.rmat[(k + 1) * nv + j] = -s * x + c * y;
            }
            self.rmat[(k + 1) * nv + k] = 0.0;
            self.rotate_j(k, c, s);
        }
    }

    /// Goldfarb and Idnani's dual active-set method on the condensed QP, from the unconstrained
    /// minimiser, with the factor `U' U = H` in `kkt`: the most violated row enters; a step that
    /// would make an active multiplier negative drops that row first. Every iterate is dual
    /// feasible and the dual objective rises, so it ends in finitely many steps (the limit
    /// guards against cycling in rounding). Returns the status and the number of additions and
    /// drops; the multipliers are in `lam`, the slacks in `s`.
    #[inline(always)]
    fn dual_active_set(&mut self, tol: f64, max_steps: usize) -> (QpStatus, usize) {
        let nv = self.nv;
        let m = self.rows.len();
        // J = U^{-1} by rows from the bottom (row i is zero left of the diagonal)
        self.jmat.fill(0.0);
        for i in (0..nv).rev() {
            let (head, tail) = self.jmat.split_at_mut((i + 1) * nv);
            let ji = &mut head[i * nv..];
            ji[i] = 1.0;
            for k in i + 1..nv {
                let f = self.kkt[i * nv + k];
                if f != 0.0 {
                    let jk = &tail[(k - i - 1) * nv..(k - i) * nv];
                    for (x, y) in ji[k..].iter_mut().zip(&jk[k..]) {
                        *x -= f * y;
                    }
                }
            }
            let inv = 1.0 / self.kkt[i * nv + i];
            for x in ji[i..].iter_mut() {
                *x *= inv;
            }
        }
        // the unconstrained minimiser -J J' g
        self.dvec.fill(0.0);
        for (i, gi) in self.g.iter().enumerate() {
            for (dk, jk) in self.dvec[i..].iter_mut().zip(&self.jmat[i * nv + i..(i + 1) * nv]) {
                *dk += gi * jk;
            }
        }
        for i in 0..nv {
            self.u[i] = -dot(&self.jmat[i * nv + i..(i + 1) * nv], &self.dvec[i..]);
        }
        self.active.clear();
        self.is_active.clear();
        self.is_active.resize(m, false);
        let mut steps = 0;
        loop {
            // the most violated row (slack h - sign a' u below -tol)
            let mut p = usize::MAX;
            let mut worst = -tol;
            for r in 0..m {
                let row = self.rows[r];
                let slack = row.h - row.sign * self.row_dot(&row, &self.u);
                self.ip.s[r] = slack;
                if !self.is_active[r] && slack < worst {
                    worst = slack;
                    p = r;
                }
            }
            if p == usize::MAX {
                break;
            }
            let mut mult_p = 0.0;
            loop {
                if steps >= max_steps {
                    return (QpStatus::MaxIterations, steps);
                }
                steps += 1;
                let q = self.active.len();
                self.normal_times_j(p);
                // primal direction z = J_2 d_2, dual direction r = R^{-1} d_1
                for i in 0..nv {
                    self.zvec[i] = dot(&self.jmat[i * nv + q..(i + 1) * nv], &self.dvec[q..]);
                }
                for i in (0..q).rev() {
                    let mut v = self.dvec[i];
                    for k in i + 1..q {
                        v -= self.rmat[i * nv + k] * self.rvec[k];
                    }
                    self.rvec[i] = v / self.rmat[i * nv + i];
                }
                // partial step: the first active multiplier to reach zero
                let (mut t1, mut l) = (f64::INFINITY, usize::MAX);
                for k in 0..q {
                    if self.rvec[k] > 0.0 {
                        let t = self.mult[k] / self.rvec[k];
                        if t < t1 {
                            t1 = t;
                            l = k;
                        }
                    }
                }
                // full step: row p satisfied (z' n_p is the curvature along n_p in the free space)
                let row = self.rows[p];
                let zn = -row.sign * self.row_dot(&row, &self.zvec);
                let dd = dot(&self.dvec, &self.dvec);
                let slack = row.h - row.sign * self.row_dot(&row, &self.u);
                let t2 = if zn > 1e-14 * dd { -slack / zn } else { f64::INFINITY };
                if t1 == f64::INFINITY && t2 == f64::INFINITY {
                    return (QpStatus::Infeasible, steps);
                }
                let t = t1.min(t2);
                if t2 < f64::INFINITY {
                    for (u, z) in self.u.iter_mut().zip(&self.zvec) {
                        *u += t * z;
                    }
                }
                for k in 0..q {
                    self.mult[k] -= t * self.rvec[k];
                }
                mult_p += t;
                if t2 <= t1 {
                    // add p: rotate d below q to zero, its head is R's new column
                    for j in (q + 1..nv).rev() {
                        let (a, b) = (self.dvec[j - 1], self.dvec[j]);
                        if b == 0.0 {
                            continue;
                        }
                        let h = a.hypot(b);
                        let (c, s) = (a / h, b / h);
                        self.dvec[j - 1] = h;
                        self.dvec[j] = 0.0;
                        self.rotate_j(j - 1, c, s);
                    }
                    for i in 0..=q {
                        self.rmat[i * nv + q] = self.dvec[i];
                    }
                    self.active.push(p);
                    self.is_active[p] = true;
                    self.mult[q] = mult_p;
                    break;
                }
                self.mult[l] = 0.0;
                self.drop_active(l);
            }
        }
        for r in 0..m {
            self.ip.lam[r] = 0.0;
        }
        for (k, &r) in self.active.iter().enumerate() {
            self.ip.lam[r] = self.mult[k];
        }
        (QpStatus::Solved, steps)
    }

    #[inline(always)]
    fn solve<D: StageDims>(
        &mut self,
        d: D,
        settings: &RiccatiSettings,
        method: CondensedMethod,
        qp: &OcpQp,
        sol: &mut QpSolution,
        info: &mut RiccatiInfo,
    ) -> (QpStatus, bool) {
        *info = RiccatiInfo::default();
        if !qp.data_is_finite() {
            return (QpStatus::NonFinite, false);
        }
        if !qp.bounds_are_valid() {
            self.have_previous = false;
            return (QpStatus::Infeasible, false);
        }
        if self.dims.nx > super::riccati::MAX_NX {
            return (QpStatus::Failed, false);
        }
        self.condense(qp, d);
        if !self.collect_rows(qp, d) {
            self.have_previous = false;
            return (QpStatus::Infeasible, false);
        }
        // residual scales: those of the Riccati backend (the raw bounds, not the condensed ones)
        let inf_norm = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let g_scale = 1.0 + inf_norm(&qp.q).max(inf_norm(&qp.r));
        let finite_max = |v: &[f64]| v.iter().filter(|x| x.is_finite()).fold(0.0f64, |m, x| m.max(x.abs()));
        let h_scale = 1.0
            + [&qp.u_lb, &qp.u_ub, &qp.x_lb[self.dims.nx..], &qp.x_ub[self.dims.nx..], &qp.g_lb, &qp.g_ub]
                .iter()
                .fold(0.0f64, |m, v| m.max(finite_max(v)));
        if method == CondensedMethod::DualActiveSet {
            // the factor of H is the method's start (and its convexity check)
            if !self.factorize(false) {
                self.have_previous = false;
                return (QpStatus::NonConvex, false);
            }
            let m = self.rows.len();
            let (status, steps) = self.dual_active_set(settings.tol * h_scale, 4 * (self.nv + m) + 10);
            let (rd, ri) = self.residuals();
            *info = RiccatiInfo { iterations: steps, res_stat: rd, res_eq: 0.0, res_ineq: ri, mu: 0.0 };
            if status == QpStatus::Solved && rd <= settings.tol * g_scale {
                self.expand(qp, d, sol);
                self.have_previous = true;
                return (QpStatus::Solved, false);
            }
            // rounding, cycling or an infeasible QP: the interior point decides (from its own start)
            self.have_previous = false;
            return (self.interior_point(d, settings, qp, sol, info, (g_scale, h_scale)), true);
        }
        if settings.check_convexity && !qp.hessian_psd && !self.factorize(false) {
            self.have_previous = false;
            return (QpStatus::NonConvex, false);
        }
        (self.interior_point(d, settings, qp, sol, info, (g_scale, h_scale)), false)
    }

    /// The interior point from its starting point (module docs), then the states and multipliers.
    #[inline(always)]
    fn interior_point<D: StageDims>(
        &mut self,
        d: D,
        settings: &RiccatiSettings,
        qp: &OcpQp,
        sol: &mut QpSolution,
        info: &mut RiccatiInfo,
        (g_scale, h_scale): (f64, f64),
    ) -> QpStatus {
        let given = settings.primal_guess
            && !(settings.warm_start && self.have_previous)
            && sol.u.len() == self.u.len()
            && sol.u.iter().all(|v| v.is_finite());
        if given {
            self.u.copy_from_slice(&sol.u);
        }
        self.initial_point(settings, qp, given);
        let m = self.rows.len();
        let mut status = QpStatus::MaxIterations;
        for it in 0..=settings.max_iter {
            let (rd, ri) = self.residuals();
            let mu = if m > 0 { dot(&self.ip.s, &self.ip.lam) / m as f64 } else { 0.0 };
            let comp_max = self.ip.comp_max();
            *info = RiccatiInfo { iterations: it, res_stat: rd, res_eq: 0.0, res_ineq: ri, mu };
            if !(rd.is_finite() && ri.is_finite() && mu.is_finite()) {
                status = QpStatus::NonFinite;
                break;
            }
            if rd <= settings.tol * g_scale && ri <= settings.tol * h_scale && comp_max <= settings.tol_comp {
                status = QpStatus::Solved;
                break;
            }
            if self.infeasibility_certificate() {
                status = QpStatus::Infeasible;
                break;
            }
            if it == settings.max_iter {
                break;
            }
            if !self.factorize(true) {
                status = QpStatus::Failed;
                break;
            }
            // predictor (affine scaling), then the corrector
            self.ip.affine_rhs();
            self.direction();
            if m > 0 {
                self.ip.corrector_rhs(mu, settings.tol_comp);
                self.direction();
            }
            let alpha = if m == 0 { 1.0 } else { (settings.tau * self.ip.max_step()).min(1.0) };
            for (u, d) in self.u.iter_mut().zip(&self.du) {
                *u += alpha * d;
            }
            self.ip.step(alpha);
        }
        self.expand(qp, d, sol);
        self.have_previous = status == QpStatus::Solved;
        status
    }
}

/// `y = H v` for the symmetric `H` (full storage, row-major), as a sum of rows (contiguous,
/// vectorisable).
#[inline(always)]
fn symv(h: &[f64], n: usize, v: &[f64], y: &mut [f64]) {
    y[..n].fill(0.0);
    for (j, vj) in v.iter().enumerate().take(n) {
        if *vj != 0.0 {
            for (yi, hji) in y[..n].iter_mut().zip(&h[j * n..(j + 1) * n]) {
                *yi += vj * hji;
            }
        }
    }
}

/// In-place upper Cholesky factor `A = U' U` of a symmetric `n x n` matrix (row-major; the upper
/// triangle is read and overwritten), right-looking: each pivot row updates the rows below it
/// by contiguous multiply-adds, which vectorise without reordering a sum (the left-looking
/// [`super::riccati`] kernel's dot products do not: 30 unknowns of the tracking QP took a third
/// of the solve there). `false` if not positive definite (or a pivot is not finite).
#[inline(always)]
fn upper_cholesky(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let (head, tail) = a.split_at_mut((j + 1) * n);
        let rj = &mut head[j * n..];
        let d = rj[j];
        // (also rejects NaN and infinity)
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        rj[j] = d;
        let inv = 1.0 / d;
        for v in rj[j + 1..].iter_mut() {
            *v *= inv;
        }
        let rj = &head[j * n..];
        for i in j + 1..n {
            let f = rj[i];
            if f != 0.0 {
                let ri = &mut tail[(i - j - 1) * n..(i - j) * n];
                for (x, y) in ri[i..].iter_mut().zip(&rj[i..]) {
                    *x -= f * y;
                }
            }
        }
    }
    true
}

/// Solves `U' U x = b` in place with the factor of [`upper_cholesky`].
#[inline(always)]
fn upper_solve(u: &[f64], n: usize, b: &mut [f64]) {
    // U' y = b: forward, each solved entry eliminated from the rest by a row of U
    for p in 0..n {
        let row = &u[p * n..(p + 1) * n];
        let y = b[p] / row[p];
        b[p] = y;
        if y != 0.0 {
            for (bi, r) in b[p + 1..n].iter_mut().zip(&row[p + 1..]) {
                *bi -= y * r;
            }
        }
    }
    // U x = y: backward
    for i in (0..n).rev() {
        let row = &u[i * n..(i + 1) * n];
        let v = b[i] - dot(&row[i + 1..], &b[i + 1..n]);
        b[i] = v / row[i];
    }
}

/// The columns `[lo, hi)` outside which `row` is zero (`(0, 0)` for a zero row).
#[inline(always)]
fn nonzero_range(row: &[f64]) -> (usize, usize) {
    match row.iter().position(|v| *v != 0.0) {
        Some(lo) => (lo, row.iter().rposition(|v| *v != 0.0).expect("a non-zero exists") + 1),
        None => (0, 0),
    }
}
