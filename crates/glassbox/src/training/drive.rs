//! Learning a specialist from the drive: a new regime, fitted on the measured transitions of a
//! run (or a real car's log) where the library could not explain the car.
//!
//! The data are the transitions `(x_k, u_k) -> x_{k+1}`: the label is the mean acceleration over
//! the sample, `(v_{k+1} - v_k) / dt`, at the midpoint `z = ((x_k + x_{k+1}) / 2, u_k)` (second order
//! in `dt`, like the consistent Governor's trapezoid). Every fifth transition is held back. On the
//! others the library's specialists are fitted twice, as the Governor fits its window but over
//! the whole drive: the best blend on the simplex (the hull) and the best affine blend (weights
//! summing to 1, signs free). The new specialist's regime is the affine blend's implied one (the
//! regime the data point to); its training set is the drive's transitions plus a prior where the
//! drive did not go: uniform states of the library's operating box labelled by that affine blend
//! (the library's own knowledge, extrapolated along its directions), so that the network is not
//! left to guess outside the few hundred states a lap visits. It is trained by the project's
//! trainer (the library's protocol) and kept only if it predicts the held-back transitions
//! better than the hull's blend ([`DriveReport`]).

use super::data::Dataset;
use crate::adaptation::governor::SimplexQp;
use crate::specialist::mlp::Mlp;
pub use crate::specialist::provenance::DriveSettings;
use crate::specialist::provenance::TrainReport;
use crate::specialist::tier::SpecialistSet;
use crate::specialist::OperatingBox;
use crate::util::rng::Rng;
use crate::vehicle::{self, Regime, NU, NV, NX, NZ};
use serde::Serialize;

/// The transitions of a drive: midpoint inputs `z` and mean accelerations.
///
/// `t`, `x`, `u`: the samples (the input `u[k]` held from `t[k]` to `t[k + 1]`); `keep[k]`: whether
/// the transition from sample `k` is wanted (e.g. the library did not explain it). Non-finite
/// transitions are skipped.
pub fn transitions(t: &[f64], x: &[[f64; NX]], u: &[[f64; NU]], keep: &[bool]) -> Dataset {
    let mut d = Dataset::default();
    let n = x.len().min(t.len()).min(u.len() + 1);
    for k in 0..n.saturating_sub(1) {
        if !keep.get(k).copied().unwrap_or(false) {
            continue;
        }
        let dt = t[k + 1] - t[k];
        let mid: [f64; NX] = std::array::from_fn(|i| 0.5 * (x[k][i] + x[k + 1][i]));
        let z = vehicle::dynamic_input(&mid, &u[k]);
        let y: [f64; NV] = std::array::from_fn(|i| (x[k + 1][3 + i] - x[k][3 + i]) / dt);
        if dt > 0.0 && z.iter().chain(&y).all(|v| v.is_finite()) {
            d.z.push(z);
            d.y.push(y);
        }
    }
    d
}

/// A recorded drive: times, states, inputs, and which transitions the library did not explain.
#[derive(Clone, Debug, Default)]
pub struct Drive {
    /// Times, s.
    pub t: Vec<f64>,
    /// States.
    pub x: Vec<[f64; NX]>,
    /// Inputs (held from each sample to the next).
    pub u: Vec<[f64; NU]>,
    /// The transition from each sample was flagged: the library did not explain it.
    pub unexplained: Vec<bool>,
}

impl Drive {
    /// A run's `samples.csv` ([`crate::simulation::record`]): its states, inputs and its
    /// `unexplained` column. Errors name the file, the line and the column.
    pub fn from_samples(path: &std::path::Path) -> Result<Self, crate::Error> {
        let text = std::fs::read_to_string(path).map_err(|e| crate::Error::io(path, e))?;
        let mut records = crate::util::table::records(&text)
            .map_err(|(line, m)| crate::Error::parse(path, line, 1, m))?
            .into_iter();
        let (_, header) = records.next().ok_or_else(|| crate::Error::invalid(path, "empty: no header"))?;
        let col = |name: &str| {
            header.iter().position(|h| h == name).ok_or_else(|| {
                crate::Error::invalid(
                    path,
                    format!("no column `{name}` (a record written before the window test existed?)"),
                )
            })
        };
        let xs = ["x", "y", "psi", "vx", "vy", "omega"].map(col);
        let us = ["D", "delta"].map(col);
        let (tc, fc) = (col("t")?, col("unexplained")?);
        let xs: Vec<usize> = xs.into_iter().collect::<Result<_, _>>()?;
        let us: Vec<usize> = us.into_iter().collect::<Result<_, _>>()?;
        let mut d = Drive::default();
        for (line, f) in records {
            if f.len() != header.len() {
                return Err(crate::Error::parse(
                    path,
                    line,
                    1,
                    format!("{} fields, the header has {}", f.len(), header.len()),
                ));
            }
            let num = |c: usize| -> Result<f64, crate::Error> {
                f[c].parse::<f64>().map_err(|_| {
                    crate::Error::parse(
                        path,
                        line,
                        c + 1,
                        format!("`{}` in column `{}` is not a number", f[c], header[c]),
                    )
                })
            };
            d.t.push(num(tc)?);
            let mut x = [0.0; NX];
            for (i, c) in xs.iter().enumerate() {
                x[i] = num(*c)?;
            }
            d.x.push(x);
            d.u.push([num(us[0])?, num(us[1])?]);
            d.unexplained.push(match f[fc].as_str() {
                "true" => true,
                "false" => false,
                other => {
                    return Err(crate::Error::parse(
                        path,
                        line,
                        fc + 1,
                        format!("`{other}` in column `unexplained`: true or false"),
                    ))
                }
            });
        }
        Ok(d)
    }

    /// The flagged transitions ([`transitions`]).
    pub fn flagged(&self) -> Dataset {
        transitions(&self.t, &self.x, &self.u, &self.unexplained)
    }
}

/// What learning from the drive found and made.
#[derive(Clone, Debug, Serialize)]
pub struct DriveReport {
    /// Transitions learned from, and held back.
    pub transitions: usize,
    /// See `transitions`.
    pub held_out: usize,
    /// The best hull blend over the drive (the Governor's kind of answer), its weights.
    pub hull_weights: Vec<f64>,
    /// The best affine blend, its weights.
    pub affine_weights: Vec<f64>,
    /// The regime of the new specialist: the affine blend's implied `(mu, mass, drag)`.
    pub regime: Regime,
    /// RMSE on the held-back transitions, scaled by the output scales, of the hull's blend, the
    /// affine blend and the new specialist.
    pub held_out_rmse_hull: f64,
    /// See `held_out_rmse_hull`.
    pub held_out_rmse_affine: f64,
    /// See `held_out_rmse_hull`.
    pub held_out_rmse_new: f64,
    /// The same per output `(vx', vy', omega')`, physical units: the new specialist's validation
    /// error as the library records it.
    pub held_out_rmse_new_physical: [f64; NV],
    /// Prior states of the box, labelled by the affine blend.
    pub prior_states: usize,
    /// The trainer's report.
    pub training: TrainReport,
}

/// Learns a specialist from `drive` (its transitions, [`transitions`]) for the library `set`
/// (MLP or exact specialists, of the car whose output scales are `scales`). Errors: too few
/// transitions, a library that already explains them (the new specialist is no better than the
/// hull's blend on the held-back ones), a trainer's failure.
pub fn learn(
    set: &SpecialistSet,
    scales: &[f64; NV],
    drive: &Dataset,
    settings: &DriveSettings,
    progress: impl FnMut(super::train::Progress),
) -> Result<(Mlp, DriveReport), crate::Error> {
    settings.validate()?;
    let n = set.specialists.len();
    let (mut fit, mut check) = (Dataset::default(), Dataset::default());
    for (k, (z, y)) in drive.z.iter().zip(&drive.y).enumerate() {
        let to =
            if k % settings.held_out_every == settings.held_out_every - 1 { &mut check } else { &mut fit };
        to.z.push(*z);
        to.y.push(*y);
    }
    if fit.len() < settings.min_transitions || check.is_empty() {
        return Err(crate::Error::setting(
            "drive.transitions",
            format!("{} (of {}, {} held back)", fit.len(), drive.len(), check.len()),
            format!(
                "at least {} transitions to learn from, after 1 in {} is held back",
                settings.min_transitions, settings.held_out_every
            ),
        ));
    }
    // the specialists at every transition, scaled: rows of the least-squares fits
    let psi = |z: &[f64; NZ]| -> Vec<[f64; NV]> { set.specialists.iter().map(|s| s.eval(z)).collect() };
    let (mut g, mut c) = (vec![0.0; n * n], vec![0.0; n]);
    for (z, y) in fit.z.iter().zip(&fit.y) {
        let p = psi(z);
        for d in 0..NV {
            let s2 = 1.0 / (scales[d] * scales[d]);
            for i in 0..n {
                c[i] += s2 * p[i][d] * y[d];
                for j in 0..n {
                    g[i * n + j] += s2 * p[i][d] * p[j][d];
                }
            }
        }
    }
    let mean_diag = (0..n).map(|i| g[i * n + i]).sum::<f64>() / n as f64;
    let mut gr = g.clone();
    for i in 0..n {
        gr[i * n + i] += 1e-9 * mean_diag;
    }
    let mut hull = vec![1.0 / n as f64; n];
    SimplexQp::new(n).solve(&gr, &c, &mut hull);
    let affine = affine_fit(&g, &c, &hull, 1e-6 * mean_diag);
    let (implied, _) = Regime::implied(&affine, &set.regimes);
    let regime = Regime { mu: implied[0], mass: implied[1], drag: implied[2] };
    if !(regime.mu > 0.0 && regime.mass > 0.0 && regime.drag > 0.0) {
        return Err(crate::Error::Failed(format!(
            "the drive points to a regime no car has (mu {:.3}, mass {:.3}, drag {:.3}): too little excitation to learn from",
            regime.mu, regime.mass, regime.drag
        )));
    }
    // the training set: the drive, and the prior where it did not go
    let mut train = fit.clone();
    let mut rng = Rng::new(settings.seed);
    let bx: OperatingBox = set.operating_box;
    for _ in 0..settings.prior {
        let z = bx.sample(&mut rng);
        let p = psi(&z);
        let y: [f64; NV] = std::array::from_fn(|d| (0..n).map(|i| affine[i] * p[i][d]).sum());
        train.z.push(z);
        train.y.push(y);
    }
    let (mlp, training) = super::train::train(&train, &check, &settings.training, progress)?;
    // the check on the held-back transitions
    let rmse = |f: &dyn Fn(&[f64; NZ]) -> [f64; NV]| -> ([f64; NV], f64) {
        let mut per = [0.0; NV];
        for (z, y) in check.z.iter().zip(&check.y) {
            let a = f(z);
            for d in 0..NV {
                per[d] += (a[d] - y[d]).powi(2);
            }
        }
        let m = check.len() as f64;
        let scaled = (0..NV).map(|d| per[d] / m / (scales[d] * scales[d])).sum::<f64>().sqrt();
        (per.map(|p| (p / m).sqrt()), scaled)
    };
    let blend = |w: &[f64]| {
        let w = w.to_vec();
        move |z: &[f64; NZ]| {
            let p = psi(z);
            std::array::from_fn(|d| (0..n).map(|i| w[i] * p[i][d]).sum())
        }
    };
    let (_, r_hull) = rmse(&blend(&hull));
    let (_, r_affine) = rmse(&blend(&affine));
    let (per_new, r_new) = rmse(&|z: &[f64; NZ]| {
        let out = mlp.forward(z);
        [out[0], out[1], out[2]]
    });
    let report = DriveReport {
        transitions: fit.len(),
        held_out: check.len(),
        hull_weights: hull,
        affine_weights: affine,
        regime,
        held_out_rmse_hull: r_hull,
        held_out_rmse_affine: r_affine,
        held_out_rmse_new: r_new,
        held_out_rmse_new_physical: per_new,
        prior_states: settings.prior,
        training,
    };
    if r_new.is_nan() || r_new >= r_hull {
        return Err(crate::Error::Failed(format!(
            "the library already explains the drive: on the {} held-back transitions the new specialist's RMSE {:.3e} is no better than the hull's blend's {:.3e} (nothing to learn)",
            report.held_out, r_new, r_hull
        )));
    }
    Ok((mlp, report))
}

/// The best affine blend: `min |S (y - Psi w)|^2 + eps |w - w0|^2` s.t. `sum w = 1`, from the
/// normal equations `g`, `c`.
fn affine_fit(g: &[f64], c: &[f64], w0: &[f64], eps: f64) -> Vec<f64> {
    let n = c.len();
    // the KKT system [G + eps I, 1; 1', 0] [w; lambda] = [c + eps w0; 1], by Gaussian elimination
    let m = n + 1;
    let mut a = vec![0.0; m * (m + 1)];
    for i in 0..n {
        for j in 0..n {
            a[i * (m + 1) + j] = g[i * n + j] + if i == j { eps } else { 0.0 };
        }
        a[i * (m + 1) + n] = 1.0;
        a[n * (m + 1) + i] = 1.0;
        a[i * (m + 1) + m] = c[i] + eps * w0[i];
    }
    a[n * (m + 1) + m] = 1.0;
    for col in 0..m {
        let piv = (col..m).max_by(|&p, &q| a[p * (m + 1) + col].abs().total_cmp(&a[q * (m + 1) + col].abs()));
        let piv = piv.expect("a column");
        for k in 0..=m {
            a.swap(col * (m + 1) + k, piv * (m + 1) + k);
        }
        let d = a[col * (m + 1) + col];
        if d == 0.0 {
            return w0.to_vec();
        }
        for r in 0..m {
            if r != col {
                let f = a[r * (m + 1) + col] / d;
                for k in col..=m {
                    a[r * (m + 1) + k] -= f * a[col * (m + 1) + k];
                }
            }
        }
    }
    (0..n).map(|i| a[i * (m + 1) + m] / a[i * (m + 1) + i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_affine_fit_solves_its_constrained_least_squares() {
        // y = 1.5 a - 0.5 b exactly: the affine fit finds it, outside the simplex
        let rows = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, -1.0]];
        let (mut g, mut c) = (vec![0.0; 4], vec![0.0; 2]);
        for r in rows {
            let y = 1.5 * r[0] - 0.5 * r[1];
            for i in 0..2 {
                c[i] += r[i] * y;
                for j in 0..2 {
                    g[i * 2 + j] += r[i] * r[j];
                }
            }
        }
        let w = affine_fit(&g, &c, &[0.5, 0.5], 0.0);
        assert!((w[0] - 1.5).abs() < 1e-12 && (w[1] + 0.5).abs() < 1e-12, "{w:?}");
    }

    #[test]
    fn transitions_take_the_midpoint_and_the_mean_acceleration() {
        let t = [0.0, 0.1, 0.2];
        let x =
            [[0.0, 0.0, 0.0, 1.0, 0.0, 0.0], [0.1, 0.0, 0.0, 1.2, 0.1, 0.2], [0.2, 0.0, 0.0, 1.2, 0.1, 0.2]];
        let u = [[0.5, 0.1], [0.5, 0.1]];
        let d = transitions(&t, &x, &u, &[true, false]);
        assert_eq!(d.len(), 1);
        assert!((d.y[0][0] - 2.0).abs() < 1e-12 && (d.y[0][2] - 2.0).abs() < 1e-12);
        assert!((d.z[0][0] - 1.1).abs() < 1e-12 && d.z[0][3] == 0.5);
    }
}
