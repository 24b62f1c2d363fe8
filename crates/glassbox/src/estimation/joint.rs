//! A joint extended Kalman filter on the state and the blend's weights (dual estimation as one
//! filter): the weights are states of a random walk, and the car's state and the blend's weights
//! are corrected together by every measurement. On noisy sensors it replaces both the state filter
//! ([`super::ekf`]) and the Governor's weights (`--estimator joint`).
//!
//! Augmented state `s = (x, w)`, `x` the car's 6 states, `w` the `n` blend weights:
//!
//! ```text
//! x_{k+1} = F(x_k, u_k; w_k) + e_x,   w_{k+1} = w_k + e_w,   y_k = x_k + v_k
//! F = (x + F_e(F_e(x))) / 2   (Heun from the OCP's Euler stage F_e(x) = x + Ts f(x, u; w))
//! Phi = [ dF/dx  dF/dw ],  dF/dx = (I + A(x1) A(x)) / 2,  dF/dw = (G(x1) + A(x1) G(x)) / 2,
//!       [   0      I   ]   x1 = F_e(x), A = dF_e/dx (the stage tape), G = dF_e/dw = Ts [0; Psi_i(z)]
//! predict: s- = (F(x, u; w), w),  P- = Phi P Phi' + diag(Q_x, q_w I)
//! update:  S = P-_xx + R,  K = P-_{:,x} S^-1,  s+ = s- + K (y - x-),  P+ = P- - K P-_{x,:}
//! ```
//!
//! (`F_e` is linear in `w`: `G`'s columns are the specialists' accelerations, from the OCP's
//! specialist tape.) Then `w+` is projected on the simplex (Euclidean; exact zeros), and a model
//! that misses for many samples reopens the weights' covariance: when the moving average of the
//! velocities' normalised innovation squared `nu_v' S_vv^-1 nu_v` (chi-square with 3 degrees of
//! freedom for a right model) exceeds [`JointSettings::nis_threshold`] times 3, `reset_sigma^2`
//! is added to each
//! weight's variance (covariance resetting, as in recursive least squares after a change), and
//! for [`JointSettings::reseed_s`] after it the weights are re-seeded from the Governor's
//! window estimate, which acquires a new regime within its window where the filter alone would
//! take seconds.
//!
//! Why a filter and not the Governor's window: the covariance keeps what the data have said since
//! the start, weighted by its noise; where they say nothing (the blends the measurements cannot
//! tell apart) the weights stay at the prior, so the canonical blend is the one nearest the prior
//! in the metric of `P`; and the specialists are evaluated at the filtered state, not at a noisy
//! measurement (no errors in variables). Heun's step matters: Euler's `O(Ts^2)` one-step error in
//! corners is as large as the difference between the regimes and biases the grip low. Measured
//! in docs/closed-loop.md ("The joint filter"). Allocation-free after construction.

use super::ekf::EkfSettings;
use crate::control::ocp::Ocp;
use crate::vehicle::{NU, NV, NX};
use serde::{Deserialize, Serialize};
use sx::Workspace;

/// Settings of the joint filter (docs/closed-loop.md, "The joint filter", for the measurements
/// that chose the defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointSettings {
    /// Measurement noise per state `(X, Y, psi, vx, vy, omega)`.
    pub measurement_sigma: [f64; NX],
    /// Process noise per state and sample: what the blend misses over one sample (smaller on the
    /// velocities than the state filter's, [`EkfSettings`], since the weights absorb a regime
    /// the blend has not adapted to).
    pub process_sigma: [f64; NX],
    /// The weights' random walk per sample: how fast the regime may drift.
    pub weight_sigma: f64,
    /// The weights' prior standard deviation around the initial blend.
    pub prior_sigma: f64,
    /// Heun's step for the prediction, else the OCP stage's own (Euler). Euler's `O(Ts)` bias
    /// in corners biases the grip low (ETHZ, tier 2, nominal: implied mu 0.85 on average against
    /// 1.01 with Heun).
    pub heun: bool,
    /// Smoothing factor of the velocities' normalised innovation squared (NIS) average.
    pub nis_alpha: f64,
    /// A covariance reset when the NIS average exceeds this multiple of its mean, 3 (a model
    /// that has missed for many samples: a regime shift).
    pub nis_threshold: f64,
    /// Standard deviation added to each weight at a reset.
    pub reset_sigma: f64,
    /// For this long after a reset, s, the weights are re-seeded every sample from a faster
    /// estimator's ([`JointEkf::reacquiring`], [`JointEkf::reseed_weights`]: the closed loop
    /// passes the Governor's), which acquires a new regime within its window; 0: never.
    pub reseed_s: f64,
}

impl JointSettings {
    /// The defaults for measurement noise `sigma` in every state, on top of the state filter's
    /// process noise `ekf` (its velocities' scaled by 0.7).
    pub fn with_measurement_sigma(sigma: f64) -> Self {
        let ekf = EkfSettings::with_measurement_sigma(sigma);
        let mut process_sigma = ekf.process_sigma;
        process_sigma[3..].iter_mut().for_each(|s| *s *= 0.7);
        JointSettings {
            measurement_sigma: ekf.measurement_sigma,
            process_sigma,
            weight_sigma: 3e-3,
            prior_sigma: 0.15,
            heun: true,
            nis_alpha: 0.05,
            nis_threshold: 1.5,
            reset_sigma: 0.3,
            reseed_s: 0.5,
        }
    }

    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), crate::Error> {
        EkfSettings { measurement_sigma: self.measurement_sigma, process_sigma: self.process_sigma }
            .validate()
            .map_err(|e| match e {
                crate::Error::Setting { field, value, expected } => {
                    crate::Error::Setting { field: field.replace("ekf.", "joint."), value, expected }
                }
                other => other,
            })?;
        for (name, v) in [("joint.weight_sigma", self.weight_sigma), ("joint.reset_sigma", self.reset_sigma)]
        {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(crate::Error::setting(name, v, "in [0, 1]"));
            }
        }
        if !(self.prior_sigma.is_finite() && self.prior_sigma > 0.0 && self.prior_sigma <= 1.0) {
            return Err(crate::Error::setting("joint.prior_sigma", self.prior_sigma, "in (0, 1]"));
        }
        if !(self.nis_alpha.is_finite() && self.nis_alpha > 0.0 && self.nis_alpha <= 1.0) {
            return Err(crate::Error::setting("joint.nis_alpha", self.nis_alpha, "in (0, 1]"));
        }
        if !(self.reseed_s.is_finite() && (0.0..=60.0).contains(&self.reseed_s)) {
            return Err(crate::Error::setting("joint.reseed_s", self.reseed_s, "in [0, 60] s"));
        }
        if self.nis_threshold.is_nan() || self.nis_threshold <= 1.0 {
            return Err(crate::Error::setting(
                "joint.nis_threshold",
                self.nis_threshold,
                "above 1 (inf: no resets)",
            ));
        }
        Ok(())
    }
}

/// The joint filter and its buffers.
pub struct JointEkf {
    /// Its settings.
    pub settings: JointSettings,
    n: usize,
    m: usize,
    s: Vec<f64>,
    p: Vec<f64>,
    phi: Vec<f64>,
    tmp: Vec<f64>,
    k: Vec<f64>,
    ready: bool,
    inputs: Vec<f64>,
    outputs: Vec<f64>,
    ws: Workspace,
    psi: Vec<f64>,
    ws_psi: Workspace,
    sorted: Vec<f64>,
    g0: Vec<f64>,
    g1: Vec<f64>,
    nis: f64,
    /// Covariance resets so far.
    pub resets: usize,
    /// Samples since the last reset (`usize::MAX` before the first).
    since_reset: usize,
    /// [`JointSettings::reseed_s`] in samples.
    reseed_samples: usize,
    /// A prediction is waiting for its measurement.
    prepared: bool,
}

impl JointEkf {
    /// A joint filter on the ensemble OCP `ocp`, the weights starting at `initial` (one per
    /// specialist, on the simplex).
    pub fn new(ocp: &Ocp, settings: JointSettings, initial: &[f64]) -> Result<Self, crate::Error> {
        settings.validate()?;
        if initial.len() != ocp.np {
            return Err(crate::Error::Mismatch {
                what: "joint filter: the initial weights and the OCP's specialists".into(),
                expected: ocp.np,
                found: initial.len(),
            });
        }
        let values = ocp
            .specialist_values
            .as_ref()
            .ok_or_else(|| crate::Error::Unsupported("the joint filter needs the ensemble OCP".into()))?;
        let n = ocp.np;
        let m = NX + n;
        let mut s = vec![0.0; m];
        s[NX..].copy_from_slice(initial);
        Ok(JointEkf {
            settings,
            n,
            m,
            s,
            p: vec![0.0; m * m],
            phi: vec![0.0; m * m],
            tmp: vec![0.0; m * m],
            k: vec![0.0; m * NX],
            ready: false,
            inputs: vec![0.0; ocp.stage.n_inputs()],
            outputs: vec![0.0; ocp.stage.n_outputs()],
            ws: ocp.stage.workspace(),
            psi: vec![0.0; values.n_outputs()],
            ws_psi: values.workspace(),
            sorted: vec![0.0; n],
            g0: vec![0.0; NX * n],
            g1: vec![0.0; NX * n],
            nis: NV as f64,
            resets: 0,
            since_reset: usize::MAX,
            reseed_samples: (settings.reseed_s / ocp.settings.ts).round() as usize,
            prepared: false,
        })
    }

    /// The state estimate.
    pub fn state(&self) -> [f64; NX] {
        std::array::from_fn(|i| self.s[i])
    }

    /// The weights' estimate (on the simplex).
    pub fn weights(&self) -> &[f64] {
        &self.s[NX..]
    }

    /// The covariance of the state's estimate.
    pub fn state_covariance(&self) -> [[f64; NX]; NX] {
        std::array::from_fn(|i| std::array::from_fn(|j| self.p[i * self.m + j]))
    }

    /// One sample: [`JointEkf::prepare`] under the input `u` applied over the last sample, then
    /// [`JointEkf::feedback`] with `y`.
    pub fn step(&mut self, ocp: &Ocp, u: &[f64; NU], y: &[f64; NX]) {
        self.prepare(ocp, u);
        self.feedback(y);
    }

    /// The preparation: the prediction over the coming sample under the input `u` applied now,
    /// off the critical path (the plant moves meanwhile; it holds the model evaluations). Nothing
    /// before the first measurement, nor twice without a feedback between.
    pub fn prepare(&mut self, ocp: &Ocp, u: &[f64; NU]) {
        if !self.ready || self.prepared {
            return;
        }
        self.since_reset = self.since_reset.saturating_add(1);
        self.predict(ocp, u);
        self.prepared = true;
    }

    /// The feedback: the correction of the prepared prediction by the measurement `y` (a
    /// non-finite `y` leaves the prediction; the first finite one initialises the state). Without
    /// a preparation since the last feedback the estimate is corrected as it stands.
    pub fn feedback(&mut self, y: &[f64; NX]) {
        let finite = y.iter().all(|v| v.is_finite());
        if !self.ready {
            if finite {
                self.s[..NX].copy_from_slice(y);
                self.init_covariance();
                self.ready = true;
            }
            return;
        }
        if finite {
            self.update(y);
        }
        project_simplex(&mut self.s[NX..], &mut self.sorted);
        self.prepared = false;
    }

    /// The stage tape's `F` and `A` at `(x, u; w)` into `f`, `a`, and `G = dF/dw` into `g` (`NX x n`).
    fn stage_at(
        &mut self,
        ocp: &Ocp,
        x: &[f64; NX],
        u: &[f64; NU],
        f: &mut [f64; NX],
        a: &mut [f64],
        g: &mut [f64],
    ) {
        let n = self.n;
        let ts = ocp.settings.ts;
        self.inputs[..NX].copy_from_slice(x);
        self.inputs[NX..NX + NU].copy_from_slice(u);
        self.inputs[NX + NU..].copy_from_slice(&self.s[NX..]);
        ocp.stage.eval(&self.inputs, &mut self.outputs, &mut self.ws).expect("buffers sized by new()");
        f.copy_from_slice(&self.outputs[..NX]);
        a.copy_from_slice(&self.outputs[NX..NX + NX * NX]);
        let z = [x[3], x[4], x[5], u[0], u[1]];
        let values = ocp.specialist_values.as_ref().expect("checked by new()");
        values.eval(&z, &mut self.psi, &mut self.ws_psi).expect("buffers sized by new()");
        g.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            for d in 0..NV {
                g[(3 + d) * n + i] = ts * self.psi[i * NV + d];
            }
        }
    }

    /// The prediction of the state over one sample under the input `u` from the current
    /// estimate, and the augmented transition's Jacobian `Phi` (`m x m`, row-major, `m = NX +
    /// n`); the estimate and its covariance do not change. With Heun's step from the Euler stage
    /// `F_e`: `x1 = F_e(x)`, `F_h = (x + F_e(x1)) / 2`, `dF_h/dx = (I + A(x1) A(x)) / 2`, `dF_h/dw =
    /// (G(x1) + A(x1) G(x)) / 2`.
    pub fn transition(&mut self, ocp: &Ocp, u: &[f64; NU]) -> ([f64; NX], &[f64]) {
        let (m, n) = (self.m, self.n);
        let x: [f64; NX] = std::array::from_fn(|i| self.s[i]);
        let (mut x1, mut x2) = ([0.0; NX], [0.0; NX]);
        let (mut a0, mut a1) = ([0.0; NX * NX], [0.0; NX * NX]);
        let mut g0 = std::mem::take(&mut self.g0);
        let mut g1 = std::mem::take(&mut self.g1);
        self.stage_at(ocp, &x, u, &mut x1, &mut a0, &mut g0);
        let heun = self.settings.heun;
        if heun {
            self.stage_at(ocp, &x1, u, &mut x2, &mut a1, &mut g1);
        }
        self.phi.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..NX {
            for j in 0..NX {
                self.phi[i * m + j] = if heun {
                    let aa: f64 = (0..NX).map(|k| a1[i * NX + k] * a0[k * NX + j]).sum();
                    0.5 * (if i == j { 1.0 } else { 0.0 } + aa)
                } else {
                    a0[i * NX + j]
                };
            }
            for j in 0..n {
                self.phi[i * m + NX + j] = if heun {
                    0.5 * (g1[i * n + j] + (0..NX).map(|k| a1[i * NX + k] * g0[k * n + j]).sum::<f64>())
                } else {
                    g0[i * n + j]
                };
            }
        }
        for i in 0..n {
            self.phi[(NX + i) * m + NX + i] = 1.0;
        }
        self.g0 = g0;
        self.g1 = g1;
        let next = if heun { std::array::from_fn(|i| 0.5 * (x[i] + x2[i])) } else { x1 };
        (next, &self.phi)
    }

    /// Whether the filter is re-acquiring the regime after a reset (within
    /// [`JointSettings::reseed_s`] of it): the caller may then [`JointEkf::reseed_weights`].
    pub fn reacquiring(&self) -> bool {
        self.since_reset < self.reseed_samples
    }

    /// Replaces the weights' estimate by `w` (one per specialist; projected on the simplex),
    /// the covariance kept.
    pub fn reseed_weights(&mut self, w: &[f64]) {
        self.s[NX..].copy_from_slice(w);
        project_simplex(&mut self.s[NX..], &mut self.sorted);
    }

    /// Sets the estimate to the state `x` and the weights `w` (the covariance is that of the
    /// first measurement where the filter had none yet, else kept).
    pub fn set_estimate(&mut self, x: &[f64; NX], w: &[f64]) {
        self.s[..NX].copy_from_slice(x);
        self.s[NX..].copy_from_slice(w);
        if !self.ready {
            self.init_covariance();
            self.ready = true;
        }
    }

    fn init_covariance(&mut self) {
        let (m, st) = (self.m, self.settings);
        self.p.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..NX {
            self.p[i * m + i] = st.measurement_sigma[i].powi(2).max(st.process_sigma[i].powi(2));
        }
        for i in NX..m {
            self.p[i * m + i] = st.prior_sigma.powi(2);
        }
    }

    /// `s- = (F(x, u; w), w)`, `P- = Phi P Phi' + Q`.
    fn predict(&mut self, ocp: &Ocp, u: &[f64; NU]) {
        let m = self.m;
        let (next, _) = self.transition(ocp, u);
        // tmp = Phi P, P = tmp Phi' + Q
        mul_into(&self.phi, (&self.p, false), &mut self.tmp, m);
        mul_into(&self.tmp, (&self.phi, true), &mut self.p, m);
        for i in 0..NX {
            self.p[i * m + i] += self.settings.process_sigma[i].powi(2);
        }
        self.s[..NX].copy_from_slice(&next);
        for i in NX..m {
            self.p[i * m + i] += self.settings.weight_sigma.powi(2);
        }
    }

    /// The gain `K` (`m x NX`) from the factor `l` of `S`: row `r` of `K` is `S^-1 P[x, r]` (`P`
    /// symmetric).
    fn gain(&mut self, l: &[[f64; NX]; NX]) {
        let m = self.m;
        for r in 0..m {
            let b: [f64; NX] = std::array::from_fn(|i| self.p[i * m + r]);
            let kr = super::ekf::cholesky_solve(l, &b);
            self.k[r * NX..(r + 1) * NX].copy_from_slice(&kr);
        }
    }

    fn update(&mut self, y: &[f64; NX]) {
        let m = self.m;
        let mut sm = [[0.0; NX]; NX];
        for (i, row) in sm.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = self.p[i * m + j];
            }
            row[i] += self.settings.measurement_sigma[i].powi(2);
        }
        let l = super::ekf::cholesky(&sm);
        self.gain(&l);
        let innov: [f64; NX] = std::array::from_fn(|i| y[i] - self.s[i]);
        // the velocities' normalised innovation squared (chi-square, 3 degrees of freedom, when
        // the model is right) and its moving average: a model that misses for many samples
        // reopens the weights' covariance (covariance resetting)
        let st = self.settings;
        let nis = velocity_nis(&sm, &innov);
        self.nis += st.nis_alpha * (nis - self.nis);
        if self.nis > st.nis_threshold * NV as f64 {
            for i in NX..m {
                self.p[i * m + i] += st.reset_sigma.powi(2);
            }
            self.resets += 1;
            self.since_reset = 0;
            // the gain of this very sample with the reopened covariance
            self.gain(&l);
            self.nis = NV as f64;
        }
        for r in 0..m {
            self.s[r] += (0..NX).map(|j| self.k[r * NX + j] * innov[j]).sum::<f64>();
        }
        // P - K P_x: the Joseph form's other terms cancel, -P_{:,x} K' + K S K' = 0 (K S = P_{:,x})
        for i in 0..m {
            for j in 0..m {
                let mut acc = self.p[i * m + j];
                for a in 0..NX {
                    acc -= self.k[i * NX + a] * self.p[a * m + j];
                }
                self.tmp[i * m + j] = acc;
            }
        }
        self.p.copy_from_slice(&self.tmp);
        // symmetrise
        for i in 0..m {
            for j in 0..i {
                let v = 0.5 * (self.p[i * m + j] + self.p[j * m + i]);
                self.p[i * m + j] = v;
                self.p[j * m + i] = v;
            }
        }
    }
}

/// The normalised innovation squared of the velocities `(vx, vy, omega)`, `nu_v' S_vv^-1 nu_v`
/// (chi-square with 3 degrees of freedom for a right model): a wrong regime shows in the
/// velocities, while the pose's innovations are mostly measurement noise, which would dilute it.
fn velocity_nis(s: &[[f64; NX]; NX], innov: &[f64; NX]) -> f64 {
    // |L^-1 nu_v|^2 with L the Cholesky factor of the 3 x 3 block
    let block: [[f64; NV]; NV] = std::array::from_fn(|i| std::array::from_fn(|j| s[3 + i][3 + j]));
    let z = super::ekf::forward_solve(&super::ekf::cholesky(&block), &[innov[3], innov[4], innov[5]]);
    z.iter().map(|v| v * v).sum()
}

/// `out = a b` (or `a b'` with `transposed`) of `m x m` row-major matrices.
fn mul_into(a: &[f64], (b, transposed): (&[f64], bool), out: &mut [f64], m: usize) {
    for i in 0..m {
        for j in 0..m {
            out[i * m + j] =
                (0..m).map(|k| a[i * m + k] * if transposed { b[j * m + k] } else { b[k * m + j] }).sum();
        }
    }
}

/// Euclidean projection on the probability simplex (Duchi et al. 2008).
pub fn project_simplex(w: &mut [f64], sorted: &mut [f64]) {
    sorted.copy_from_slice(w);
    sorted.sort_by(|a, b| b.total_cmp(a));
    let (mut cum, mut theta) = (0.0, 0.0);
    for (i, v) in sorted.iter().enumerate() {
        cum += v;
        let t = (cum - 1.0) / (i + 1) as f64;
        if v - t > 0.0 {
            theta = t;
        }
    }
    w.iter_mut().for_each(|v| *v = (*v - theta).max(0.0));
}
