//! A/B of an SQP setting on the states `glassbox bench solve` replays: a 13 s closed-loop
//! recording of the physics RTI controller at 1.5 m/s, every state solved by the 8-specialist
//! ensemble SQP (uniform weights) with setting A and with setting B, alternately in one process,
//! each solver warm started from its own previous solve. On a noisy machine the ratio of the two
//! is what carries over, not the times. Prints JSON.
//!
//!     cargo run --release -p glassbox --example sqp_ab [-- builtin|data/ethz]
//!
//! A and B differ in `SqpSettings::reuse_trial` (edit `settings` below to compare another).

use glassbox::control::solver::SolveInfo;
use glassbox::prelude::*;
use glassbox::simulation::replay;

fn settings(b: bool) -> SqpSettings {
    SqpSettings { reuse_trial: b, ..SqpSettings::default() }
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i]
}

fn main() -> glassbox::Result<()> {
    let track_name = std::env::args().nth(1).unwrap_or_else(|| "builtin".into());
    let car = CarParams::orca();
    let track = Track::load(&track_name)?;
    let v_ref = 1.5;
    // the recording: the physics controller with RTI at the nominal regime, started at v_ref
    let physics = Ocp::physics(car.clone(), OcpSettings::default())?;
    let rti = Sqp::new(&physics, SqpSettings::rti(), RiccatiQp::default())?;
    let cfg = SimConfig::steady(car.clone(), Regime::NOMINAL, 13.0, v_ref);
    let mut driver = Driver::physics(Controller::new(physics, rti, MpcSettings { v_ref }), Regime::NOMINAL);
    let record = run(&cfg, &track, &mut driver, |_| {}).samples;
    let library = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid");
    let set = load_tier(&car, Tier::Hybrid, &library)?;
    let ocp = SolverSpec::parse("sqp", "riccati")?.ensemble_ocp(car.clone(), &set.refs())?;
    let w = vec![1.0 / ocp.np as f64; ocp.np];
    let mut a = Sqp::new(&ocp, settings(false), RiccatiQp::default())?;
    let mut b = Sqp::new(&ocp, settings(true), RiccatiQp::default())?;
    let (mut ia, mut ib): (Vec<SolveInfo>, Vec<SolveInfo>) = (Vec::new(), Vec::new());
    let shape = (v_ref, ocp.settings.ts, ocp.horizon());
    replay::replay(&track, &record, shape, &w, |k, p| {
        // alternate which goes first, so that neither always finds the caches warm
        let order: [&mut dyn FnMut(); 2] = [
            &mut || {
                ia.push(a.solve(&ocp, p));
                a.shift(&ocp, p.model);
            },
            &mut || {
                ib.push(b.solve(&ocp, p));
                b.shift(&ocp, p.model);
            },
        ];
        let [fa, fb] = order;
        if k % 2 == 0 {
            fa();
            fb();
        } else {
            fb();
            fa();
        }
    });
    let summary = |infos: &[SolveInfo]| {
        let mut ms: Vec<f64> = infos.iter().map(|i| i.time.total_s * 1e3).collect();
        let mut it: Vec<f64> = infos.iter().map(|i| i.iterations as f64).collect();
        let solved = infos.iter().filter(|i| i.status == SolveStatus::Solved).count();
        // the slowest 5%: their iterations and full stage-Hessian evaluations
        let mut by_time: Vec<&SolveInfo> = infos.iter().collect();
        by_time.sort_by(|x, y| y.time.total_s.total_cmp(&x.time.total_s));
        let tail = &by_time[..infos.len().div_ceil(20)];
        let mean = |f: &dyn Fn(&SolveInfo) -> f64| tail.iter().map(|i| f(i)).sum::<f64>() / tail.len() as f64;
        serde_json::json!({
            "median_ms": percentile(&mut ms, 0.5),
            "p95_ms": percentile(&mut ms, 0.95),
            "max_ms": percentile(&mut ms, 1.0),
            "iterations_median": percentile(&mut it, 0.5),
            "iterations_p95": percentile(&mut it, 0.95),
            "solved": solved,
            "slowest_5pct": {
                "iterations": mean(&|i| i.iterations as f64),
                "full_hessian_iterations": mean(&|i| i.full_hessian_iterations as f64),
                "eval_ms": mean(&|i| i.time.eval_s * 1e3),
                "qp_ms": mean(&|i| i.time.qp_s * 1e3),
                "qp_iterations": mean(&|i| i.qp_iterations as f64),
                "merit_evaluations": mean(&|i| i.merit_evaluations as f64),
                "second_order_corrections": mean(&|i| i.second_order_corrections as f64),
            },
            "solves": infos.len(),
        })
    };
    let objective_gap = ia
        .iter()
        .zip(&ib)
        .map(|(x, y)| (x.objective - y.objective).abs() / x.objective.abs().max(1e-6))
        .fold(0.0f64, f64::max);
    let (sa, sb) = (summary(&ia), summary(&ib));
    let ratio = |key: &str| sb[key].as_f64().unwrap_or(f64::NAN) / sa[key].as_f64().unwrap_or(f64::NAN);
    let out = serde_json::json!({
        "track": track.name(),
        "a": sa,
        "b": sb,
        "median_ratio_b_over_a": ratio("median_ms"),
        "p95_ratio_b_over_a": ratio("p95_ms"),
        "max_relative_objective_gap": objective_gap,
    });
    println!("{}", serde_json::to_string_pretty(&out).expect("json"));
    Ok(())
}
