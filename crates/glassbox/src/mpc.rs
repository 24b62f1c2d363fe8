//! The MPC controller: reference generation on the track, warm-started solves, and a fallback that
//! keeps the car driving when a solve fails.
//!
//! Every sample: reject a non-finite measurement (keep applying the last safe plan), project the
//! car onto the track, build the reference `c(s0 + k v_ref Ts)`, solve warm started from the
//! shifted previous plan, and apply `u_0`. If the solve fails (QP failure, non-finite result, bad
//! input), the controller applies the next input of the last good plan, shifted by one sample per
//! failure (the last input is held once the plan is used up), and says so.

use crate::ocp::Ocp;
use crate::qp::QpSolver;
use crate::sqp::{Params, SolveInfo, SolveStatus, Sqp};

/// What the controller needs of an NMPC solver: solve warm started from its plan, expose and shift
/// the plan, forget it.
pub trait NmpcSolver {
    fn solve(&mut self, ocp: &Ocp, p: &Params<'_>) -> SolveInfo;
    /// States `x_0..x_H`, inputs `u_0..u_{H-1}`.
    fn plan(&self) -> (&[f64], &[f64]);
    fn shift(&mut self, ocp: &Ocp, model: &[f64]);
    fn reset(&mut self);
    /// `sqp/clarabel`, `rti/clarabel`, `ipopt/exact`, ...
    fn name(&self) -> String;
    /// Stage 0's `(x_0, u_0)` of the last linearisation, if the solver has one.
    fn linearization(&self) -> Option<([f64; NX], [f64; NU])> {
        None
    }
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
    fn linearization(&self) -> Option<([f64; NX], [f64; NU])> {
        (**self).linearization()
    }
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
        let mode = if self.settings.mode == crate::sqp::Mode::Rti { "rti" } else { "sqp" };
        format!("{mode}/{}", self.qp_name())
    }
    fn linearization(&self) -> Option<([f64; NX], [f64; NU])> {
        Some(Sqp::linearization(self))
    }
}
use crate::track::Track;
use crate::vehicle::{NU, NX};
use serde::Serialize;

/// An NMPC solver by name: `sqp` (converged), `rti` (one QP per sample), both with the QP backend
/// `riccati` or `clarabel`; `ipopt` (exact Hessian) or `ipopt-lbfgs` with the feature `ipopt`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SolverSpec {
    pub solver: String,
    pub qp: String,
    /// IPOPT's tolerance (`None`: its default).
    pub ipopt_tol: Option<f64>,
}

impl SolverSpec {
    pub fn new(solver: &str, qp: &str) -> Self {
        SolverSpec { solver: solver.into(), qp: qp.into(), ipopt_tol: None }
    }

    /// Whether the solver uses the OCP's stage Lagrangian Hessian (IPOPT's exact Hessian; the
    /// native solvers use it when the OCP has it, Gauss-Newton otherwise).
    pub fn needs_hessian(&self) -> bool {
        self.solver == "ipopt"
    }

    /// The ensemble OCP of `specialists` as this solver needs it (with the Hessian tape or not).
    pub fn ensemble_ocp(
        &self,
        car: crate::vehicle::CarParams,
        specialists: &[&dyn crate::specialist::Specialist],
    ) -> Result<Ocp, crate::Error> {
        let settings = crate::ocp::OcpSettings::default();
        if self.needs_hessian() {
            Ocp::ensemble_with_hessian(car, specialists, settings)
        } else {
            Ocp::ensemble(car, specialists, settings)
        }
    }

    /// Checks the names without building anything.
    pub fn validate(&self) -> Result<(), crate::Error> {
        match self.solver.as_str() {
            "sqp" | "rti" => match self.qp.as_str() {
                "riccati" | "clarabel" => Ok(()),
                other => Err(crate::Error::Value(format!("--qp `{other}` (valid: riccati, clarabel)"))),
            },
            #[cfg(feature = "ipopt")]
            "ipopt" | "ipopt-lbfgs" => Ok(()),
            #[cfg(not(feature = "ipopt"))]
            "ipopt" | "ipopt-lbfgs" => Err(crate::Error::Value(
                "--solver ipopt needs the `ipopt` feature: cargo run --release --features ipopt -- ..."
                    .into(),
            )),
            other => {
                Err(crate::Error::Value(format!("--solver `{other}` (valid: sqp, rti, ipopt, ipopt-lbfgs)")))
            }
        }
    }

    /// Builds the solver for `ocp`.
    pub fn build(&self, ocp: &Ocp) -> Result<Box<dyn NmpcSolver>, crate::Error> {
        use crate::qp::clarabel::ClarabelQp;
        use crate::qp::riccati::RiccatiQp;
        use crate::sqp::SqpSettings;
        self.validate()?;
        let settings = if self.solver == "rti" { SqpSettings::rti() } else { SqpSettings::default() };
        match (self.solver.as_str(), self.qp.as_str()) {
            ("sqp" | "rti", "riccati") => Ok(Box::new(Sqp::new(ocp, settings, RiccatiQp::default())?)),
            ("sqp" | "rti", _) => Ok(Box::new(Sqp::new(ocp, settings, ClarabelQp::default())?)),
            #[cfg(feature = "ipopt")]
            (name, _) => {
                let defaults = crate::ipopt::IpoptSettings::default();
                let settings = crate::ipopt::IpoptSettings {
                    exact_hessian: name == "ipopt",
                    tol: self.ipopt_tol.unwrap_or(defaults.tol),
                    ..defaults
                };
                Ok(Box::new(crate::ipopt::Ipopt::new(ocp, settings)?))
            }
            #[cfg(not(feature = "ipopt"))]
            _ => unreachable!("validated"),
        }
    }
}

/// Settings of the controller.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MpcSettings {
    /// Reference speed along the centre line, m/s.
    pub v_ref: f64,
}

impl Default for MpcSettings {
    fn default() -> Self {
        MpcSettings { v_ref: 1.5 }
    }
}

/// What one control step did.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct StepReport {
    /// The input applied.
    pub u: [f64; NU],
    pub status: SolveStatus,
    /// The input came from the last good plan, not from this sample's solve.
    pub fallback: bool,
    pub info: SolveInfo,
    /// Arc length of the car's projection.
    pub s: f64,
    /// Cross-track error, m (positive to the left).
    pub cross_track: f64,
    /// The first reference point.
    pub reference: [f64; 2],
    /// Stage 0's point of the solver's last linearisation (NaN when it has none).
    pub linearization: ([f64; NX], [f64; NU]),
}

/// An MPC controller around an NMPC solver.
pub struct Controller<S: NmpcSolver> {
    pub ocp: Ocp,
    pub sqp: S,
    pub settings: MpcSettings,
    reference: Vec<[f64; 2]>,
    u_prev: [f64; NU],
    s: Option<f64>,
    /// Last good plan and how many samples ago it was made.
    good_u: Vec<f64>,
    good_age: usize,
    has_good: bool,
    /// When set, the next solve fails (for testing the fallback).
    pub inject_failure: bool,
}

impl<S: NmpcSolver> Controller<S> {
    pub fn new(ocp: Ocp, sqp: S, settings: MpcSettings) -> Self {
        let h = ocp.horizon();
        Controller {
            ocp,
            sqp,
            settings,
            reference: vec![[0.0; 2]; h],
            u_prev: [0.0; NU],
            s: None,
            good_u: vec![0.0; h * NU],
            good_age: 0,
            has_good: false,
            inject_failure: false,
        }
    }

    /// The input applied at the previous sample.
    pub fn u_prev(&self) -> [f64; NU] {
        self.u_prev
    }

    /// Sets the input applied before the first sample.
    pub fn set_u_prev(&mut self, u: [f64; NU]) {
        self.u_prev = u;
    }

    /// The reference of the last sample, `r_1..r_H`.
    pub fn reference(&self) -> &[[f64; 2]] {
        &self.reference
    }

    /// One control step for measurement `x` with model parameters `model`.
    pub fn step(&mut self, track: &Track, x: &[f64; NX], model: &[f64]) -> StepReport {
        let h = self.ocp.horizon();
        let finite = x.iter().all(|v| v.is_finite());
        let (s, cross_track) = if finite {
            let pr = track.project([x[0], x[1]], self.s);
            self.s = Some(pr.s);
            (pr.s, pr.lateral)
        } else {
            (self.s.unwrap_or(f64::NAN), f64::NAN)
        };
        if finite {
            track.reference_into(s, self.settings.v_ref, self.ocp.settings.ts, &mut self.reference);
        }
        let params = Params { x0: x, u_prev: &self.u_prev, reference: &self.reference, model };
        let mut info = self.sqp.solve(&self.ocp, &params);
        if self.inject_failure {
            self.inject_failure = false;
            info.status = SolveStatus::QpFailure;
        }
        let usable = matches!(info.status, SolveStatus::Solved | SolveStatus::MaxIterations);
        let (u, fallback) = if usable {
            let (_, plan_u) = self.sqp.plan();
            self.good_u.copy_from_slice(plan_u);
            self.good_age = 0;
            self.has_good = true;
            ([plan_u[0], plan_u[1]], false)
        } else {
            // next input of the last good plan (held at its end), or the last applied input
            self.good_age += 1;
            let u = if self.has_good {
                let k = self.good_age.min(h - 1);
                [self.good_u[k * NU], self.good_u[k * NU + 1]]
            } else {
                self.u_prev
            };
            // restart the solver from the shifted good plan
            self.sqp.reset();
            (u, true)
        };
        if usable {
            self.sqp.shift(&self.ocp, model);
        }
        self.u_prev = u;
        let linearization = self.sqp.linearization().unwrap_or(([f64::NAN; NX], [f64::NAN; NU]));
        StepReport {
            u,
            status: info.status,
            fallback,
            info,
            s,
            cross_track,
            reference: self.reference[0],
            linearization,
        }
    }
}
