//! The general sparse interior-point backend: the OCP-QP written as one sparse QP for Clarabel.
//!
//! Variables `v = [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N]`. The sparsity pattern (dense stage
//! blocks, structural zeros kept) is fixed when the solver is built, so later QPs only overwrite
//! values in place (`update_P`, `update_A`, `update_q`, `update_b`). If the set of finite bounds
//! changes, the solver is rebuilt.

use super::{Dims, OcpQp, QpSolution, QpSolver, QpStatus};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

/// Clarabel settings used for OCP-QPs.
#[derive(Clone, Debug)]
pub struct ClarabelSettings {
    /// Interior-point iteration limit.
    pub max_iter: u32,
    /// Absolute duality-gap tolerance.
    pub tol_gap_abs: f64,
    /// Relative duality-gap tolerance.
    pub tol_gap_rel: f64,
    /// Feasibility tolerance.
    pub tol_feas: f64,
}

impl Default for ClarabelSettings {
    fn default() -> Self {
        ClarabelSettings { max_iter: 100, tol_gap_abs: 1e-9, tol_gap_rel: 1e-9, tol_feas: 1e-9 }
    }
}

/// A matrix pattern in CSC order, with the permutation from emission order to CSC order.
struct Pattern {
    m: usize,
    n: usize,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    /// `perm[e]` = CSC position of the `e`-th emitted entry.
    perm: Vec<usize>,
}

impl Pattern {
    fn from_triplets(m: usize, n: usize, rc: &[(usize, usize)]) -> Self {
        let mut order: Vec<usize> = (0..rc.len()).collect();
        order.sort_by_key(|&e| (rc[e].1, rc[e].0));
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(rc.len());
        let mut perm = vec![0usize; rc.len()];
        for (p, &e) in order.iter().enumerate() {
            colptr[rc[e].1 + 1] += 1;
            rowval.push(rc[e].0);
            perm[e] = p;
        }
        for j in 0..n {
            colptr[j + 1] += colptr[j];
        }
        Pattern { m, n, colptr, rowval, perm }
    }

    fn matrix(&self, vals: &[f64]) -> CscMatrix<f64> {
        CscMatrix::new(self.m, self.n, self.colptr.clone(), self.rowval.clone(), self.csc_values(vals))
    }

    fn csc_values(&self, vals: &[f64]) -> Vec<f64> {
        let mut nz = vec![0.0; vals.len()];
        self.scatter(vals, &mut nz);
        nz
    }

    fn scatter(&self, vals: &[f64], nz: &mut [f64]) {
        for (e, &p) in self.perm.iter().enumerate() {
            nz[p] = vals[e];
        }
    }
}

/// Which bounds are finite: the shape of the inequality block.
#[derive(Clone, PartialEq, Eq, Debug)]
struct Finite(Vec<bool>);

impl Finite {
    fn bounds(qp: &OcpQp) -> impl Iterator<Item = bool> + '_ {
        [&qp.u_lb, &qp.u_ub, &qp.x_lb, &qp.x_ub, &qp.g_lb, &qp.g_ub]
            .into_iter()
            .flat_map(|v| v.iter().map(|x| x.is_finite()))
    }

    fn of(qp: &OcpQp) -> Self {
        Finite(Self::bounds(qp).collect())
    }

    /// Whether `qp` has the same finite bounds (without allocating).
    fn matches(&self, qp: &OcpQp) -> bool {
        self.0.len() == Self::bounds(qp).count() && self.0.iter().copied().eq(Self::bounds(qp))
    }
}

/// Emits the entries of P (upper triangle), q, A and b in a fixed order.
struct Assembler {
    dims: Dims,
}

impl Assembler {
    fn nv(&self) -> usize {
        self.dims.n * (self.dims.nu + self.dims.nx)
    }
    fn off_u(&self, k: usize) -> usize {
        k * (self.dims.nu + self.dims.nx)
    }
    fn off_x(&self, k: usize) -> usize {
        debug_assert!(k >= 1);
        (k - 1) * (self.dims.nu + self.dims.nx) + self.dims.nu
    }

    /// Upper triangle of P: `emit(row, col, value)`.
    fn p(&self, qp: &OcpQp, mut emit: impl FnMut(usize, usize, f64)) {
        let Dims { n, nx, nu, .. } = self.dims;
        for k in 0..=n {
            if k >= 1 {
                let ox = self.off_x(k);
                let qm = &qp.q_mat[k * nx * nx..(k + 1) * nx * nx];
                for i in 0..nx {
                    for j in i..nx {
                        emit(ox + i, ox + j, 0.5 * (qm[i * nx + j] + qm[j * nx + i]));
                    }
                }
            }
            if k < n {
                let ou = self.off_u(k);
                let rm = &qp.r_mat[k * nu * nu..(k + 1) * nu * nu];
                for i in 0..nu {
                    for j in i..nu {
                        emit(ou + i, ou + j, 0.5 * (rm[i * nu + j] + rm[j * nu + i]));
                    }
                }
                if k >= 1 {
                    // u_k' S_k x_k with x_k before u_k: entry (x_k j, u_k i) = S_k[i][j]
                    let ox = self.off_x(k);
                    let sm = &qp.s_mat[k * nu * nx..(k + 1) * nu * nx];
                    for i in 0..nu {
                        for j in 0..nx {
                            emit(ox + j, ou + i, sm[i * nx + j]);
                        }
                    }
                }
            }
        }
    }

    fn q(&self, qp: &OcpQp, out: &mut [f64]) {
        let Dims { n, nx, nu, .. } = self.dims;
        for k in 0..n {
            let ou = self.off_u(k);
            for i in 0..nu {
                let mut v = qp.r[k * nu + i];
                if k == 0 {
                    // u_0' S_0 x_0 is linear in u_0
                    v += (0..nx).map(|j| qp.s_mat[i * nx + j] * qp.x0[j]).sum::<f64>();
                }
                out[ou + i] = v;
            }
        }
        for k in 1..=n {
            let ox = self.off_x(k);
            out[ox..ox + nx].copy_from_slice(&qp.q[k * nx..(k + 1) * nx]);
        }
    }

    /// Rows of A with b: the `N nx` dynamics equalities, then the finite inequalities.
    fn a(&self, qp: &OcpQp, fin: &Finite, mut emit: impl FnMut(usize, usize, f64), b: &mut [f64]) -> usize {
        let Dims { n, nx, nu, ng } = self.dims;
        let mut row = 0;
        for k in 0..n {
            let ak = &qp.a[k * nx * nx..(k + 1) * nx * nx];
            let bk = &qp.b[k * nx * nu..(k + 1) * nx * nu];
            for i in 0..nx {
                emit(row, self.off_x(k + 1) + i, 1.0);
                let mut rhs = qp.c[k * nx + i];
                if k >= 1 {
                    for j in 0..nx {
                        emit(row, self.off_x(k) + j, -ak[i * nx + j]);
                    }
                } else {
                    rhs += (0..nx).map(|j| ak[i * nx + j] * qp.x0[j]).sum::<f64>();
                }
                for j in 0..nu {
                    emit(row, self.off_u(k) + j, -bk[i * nu + j]);
                }
                b[row] = rhs;
                row += 1;
            }
        }
        let mut f = 0;
        let mut bound = |row: &mut usize, f: &mut usize, col: usize, v: f64, upper: bool, b: &mut [f64]| {
            if fin.0[*f] {
                emit(*row, col, if upper { 1.0 } else { -1.0 });
                b[*row] = if upper { v } else { -v };
                *row += 1;
            }
            *f += 1;
        };
        for (vals, upper) in [(&qp.u_lb, false), (&qp.u_ub, true)] {
            for k in 0..n {
                for j in 0..nu {
                    bound(&mut row, &mut f, self.off_u(k) + j, vals[k * nu + j], upper, b);
                }
            }
        }
        for (vals, upper) in [(&qp.x_lb, false), (&qp.x_ub, true)] {
            for k in 0..=n {
                for j in 0..nx {
                    if k >= 1 {
                        bound(&mut row, &mut f, self.off_x(k) + j, vals[k * nx + j], upper, b);
                    } else {
                        f += 1;
                    }
                }
            }
        }
        for upper in [false, true] {
            for k in 0..n {
                for i in 0..ng {
                    let idx = k * ng + i;
                    let fin_here = fin.0[f];
                    f += 1;
                    if !fin_here {
                        continue;
                    }
                    let s = if upper { 1.0 } else { -1.0 };
                    let lim = if upper { qp.g_ub[idx] } else { qp.g_lb[idx] };
                    let ck = &qp.cg[idx * nx..(idx + 1) * nx];
                    let dk = &qp.dg[idx * nu..(idx + 1) * nu];
                    let mut shift = 0.0;
                    if k >= 1 {
                        for j in 0..nx {
                            emit(row, self.off_x(k) + j, s * ck[j]);
                        }
                    } else {
                        shift = (0..nx).map(|j| ck[j] * qp.x0[j]).sum::<f64>();
                    }
                    for j in 0..nu {
                        emit(row, self.off_u(k) + j, s * dk[j]);
                    }
                    b[row] = s * (lim - shift);
                    row += 1;
                }
            }
        }
        row
    }
}

struct Built {
    solver: DefaultSolver<f64>,
    finite: Finite,
    p_pat: Pattern,
    a_pat: Pattern,
    p_vals: Vec<f64>,
    a_vals: Vec<f64>,
    p_nz: Vec<f64>,
    a_nz: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
}

/// Clarabel as an OCP-QP solver.
pub struct ClarabelQp {
    settings: ClarabelSettings,
    built: Option<Built>,
}

impl ClarabelQp {
    /// A backend with these settings (the solver is built at the first QP).
    pub fn new(settings: ClarabelSettings) -> Self {
        ClarabelQp { settings, built: None }
    }

    fn clarabel_settings(&self) -> DefaultSettings<f64> {
        DefaultSettings {
            verbose: false,
            presolve_enable: false,
            input_sparse_dropzeros: false,
            max_iter: self.settings.max_iter,
            tol_gap_abs: self.settings.tol_gap_abs,
            tol_gap_rel: self.settings.tol_gap_rel,
            tol_feas: self.settings.tol_feas,
            ..DefaultSettings::default()
        }
    }

    fn build(&self, qp: &OcpQp) -> Option<Built> {
        let asm = Assembler { dims: qp.dims };
        let nv = asm.nv();
        let finite = Finite::of(qp);
        let mut prc = Vec::new();
        let mut p_vals = Vec::new();
        asm.p(qp, |r, c, v| {
            prc.push((r, c));
            p_vals.push(v);
        });
        let mut q = vec![0.0; nv];
        asm.q(qp, &mut q);
        let mut arc = Vec::new();
        let mut a_vals = Vec::new();
        let max_rows = qp.dims.n * qp.dims.nx + finite.0.len();
        let mut b = vec![0.0; max_rows];
        let m = asm.a(
            qp,
            &finite,
            |r, c, v| {
                arc.push((r, c));
                a_vals.push(v);
            },
            &mut b,
        );
        b.truncate(m);
        let p_pat = Pattern::from_triplets(nv, nv, &prc);
        let a_pat = Pattern::from_triplets(m, nv, &arc);
        let neq = qp.dims.n * qp.dims.nx;
        let cones = [SupportedConeT::ZeroConeT(neq), SupportedConeT::NonnegativeConeT(m - neq)];
        let solver = DefaultSolver::new(
            &p_pat.matrix(&p_vals),
            &q,
            &a_pat.matrix(&a_vals),
            &b,
            &cones,
            self.clarabel_settings(),
        )
        .ok()?;
        let (p_nz, a_nz) = (p_pat.csc_values(&p_vals), a_pat.csc_values(&a_vals));
        Some(Built { solver, finite, p_pat, a_pat, p_vals, a_vals, p_nz, a_nz, q, b })
    }
}

impl Default for ClarabelQp {
    fn default() -> Self {
        Self::new(ClarabelSettings::default())
    }
}

impl QpSolver for ClarabelQp {
    fn name(&self) -> &'static str {
        "clarabel"
    }

    fn solve(&mut self, qp: &OcpQp, sol: &mut QpSolution) -> QpStatus {
        let data_finite = qp.data_is_finite();
        if !data_finite {
            sol.status = QpStatus::NonFinite;
            return sol.status;
        }
        let reuse = self
            .built
            .as_ref()
            .is_some_and(|b| b.finite.matches(qp) && b.q.len() == qp.dims.n * (qp.dims.nu + qp.dims.nx));
        if reuse {
            let bt = self.built.as_mut().expect("checked");
            let asm = Assembler { dims: qp.dims };
            let mut e = 0;
            asm.p(qp, |_, _, v| {
                bt.p_vals[e] = v;
                e += 1;
            });
            asm.q(qp, &mut bt.q);
            let mut e = 0;
            let (a_vals, b) = (&mut bt.a_vals, &mut bt.b);
            asm.a(
                qp,
                &bt.finite,
                |_, _, v| {
                    a_vals[e] = v;
                    e += 1;
                },
                b,
            );
            bt.p_pat.scatter(&bt.p_vals, &mut bt.p_nz);
            bt.a_pat.scatter(&bt.a_vals, &mut bt.a_nz);
            let ok = bt.solver.update_P(&bt.p_nz).is_ok()
                && bt.solver.update_q(&bt.q).is_ok()
                && bt.solver.update_A(&bt.a_nz).is_ok()
                && bt.solver.update_b(&bt.b).is_ok();
            if !ok {
                self.built = None;
            }
        }
        if self.built.is_none() || !reuse {
            self.built = self.build(qp);
        }
        let Some(bt) = self.built.as_mut() else {
            sol.status = QpStatus::Failed;
            return sol.status;
        };
        bt.solver.solve();
        let s = &bt.solver.solution;
        let Dims { n, nx, nu, .. } = qp.dims;
        let asm = Assembler { dims: qp.dims };
        sol.x[..nx].copy_from_slice(&qp.x0);
        for k in 0..n {
            sol.u[k * nu..(k + 1) * nu].copy_from_slice(&s.x[asm.off_u(k)..asm.off_u(k) + nu]);
            let ox = asm.off_x(k + 1);
            sol.x[(k + 1) * nx..(k + 2) * nx].copy_from_slice(&s.x[ox..ox + nx]);
        }
        for (p, z) in sol.pi.iter_mut().zip(&s.z) {
            *p = -z;
        }
        sol.iterations = s.iterations as usize;
        sol.status = match s.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => QpStatus::Solved,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => QpStatus::Infeasible,
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => QpStatus::Infeasible,
            SolverStatus::MaxIterations | SolverStatus::MaxTime => QpStatus::MaxIterations,
            _ => QpStatus::Failed,
        };
        if sol.status == QpStatus::Solved && !(sol.x.iter().chain(&sol.u).all(|v| v.is_finite())) {
            sol.status = QpStatus::NonFinite;
        }
        sol.objective = qp.objective(&sol.x, &sol.u);
        sol.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A double integrator steered to the origin: unconstrained, the QP has the LQR solution; the
    /// optimality conditions are checked directly.
    #[test]
    fn double_integrator_satisfies_kkt() {
        let d = Dims { n: 10, nx: 2, nu: 1, ng: 0 };
        let mut qp = OcpQp::new(d);
        qp.x0 = vec![1.0, 0.0];
        let h = 0.1;
        for k in 0..d.n {
            qp.a[k * 4..k * 4 + 4].copy_from_slice(&[1.0, h, 0.0, 1.0]);
            qp.b[k * 2..k * 2 + 2].copy_from_slice(&[0.5 * h * h, h]);
            qp.r_mat[k] = 0.1;
        }
        for k in 0..=d.n {
            qp.q_mat[k * 4] = 1.0;
            qp.q_mat[k * 4 + 3] = 0.5;
        }
        let mut s = QpSolution::new(d);
        let mut solver = ClarabelQp::default();
        assert_eq!(solver.solve(&qp, &mut s), QpStatus::Solved);
        // dynamics hold
        for k in 0..d.n {
            let (x, xn) = (&s.x[k * 2..k * 2 + 2], &s.x[k * 2 + 2..k * 2 + 4]);
            assert!((xn[0] - (x[0] + h * x[1] + 0.5 * h * h * s.u[k])).abs() < 1e-8);
            assert!((xn[1] - (x[1] + h * s.u[k])).abs() < 1e-8);
        }
        // stationarity in u_k: R u_k + B' pi_k = 0
        for k in 0..d.n {
            let g = 0.1 * s.u[k] + 0.5 * h * h * s.pi[k * 2] + h * s.pi[k * 2 + 1];
            assert!(g.abs() < 1e-7, "stage {k}: {g}");
        }
        // a second solve with new data reuses the solver and agrees with a fresh one
        qp.x0 = vec![-0.5, 0.3];
        let mut fresh = ClarabelQp::default();
        let mut s2 = QpSolution::new(d);
        solver.solve(&qp, &mut s);
        fresh.solve(&qp, &mut s2);
        for (a, b) in s.u.iter().zip(&s2.u) {
            assert!((a - b).abs() < 1e-8);
        }
    }
}
