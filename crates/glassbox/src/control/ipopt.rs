//! IPOPT through a thin FFI to its C interface (`IpStdCInterface.h`), behind the cargo feature
//! `ipopt` (Debian: `coinor-libipopt-dev`, IPOPT 3.11 with MUMPS, where `Bool` is `int`).
//!
//! The paper's configuration (CasADi SX + IPOPT) rebuilt on our graph: the same OCP as the native
//! SQP, as one NLP in `w = [u_0, x_1, u_1, x_2, ..., u_{H-1}, x_H]` with constraints
//! `x_{k+1} - F(x_k, u_k) = 0` and `delta_k - delta_{k-1}` within the rate limit (`delta_{-1}` is
//! the previous input, a parameter, so the bounds never change and the problem is created once).
//! Derivatives come from the graph: the stage tape for `F`, `A`, `B`, and either the exact
//! Lagrangian Hessian (the cost's plus `-sum_k lambda_k' d^2 F_k`) or IPOPT's limited memory.

use crate::control::ocp::{Ocp, StageEval, StageHessEval};
use crate::control::solver::{NmpcSolver, Params, SolveInfo, SolveStatus};
use crate::vehicle::{NU, NX};
use std::collections::HashMap;
use std::ffi::{c_char, c_int, c_void, CString};
use std::time::Instant;

type Number = f64;
type Index = c_int;
type Bool = c_int;

type EvalF = extern "C" fn(Index, *mut Number, Bool, *mut Number, *mut c_void) -> Bool;
type EvalGradF = extern "C" fn(Index, *mut Number, Bool, *mut Number, *mut c_void) -> Bool;
type EvalG = extern "C" fn(Index, *mut Number, Bool, Index, *mut Number, *mut c_void) -> Bool;
type EvalJacG = extern "C" fn(
    Index,
    *mut Number,
    Bool,
    Index,
    Index,
    *mut Index,
    *mut Index,
    *mut Number,
    *mut c_void,
) -> Bool;
type EvalH = extern "C" fn(
    Index,
    *mut Number,
    Bool,
    Number,
    Index,
    *mut Number,
    Bool,
    Index,
    *mut Index,
    *mut Index,
    *mut Number,
    *mut c_void,
) -> Bool;

type Intermediate = extern "C" fn(
    Index,
    Index,
    Number,
    Number,
    Number,
    Number,
    Number,
    Number,
    Number,
    Number,
    Index,
    *mut c_void,
) -> Bool;

/// Serialises IPOPT solves (see [`Ipopt`]).
static SOLVE_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[link(name = "ipopt")]
extern "C" {
    fn SetIntermediateCallback(p: *mut c_void, cb: Intermediate) -> Bool;
    fn CreateIpoptProblem(
        n: Index,
        x_l: *mut Number,
        x_u: *mut Number,
        m: Index,
        g_l: *mut Number,
        g_u: *mut Number,
        nele_jac: Index,
        nele_hess: Index,
        index_style: Index,
        eval_f: EvalF,
        eval_g: EvalG,
        eval_grad_f: EvalGradF,
        eval_jac_g: EvalJacG,
        eval_h: EvalH,
    ) -> *mut c_void;
    fn FreeIpoptProblem(p: *mut c_void);
    fn AddIpoptStrOption(p: *mut c_void, key: *const c_char, val: *const c_char) -> Bool;
    fn AddIpoptNumOption(p: *mut c_void, key: *const c_char, val: Number) -> Bool;
    fn AddIpoptIntOption(p: *mut c_void, key: *const c_char, val: c_int) -> Bool;
    fn IpoptSolve(
        p: *mut c_void,
        x: *mut Number,
        g: *mut Number,
        obj: *mut Number,
        mult_g: *mut Number,
        mult_x_l: *mut Number,
        mult_x_u: *mut Number,
        user: *mut c_void,
    ) -> c_int;
}

/// Settings of the IPOPT backend.
#[derive(Clone, Debug, PartialEq)]
pub struct IpoptSettings {
    /// Exact Lagrangian Hessian from the graph (else limited memory).
    pub exact_hessian: bool,
    /// IPOPT's convergence tolerance (`tol`).
    pub tol: f64,
    /// IPOPT's iteration limit (`max_iter`).
    pub max_iter: i32,
}

impl Default for IpoptSettings {
    fn default() -> Self {
        IpoptSettings { exact_hessian: true, tol: 1e-10, max_iter: 500 }
    }
}

/// Everything the callbacks need; lives in a `Box` whose address IPOPT gets as user data.
struct Data {
    ocp: *const Ocp,
    h: usize,
    x0: [f64; NX],
    u_prev: [f64; NU],
    reference: Vec<[f64; 2]>,
    model: Vec<f64>,
    eval: StageEval,
    /// The stage Hessian's buffers (exact Hessian only).
    hess: Option<StageHessEval>,
    /// Unpacked `x_0..x_H`, `u_0..u_{H-1}`.
    x: Vec<f64>,
    u: Vec<f64>,
    jac_rows: Vec<Index>,
    jac_cols: Vec<Index>,
    hess_rows: Vec<Index>,
    hess_cols: Vec<Index>,
    hess_slot: HashMap<(usize, usize), usize>,
    eval_s: f64,
    evaluated_at: Option<Vec<f64>>,
    /// Iterations and the last primal/dual infeasibilities (from the intermediate callback).
    iterations: usize,
    kkt: f64,
}

fn off_u(k: usize) -> usize {
    k * (NX + NU)
}
fn off_x(k: usize) -> usize {
    (k - 1) * (NX + NU) + NU
}

impl Data {
    fn ocp(&self) -> &Ocp {
        // SAFETY: set to a live `Ocp` for the duration of `IpoptSolve` by `Ipopt::solve`.
        unsafe { &*self.ocp }
    }

    fn unpack(&mut self, w: &[f64]) {
        self.x[..NX].copy_from_slice(&self.x0);
        for k in 0..self.h {
            self.u[k * NU..(k + 1) * NU].copy_from_slice(&w[off_u(k)..off_u(k) + NU]);
            self.x[(k + 1) * NX..(k + 2) * NX].copy_from_slice(&w[off_x(k + 1)..off_x(k + 1) + NX]);
        }
    }

    /// Stage values and Jacobians at `w` (cached for the same point).
    fn stages(&mut self, w: &[f64]) {
        if self.evaluated_at.as_deref() == Some(w) {
            return;
        }
        let t = Instant::now();
        self.unpack(w);
        let ocp = self.ocp;
        // SAFETY: as in `ocp()`.
        let ocp = unsafe { &*ocp };
        self.eval.load(&self.x, &self.u, &self.model, self.h);
        self.eval.eval(ocp);
        self.evaluated_at = Some(w.to_vec());
        self.eval_s += t.elapsed().as_secs_f64();
    }
}

/// Row and column indices of a sparse matrix's entries.
type Triplets = (Vec<Index>, Vec<Index>);

/// The sparsity of the constraint Jacobian and of the Lagrangian Hessian's lower triangle (with
/// the slot of each Hessian entry).
fn structure(h: usize) -> (Triplets, Triplets, HashMap<(usize, usize), usize>) {
    let (mut jr, mut jc) = (Vec::new(), Vec::new());
    for k in 0..h {
        for i in 0..NX {
            let row = (k * NX + i) as Index;
            jr.push(row);
            jc.push((off_x(k + 1) + i) as Index);
            if k >= 1 {
                for j in 0..NX {
                    jr.push(row);
                    jc.push((off_x(k) + j) as Index);
                }
            }
            for j in 0..NU {
                jr.push(row);
                jc.push((off_u(k) + j) as Index);
            }
        }
    }
    for k in 0..h {
        let row = (h * NX + k) as Index;
        jr.push(row);
        jc.push((off_u(k) + 1) as Index);
        if k >= 1 {
            jr.push(row);
            jc.push((off_u(k - 1) + 1) as Index);
        }
    }
    // Hessian: per stage the (x_k, u_k) block, plus the input-rate coupling u_k, u_{k-1}
    let mut slots: HashMap<(usize, usize), usize> = HashMap::new();
    let (mut hr, mut hc) = (Vec::new(), Vec::new());
    let mut add = |a: usize, b: usize, hr: &mut Vec<Index>, hc: &mut Vec<Index>| {
        let (r, c) = if a >= b { (a, b) } else { (b, a) };
        let n = slots.len();
        slots.entry((r, c)).or_insert_with(|| {
            hr.push(r as Index);
            hc.push(c as Index);
            n
        });
    };
    for k in 0..h {
        let vars: Vec<usize> = if k == 0 {
            (0..NU).map(|j| off_u(0) + j).collect()
        } else {
            (0..NX).map(|j| off_x(k) + j).chain((0..NU).map(|j| off_u(k) + j)).collect()
        };
        for (ia, &a) in vars.iter().enumerate() {
            for &b in &vars[..=ia] {
                add(a, b, &mut hr, &mut hc);
            }
        }
        if k >= 1 {
            for j in 0..NU {
                add(off_u(k) + j, off_u(k - 1) + j, &mut hr, &mut hc);
            }
        }
    }
    for j in 0..NX {
        add(off_x(h) + j, off_x(h) + j, &mut hr, &mut hc);
    }
    ((jr, jc), (hr, hc), slots)
}

/// IPOPT as an NMPC solver. Solves are serialised process-wide: the sequential MUMPS behind
/// IPOPT keeps global state.
pub struct Ipopt {
    /// The settings it was built with.
    pub settings: IpoptSettings,
    problem: *mut c_void,
    data: Box<Data>,
    w: Vec<f64>,
    mult_g: Vec<f64>,
    plan_x: Vec<f64>,
    plan_u: Vec<f64>,
    initialized: bool,
    n: usize,
    m: usize,
}

// SAFETY: the IPOPT problem behind `problem` is owned by this value alone (created in `new`,
// freed in `drop`) and used only through `&mut self`, and `Data::ocp` points at the OCP of the
// solve in progress only; IPOPT keeps no thread-local state for a problem, so moving the owner
// to another thread is sound.
unsafe impl Send for Ipopt {}

impl Drop for Ipopt {
    fn drop(&mut self) {
        if !self.problem.is_null() {
            // SAFETY: created by CreateIpoptProblem and freed once.
            unsafe { FreeIpoptProblem(self.problem) };
        }
    }
}

fn cstr(s: &str) -> CString {
    CString::new(s).expect("option names have no NUL")
}

impl Ipopt {
    /// The NLP of `ocp` handed to IPOPT (its Jacobian and, with `exact_hessian`, Hessian
    /// structure from the graph).
    pub fn new(ocp: &Ocp, settings: IpoptSettings) -> Result<Self, crate::Error> {
        let h = ocp.horizon();
        let n = h * (NX + NU);
        let m = h * NX + h;
        let lim = ocp.limits();
        let big = 1e20;
        let (mut xl, mut xu) = (vec![-big; n], vec![big; n]);
        for k in 0..h {
            xl[off_u(k)] = lim.duty[0];
            xu[off_u(k)] = lim.duty[1];
            xl[off_u(k) + 1] = -lim.steer;
            xu[off_u(k) + 1] = lim.steer;
        }
        let (mut gl, mut gu) = (vec![0.0; m], vec![0.0; m]);
        for k in 0..h {
            gl[h * NX + k] = -lim.steer_rate * ocp.settings.ts;
            gu[h * NX + k] = lim.steer_rate * ocp.settings.ts;
        }
        let ((jr, jc), (hr, hc), slots) = structure(h);
        let data = Box::new(Data {
            ocp: ocp as *const Ocp,
            h,
            x0: [0.0; NX],
            u_prev: [0.0; NU],
            reference: vec![[0.0; 2]; h],
            model: vec![0.0; ocp.np],
            eval: StageEval::new(ocp),
            hess: if settings.exact_hessian {
                if ocp.hessian != crate::control::ocp::HessianTape::Full {
                    return Err(crate::Error::Unsupported(
                        "IPOPT's exact Hessian needs the OCP's full stage Hessian (Ocp::ensemble_with_hessian)".into(),
                    ));
                }
                Some(StageHessEval::new(ocp).ok_or_else(|| {
                    crate::Error::Unsupported(
                        "IPOPT's exact Hessian needs the OCP's stage Hessian (Ocp::ensemble_with_hessian)"
                            .into(),
                    )
                })?)
            } else {
                None
            },
            x: vec![0.0; (h + 1) * NX],
            u: vec![0.0; h * NU],
            jac_rows: jr,
            jac_cols: jc,
            hess_rows: hr,
            hess_cols: hc,
            hess_slot: slots,
            eval_s: 0.0,
            evaluated_at: None,
            iterations: 0,
            kkt: f64::NAN,
        });
        // SAFETY: the arrays outlive the call (IPOPT copies them); callbacks are `extern "C"`.
        let problem = unsafe {
            CreateIpoptProblem(
                n as Index,
                xl.as_mut_ptr(),
                xu.as_mut_ptr(),
                m as Index,
                gl.as_mut_ptr(),
                gu.as_mut_ptr(),
                data.jac_rows.len() as Index,
                data.hess_rows.len() as Index,
                0,
                eval_f,
                eval_g,
                eval_grad_f,
                eval_jac_g,
                eval_h,
            )
        };
        if problem.is_null() {
            return Err(crate::Error::Failed("IPOPT refused the problem definition".into()));
        }
        // SAFETY: live problem, `extern "C"` callback.
        unsafe { SetIntermediateCallback(problem, intermediate) };
        let mut s = Ipopt {
            settings: settings.clone(),
            problem,
            data,
            w: vec![0.0; n],
            mult_g: vec![0.0; m],
            plan_x: vec![0.0; (h + 1) * NX],
            plan_u: vec![0.0; h * NU],
            initialized: false,
            n,
            m,
        };
        s.option_str("sb", "yes");
        s.option_int("print_level", 0);
        s.option_num("tol", settings.tol);
        s.option_int("max_iter", settings.max_iter);
        // the bounds as stated (IPOPT relaxes them by 1e-8 relative by default, which moves the
        // optimum by as much wherever the steering or its rate saturates)
        s.option_num("bound_relax_factor", 0.0);
        s.option_str(
            "hessian_approximation",
            if settings.exact_hessian { "exact" } else { "limited-memory" },
        );
        Ok(s)
    }

    fn option_str(&mut self, k: &str, v: &str) {
        let (k, v) = (cstr(k), cstr(v));
        // SAFETY: valid C strings, live problem.
        unsafe { AddIpoptStrOption(self.problem, k.as_ptr(), v.as_ptr()) };
    }
    fn option_num(&mut self, k: &str, v: f64) {
        let k = cstr(k);
        // SAFETY: as above.
        unsafe { AddIpoptNumOption(self.problem, k.as_ptr(), v) };
    }
    fn option_int(&mut self, k: &str, v: i32) {
        let k = cstr(k);
        // SAFETY: as above.
        unsafe { AddIpoptIntOption(self.problem, k.as_ptr(), v) };
    }

    fn pack_plan(&mut self) {
        for k in 0..self.data.h {
            self.w[off_u(k)..off_u(k) + NU].copy_from_slice(&self.plan_u[k * NU..(k + 1) * NU]);
            self.w[off_x(k + 1)..off_x(k + 1) + NX].copy_from_slice(&self.plan_x[(k + 1) * NX..(k + 2) * NX]);
        }
    }
}

impl NmpcSolver for Ipopt {
    fn solve(&mut self, ocp: &Ocp, p: &Params<'_>) -> SolveInfo {
        let start = Instant::now();
        let h = ocp.horizon();
        let mut info = SolveInfo { kkt: f64::NAN, ..SolveInfo::start() };
        if !p.is_valid(h) {
            info.status = SolveStatus::InvalidInput;
            return info;
        }
        let d = &mut *self.data;
        d.ocp = ocp as *const Ocp;
        d.x0 = *p.x0;
        d.u_prev = *p.u_prev;
        d.reference[..h].copy_from_slice(&p.reference[..h]);
        d.model.copy_from_slice(p.model);
        d.eval_s = 0.0;
        d.evaluated_at = None;
        d.iterations = 0;
        d.kkt = f64::NAN;
        if !self.initialized {
            // start from the measured state held over the horizon, inputs at the previous input
            for k in 0..=h {
                self.plan_x[k * NX..(k + 1) * NX].copy_from_slice(p.x0);
            }
            for k in 0..h {
                self.plan_u[k * NU..(k + 1) * NU].copy_from_slice(p.u_prev);
            }
            self.initialized = true;
        }
        self.pack_plan();
        let mut obj = 0.0;
        let user = &mut *self.data as *mut Data as *mut c_void;
        // IPOPT's linear solver (sequential MUMPS) keeps global state: one solve at a time
        // per process
        let _guard = SOLVE_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        // SAFETY: buffers sized n and m; `user` points to the boxed data, alive during the call.
        let rc = unsafe {
            IpoptSolve(
                self.problem,
                self.w.as_mut_ptr(),
                std::ptr::null_mut(),
                &mut obj,
                self.mult_g.as_mut_ptr(),
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                user,
            )
        };
        debug_assert_eq!(self.w.len(), self.n);
        debug_assert_eq!(self.mult_g.len(), self.m);
        let d = &mut *self.data;
        d.unpack(&self.w.clone());
        self.plan_x.copy_from_slice(&d.x);
        self.plan_u.copy_from_slice(&d.u);
        info.status = match rc {
            0 | 1 => SolveStatus::Solved,
            -1 | -4 => SolveStatus::MaxIterations,
            -13 => SolveStatus::NonFinite,
            _ => SolveStatus::SolverFailure,
        };
        if !self.w.iter().all(|v| v.is_finite()) {
            info.status = SolveStatus::NonFinite;
        }
        info.objective = ocp.cost(&self.plan_x, &self.plan_u, p.u_prev, p.reference);
        info.iterations = d.iterations;
        info.kkt = d.kkt;
        info.time.eval_s = d.eval_s;
        info.time.total_s = start.elapsed().as_secs_f64();
        info.time.qp_s = (info.time.total_s - info.time.eval_s).max(0.0);
        info
    }

    fn plan(&self) -> (&[f64], &[f64]) {
        (&self.plan_x, &self.plan_u)
    }

    fn shift(&mut self, _ocp: &Ocp, _model: &[f64]) {
        let h = self.data.h;
        self.plan_x.copy_within(NX.., 0);
        self.plan_u.copy_within(NU.., 0);
        let last = [self.plan_u[(h - 2) * NU], self.plan_u[(h - 2) * NU + 1]];
        self.plan_u[(h - 1) * NU..].copy_from_slice(&last);
    }

    fn reset(&mut self) {
        self.initialized = false;
    }

    fn name(&self) -> String {
        format!("ipopt/{}", if self.settings.exact_hessian { "exact" } else { "limited-memory" })
    }
}

// ---- callbacks ---------------------------------------------------------------------------------

/// # Safety
/// `user` is the `Data` passed to `IpoptSolve`; `x` has `n` entries.
unsafe fn ctx<'a>(user: *mut c_void, n: Index, x: *mut Number) -> (&'a mut Data, &'a [f64]) {
    unsafe { (&mut *(user as *mut Data), std::slice::from_raw_parts(x, n as usize)) }
}

/// Records the iteration count and the KKT measure `max(inf_pr, inf_du)`.
extern "C" fn intermediate(
    _alg_mod: Index,
    iter: Index,
    _obj: Number,
    inf_pr: Number,
    inf_du: Number,
    _mu: Number,
    _d_norm: Number,
    _reg: Number,
    _alpha_du: Number,
    _alpha_pr: Number,
    _ls: Index,
    user: *mut c_void,
) -> Bool {
    // SAFETY: IPOPT passes the user data given to IpoptSolve.
    let d = unsafe { &mut *(user as *mut Data) };
    d.iterations = iter.max(0) as usize;
    d.kkt = inf_pr.max(inf_du);
    1
}

/// Copies a sparsity structure into IPOPT's index arrays.
///
/// # Safety
/// `rows` and `cols` point to `nele` writable entries, `nele == src_rows.len() == src_cols.len()`.
unsafe fn write_structure(
    rows: *mut Index,
    cols: *mut Index,
    nele: Index,
    src_rows: &[Index],
    src_cols: &[Index],
) {
    unsafe {
        std::slice::from_raw_parts_mut(rows, nele as usize).copy_from_slice(src_rows);
        std::slice::from_raw_parts_mut(cols, nele as usize).copy_from_slice(src_cols);
    }
}

extern "C" fn eval_f(n: Index, x: *mut Number, _new: Bool, obj: *mut Number, user: *mut c_void) -> Bool {
    // SAFETY: called by IPOPT with our user data and n-vectors.
    let (d, w) = unsafe { ctx(user, n, x) };
    d.unpack(w);
    let j = d.ocp().cost(&d.x, &d.u, &d.u_prev, &d.reference);
    // SAFETY: obj is a valid pointer.
    unsafe { *obj = j };
    j.is_finite() as Bool
}

extern "C" fn eval_grad_f(
    n: Index,
    x: *mut Number,
    _new: Bool,
    grad: *mut Number,
    user: *mut c_void,
) -> Bool {
    // SAFETY: as above.
    let (d, w) = unsafe { ctx(user, n, x) };
    let g = unsafe { std::slice::from_raw_parts_mut(grad, n as usize) };
    d.unpack(w);
    g.fill(0.0);
    let s = &d.ocp().settings;
    let h = d.h;
    for k in 1..=h {
        let wk = s.position_weight(k, h);
        for i in 0..2 {
            g[off_x(k) + i] = 2.0 * wk * (d.x[k * NX + i] - d.reference[k - 1][i]);
        }
    }
    for k in 0..h {
        for i in 0..NU {
            let prev = if k == 0 { d.u_prev[i] } else { d.u[(k - 1) * NU + i] };
            let mut v = 2.0 * s.r[i] * (d.u[k * NU + i] - prev);
            if k + 1 < h {
                v -= 2.0 * s.r[i] * (d.u[(k + 1) * NU + i] - d.u[k * NU + i]);
            }
            g[off_u(k) + i] = v;
        }
    }
    1
}

extern "C" fn eval_g(
    n: Index,
    x: *mut Number,
    _new: Bool,
    m: Index,
    gout: *mut Number,
    user: *mut c_void,
) -> Bool {
    // SAFETY: as above.
    let (d, w) = unsafe { ctx(user, n, x) };
    let g = unsafe { std::slice::from_raw_parts_mut(gout, m as usize) };
    let w = w.to_vec();
    d.stages(&w);
    let h = d.h;
    for k in 0..h {
        for i in 0..NX {
            g[k * NX + i] = d.x[(k + 1) * NX + i] - d.eval.out(i, k);
        }
    }
    for k in 0..h {
        let prev = if k == 0 { d.u_prev[1] } else { d.u[(k - 1) * NU + 1] };
        g[h * NX + k] = d.u[k * NU + 1] - prev;
    }
    g.iter().all(|v| v.is_finite()) as Bool
}

extern "C" fn eval_jac_g(
    n: Index,
    x: *mut Number,
    _new: Bool,
    _m: Index,
    nele: Index,
    rows: *mut Index,
    cols: *mut Index,
    values: *mut Number,
    user: *mut c_void,
) -> Bool {
    // SAFETY: user data is ours; arrays have nele entries.
    let d = unsafe { &mut *(user as *mut Data) };
    if values.is_null() {
        // SAFETY: IPOPT asks for the structure with arrays of nele entries.
        unsafe { write_structure(rows, cols, nele, &d.jac_rows, &d.jac_cols) };
        return 1;
    }
    let w = unsafe { std::slice::from_raw_parts(x, n as usize) }.to_vec();
    let v = unsafe { std::slice::from_raw_parts_mut(values, nele as usize) };
    d.stages(&w);
    let h = d.h;
    let mut e = 0;
    for k in 0..h {
        for i in 0..NX {
            v[e] = 1.0;
            e += 1;
            if k >= 1 {
                for j in 0..NX {
                    v[e] = -d.eval.out(NX + i * NX + j, k);
                    e += 1;
                }
            }
            for j in 0..NU {
                v[e] = -d.eval.out(NX + NX * NX + i * NU + j, k);
                e += 1;
            }
        }
    }
    for k in 0..h {
        v[e] = 1.0;
        e += 1;
        if k >= 1 {
            v[e] = -1.0;
            e += 1;
        }
    }
    1
}

extern "C" fn eval_h(
    n: Index,
    x: *mut Number,
    _new_x: Bool,
    sigma: Number,
    m: Index,
    lambda: *mut Number,
    _new_l: Bool,
    nele: Index,
    rows: *mut Index,
    cols: *mut Index,
    values: *mut Number,
    user: *mut c_void,
) -> Bool {
    // SAFETY: as above.
    let d = unsafe { &mut *(user as *mut Data) };
    if values.is_null() {
        // SAFETY: as above.
        unsafe { write_structure(rows, cols, nele, &d.hess_rows, &d.hess_cols) };
        return 1;
    }
    let w = unsafe { std::slice::from_raw_parts(x, n as usize) }.to_vec();
    let lam = unsafe { std::slice::from_raw_parts(lambda, m as usize) };
    let v = unsafe { std::slice::from_raw_parts_mut(values, nele as usize) };
    v.fill(0.0);
    let t = Instant::now();
    d.unpack(&w);
    let h = d.h;
    // dynamics: g_k = x_{k+1} - F_k, so the multipliers enter as -lambda
    let ocp = d.ocp;
    // SAFETY: as in `Data::ocp`.
    let ocp = unsafe { &*ocp };
    let Some(he) = d.hess.as_mut() else { return 0 };
    he.eval(ocp, (&d.x, &d.u, &d.model), lam, NX, -1.0, h);
    let he = &*he;
    let var = |k: usize, a: usize| if a < NX { off_x(k) + a } else { off_u(k) + a - NX };
    for k in 0..h {
        for a in 0..NX + NU {
            for b in 0..=a {
                let val = he.get(a, b, k);
                if k == 0 && (a < NX || b < NX) {
                    continue; // x_0 is fixed
                }
                let (r, c) = (var(k, a), var(k, b));
                let key = if r >= c { (r, c) } else { (c, r) };
                v[d.hess_slot[&key]] += val;
            }
        }
    }
    // the cost
    let s = &ocp.settings;
    for k in 1..=h {
        let wk = s.position_weight(k, h);
        for i in 0..2 {
            v[d.hess_slot[&(off_x(k) + i, off_x(k) + i)]] += sigma * 2.0 * wk;
        }
    }
    for k in 0..h {
        for i in 0..NU {
            let diag = if k + 1 < h { 4.0 } else { 2.0 };
            v[d.hess_slot[&(off_u(k) + i, off_u(k) + i)]] += sigma * diag * s.r[i];
            if k >= 1 {
                v[d.hess_slot[&(off_u(k) + i, off_u(k - 1) + i)]] -= sigma * 2.0 * s.r[i];
            }
        }
    }
    d.eval_s += t.elapsed().as_secs_f64();
    v.iter().all(|x| x.is_finite()) as Bool
}
