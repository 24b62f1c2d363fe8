//! `glassbox validate`: re-simulate a recorded trajectory.

use crate::{print_json, CmdResult};
use glassbox::simulation::reference::{validate, Trajectory};
use glassbox::vehicle::{CarParams, Integrator, Regime};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Parameter set: orca, orca-dd or f1tenth.
    #[arg(long, default_value = "orca")]
    car: String,
    /// euler, rk4 (4 sub-steps), rk4:N or rkf45.
    #[arg(long, default_value = "rkf45")]
    integrator: String,
    /// Regime scales, e.g. `mu=0.5,mass=1.2,drag=1.4`.
    #[arg(long, default_value = "")]
    regime: String,
    /// Trajectory CSV with columns t,x,y,psi,vx,vy,omega,D,delta.
    #[arg(long)]
    reference: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> CmdResult {
    let car = CarParams::by_name(&a.car).map_err(crate::args::user_error)?;
    let integrator = Integrator::parse(&a.integrator).map_err(|e| format!("--integrator: {e}"))?;
    let regime = Regime::parse(&a.regime).map_err(|e| format!("--regime: {e}"))?;
    let traj = Trajectory::load(&a.reference).map_err(crate::args::user_error)?;
    let v = validate(&traj, &car, &regime, integrator);
    if a.json {
        return print_json(&v);
    }
    println!("{} steps, car {}, integrator {integrator}", v.steps, car.name);
    println!("max |error| {:.3e}", v.max_abs_error);
    for (name, e) in ["X", "Y", "psi", "vx", "vy", "omega"].iter().zip(v.max_abs_error_per_state) {
        println!("  {name:<6}{e:.3e}");
    }
    Ok(())
}
