//! glassbox's C interface: the controller that `glassbox simulate` drives ([`Driver`]), and the
//! simulator's plant beside it, behind handles, for a car's own C or C++ stack.
//!
//! The header `include/glassbox.h` is generated from this file by cbindgen (a test checks that the
//! committed one is current). The protocol per sample is the Rust one:
//!
//! ```c
//! GbHandle c;
//! if (gb_controller_new(settings_json, NULL, &c) != GB_CODE_OK) puts(gb_last_error());
//! for (;;) {
//!     GbReport r;
//!     GbCode code = gb_controller_step(c, t, y, 6, &r);   /* the critical path */
//!     send(r.u);                                          /* GB_CODE_FALLBACK too: r.u is the fallback */
//!     gb_controller_prepare(c);                           /* while the car moves */
//! }
//! gb_controller_free(c);
//! ```
//!
//! * **Errors** are codes ([`GbCode`]) with a message for the calling thread
//!   ([`gb_last_error`]); nothing crashes across the boundary: null pointers, unknown or freed
//!   handles and bad lengths are refused by code, and a Rust panic is caught and reported as
//!   [`GbCode::Internal`] (the handle is then unusable and must be freed).
//! * **Handles** are numbers, never reused in a process, so a call after `free` is refused as an
//!   unknown handle instead of touching freed memory. A handle may be used from any thread, one
//!   call at a time (each has its own lock).
//! * **Settings** are JSON: any subset of the fields of `glassbox simulate`'s `run.json` spec
//!   (unknown names refused, the bad field named), or a whole `run.json`, whose run gives the
//!   same controller again, with its initial weights.
//! * **Nothing allocates** in [`gb_controller_step`] and [`gb_controller_prepare`] (the message of
//!   a fallback is written into a buffer kept per thread).

use glassbox::adaptation::GovernorStatus;
use glassbox::control::factory::BoxedSolver;
use glassbox::control::solver::SolveStatus;
use glassbox::driver::{Driver, DriverReport, Told};
use glassbox::experiments::scenario::{controller_config, Prepared};
use glassbox::simulation::Plant;
use glassbox::track::Track;
use glassbox::vehicle::{Regime, NU, NX};
use std::cell::RefCell;
use std::collections::HashMap;
use std::ffi::{c_char, CStr};
use std::fmt::Write as _;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex, OnceLock};

/// What a call did.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GbCode {
    /// Done.
    Ok = 0,
    /// Done, and the command is the controller's fallback (a non-finite measurement, or a solve
    /// that failed): apply it; [`gb_last_error`] says why.
    Fallback = 1,
    /// A pointer argument was null.
    NullPointer = 2,
    /// The handle is not a live one (never made, or freed).
    InvalidHandle = 3,
    /// An argument is out of range (a length, a buffer too small); nothing was done.
    InvalidArgument = 4,
    /// The settings are malformed or a value is out of range (the message names the field).
    InvalidSettings = 5,
    /// A file or folder the settings name (the track, the library) is missing.
    NotFound = 6,
    /// Anything else, a caught panic included (the handle is then unusable: free it).
    Internal = 7,
}

/// How a sample's solve ended.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GbSolveStatus {
    /// Converged (RTI: its one QP solved).
    Solved = 0,
    /// The iteration limit was reached; the iterate was applied.
    MaxIterations = 1,
    /// The solve's time budget ran out; the iterate was applied.
    Deadline = 2,
    /// A QP failed: the fallback was applied.
    QpFailure = 3,
    /// The iterate became non-finite: the fallback was applied.
    NonFinite = 4,
    /// A parameter (the measurement) was not finite: the fallback was applied.
    InvalidInput = 5,
    /// An external NLP solver failed: the fallback was applied.
    SolverFailure = 6,
}

impl From<SolveStatus> for GbSolveStatus {
    fn from(s: SolveStatus) -> Self {
        match s {
            SolveStatus::Solved => GbSolveStatus::Solved,
            SolveStatus::MaxIterations => GbSolveStatus::MaxIterations,
            SolveStatus::Deadline => GbSolveStatus::Deadline,
            SolveStatus::QpFailure => GbSolveStatus::QpFailure,
            SolveStatus::NonFinite => GbSolveStatus::NonFinite,
            SolveStatus::InvalidInput => GbSolveStatus::InvalidInput,
            SolveStatus::SolverFailure => GbSolveStatus::SolverFailure,
        }
    }
}

/// What the Governor did with the transition that ended at a measurement.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GbGovernorStatus {
    /// Nothing to do (no ensemble, or no transition yet).
    Idle = 0,
    /// The weights were re-estimated.
    Updated = 1,
    /// The transition was refused (non-finite, or outside the trusted region).
    Rejected = 2,
    /// The blend is frozen: the transition was seen, the weights kept.
    Frozen = 3,
    /// A surprising transition cut the window and was fitted at once.
    Surprised = 4,
}

impl From<GovernorStatus> for GbGovernorStatus {
    fn from(s: GovernorStatus) -> Self {
        match s {
            GovernorStatus::Idle => GbGovernorStatus::Idle,
            GovernorStatus::Updated => GbGovernorStatus::Updated,
            GovernorStatus::Rejected => GbGovernorStatus::Rejected,
            GovernorStatus::Frozen => GbGovernorStatus::Frozen,
            GovernorStatus::Surprised => GbGovernorStatus::Surprised,
        }
    }
}

/// A controller or a plant: a number, never reused in a process (0 is never a handle).
pub type GbHandle = u64;

/// What one sample of the controller did.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct GbReport {
    /// The command: duty cycle and steering angle (rad).
    pub u: [f64; 2],
    /// How the solve ended.
    pub status: GbSolveStatus,
    /// The command came from the last good plan, not from this sample's solve.
    pub fallback: bool,
    /// A solve started at this sample (false: busy with an earlier one under a latency).
    pub solved: bool,
    /// When the command reaches the wheels after the measurement, s (NaN when busy).
    pub latency_s: f64,
    /// What the Governor did.
    pub governor: GbGovernorStatus,
    /// The regime `(mu, mass, drag)` the controller's model stands for (the blend's implied one).
    pub belief: [f64; 3],
    /// The model's effective grip `mu / mass`.
    pub belief_grip: f64,
    /// Specialists with a non-zero weight (0 without an ensemble).
    pub active: u32,
    /// SQP iterations and QP iterations of the solve.
    pub iterations: u32,
    /// QP iterations of the solve.
    pub qp_iterations: u32,
    /// The solve's wall time, s.
    pub solve_s: f64,
    /// Arc length of the car's projection on the track, m.
    pub s: f64,
    /// Cross-track error, m (positive to the left).
    pub cross_track: f64,
    /// The window test's statistic: what the library's hull costs the fit of the Governor's
    /// window (NaN without a Governor, or on a short window).
    pub novelty: f64,
    /// The library does not explain the car (the test's flag).
    pub unexplained: bool,
    /// Where the data point when it does not: `(mu, mass, drag)` of the best affine blend (NaN
    /// otherwise).
    pub beyond: [f64; 3],
    /// The reference speed the solve tracked, m/s (below the one asked for where the believed
    /// grip cannot carry it).
    pub v_ref: f64,
}

impl From<&DriverReport> for GbReport {
    fn from(d: &DriverReport) -> Self {
        let c = &d.command;
        GbReport {
            u: c.u,
            status: c.status.into(),
            fallback: c.fallback,
            solved: d.solved,
            latency_s: d.latency_s,
            governor: d.governor.into(),
            belief: d.belief,
            belief_grip: d.belief_grip,
            active: d.active as u32,
            iterations: c.info.iterations as u32,
            qp_iterations: c.info.qp_iterations as u32,
            solve_s: c.info.time.total_s,
            s: c.s,
            cross_track: c.cross_track,
            novelty: d.novelty.statistic,
            unexplained: d.novelty.unexplained,
            beyond: d.novelty.beyond,
            v_ref: d.v_ref,
        }
    }
}

/// What the plant's sensors read at a sample.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct GbMeasurement {
    /// The controller's measurement `(x, y, psi, vx, vy, omega)`.
    pub controller: [f64; 6],
    /// The Governor's measurement (the same unless only the Governor's is noisy).
    pub governor: [f64; 6],
    /// An injected solver failure is due ([`gb_controller_inject_solver_failure`]).
    pub fail_solve: bool,
}

/// The plant's regime as the oracle is told it: `(mu, mass, drag)` over the last sample, now,
/// and over the next.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct GbTold {
    /// Over the sample that ended now.
    pub last: [f64; 3],
    /// Now.
    pub now: [f64; 3],
    /// Over the coming sample.
    pub next: [f64; 3],
}

struct Controller {
    driver: Driver<BoxedSolver>,
    track: Track,
}

struct PlantHandle {
    plant: Plant,
}

/// Live handles of one kind.
struct Registry<T> {
    next: u64,
    live: HashMap<u64, Arc<Mutex<T>>>,
}

impl<T> Registry<T> {
    fn new() -> Self {
        Registry { next: 1, live: HashMap::new() }
    }
}

fn controllers() -> &'static Mutex<Registry<Controller>> {
    static R: OnceLock<Mutex<Registry<Controller>>> = OnceLock::new();
    R.get_or_init(|| Mutex::new(Registry::new()))
}

fn plants() -> &'static Mutex<Registry<PlantHandle>> {
    static R: OnceLock<Mutex<Registry<PlantHandle>>> = OnceLock::new();
    R.get_or_init(|| Mutex::new(Registry::new()))
}

thread_local! {
    /// The last message of this thread, NUL-terminated (capacity kept: no allocation once grown).
    static LAST: RefCell<String> = RefCell::new(String::with_capacity(256));
    static LAST_C: RefCell<Vec<u8>> = RefCell::new(Vec::with_capacity(256));
}

fn set_message(write: impl FnOnce(&mut String)) {
    LAST.with(|m| {
        let mut m = m.borrow_mut();
        m.clear();
        write(&mut m);
    });
}

/// A failed call: its code and message.
struct Fail(GbCode, String);

impl From<glassbox::Error> for Fail {
    fn from(e: glassbox::Error) -> Self {
        use glassbox::Error as E;
        let code = match &e {
            E::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => GbCode::NotFound,
            E::Invalid { message, .. } if message.contains("not found") => GbCode::NotFound,
            E::Setting { .. }
            | E::UnknownName { .. }
            | E::Mismatch { .. }
            | E::Parse { .. }
            | E::Invalid { .. }
            | E::Unsupported(_) => GbCode::InvalidSettings,
            _ => GbCode::Internal,
        };
        Fail(code, e.to_string())
    }
}

/// Runs `f`, catching a panic; records the message of anything but success.
fn guard(f: impl FnOnce() -> Result<GbCode, Fail>) -> GbCode {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(code)) => {
            if code == GbCode::Ok {
                set_message(|_| {});
            }
            code
        }
        Ok(Err(Fail(code, message))) => {
            set_message(|m| m.push_str(&message));
            code
        }
        Err(panic) => {
            let what = glassbox::util::panic_message(&*panic).unwrap_or("unknown");
            set_message(|m| {
                let _ = write!(m, "internal error (a panic, caught): {what}");
            });
            GbCode::Internal
        }
    }
}

fn live<T>(registry: &Mutex<Registry<T>>, h: GbHandle, what: &str) -> Result<Arc<Mutex<T>>, Fail> {
    let r = registry.lock().unwrap_or_else(|p| p.into_inner());
    r.live.get(&h).cloned().ok_or_else(|| {
        Fail(GbCode::InvalidHandle, format!("{what} handle {h}: not a live handle (never made, or freed)"))
    })
}

fn with<T, R>(
    registry: &Mutex<Registry<T>>,
    h: GbHandle,
    what: &str,
    f: impl FnOnce(&mut T) -> Result<R, Fail>,
) -> Result<R, Fail> {
    let cell = live(registry, h, what)?;
    let mut guard = cell.lock().map_err(|_| {
        Fail(GbCode::Internal, format!("{what} handle {h}: unusable after an internal error; free it"))
    })?;
    f(&mut guard)
}

fn insert<T>(registry: &Mutex<Registry<T>>, value: T) -> GbHandle {
    let mut r = registry.lock().unwrap_or_else(|p| p.into_inner());
    let h = r.next;
    r.next += 1;
    r.live.insert(h, Arc::new(Mutex::new(value)));
    h
}

fn remove<T>(registry: &Mutex<Registry<T>>, h: GbHandle, what: &str) -> Result<(), Fail> {
    let mut r = registry.lock().unwrap_or_else(|p| p.into_inner());
    r.live.remove(&h).map(|_| ()).ok_or_else(|| {
        Fail(GbCode::InvalidHandle, format!("{what} handle {h}: not a live handle (never made, or freed)"))
    })
}

/// A NUL-terminated UTF-8 argument `name`.
///
/// # Safety
/// `p` is null or points at a NUL-terminated string.
unsafe fn text<'a>(p: *const c_char, name: &str) -> Result<&'a str, Fail> {
    if p.is_null() {
        return Err(Fail(GbCode::NullPointer, format!("{name}: null pointer")));
    }
    // SAFETY: non-null and NUL-terminated by the caller's contract.
    unsafe { CStr::from_ptr(p) }
        .to_str()
        .map_err(|e| Fail(GbCode::InvalidArgument, format!("{name}: not UTF-8 ({e})")))
}

/// A state vector argument of `len` values.
///
/// # Safety
/// `p` is null or points at `len` readable doubles.
unsafe fn state<'a>(p: *const f64, len: usize, name: &str) -> Result<&'a [f64; NX], Fail> {
    if p.is_null() {
        return Err(Fail(GbCode::NullPointer, format!("{name}: null pointer")));
    }
    if len != NX {
        return Err(Fail(
            GbCode::InvalidArgument,
            format!("{name}: {len} values, expected {NX} (x, y, psi, vx, vy, omega)"),
        ));
    }
    // SAFETY: non-null, `NX` readable doubles by the caller's contract.
    Ok(unsafe { &*(p as *const [f64; NX]) })
}

/// Builds the controller and the prepared experiment of a settings text.
fn prepare(settings: &str, run: Option<&str>) -> Result<(Prepared, Option<Vec<f64>>), Fail> {
    let (spec, initial) = controller_config(settings, run)?;
    let p = spec.prepare(&[spec.controller])?;
    Ok((p, initial))
}

/// Makes the controller of `settings_json` (an experiment's fields, or a whole `run.json`; see the
/// module docs) and writes its handle to `out`. `run` names the run of a `run.json` (null: its
/// only run). An ensemble controller without recorded initial weights starts, as `glassbox
/// simulate` does, from the Governor's estimate after 4 s of simulated nominal driving.
///
/// # Safety
/// `settings_json` and `run` are null or NUL-terminated strings; `out` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn gb_controller_new(
    settings_json: *const c_char,
    run: *const c_char,
    out: *mut GbHandle,
) -> GbCode {
    guard(|| {
        if out.is_null() {
            return Err(Fail(GbCode::NullPointer, "out: null pointer".into()));
        }
        // SAFETY: the caller's contract.
        let settings = unsafe { text(settings_json, "settings_json") }?;
        let run = if run.is_null() { None } else { Some(unsafe { text(run, "run") }?) };
        let (p, initial) = prepare(settings, run)?;
        let driver = p.controller(initial.as_deref())?;
        let h = insert(controllers(), Controller { driver, track: p.track });
        // SAFETY: non-null and writable by the caller's contract.
        unsafe { *out = h };
        Ok(GbCode::Ok)
    })
}

/// One sample at time `t` (s) with the measurement `y` (`len` values: 6, `x, y, psi, vx, vy,
/// omega`): the report, with the command, goes to `out`. A non-finite measurement is a sensor
/// fault, not an error: the controller keeps the car on its fallback (the last good plan) and
/// says so with [`GbCode::Fallback`], as it does after a failed solve. A wrong length or a null
/// pointer changes nothing (hold the last command). Follow it with [`gb_controller_prepare`].
///
/// # Safety
/// `y` is null or points at `len` doubles; `out` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn gb_controller_step(
    h: GbHandle,
    t: f64,
    y: *const f64,
    len: usize,
    out: *mut GbReport,
) -> GbCode {
    // SAFETY: the caller's contract.
    unsafe { gb_controller_step_with(h, t, y, y, len, out) }
}

/// [`gb_controller_step`] where the controller sees `y_controller` and the Governor `y_governor`
/// (a simulator's experiment: noise on the Governor's measurement only).
///
/// # Safety
/// `y_controller` and `y_governor` are null or point at `len` doubles; `out` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn gb_controller_step_with(
    h: GbHandle,
    t: f64,
    y_controller: *const f64,
    y_governor: *const f64,
    len: usize,
    out: *mut GbReport,
) -> GbCode {
    guard(|| {
        if out.is_null() {
            return Err(Fail(GbCode::NullPointer, "out: null pointer".into()));
        }
        // SAFETY: the caller's contract.
        let (yc, yg) = unsafe { (state(y_controller, len, "y")?, state(y_governor, len, "y_governor")?) };
        if !t.is_finite() {
            return Err(Fail(GbCode::InvalidArgument, format!("t = {t}: expected a finite time")));
        }
        let report = with(controllers(), h, "controller", |c| Ok(c.driver.step_with(t, &c.track, yc, yg)))?;
        // SAFETY: non-null and writable by the caller's contract.
        unsafe { *out = GbReport::from(&report) };
        if !report.command.fallback {
            return Ok(GbCode::Ok);
        }
        // the fallback's reason, written without allocating once the buffer has grown
        set_message(|m| {
            let bad = yc.iter().position(|v| !v.is_finite());
            let _ = match bad {
                Some(i) => {
                    write!(m, "measurement y[{i}] = {}: the controller holds its last good plan", yc[i])
                }
                None => write!(
                    m,
                    "the solve ended {}: the controller holds its last good plan",
                    report.command.status.as_str()
                ),
            };
        });
        Ok(GbCode::Fallback)
    })
}

/// The preparation after the sample's command went out, while the car moves (the estimator's
/// prediction, the Governor's preparation, the solver's preparation of the next solve).
#[no_mangle]
pub extern "C" fn gb_controller_prepare(h: GbHandle) -> GbCode {
    guard(|| {
        with(controllers(), h, "controller", |c| {
            c.driver.prepare();
            Ok(GbCode::Ok)
        })
    })
}

/// Tells the oracle the plant's regime (ignored by the other controllers).
///
/// # Safety
/// `told` is null or points at a [`GbTold`].
#[no_mangle]
pub unsafe extern "C" fn gb_controller_tell_regime(h: GbHandle, told: *const GbTold) -> GbCode {
    guard(|| {
        if told.is_null() {
            return Err(Fail(GbCode::NullPointer, "told: null pointer".into()));
        }
        // SAFETY: non-null by the check, readable by the caller's contract.
        let t = unsafe { *told };
        let r = |v: [f64; 3]| Regime { mu: v[0], mass: v[1], drag: v[2] };
        with(controllers(), h, "controller", |c| {
            c.driver.tell_regime(Told { last: r(t.last), now: r(t.now), next: r(t.next) });
            Ok(GbCode::Ok)
        })
    })
}

/// Makes the next solve fail (an injected fault: the fallback is exercised).
#[no_mangle]
pub extern "C" fn gb_controller_inject_solver_failure(h: GbHandle) -> GbCode {
    guard(|| {
        with(controllers(), h, "controller", |c| {
            c.driver.inject_solver_failure();
            Ok(GbCode::Ok)
        })
    })
}

/// The blend weights of the last solve into `out` (room for `capacity`); their number into
/// `len` (0 without an ensemble). A buffer too small is refused, with the number needed in `len`.
///
/// # Safety
/// `out` is null or points at `capacity` writable doubles; `len` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn gb_controller_weights(
    h: GbHandle,
    out: *mut f64,
    capacity: usize,
    len: *mut usize,
) -> GbCode {
    guard(|| {
        if len.is_null() {
            return Err(Fail(GbCode::NullPointer, "len: null pointer".into()));
        }
        with(controllers(), h, "controller", |c| {
            let w = c.driver.weights();
            // SAFETY: non-null and writable by the caller's contract.
            unsafe { *len = w.len() };
            if w.len() > capacity {
                return Err(Fail(
                    GbCode::InvalidArgument,
                    format!("capacity {capacity}: the controller has {} weights", w.len()),
                ));
            }
            if !w.is_empty() {
                if out.is_null() {
                    return Err(Fail(GbCode::NullPointer, "out: null pointer".into()));
                }
                // SAFETY: `capacity >= w.len()` writable doubles by the caller's contract.
                unsafe { std::ptr::copy_nonoverlapping(w.as_ptr(), out, w.len()) };
            }
            Ok(GbCode::Ok)
        })
    })
}

/// Frees the controller; its handle is dead from then on.
#[no_mangle]
pub extern "C" fn gb_controller_free(h: GbHandle) -> GbCode {
    guard(|| remove(controllers(), h, "controller").map(|_| GbCode::Ok))
}

/// Makes the plant that `glassbox simulate` runs the controller `controller` against (the same
/// settings: the regime schedule, the noise, the faults, the integrator) and writes its handle to
/// `out`.
///
/// # Safety
/// `settings_json` and `run` are null or NUL-terminated strings; `out` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn gb_plant_new(
    settings_json: *const c_char,
    run: *const c_char,
    controller: GbHandle,
    out: *mut GbHandle,
) -> GbCode {
    guard(|| {
        if out.is_null() {
            return Err(Fail(GbCode::NullPointer, "out: null pointer".into()));
        }
        // SAFETY: the caller's contract.
        let settings = unsafe { text(settings_json, "settings_json") }?;
        let run = if run.is_null() { None } else { Some(unsafe { text(run, "run") }?) };
        let (spec, _) = controller_config(settings, run)?;
        // the plant needs no library: the controller's (sample time, first input) are enough
        let p = spec.prepare(&[])?;
        let plant = with(controllers(), controller, "controller", |c| Ok(p.plant(&c.driver)))?;
        let h = insert(plants(), PlantHandle { plant });
        // SAFETY: non-null and writable by the caller's contract.
        unsafe { *out = h };
        Ok(GbCode::Ok)
    })
}

/// The sample's start: the sensors read the plant (noise and faults) into `out`.
///
/// # Safety
/// `out` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn gb_plant_measure(h: GbHandle, out: *mut GbMeasurement) -> GbCode {
    guard(|| {
        if out.is_null() {
            return Err(Fail(GbCode::NullPointer, "out: null pointer".into()));
        }
        let m = with(plants(), h, "plant", |p| Ok(p.plant.measure()))?;
        // SAFETY: non-null and writable by the caller's contract.
        unsafe {
            *out = GbMeasurement { controller: m.controller, governor: m.governor, fail_solve: m.fail_solve }
        };
        Ok(GbCode::Ok)
    })
}

/// What the oracle is told at this sample, into `out`.
///
/// # Safety
/// `out` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn gb_plant_told(h: GbHandle, out: *mut GbTold) -> GbCode {
    guard(|| {
        if out.is_null() {
            return Err(Fail(GbCode::NullPointer, "out: null pointer".into()));
        }
        let t = with(plants(), h, "plant", |p| Ok(p.plant.told()))?;
        let v = |r: Regime| [r.mu, r.mass, r.drag];
        // SAFETY: non-null and writable by the caller's contract.
        unsafe { *out = GbTold { last: v(t.last), now: v(t.now), next: v(t.next) } };
        Ok(GbCode::Ok)
    })
}

/// The controller's command `u` (2), sent at this sample, reaches the wheels `latency_s` later.
/// Call it for a sample at which the controller solved (`GbReport::solved`).
///
/// # Safety
/// `u` is null or points at 2 doubles.
#[no_mangle]
pub unsafe extern "C" fn gb_plant_actuate(h: GbHandle, u: *const f64, latency_s: f64) -> GbCode {
    guard(|| {
        if u.is_null() {
            return Err(Fail(GbCode::NullPointer, "u: null pointer".into()));
        }
        // SAFETY: non-null, 2 readable doubles by the caller's contract.
        let u = unsafe { *(u as *const [f64; NU]) };
        with(plants(), h, "plant", |p| {
            p.plant.actuate(&u, latency_s);
            Ok(GbCode::Ok)
        })
    })
}

/// The sample's end: the plant moves over the sample; its true state at the sample's start goes
/// to `x_out` (6, or null).
///
/// # Safety
/// `x_out` is null or points at 6 writable doubles.
#[no_mangle]
pub unsafe extern "C" fn gb_plant_advance(h: GbHandle, x_out: *mut f64) -> GbCode {
    guard(|| {
        let step = with(plants(), h, "plant", |p| Ok(p.plant.advance()))?;
        if !x_out.is_null() {
            // SAFETY: 6 writable doubles by the caller's contract.
            unsafe { std::ptr::copy_nonoverlapping(step.x.as_ptr(), x_out, NX) };
        }
        Ok(GbCode::Ok)
    })
}

/// The plant's current sample time, s, into `out`.
///
/// # Safety
/// `out` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn gb_plant_time(h: GbHandle, out: *mut f64) -> GbCode {
    guard(|| {
        if out.is_null() {
            return Err(Fail(GbCode::NullPointer, "out: null pointer".into()));
        }
        let t = with(plants(), h, "plant", |p| Ok(p.plant.time()))?;
        // SAFETY: non-null and writable by the caller's contract.
        unsafe { *out = t };
        Ok(GbCode::Ok)
    })
}

/// Frees the plant; its handle is dead from then on.
#[no_mangle]
pub extern "C" fn gb_plant_free(h: GbHandle) -> GbCode {
    guard(|| remove(plants(), h, "plant").map(|_| GbCode::Ok))
}

/// The message of this thread's last call that did not return [`GbCode::Ok`] (empty after one
/// that did): NUL-terminated, valid until this thread's next call.
#[no_mangle]
pub extern "C" fn gb_last_error() -> *const c_char {
    LAST.with(|m| {
        LAST_C.with(|c| {
            let mut c = c.borrow_mut();
            c.clear();
            c.extend(m.borrow().bytes().filter(|b| *b != 0));
            c.push(0);
            c.as_ptr() as *const c_char
        })
    })
}
