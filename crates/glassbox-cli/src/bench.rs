//! `glassbox bench ...`: benchmarks that print JSON.

use crate::{print_json, CmdResult};
use glassbox::bench::{qp_bench, solve_bench, RecordingQp, SolveBench};
use glassbox::mpc::{Controller, MpcSettings, NmpcSolver};
use glassbox::ocp::{Ocp, OcpSettings};
use glassbox::qp::clarabel::ClarabelQp;
use glassbox::qp::riccati::RiccatiQp;
use glassbox::sim::{self, Breakdown, ModelSource, Percentiles, SimConfig};
use glassbox::sqp::{HessianKind, Sqp, SqpSettings};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Regime};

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
    /// QP backends on the NMPC's QPs recorded along a closed-loop run: riccati and clarabel
    /// (Gauss-Newton QPs, which both accept).
    Qp {
        #[command(flatten)]
        run: RecordArgs,
        /// Mode whose QPs are recorded on replay: rti (one per sample) or sqp (every iteration).
        #[arg(long, default_value = "rti")]
        solver: String,
        /// Timed passes over the recorded QPs.
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Print JSON (the only output format of benchmarks).
        #[arg(long)]
        json: bool,
    },
    /// Two NMPC solvers on the same closed-loop states (default: sqp against ipopt, which needs
    /// the `ipopt` feature): objective and input differences per state.
    Parity {
        #[command(flatten)]
        run: RecordArgs,
        /// Use every n-th recorded state.
        #[arg(long, default_value_t = 5)]
        every: usize,
        /// The two solvers (see `bench solve --solver`).
        #[arg(long, default_value = "sqp")]
        a: String,
        #[arg(long, default_value = "ipopt")]
        b: String,
        /// QP backend of native solvers.
        #[arg(long, default_value = "riccati")]
        qp: String,
        /// IPOPT's tolerance (tighter than its default: the reference optimum).
        #[arg(long, default_value_t = 1e-12)]
        ipopt_tol: f64,
        /// Also print every state.
        #[arg(long)]
        per_state: bool,
        /// Print JSON (the only output format of benchmarks).
        #[arg(long)]
        json: bool,
    },
    /// NMPC solve time over a recorded closed-loop sequence of states.
    Solve {
        #[command(flatten)]
        run: RecordArgs,
        /// physics, or ensemble (the hybrid library's specialists, uniform weights; also replays
        /// physics on the same states and reports `slowdown`).
        #[arg(long, default_value = "physics")]
        model: String,
        /// Specialist library of `--model ensemble` (default: models/<car>/hybrid).
        #[arg(long)]
        library: Option<std::path::PathBuf>,
        /// sqp, rti, ipopt or ipopt-lbfgs (feature `ipopt`).
        #[arg(long, default_value = "sqp")]
        solver: String,
        /// QP backend of sqp/rti: riccati or clarabel.
        #[arg(long, default_value = "riccati")]
        qp: String,
        /// Print JSON (the only output format of benchmarks).
        #[arg(long)]
        json: bool,
    },
}

/// The closed-loop run a benchmark records (RTI at the nominal regime) and replays.
#[derive(clap::Args)]
pub struct RecordArgs {
    /// orca or f1tenth.
    #[arg(long, default_value = "orca")]
    car: String,
    /// Track of the recorded run (`builtin`, a folder or file); f1tenth scales it by 4.3.
    #[arg(long, default_value = "builtin")]
    track: String,
    /// Seconds of closed loop to record.
    #[arg(long, default_value_t = 13.0)]
    duration: f64,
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
        Command::Solve { run, model, library, solver, qp, json: _ } => {
            bench_solve(&run, &model, library.as_deref(), &solver, &qp)
        }
        Command::Parity { run, every, a, b, qp, ipopt_tol, per_state, json: _ } => {
            bench_parity(&run, every, [&a, &b], (&qp, ipopt_tol), per_state)
        }
        Command::Qp { run, solver, reps, json: _ } => bench_qp(&run, &solver, reps),
    }
}

/// A closed-loop run of the physics controller (RTI, Riccati QPs) at the nominal regime, for
/// replay: the car, track, reference speed and samples.
fn record(
    RecordArgs { car: car_name, track, duration }: &RecordArgs,
) -> Result<(CarParams, Track, f64, Vec<sim::Sample>), String> {
    let duration = *duration;
    let car = CarParams::by_name(car_name).map_err(|e| e.to_string())?;
    if !(duration.is_finite() && duration > 0.0) {
        return Err(format!("--duration {duration} must be positive"));
    }
    let scale = if car.name == "f1tenth" { 4.3 } else { 1.0 };
    let mut tr = Track::load(track).map_err(|e| e.to_string())?;
    if scale != 1.0 {
        tr = tr.scaled(scale);
    }
    let v_ref = 1.5 * scale;
    // record a closed-loop run with RTI
    let ocp = Ocp::physics(car.clone(), OcpSettings::default()).map_err(|e| e.to_string())?;
    let sqp = Sqp::new(&ocp, SqpSettings::rti(), RiccatiQp::default()).map_err(|e| e.to_string())?;
    let mut ctrl = Controller::new(ocp, sqp, MpcSettings { v_ref });
    // start at v_ref: a slow start's first samples are far outside the specialists' box
    let cfg = SimConfig::steady(car.clone(), Regime::NOMINAL, duration, v_ref);
    eprintln!("recording {duration} s of closed loop on {} ...", tr.name());
    let mut source = ModelSource::Physics(Regime::NOMINAL);
    let record = sim::run(&cfg, &tr, &mut ctrl, &mut source, |_, _| {}).samples;
    Ok((car, tr, v_ref, record))
}

fn bench_solve(
    run: &RecordArgs,
    model: &str,
    library: Option<&std::path::Path>,
    solver: &str,
    qp: &str,
) -> CmdResult {
    if model != "physics" && model != "ensemble" {
        return Err(format!("--model `{model}` (valid: physics, ensemble)"));
    }
    let spec = glassbox::mpc::SolverSpec::new(solver, qp);
    spec.validate().map_err(crate::simulate::strip)?;
    let car = CarParams::by_name(&run.car).map_err(|e| e.to_string())?;
    // the library is loaded (and checked) before the recording
    let set = if model == "ensemble" {
        let dir = library.map(|d| d.to_path_buf()).unwrap_or_else(|| {
            crate::simulate::default_library(&car.name, glassbox::specialist::tier::Tier::Hybrid)
        });
        Some(
            glassbox::specialist::tier::load_tier(&car, glassbox::specialist::tier::Tier::Hybrid, &dir)
                .map_err(|e| format!("--library: {e}"))?,
        )
    } else {
        None
    };
    let (car, tr, v_ref, record) = record(run)?;
    let physics = solve_stats(&car, &tr, v_ref, &record, &spec, None, "physics")?;
    let Some(set) = set else { return print_json(&physics) };
    let ensemble = solve_stats(&car, &tr, v_ref, &record, &spec, Some(&set), "ensemble")?;
    let slowdown = ensemble.solve_ms.median / physics.solve_ms.median;
    let mut out = serde_json::to_value(&ensemble).map_err(|e| e.to_string())?;
    out["slowdown"] = serde_json::json!(slowdown);
    out["library"] = serde_json::json!(set.library);
    out["weights"] = serde_json::json!("uniform (every specialist evaluated)");
    out["physics"] = serde_json::to_value(&physics).map_err(|e| e.to_string())?;
    // the ensemble's tapes at the first recorded state (the plan a rollout from it would give)
    let ocp = spec.ensemble_ocp(car.clone(), &set.refs()).map_err(|e| e.to_string())?;
    let full = Ocp::ensemble_with_hessian(car.clone(), &set.refs(), OcpSettings::default())
        .map_err(|e| e.to_string())?;
    let h = ocp.horizon();
    let x: Vec<f64> = (0..=h).flat_map(|k| record[k.min(record.len() - 1)].x).collect();
    let u: Vec<f64> = (0..h).flat_map(|k| record[k.min(record.len() - 1)].u).collect();
    let w = vec![1.0 / ocp.np as f64; ocp.np];
    let mut tapes = glassbox::bench::tape_timings(&ocp, &x, &u, &w, 300);
    if let Some(t) = glassbox::bench::tape_timings(&full, &x, &u, &w, 100).pop() {
        tapes.push(glassbox::bench::TapeTiming { name: "stage_hessian (full)".into(), ..t });
    }
    out["tapes"] = serde_json::to_value(&tapes).map_err(|e| e.to_string())?;
    out["full_hessian_build_ms"] = serde_json::json!(full.build_ms);
    print_json(&out)
}

/// Builds the OCP (physics, or the ensemble of `set` with uniform weights) and replays `record`.
fn solve_stats(
    car: &CarParams,
    tr: &Track,
    v_ref: f64,
    record: &[sim::Sample],
    spec: &glassbox::mpc::SolverSpec,
    set: Option<&glassbox::specialist::tier::SpecialistSet>,
    model: &str,
) -> Result<SolveBench, String> {
    let ocp = match set {
        Some(s) => spec.ensemble_ocp(car.clone(), &s.refs()),
        None => Ocp::physics(car.clone(), OcpSettings::default()),
    }
    .map_err(|e| e.to_string())?;
    let params = if set.is_some() { vec![1.0 / ocp.np as f64; ocp.np] } else { vec![1.0, 1.0, 1.0] };
    let build_ms = ocp.build_ms;
    let mut sqp = spec.build(&ocp).map_err(crate::simulate::strip)?;
    eprintln!("replaying {} states with {} ({model}) ...", record.len(), spec.solver);
    let infos = solve_bench(&ocp, &mut sqp, tr, record, v_ref, &params);
    let ms: Vec<f64> = infos.iter().map(|i| i.time.total_s * 1e3).collect();
    let breakdown = Breakdown::mean_ms(infos.iter());
    let mut status = std::collections::BTreeMap::new();
    for i in &infos {
        *status.entry(i.status.as_str().to_string()).or_insert(0) += 1;
    }
    Ok(SolveBench {
        car: car.name.clone(),
        model: model.into(),
        solver: spec.solver.clone(),
        qp: sqp.name(),
        track: tr.name().into(),
        build_ms,
        build: ocp.build,
        solves: infos.len(),
        solve_ms: Percentiles::of(&ms),
        solve_min_ms: ms.iter().copied().fold(f64::INFINITY, f64::min),
        iterations: Percentiles::of(&infos.iter().map(|i| i.iterations as f64).collect::<Vec<_>>()),
        qp_iterations: Percentiles::of(&infos.iter().map(|i| i.qp_iterations as f64).collect::<Vec<_>>()),
        breakdown,
        status,
    })
}

fn bench_qp(run: &RecordArgs, solver: &str, reps: usize) -> CmdResult {
    if reps == 0 {
        return Err("--reps must be at least 1".into());
    }
    // Gauss-Newton QPs: positive semidefinite, so that Clarabel can solve them too
    let settings = match solver {
        "rti" => SqpSettings { hessian: HessianKind::GaussNewton, ..SqpSettings::rti() },
        "sqp" => SqpSettings { hessian: HessianKind::GaussNewton, ..SqpSettings::default() },
        other => return Err(format!("--solver `{other}` (valid: rti, sqp)")),
    };
    let (car, tr, v_ref, record) = record(run)?;
    let ocp = Ocp::physics(car, OcpSettings::default()).map_err(|e| e.to_string())?;
    let rec = RecordingQp { inner: RiccatiQp::default(), qps: Vec::new() };
    let mut sqp = Sqp::new(&ocp, settings, rec).map_err(|e| e.to_string())?;
    eprintln!("recording the QPs of {} states ({solver}) ...", record.len());
    solve_bench(&ocp, &mut sqp, &tr, &record, v_ref, &[1.0, 1.0, 1.0]);
    let qps = std::mem::take(&mut sqp.qp_solver_mut().qps);
    if qps.is_empty() {
        return Err("no QPs were recorded".into());
    }
    eprintln!("timing {} QPs x {reps} ...", qps.len());
    let mut riccati = RiccatiQp::default();
    let mut clarabel = ClarabelQp::default();
    print_json(&qp_bench(&qps, &mut [&mut riccati, &mut clarabel], reps))
}

fn bench_parity(
    run: &RecordArgs,
    every: usize,
    names: [&str; 2],
    (qp, ipopt_tol): (&str, f64),
    per_state: bool,
) -> CmdResult {
    if every == 0 {
        return Err("--every must be at least 1".into());
    }
    let (car, tr, v_ref, record) = record(run)?;
    let record: Vec<_> = record.into_iter().step_by(every).collect();
    let ocp = Ocp::physics(car, OcpSettings::default()).map_err(|e| e.to_string())?;
    let mut a = crate::nmpc_solver_with(names[0], qp, Some(ipopt_tol), &ocp)?;
    let mut b = crate::nmpc_solver_with(names[1], qp, Some(ipopt_tol), &ocp)?;
    let bar = crate::progress::Bar::new(&format!("{} vs {}", names[0], names[1]), record.len());
    let mut out = glassbox::bench::parity(
        &ocp,
        [&mut a, &mut b],
        &tr,
        &record,
        v_ref,
        &[1.0, 1.0, 1.0],
        (1e-6, 1e-5, 1e-6),
        |i, _| bar.set(i),
    );
    bar.finish();
    if !per_state {
        out.per_state.clear();
    }
    print_json(&out)
}
