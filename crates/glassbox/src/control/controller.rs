//! The MPC controller: reference generation on the track, warm-started solves, and a fallback that
//! keeps the car driving when a solve fails.
//!
//! Every sample: reject a non-finite measurement (keep applying the last safe plan), project the
//! car onto the track, build the reference `c(s0 + k v_ref Ts)`, solve warm started from the
//! shifted previous plan, and apply `u_0`. If the solve fails (QP failure, non-finite result, bad
//! input), the controller applies the next input of the last good plan, shifted by one sample per
//! failure (the last input is held once the plan is used up), and says so.

use crate::control::ocp::{Ocp, StageEval};
use crate::control::solver::{NmpcSolver, Params, SolveInfo, SolveStatus};
use crate::track::Track;
use crate::vehicle::{NU, NX};
use serde::Serialize;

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
    /// How the solve ended.
    pub status: SolveStatus,
    /// The input came from the last good plan, not from this sample's solve.
    pub fallback: bool,
    /// Iterations, objective and time split of the solve.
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

impl StepReport {
    /// The report of a sample without a solve, holding `u` (nothing known of the track yet).
    pub fn held(u: [f64; NU]) -> Self {
        StepReport {
            u,
            status: SolveStatus::Solved,
            fallback: false,
            info: SolveInfo::start(),
            s: f64::NAN,
            cross_track: f64::NAN,
            reference: [f64::NAN; 2],
            linearization: ([f64::NAN; NX], [f64::NAN; NU]),
        }
    }
}

/// An MPC controller around an NMPC solver.
pub struct Controller<S: NmpcSolver> {
    /// The OCP, built once.
    pub ocp: Ocp,
    /// The NMPC solver with its warm start.
    pub sqp: S,
    /// Reference speed and other settings.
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
    /// The stage model's buffers for [`Controller::predict`].
    predictor: StageEval,
}

impl<S: NmpcSolver> Controller<S> {
    /// A controller on `ocp` solved by `sqp`.
    pub fn new(ocp: Ocp, sqp: S, settings: MpcSettings) -> Self {
        let h = ocp.horizon();
        Controller {
            sqp,
            settings,
            reference: vec![[0.0; 2]; h],
            u_prev: [0.0; NU],
            s: None,
            good_u: vec![0.0; h * NU],
            good_age: 0,
            has_good: false,
            inject_failure: false,
            predictor: StageEval::new(&ocp),
            ocp,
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

    /// The state `dt` seconds after `x` with the input `u` held, by the controller's own model
    /// with parameters `model` (delay compensation): Euler steps of at most one sample,
    /// `x <- x + (h / Ts) (F(x, u) - x)`, the OCP's own discretisation (`F(x, u) = x + Ts f(x, u)`),
    /// so that `dt = Ts` is exactly one stage of the plan.
    pub fn predict(&mut self, x: &[f64; NX], u: &[f64; NU], model: &[f64], dt: f64) -> [f64; NX] {
        let ts = self.ocp.settings.ts;
        let mut x = *x;
        let mut left = dt;
        while left > 1e-12 * ts {
            let h = left.min(ts);
            let next = self.predictor.value_one(&self.ocp, &x, u, model);
            for i in 0..NX {
                x[i] += h / ts * (next[i] - x[i]);
            }
            left -= h;
        }
        x
    }

    /// Prepares the next step's solve for the model parameters `model`, between samples
    /// ([`NmpcSolver::prepare`]; a no-op for the tracking solvers).
    pub fn prepare(&mut self, model: &[f64]) {
        self.sqp.prepare(&self.ocp, model);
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
        let usable = info.status.usable();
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
