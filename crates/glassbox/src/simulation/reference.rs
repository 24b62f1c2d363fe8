//! Recorded closed-loop trajectories (CSV `t,x,y,psi,vx,vy,omega,D,delta`) and their re-simulation.
//!
//! Row `k` holds the state at `t_k` and the input applied from `t_k` to `t_{k+1}`; the last row may
//! have no input (empty or `nan`). [`validate`] re-simulates every step from the recorded state and
//! input and compares with the next recorded state: a model and integrator that implement the
//! plant's equations reproduce the record to rounding error.

use crate::vehicle::{self, CarParams, Integrator, Regime, NU, NX};
use crate::{Error, Result};
use serde::Serialize;
use std::path::Path;

/// The expected CSV header.
pub const HEADER: [&str; 9] = ["t", "x", "y", "psi", "vx", "vy", "omega", "D", "delta"];

/// A recorded trajectory.
#[derive(Clone, Debug, Default)]
pub struct Trajectory {
    /// Times, s.
    pub t: Vec<f64>,
    /// Recorded states.
    pub x: Vec<[f64; NX]>,
    /// Inputs; `u.len()` is `x.len()` or `x.len() - 1` (no input after the last state).
    pub u: Vec<[f64; NU]>,
}

impl Trajectory {
    /// Reads a trajectory CSV; errors name the file, line and column.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut records = crate::util::table::records(&text)
            .map_err(|(line, m)| Error::parse(path, line, 1, m))?
            .into_iter();
        let (hl, cols) = records.next().ok_or_else(|| Error::invalid(path, "empty file"))?;
        if cols != HEADER {
            return Err(Error::parse(
                path,
                hl,
                1,
                format!("header must be `{}`, found `{}`", HEADER.join(","), cols.join(",")),
            ));
        }
        let rows: Vec<(usize, Vec<String>)> = records.collect();
        let mut tr = Trajectory::default();
        for (k, (ln, f)) in rows.iter().enumerate() {
            let ln = *ln;
            if f.len() != HEADER.len() {
                return Err(Error::parse(
                    path,
                    ln,
                    f.len().min(HEADER.len()) + 1,
                    format!("row has {} fields, expected {}", f.len(), HEADER.len()),
                ));
            }
            let mut v = [0.0; 9];
            for (j, s) in f.iter().enumerate() {
                let parsed: Option<f64> = if s.is_empty() { Some(f64::NAN) } else { s.parse().ok() };
                v[j] = parsed.ok_or_else(|| {
                    Error::parse(path, ln, j + 1, format!("`{s}` in column `{}` is not a number", HEADER[j]))
                })?;
                let last_input = k + 1 == rows.len() && j >= 7;
                if !v[j].is_finite() && !last_input {
                    return Err(Error::parse(
                        path,
                        ln,
                        j + 1,
                        format!("`{s}` in column `{}` is not finite", HEADER[j]),
                    ));
                }
            }
            if let Some(&tp) = tr.t.last() {
                if v[0] <= tp {
                    return Err(Error::parse(
                        path,
                        ln,
                        1,
                        format!("time {} does not increase (previous {tp})", v[0]),
                    ));
                }
            }
            tr.t.push(v[0]);
            tr.x.push([v[1], v[2], v[3], v[4], v[5], v[6]]);
            if v[7].is_finite() && v[8].is_finite() {
                tr.u.push([v[7], v[8]]);
            }
        }
        if tr.x.len() < 2 {
            return Err(Error::invalid(path, format!("{} rows, need at least 2", tr.x.len())));
        }
        Ok(tr)
    }

    /// Number of transitions with a recorded input.
    pub fn steps(&self) -> usize {
        self.u.len().min(self.x.len() - 1)
    }
}

/// Result of re-simulating a trajectory.
#[derive(Clone, Debug, Serialize)]
pub struct Validation {
    /// Steps compared.
    pub steps: usize,
    /// Largest absolute error over all states.
    pub max_abs_error: f64,
    /// Largest absolute error per state.
    pub max_abs_error_per_state: [f64; NX],
}

/// Re-simulates each step `k` from `(x_k, u_k)` over `t_{k+1} - t_k` and compares with `x_{k+1}`.
pub fn validate(traj: &Trajectory, car: &CarParams, regime: &Regime, integrator: Integrator) -> Validation {
    let mut per = [0.0f64; NX];
    let steps = traj.steps();
    for k in 0..steps {
        let u = traj.u[k];
        let h = traj.t[k + 1] - traj.t[k];
        let next = integrator.step(|x: &[f64; NX]| vehicle::derivative(car, regime, x, &u), &traj.x[k], h);
        for i in 0..NX {
            per[i] = per[i].max((next[i] - traj.x[k + 1][i]).abs());
        }
    }
    Validation { steps, max_abs_error: per.iter().copied().fold(0.0, f64::max), max_abs_error_per_state: per }
}
