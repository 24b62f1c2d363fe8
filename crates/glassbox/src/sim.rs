//! Synchronous closed-loop simulation: the plant waits for the controller.
//!
//! The plant is the ground-truth single-track model at the plant's regime, integrated with RKF45
//! (or RK4 with sub-steps) over each sample with the input held.

use crate::mpc::{Controller, NmpcSolver, StepReport};
use crate::track::Track;
use crate::vehicle::{self, CarParams, Integrator, Regime, NU, NX};
use serde::Serialize;

/// One logged sample.
#[derive(Clone, Debug, Serialize)]
pub struct Sample {
    pub t: f64,
    pub x: [f64; NX],
    pub u: [f64; NU],
    pub reference: [f64; 2],
    pub cross_track: f64,
    pub solve_ms: f64,
    pub iterations: usize,
    pub status: crate::sqp::SolveStatus,
    pub fallback: bool,
}

/// Summary statistics of a run.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub steps: usize,
    /// Arc length driven along the centre line, m.
    pub progress_m: f64,
    pub laps: f64,
    /// Solves whose status is not `solved`.
    pub failures: usize,
    pub fallbacks: usize,
    pub rmse: Rmse,
    pub solve_ms: Percentiles,
    pub iterations: Percentiles,
    /// Mean time split per solve, ms.
    pub breakdown_ms: Breakdown,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct Rmse {
    /// Of `vx - v_ref`.
    pub vx: f64,
    pub vy: f64,
    pub cross_track: f64,
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Percentiles {
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

impl Percentiles {
    /// Of a sample (sorted internally).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Percentiles::default();
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Percentiles { median: at(0.5), p95: at(0.95), max: v[v.len() - 1] }
    }
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Breakdown {
    pub eval: f64,
    pub qp: f64,
    pub other: f64,
}

impl Breakdown {
    /// The mean time split of some solves, ms.
    pub fn mean_ms<'a>(infos: impl ExactSizeIterator<Item = &'a crate::sqp::SolveInfo>) -> Self {
        let n = infos.len().max(1) as f64;
        let mut bd = Breakdown::default();
        for i in infos {
            bd.eval += i.time.eval_s * 1e3 / n;
            bd.qp += i.time.qp_s * 1e3 / n;
            bd.other += i.time.other_s * 1e3 / n;
        }
        bd
    }
}

/// A closed-loop run.
pub struct Run {
    pub samples: Vec<Sample>,
    pub summary: Summary,
}

/// Configuration of a run.
pub struct SimConfig {
    pub car: CarParams,
    /// The plant's regime.
    pub regime: Regime,
    pub integrator: Integrator,
    pub duration: f64,
    /// Initial forward speed, m/s.
    pub v0: f64,
}

/// Where a run starts: on the centre line at `s = 0`, aligned with it, at speed `v0`.
pub fn start_state(track: &Track, v0: f64) -> [f64; NX] {
    let p = track.position(0.0);
    [p[0], p[1], track.heading(0.0), v0, 0.0, 0.0]
}

/// Runs the closed loop; `model(t)` gives the controller's model parameters at time `t`, and
/// `on_step` sees every step (progress reporting).
pub fn run<S: NmpcSolver>(
    cfg: &SimConfig,
    track: &Track,
    ctrl: &mut Controller<S>,
    model: impl Fn(f64) -> Vec<f64>,
    mut on_step: impl FnMut(usize, usize),
) -> Run {
    let ts = ctrl.ocp.settings.ts;
    let steps = (cfg.duration / ts).round() as usize;
    let mut x = start_state(track, cfg.v0);
    let mut samples = Vec::with_capacity(steps);
    let mut progress = 0.0;
    let mut last_s: Option<f64> = None;
    let mut reports: Vec<StepReport> = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * ts;
        let rep = ctrl.step(track, &x, &model(t));
        if let Some(ls) = last_s {
            let l = track.length();
            let mut ds = rep.s - ls;
            if ds < -0.5 * l {
                ds += l;
            } else if ds > 0.5 * l {
                ds -= l;
            }
            if ds.is_finite() {
                progress += ds;
            }
        }
        last_s = Some(rep.s);
        samples.push(Sample {
            t,
            x,
            u: rep.u,
            reference: rep.reference,
            cross_track: rep.cross_track,
            solve_ms: rep.info.time.total_s * 1e3,
            iterations: rep.info.iterations,
            status: rep.status,
            fallback: rep.fallback,
        });
        reports.push(rep);
        let u = rep.u;
        let regime = cfg.regime;
        x = cfg.integrator.step(|x: &[f64; NX]| vehicle::derivative(&cfg.car, &regime, x, &u), &x, ts);
        on_step(k + 1, steps);
    }
    let v_ref = ctrl.settings.v_ref;
    let n = samples.len().max(1) as f64;
    let rms = |f: &dyn Fn(&Sample) -> f64| (samples.iter().map(|s| f(s).powi(2)).sum::<f64>() / n).sqrt();
    let solve: Vec<f64> = samples.iter().map(|s| s.solve_ms).collect();
    let iters: Vec<f64> = samples.iter().map(|s| s.iterations as f64).collect();
    let bd = Breakdown::mean_ms(reports.iter().map(|r| &r.info));
    let summary = Summary {
        steps: samples.len(),
        progress_m: progress,
        laps: progress / track.length(),
        failures: samples.iter().filter(|s| s.status != crate::sqp::SolveStatus::Solved).count(),
        fallbacks: samples.iter().filter(|s| s.fallback).count(),
        rmse: Rmse {
            vx: rms(&|s| s.x[3] - v_ref),
            vy: rms(&|s| s.x[4]),
            cross_track: rms(&|s| if s.cross_track.is_finite() { s.cross_track } else { 0.0 }),
        },
        solve_ms: Percentiles::of(&solve),
        iterations: Percentiles::of(&iters),
        breakdown_ms: bd,
    };
    Run { samples, summary }
}

/// The samples as CSV (header first).
pub fn to_csv(samples: &[Sample]) -> String {
    let mut s = String::from(
        "t,x,y,psi,vx,vy,omega,D,delta,ref_x,ref_y,cross_track,solve_ms,iterations,status,fallback\n",
    );
    for m in samples {
        use std::fmt::Write;
        let status = m.status.as_str();
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{:.4},{},{},{}",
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
            m.solve_ms,
            m.iterations,
            status,
            m.fallback
        );
    }
    s
}
