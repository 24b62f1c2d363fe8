//! The record of a run: one [`Sample`] per control step, written as CSV (`samples.csv`) as the
//! run goes, and read back (`glassbox audit --run`). Writer and reader live here together so that
//! they cannot drift apart.

use crate::adaptation::GovernorStatus;
use crate::vehicle::{NU, NX};
use serde::Serialize;

/// One logged sample (true state; the measurement may differ when it is noisy).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Sample {
    #[serde(deserialize_with = "f64_or_nan")]
    /// Time, s.
    pub t: f64,
    /// The true state `(X, Y, psi, vx, vy, omega)`.
    pub x: [f64; NX],
    /// The input applied `(D, delta)`.
    pub u: [f64; NU],
    /// The first reference point.
    pub reference: [f64; 2],
    /// Cross-track error of the true position, m (positive to the left).
    #[serde(deserialize_with = "f64_or_nan")]
    pub cross_track: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    /// Wall-clock solve time, ms.
    pub solve_ms: f64,
    /// SQP iterations.
    pub iterations: usize,
    /// Interior-point iterations of the solve's QPs (kept in memory for the benches, not in
    /// `samples.csv`).
    #[serde(skip)]
    pub qp_iterations: usize,
    /// Wall-clock time of the preparation the solve's QP came from, ms (between samples, not in
    /// `solve_ms`; 0 without one, NaN without a solve; in memory for the benches, not in
    /// `samples.csv`).
    #[serde(skip)]
    pub preparation_ms: f64,
    /// How the solve ended.
    pub status: crate::control::solver::SolveStatus,
    /// The input came from the last good plan.
    pub fallback: bool,
    /// What the Governor did.
    pub governor: GovernorStatus,
    /// One-step prediction error of the controller's model, normalised (see [`super::prediction_error`]);
    /// NaN at the first sample.
    #[serde(deserialize_with = "f64_or_nan")]
    pub prediction_error: f64,
    /// The plant runs at the regime after the shift.
    pub shifted: bool,
    /// `z = (vx, vy, omega, D, delta)` is inside the specialists' training box.
    pub in_box: bool,
    /// Stage 0's `(x_0, u_0)` at the solver's last linearisation: where the `A_0`, `B_0` it used
    /// were evaluated (NaN for solvers without one); with the weights, what `glassbox audit --run`
    /// re-evaluates.
    #[serde(deserialize_with = "array_or_nan")]
    pub lin_x: [f64; NX],
    #[serde(deserialize_with = "array_or_nan")]
    /// Stage 0's input at the solver's last linearisation.
    pub lin_u: [f64; NU],
    /// The regime the controller's model implies, `(mu, mass, drag)`: `sum_i w_i theta_i` over the
    /// specialists' regimes for the ensemble, its fixed regime for the physics controller, the
    /// truth for the oracle (NaN in records written before it existed).
    #[serde(default = "nan3", deserialize_with = "array_or_nan")]
    pub belief: [f64; 3],
    /// The effective grip the data determine, `sum_i w_i mu_i / mass_i` (the lateral forces scale
    /// with it; `mu / mass` of the physics controllers).
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub belief_grip: f64,
    /// The plant's true regime `(mu, mass, drag)`.
    #[serde(default = "nan3", deserialize_with = "array_or_nan")]
    pub truth: [f64; 3],
    /// Specialists with a non-zero weight in this sample's solve (0 for the physics controllers).
    #[serde(default)]
    pub active: usize,
    /// The Governor's window at this sample: how many directions of the simplex its data tell
    /// apart (of `n - 1`), and the conditioning of those ([`crate::adaptation::governor::Governor::excitation`];
    /// 0 and NaN without an ensemble).
    #[serde(default)]
    pub excitation_rank: usize,
    /// See `excitation_rank`.
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub excitation_cond: f64,
    /// When the input computed at this sample reached the plant, ms after the measurement (0:
    /// synchronous; NaN: the controller was still busy with an earlier solve and started none,
    /// [`super::real_time`]).
    #[serde(default, deserialize_with = "f64_or_nan")]
    pub latency_ms: f64,
    /// The state estimator's estimate, which the controller solved from (NaN without one).
    #[serde(default = "nan6", deserialize_with = "array_or_nan")]
    pub estimate: [f64; NX],
    /// The window test's statistic: what the library's hull costs the best fit of the
    /// Governor's window, over what its errors and the noise explain ([`crate::driver::novelty`];
    /// NaN without a Governor or on a short window).
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub novelty: f64,
    /// The best hull blend's residual over the same floor (1: what the library's errors explain).
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub novelty_hull: f64,
    /// The library does not explain the car at this sample (the test's flag).
    #[serde(default)]
    pub unexplained: bool,
    /// Where the data point when it does not: the best affine blend's implied `(mu, mass, drag)`
    /// (NaN otherwise).
    #[serde(default = "nan3", deserialize_with = "array_or_nan")]
    pub beyond: [f64; 3],
    /// The reference speed the solve tracked, m/s (below the one asked for where the grip the
    /// controller believes cannot carry it, [`crate::driver::speed`]).
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub v_ref: f64,
}

impl Sample {
    /// A sample that holds only a state and an input (the rest NaN or empty): what a replay
    /// needs of a record read back from its CSV.
    pub fn at(t: f64, x: [f64; NX], u: [f64; NU]) -> Self {
        Sample {
            t,
            x,
            u,
            reference: [f64::NAN; 2],
            cross_track: f64::NAN,
            solve_ms: f64::NAN,
            iterations: 0,
            qp_iterations: 0,
            preparation_ms: f64::NAN,
            status: crate::control::solver::SolveStatus::Solved,
            fallback: false,
            governor: GovernorStatus::Idle,
            prediction_error: f64::NAN,
            shifted: false,
            in_box: true,
            lin_x: [f64::NAN; NX],
            lin_u: [f64::NAN; NU],
            belief: nan3(),
            belief_grip: f64::NAN,
            truth: nan3(),
            active: 0,
            excitation_rank: 0,
            excitation_cond: f64::NAN,
            latency_ms: f64::NAN,
            estimate: [f64::NAN; NX],
            novelty: f64::NAN,
            novelty_hull: f64::NAN,
            unexplained: false,
            beyond: nan3(),
            v_ref: f64::NAN,
        }
    }
}

/// A run's samples read back from its CSV: each row's state, input and blend weights (`w0..`;
/// empty for a physics run). Errors name the file and line.
pub fn read_samples(path: &std::path::Path) -> crate::Result<(Vec<Sample>, Vec<Vec<f64>>)> {
    let (header, rows) = read_table(path)?;
    let n = rows.len();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| crate::Error::invalid(path, format!("no column `{name}`")))
    };
    let mut xs = [0; NX];
    for (c, name) in xs.iter_mut().zip(["x", "y", "psi", "vx", "vy", "omega"]) {
        *c = col(name)?;
    }
    let us = [col("D")?, col("delta")?];
    let t = col("t")?;
    let wcols: Vec<usize> = (0..).map_while(|i| header.iter().position(|h| *h == format!("w{i}"))).collect();
    let (mut samples, mut weights) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for v in &rows {
        samples.push(Sample::at(v[t], xs.map(|c| v[c]), us.map(|c| v[c])));
        weights.push(wcols.iter().map(|c| v[*c]).collect());
    }
    Ok((samples, weights))
}

fn nan() -> f64 {
    f64::NAN
}

fn nan3() -> [f64; 3] {
    [f64::NAN; 3]
}

fn nan6() -> [f64; NX] {
    [f64::NAN; NX]
}

/// Reads a float written by `serde_json`, which writes NaN and infinities as `null`: `null`
/// reads back as NaN.
pub(crate) fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    use serde::Deserialize;
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// [`f64_or_nan`] for an array.
pub(crate) fn array_or_nan<'de, D: serde::Deserializer<'de>, const N: usize>(
    d: D,
) -> Result<[f64; N], D::Error> {
    use serde::Deserialize;
    let v = Vec::<Option<f64>>::deserialize(d)?;
    if v.len() != N {
        return Err(serde::de::Error::invalid_length(v.len(), &"the array's length"));
    }
    Ok(std::array::from_fn(|i| v[i].unwrap_or(f64::NAN)))
}

/// The samples as CSV (header first); `weights` as in [`super::Run`], one column per weight. Without
/// `timings` the wall-clock column `solve_ms` is left out, so that two runs compare byte for byte.
pub fn to_csv(samples: &[Sample], weights: &[f64], n_weights: usize, timings: bool) -> String {
    let mut s = csv_header(n_weights, timings);
    for (k, m) in samples.iter().enumerate() {
        s.push_str(&csv_row(m, &weights[k * n_weights..(k + 1) * n_weights], timings));
    }
    s
}

/// The CSV header line (with its newline) of [`to_csv`].
pub fn csv_header(n_weights: usize, timings: bool) -> String {
    use std::fmt::Write;
    let mut s = String::from(
        "t,x,y,psi,vx,vy,omega,D,delta,ref_x,ref_y,cross_track,solve_ms,iterations,status,fallback,\
         governor,prediction_error,shifted,in_box,lin_x,lin_y,lin_psi,lin_vx,lin_vy,lin_omega,lin_D,lin_delta,\
         belief_mu,belief_mass,belief_drag,belief_grip,true_mu,true_mass,true_drag,active,\
         excitation_rank,excitation_cond,latency_ms,est_x,est_y,est_psi,est_vx,est_vy,est_omega,\
         novelty,novelty_hull,unexplained,beyond_mu,beyond_mass,beyond_drag,v_ref",
    );
    if !timings {
        s = s.replace(",solve_ms,", ",");
    }
    for i in 0..n_weights {
        let _ = write!(s, ",w{i}");
    }
    s.push('\n');
    s
}

/// One CSV line (with its newline) of [`to_csv`]: a sample and its weights.
pub fn csv_row(m: &Sample, weights: &[f64], timings: bool) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let solve = if timings { format!("{:.4},", m.solve_ms) } else { String::new() };
    let _ = write!(
        s,
        "{},{},{},{},{},{},{},{},{},{},{},{},{solve}{},{},{},{},{},{},{}",
        m.t,
        m.x[0],
        m.x[1],
        m.x[2],
        m.x[3],
        m.x[4],
        m.x[5],
        m.u[0],
        m.u[1],
        m.reference[0],
        m.reference[1],
        m.cross_track,
        m.iterations,
        m.status.as_str(),
        m.fallback,
        m.governor.as_str(),
        m.prediction_error,
        m.shifted,
        m.in_box,
    );
    for v in m.lin_x.iter().chain(&m.lin_u).chain(&m.belief).chain([&m.belief_grip]).chain(&m.truth) {
        let _ = write!(s, ",{v}");
    }
    let _ = write!(s, ",{},{},{},{}", m.active, m.excitation_rank, m.excitation_cond, m.latency_ms);
    for v in &m.estimate {
        let _ = write!(s, ",{v}");
    }
    let _ = write!(s, ",{},{},{}", m.novelty, m.novelty_hull, m.unexplained);
    for v in &m.beyond {
        let _ = write!(s, ",{v}");
    }
    let _ = write!(s, ",{}", m.v_ref);
    for v in weights {
        let _ = write!(s, ",{v}");
    }
    s.push('\n');
    s
}

/// A samples CSV written by [`to_csv`]: its header and every row's values (`nan` and unparsable
/// fields read as NaN). Errors name the file and line.
pub fn read_table(path: &std::path::Path) -> crate::Result<(Vec<String>, Vec<Vec<f64>>)> {
    let text = std::fs::read_to_string(path).map_err(|e| crate::Error::io(path, e))?;
    let mut records = crate::util::table::records(&text)
        .map_err(|(line, m)| crate::Error::parse(path, line, 1, m))?
        .into_iter();
    let (_, header) = records.next().ok_or_else(|| crate::Error::invalid(path, "empty: no header"))?;
    let mut rows = Vec::new();
    for (line, fields) in records {
        if fields.len() != header.len() {
            return Err(crate::Error::parse(
                path,
                line,
                fields.len().min(header.len()) + 1,
                format!("{} fields, the header has {}", fields.len(), header.len()),
            ));
        }
        rows.push(fields.iter().map(|s| s.parse::<f64>().unwrap_or(f64::NAN)).collect());
    }
    if rows.is_empty() {
        return Err(crate::Error::invalid(path, "holds no samples"));
    }
    Ok((header, rows))
}

/// One row of a samples CSV written by [`to_csv`]: the header, the values of row `step` (from 0),
/// and how many rows the file has.
pub fn read_row(path: &std::path::Path, step: usize) -> crate::Result<(Vec<String>, Vec<f64>, usize)> {
    let (header, mut rows) = read_table(path)?;
    let n = rows.len();
    if step >= n {
        return Err(crate::Error::setting(
            "audit.step",
            step,
            format!("a sample of the run: 0..={} ({n} samples)", n - 1),
        ));
    }
    Ok((header, rows.swap_remove(step), n))
}
