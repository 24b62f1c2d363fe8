//! `glassbox._glassbox`: the native half of the Python package.
//!
//! Thin by design: every number is computed by the `glassbox` crate, as the CLI computes it. This
//! module converts arrays at the edge (the buffer protocol in, flat lists out; the Python half,
//! `python/glassbox/__init__.py`, shapes them into numpy arrays), maps the library's errors to
//! Python exceptions that name the argument or field, and releases the GIL while it solves or
//! simulates. It reads numpy arrays through the buffer protocol (CPython >= 3.11's limited API)
//! rather than the `numpy` crate: one dependency less to build, and the format check (`float64`,
//! C-contiguous) gives the clear error the package promises.

use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::solver::{NmpcSolver, Params};
use glassbox::specialist::tier::{load_tier, SpecialistSet, Tier};
use glassbox::vehicle::{CarParams, NU, NV, NX, NZ};
use pyo3::buffer::PyBuffer;
use pyo3::exceptions::{PyFileNotFoundError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::path::{Path, PathBuf};

/// A library error as the Python exception a user expects: a missing file or folder is
/// `FileNotFoundError`, a bad value or malformed file `ValueError`, anything else `RuntimeError`.
fn to_py(e: glassbox::Error) -> PyErr {
    use glassbox::Error as E;
    let text = e.to_string();
    match e {
        E::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(text)
        }
        E::Invalid { ref message, .. } if message.contains("not found") => PyFileNotFoundError::new_err(text),
        E::Setting { .. }
        | E::UnknownName { .. }
        | E::Mismatch { .. }
        | E::Parse { .. }
        | E::Invalid { .. }
        | E::Unsupported(_) => PyValueError::new_err(text),
        _ => PyRuntimeError::new_err(text),
    }
}

/// Runs `f`, turning a Rust panic (a bug) into a `RuntimeError` that `except Exception` catches,
/// instead of PyO3's `PanicException` (a `BaseException`): no input crashes through the boundary.
fn no_panic<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let what = glassbox::util::panic_message(&*panic).unwrap_or("unknown");
        Err(PyRuntimeError::new_err(format!("internal error in glassbox (a bug; please report it): {what}")))
    })
}

/// Reads a float64 array argument `name` of `shape` (`None`: any length on that axis) into a
/// vector, with an error naming the argument for a wrong dtype or shape. A C-contiguous float64
/// array is read through the buffer protocol; anything else numeric (a list, an int array, a
/// strided view) is converted by `numpy.ascontiguousarray` first, so the Python side need not.
fn read_array(
    arg: &Bound<'_, PyAny>,
    name: &str,
    shape: &[Option<usize>],
) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let buf: PyBuffer<f64> = match PyBuffer::get(arg) {
        Ok(b) if b.is_c_contiguous() => b,
        _ => return read_array(&as_float64(arg, name)?, name, shape),
    };
    let got = buf.shape().to_vec();
    let fits = got.len() == shape.len() && got.iter().zip(shape).all(|(g, s)| s.is_none_or(|s| s == *g));
    if !fits {
        let want: Vec<String> = shape.iter().map(|s| s.map_or("n".to_string(), |v| v.to_string())).collect();
        return Err(PyValueError::new_err(format!(
            "{name}: expected shape ({}), got {got:?}",
            want.join(", ")
        )));
    }
    let v = buf.to_vec(arg.py())?;
    Ok((v, got))
}

/// `arg` as a C-contiguous float64 numpy array, if it is numeric (float, int or unsigned dtype;
/// not bool, complex, strings or objects), else a `ValueError` naming the argument.
fn as_float64<'py>(arg: &Bound<'py, PyAny>, name: &str) -> PyResult<Bound<'py, PyAny>> {
    let np = arg.py().import("numpy")?;
    let bad = |what: String| {
        PyValueError::new_err(format!(
            "{name}: expected a float64 array (numpy.asarray(..., dtype=float)), got {what}"
        ))
    };
    let arr = np.call_method1("asarray", (arg,)).map_err(|e| bad(e.to_string()))?;
    let dtype = arr.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        return Err(bad(format!("dtype {dtype}")));
    }
    let f64_dtype = np.getattr("float64")?;
    np.call_method1("ascontiguousarray", (arr, f64_dtype))
}

/// Writes `v` into the float64 array `out` of exactly its length (the caller made it).
fn write_array(py: Python<'_>, out: &Bound<'_, PyAny>, name: &str, v: &[f64]) -> PyResult<()> {
    let buf: PyBuffer<f64> = PyBuffer::get(out)
        .map_err(|_| PyValueError::new_err(format!("{name}: expected a writable float64 array")))?;
    buf.copy_from_slice(py, v)
        .map_err(|e| PyValueError::new_err(format!("{name}: expected {} writable float64s: {e}", v.len())))
}

/// Blend weights on the simplex (each >= 0, sum 1 within 1e-9), or a `ValueError` naming them.
fn check_simplex(w: &[f64]) -> PyResult<()> {
    let sum: f64 = w.iter().sum();
    if w.iter().any(|v| *v < 0.0) || (sum - 1.0).abs() > 1e-9 {
        return Err(PyValueError::new_err(format!(
            "weights: expected a point of the simplex (each >= 0, sum 1), got sum {sum} and min {}",
            w.iter().cloned().fold(f64::INFINITY, f64::min)
        )));
    }
    Ok(())
}

/// A vector argument of length `n`, finite.
fn read_vector(arg: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<f64>> {
    let (v, _) = read_array(arg, name, &[Some(n)])?;
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!("{name}[{i}] = {}: expected a finite value", v[i])));
    }
    Ok(v)
}

/// A measurement `name` of `n` values: non-finite ones pass (a sensor fault the controller
/// handles with its fallback); the length and type are checked.
fn read_measurement(arg: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; NX]> {
    let (v, _) = read_array(arg, name, &[Some(NX)])?;
    Ok(v.try_into().expect("sized by read_array"))
}

fn parse_tier(tier: &str) -> PyResult<Tier> {
    Tier::parse(tier).map_err(|e| PyValueError::new_err(format!("tier: {e}")))
}

fn car(name: &str) -> PyResult<CarParams> {
    CarParams::by_name(name).map_err(|e| PyValueError::new_err(format!("car: {e}")))
}

/// A specialist library: the 8 frozen regime specialists, their regimes, and their values and
/// Jacobians at points `z = (vx, vy, omega, D, delta)`.
#[pyclass(module = "glassbox._glassbox", frozen)]
struct Library {
    set: SpecialistSet,
    auditor: std::sync::Mutex<glassbox::audit::Auditor>,
    path: PathBuf,
}

#[pymethods]
impl Library {
    /// Loads the library folder `path` (its `library.json`, manifests and weights) as `tier`'s
    /// specialists for `car`.
    #[staticmethod]
    #[pyo3(signature = (path, car = "orca", tier = "3b"))]
    fn load(path: PathBuf, car: &str, tier: &str) -> PyResult<Self> {
        let params = self::car(car)?;
        let tier = parse_tier(tier)?;
        if !path.is_dir() {
            return Err(PyFileNotFoundError::new_err(format!(
                "path: {}: library folder not found (it should hold library.json)",
                path.display()
            )));
        }
        let set = load_tier(&params, tier, &path).map_err(to_py)?;
        let auditor = glassbox::audit::Auditor::new(params, &set.refs()).map_err(to_py)?;
        Ok(Library { set, auditor: std::sync::Mutex::new(auditor), path })
    }

    /// The folder it was loaded from.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// The tier's name (`1`, `2`, `3a`, `3b`).
    #[getter]
    fn tier(&self) -> &'static str {
        self.set.tier.name()
    }

    /// Each specialist's regime as `(mu, mass, drag)` scales, in weight order.
    #[getter]
    fn regimes(&self) -> Vec<(f64, f64, f64)> {
        self.set.regimes.iter().map(|r| (r.mu, r.mass, r.drag)).collect()
    }

    fn __len__(&self) -> usize {
        self.set.regimes.len()
    }

    /// The audit of the blend `weights` at `z` as JSON (what `glassbox audit --z` prints: the
    /// blend's value and Jacobian, each specialist's value and contribution `w_i dPsi_i/dz`, and
    /// the relative error of their sum).
    fn _audit(&self, z: &Bound<'_, PyAny>, weights: &Bound<'_, PyAny>) -> PyResult<String> {
        let z: [f64; NZ] = read_vector(z, "z", NZ)?.try_into().expect("sized");
        let n = self.set.regimes.len();
        let w = read_vector(weights, "weights", n)?;
        check_simplex(&w)?;
        let audit = self.auditor.lock().unwrap_or_else(|p| p.into_inner()).at(&z, &w);
        serde_json::to_string(&audit).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    fn __repr__(&self) -> String {
        format!(
            "Library('{}', tier={}, specialists={})",
            self.path.display(),
            self.set.tier.name(),
            self.set.regimes.len()
        )
    }

    /// `_evaluate(Z)` for `Z` of shape `(n, 5)`: flat values `(n, N, 3)` and Jacobians
    /// `(n, N, 3, 5)`, from the audit's tape (the graph the solver differentiates).
    fn _evaluate(&self, py: Python<'_>, z: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, Vec<f64>, usize)> {
        let (z, shape) = read_array(z, "Z", &[None, Some(NZ)])?;
        if let Some(i) = z.iter().position(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "Z[{}, {}] = {}: expected finite values",
                i / NZ,
                i % NZ,
                z[i]
            )));
        }
        let n = self.set.regimes.len();
        let rows = shape[0];
        let auditor = &self.auditor;
        py.allow_threads(|| {
            let mut a = auditor.lock().unwrap_or_else(|p| p.into_inner());
            let mut values = Vec::with_capacity(rows * n * NV);
            let mut jac = Vec::with_capacity(rows * n * NV * NZ);
            for r in 0..rows {
                let zi: [f64; NZ] = std::array::from_fn(|c| z[r * NZ + c]);
                let (v, j) = a.specialists_at(&zi);
                values.extend(v.iter().flatten());
                jac.extend(j.iter().flatten().flatten());
            }
            Ok((values, jac, n))
        })
    }
}

/// A track: its centre line, width and length.
#[pyclass(module = "glassbox._glassbox", frozen)]
struct Track {
    track: glassbox::track::Track,
}

#[pymethods]
impl Track {
    /// Loads `builtin`, a folder with `<name>_center.txt` (ETHZ format), such a file, or a CSV of
    /// `x,y[,width]` rows.
    #[staticmethod]
    fn load(path: &str) -> PyResult<Self> {
        if path != "builtin" && !Path::new(path).exists() {
            return Err(PyFileNotFoundError::new_err(format!("path: {path}: no such file or folder")));
        }
        Ok(Track { track: glassbox::track::Track::load(path).map_err(to_py)? })
    }

    /// The built-in 1:43 circuit (no data files needed).
    #[staticmethod]
    fn builtin() -> Self {
        Track { track: glassbox::track::Track::builtin() }
    }

    #[getter]
    fn name(&self) -> String {
        self.track.name().to_string()
    }

    /// Length of the closed centre line, m.
    #[getter]
    fn length(&self) -> f64 {
        self.track.length()
    }

    /// Mean width between the borders, m (`None` when the files give none).
    #[getter]
    fn width(&self) -> Option<f64> {
        self.track.width()
    }

    /// The centre points as read, flat `(x, y)` pairs.
    fn _points(&self) -> Vec<f64> {
        self.track.points().iter().flatten().copied().collect()
    }

    /// The reference the NMPC tracks from arc length `s` at speed `v_ref`: `horizon` points, flat.
    #[pyo3(signature = (s, v_ref, horizon = 15, ts = 0.02))]
    fn _reference(&self, s: f64, v_ref: f64, horizon: usize, ts: f64) -> PyResult<Vec<f64>> {
        if !(s.is_finite() && v_ref.is_finite() && v_ref > 0.0 && ts.is_finite() && ts > 0.0) {
            return Err(PyValueError::new_err(format!(
                "s = {s}, v_ref = {v_ref}, ts = {ts}: expected finite values, v_ref and ts positive"
            )));
        }
        let mut r = vec![[0.0; 2]; horizon];
        self.track.reference_into(s, v_ref, ts, &mut r);
        Ok(r.into_iter().flatten().collect())
    }

    /// The centre-line point at arc length `s` (periodic).
    fn position(&self, s: f64) -> (f64, f64) {
        let p = self.track.position(s);
        (p[0], p[1])
    }

    /// Arc length of the centre-line point nearest to `(x, y)`.
    fn project(&self, x: f64, y: f64) -> f64 {
        self.track.project([x, y], None).s
    }

    /// The offline racing line of `car` at `regime` (`mu=..,mass=..,drag=..`), the settings a
    /// JSON object of `RacingLineSettings` fields over the car's defaults (unknown names
    /// refused): the points flat, `(s, x, y, psi, kappa, v, t, offset)` each, and the line's
    /// figures as JSON (`glassbox track line`'s `info`).
    #[pyo3(signature = (car = "orca", regime = "mu=1", settings_json = "{}"))]
    fn _racing_line(&self, car: &str, regime: &str, settings_json: &str) -> PyResult<(Vec<f64>, String)> {
        use glassbox::track::raceline::{RacingLine, RacingLineSettings};
        let car = glassbox::vehicle::CarParams::by_name(car).map_err(to_py)?;
        let regime = glassbox::vehicle::Regime::parse(regime).map_err(to_py)?;
        let given: serde_json::Map<String, serde_json::Value> = serde_json::from_str(settings_json)
            .map_err(|e| PyValueError::new_err(format!("options: {e}")))?;
        let mut merged = serde_json::to_value(RacingLineSettings::for_car(&car))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        if let serde_json::Value::Object(m) = &mut merged {
            m.extend(given);
        }
        let settings: RacingLineSettings = parse_options(&merged.to_string())?;
        let line = RacingLine::plan(&self.track, &car, &regime, &settings).map_err(to_py)?;
        let flat =
            line.points.iter().flat_map(|p| [p.s, p.x, p.y, p.psi, p.kappa, p.v, p.t, p.offset]).collect();
        let info = serde_json::to_string(&line.info).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok((flat, info))
    }

    fn __repr__(&self) -> String {
        format!("Track('{}', length={:.3} m)", self.track.name(), self.track.length())
    }
}

/// The NMPC: an OCP (physics or the ensemble of a library) and its solver, allocated once.
#[pyclass(module = "glassbox._glassbox")]
struct Nmpc {
    ocp: Ocp,
    /// The native solver (SQP or RTI on either QP backend).
    solver: Box<dyn NmpcSolver + Send + Sync>,
    np: usize,
    model: String,
    /// The last solve's plan, states `(H + 1) x 6` and inputs `H x 2` (allocated once).
    xp: Vec<f64>,
    up: Vec<f64>,
}

/// One solve warm started from the plan, the plan copied into `xp` and `up`, then shifted for the
/// next call: `_solve`'s work, and what the binding benchmark times inside Rust.
fn solve_and_shift(
    ocp: &Ocp,
    s: &mut (dyn NmpcSolver + Send + Sync),
    i: &Instance,
    xp: &mut [f64],
    up: &mut [f64],
) -> glassbox::control::solver::SolveInfo {
    let params = Params { x0: &i.x0, u_prev: &i.u_prev, reference: &i.reference, model: &i.p };
    let info = s.solve(ocp, &params);
    let (x, u) = s.plan();
    xp.copy_from_slice(x);
    up.copy_from_slice(u);
    s.shift(ocp, &i.p);
    info
}

/// One solve's arguments, read and checked.
struct Instance {
    x0: [f64; NX],
    u_prev: [f64; NU],
    reference: Vec<[f64; 2]>,
    p: Vec<f64>,
}

impl Nmpc {
    /// Reads `_solve`'s arguments; the errors name the argument.
    fn instance(
        &self,
        x0: &Bound<'_, PyAny>,
        u_prev: &Bound<'_, PyAny>,
        reference: &Bound<'_, PyAny>,
        params: &Bound<'_, PyAny>,
    ) -> PyResult<Instance> {
        let h = self.ocp.horizon();
        let x0: [f64; NX] = read_vector(x0, "x0", NX)?.try_into().expect("sized");
        let u_prev: [f64; NU] = read_vector(u_prev, "u_prev", NU)?.try_into().expect("sized");
        let (r, _) = read_array(reference, "reference", &[Some(h), Some(2)])?;
        if let Some(i) = r.iter().position(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "reference[{}, {}] = {}: expected finite values",
                i / 2,
                i % 2,
                r[i]
            )));
        }
        let name = if self.model == "physics" { "regime" } else { "weights" };
        let p = read_vector(params, name, self.np)?;
        if self.model == "ensemble" {
            check_simplex(&p)?;
        }
        let reference: Vec<[f64; 2]> = r.chunks(2).map(|c| [c[0], c[1]]).collect();
        Ok(Instance { x0, u_prev, reference, p })
    }
}

#[pymethods]
impl Nmpc {
    /// `model`: `physics` (parameters: the regime scales `(mu, mass, drag)`) or `ensemble` (the
    /// blend of `library`'s specialists; parameters: their weights). `solver`: `sqp` or `rti`;
    /// `qp`: `riccati`, `condensed`, `active-set` or `clarabel`.
    #[new]
    #[pyo3(signature = (car = "orca", model = "physics", library = None, solver = "sqp", qp = "riccati"))]
    fn new(car: &str, model: &str, library: Option<&Library>, solver: &str, qp: &str) -> PyResult<Self> {
        let params = self::car(car)?;
        if solver != "sqp" && solver != "rti" {
            return Err(PyValueError::new_err(format!(
                "solver: `{solver}` (valid from Python: sqp, rti; IPOPT is the CLI's `ipopt` feature)"
            )));
        }
        let spec = glassbox::control::factory::SolverSpec::parse(solver, qp)
            .map_err(|e| PyValueError::new_err(format!("qp: {e}")))?;
        let ocp = match (model, library) {
            ("physics", _) => Ocp::physics(params, OcpSettings::default()).map_err(to_py)?,
            ("ensemble", Some(lib)) => spec.ensemble_ocp(params, &lib.set.refs()).map_err(to_py)?,
            ("ensemble", None) => {
                return Err(PyValueError::new_err("library: model `ensemble` needs a Library"))
            }
            (other, _) => {
                return Err(PyValueError::new_err(format!("model: `{other}` (valid: physics, ensemble)")))
            }
        };
        let solver = spec.build_native(&ocp).map_err(to_py)?;
        let h = ocp.horizon();
        Ok(Nmpc {
            np: ocp.np,
            model: model.to_string(),
            ocp,
            solver,
            xp: vec![0.0; (h + 1) * NX],
            up: vec![0.0; h * NU],
        })
    }

    /// Shooting stages `H`.
    #[getter]
    fn horizon(&self) -> usize {
        self.ocp.horizon()
    }

    /// Model parameters the solve takes (3 for physics, the number of specialists for an
    /// ensemble).
    #[getter]
    fn n_params(&self) -> usize {
        self.np
    }

    /// `physics` or `ensemble`.
    #[getter]
    fn model(&self) -> String {
        self.model.clone()
    }

    /// One solve, warm started from the last plan; the GIL is released while it runs. The plan
    /// is written into `x_plan` (`(H + 1) x 6`) and `u_plan` (`H x 2`), float64 arrays the caller
    /// made. Returns `(status, iterations, time_s, objective, kkt)`.
    #[allow(clippy::too_many_arguments)]
    fn _solve(
        &mut self,
        py: Python<'_>,
        x0: &Bound<'_, PyAny>,
        u_prev: &Bound<'_, PyAny>,
        reference: &Bound<'_, PyAny>,
        params: &Bound<'_, PyAny>,
        x_plan: &Bound<'_, PyAny>,
        u_plan: &Bound<'_, PyAny>,
    ) -> PyResult<(&'static str, usize, f64, f64, f64)> {
        let inst = self.instance(x0, u_prev, reference, params)?;
        let Nmpc { ocp, solver, xp, up, .. } = self;
        let info = py.allow_threads(|| solve_and_shift(ocp, solver.as_mut(), &inst, xp, up));
        write_array(py, x_plan, "x_plan", &self.xp)?;
        write_array(py, u_plan, "u_plan", &self.up)?;
        Ok((info.status.as_str(), info.iterations, info.time.total_s, info.objective, info.kkt))
    }

    /// The binding benchmark's Rust side: `runs` solves of the same instance timed inside Rust
    /// (each warm started, its plan copied out and shifted as `_solve` does), seconds per solve.
    fn _time_solves(
        &mut self,
        py: Python<'_>,
        x0: &Bound<'_, PyAny>,
        u_prev: &Bound<'_, PyAny>,
        reference: &Bound<'_, PyAny>,
        params: &Bound<'_, PyAny>,
        runs: usize,
    ) -> PyResult<Vec<f64>> {
        let inst = self.instance(x0, u_prev, reference, params)?;
        let Nmpc { ocp, solver, xp, up, .. } = self;
        Ok(py.allow_threads(|| {
            let s = solver.as_mut();
            (0..runs)
                .map(|_| {
                    let t = std::time::Instant::now();
                    let _ = solve_and_shift(ocp, s, &inst, xp, up);
                    t.elapsed().as_secs_f64()
                })
                .collect()
        }))
    }

    /// The OCP's stage at `(x, u)` with parameters `params`, from the tape the solver
    /// evaluates: `F` (6), `A = dF/dx` (36, row-major) and `B = dF/du` (12, row-major).
    fn _stage(
        &self,
        x: &Bound<'_, PyAny>,
        u: &Bound<'_, PyAny>,
        params: &Bound<'_, PyAny>,
    ) -> PyResult<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let mut input = read_vector(x, "x", NX)?;
        input.extend(read_vector(u, "u", NU)?);
        input.extend(read_vector(params, "params", self.np)?);
        let f = &self.ocp.stage;
        let mut out = vec![0.0; f.n_outputs()];
        f.eval_full(&input, &mut out, &mut f.workspace())
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let b = out.split_off(NX + NX * NX);
        let a = out.split_off(NX);
        Ok((out, a, b))
    }

    /// Forgets the warm start.
    fn reset(&mut self) {
        self.solver.reset();
    }
}

/// The controller `glassbox simulate` drives ([`glassbox::driver::Driver`]), built from settings
/// JSON (an experiment's fields, or a `run.json`): per sample `_step` on the critical path, then
/// `prepare` while the car moves. Behind a lock, so that the GIL can be released while it solves.
#[pyclass(module = "glassbox._glassbox", frozen)]
struct Controller {
    inner: std::sync::Mutex<ControllerState>,
}

struct ControllerState {
    driver: glassbox::driver::Driver<glassbox::control::factory::BoxedSolver>,
    track: glassbox::track::Track,
    /// The wall time of the last step inside Rust, s (the binding's overhead is the rest).
    last_step_s: f64,
}

/// What `_step` returns: `((u, status, fallback, solved, latency_s, governor), (belief, grip,
/// active), (iterations, qp_iterations, solve_s, cross_track, s), (novelty, unexplained, beyond,
/// beyond_grip, v_ref))`.
type ReportTuple = (
    ([f64; 2], &'static str, bool, bool, f64, &'static str),
    ([f64; 3], f64, usize),
    (usize, usize, f64, f64, f64),
    (f64, bool, [f64; 3], f64, f64),
);

fn report_tuple(d: &glassbox::driver::DriverReport) -> ReportTuple {
    let c = &d.command;
    (
        (c.u, c.status.as_str(), c.fallback, d.solved, d.latency_s, d.governor.as_str()),
        (d.belief, d.belief_grip, d.active),
        (c.info.iterations, c.info.qp_iterations, c.info.time.total_s, c.cross_track, c.s),
        (d.novelty.statistic, d.novelty.unexplained, d.novelty.beyond, d.novelty.beyond_grip, d.v_ref),
    )
}

impl Controller {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, ControllerState>> {
        self.inner
            .lock()
            .map_err(|_| PyRuntimeError::new_err("the controller failed earlier and is unusable"))
    }
}

fn regime(name: &str, v: (f64, f64, f64)) -> PyResult<glassbox::vehicle::Regime> {
    let (mu, mass, drag) = v;
    if ![mu, mass, drag].iter().all(|v| v.is_finite() && *v > 0.0) {
        return Err(PyValueError::new_err(format!(
            "{name} = {v:?}: expected finite positive (mu, mass, drag)"
        )));
    }
    Ok(glassbox::vehicle::Regime { mu, mass, drag })
}

#[pymethods]
impl Controller {
    /// `settings_json`: an experiment's fields (`glassbox simulate`'s, unknown names refused) or
    /// a whole `run.json` (`run` names its run); builds the controller as `simulate` does. The
    /// GIL is released while it builds (an ensemble controller's warm-up drives 4 s).
    #[new]
    #[pyo3(signature = (settings_json, run = None))]
    fn new(py: Python<'_>, settings_json: &str, run: Option<&str>) -> PyResult<Self> {
        py.allow_threads(|| {
            no_panic(|| {
                let (spec, initial) =
                    glassbox::experiments::scenario::controller_config(settings_json, run).map_err(to_py)?;
                let p = spec.prepare(&[spec.controller]).map_err(to_py)?;
                let driver = p.controller(initial.as_deref()).map_err(to_py)?;
                let state = ControllerState { driver, track: p.track, last_step_s: f64::NAN };
                Ok(Controller { inner: std::sync::Mutex::new(state) })
            })
        })
    }

    /// One sample at time `t` with the measurement `y` (6) (and `y_governor`, the Governor's,
    /// when it differs); the GIL is released while it solves.
    #[pyo3(signature = (t, y, y_governor = None))]
    fn _step(
        &self,
        py: Python<'_>,
        t: f64,
        y: &Bound<'_, PyAny>,
        y_governor: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<ReportTuple> {
        if !t.is_finite() {
            return Err(PyValueError::new_err(format!("t = {t}: expected a finite time")));
        }
        let yc = read_measurement(y, "y")?;
        let yg = match y_governor {
            Some(g) => read_measurement(g, "y_governor")?,
            None => yc,
        };
        let mut st = self.lock()?;
        let st = &mut *st;
        py.allow_threads(|| {
            no_panic(|| {
                let start = std::time::Instant::now();
                let d = st.driver.step_with(t, &st.track, &yc, &yg);
                st.last_step_s = start.elapsed().as_secs_f64();
                Ok(report_tuple(&d))
            })
        })
    }

    /// The preparation after the command went out, while the car moves.
    fn prepare(&self) -> PyResult<()> {
        no_panic(|| {
            self.lock()?.driver.prepare();
            Ok(())
        })
    }

    /// Tells the oracle the plant's regime `(mu, mass, drag)` over the last sample, now and over
    /// the next (ignored by the other controllers).
    fn tell_regime(
        &self,
        last: (f64, f64, f64),
        now: (f64, f64, f64),
        next: (f64, f64, f64),
    ) -> PyResult<()> {
        let told = glassbox::driver::Told {
            last: regime("last", last)?,
            now: regime("now", now)?,
            next: regime("next", next)?,
        };
        self.lock()?.driver.tell_regime(told);
        Ok(())
    }

    /// Makes the next solve fail (an injected fault).
    fn inject_solver_failure(&self) -> PyResult<()> {
        self.lock()?.driver.inject_solver_failure();
        Ok(())
    }

    /// The blend weights of the last solve (empty without an ensemble).
    #[getter]
    fn weights(&self) -> PyResult<Vec<f64>> {
        Ok(self.lock()?.driver.weights().to_vec())
    }

    /// The Governor's excitation after the last preparation: `(rank, condition)`.
    #[getter]
    fn excitation(&self) -> PyResult<(usize, f64)> {
        Ok(self.lock()?.driver.excitation())
    }

    /// The wall time of the last step inside Rust, s.
    #[getter]
    fn last_step_s(&self) -> PyResult<f64> {
        Ok(self.lock()?.last_step_s)
    }
}

/// The simulator's plant of the experiment a controller was built from ([`glassbox::simulation::Plant`]):
/// its regime schedule, sensors (noise, faults), wheels (latency) and integrator.
#[pyclass(module = "glassbox._glassbox", frozen)]
struct Plant {
    inner: std::sync::Mutex<glassbox::simulation::Plant>,
}

impl Plant {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, glassbox::simulation::Plant>> {
        self.inner.lock().map_err(|_| PyRuntimeError::new_err("the plant failed earlier and is unusable"))
    }
}

#[pymethods]
impl Plant {
    /// The plant of `settings_json` (as the controller's) for `controller`.
    #[new]
    #[pyo3(signature = (settings_json, controller, run = None))]
    fn new(settings_json: &str, controller: &Controller, run: Option<&str>) -> PyResult<Self> {
        let (spec, _) =
            glassbox::experiments::scenario::controller_config(settings_json, run).map_err(to_py)?;
        let p = spec.prepare(&[]).map_err(to_py)?;
        let plant = p.plant(&controller.lock()?.driver);
        Ok(Plant { inner: std::sync::Mutex::new(plant) })
    }

    /// The sample's start: the sensors' reading `(controller's, Governor's, fail_solve)`.
    fn measure(&self) -> PyResult<([f64; NX], [f64; NX], bool)> {
        let m = no_panic(|| Ok(self.lock()?.measure()))?;
        Ok((m.controller, m.governor, m.fail_solve))
    }

    /// What the oracle is told now: the regimes `(mu, mass, drag)` over the last sample, now, next.
    fn told(&self) -> PyResult<([f64; 3], [f64; 3], [f64; 3])> {
        let t = self.lock()?.told();
        let v = |r: glassbox::vehicle::Regime| [r.mu, r.mass, r.drag];
        Ok((v(t.last), v(t.now), v(t.next)))
    }

    /// The command `u` (2), sent now, reaches the wheels `latency_s` later.
    fn actuate(&self, u: &Bound<'_, PyAny>, latency_s: f64) -> PyResult<()> {
        let u: [f64; NU] = read_vector(u, "u", NU)?.try_into().expect("sized");
        if !(latency_s.is_finite() && latency_s >= 0.0) {
            return Err(PyValueError::new_err(format!(
                "latency_s = {latency_s}: expected a finite latency >= 0"
            )));
        }
        self.lock()?.actuate(&u, latency_s);
        Ok(())
    }

    /// The sample's end: the plant moves; returns the true state at the sample's start.
    fn advance(&self) -> PyResult<[f64; NX]> {
        no_panic(|| Ok(self.lock()?.advance().x))
    }

    /// The current sample's time, s.
    #[getter]
    fn time(&self) -> PyResult<f64> {
        Ok(self.lock()?.time())
    }

    /// The true state.
    #[getter]
    fn state(&self) -> PyResult<[f64; NX]> {
        Ok(*self.lock()?.state())
    }
}

/// Keyword options (a JSON object) as the spec `T`; a `ValueError` that names the option whose
/// value does not fit (each option is tried alone against the defaults to find it).
fn parse_options<T: serde::de::DeserializeOwned>(json: &str) -> PyResult<T> {
    serde_json::from_str(json).map_err(|e| {
        let culprit =
            serde_json::from_str::<serde_json::Map<String, serde_json::Value>>(json).ok().and_then(|m| {
                m.into_iter().find(|(k, v)| {
                    let one = serde_json::Value::Object([(k.clone(), v.clone())].into_iter().collect());
                    serde_json::from_value::<T>(one).is_err()
                })
            });
        match culprit {
            Some((k, v)) if !e.to_string().starts_with("unknown field") => PyValueError::new_err(format!(
                "{k} = {v}: {}",
                e.to_string().split(" at line").next().unwrap_or("")
            )),
            _ => PyValueError::new_err(format!("options: {e}")),
        }
    })
}

/// `_simulate(options_json)`: one closed-loop experiment as `glassbox simulate` runs it, the
/// options the CLI's (its `ExperimentSpec`, unknown names refused). Returns the summary as JSON
/// and the samples as CSV text (the CLI's formatters), with or without the wall-clock fields.
#[pyfunction]
#[pyo3(signature = (options_json, timings = true, line = None))]
fn _simulate(
    py: Python<'_>,
    options_json: &str,
    timings: bool,
    line: Option<PathBuf>,
) -> PyResult<(String, String)> {
    let (spec, _) = glassbox::experiments::scenario::controller_config(options_json, None).map_err(to_py)?;
    py.allow_threads(move || {
        no_panic(|| {
            let p = spec.prepare(&[spec.controller]).map_err(to_py)?;
            // a racing line to compare with, checked before the run (`glassbox simulate --line`)
            let line = line.map(|dir| p.racing_line(&dir)).transpose().map_err(to_py)?;
            let (mut run, _) = p.run(spec.controller, None, |_| {}).map_err(to_py)?;
            if let Some(line) = &line {
                p.compare_to_line(&mut run, line);
            }
            let csv = glassbox::simulation::to_csv(&run.samples, &run.weights, run.n_weights, timings);
            Ok((run.summary.to_json(timings).to_string(), csv))
        })
    })
}

/// `_study(options_json, out, jobs, shard, progress)`: the Phase II study as `glassbox study`
/// runs it (the options its `StudySpec`, unknown names refused) into the folder `out`: resumable,
/// on `jobs` threads, `shard` `(i, n)` or all. `progress(done, total)` is called after each run
/// (with the GIL; the runs go on without it). Returns `table.json`'s text, or `None` for a shard.
#[pyfunction]
#[pyo3(signature = (options_json, out, jobs, shard = None, progress = None))]
fn _study(
    py: Python<'_>,
    options_json: &str,
    out: PathBuf,
    jobs: usize,
    shard: Option<(usize, usize)>,
    progress: Option<PyObject>,
) -> PyResult<Option<String>> {
    use glassbox::experiments::study_folder::{StudyFolder, StudySpec};
    let spec: StudySpec = parse_options(options_json)?;
    py.allow_threads(|| {
        no_panic(|| {
            let start = std::time::Instant::now();
            let (settings, _) = spec.settings().map_err(to_py)?;
            let folder = StudyFolder::create(&out, &settings).map_err(to_py)?;
            let pending = folder.pending(shard).map_err(to_py)?;
            let total = pending.todo.len();
            let done = std::sync::atomic::AtomicUsize::new(0);
            let report = |_: &_| {
                let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                if let Some(cb) = &progress {
                    // a failing callback must not stop the study: its error is printed by Python
                    Python::with_gil(|py| {
                        if let Err(e) = cb.call1(py, (k, total)) {
                            e.print(py);
                        }
                    });
                }
            };
            folder.run(&pending.todo, jobs, report).map_err(to_py)?;
            let shard_text = shard.map(|(i, n)| format!("{i}/{n}"));
            folder
                .write_timing(start.elapsed().as_secs_f64(), &pending, jobs, shard_text.as_deref())
                .map_err(to_py)?;
            if shard.is_some() {
                return Ok(None);
            }
            let (table, _) = folder.analyse().map_err(to_py)?;
            Ok(Some(serde_json::to_string(&table).map_err(|e| PyRuntimeError::new_err(e.to_string()))?))
        })
    })
}

/// `_save_library(path, car, networks_json, source, overwrite)`: writes a library of networks
/// brought from elsewhere (`glassbox.specialists.save`). Each network in the JSON list:
/// `{"regime": [mu, mass, drag], "layers": [{"weight": [[...]], "bias": [...]}, ...],
/// "activations": [...], "input_mean", "input_std", "output_mean", "output_std"}`. Returns the
/// number of specialists written.
/// `glassbox library extend`: learns a specialist from a run folder or a log and writes the
/// extended library into `out`; returns the report as JSON. The GIL is released while it trains.
#[pyfunction]
#[pyo3(signature = (from, out, library = None, run = None, car = None, quick = false, seed = 1))]
#[allow(clippy::too_many_arguments)]
fn _library_extend(
    py: Python<'_>,
    from: PathBuf,
    out: PathBuf,
    library: Option<PathBuf>,
    run: Option<String>,
    car: Option<String>,
    quick: bool,
    seed: u64,
) -> PyResult<String> {
    use glassbox::experiments::extend::{extend, ExtendRequest};
    use glassbox::training::drive::DriveSettings;
    if out.as_os_str().is_empty() {
        return Err(PyValueError::new_err("out = '': expected a folder for the new library"));
    }
    let mut settings = if quick { DriveSettings::quick() } else { DriveSettings::default() };
    settings.seed = seed;
    settings.training.seed = seed;
    let command = format!(
        "glassbox.library_extend(from={:?}, out={:?}, library={library:?}, run={run:?}, car={car:?}, quick={quick}, seed={seed})",
        from.display().to_string(),
        out.display().to_string()
    );
    let req = ExtendRequest { from, run, library, car, out, settings, command };
    py.allow_threads(|| {
        no_panic(|| {
            let done = extend(&req, |_| {}).map_err(to_py)?;
            let json = serde_json::json!({
                "out": req.out.display().to_string(),
                "specialist": done.specialist_dir.display().to_string(),
                "report": done.report,
                "warnings": done.warnings,
            });
            Ok(json.to_string())
        })
    })
}

#[pyfunction]
#[pyo3(signature = (path, car, networks_json, source, overwrite = false))]
fn _save_library(
    py: Python<'_>,
    path: PathBuf,
    car: &str,
    networks_json: &str,
    source: &str,
    overwrite: bool,
) -> PyResult<usize> {
    use glassbox::specialist::mlp::{Activation, Dense, Mlp, Normalization};
    self::car(car)?;
    let nets: Vec<serde_json::Value> =
        serde_json::from_str(networks_json).map_err(|e| PyValueError::new_err(format!("networks: {e}")))?;
    let field = |k: usize, v: &serde_json::Value, name: &str| -> PyResult<Vec<f64>> {
        let arr = v.get(name).and_then(|a| a.as_array()).ok_or_else(|| {
            PyValueError::new_err(format!("networks[{k}].{name}: missing or not a list of numbers"))
        })?;
        arr.iter()
            .map(|x| {
                x.as_f64().ok_or_else(|| {
                    PyValueError::new_err(format!("networks[{k}].{name}: {x} is not a finite number"))
                })
            })
            .collect()
    };
    let mut specialists = Vec::with_capacity(nets.len());
    for (k, v) in nets.iter().enumerate() {
        let r = field(k, v, "regime")?;
        if r.len() != 3 {
            return Err(PyValueError::new_err(format!(
                "networks[{k}].regime: expected (mu, mass, drag), got {r:?}"
            )));
        }
        let layers_v = v
            .get("layers")
            .and_then(|l| l.as_array())
            .ok_or_else(|| PyValueError::new_err(format!("networks[{k}].layers: missing or not a list")))?;
        let mut layers = Vec::with_capacity(layers_v.len());
        for (i, l) in layers_v.iter().enumerate() {
            let rows = l.get("weight").and_then(|w| w.as_array()).ok_or_else(|| {
                PyValueError::new_err(format!("networks[{k}].layers[{i}].weight: missing or not a matrix"))
            })?;
            let n_out = rows.len();
            let mut w = Vec::new();
            let mut n_in = None;
            for row in rows {
                let row: Vec<f64> =
                    row.as_array().map(|r| r.iter().filter_map(|x| x.as_f64()).collect()).unwrap_or_default();
                if *n_in.get_or_insert(row.len()) != row.len() || row.is_empty() {
                    return Err(PyValueError::new_err(format!(
                        "networks[{k}].layers[{i}].weight: rows of unequal length or not numbers"
                    )));
                }
                w.extend(row);
            }
            let b = field(k, l, "bias")?;
            layers.push(Dense { n_in: n_in.unwrap_or(0), n_out, w, b });
        }
        let activations = match v.get("activations").and_then(|a| a.as_array()) {
            None => Vec::new(),
            Some(a) => a
                .iter()
                .map(|x| {
                    Activation::parse(x.as_str().unwrap_or(""))
                        .map_err(|e| PyValueError::new_err(format!("networks[{k}].activations: {e}")))
                })
                .collect::<PyResult<Vec<_>>>()?,
        };
        let input = Normalization { mean: field(k, v, "input_mean")?, std: field(k, v, "input_std")? };
        let output = Normalization { mean: field(k, v, "output_mean")?, std: field(k, v, "output_std")? };
        let regime = glassbox::vehicle::Regime { mu: r[0], mass: r[1], drag: r[2] };
        specialists.push((regime, Mlp { layers, activations, input, output }));
    }
    let command = format!("glassbox.specialists.save (from {source})");
    py.allow_threads(|| {
        glassbox::specialist::store::save_external_library(
            &path,
            car,
            &specialists,
            source,
            &command,
            overwrite,
        )
        .map(|lib| lib.specialists.len())
        .map_err(to_py)
    })
}

/// The default library folder of `car` and `tier` (`models/<car>/hybrid` for 3b).
#[pyfunction]
#[pyo3(signature = (car = "orca", tier = "3b"))]
fn default_library_path(car: &str, tier: &str) -> PyResult<PathBuf> {
    self::car(car)?;
    Ok(glassbox::specialist::tier::default_library_dir(car, parse_tier(tier)?))
}

#[pymodule]
fn _glassbox(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Library>()?;
    m.add_class::<Track>()?;
    m.add_class::<Nmpc>()?;
    m.add_class::<Plant>()?;
    m.add_class::<Controller>()?;
    m.add_function(wrap_pyfunction!(_simulate, m)?)?;
    m.add_function(wrap_pyfunction!(_study, m)?)?;
    m.add_function(wrap_pyfunction!(_save_library, m)?)?;
    m.add_function(wrap_pyfunction!(_library_extend, m)?)?;
    m.add_function(wrap_pyfunction!(default_library_path, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // the hidden activations a user MLP may use, from the enum the Rust side evaluates
    let activations: Vec<&str> =
        glassbox::specialist::mlp::Activation::ALL.iter().map(|a| a.name()).collect();
    m.add("ACTIVATIONS", pyo3::types::PyTuple::new(m.py(), activations)?)?;
    Ok(())
}
