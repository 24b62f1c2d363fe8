//! `glassbox simulate` and the closed-loop part of `glassbox demo`.

use crate::{print_json, write_file, CmdResult};
use glassbox::mpc::{Controller, MpcSettings};
use glassbox::ocp::{Ocp, OcpSettings};
use glassbox::sim::{self, SimConfig};
use glassbox::svg::{self, Polyline};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Integrator, Regime};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Clone)]
pub struct Args {
    /// Parameter set: orca, orca-dd or f1tenth.
    #[arg(long, default_value = "orca")]
    pub car: String,
    /// A folder with `<name>_center.txt` (ETHZ format), such a file, a CSV `x,y[,width]`, or `builtin`.
    #[arg(long, default_value = "builtin")]
    pub track: String,
    /// Scale the track (e.g. 4.3 for the 1:10 car on the 1:43 ETHZ track).
    #[arg(long, default_value_t = 1.0)]
    pub track_scale: f64,
    /// Controller model: physics (the exact model at the plant's regime).
    #[arg(long, default_value = "physics")]
    pub controller: String,
    /// sqp (converged), rti (one QP per sample), ipopt or ipopt-lbfgs (feature `ipopt`).
    #[arg(long, default_value = "rti")]
    pub solver: String,
    /// QP backend of sqp/rti: riccati (structure-exploiting interior point) or clarabel.
    #[arg(long, default_value = "riccati")]
    pub qp: String,
    /// Simulated time, s.
    #[arg(long, default_value_t = 14.0)]
    pub duration: f64,
    /// The plant's regime, e.g. `mu=0.5,mass=1.2,drag=1.4`.
    #[arg(long, default_value = "")]
    pub regime: String,
    /// Reference speed, m/s.
    #[arg(long, default_value_t = 1.5)]
    pub v_ref: f64,
    /// Plant integrator: rkf45, rk4 (4 sub-steps), rk4:N.
    #[arg(long, default_value = "rkf45")]
    pub integrator: String,
    /// Output folder (CSV time series, JSON summary, SVG trajectory).
    #[arg(long, default_value = "out/simulate")]
    pub out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> CmdResult {
    let car = CarParams::by_name(&a.car).map_err(|e| e.to_string())?;
    let regime = Regime::parse(&a.regime).map_err(|e| format!("--regime: {e}"))?;
    let integrator = Integrator::parse(&a.integrator).map_err(|e| format!("--integrator: {e}"))?;
    if a.integrator == "euler" {
        return Err(
            "--integrator: the plant needs rkf45 or rk4 (euler is the controller's discretisation)".into()
        );
    }
    if !(a.duration.is_finite() && a.duration > 0.0) {
        return Err(format!("--duration {} must be positive", a.duration));
    }
    if !(a.v_ref.is_finite() && a.v_ref > 0.0) {
        return Err(format!("--v-ref {} must be positive", a.v_ref));
    }
    if !(a.track_scale.is_finite() && a.track_scale > 0.0) {
        return Err(format!("--track-scale {} must be positive", a.track_scale));
    }
    if a.controller != "physics" {
        return Err(format!("--controller `{}`: only `physics` is available (valid: physics)", a.controller));
    }
    let mut track = Track::load(&a.track).map_err(|e| e.to_string())?;
    if a.track_scale != 1.0 {
        track = track.scaled(a.track_scale);
    }
    let ocp = Ocp::physics(car.clone(), OcpSettings::default()).map_err(|e| e.to_string())?;
    let solver = crate::nmpc_solver(&a.solver, &a.qp, &ocp)?;
    let mut ctrl = Controller::new(ocp, solver, MpcSettings { v_ref: a.v_ref });
    let cfg = SimConfig { car, regime, integrator, duration: a.duration, v0: 0.5 * a.v_ref };
    let model = [regime.mu, regime.mass, regime.drag];
    let bar = crate::progress::Bar::new("simulating", (a.duration / 0.02).round() as usize);
    let run = sim::run(
        &cfg,
        &track,
        &mut ctrl,
        |_| model.to_vec(),
        |k, n| bar.set_with(k, &format!("{:>5.1}/{:.1} s", k as f64 * 0.02, n as f64 * 0.02)),
    );
    bar.finish();
    write_outputs(&a.out, &track, &run, &format!("{} on {} ({})", a.car, track.name(), a.solver))?;
    if a.json {
        print_json(&run.summary)
    } else {
        let s = &run.summary;
        println!(
            "steps {}  laps {:.3}  progress {:.2} m  failures {}  fallbacks {}",
            s.steps, s.laps, s.progress_m, s.failures, s.fallbacks
        );
        println!(
            "rmse  vx-v_ref {:.4} m/s  vy {:.4} m/s  cross-track {:.4} m",
            s.rmse.vx, s.rmse.vy, s.rmse.cross_track
        );
        println!(
            "solve median {:.3} ms  p95 {:.3} ms  max {:.3} ms",
            s.solve_ms.median, s.solve_ms.p95, s.solve_ms.max
        );
        println!("wrote {}/{{samples.csv,summary.json,trajectory.svg}}", a.out.display());
        Ok(())
    }
}

/// Writes `samples.csv`, `summary.json` and `trajectory.svg` into `out`.
pub fn write_outputs(out: &Path, track: &Track, run: &sim::Run, title: &str) -> CmdResult {
    write_file(&out.join("samples.csv"), &sim::to_csv(&run.samples))?;
    let json = serde_json::to_string_pretty(&run.summary).map_err(|e| e.to_string())?;
    write_file(&out.join("summary.json"), &json)?;
    let path: Vec<[f64; 2]> = run.samples.iter().map(|s| [s.x[0], s.x[1]]).collect();
    let lines = [Polyline { points: &path, closed: false, stroke: "#1f77b4", width: 2.0 }];
    write_file(&out.join("trajectory.svg"), &svg::track_figure(track, &lines, title, 900.0))
}
