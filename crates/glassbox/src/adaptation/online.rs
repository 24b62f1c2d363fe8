//! The Governor in the loop: from each measured transition `(x_{k-1}, u_{k-1}) -> x_k` it
//! re-estimates the blend weights (DESIGN 2.4) that are injected into the ensemble OCP as
//! parameters before the next solve. Nothing is rebuilt when the weights change.
//!
//! The specialists' own accelerations `Psi_i(z_{k-1})` come from the ensemble OCP's
//! `specialist_values` tape (the same graph the solver differentiates), evaluated once per sample
//! at one point; the Governor then solves its simplex QP over the window. As RTI splits
//! preparation from feedback, so does the Governor: the specialists are evaluated as soon as
//! `u_{k-1}` is applied ([`Adaptation::prepare`], while the plant moves), and the measurement
//! `x_k` only adds the transition and solves the QP ([`Adaptation::feedback`]) — for the paper's
//! Governor. The consistent Governor needs the end point `Psi_i(x_k, u_{k-1})` too: the
//! preparation after the solve of sample `k` evaluates it, closes the transition and solves the
//! QP, and the feedback only reports what that did (the transition enters one sample later; see
//! [`super::governor`]). Allocation-free after construction.

use crate::adaptation::governor::{Governor, GovernorKind, GovernorSettings, UpdateStatus};
use crate::control::ocp::{ModelKind, Ocp};
use crate::specialist::operating_box;
use crate::specialist::OperatingBox;
use crate::vehicle::{CarParams, NU, NV, NX, NZ};
use serde::Serialize;
use sx::{Function, Workspace};

/// What the Governor did with a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GovernorStatus {
    /// The weights were re-estimated from the new transition.
    Updated,
    /// The transition had a non-finite measurement or prediction: not added to the window, weights
    /// unchanged.
    Rejected,
    /// The weights are frozen (the baseline controller): the specialists are evaluated, not fitted.
    Frozen,
    /// No transition yet (first sample), or the model is not an ensemble.
    Idle,
    /// The transition missed the blend's prediction by more than the surprise
    /// ([`GovernorSettings::surprise`]): the window was cut at it and the weights re-fitted at the
    /// feedback, unsmoothed, for this sample's solve.
    Surprised,
}

impl GovernorStatus {
    /// The name used in CSV and JSON (`updated`, `rejected`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            GovernorStatus::Updated => "updated",
            GovernorStatus::Rejected => "rejected",
            GovernorStatus::Frozen => "frozen",
            GovernorStatus::Idle => "idle",
            GovernorStatus::Surprised => "surprised",
        }
    }
}

/// The Governor's residual scales for `car`: the standard deviations of the nominal model's
/// accelerations over 2000 uniform samples of the operating box (seed 1), so that `omega'` does not
/// dominate `vx'` and `vy'`.
pub fn output_scales(car: &CarParams) -> [f64; NV] {
    operating_box::nominal_output_scales(car)
}

/// The Governor with the specialists' value tape of an ensemble OCP.
#[derive(Clone, Debug)]
pub struct Adaptation {
    /// The simplex QP over the window, with its smoothing.
    pub governor: Governor,
    /// When false the weights stay as they are (the `frozen` baseline); the specialists are still
    /// evaluated so that the prediction error can be reported.
    pub adapt: bool,
    values: Function,
    ws: Workspace,
    z: [f64; NZ],
    flat: Vec<f64>,
    psi: Vec<[f64; NV]>,
    /// Weights before the last update (those that made the last one-step prediction).
    w_before: Vec<f64>,
    /// The prepared transition's start `x_{k-1}` (velocities used), and whether it is prepared and
    /// its values finite.
    x_prev: [f64; NX],
    prepared: Option<bool>,
    /// Consistent Governor: the open transition's start input, the end-point values
    /// `Psi_i(x_k, u_{k-1})`, their trapezoidal average, and what the update made in the last
    /// preparation did (reported at the next feedback).
    u_prev: [f64; NU],
    psi_end: Vec<[f64; NV]>,
    psi_avg: Vec<[f64; NV]>,
    pending: Option<GovernorStatus>,
    /// The surprise check's gated blend `F(x, u; w)` (the ensemble's stage value tape: only the
    /// specialists in the blend are evaluated), its workspace, inputs and outputs.
    blend_tape: Function,
    blend_ws: Workspace,
    blend_in: Vec<f64>,
    blend_out: [f64; NX],
    /// How many transitions cut the window at a surprise.
    surprises: usize,
    /// Where the specialists' errors are known (their training box): transitions outside it are
    /// not checked for a surprise. `None`: everywhere (exact models).
    trusted: Option<OperatingBox>,
}

impl Adaptation {
    /// A Governor for the specialists of the ensemble `ocp`, starting at the weights `initial`.
    pub fn new(ocp: &Ocp, settings: GovernorSettings, initial: &[f64]) -> Result<Self, crate::Error> {
        let (ModelKind::Ensemble { specialists }, Some(values)) = (&ocp.model, &ocp.specialist_values) else {
            return Err(crate::Error::Unsupported("the Governor needs an ensemble OCP".into()));
        };
        if initial.len() != ocp.np {
            return Err(crate::Error::Mismatch {
                what: "governor.initial: one weight per specialist".into(),
                expected: ocp.np,
                found: initial.len(),
            });
        }
        let n = ocp.np;
        let mut governor = Governor::new(settings, initial)?;
        let regimes: Vec<_> = specialists.iter().map(|s| s.1).collect();
        governor.set_regimes(&regimes);
        Ok(Adaptation {
            governor,
            adapt: true,
            ws: values.workspace(),
            values: values.clone(),
            z: [0.0; NZ],
            flat: vec![0.0; NV * n],
            psi: vec![[0.0; NV]; n],
            w_before: initial.to_vec(),
            x_prev: [0.0; NX],
            prepared: None,
            u_prev: [0.0; NU],
            psi_end: vec![[0.0; NV]; n],
            psi_avg: vec![[0.0; NV]; n],
            pending: None,
            blend_ws: ocp.stage_value.workspace(),
            blend_in: vec![0.0; ocp.stage_value.n_inputs()],
            blend_tape: ocp.stage_value.clone(),
            blend_out: [0.0; NX],
            surprises: 0,
            trusted: None,
        })
    }

    /// The default (consistent) Governor for the ensemble `ocp` of `car`, with the car's residual
    /// scales ([`output_scales`]), starting at the library's nominal specialist (the regime
    /// `(1, 1, 1)`; uniform weights if the library has none).
    pub fn for_ocp(ocp: &Ocp, car: &CarParams) -> Result<Self, crate::Error> {
        let settings = GovernorSettings { scales: output_scales(car), ..GovernorSettings::default() };
        let n = ocp.np.max(1);
        let nominal = match &ocp.model {
            ModelKind::Ensemble { specialists } => {
                specialists.iter().position(|s| s.1 == crate::vehicle::Regime::NOMINAL)
            }
            ModelKind::Physics => None,
        };
        let initial: Vec<f64> = match nominal {
            Some(i) => (0..ocp.np).map(|k| if k == i { 1.0 } else { 0.0 }).collect(),
            None => vec![1.0 / n as f64; ocp.np],
        };
        Self::new(ocp, settings, &initial)
    }

    /// What a library records of its specialists: the size of their errors (the model-error
    /// floor, [`Governor::set_model_error`]) and, for learned specialists, the box they were
    /// trained on. Outside that box a transition is not checked for a surprise
    /// ([`GovernorSettings::surprise`]): there a large miss may be the networks' own error (tier
    /// 3a's tracking library racing: residuals up to 0.30 without any shift), not a new regime.
    pub fn set_library(&mut self, set: &crate::specialist::tier::SpecialistSet) {
        if let Some(e) = set.model_error {
            self.governor.set_model_error(e);
        }
        self.trusted = match set.tier {
            crate::specialist::tier::Tier::Adam | crate::specialist::tier::Tier::Hybrid => {
                Some(set.operating_box)
            }
            crate::specialist::tier::Tier::Ode | crate::specialist::tier::Tier::NoisyOde => None,
        };
    }

    /// How many transitions surprised the blend and cut the window ([`GovernorStatus::Surprised`]).
    pub fn surprises(&self) -> usize {
        self.surprises
    }

    /// The current (smoothed) weights: the OCP's model parameters.
    pub fn weights(&self) -> &[f64] {
        self.governor.weights()
    }

    /// Weights that made the prediction of the last observed transition.
    pub fn weights_before(&self) -> &[f64] {
        &self.w_before
    }

    /// The specialists' accelerations at the last observed `z_{k-1}`.
    pub fn values(&self) -> &[[f64; NV]] {
        &self.psi
    }

    /// Evaluates every specialist at `z` (into [`Adaptation::values`]); false if a value is not
    /// finite.
    pub fn eval(&mut self, z: &[f64; NZ]) -> bool {
        self.z = *z;
        self.values.eval_full(&self.z, &mut self.flat, &mut self.ws).expect("buffers sized by new()");
        for (i, p) in self.psi.iter_mut().enumerate() {
            p.copy_from_slice(&self.flat[NV * i..NV * (i + 1)]);
        }
        self.flat.iter().all(|v| v.is_finite())
    }

    /// The blend `sum_i w_i Psi_i` of the last evaluated values with weights `w`.
    pub fn blend(&self, w: &[f64]) -> [f64; NV] {
        let mut a = [0.0; NV];
        for (p, wi) in self.psi.iter().zip(w) {
            // a weight of exactly 0 drops the term, as the gated tapes do (its value may be NaN)
            if *wi != 0.0 {
                for d in 0..NV {
                    a[d] += wi * p[d];
                }
            }
        }
        a
    }

    /// Preparation, as soon as `u_prev` is applied at the measured `x_prev`: evaluates every
    /// specialist at `z_prev` (the expensive part, 8 MLPs at one point) while the plant moves, so
    /// that the next measurement needs only [`Adaptation::feedback`].
    pub fn prepare(&mut self, x_prev: &[f64; NX], u_prev: &[f64; NU]) {
        self.prepare_with(x_prev, x_prev, u_prev);
    }

    /// [`Adaptation::prepare`] with the specialists evaluated at the state `x_reg` (e.g. a state
    /// estimate) while the velocity changes are taken between the measurements `x_prev`: noise in
    /// the regressors `Psi_i(z)` biases a least-squares fit (errors in variables: the fitted grip
    /// shrinks), noise in the velocity change does not.
    pub fn prepare_with(&mut self, x_prev: &[f64; NX], x_reg: &[f64; NX], u_prev: &[f64; NU]) {
        if self.governor.settings.kind == GovernorKind::Consistent {
            self.pending = Some(self.close_transition(x_prev, x_reg, false));
        }
        let finite = x_prev.iter().chain(x_reg).chain(u_prev).all(|v| v.is_finite());
        self.x_prev = *x_prev;
        let z = crate::vehicle::dynamic_input(x_reg, u_prev);
        // a specialist already quarantined may be NaN here: only those still in the blend count
        let ok = finite
            && (self.eval(&z) || {
                self.quarantine_evaluated();
                self.usable()
            });
        self.prepared = Some(ok);
        self.u_prev = *u_prev;
    }

    /// Whether the open transition, from the prepared start to `x`, lies where the specialists'
    /// errors are known (their training box; everywhere for exact models).
    fn trusted_at(&self, x: &[f64; NX]) -> bool {
        self.trusted.as_ref().is_none_or(|b| {
            [&self.x_prev, x].iter().all(|s| b.contains(&crate::vehicle::dynamic_input(s, &self.u_prev), 0.0))
        })
    }

    /// The scaled trapezoidal residual of the open transition `(x_{k-1}, u_{k-1}) -> x` under the
    /// current weights, `||S (dv / Ts - (a(z_{k-1}) + a(x, u_{k-1})) / 2)||`: the start's blend
    /// from the prepared values, the end's from the gated stage tape (only the specialists in the
    /// blend are evaluated, at the feedback). NaN when a value is not finite.
    pub(crate) fn trapezoidal_residual(&mut self, x: &[f64; NX]) -> f64 {
        let w = self.governor.weights();
        let a = self.blend(w);
        self.blend_in[..NX].copy_from_slice(x);
        self.blend_in[NX..NX + NU].copy_from_slice(&self.u_prev);
        self.blend_in[NX + NU..].copy_from_slice(w);
        if self.blend_tape.eval(&self.blend_in, &mut self.blend_out, &mut self.blend_ws).is_err() {
            return f64::NAN;
        }
        let ts = self.governor.settings.ts;
        let s = self.governor.settings.scales;
        let p = &self.x_prev;
        let r2: f64 = (0..NV)
            .map(|d| {
                let b = (self.blend_out[3 + d] - x[3 + d]) / ts;
                (((x[3 + d] - p[3 + d]) / ts - 0.5 * (a[d] + b)) / s[d]).powi(2)
            })
            .sum();
        r2.sqrt()
    }

    /// Consistent Governor, in the preparation at `x = x_k`: closes the open transition
    /// `(x_{k-1}, u_{k-1}) -> x_k` with the end-point values `Psi_i(x_reg, u_{k-1})` (`x_reg`:
    /// `x_k` or its estimate, [`Adaptation::prepare_with`]) and, when adapting, updates the
    /// weights from the trapezoidal prediction; `surprised` (at the feedback): the window is cut
    /// at this transition ([`Governor::update_surprised`]).
    fn close_transition(&mut self, x: &[f64; NX], x_reg: &[f64; NX], surprised: bool) -> GovernorStatus {
        self.w_before.copy_from_slice(self.governor.weights());
        let Some(ok) = self.prepared else { return GovernorStatus::Idle };
        if !(ok && x.iter().chain(x_reg).all(|v| v.is_finite())) {
            return GovernorStatus::Rejected;
        }
        let z = crate::vehicle::dynamic_input(x_reg, &self.u_prev);
        // the start values stay in `psi` (the prediction error is taken on them): park them
        self.psi_avg.copy_from_slice(&self.psi);
        let end_ok = self.eval(&z) || {
            self.quarantine_evaluated();
            self.usable()
        };
        self.psi_end.copy_from_slice(&self.psi);
        self.psi.copy_from_slice(&self.psi_avg);
        if !end_ok {
            return GovernorStatus::Rejected;
        }
        if !self.adapt {
            return GovernorStatus::Frozen;
        }
        for ((avg, a), b) in self.psi_avg.iter_mut().zip(&self.psi).zip(&self.psi_end) {
            for d in 0..NV {
                avg[d] = 0.5 * (a[d] + b[d]);
            }
        }
        let p = &self.x_prev;
        let dv = [x[3] - p[3], x[4] - p[4], x[5] - p[5]];
        let status = if surprised {
            self.governor.update_surprised(&dv, &self.psi_avg)
        } else {
            self.governor.update(&dv, &self.psi_avg)
        };
        match (status, surprised) {
            (UpdateStatus::Updated, false) => GovernorStatus::Updated,
            (UpdateStatus::Updated, true) => GovernorStatus::Surprised,
            (UpdateStatus::Rejected, _) => GovernorStatus::Rejected,
        }
    }

    /// Takes every specialist whose values at `z` are not finite out of the blend (its weight
    /// pinned at exactly 0, so the gated tapes skip it and its NaN never reaches the solver);
    /// returns how many were taken out. A non-finite `z` proves nothing and takes none out.
    pub fn quarantine_at(&mut self, z: &[f64; NZ]) -> usize {
        if !z.iter().all(|v| v.is_finite()) || self.eval(z) {
            return 0;
        }
        self.quarantine_evaluated()
    }

    /// [`Adaptation::quarantine_at`] on the values last evaluated.
    fn quarantine_evaluated(&mut self) -> usize {
        let mut k = 0;
        for i in 0..self.psi.len() {
            if !self.psi[i].iter().all(|v| v.is_finite())
                && !self.governor.excluded()[i]
                && self.governor.exclude(i)
            {
                k += 1;
            }
        }
        k
    }

    /// Whether the values of every specialist still in the blend are finite.
    fn usable(&self) -> bool {
        self.psi.iter().zip(self.governor.excluded()).all(|(p, e)| *e || p.iter().all(|v| v.is_finite()))
    }

    /// Which specialists are out of the blend.
    pub fn quarantined(&self) -> &[bool] {
        self.governor.excluded()
    }

    /// Feedback, at the measurement `x` that ends the prepared transition: adds it to the window
    /// and, when adapting, re-estimates the weights (the simplex QP). A non-finite measurement or
    /// specialist value is rejected (not added to the window). Without a prepared transition:
    /// [`GovernorStatus::Idle`].
    pub fn feedback(&mut self, x: &[f64; NX]) -> GovernorStatus {
        if self.governor.settings.kind == GovernorKind::Consistent {
            let tau = self.governor.settings.surprise;
            if tau > 0.0
                && self.adapt
                && self.prepared == Some(true)
                && x.iter().all(|v| v.is_finite())
                && self.trusted_at(x)
                && self.trapezoidal_residual(x) > tau
            {
                // the change is in this transition: close it now (every specialist at the end
                // point, as the preparation would), and the solve that follows uses it
                let before = self.pending.take();
                let st = self.close_transition(x, x, true);
                self.prepared = None;
                if st == GovernorStatus::Surprised {
                    self.surprises += 1;
                    return st;
                }
                return before.unwrap_or(st);
            }
            // the weights were updated in the last preparation; the measurement closes the next
            // transition in the next preparation
            return self.pending.take().unwrap_or(GovernorStatus::Idle);
        }
        self.w_before.copy_from_slice(self.governor.weights());
        let Some(ok) = self.prepared.take() else { return GovernorStatus::Idle };
        if !(ok && x.iter().all(|v| v.is_finite())) {
            return GovernorStatus::Rejected;
        }
        if !self.adapt {
            return GovernorStatus::Frozen;
        }
        let p = &self.x_prev;
        let dv = [x[3] - p[3], x[4] - p[4], x[5] - p[5]];
        match self.governor.update(&dv, &self.psi) {
            UpdateStatus::Updated => GovernorStatus::Updated,
            UpdateStatus::Rejected => GovernorStatus::Rejected,
        }
    }

    /// Observes the measured transition `(x_prev, u_prev) -> x` at once (preparation and feedback
    /// in one call, for offline use: the consistent Governor then evaluates the end point here).
    pub fn observe(&mut self, x_prev: &[f64; NX], u_prev: &[f64; NU], x: &[f64; NX]) -> GovernorStatus {
        self.prepare(x_prev, u_prev);
        if self.governor.settings.kind == GovernorKind::Consistent {
            self.pending = None;
            let st = self.close_transition(x, x, false);
            // closed: the next preparation opens a new transition and closes none
            self.prepared = None;
            return st;
        }
        self.feedback(x)
    }
}
