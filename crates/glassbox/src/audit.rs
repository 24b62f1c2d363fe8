//! The audit: which specialist made which entry of the Jacobian the solver used.
//!
//! The blended accelerations `a(z; w) = sum_i w_i Psi_i(z)` and their Jacobian `da/dz` (3 x 5, rows
//! `vx', vy', omega'`, columns `vx, vy, omega, D, delta`) split exactly into the specialists'
//! contributions `w_i dPsi_i/dz`. [`Auditor`] compiles, from the same graph construction as the
//! ensemble OCP ([`EnsembleGraph`]), one tape with the blend, its Jacobian and every specialist's
//! value and Jacobian, and checks that the contributions sum to the blend's entries. For a sample
//! of a closed-loop run it also re-evaluates the OCP's own stage tape at the solver's
//! linearisation point, giving the `A_0`, `B_0` the solver used, bit for bit.

use crate::control::ocp::{EnsembleGraph, Ocp, OcpSettings, StageEval};
use crate::specialist::Specialist;
use crate::vehicle::{CarParams, NU, NV, NX, NZ};
use serde::Serialize;
use sx::{Function, Graph, Sx, Workspace};

/// The audit of the blend at one point.
#[derive(Clone, Debug, Serialize)]
pub struct Audit {
    /// The point `z = (vx, vy, omega, D, delta)`.
    pub z: [f64; NZ],
    /// The blend weights.
    pub weights: Vec<f64>,
    /// `sum_i w_i Psi_i(z)`.
    pub value: [f64; NV],
    /// `d value / dz`, from the blend's own graph.
    pub jacobian: [[f64; NZ]; NV],
    /// `contributions[i][r][c] = w_i dPsi_i,r / dz_c`.
    pub contributions: Vec<[[f64; NZ]; NV]>,
    /// `Psi_i(z)`.
    pub specialist_values: Vec<[f64; NV]>,
    /// Largest `|sum_i contributions[i][r][c] - jacobian[r][c]| / sum_i |contributions[i][r][c]|`
    /// over the entries (0 where every contribution is 0): the sum's error relative to the size of
    /// its terms, which is what floating point can promise where contributions cancel.
    pub max_rel_sum_error: f64,
}

/// The stage Jacobians the solver used: `A_0 = dF/dx` (6 x 6) and `B_0 = dF/du` (6 x 2) of the
/// OCP's stage tape at a point.
#[derive(Clone, Debug, Serialize)]
pub struct StageJacobian {
    /// Stage state `x`.
    pub x: [f64; NX],
    /// Stage input `u`.
    pub u: [f64; NU],
    /// `A = dF/dx` of the discretised stage, `x_{k+1} = F(x_k, u_k)`.
    pub a: [[f64; NX]; NX],
    /// `B = dF/du` of the discretised stage.
    pub b: [[f64; NU]; NX],
}

/// Audits blends of one library.
pub struct Auditor {
    /// The ensemble OCP whose tapes are audited.
    pub ocp: Ocp,
    n: usize,
    /// `[z, w] -> [a (3), da/dz (15), Psi_i (3 n), dPsi_i/dz (15 n)]`.
    f: Function,
    ws: Workspace,
    input: Vec<f64>,
    output: Vec<f64>,
    eval: StageEval,
}

impl Auditor {
    /// Builds the ensemble graph of `specialists` and its audit tapes.
    pub fn new(car: CarParams, specialists: &[&dyn Specialist]) -> Result<Self, crate::Error> {
        let ocp = Ocp::ensemble(car, specialists, OcpSettings::default())?;
        let g = Graph::new();
        let eg = EnsembleGraph::build(&g, specialists, ocp.settings.ts, 1);
        let n = specialists.len();
        let blend = eg.blend();
        let mut outs: Vec<Sx> = blend.to_vec();
        outs.extend(g.jacobian(&blend, &eg.z).entries);
        for p in &eg.psi {
            outs.extend_from_slice(p);
        }
        for p in &eg.psi {
            outs.extend(g.jacobian(p, &eg.z).entries);
        }
        let mut inputs: Vec<Sx> = eg.z.to_vec();
        inputs.extend_from_slice(&eg.w);
        let f = Function::compile("audit", &g, &inputs, &outs)
            .map_err(crate::Error::compile("the audit tape"))?;
        Ok(Auditor {
            eval: StageEval::new(&ocp),
            ws: f.workspace(),
            input: vec![0.0; NZ + n],
            output: vec![0.0; outs.len()],
            f,
            n,
            ocp,
        })
    }

    /// The number of specialists.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether no specialist contributes.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Every specialist's own value `Psi_i(z)` and Jacobian `dPsi_i/dz` (rows `vx', vy', omega'`,
    /// columns `vx, vy, omega, D, delta`), unweighted, from the audit tape.
    pub fn specialists_at(&mut self, z: &[f64; NZ]) -> (Vec<[f64; NV]>, Vec<[[f64; NZ]; NV]>) {
        self.input[..NZ].copy_from_slice(z);
        self.input[NZ..].fill(1.0 / self.n as f64);
        self.f.eval_full(&self.input, &mut self.output, &mut self.ws).expect("sized by new()");
        self.specialist_blocks()
    }

    /// The specialists' values and Jacobians in the last evaluation's outputs.
    fn specialist_blocks(&self) -> (Vec<[f64; NV]>, Vec<[[f64; NZ]; NV]>) {
        let (n, o) = (self.n, &self.output);
        let vals_off = NV + NV * NZ;
        let jac_off = vals_off + NV * n;
        let values = (0..n).map(|i| std::array::from_fn(|d| o[vals_off + NV * i + d])).collect();
        let jacobians = (0..n)
            .map(|i| std::array::from_fn(|r| std::array::from_fn(|c| o[jac_off + NV * NZ * i + r * NZ + c])))
            .collect();
        (values, jacobians)
    }

    /// The audit at `z` with weights `w` (`len()` of them).
    pub fn at(&mut self, z: &[f64; NZ], w: &[f64]) -> Audit {
        self.input[..NZ].copy_from_slice(z);
        self.input[NZ..].copy_from_slice(w);
        self.f.eval_full(&self.input, &mut self.output, &mut self.ws).expect("sized by new()");
        let o = &self.output;
        let value = [o[0], o[1], o[2]];
        let jacobian: [[f64; NZ]; NV] = std::array::from_fn(|r| std::array::from_fn(|c| o[NV + r * NZ + c]));
        let (specialist_values, jacobians) = self.specialist_blocks();
        let contributions: Vec<[[f64; NZ]; NV]> = jacobians
            .iter()
            .zip(w)
            .map(|(j, wi)| std::array::from_fn(|r| std::array::from_fn(|c| wi * j[r][c])))
            .collect();
        let mut err: f64 = 0.0;
        for r in 0..NV {
            for c in 0..NZ {
                let sum: f64 = contributions.iter().map(|m| m[r][c]).sum();
                let scale: f64 = contributions.iter().map(|m| m[r][c].abs()).sum();
                let e = (sum - jacobian[r][c]).abs();
                err = err.max(if scale == 0.0 { e } else { e / scale });
            }
        }
        Audit {
            z: *z,
            weights: w.to_vec(),
            value,
            jacobian,
            contributions,
            specialist_values,
            max_rel_sum_error: err,
        }
    }

    /// `A_0`, `B_0` of the OCP's stage tape at `(x, u)` with weights `w`, evaluated as the solver
    /// evaluates them (lane-batched; stage 0 in lane 0).
    pub fn stage_jacobian(&mut self, x: &[f64; NX], u: &[f64; NU], w: &[f64]) -> StageJacobian {
        let h = self.ocp.horizon();
        // the solver loads all stages; only stage 0 matters here, the others repeat it
        let xs: Vec<f64> = (0..=h).flat_map(|_| *x).collect();
        let us: Vec<f64> = (0..h).flat_map(|_| *u).collect();
        self.eval.load(&xs, &us, w, h);
        self.eval.eval(&self.ocp);
        let e = &self.eval;
        StageJacobian {
            x: *x,
            u: *u,
            a: std::array::from_fn(|i| std::array::from_fn(|j| e.out(NX + i * NX + j, 0))),
            b: std::array::from_fn(|i| std::array::from_fn(|j| e.out(NX + NX * NX + i * NU + j, 0))),
        }
    }
}

/// Checks blend weights: `n` finite non-negative values summing to 1 within 1e-9. Weights that sum
/// to another positive value are normalised when `normalise` (and the result says so); otherwise
/// refused.
pub fn check_weights(w: &[f64], n: usize, normalise: bool) -> Result<(Vec<f64>, bool), crate::Error> {
    if w.len() != n {
        return Err(crate::Error::Mismatch {
            what: "audit.weights (one per specialist)".into(),
            expected: n,
            found: w.len(),
        });
    }
    if let Some((i, v)) = w.iter().enumerate().find(|(_, v)| !(v.is_finite() && **v >= 0.0)) {
        return Err(crate::Error::setting(format!("audit.weights[{i}]"), v, "a finite non-negative number"));
    }
    let sum: f64 = w.iter().sum();
    if (sum - 1.0).abs() <= 1e-9 {
        return Ok((w.to_vec(), false));
    }
    if !normalise || sum <= 0.0 {
        return Err(crate::Error::setting(
            "audit.weights",
            format!("a sum of {sum}"),
            "weights on the simplex, summing to 1 (or normalised: audit.normalize divides them by their sum)",
        ));
    }
    Ok((normalised(w), true))
}

/// `w / sum(w)` for finite non-negative weights with a positive sum, scaled by the largest first
/// so that a sum beyond `f64::MAX` (weights near 1e308) does not turn every weight into 0.
pub fn normalised(w: &[f64]) -> Vec<f64> {
    let max = w.iter().copied().fold(0.0, f64::max);
    let sum: f64 = w.iter().map(|v| v / max).sum();
    w.iter().map(|v| (v / max) / sum).collect()
}
