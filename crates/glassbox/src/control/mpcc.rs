//! Racing: model predictive contouring control (MPCC, Liniger, Domahidi & Morari 2015) on the same
//! stage tapes and QP backends as the tracking NMPC.
//!
//! The tracking OCP ([`super::ocp`]) follows a reference that moves along the centre line at a
//! fixed speed. The racing OCP lets the solver choose the speed: a progress state `theta` (arc
//! length of the point the car is said to be at) advances with a virtual input `v`,
//! `theta_{k+1} = theta_k + Ts v_k`, and the cost rewards progress while it keeps the car near
//! `c(theta)`:
//!
//! ```text
//! J = sum_{k=1}^{H} ( q_c e_c,k^2 + q_l e_l,k^2 ) (x q_terminal at k = H)
//!   + sum_{k=0}^{H-1} ( -q_v v_k + ||(D, delta, v)_k - (D, delta, v)_{k-1}||^2_R + l1' s_k + l2 |s_k|^2 )
//! e_c = sin phi (X - X_c) - cos phi (Y - Y_c),  e_l = -cos phi (X - X_c) - sin phi (Y - Y_c)
//! ```
//!
//! with `c(theta) = (X_c, Y_c)` and `phi(theta)` the centre line's point and heading. The lag error
//! `e_l` is weighted heavily, so that `theta` stays the car's projection; the contouring error
//! `e_c` lightly: the car may use the track's width, which two soft half-spaces per stage bound,
//! taken at the centre-line point nearest the previous plan's position `p_bar_{k+1}` and shrunk
//! by a margin,
//!
//! ```text
//! -(w/2 - margin) - s_t <= n(s_bar)' (p_{k+1} - c(s_bar)) <= (w/2 - margin) + s_t,
//! ```
//!
//! and a tyre-friction limit on the lateral acceleration the plan relies on,
//! `|vx omega|_{k+1} <= a_max + s_f` with `a_max = friction_use (mu / mass) (D_f + D_r) / m`, the
//! grip `mu / mass` of the controller's own model: the physics model's regime, or the blend's
//! implied grip `sum_i w_i mu_i / mass_i` (with the ensemble the plan believes in the grip the
//! Governor has estimated: that is where adaptation pays). Both are soft with exact L1 penalties:
//! the slacks `s = (s_t, s_f) >= 0` are inputs of the QP, so a measurement outside the track never
//! makes it infeasible.
//!
//! Each sample linearises around the shifted previous plan `(x_bar, u_bar)` (Gauss-Newton on the
//! errors, the stage tape's `F, A, B` for the dynamics) and solves one QP (RTI). As in acados,
//! the linearisation is the preparation phase, done between samples
//! ([`NmpcSolver::prepare`], with the model parameters of the next solve, stage 0 at the
//! plan's own prediction of the next state); the feedback at the measurement is the QP alone. A
//! solve that finds no preparation for its parameters linearises at the measurement itself. The
//! QP's cost is augmented by a Levenberg-Marquardt term
//! `sum_k ||(D, delta, v)_k - (D, delta, v)_bar_k||^2_L` (`L = diag(proximal)`). The term vanishes where the plan is the QP's own solution, so the
//! iteration's fixed points are the OCP's; away from them it damps the step. Undamped, the plan
//! moves by most of the inputs' range between samples at the far stages, the next linearisation
//! point is far from the last and its defects large (yaw rates of 5 rad/s), and the interior
//! point's first iterations take short steps: with `L = diag(3, 3, 0)` the racing QPs take 12
//! iterations (median) instead of 15 (docs/racing.md). There is no converged mode: full
//! steps repeated at one sample do not settle (on a wet ETHZ race, 20 of them still change the
//! inputs by 60-100% of their range: the plan's inputs sit on their bounds and flip between
//! linearisations), and the tracking SQP's merit line search is not this OCP's. A QP that stops
//! at its iteration limit is a plan only if its slacks are plausible; otherwise the controller
//! falls back to the last good plan.
//!
//! The QP's augmented state is `(x, D_prev, delta_prev, theta, v_prev)` (10), its input `(D,
//! delta, v, s_t, s_f)` (5), its general constraints the steering rate, the two half-spaces and
//! the two sides of the friction limit (5 per stage). Measurements and the settings' choice:
//! docs/racing.md.

use crate::control::ocp::{ModelKind, Ocp, StageEval};
use crate::control::qp::{Dims, OcpQp, QpSolution, QpSolver, QpStatus};
use crate::control::solver::{NmpcSolver, Params, SolveInfo, SolveStatus};
use crate::track::raceline::{RacingLine, RacingLineSettings, SpeedCeiling};
use crate::track::Track;
use crate::vehicle::{Regime, NU, NX};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Augmented QP state: `x` (6), `(D, delta)_prev` (2), `theta`, `v_prev`.
pub const NXR: usize = NX + NU + 2;
/// QP input: `(D, delta)`, `v`, the track slack `s_t`, the friction slack `s_f`.
pub const NUR: usize = NU + 3;
/// General constraints per stage: steering rate, two half-spaces, two friction sides.
pub const NGR: usize = 5;
const THETA: usize = NX + NU;
const VPREV: usize = NX + NU + 1;
const V: usize = NU;
const ST: usize = NU + 1;
const SF: usize = NU + 2;

/// What the NMPC optimises: the paper's centre-line tracking at a fixed speed, or racing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Follow the centre line at `v_ref` ([`super::ocp`], the paper's protocol).
    #[default]
    Track,
    /// Maximise progress within the track and tyre limits (this module).
    Race,
}

impl Objective {
    /// Parses `track` or `race`.
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        match text.trim() {
            "track" => Ok(Objective::Track),
            "race" => Ok(Objective::Race),
            other => Err(crate::Error::unknown("objective", other, "track, race")),
        }
    }

    /// `track` or `race`.
    pub fn name(self) -> &'static str {
        match self {
            Objective::Track => "track",
            Objective::Race => "race",
        }
    }
}

/// The racing OCP's horizon by default: 40 stages (0.8 s), Liniger's; with 15 (0.3 s) the ORCA
/// car cannot see a hairpin early enough to brake for it and leaves the ETHZ track (docs/racing.md).
pub const RACE_HORIZON: usize = 40;

/// Settings of the racing OCP (the horizon and sample time are the [`Ocp`]'s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpccSettings {
    /// Contouring weight `q_c`, 1/m^2.
    pub q_contour: f64,
    /// Lag weight `q_l`, 1/m^2.
    pub q_lag: f64,
    /// Factor on the errors' weights at the last stage.
    pub q_terminal: f64,
    /// Reward on progress `q_v` per stage, s/m.
    pub q_progress: f64,
    /// Input-rate weights of `(D, delta, v)`.
    pub r: [f64; 3],
    /// Distance kept from each border, m (the half-spaces are shrunk by it).
    pub margin: f64,
    /// The part of `margin` that pays for a regime shift learnt one sample late, m: a racer told
    /// the plant's regime as it changes (the oracle) keeps only `margin - shift_margin` (at
    /// least 0; [`MpccSettings::told_the_regime`]). At the ETHZ track's first-lap shift the fleet car
    /// slides a centimetre further when its regime arrives one sample late (docs/racing.md,
    /// "Why the margin"), so the oracle, which is never late, needs a centimetre less. A record
    /// written before the setting existed holds none and reads as 0, what its oracle kept.
    #[serde(default)]
    pub shift_margin: f64,
    /// Share of the tyres' peak lateral force the plan may use.
    pub friction_use: f64,
    /// L1 weights of the slacks `(s_t per m, s_f per m/s^2)`: exact penalties above the
    /// constraints' multipliers.
    pub slack_l1: [f64; 2],
    /// Quadratic weight of the slacks (keeps the QP strictly convex).
    pub slack_l2: f64,
    /// Largest progress speed `v`, m/s.
    pub v_max: f64,
    /// Full-step iterations on a cold start (no plan to start from).
    pub cold_iterations: usize,
    /// Levenberg-Marquardt weights `lambda` on the change of `(D, delta, v)` from the
    /// linearisation point, `lambda_j (u_j - u_bar_j)^2` per stage: they damp each sample's step
    /// without moving the iteration's fixed point (docs/racing.md, "Real time").
    pub proximal: [f64; 3],
    /// Most damped iterations per sample of the converged racer (`--solver sqp`); RTI takes one.
    pub sqp_max_iterations: usize,
    /// The converged racer stops when an iteration moves the applied input `(D, delta)` by less
    /// than this share of its range (docs/racing.md, "The converged racer").
    pub sqp_tol: f64,
    /// Weight of the terminal speed ceiling, s^2/m^2 (0: none): with a weight, the racer plans an
    /// offline racing line for its car at its margin (`track::raceline`) and penalises
    /// `w (vx_H - v_line(theta_H))^2` where the plan's last speed is above the line's at its
    /// progress, the line's speed profile recomputed for the grip of each solve (docs/racing.md,
    /// "Following the line").
    #[serde(skip_serializing_if = "is_zero")]
    pub terminal_speed: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// The largest weight a racing setting may take (see [`MpccSettings::validate`]).
pub const MAX_WEIGHT: f64 = 1e8;
/// The largest progress speed bound, m/s (the f1tenth car's default is 25.8).
pub const MAX_SPEED: f64 = 1000.0;

impl Default for MpccSettings {
    fn default() -> Self {
        MpccSettings {
            q_contour: 0.1,
            q_lag: 1000.0,
            q_terminal: 10.0,
            q_progress: 4.0,
            r: [0.1, 1.0, 0.01],
            margin: 0.05,
            shift_margin: 0.01,
            friction_use: 0.95,
            slack_l1: [1000.0, 10.0],
            slack_l2: 1.0,
            v_max: 6.0,
            cold_iterations: 5,
            proximal: [3.0, 3.0, 0.0],
            sqp_max_iterations: 4,
            sqp_tol: 1e-2,
            terminal_speed: 0.0,
        }
    }
}

impl MpccSettings {
    /// The defaults for `car`: the margins and the progress speed's bound scale with the car's
    /// track ([`CarParams::track_scale`]: 0.215 m, 0.043 m and 25.8 m/s for f1tenth on the ETHZ
    /// track scaled by 4.3); the weights are the ORCA car's.
    ///
    /// [`CarParams::track_scale`]: crate::vehicle::CarParams::track_scale
    pub fn for_car(car: &crate::vehicle::CarParams) -> Self {
        let d = Self::default();
        let s = car.track_scale();
        MpccSettings { margin: d.margin * s, shift_margin: d.shift_margin * s, v_max: d.v_max * s, ..d }
    }

    /// The settings of a racer that is told the plant's regime as it changes (the oracle): it
    /// learns no shift late, so it keeps `max(margin - shift_margin, 0)` from the borders.
    pub fn told_the_regime(&self) -> Self {
        MpccSettings { margin: (self.margin - self.shift_margin).max(0.0), shift_margin: 0.0, ..self.clone() }
    }

    /// Checks the settings against `track` (the margin must leave some width); the error names
    /// the field.
    pub fn validate(&self, track: &Track) -> Result<(), crate::Error> {
        // weights enter the QP squared with the plan's deviations: beyond 1e8 (the defaults are
        // 0.01-1000) they overflow or drown the rest, and every solve comes back non-finite
        let positive = |f: &str, v: f64| -> Result<(), crate::Error> {
            if v.is_finite() && v > 0.0 && v <= MAX_WEIGHT {
                Ok(())
            } else {
                Err(crate::Error::setting(format!("race.{f}"), v, format!("in (0, {MAX_WEIGHT:e}]")))
            }
        };
        positive("q_contour", self.q_contour)?;
        positive("q_lag", self.q_lag)?;
        positive("q_terminal", self.q_terminal)?;
        if !(self.v_max.is_finite() && self.v_max > 0.0 && self.v_max <= MAX_SPEED) {
            return Err(crate::Error::setting("race.v_max", self.v_max, format!("in (0, {MAX_SPEED}] m/s")));
        }
        positive("slack_l2", self.slack_l2)?;
        if !(self.q_progress.is_finite() && (0.0..=MAX_WEIGHT).contains(&self.q_progress)) {
            return Err(crate::Error::setting(
                "race.q_progress",
                self.q_progress,
                format!("in [0, {MAX_WEIGHT:e}]"),
            ));
        }
        for (i, v) in self.r.iter().enumerate() {
            positive(&format!("r[{i}]"), *v)?;
        }
        for (i, v) in self.slack_l1.iter().enumerate() {
            positive(&format!("slack_l1[{i}]"), *v)?;
        }
        for (i, v) in self.proximal.iter().enumerate() {
            if !(v.is_finite() && (0.0..=MAX_WEIGHT).contains(v)) {
                return Err(crate::Error::setting(
                    format!("race.proximal[{i}]"),
                    *v,
                    format!("in [0, {MAX_WEIGHT:e}]"),
                ));
            }
        }
        if self.sqp_max_iterations == 0 || self.sqp_max_iterations > 100 {
            return Err(crate::Error::setting(
                "race.sqp_max_iterations",
                self.sqp_max_iterations,
                "in 1..=100",
            ));
        }
        if !(self.sqp_tol.is_finite() && self.sqp_tol >= 0.0) {
            return Err(crate::Error::setting("race.sqp_tol", self.sqp_tol, "finite and >= 0"));
        }
        if !(self.terminal_speed.is_finite() && (0.0..=MAX_WEIGHT).contains(&self.terminal_speed)) {
            return Err(crate::Error::setting(
                "race.terminal_speed",
                self.terminal_speed,
                format!("finite and in [0, {MAX_WEIGHT:e}]"),
            ));
        }
        if self.cold_iterations == 0 || self.cold_iterations > 100 {
            return Err(crate::Error::setting("race.cold_iterations", self.cold_iterations, "in 1..=100"));
        }
        if !(self.friction_use.is_finite() && self.friction_use > 0.0 && self.friction_use <= 1.0) {
            return Err(crate::Error::setting("race.friction_use", self.friction_use, "in (0, 1]"));
        }
        let Some(width) = track.width() else {
            return Err(crate::Error::setting(
                "race.track",
                track.name(),
                "a track with a width (racing keeps the car between its borders)",
            ));
        };
        let half = 0.5 * width;
        if !(self.margin.is_finite() && self.margin >= 0.0 && self.margin < half) {
            return Err(crate::Error::setting(
                "race.margin",
                self.margin,
                format!("in [0, {half:.3}) m (the track's half-width)"),
            ));
        }
        if !(self.shift_margin.is_finite() && self.shift_margin >= 0.0) {
            return Err(crate::Error::setting("race.shift_margin", self.shift_margin, "finite and >= 0 m"));
        }
        Ok(())
    }
}

/// The Riccati interior point's settings for the racing QPs: tolerances 1e-7 (the tracking QPs'
/// 1e-9 and 1e-12 cost the racing QP's L1 slacks 42 iterations on average, half of them at the
/// limit), and a cold start: the warm start keeps the previous primal point but resets the
/// multipliers, and the slacks' bounds carry multipliers near their L1 weights (1000), far from
/// the reset. The cold start begins at the linearisation point the controller leaves in the
/// solution (on the linearised track), with the slack bounds' multipliers at their L1 weights
/// (from the cost gradient) and a complementarity of 0.1: median 15 iterations per QP on a wet
/// ETHZ race where the plain cold start (inputs at mid-bounds, `1 / s` multipliers) took 20 at
/// the looser 1e-6 (docs/racing.md, "Real time").
pub fn race_qp_settings() -> crate::control::qp::riccati::RiccatiSettings {
    crate::control::qp::riccati::RiccatiSettings {
        tol: 1e-7,
        tol_comp: 1e-7,
        warm_start: false,
        primal_guess: true,
        cold_start_mu: 0.1,
        bound_multipliers_from_gradient: true,
        ..Default::default()
    }
}

/// The centre line at `theta` as the contouring cost needs it: point, unit tangent, curvature and
/// the parametrisation's speed `|c'(theta)|`.
#[derive(Clone, Copy, Debug)]
pub struct CentrePoint {
    /// `c(theta)`.
    pub point: [f64; 2],
    /// Unit tangent `(cos phi, sin phi)`.
    pub tangent: [f64; 2],
    /// Signed curvature, 1/m.
    pub curvature: f64,
    /// `|c'(theta)|` (1 for an exact arc-length parametrisation).
    pub speed: f64,
}

impl CentrePoint {
    /// The centre line of `track` at `theta`.
    pub fn at(track: &Track, theta: f64) -> Self {
        let (p, d1, d2) = track.centre().eval(theta);
        let speed = d1[0].hypot(d1[1]);
        let tangent = [d1[0] / speed, d1[1] / speed];
        let curvature = (d1[0] * d2[1] - d1[1] * d2[0]) / (speed * speed * speed);
        CentrePoint { point: p, tangent, curvature, speed }
    }

    /// Contouring and lag errors `(e_c, e_l)` of the position `p`.
    pub fn errors(&self, p: [f64; 2]) -> (f64, f64) {
        let (dx, dy) = (p[0] - self.point[0], p[1] - self.point[1]);
        let [c, s] = self.tangent;
        (s * dx - c * dy, -c * dx - s * dy)
    }

    /// Gradients of `(e_c, e_l)` with respect to `(X, Y, theta)` at the position `p`:
    /// `de_c/dtheta = -kappa |c'| e_l`, `de_l/dtheta = |c'| (1 + kappa e_c)`.
    pub fn gradients(&self, p: [f64; 2]) -> ([f64; 3], [f64; 3]) {
        let (ec, el) = self.errors(p);
        let [c, s] = self.tangent;
        let k = self.curvature * self.speed;
        ([s, -c, -k * el], [-c, -s, self.speed + k * ec])
    }
}

/// Largest lateral acceleration the plan may use with the model parameters `model` of `ocp`:
/// `friction_use (mu / mass) (D_f + D_r) / m` with the grip of the physics model's regime or the
/// blend's `sum_i w_i mu_i / mass_i`.
pub fn lateral_limit(ocp: &Ocp, model: &[f64], friction_use: f64) -> f64 {
    let grip = match &ocp.model {
        ModelKind::Physics if model.len() >= 2 => model[0] / model[1],
        ModelKind::Physics => 1.0,
        ModelKind::Ensemble { specialists } => Regime::implied(model, specialists.iter().map(|(_, r)| r)).1,
    };
    let car = &ocp.car;
    friction_use * grip * (car.front.d + car.rear.d) / car.m
}

/// The racing NMPC: the MPCC above, one QP per sample (RTI), or damped iterations at each sample
/// until the applied input settles ([`Mpcc::converged`]).
pub struct Mpcc<Q: QpSolver> {
    /// The settings it was built with.
    pub settings: MpccSettings,
    /// Iterate at each sample ([`Mpcc::converged`]), with this wall-time budget per solve.
    converged: Option<Option<f64>>,
    /// The QP holds a preparation's linearisation of the current plan, for the model
    /// `prepared_model`, made in `preparation_s`.
    prepared: bool,
    prepared_model: Vec<f64>,
    /// The cap on the grip of the friction limit ([`NmpcSolver::cap_grip`]).
    grip_cap: Option<f64>,
    preparation_s: f64,
    track: Track,
    half_width: f64,
    qp: OcpQp,
    sol: QpSolution,
    qp_solver: Q,
    eval: StageEval,
    /// The plan: states `x_0..x_H`, inputs `u_0..u_{H-1}`, progress `theta_0..theta_H`, progress
    /// speeds `v_0..v_{H-1}`.
    x: Vec<f64>,
    u: Vec<f64>,
    theta: Vec<f64>,
    v: Vec<f64>,
    /// The previous sample's progress speed (the rate cost's `v_{-1}`).
    v_prev: f64,
    initialized: bool,
    lin0: ([f64; NX], [f64; NU]),
    /// The largest slacks `(s_t, s_f)` of the last solve.
    last_slack: [f64; 2],
    /// The terminal speed ceiling ([`MpccSettings::terminal_speed`]).
    ceiling: Option<SpeedCeiling>,
}

impl<Q: QpSolver> Mpcc<Q> {
    /// The racing solver for `ocp` on `track` with the QP backend `qp_solver`.
    pub fn new(ocp: &Ocp, track: &Track, settings: MpccSettings, qp_solver: Q) -> Result<Self, crate::Error> {
        settings.validate(track)?;
        let h = ocp.horizon();
        let dims = Dims { n: h, nx: NXR, nu: NUR, ng: NGR };
        let mut qp = OcpQp::new(dims);
        let lim = ocp.limits();
        let ts = ocp.settings.ts;
        for k in 0..h {
            let b = &mut qp.b[k * NXR * NUR..(k + 1) * NXR * NUR];
            // the augmented state copies the inputs and integrates the progress
            b[NX * NUR] = 1.0;
            b[(NX + 1) * NUR + 1] = 1.0;
            b[THETA * NUR + V] = ts;
            b[VPREV * NUR + V] = 1.0;
            qp.a[k * NXR * NXR + THETA * NXR + THETA] = 1.0;
            let (lo, hi) = (&mut qp.u_lb[k * NUR..(k + 1) * NUR], &mut qp.u_ub[k * NUR..(k + 1) * NUR]);
            lo[..3].copy_from_slice(&[lim.duty[0], -lim.steer, 0.0]);
            hi[..3].copy_from_slice(&[lim.duty[1], lim.steer, settings.v_max]);
            lo[ST] = 0.0;
            lo[SF] = 0.0;
            // the steering rate: delta_k - delta_{k-1}
            let g = k * NGR;
            qp.cg[g * NXR + NX + 1] = -1.0;
            qp.dg[g * NUR + 1] = 1.0;
            qp.g_lb[g] = -lim.steer_rate * ts;
            qp.g_ub[g] = lim.steer_rate * ts;
            // the slacks' signs in the soft rows: upper sides minus, lower sides plus
            qp.dg[(g + 1) * NUR + ST] = -1.0;
            qp.dg[(g + 2) * NUR + ST] = 1.0;
            qp.dg[(g + 3) * NUR + SF] = -1.0;
            qp.dg[(g + 4) * NUR + SF] = 1.0;
            // the constant part of the cost: rates, progress reward, slacks
            let s = &settings;
            let q = &mut qp.q_mat[k * NXR * NXR..(k + 1) * NXR * NXR];
            q[NX * NXR + NX] = 2.0 * s.r[0];
            q[(NX + 1) * NXR + NX + 1] = 2.0 * s.r[1];
            q[VPREV * NXR + VPREV] = 2.0 * s.r[2];
            let sm = &mut qp.s_mat[k * NUR * NXR..(k + 1) * NUR * NXR];
            sm[NX] = -2.0 * s.r[0];
            sm[NXR + NX + 1] = -2.0 * s.r[1];
            sm[V * NXR + VPREV] = -2.0 * s.r[2];
            // (the rate weights plus the proximal term on (D, delta, v): `fill`)
            let rm = &mut qp.r_mat[k * NUR * NUR..(k + 1) * NUR * NUR];
            rm[ST * NUR + ST] = 2.0 * s.slack_l2;
            rm[SF * NUR + SF] = 2.0 * s.slack_l2;
            // (the linear terms of the progress reward and of the proximal term: `fill`)
            let r = &mut qp.r[k * NUR..(k + 1) * NUR];
            r[ST] = s.slack_l1[0];
            r[SF] = s.slack_l1[1];
        }
        qp.hessian_psd = true;
        let half_width = 0.5 * track.width().expect("validate() checked the width");
        let ceiling = if settings.terminal_speed > 0.0 {
            let line_settings = RacingLineSettings {
                margin: settings.margin,
                friction_use: settings.friction_use,
                ..RacingLineSettings::for_car(&ocp.car)
            };
            let line = RacingLine::plan(track, &ocp.car, &Regime::NOMINAL, &line_settings)?;
            Some(SpeedCeiling::new(&line, &ocp.car, &Regime::NOMINAL, &line_settings, track.length()))
        } else {
            None
        };
        Ok(Mpcc {
            settings,
            converged: None,
            prepared: false,
            grip_cap: None,
            prepared_model: Vec::with_capacity(ocp.np),
            preparation_s: 0.0,
            track: track.clone(),
            half_width,
            sol: QpSolution::new(dims),
            qp,
            qp_solver,
            eval: StageEval::new(ocp),
            x: vec![0.0; (h + 1) * NX],
            u: vec![0.0; h * NU],
            theta: vec![0.0; h + 1],
            v: vec![0.0; h],
            v_prev: 0.0,
            initialized: false,
            lin0: ([f64::NAN; NX], [f64::NAN; NU]),
            last_slack: [0.0; 2],
            ceiling,
        })
    }

    /// The converged racer (`--solver sqp`): at each sample it relinearises at its own last
    /// solution and solves again, at most [`MpccSettings::sqp_max_iterations`] times, until an
    /// iteration moves the applied input by less than [`MpccSettings::sqp_tol`] of its range (a
    /// proximal-point iteration: each QP's Levenberg-Marquardt term is centred at the iterate, so
    /// its fixed points are the OCP's). Before an iteration that would end past `deadline_s`
    /// (measured by the slowest one so far) it stops with [`SolveStatus::Deadline`] and returns
    /// the iterate, as the tracking SQP does.
    pub fn converged(mut self, deadline_s: Option<f64>) -> Result<Self, crate::Error> {
        if let Some(d) = deadline_s {
            if !(d.is_finite() && d > 0.0) {
                return Err(crate::Error::setting("sqp.deadline_s", d, "finite and positive (seconds)"));
            }
        }
        self.converged = Some(deadline_s);
        Ok(self)
    }

    /// The plan's progress `theta_0..theta_H` and progress speeds `v_0..v_{H-1}`.
    pub fn progress(&self) -> (&[f64], &[f64]) {
        (&self.theta, &self.v)
    }

    /// The largest slacks `(s_t, s_f)` of the last solve: m beyond the shrunk track, m/s^2 beyond
    /// the friction limit.
    pub fn slack(&self) -> [f64; 2] {
        self.last_slack
    }

    /// The QP of the last iteration.
    pub fn qp(&self) -> &OcpQp {
        &self.qp
    }

    /// The last QP's solution (augmented states and inputs, [`NXR`] and [`NUR`] per stage).
    pub fn qp_solution(&self) -> &QpSolution {
        &self.sol
    }

    /// The half-width the half-spaces are built from (the track's), m.
    pub fn half_width(&self) -> f64 {
        self.half_width
    }

    /// The plan's progress brought back to the lap it is on (`theta_0` in `[0, len)` after a
    /// lap).
    fn unwrap_progress(&mut self) {
        let len = self.track.length();
        if self.theta[0] >= len {
            self.theta.iter_mut().for_each(|t| *t -= len);
        }
    }

    /// A cold start: the centre line ahead of the car's projection at its speed, the input that
    /// was applied last.
    fn cold_start(&mut self, ocp: &Ocp, x0: &[f64; NX], u_prev: &[f64; NU]) {
        let h = ocp.horizon();
        let ts = ocp.settings.ts;
        let s0 = self.track.project([x0[0], x0[1]], None).s;
        let speed = x0[3].max(0.5);
        self.x[..NX].copy_from_slice(x0);
        for k in 0..=h {
            self.theta[k] = s0 + k as f64 * ts * speed;
            if k > 0 {
                let c = CentrePoint::at(&self.track, self.theta[k]);
                let psi = x0[2] + wrap_angle(c.tangent[1].atan2(c.tangent[0]) - x0[2]);
                self.x[k * NX..(k + 1) * NX].copy_from_slice(&[c.point[0], c.point[1], psi, speed, 0.0, 0.0]);
            }
        }
        for k in 0..h {
            self.u[k * NU..(k + 1) * NU].copy_from_slice(u_prev);
            self.v[k] = speed;
        }
        self.v_prev = speed;
        self.initialized = true;
    }

    /// Fills the QP at the current plan, from the stage tape's outputs, with the lateral limit
    /// `a_max` (the parameters' grip).
    fn fill(&mut self, ocp: &Ocp, a_max: f64) {
        let h = ocp.horizon();
        for k in 0..h {
            self.fill_stage(k, a_max);
        }
        let s = &self.settings;
        // the progress reward and the proximal term centred at the plan's (D, delta, v):
        // lambda (u - u_bar)^2 = lambda u^2 - 2 lambda u_bar u + const
        let lam = s.proximal;
        for k in 0..h {
            let rm = &mut self.qp.r_mat[k * NUR * NUR..(k + 1) * NUR * NUR];
            rm[0] = 2.0 * (s.r[0] + lam[0]);
            rm[NUR + 1] = 2.0 * (s.r[1] + lam[1]);
            rm[V * NUR + V] = 2.0 * (s.r[2] + lam[2]);
            let r = &mut self.qp.r[k * NUR..(k + 1) * NUR];
            r[0] = -2.0 * lam[0] * self.u[k * NU];
            r[1] = -2.0 * lam[1] * self.u[k * NU + 1];
            r[V] = -s.q_progress - 2.0 * lam[2] * self.v[k];
        }
        // the contouring and lag errors, Gauss-Newton at the plan's (X, Y, theta)
        for k in 1..=h {
            let q = &mut self.qp.q_mat[k * NXR * NXR..(k + 1) * NXR * NXR];
            let ql = &mut self.qp.q[k * NXR..(k + 1) * NXR];
            let f = if k == h { s.q_terminal } else { 1.0 };
            let pos = [self.x[k * NX], self.x[k * NX + 1]];
            let cp = CentrePoint::at(&self.track, self.theta[k]);
            let (ec, el) = cp.errors(pos);
            let (gc, gl) = cp.gradients(pos);
            let z = [pos[0], pos[1], self.theta[k]];
            let idx = [0usize, 1, THETA];
            for &i in &idx {
                ql[i] = 0.0;
                for &j in &idx {
                    q[i * NXR + j] = 0.0;
                }
            }
            if k == h {
                // the terminal speed ceiling, Gauss-Newton where the plan is above it
                q[3 * NXR + 3] = 0.0;
                ql[3] = 0.0;
                if let Some(c) = self.ceiling.as_mut() {
                    c.update(a_max);
                    let vc = c.at(self.theta[h]);
                    if self.x[h * NX + 3] > vc {
                        q[3 * NXR + 3] = 2.0 * s.terminal_speed;
                        ql[3] = -2.0 * s.terminal_speed * vc;
                    }
                }
            }
            for (e, g, w) in [(ec, gc, f * s.q_contour), (el, gl, f * s.q_lag)] {
                let c0 = e - (0..3).map(|i| g[i] * z[i]).sum::<f64>();
                for a in 0..3 {
                    ql[idx[a]] += 2.0 * w * c0 * g[a];
                    for bb in 0..3 {
                        q[idx[a] * NXR + idx[bb]] += 2.0 * w * g[a] * g[bb];
                    }
                }
            }
        }
    }

    /// Stage `k`'s rows of the QP from the tape's outputs at its loaded point: the dynamics
    /// `A, B, c`, the half-spaces and the friction limit on the next state.
    fn fill_stage(&mut self, k: usize, a_max: f64) {
        let hw = self.half_width - self.settings.margin;
        // dynamics rows 0..NX: A, B and c = F - A x - B u at the plan
        let a = &mut self.qp.a[k * NXR * NXR..(k + 1) * NXR * NXR];
        let b = &mut self.qp.b[k * NXR * NUR..(k + 1) * NXR * NUR];
        self.eval.linearize_into(
            k,
            (&self.x[k * NX..(k + 1) * NX], &self.u[k * NU..(k + 1) * NU]),
            (&mut *a, NXR),
            (&mut *b, NUR),
            &mut self.qp.c[k * NXR..k * NXR + NX],
        );
        let (a, b) = (&*a, &*b);
        // the next position and lateral acceleration as rows over (x_k, u_k): p = (row 0, row 1),
        // vx omega ~ omega_bar vx + vx_bar omega - vx_bar omega_bar
        let xn = &self.x[(k + 1) * NX..(k + 2) * NX];
        // the half-spaces at the centre-line point nearest the planned position (in a hairpin
        // the plan's own progress can be centimetres away from it)
        let near = self.track.project([xn[0], xn[1]], Some(self.theta[k + 1])).s;
        let cp = CentrePoint::at(&self.track, near);
        let n = [-cp.tangent[1], cp.tangent[0]];
        let (vx, om) = (xn[3], xn[5]);
        let rows = [(1, [n[0], n[1], 0.0, 0.0]), (3, [0.0, 0.0, om, vx])];
        let g0 = k * NGR;
        for (r0, wts) in rows {
            // weights on the next state's X, Y, vx, omega
            let idx = [0usize, 1, 3, 5];
            let (mut cst, cg, dg) = (0.0, &mut self.qp.cg, &mut self.qp.dg);
            for side in 0..2 {
                let g = g0 + r0 + side;
                for j in 0..NXR {
                    cg[g * NXR + j] = idx.iter().zip(wts).map(|(i, w)| w * a[i * NXR + j]).sum();
                }
                for j in 0..NU {
                    dg[g * NUR + j] = idx.iter().zip(wts).map(|(i, w)| w * b[i * NUR + j]).sum();
                }
            }
            for (i, w) in idx.iter().zip(wts) {
                cst += w * self.qp.c[k * NXR + i];
            }
            let (lo, hi) = if r0 == 1 {
                let centre = n[0] * cp.point[0] + n[1] * cp.point[1];
                (centre - hw - cst, centre + hw - cst)
            } else {
                (-a_max + vx * om - cst, a_max + vx * om - cst)
            };
            self.qp.g_ub[g0 + r0] = hi;
            self.qp.g_lb[g0 + r0] = f64::NEG_INFINITY;
            self.qp.g_lb[g0 + r0 + 1] = lo;
            self.qp.g_ub[g0 + r0 + 1] = f64::INFINITY;
        }
    }

    /// The QP's initial augmented state: the measurement, the input applied last, the car's
    /// progress and the last progress speed (all the feedback needs besides the QP).
    fn fill_initial(&mut self, p: &Params<'_>) {
        self.qp.x0[..NX].copy_from_slice(p.x0);
        self.qp.x0[NX..NX + NU].copy_from_slice(p.u_prev);
        self.qp.x0[THETA] = self.theta[0];
        self.qp.x0[VPREV] = self.v_prev;
    }

    /// The linearisation point as the QP's primal guess, where a solver starts from it
    /// ([`RiccatiSettings::primal_guess`](crate::control::qp::riccati::RiccatiSettings)): the
    /// plan's states, inputs, progress and virtual speeds, the slacks zero.
    fn primal_guess(&mut self, h: usize, u_prev: &[f64; NU]) {
        for k in 0..=h {
            let xa = &mut self.sol.x[k * NXR..(k + 1) * NXR];
            xa[..NX].copy_from_slice(&self.x[k * NX..(k + 1) * NX]);
            if k == 0 {
                xa[NX..NX + NU].copy_from_slice(u_prev);
                xa[VPREV] = self.v_prev;
            } else {
                xa[NX..NX + NU].copy_from_slice(&self.u[(k - 1) * NU..k * NU]);
                xa[VPREV] = self.v[k - 1];
            }
            xa[THETA] = self.theta[k];
            if k < h {
                let ua = &mut self.sol.u[k * NUR..(k + 1) * NUR];
                ua[..NU].copy_from_slice(&self.u[k * NU..(k + 1) * NU]);
                ua[V] = self.v[k];
                ua[ST] = 0.0;
                ua[SF] = 0.0;
            }
        }
    }

    /// One linearisation and QP, its solution the new plan; returns the QP's status. With
    /// `prepared` the QP's data are those of [`NmpcSolver::prepare`] (the plan's own stage 0, for
    /// the parameters the caller checked) and only the initial state is filled in.
    fn iterate(
        &mut self,
        ocp: &Ocp,
        p: &Params<'_>,
        a_max: f64,
        prepared: bool,
        info: &mut SolveInfo,
    ) -> QpStatus {
        let h = ocp.horizon();
        if !prepared {
            let t0 = Instant::now();
            self.x[..NX].copy_from_slice(p.x0);
            self.eval.load(&self.x, &self.u, p.model, h);
            self.eval.eval(ocp);
            info.time.eval_s += t0.elapsed().as_secs_f64();
            self.lin0 = (*p.x0, [self.u[0], self.u[1]]);
            self.fill(ocp, a_max);
        } else {
            // the measurement enters as the initial state only (the initial value embedding);
            // stage 0 stays linearised at the plan's prediction of it
            self.x[..NX].copy_from_slice(p.x0);
        }
        self.fill_initial(p);
        self.primal_guess(h, p.u_prev);
        let t1 = Instant::now();
        let status = self.qp_solver.solve(&self.qp, &mut self.sol);
        info.time.qp_s += t1.elapsed().as_secs_f64();
        info.qp_iterations += self.sol.iterations;
        info.qp_status = status;
        info.iterations += 1;
        // a QP stopped at its iteration limit is a plan only if its slacks are plausible: the
        // interior point's iterate can be far from feasible (slacks of metres, measured on
        // f1tenth), and then the controller falls back to the last good plan instead
        let plausible = |sol: &QpSolution| {
            (0..h).all(|k| {
                let u = &sol.u[k * NUR..(k + 1) * NUR];
                u[ST] <= self.half_width && u[SF] <= a_max && u.iter().all(|v| v.is_finite())
            })
        };
        if !(status == QpStatus::Solved || status == QpStatus::MaxIterations && plausible(&self.sol)) {
            return if status == QpStatus::MaxIterations { QpStatus::Failed } else { status };
        }
        let mut slack = [0.0f64; 2];
        for k in 0..h {
            let uq = &self.sol.u[k * NUR..(k + 1) * NUR];
            self.u[k * NU..(k + 1) * NU].copy_from_slice(&uq[..NU]);
            self.v[k] = uq[V];
            slack[0] = slack[0].max(uq[ST]);
            slack[1] = slack[1].max(uq[SF]);
            let xq = &self.sol.x[(k + 1) * NXR..(k + 2) * NXR];
            self.x[(k + 1) * NX..(k + 2) * NX].copy_from_slice(&xq[..NX]);
            self.theta[k + 1] = xq[THETA];
        }
        self.last_slack = slack;
        info.objective = self.sol.objective;
        status
    }
}

/// `a` wrapped to `(-pi, pi]`.
fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

impl<Q: QpSolver> Mpcc<Q> {
    /// `a_max` under the grip cap, if any.
    fn capped(&self, ocp: &Ocp, a_max: f64) -> f64 {
        let car = &ocp.car;
        match self.grip_cap {
            Some(g) if g.is_finite() && g > 0.0 => {
                a_max.min(self.settings.friction_use * g * (car.front.d + car.rear.d) / car.m)
            }
            _ => a_max,
        }
    }
}

impl<Q: QpSolver> NmpcSolver for Mpcc<Q> {
    fn cap_grip(&mut self, grip: Option<f64>) {
        if grip != self.grip_cap {
            // the prepared linearisation holds the old limit
            self.grip_cap = grip;
            self.prepared = false;
        }
    }
    fn solve(&mut self, ocp: &Ocp, p: &Params<'_>) -> SolveInfo {
        let start = Instant::now();
        let mut info = SolveInfo::start();
        let finite = p.x0.iter().chain(p.u_prev).chain(p.model).all(|v| v.is_finite());
        if !finite {
            info.status = SolveStatus::InvalidInput;
            info.time.total_s = start.elapsed().as_secs_f64();
            return info;
        }
        let cold = !self.initialized;
        if cold {
            self.cold_start(ocp, p.x0, p.u_prev);
        }
        // a preparation of this plan for these parameters is this solve's first linearisation
        let prepared = self.prepared && !cold && self.prepared_model.as_slice() == p.model;
        self.prepared = false;
        if prepared {
            info.time.preparation_s = self.preparation_s;
        }
        // the progress starts at the car's projection, unwrapped to the plan's lap
        self.unwrap_progress();
        let len = self.track.length();
        let s0 = self.track.project([p.x0[0], p.x0[1]], Some(self.theta[0])).s;
        self.theta[0] += wrap_signed(s0 - self.theta[0], len);
        let a_max = self.capped(ocp, lateral_limit(ocp, p.model, self.settings.friction_use));
        // a cold start relinearises a few times at the same sample (the first linearisation is
        // the centre line's); the converged racer until the applied input settles
        let (iterations, settle) = match (cold, self.converged) {
            (true, _) => (self.settings.cold_iterations, false),
            (false, None) => (1, false),
            (false, Some(_)) => (self.settings.sqp_max_iterations, true),
        };
        let lim = ocp.limits();
        let range = [lim.duty[1] - lim.duty[0], 2.0 * lim.steer];
        let mut status = if settle { SolveStatus::MaxIterations } else { SolveStatus::Solved };
        let mut slowest = 0.0f64;
        for it in 0..iterations {
            if let Some(Some(d)) = self.converged {
                if it > 0 && start.elapsed().as_secs_f64() + slowest > d {
                    status = SolveStatus::Deadline;
                    break;
                }
            }
            let t_it = Instant::now();
            let before = [self.u[0], self.u[1]];
            let qs = self.iterate(ocp, p, a_max, prepared && it == 0, &mut info);
            slowest = slowest.max(t_it.elapsed().as_secs_f64());
            if !matches!(qs, QpStatus::Solved | QpStatus::MaxIterations) {
                status =
                    if qs == QpStatus::NonFinite { SolveStatus::NonFinite } else { SolveStatus::QpFailure };
                break;
            }
            // the first iteration's step is from the shifted plan, not a solution at this sample
            let step =
                ((self.u[0] - before[0]) / range[0]).abs().max(((self.u[1] - before[1]) / range[1]).abs());
            if settle && it > 0 && step <= self.settings.sqp_tol {
                status = SolveStatus::Solved;
                break;
            }
        }
        if status.usable() && !self.x.iter().chain(&self.u).chain(&self.theta).all(|v| v.is_finite()) {
            status = SolveStatus::NonFinite;
        }
        info.status = status;
        info.kkt = f64::NAN;
        info.slack = self.last_slack;
        let t = start.elapsed().as_secs_f64();
        info.time.other_s = t - info.time.eval_s - info.time.qp_s;
        info.time.total_s = t;
        info
    }

    fn plan(&self) -> (&[f64], &[f64]) {
        (&self.x, &self.u)
    }

    fn shift(&mut self, ocp: &Ocp, model: &[f64]) {
        self.prepared = false;
        let h = ocp.horizon();
        let ts = ocp.settings.ts;
        self.v_prev = self.v[0];
        self.eval.shift_plan(ocp, &mut self.x, &mut self.u, model);
        self.theta.copy_within(1.., 0);
        self.v.copy_within(1.., 0);
        if h >= 2 {
            self.v[h - 1] = self.v[h - 2];
        }
        self.theta[h] = self.theta[h - 1] + ts * self.v[h - 1];
    }

    /// RTI's preparation phase: the tape evaluated along the shifted plan (its stage 0 at the
    /// plan's own `x_0`, the prediction of the next measurement) and every QP datum but the
    /// initial state filled, so that the next solve is the QP alone. The QP's stage-0 dynamics
    /// are then the linearisation at the prediction, `x_1 = F(x_bar_0, u_bar_0) + A (x_0 -
    /// x_bar_0) + B (u_0 - u_bar_0)`, with the measured `x_0`.
    fn prepare(&mut self, ocp: &Ocp, model: &[f64]) {
        self.prepared = false;
        if !self.initialized || !model.iter().all(|v| v.is_finite()) || model.len() != ocp.np {
            return;
        }
        let t = Instant::now();
        self.unwrap_progress();
        let a_max = self.capped(ocp, lateral_limit(ocp, model, self.settings.friction_use));
        self.eval.load(&self.x, &self.u, model, ocp.horizon());
        self.eval.eval(ocp);
        let x0: [f64; NX] = std::array::from_fn(|i| self.x[i]);
        self.lin0 = (x0, [self.u[0], self.u[1]]);
        self.fill(ocp, a_max);
        self.prepared_model.clear();
        self.prepared_model.extend_from_slice(model);
        self.prepared = true;
        self.preparation_s = t.elapsed().as_secs_f64();
    }

    fn reset(&mut self) {
        self.prepared = false;
        self.initialized = false;
    }

    fn name(&self) -> String {
        let mode = if self.converged.is_some() { "sqp" } else { "rti" };
        format!("race-{mode}/{}", self.qp_solver.name())
    }

    fn linearization(&self) -> Option<([f64; NX], [f64; NU])> {
        Some(self.lin0)
    }

    fn deadline_s(&self) -> Option<f64> {
        self.converged.flatten()
    }
}

/// `d` reduced to `(-len/2, len/2]` (a difference of arc lengths on a closed track).
fn wrap_signed(d: f64, len: f64) -> f64 {
    let w = (d + 0.5 * len).rem_euclid(len) - 0.5 * len;
    if w <= -0.5 * len {
        w + len
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contouring_gradients_match_finite_differences() {
        let track = Track::builtin();
        let mut rng = crate::util::rng::Rng::new(7);
        for _ in 0..200 {
            let theta = rng.uniform() * track.length();
            let c = CentrePoint::at(&track, theta);
            let p = [c.point[0] + 0.2 * (rng.uniform() - 0.5), c.point[1] + 0.2 * (rng.uniform() - 0.5)];
            let (gc, gl) = c.gradients(p);
            let e = |z: [f64; 3]| CentrePoint::at(&track, z[2]).errors([z[0], z[1]]);
            let z = [p[0], p[1], theta];
            for i in 0..3 {
                let h = 1e-6;
                let (mut zp, mut zm) = (z, z);
                zp[i] += h;
                zm[i] -= h;
                let (ecp, elp) = e(zp);
                let (ecm, elm) = e(zm);
                let (dc, dl) = ((ecp - ecm) / (2.0 * h), (elp - elm) / (2.0 * h));
                assert!((dc - gc[i]).abs() < 1e-5 * (1.0 + dc.abs()), "de_c/dz{i}: {dc} vs {}", gc[i]);
                assert!((dl - gl[i]).abs() < 1e-5 * (1.0 + dl.abs()), "de_l/dz{i}: {dl} vs {}", gl[i]);
            }
        }
    }

    #[test]
    fn wrapping() {
        assert!((wrap_signed(17.0, 17.8) - (17.0 - 17.8)).abs() < 1e-12);
        assert!((wrap_signed(-0.3, 17.8) + 0.3).abs() < 1e-12);
        let pi = std::f64::consts::PI;
        assert!((wrap_angle(2.5 * pi) - 0.5 * pi).abs() < 1e-12);
        assert!((wrap_angle(-0.75 * pi) + 0.75 * pi).abs() < 1e-12);
    }
}
