//! `glassbox bench ...`: benchmarks that print JSON.

use crate::{print_json, CmdResult};
use glassbox::bench::{solve_bench, SolveBench};
use glassbox::mpc::{Controller, MpcSettings, NmpcSolver};
use glassbox::ocp::{Ocp, OcpSettings};
use glassbox::qp::clarabel::ClarabelQp;
use glassbox::sim::{self, Breakdown, Percentiles, SimConfig};
use glassbox::sqp::{Sqp, SqpSettings};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Integrator, Regime};

#[derive(clap::Subcommand)]
pub enum Command {
    /// The symbolic tape: value + Jacobian of 8 blended MLPs (5-64-64-64-3) at 15 stages.
    Sx {
        /// Timed calls per variant.
        #[arg(long, default_value_t = 300)]
        runs: usize,
        /// Seed of the random MLP weights.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print JSON (the only output format of benchmarks; accepted for symmetry).
        #[arg(long)]
        json: bool,
    },
    /// Governor latency: one update (8 specialists, window 20) and its simplex QP.
    Governor {
        /// Timed updates.
        #[arg(long, default_value_t = 2000)]
        runs: usize,
        /// Seed of the random transitions.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print JSON (the only output format of benchmarks).
        #[arg(long)]
        json: bool,
    },
    /// NMPC solve time over a recorded closed-loop sequence of states.
    Solve {
        /// orca or f1tenth.
        #[arg(long, default_value = "orca")]
        car: String,
        /// physics.
        #[arg(long, default_value = "physics")]
        model: String,
        /// sqp, rti, ipopt or ipopt-lbfgs (feature `ipopt`).
        #[arg(long, default_value = "sqp")]
        solver: String,
        /// Track of the recorded run (`builtin`, a folder or file); f1tenth scales it by 4.3.
        #[arg(long, default_value = "builtin")]
        track: String,
        /// Seconds of closed loop to record (RTI) and replay.
        #[arg(long, default_value_t = 13.0)]
        duration: f64,
        /// Print JSON (the only output format of benchmarks).
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: Command) -> CmdResult {
    match cmd {
        Command::Sx { runs, seed, json: _ } => {
            if runs == 0 {
                return Err("--runs must be at least 1".into());
            }
            print_json(&glassbox::bench::sx_bench(runs, seed))
        }
        Command::Governor { runs, seed, json: _ } => {
            if runs == 0 {
                return Err("--runs must be at least 1".into());
            }
            print_json(&glassbox::bench::governor_bench(runs, seed))
        }
        Command::Solve { car, model, solver, track, duration, json: _ } => {
            bench_solve(&car, &model, &solver, &track, duration)
        }
    }
}

fn bench_solve(car_name: &str, model: &str, solver: &str, track: &str, duration: f64) -> CmdResult {
    let car = CarParams::by_name(car_name).map_err(|e| e.to_string())?;
    if model != "physics" {
        return Err(format!("--model `{model}`: only `physics` is available (valid: physics)"));
    }
    let scale = if car.name == "f1tenth" { 4.3 } else { 1.0 };
    let mut tr = Track::load(track).map_err(|e| e.to_string())?;
    if scale != 1.0 {
        tr = tr.scaled(scale);
    }
    let v_ref = 1.5 * scale;
    let nominal = [1.0, 1.0, 1.0];
    // record a closed-loop run with RTI
    let ocp = Ocp::physics(car.clone(), OcpSettings::default()).map_err(|e| e.to_string())?;
    let sqp = Sqp::new(&ocp, SqpSettings::rti(), ClarabelQp::default()).map_err(|e| e.to_string())?;
    let mut ctrl = Controller::new(ocp, sqp, MpcSettings { v_ref });
    let cfg = SimConfig {
        car: car.clone(),
        regime: Regime::NOMINAL,
        integrator: Integrator::Rkf45,
        duration,
        v0: 0.5 * v_ref,
    };
    eprintln!("recording {duration} s of closed loop on {} ...", tr.name());
    let record = sim::run(&cfg, &tr, &mut ctrl, |_| nominal.to_vec(), |_, _| {}).samples;
    // build and replay
    let ocp = Ocp::physics(car.clone(), OcpSettings::default()).map_err(|e| e.to_string())?;
    let build_ms = ocp.build_ms;
    let mut sqp = crate::nmpc_solver(solver, &ocp)?;
    eprintln!("replaying {} states with {solver} ...", record.len());
    let infos = solve_bench(&ocp, &mut sqp, &tr, &record, v_ref, &nominal);
    let ms: Vec<f64> = infos.iter().map(|i| i.time.total_s * 1e3).collect();
    let breakdown = Breakdown::mean_ms(infos.iter());
    let mut status = std::collections::BTreeMap::new();
    for i in &infos {
        *status.entry(i.status.as_str().to_string()).or_insert(0) += 1;
    }
    let out = SolveBench {
        car: car.name.clone(),
        model: model.into(),
        solver: solver.into(),
        qp: sqp.name(),
        track: tr.name().into(),
        build_ms,
        solves: infos.len(),
        solve_ms: Percentiles::of(&ms),
        solve_min_ms: ms.iter().copied().fold(f64::INFINITY, f64::min),
        iterations: Percentiles::of(&infos.iter().map(|i| i.iterations as f64).collect::<Vec<_>>()),
        qp_iterations: Percentiles::of(&infos.iter().map(|i| i.qp_iterations as f64).collect::<Vec<_>>()),
        breakdown,
        status,
    };
    print_json(&out)
}
