//! `glassbox bench ...`: benchmarks that print JSON.

use crate::{print_json, CmdResult};
use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::qp::clarabel::ClarabelQp;
use glassbox::control::qp::condensed::CondensedQp;
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::solver::NmpcSolver;
use glassbox::control::sqp::{HessianKind, Sqp, SqpSettings};
use glassbox::driver::Driver;
use glassbox::experiments::bench::{qp_bench, solve_bench, RecordingQp, SolveBench};
use glassbox::simulation::{self, Breakdown, Percentiles, SimConfig};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Regime};

/// The arguments of a benchmark on the ensemble OCP of a library's MLPs.
#[derive(clap::Args)]
pub struct EnsembleBenchArgs {
    /// Timed calls of each variant.
    #[arg(long, default_value_t = 2000)]
    runs: usize,
    /// Seed of the random states.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Specialist library (default: models/orca/hybrid).
    #[arg(long)]
    library: Option<std::path::PathBuf>,
    /// Print JSON (the only output format of benchmarks).
    #[arg(long)]
    json: bool,
}

impl EnsembleBenchArgs {
    /// The checked run count and the library's ensemble OCP (orca, default settings).
    fn ocp(&self) -> Result<(usize, Ocp), String> {
        if self.runs == 0 || self.runs > 10_000_000 {
            return Err(format!("--runs {} must be in 1..=10000000", self.runs));
        }
        let car = CarParams::orca();
        let set = hybrid_library(&car, self.library.as_deref())?;
        let ocp = Ocp::ensemble(car, &set.refs(), OcpSettings::default()).map_err(crate::args::user_error)?;
        Ok((self.runs, ocp))
    }
}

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
    /// The Governor's surprise check at the feedback (the blend's end point and residual) with
    /// 1, 2 and 3 specialists in the blend, against its preparation, on the hybrid library's
    /// ensemble OCP.
    Surprise(EnsembleBenchArgs),
    /// State estimators: one step of the EKF and of the joint state and weight filter on the
    /// hybrid library's ensemble OCP (8 MLP specialists), alternated.
    Estimator(EnsembleBenchArgs),
    /// QP backends on the NMPC's QPs recorded along a closed-loop run: riccati, condensed,
    /// active-set and clarabel (Gauss-Newton QPs, which all of them accept).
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
        /// physics, or ensemble (the hybrid library's specialists, uniform weights; the OCP with
        /// its full stage Hessian, IPOPT's exact one).
        #[arg(long, default_value = "physics")]
        model: String,
        /// Specialist library of `--model ensemble` (default: models/<car>/hybrid).
        #[arg(long)]
        library: Option<std::path::PathBuf>,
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
    /// Racing in closed loop: the solve times of the adaptive ensemble racer and of the physics
    /// racer (the oracle) on the same track and scenario, alternated in one process (RTI: the
    /// feedback, its preparation between samples beside it).
    Race {
        /// orca or f1tenth.
        #[arg(long, default_value = "orca")]
        car: String,
        /// Track (`builtin`, a folder or file); f1tenth scales it by 4.3.
        #[arg(long, default_value = "builtin")]
        track: String,
        /// Tier of the ensemble racer.
        #[arg(long, default_value = "3b")]
        tier: String,
        /// Scenario: wet, fleet, nominal or grip.
        #[arg(long, default_value = "wet")]
        scenario: String,
        /// rti or sqp.
        #[arg(long, default_value = "rti")]
        solver: String,
        /// Shooting stages (default: the racing horizon, 40).
        #[arg(long)]
        horizon: Option<usize>,
        /// Seconds per race.
        #[arg(long, default_value_t = 20.0)]
        duration: f64,
        /// Races per controller, alternated (the machine is shared: medians over all).
        #[arg(long, default_value_t = 2)]
        reps: usize,
        /// Specialist library of the ensemble racer (default: the tier's racing library where
        /// shipped, models/<car>/hybrid-race, else the tracking one).
        #[arg(long)]
        library: Option<std::path::PathBuf>,
        /// Print JSON (the only output format of benchmarks).
        #[arg(long)]
        json: bool,
    },
    /// Phase I: the paper's top table (build, solve time with CI, slowdown, Jacobian density,
    /// time split, adaptation latency) for each car, model and solver, in one process.
    Phase1(Phase1Args),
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
        /// QP backend of sqp/rti: riccati, condensed, active-set or clarabel.
        #[arg(long, default_value = "riccati")]
        qp: String,
        /// Replay the same states with this QP backend too, in the same process, in 3 alternating
        /// rounds, and report its times (the last round) as `baseline`, each round's ratio of the
        /// medians as `ratio_rounds` and their median as `ratio_to_baseline` (per model).
        #[arg(long)]
        baseline_qp: Option<String>,
        /// Write the replayed OCP instances (x0, u_prev, the reference, the model parameters) and
        /// each one's optimal objective as CSV, so that another stack can re-solve them.
        #[arg(long)]
        export_instances: Option<std::path::PathBuf>,
        /// With `--model ensemble`: replay the states of this recorded adaptive run (a `simulate`
        /// folder, its only run or `adaptive` of a demo folder) with its own blend weights, beside
        /// uniform weights (the worst case) and physics on the same states.
        #[arg(long)]
        weights_from: Option<std::path::PathBuf>,
        /// With `--solver rti`: the advanced step (each solve prepared on the predicted next
        /// state between samples; its time is not in the solve's), as `simulate --advanced-step`.
        #[arg(long)]
        advanced_step: bool,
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
            if runs == 0 || runs > 1_000_000 {
                return Err(format!("--runs {runs} must be in 1..=1000000"));
            }
            print_json(&glassbox::experiments::bench::sx_bench(runs, seed))
        }
        Command::Governor { runs, seed, json: _ } => {
            if runs == 0 || runs > 10_000_000 {
                return Err(format!("--runs {runs} must be in 1..=10000000"));
            }
            print_json(&glassbox::experiments::bench::governor_bench(runs, seed))
        }
        Command::Surprise(a) => {
            let (runs, ocp) = a.ocp()?;
            print_json(&glassbox::experiments::bench::surprise_bench(&ocp, runs, a.seed))
        }
        Command::Estimator(a) => {
            let (runs, ocp) = a.ocp()?;
            print_json(&glassbox::experiments::bench::estimator_bench(&ocp, runs, a.seed))
        }
        Command::Solve {
            run,
            model,
            library,
            solver,
            qp,
            baseline_qp,
            export_instances,
            weights_from,
            advanced_step,
            json: _,
        } => bench_solve(
            &run,
            &model,
            library.as_deref(),
            (&solver, advanced_step),
            (&qp, baseline_qp.as_deref()),
            export_instances.as_deref(),
            weights_from.as_deref(),
        ),
        Command::Parity { run, every, a, b, model, library, qp, ipopt_tol, per_state, json: _ } => {
            bench_parity(&run, every, [&a, &b], (&model, library.as_deref()), (&qp, ipopt_tol), per_state)
        }
        Command::Qp { run, solver, reps, json: _ } => bench_qp(&run, &solver, reps),
        Command::Race { car, track, tier, scenario, solver, horizon, duration, reps, library, json: _ } => {
            bench_race(&car, &track, (&tier, library), &scenario, &solver, horizon, duration, reps)
        }
        Command::Phase1(a) => phase1(a),
    }
}

/// `bench race`: both racers alternated `reps` times, every solve's wall time collected.
#[allow(clippy::too_many_arguments)]
fn bench_race(
    car: &str,
    track: &str,
    (tier, library): (&str, Option<std::path::PathBuf>),
    scenario: &str,
    solver: &str,
    horizon: Option<usize>,
    duration: f64,
    reps: usize,
) -> CmdResult {
    use glassbox::experiments::scenario::{ControllerKind, ExperimentSpec, Scenario};
    use glassbox::specialist::tier::{default_library_dir_for, Tier};
    if reps == 0 || reps > 100 {
        return Err(format!("--reps {reps} must be in 1..=100"));
    }
    let tier = Tier::parse(tier).map_err(|e| format!("--tier: {}", crate::args::user_error(e)))?;
    let spec = ExperimentSpec {
        car: car.into(),
        track: track.into(),
        tier,
        library: Some(library.unwrap_or_else(|| default_library_dir_for(car, tier, true))),
        scenario: Scenario::parse(scenario)
            .map_err(|e| format!("--scenario: {}", crate::args::user_error(e)))?,
        solver: glassbox::control::factory::SolverKind::parse(solver)
            .map_err(|e| format!("--solver: {}", crate::args::user_error(e)))?,
        horizon,
        duration: Some(duration),
        objective: glassbox::control::mpcc::Objective::Race,
        // the two racers solve the same OCP: the oracle keeps the ensemble's margin here
        race: Some(glassbox::control::mpcc::MpccSettings {
            shift_margin: 0.0,
            ..glassbox::control::mpcc::MpccSettings::for_car(
                &glassbox::vehicle::CarParams::by_name(car).map_err(crate::args::user_error)?,
            )
        }),
        ..Default::default()
    };
    let kinds = [ControllerKind::Oracle, ControllerKind::Adaptive];
    let p = crate::commands::simulate::prepare(&spec, &kinds)?;
    let w0 = p.experiment.nominal_weights(&p.settings, &p.track).map_err(crate::args::user_error)?;
    let mut times: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut qp_iterations: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut preparations: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut per_sample: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut summaries = Vec::new();
    for rep in 0..reps {
        for (i, kind) in kinds.iter().enumerate() {
            eprintln!("race {} of {reps}: {} ...", rep + 1, kind.name());
            let initial = kind.uses_ensemble().then_some(&w0[..]);
            let (run, _) = p
                .run(*kind, initial, |s| {
                    if s.sample.latency_ms.is_finite() {
                        times[i].push(s.sample.solve_ms);
                        qp_iterations[i].push(s.sample.qp_iterations as f64);
                        if s.sample.preparation_ms > 0.0 {
                            preparations[i].push(s.sample.preparation_ms);
                        }
                        per_sample[i].push(s.sample.solve_ms + s.sample.preparation_ms.max(0.0));
                    }
                })
                .map_err(crate::args::user_error)?;
            if rep == 0 {
                summaries.push(run.summary);
            }
        }
    }
    let stats = |v: &[f64]| {
        if v.is_empty() {
            return serde_json::json!({ "solves": 0 });
        }
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let q = |p: f64| glassbox::util::stats::quantile(&s, p);
        serde_json::json!({ "median": q(0.5), "p95": q(0.95), "p99": q(0.99), "min": s[0], "max": s[s.len() - 1], "solves": s.len() })
    };
    let race = |s: &simulation::Summary, qp_iterations: &[f64]| {
        serde_json::json!({
            "qp_iterations": simulation::Percentiles::of(qp_iterations),
            "lap_times_s": s.lap_times_s,
            "off_track_steps": s.off_track_steps,
            "verdict": s.verdict.as_str(),
            "active_specialists_mean": s.active_specialists_mean,
        })
    };
    let (ph, en) = (stats(&times[0]), stats(&times[1]));
    let ratio = en["median"].as_f64().unwrap_or(f64::NAN) / ph["median"].as_f64().unwrap_or(f64::NAN);
    print_json(&serde_json::json!({
        "bench": "race",
        "car": car,
        "track": p.track.name(),
        "tier": tier.name(),
        "library": spec.library,
        "scenario": scenario,
        "solver": solver,
        "horizon": p.experiment.physics.horizon(),
        "reps": reps,
        "physics_solve_ms": ph,
        "ensemble_solve_ms": en,
        "ratio_median": ratio,
        // RTI's preparation phase (between samples, not in the solve times): the solves that
        // came from one
        "physics_preparation_ms": stats(&preparations[0]),
        "ensemble_preparation_ms": stats(&preparations[1]),
        // what a sample costs in all: the feedback and the preparation it came from
        "physics_per_sample_ms": stats(&per_sample[0]),
        "ensemble_per_sample_ms": stats(&per_sample[1]),
        "physics": race(&summaries[0], &qp_iterations[0]),
        "ensemble": race(&summaries[1], &qp_iterations[1]),
    }))
}

/// A closed-loop run of the physics controller (RTI, Riccati QPs) at the nominal regime, for
/// replay: the car, track, reference speed and samples.
fn record(
    RecordArgs { car: car_name, track, duration }: &RecordArgs,
) -> Result<(CarParams, Track, f64, Vec<simulation::Sample>), String> {
    let duration = *duration;
    let car = CarParams::by_name(car_name).map_err(crate::args::user_error)?;
    if !(duration.is_finite() && duration > 0.0 && duration <= 600.0) {
        return Err(format!("--duration {duration} must be finite and in (0, 600] s"));
    }
    let scale = car.track_scale();
    let mut tr = Track::load(track).map_err(crate::args::user_error)?;
    if scale != 1.0 {
        tr = tr.scaled(scale);
    }
    let v_ref = 1.5 * scale;
    // record a closed-loop run with RTI
    let ocp = Ocp::physics(car.clone(), OcpSettings::default()).map_err(crate::args::user_error)?;
    let sqp = Sqp::new(&ocp, SqpSettings::rti(), RiccatiQp::default()).map_err(crate::args::user_error)?;
    let ctrl = Controller::new(ocp, sqp, MpcSettings { v_ref });
    // start at v_ref: a slow start's first samples are far outside the specialists' box
    let cfg = SimConfig::steady(car.clone(), Regime::NOMINAL, duration, v_ref);
    eprintln!("recording {duration} s of closed loop on {} ...", tr.name());
    let mut driver = Driver::physics(ctrl, Regime::NOMINAL);
    let record = simulation::run(&cfg, &tr, &mut driver, |_| {}).samples;
    Ok((car, tr, v_ref, record))
}

/// Alternating rounds of `bench solve --baseline-qp`.
const BASELINE_ROUNDS: usize = 3;

fn bench_solve(
    run: &RecordArgs,
    model: &str,
    library: Option<&std::path::Path>,
    (solver, advanced_step): (&str, bool),
    (qp, baseline_qp): (&str, Option<&str>),
    export: Option<&std::path::Path>,
    weights_from: Option<&std::path::Path>,
) -> CmdResult {
    if model != "physics" && model != "ensemble" {
        return Err(format!("--model `{model}` (valid: physics, ensemble)"));
    }
    // a recorded adaptive run: its states and its weights (read before any work)
    let recorded = match weights_from {
        None => None,
        Some(_) if model != "ensemble" => return Err("--weights-from needs --model ensemble".into()),
        Some(dir) => {
            use glassbox::experiments::scenario::RunManifest;
            let m = RunManifest::load(dir)
                .map_err(|e| format!("--weights-from: {}", crate::args::user_error(e)))?;
            let entry = match m.entry(None) {
                Ok(e) => e,
                Err(_) => m
                    .entry(Some("adaptive"))
                    .map_err(|e| format!("--weights-from: {}", crate::args::user_error(e)))?,
            };
            if entry.spec.car != run.car {
                return Err(format!(
                    "--weights-from: the run drove `{}`, not `{}` (--car)",
                    entry.spec.car, run.car
                ));
            }
            let (samples, weights) = glassbox::simulation::record::read_samples(&dir.join(&entry.samples))
                .map_err(|e| format!("--weights-from: {}", crate::args::user_error(e)))?;
            // the instances are the OCP's at its sample time, from consecutive recorded samples
            let ts = glassbox::control::ocp::OcpSettings::default().ts;
            let t: Vec<f64> = samples.iter().map(|s| s.t).collect();
            let what = dir.join(&entry.samples).display().to_string();
            if let Some(w) = glassbox::util::sampling::Spacing::of(&t)
                .and_then(|s| s.disagreement(&what, ts, "the benchmark's OCP"))
            {
                eprintln!("warning: --weights-from: {w}");
            }
            if weights.first().is_none_or(|w| w.is_empty()) {
                return Err(format!(
                    "--weights-from: run `{}` has no blend weights (a physics controller?)",
                    entry.name
                ));
            }
            Some((entry.spec.clone(), samples, weights))
        }
    };
    let spec = glassbox::control::factory::SolverSpec {
        advanced_step,
        ..glassbox::control::factory::SolverSpec::parse(solver, qp).map_err(crate::args::user_error)?
    };
    spec.validate().map_err(crate::args::user_error)?;
    let baseline = match baseline_qp {
        None => None,
        Some(name) => {
            if !spec.solver.native() {
                return Err(format!("--baseline-qp needs a native solver (sqp or rti), not `{solver}`"));
            }
            let qp = glassbox::control::factory::QpKind::parse(name)
                .map_err(|e| format!("--baseline-qp: {}", crate::args::user_error(e)))?;
            Some(glassbox::control::factory::SolverSpec { qp, ..spec.clone() })
        }
    };
    let car = CarParams::by_name(&run.car).map_err(crate::args::user_error)?;
    // the library is loaded (and checked) before the recording
    let set = if model == "ensemble" { Some(hybrid_library(&car, library)?) } else { None };
    if let Some(path) = export {
        crate::write_file(path, "").map_err(|e| format!("--export-instances: {e}"))?;
    }
    let (car, tr, v_ref, record) = match &recorded {
        None => record(run)?,
        Some((spec, samples, _)) => {
            let mut tr = Track::load(&spec.track)
                .map_err(|e| format!("--weights-from: {}", crate::args::user_error(e)))?;
            let scale = spec.track_scale.unwrap_or(car.track_scale());
            if scale != 1.0 {
                tr = tr.scaled(scale);
            }
            (car.clone(), tr, spec.v_ref.unwrap_or(1.0), samples.clone())
        }
    };
    let mut csv = String::new();
    let physics = solve_stats(&car, &tr, v_ref, &record, &spec, None, "physics", &mut csv)?;
    // the same states with the baseline backend, in alternating rounds (the machine's load
    // drifts between replays): the ratio is the median of the rounds' median ratios
    let with_baseline =
        |stats: &SolveBench, set: Option<&glassbox::specialist::tier::SpecialistSet>, what: &str| {
            let Some(b) = &baseline else { return Ok::<_, String>(None) };
            let mut ratios = Vec::with_capacity(BASELINE_ROUNDS);
            let mut base = solve_stats(&car, &tr, v_ref, &record, b, set, what, &mut String::new())?;
            ratios.push(stats.solve_ms.median / base.solve_ms.median);
            for _ in 1..BASELINE_ROUNDS {
                let again = solve_stats(&car, &tr, v_ref, &record, &spec, set, what, &mut String::new())?;
                base = solve_stats(&car, &tr, v_ref, &record, b, set, what, &mut String::new())?;
                ratios.push(again.solve_ms.median / base.solve_ms.median);
            }
            let ratio = Percentiles::of(&ratios).median;
            Ok(Some((base, ratio, ratios)))
        };
    let physics_baseline = with_baseline(&physics, None, "physics")?;
    let attach = |out: &mut serde_json::Value, b: Option<(SolveBench, f64, Vec<f64>)>| -> CmdResult {
        if let Some((base, ratio, rounds)) = b {
            out["baseline"] = serde_json::to_value(&base).map_err(|e| e.to_string())?;
            out["ratio_to_baseline"] = serde_json::json!(ratio);
            out["ratio_rounds"] = serde_json::json!(rounds);
        }
        Ok(())
    };
    let write_csv = |csv: &str| -> CmdResult {
        if let Some(path) = export {
            crate::write_file(path, &format!("{}{csv}", instances_header(spec.solver.name())))?;
            eprintln!("wrote the instances to {}", path.display());
        }
        Ok(())
    };
    let Some(set) = set else {
        write_csv(&csv)?;
        let mut out = serde_json::to_value(&physics).map_err(|e| e.to_string())?;
        attach(&mut out, physics_baseline)?;
        return print_json(&out);
    };
    let ensemble = solve_stats(&car, &tr, v_ref, &record, &spec, Some(&set), "ensemble", &mut csv)?;
    let ensemble_baseline = with_baseline(&ensemble, Some(&set), "ensemble")?;
    write_csv(&csv)?;
    let slowdown = ensemble.solve_ms.median / physics.solve_ms.median;
    let mut out = serde_json::to_value(&ensemble).map_err(|e| e.to_string())?;
    out["slowdown"] = serde_json::json!(slowdown);
    out["library"] = serde_json::json!(set.library);
    out["weights"] = serde_json::json!("uniform (every specialist evaluated)");
    attach(&mut out, ensemble_baseline)?;
    let mut physics_out = serde_json::to_value(&physics).map_err(|e| e.to_string())?;
    attach(&mut physics_out, physics_baseline)?;
    out["physics"] = physics_out;
    if let Some((_, _, weights)) = &recorded {
        let flat: Vec<f64> = weights.iter().flatten().copied().collect();
        let n = weights[0].len();
        let active = weights.iter().map(|w| w.iter().filter(|v| **v != 0.0).count() as f64).sum::<f64>()
            / weights.len() as f64;
        let ocp = ocp_of(&car, &spec, &set)?;
        let mut sqp = spec.build(&ocp).map_err(crate::args::user_error)?;
        eprintln!("replaying {} states with {} (ensemble, the run's weights) ...", record.len(), spec.solver);
        let infos = glassbox::experiments::bench::solve_bench_models(
            &ocp,
            &mut sqp,
            &tr,
            &record,
            v_ref,
            glassbox::simulation::replay::Models::PerSample { values: &flat, n },
            |_, _, _| {},
        );
        let ms: Vec<f64> = infos.iter().map(|i| i.time.total_s * 1e3).collect();
        let pct = Percentiles::of(&ms);
        let mut status = std::collections::BTreeMap::new();
        for i in &infos {
            *status.entry(i.status.as_str()).or_insert(0usize) += 1;
        }
        out["recorded_weights"] = serde_json::json!({
            "run": weights_from.map(|d| d.display().to_string()),
            "active_specialists_mean": active,
            "status": status,
            "iterations": Percentiles::of(&infos.iter().map(|i| i.iterations as f64).collect::<Vec<_>>()),
            "solve_ms": pct,
            "slowdown": pct.median / physics.solve_ms.median,
            "breakdown_ms": Breakdown::mean_ms(infos.iter()),
        });
    }
    // the ensemble's tapes at the first recorded state (the plan a rollout from it would give)
    let ocp = spec.ensemble_ocp(car.clone(), &set.refs()).map_err(crate::args::user_error)?;
    let full = Ocp::ensemble_with_hessian(car.clone(), &set.refs(), OcpSettings::default())
        .map_err(crate::args::user_error)?;
    let h = ocp.horizon();
    let x: Vec<f64> = (0..=h).flat_map(|k| record[k.min(record.len() - 1)].x).collect();
    let u: Vec<f64> = (0..h).flat_map(|k| record[k.min(record.len() - 1)].u).collect();
    let w = vec![1.0 / ocp.np as f64; ocp.np];
    let mut tapes = glassbox::experiments::bench::tape_timings(&ocp, &x, &u, &w, 300);
    if let Some(t) = glassbox::experiments::bench::tape_timings(&full, &x, &u, &w, 100).pop() {
        tapes.push(glassbox::experiments::bench::TapeTiming { name: "stage_hessian (full)".into(), ..t });
    }
    out["tapes"] = serde_json::to_value(&tapes).map_err(|e| e.to_string())?;
    out["full_hessian_build_ms"] = serde_json::json!(full.build_ms);
    print_json(&out)
}

/// The ensemble OCP of `set` as `spec` needs it.
fn ocp_of(
    car: &CarParams,
    spec: &glassbox::control::factory::SolverSpec,
    set: &glassbox::specialist::tier::SpecialistSet,
) -> Result<Ocp, String> {
    spec.ensemble_ocp(car.clone(), &set.refs()).map_err(crate::args::user_error)
}

/// The header of the instances CSV: model, index, x0 (6), u_prev (2), the reference (15 points),
/// up to 8 model parameters (physics: mu, mass, drag; ensemble: the weights), the objective.
fn instances_header(solver: &str) -> String {
    use std::fmt::Write;
    let mut h = String::from("model,index,x0_x,x0_y,x0_psi,x0_vx,x0_vy,x0_omega,u_prev_D,u_prev_delta");
    for k in 1..=15 {
        let _ = write!(h, ",ref{k}_x,ref{k}_y");
    }
    for i in 0..8 {
        let _ = write!(h, ",p{i}");
    }
    let _ = writeln!(h, ",objective_{solver},status_{solver}");
    h
}

/// Builds the OCP (physics, or the ensemble of `set` with uniform weights) and replays `record`;
/// appends every instance to `csv`.
#[allow(clippy::too_many_arguments)]
fn solve_stats(
    car: &CarParams,
    tr: &Track,
    v_ref: f64,
    record: &[simulation::Sample],
    spec: &glassbox::control::factory::SolverSpec,
    set: Option<&glassbox::specialist::tier::SpecialistSet>,
    model: &str,
    csv: &mut String,
) -> Result<SolveBench, String> {
    let ocp = match set {
        Some(s) => spec.ensemble_ocp(car.clone(), &s.refs()),
        None => Ocp::physics(car.clone(), OcpSettings::default()),
    }
    .map_err(crate::args::user_error)?;
    let params = if set.is_some() { vec![1.0 / ocp.np as f64; ocp.np] } else { vec![1.0, 1.0, 1.0] };
    let build_ms = ocp.build_ms;
    let mut sqp = spec.build(&ocp).map_err(crate::args::user_error)?;
    // RTI's quality: the converged optimum of every instance, by SQP replayed alongside
    let rti = spec.solver == glassbox::control::factory::SolverKind::Rti;
    let mut converged = if rti {
        let s = glassbox::control::factory::SolverSpec {
            solver: glassbox::control::factory::SolverKind::Sqp,
            advanced_step: false,
            ..spec.clone()
        };
        Some(s.build(&ocp).map_err(crate::args::user_error)?)
    } else {
        None
    };
    let (mut gaps, mut conv_iters) = (Vec::new(), Vec::new());
    eprintln!("replaying {} states with {} ({model}) ...", record.len(), spec.solver);
    let infos = glassbox::experiments::bench::solve_bench_models(
        &ocp,
        &mut sqp,
        tr,
        record,
        v_ref,
        glassbox::simulation::replay::Models::Fixed(&params),
        |k, p, info| {
            use std::fmt::Write;
            let _ = write!(csv, "{model},{k}");
            for v in p.x0.iter().chain(p.u_prev) {
                let _ = write!(csv, ",{v}");
            }
            for r in p.reference {
                let _ = write!(csv, ",{},{}", r[0], r[1]);
            }
            for i in 0..8 {
                match p.model.get(i) {
                    Some(v) => {
                        let _ = write!(csv, ",{v}");
                    }
                    None => csv.push(','),
                }
            }
            let _ = writeln!(csv, ",{},{}", info.objective, info.status.as_str());
            if let Some(c) = converged.as_mut() {
                let ci = c.solve(&ocp, p);
                c.shift(&ocp, p.model);
                if ci.status == glassbox::control::solver::SolveStatus::Solved && ci.objective.is_finite() {
                    gaps.push(((info.objective - ci.objective) / ci.objective.abs().max(1e-300)).abs());
                    conv_iters.push(ci.iterations as f64);
                }
            }
        },
    );
    let ms: Vec<f64> = infos.iter().map(|i| i.time.total_s * 1e3).collect();
    let breakdown = Breakdown::mean_ms(infos.iter());
    let mut status = std::collections::BTreeMap::new();
    for i in &infos {
        *status.entry(i.status.as_str().to_string()).or_insert(0) += 1;
    }
    Ok(SolveBench {
        car: car.name.clone(),
        model: model.into(),
        solver: spec.solver.name().into(),
        qp: sqp.name(),
        track: tr.name().into(),
        build_ms,
        build: ocp.build,
        solves: infos.len(),
        solve_ms: Percentiles::of(&ms),
        solve_min_ms: ms.iter().copied().fold(f64::INFINITY, f64::min),
        iterations: Percentiles::of(&infos.iter().map(|i| i.iterations as f64).collect::<Vec<_>>()),
        qp_iterations: Percentiles::of(&infos.iter().map(|i| i.qp_iterations as f64).collect::<Vec<_>>()),
        breakdown_ms: breakdown,
        status,
        objective_gap: rti.then(|| Percentiles::of(&gaps)),
        converged_iterations: rti.then(|| Percentiles::of(&conv_iters)),
    })
}

fn bench_qp(run: &RecordArgs, solver: &str, reps: usize) -> CmdResult {
    if reps == 0 || reps > 1000 {
        return Err(format!("--reps {reps} must be in 1..=1000"));
    }
    // Gauss-Newton QPs: positive semidefinite, so that Clarabel can solve them too
    let settings = match solver {
        "rti" => SqpSettings { hessian: HessianKind::GaussNewton, ..SqpSettings::rti() },
        "sqp" => SqpSettings { hessian: HessianKind::GaussNewton, ..SqpSettings::default() },
        other => return Err(format!("--solver `{other}` (valid: rti, sqp)")),
    };
    let (car, tr, v_ref, record) = record(run)?;
    let ocp = Ocp::physics(car, OcpSettings::default()).map_err(crate::args::user_error)?;
    let rec = RecordingQp { inner: RiccatiQp::default(), qps: Vec::new() };
    let mut sqp = Sqp::new(&ocp, settings, rec).map_err(crate::args::user_error)?;
    eprintln!("recording the QPs of {} states ({solver}) ...", record.len());
    solve_bench(&ocp, &mut sqp, &tr, &record, v_ref, &[1.0, 1.0, 1.0]);
    let qps = std::mem::take(&mut sqp.qp_solver_mut().qps);
    if qps.is_empty() {
        return Err("no QPs were recorded".into());
    }
    eprintln!("timing {} QPs x {reps} ...", qps.len());
    let mut riccati = RiccatiQp::default();
    let mut condensed = CondensedQp::default();
    let mut active_set = CondensedQp::active_set();
    let mut clarabel = ClarabelQp::default();
    print_json(&qp_bench(&qps, &mut [&mut riccati, &mut condensed, &mut active_set, &mut clarabel], reps))
}

fn bench_parity(
    run: &RecordArgs,
    every: usize,
    names: [&str; 2],
    (model, library): (&str, Option<&std::path::Path>),
    (qp, ipopt_tol): (&str, f64),
    per_state: bool,
) -> CmdResult {
    if every == 0 {
        return Err("--every must be at least 1".into());
    }
    if model != "physics" && model != "ensemble" {
        return Err(format!("--model `{model}` (valid: physics, ensemble)"));
    }
    if library.is_some() && model != "ensemble" {
        return Err("--library needs --model ensemble".into());
    }
    // the solvers and the library are checked before the recording
    for n in names {
        glassbox::control::factory::SolverSpec::parse(n, qp)
            .and_then(|s| s.validate())
            .map_err(crate::args::user_error)?;
    }
    let car = CarParams::by_name(&run.car).map_err(crate::args::user_error)?;
    let set = if model == "ensemble" { Some(hybrid_library(&car, library)?) } else { None };
    let (car, tr, v_ref, record) = record(run)?;
    let record: Vec<_> = record.into_iter().step_by(every).collect();
    let ocp = match &set {
        Some(s) => Ocp::ensemble_with_hessian(car, &s.refs(), OcpSettings::default()),
        None => Ocp::physics(car, OcpSettings::default()),
    }
    .map_err(crate::args::user_error)?;
    let params = if set.is_some() { vec![1.0 / ocp.np as f64; ocp.np] } else { vec![1.0, 1.0, 1.0] };
    let mut a = crate::nmpc_solver_with(names[0], qp, Some(ipopt_tol), &ocp)?;
    let mut b = crate::nmpc_solver_with(names[1], qp, Some(ipopt_tol), &ocp)?;
    let bar = crate::progress::Bar::new(&format!("{} vs {}", names[0], names[1]), record.len());
    let mut out = glassbox::experiments::bench::parity(
        &ocp,
        [&mut a, &mut b],
        &tr,
        &record,
        v_ref,
        &params,
        (1e-6, 1e-5, 1e-6),
        |i, _| bar.set(i),
    );
    bar.finish();
    if !per_state {
        out.per_state.clear();
    }
    print_json(&out)
}

/// The hybrid library of `car`: `library`, or the default one.
fn hybrid_library(
    car: &CarParams,
    library: Option<&std::path::Path>,
) -> Result<glassbox::specialist::tier::SpecialistSet, String> {
    use glassbox::specialist::tier::{load_tier, Tier};
    let dir = library
        .map(|d| d.to_path_buf())
        .unwrap_or_else(|| glassbox::specialist::tier::default_library_dir(&car.name, Tier::Hybrid));
    load_tier(car, Tier::Hybrid, &dir).map_err(|e| format!("--library: {e}"))
}

/// Arguments of `bench phase1`.
#[derive(clap::Args)]
pub struct Phase1Args {
    /// Cars, comma separated: orca, f1tenth.
    #[arg(long, default_value = "orca,f1tenth")]
    cars: String,
    /// Solvers, comma separated: ipopt (feature `ipopt`), sqp, rti (default: those built in).
    #[arg(long)]
    solvers: Option<String>,
    /// Hybrid library of orca (default: models/orca/hybrid).
    #[arg(long)]
    library_orca: Option<std::path::PathBuf>,
    /// Hybrid library of f1tenth (default: models/f1tenth/hybrid).
    #[arg(long)]
    library_f1tenth: Option<std::path::PathBuf>,
    /// Track of the recorded runs (`builtin`, or e.g. data/ethz); f1tenth scales it by 4.3.
    #[arg(long, default_value = "builtin")]
    track: String,
    /// Seconds of closed loop recorded per car (50 states a second; at least 500 states).
    #[arg(long, default_value_t = 13.0)]
    duration: f64,
    /// Also write the paper's top table, our numbers beside the paper's, as Markdown.
    #[arg(long)]
    markdown: Option<std::path::PathBuf>,
    /// Print JSON (the only output format of benchmarks).
    #[arg(long)]
    json: bool,
}

/// `glassbox bench phase1`: the paper's top table (DESIGN 2.8) in one process.
pub fn phase1(a: Phase1Args) -> CmdResult {
    use glassbox::experiments::phase1;
    use glassbox::specialist::tier::{load_tier, Tier};
    let cars: Vec<CarParams> =
        crate::args::parse_list(&a.cars, "--cars", |c| CarParams::by_name(c).map_err(|e| e.to_string()))?;
    if cars.iter().any(|c| c.name == "orca-dd") {
        return Err("--cars: orca-dd has no shipped library (valid: orca, f1tenth)".into());
    }
    let default_solvers = if cfg!(feature = "ipopt") { "ipopt,sqp,rti" } else { "sqp,rti" };
    let solvers: Vec<String> =
        crate::args::parse_list(a.solvers.as_deref().unwrap_or(default_solvers), "--solvers", |s| {
            Ok(s.to_string())
        })?;
    let settings = phase1::Phase1Settings { solvers, track: a.track.clone(), duration: a.duration };
    settings.validate().map_err(|e| match e {
        e @ glassbox::Error::UnknownName { .. } => format!("--solvers: {e}"),
        e => crate::args::user_error(e),
    })?;
    if let Some(m) = &a.markdown {
        crate::write_file(m, "").map_err(|e| format!("--markdown: {e}"))?;
    }
    // libraries first: a bad one fails before any work
    let mut sets = Vec::new();
    for car in &cars {
        let given = if car.name == "orca" { a.library_orca.clone() } else { a.library_f1tenth.clone() };
        let dir =
            given.unwrap_or_else(|| glassbox::specialist::tier::default_library_dir(&car.name, Tier::Hybrid));
        sets.push(load_tier(car, Tier::Hybrid, &dir).map_err(|e| format!("{} library: {e}", car.name))?);
    }
    let out =
        phase1::phase1(&settings, &cars.into_iter().zip(sets).collect::<Vec<_>>(), |m| eprintln!("{m}"))
            .map_err(crate::args::user_error)?;
    if let Some(m) = &a.markdown {
        crate::write_file(m, &phase1_markdown(&out))?;
        eprintln!("wrote {}", m.display());
    }
    print_json(&out)
}

fn phase1_markdown(out: &glassbox::experiments::phase1::Phase1) -> String {
    use glassbox::experiments::phase1::PAPER;
    use std::fmt::Write;
    let mut s = String::from("# Phase I: the cost of the white box\n\nOurs (this machine, one process) beside the paper's (CasADi SX + IPOPT). Solve time: median [95% bootstrap CI of the median]; slowdown: ensemble / physics, same solver and states; density: the NLP constraint Jacobian as IPOPT is given it (declared / structural).\n\n| car | model | solver | build ms | solve ms [95% CI] | slowdown | Jacobian density | eval / LA / other % | paper: build ms | paper: solve ms | paper: slowdown | paper: density |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in &out.rows {
        let p = PAPER.iter().find(|p| p.car == r.car && p.model == r.model);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.1} | {:.3} [{:.3}, {:.3}] | {:.2}x | {:.2}% / {:.2}% | {:.0} / {:.0} / {:.0} | {} | {} | {} | {} |",
            r.car,
            r.model,
            r.solver,
            r.build_ms,
            r.solve_ms.median,
            r.solve_ms.ci95[0],
            r.solve_ms.ci95[1],
            r.slowdown,
            100.0 * r.jacobian_density,
            100.0 * r.jacobian_density_structural,
            r.split.eval,
            r.split.linear_algebra,
            r.split.other,
            p.map_or("".into(), |p| format!("{:.0}", p.build_ms)),
            p.map_or("".into(), |p| format!("{} [{}, {}]", p.solve_ms, p.solve_ci95[0], p.solve_ci95[1])),
            p.map_or("".into(), |p| format!("{}x", p.slowdown)),
            p.map_or("".into(), |p| format!("{}%", p.density_pct)),
        );
    }
    let _ = writeln!(
        s,
        "\nAdaptation latency for mu 1.0 -> 1.25, ms (paper: ensemble 7.30, JIT ~752, parametric ~0.01):\n"
    );
    for (car, l) in &out.adaptation_latency_ms {
        let _ = writeln!(
            s,
            "* {car}: ensemble (Governor update + injection) {:.4}, JIT rebuild {:.3} ({:.0}x the ensemble's), parametric {:.6}",
            l.ensemble, l.jit, l.jit_over_ensemble, l.parametric
        );
    }
    s
}
