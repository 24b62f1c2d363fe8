//! An extended Kalman filter on the controller's own model.
//!
//! Process model: the OCP's stage `x_{k+1} = F(x_k, u_k; p) + w_k`, `w_k ~ N(0, Q)`, with `p`
//! the controller's model parameters (the physics regime, or the blend's weights), and its
//! Jacobian `A_k = dF/dx` from the same stage tape the solver differentiates (one scalar call
//! gives both). Measurement: every state, `y_k = x_k + v_k`, `v_k ~ N(0, R)` (the tier's noise).
//!
//! ```text
//! predict:  x- = F(x+, u; p),        P- = A P+ A' + Q
//! update:   S = P- + R,  K = P- S^-1,  x+ = x- + K (y - x-),  P+ = (I - K) P- (I - K)' + K R K'
//! ```
//!
//! (the Joseph form keeps `P` symmetric positive definite in floating point). A non-finite
//! measurement is not used: the filter predicts only, and says so. Allocation-free after
//! construction.

use crate::control::ocp::Ocp;
use crate::vehicle::{NU, NX};
use serde::Serialize;
use sx::Workspace;

/// Settings of the filter: standard deviations per state `(X, Y, psi, vx, vy, omega)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct EkfSettings {
    /// Of the measurement noise `v` (the tier's: 0.05 in every state for Tier 2).
    pub measurement_sigma: [f64; NX],
    /// Of the process noise `w` per sample: what the model misses over one sample (its Euler
    /// step against the plant's integrator, a regime it has not adapted to yet).
    pub process_sigma: [f64; NX],
}

impl EkfSettings {
    /// Measurement noise `sigma` in every state, and the default process noise: 2 mm and 2 mrad
    /// per sample on the pose (the Euler step's error at 20 ms), 0.03 m/s and 0.1 rad/s on the
    /// velocities (an acceleration error of 1.5 m/s^2, a wet track the blend has not seen yet).
    pub fn with_measurement_sigma(sigma: f64) -> Self {
        EkfSettings { measurement_sigma: [sigma; NX], process_sigma: [2e-3, 2e-3, 2e-3, 0.03, 0.03, 0.1] }
    }

    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), crate::Error> {
        for (name, v) in
            [("ekf.measurement_sigma", &self.measurement_sigma), ("ekf.process_sigma", &self.process_sigma)]
        {
            if let Some(s) = v.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
                return Err(crate::Error::setting(name, s, "finite and >= 0 in every state"));
            }
        }
        if self.process_sigma.iter().zip(&self.measurement_sigma).any(|(q, r)| *q == 0.0 && *r == 0.0) {
            return Err(crate::Error::setting(
                "ekf.process_sigma",
                0.0,
                "positive where the measurement noise is 0 (the innovation covariance would be singular)",
            ));
        }
        Ok(())
    }
}

/// What one filter step did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EkfStatus {
    /// The first measurement initialised the estimate.
    Initialized,
    /// Predicted and corrected by the measurement.
    Updated,
    /// The measurement was not finite: predicted only.
    Predicted,
    /// No finite measurement yet: no estimate.
    Waiting,
}

/// The filter and its buffers.
pub struct Ekf {
    /// Its settings.
    pub settings: EkfSettings,
    x: [f64; NX],
    p: [[f64; NX]; NX],
    q: [f64; NX],
    r: [f64; NX],
    ready: bool,
    inputs: Vec<f64>,
    outputs: Vec<f64>,
    ws: Workspace,
}

impl Ekf {
    /// A filter on the stage model of `ocp` (check the settings first with
    /// [`EkfSettings::validate`]: a NaN standard deviation gives NaN estimates, which the
    /// controller rejects).
    pub fn new(ocp: &Ocp, settings: EkfSettings) -> Self {
        Ekf {
            settings,
            x: [f64::NAN; NX],
            p: [[0.0; NX]; NX],
            q: settings.process_sigma.map(|s| s * s),
            r: settings.measurement_sigma.map(|s| s * s),
            ready: false,
            inputs: vec![0.0; ocp.stage.n_inputs()],
            outputs: vec![0.0; ocp.stage.n_outputs()],
            ws: ocp.stage.workspace(),
        }
    }

    /// The current estimate (NaN before the first finite measurement).
    pub fn estimate(&self) -> &[f64; NX] {
        &self.x
    }

    /// The estimate's covariance.
    pub fn covariance(&self) -> &[[f64; NX]; NX] {
        &self.p
    }

    /// One sample: predict over the last sample under the input `u` that was applied and the
    /// model parameters `model` (skipped at the first measurement), then correct by the
    /// measurement `y`.
    pub fn step(&mut self, ocp: &Ocp, u: &[f64; NU], model: &[f64], y: &[f64; NX]) -> EkfStatus {
        let finite = y.iter().all(|v| v.is_finite());
        if !self.ready {
            if !finite {
                return EkfStatus::Waiting;
            }
            self.x = *y;
            self.p = [[0.0; NX]; NX];
            for i in 0..NX {
                // an exact measurement still leaves the process noise's uncertainty
                self.p[i][i] = if self.r[i] > 0.0 { self.r[i] } else { self.q[i] };
            }
            self.ready = true;
            return EkfStatus::Initialized;
        }
        self.predict(ocp, u, model);
        if !finite {
            return EkfStatus::Predicted;
        }
        self.update(y);
        EkfStatus::Updated
    }

    /// `x- = F(x, u; p)`, `P- = A P A' + Q`.
    fn predict(&mut self, ocp: &Ocp, u: &[f64; NU], model: &[f64]) {
        self.inputs[..NX].copy_from_slice(&self.x);
        self.inputs[NX..NX + NU].copy_from_slice(u);
        self.inputs[NX + NU..].copy_from_slice(model);
        ocp.stage.eval(&self.inputs, &mut self.outputs, &mut self.ws).expect("buffers sized by new()");
        let a = |i: usize, j: usize| self.outputs[NX + i * NX + j];
        // A P
        let mut ap = [[0.0; NX]; NX];
        for (i, row) in ap.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..NX).map(|k| a(i, k) * self.p[k][j]).sum();
            }
        }
        for i in 0..NX {
            for j in 0..NX {
                self.p[i][j] =
                    (0..NX).map(|k| ap[i][k] * a(j, k)).sum::<f64>() + if i == j { self.q[i] } else { 0.0 };
            }
            self.x[i] = self.outputs[i];
        }
    }

    /// The correction by a finite measurement `y` (every state measured, `H = I`).
    fn update(&mut self, y: &[f64; NX]) {
        let mut s = self.p;
        for (i, row) in s.iter_mut().enumerate() {
            row[i] += self.r[i];
        }
        // K = P S^-1 = (S^-1 P)' (S, P symmetric): column j of K' = row j of K is S^-1 P[:, j]
        let l = cholesky(&s);
        let mut k = [[0.0; NX]; NX];
        for (j, row) in k.iter_mut().enumerate() {
            let b: [f64; NX] = std::array::from_fn(|i| self.p[i][j]);
            *row = cholesky_solve(&l, &b);
        }
        let innov: [f64; NX] = std::array::from_fn(|i| y[i] - self.x[i]);
        for i in 0..NX {
            self.x[i] += (0..NX).map(|j| k[i][j] * innov[j]).sum::<f64>();
        }
        // Joseph form: (I - K) P (I - K)' + K R K'
        let mut ik = [[0.0; NX]; NX];
        for i in 0..NX {
            for j in 0..NX {
                ik[i][j] = if i == j { 1.0 } else { 0.0 } - k[i][j];
            }
        }
        let mut t = [[0.0; NX]; NX];
        for i in 0..NX {
            for j in 0..NX {
                t[i][j] = (0..NX).map(|m| ik[i][m] * self.p[m][j]).sum();
            }
        }
        for i in 0..NX {
            for j in 0..NX {
                self.p[i][j] = (0..NX).map(|m| t[i][m] * ik[j][m] + k[i][m] * self.r[m] * k[j][m]).sum();
            }
        }
    }
}

/// The lower Cholesky factor of a symmetric positive definite `N x N` matrix (the filters' 6 x 6
/// innovation covariance, and the joint filter's 3 x 3 block of its velocities).
pub(crate) fn cholesky<const N: usize>(a: &[[f64; N]; N]) -> [[f64; N]; N] {
    let mut l = [[0.0; N]; N];
    for i in 0..N {
        for j in 0..=i {
            let s: f64 = a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            l[i][j] = if i == j { s.max(1e-300).sqrt() } else { s / l[j][j] };
        }
    }
    l
}

/// Solves `L z = b` (forward substitution with the factor of [`cholesky`]).
pub(crate) fn forward_solve<const N: usize>(l: &[[f64; N]; N], b: &[f64; N]) -> [f64; N] {
    let mut z = [0.0; N];
    for i in 0..N {
        z[i] = (b[i] - (0..i).map(|k| l[i][k] * z[k]).sum::<f64>()) / l[i][i];
    }
    z
}

/// Solves `L L' x = b`.
pub(crate) fn cholesky_solve<const N: usize>(l: &[[f64; N]; N], b: &[f64; N]) -> [f64; N] {
    let z = forward_solve(l, b);
    let mut x = [0.0; N];
    for i in (0..N).rev() {
        x[i] = (z[i] - (i + 1..N).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
    }
    x
}

/// The normalised estimation error squared `e' P^-1 e` of the estimate `x` with covariance `p`
/// against the truth: chi-square with `NX` degrees of freedom for a consistent filter.
pub fn nees(x: &[f64; NX], p: &[[f64; NX]; NX], truth: &[f64; NX]) -> f64 {
    let e: [f64; NX] = std::array::from_fn(|i| x[i] - truth[i]);
    let pe = cholesky_solve(&cholesky(p), &e);
    e.iter().zip(&pe).map(|(a, b)| a * b).sum()
}
