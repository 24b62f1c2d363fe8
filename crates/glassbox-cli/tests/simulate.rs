//! `glassbox simulate` end to end: the JSON a run reports, and bad input (a clear error naming the
//! thing, a non-zero exit, no panic).

use std::path::{Path, PathBuf};
use std::process::Command;

fn glassbox(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_glassbox")).args(args).output().expect("the CLI runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("glassbox_simulate_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn a_short_adaptive_run_reports_its_summary() {
    let out = tmp("run");
    let (ok, stdout, err) = glassbox(&[
        "simulate",
        "--tier",
        "1",
        "--scenario",
        "wet",
        "--duration",
        "3",
        "--shift-at",
        "1.5",
        "--solver",
        "rti",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("JSON on stdout");
    for key in ["pre_shift", "post_shift"] {
        for m in ["vx", "vy", "position"] {
            assert!(v[key]["rmse"][m].as_f64().is_some_and(f64::is_finite), "{key}.rmse.{m}: {}", v[key]);
        }
    }
    for key in ["off_track_steps", "max_abs_cross_track_m", "out_of_box_fraction", "failures", "fallbacks"] {
        assert!(v[key].is_number(), "{key}");
    }
    assert_eq!(v["weights_final"].as_array().map(Vec::len), Some(8));
    let w: f64 = v["weights_final"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).sum();
    assert!((w - 1.0).abs() < 1e-9, "weights sum to {w}");
    assert!(v["adaptation_time_s"].is_null() || v["adaptation_time_s"].is_number());
    for k in ["median", "p95", "max"] {
        assert!(v["solve_ms"][k].is_number());
    }
    let csv = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    assert_eq!(csv.lines().count(), 151, "header + 150 samples");
    assert!(csv.lines().next().unwrap().ends_with(",w7"));
    let svg = std::fs::read_to_string(out.join("report.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("X [m]") && svg.contains("regime shift"));
    let _ = std::fs::remove_dir_all(out);
}

/// Each bad input: non-zero exit, no panic, and the message names the offending thing.
#[test]
fn bad_input_is_refused_with_a_clear_error() {
    let one = tmp("one_specialist");
    std::fs::create_dir_all(&one).unwrap();
    let src = models().join("orca/hybrid");
    copy_dir(&src.join("specialist_0"), &one.join("specialist_0"));
    let mut lib: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("library.json")).unwrap()).unwrap();
    lib["specialists"].as_array_mut().unwrap().truncate(1);
    std::fs::write(one.join("library.json"), lib.to_string()).unwrap();
    let f1 = models().join("f1tenth/hybrid");
    let out = tmp("bad_out");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--library".into(), f1.display().to_string()], "trained for car `f1tenth`, not `orca`"),
        (vec!["--library".into(), one.display().to_string()], "at least 2"),
        (vec!["--library".into(), "/nonexistent/library".into()], "/nonexistent/library"),
        (vec!["--tier".into(), "4".into()], "unknown tier `4`"),
        (vec!["--scenario".into(), "snow".into()], "unknown scenario `snow`"),
        (vec!["--controller".into(), "magic".into()], "unknown controller `magic`"),
        (vec!["--duration".into(), "10".into(), "--shift-at".into(), "100".into()], "--shift-at = 100"),
        (vec!["--shift-at=-1".into()], "--shift-at = -1"),
        (vec!["--tier".into(), "3a".into(), "--library".into(), src.display().to_string()], "tier 3a"),
    ];
    for (extra, want) in cases {
        let mut args = vec!["simulate".to_string(), "--out".into(), out.display().to_string()];
        args.extend(extra.iter().cloned());
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, _, err) = glassbox(&a);
        assert!(!ok, "{extra:?} was accepted");
        assert!(!err.contains("panicked"), "{extra:?} panicked: {err}");
        assert!(err.contains(want), "{extra:?}: expected `{want}` in: {err}");
    }
    let _ = std::fs::remove_dir_all(one);
    let _ = std::fs::remove_dir_all(out);
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// `glassbox audit` on a library point and on a recorded run's sample, and its bad input.
#[test]
fn audit_a_point_and_a_run_and_refuse_bad_input() {
    let lib = models().join("orca/hybrid");
    let lib = lib.to_str().unwrap();
    let (ok, stdout, err) = glassbox(&["audit", "--library", lib, "--z", "1.2,0.05,1.5,0.3,0.1", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["contributions"].as_array().unwrap().len(), 8);
    assert_eq!(v["jacobian"].as_array().unwrap().len(), 3);
    assert_eq!(v["specialist_values"].as_array().unwrap().len(), 8);
    assert!(v["max_rel_sum_error"].as_f64().unwrap() <= 1e-12);
    // a run, then one of its samples
    let out = tmp("audit_run");
    let o = out.to_str().unwrap();
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--tier",
        "1",
        "--duration",
        "2",
        "--shift-at",
        "1.5",
        "--solver",
        "rti",
        "--out",
        o,
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let (ok, stdout, err) = glassbox(&["audit", "--run", o, "--step", "50", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["step"], 50);
    assert!(
        v["stage_jacobian"]["a"].as_array().unwrap().len() == 6
            && v["largest_contributions"].as_array().unwrap().len() == 10
    );
    let empty = tmp("audit_empty");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::copy(out.join("run.json"), empty.join("run.json")).unwrap();
    std::fs::write(empty.join("samples.csv"), "t,x\n").unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--library", lib, "--z", "1,2,3"], "3 values, expected 5"),
        (vec!["--library", lib, "--z", "1,2,x,4,5"], "entry 2 `x` is not a finite number"),
        (
            vec!["--library", lib, "--z", "1,0,0,0.2,0", "--weights", "0.5,0.5,0,0,0,0,0,0.5"],
            "expected weights on the simplex",
        ),
        (vec!["--library", lib, "--z", "1,0,0,0.2,0", "--weights", "1,1"], "--weights: 2 values, expected 8"),
        (
            vec!["--run", o, "--step", "100000"],
            "--step = 100000: expected a sample of the run: 0..=99 (100 samples)",
        ),
        (vec!["--run", empty.to_str().unwrap(), "--step", "0"], "holds no samples"),
        (vec!["--run", "/nonexistent/run", "--step", "0"], "/nonexistent/run"),
    ];
    for (args, want) in cases {
        let mut a = vec!["audit"];
        a.extend_from_slice(&args);
        let (ok, _, err) = glassbox(&a);
        assert!(
            !ok && !err.contains("panicked") && err.contains(want),
            "{args:?}: expected `{want}` in {err}"
        );
    }
    let (ok, _, err) = glassbox(&[
        "audit",
        "--library",
        lib,
        "--z",
        "1,0,0,0.2,0",
        "--weights",
        "1,1,1,1,1,1,1,1",
        "--normalize",
        "--json",
    ]);
    assert!(ok && err.contains("normalised"), "{err}");
    // huge weights whose sum overflows: normalised to 1/8 each, not to zeros
    let (ok, text, err) = glassbox(&[
        "audit",
        "--library",
        lib,
        "--z",
        "1,0,0,0.2,0",
        "--weights",
        "1e308,1e308,1e308,1e308,1e308,1e308,1e308,1e308",
        "--normalize",
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let w: Vec<f64> = v["weights"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert!(w.len() == 8 && w.iter().all(|x| *x == 0.125), "{w:?}");
    let _ = std::fs::remove_dir_all(out);
    let _ = std::fs::remove_dir_all(empty);
}

/// `--no-timings` leaves the wall-clock fields out: two runs are byte-identical.
#[test]
fn two_runs_without_timings_are_byte_identical() {
    let (a, b) = (tmp("nt_a"), tmp("nt_b"));
    for d in [&a, &b] {
        let (ok, _, err) = glassbox(&[
            "simulate",
            "--tier",
            "2",
            "--duration",
            "2",
            "--shift-at",
            "1.5",
            "--solver",
            "rti",
            "--seed",
            "7",
            "--no-timings",
            "--quiet",
            "--out",
            d.to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
    }
    for f in ["samples.csv", "summary.json"] {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(x == y, "{f} differs between two runs");
    }
    let s = std::fs::read_to_string(a.join("summary.json")).unwrap();
    assert!(!s.contains("solve_ms") && !s.contains("breakdown_ms"));
    assert!(!std::fs::read_to_string(a.join("samples.csv"))
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .contains("solve_ms"));
    let _ = std::fs::remove_dir_all(a);
    let _ = std::fs::remove_dir_all(b);
}

/// Numbers out of range are refused before any work, naming the option and the range.
#[test]
fn out_of_range_numbers_are_refused_before_any_work() {
    let out = tmp("ranges");
    let o = out.to_str().unwrap();
    for (args, want) in [
        (vec!["simulate", "--duration", "-1", "--out", o], "--duration = -1"),
        (vec!["simulate", "--duration", "1e12", "--out", o], "--duration = 1000000000000"),
        (vec!["simulate", "--duration", "inf", "--out", o], "in (0, 3600]"),
        // shorter than the start-up: named as the duration, with or without a shift
        (
            vec!["simulate", "--duration", "1", "--scenario", "nominal", "--out", o],
            "--duration = 1: expected at least 1.04 s",
        ),
        (
            vec!["simulate", "--integrator", "rk4:0", "--out", o],
            "--integrator = rk4:0: expected rk4:N with the sub-steps N an integer in 1..=1000",
        ),
        (vec!["simulate", "--integrator", "rk4:1000000000", "--out", o], "1..=1000"),
        (vec!["simulate", "--v-ref", "1000", "--out", o], "--v-ref = 1000"),
        (vec!["simulate", "--substeps", "0", "--out", o], "--substeps = 0: expected in 1..=16"),
        (vec!["simulate", "--advanced-step", "--solver", "sqp", "--out", o], "--advanced-step = true"),
        (vec!["study", "--substeps", "17", "--tiers", "1", "--seeds", "1", "--out", o], "--substeps = 17"),
        (vec!["simulate", "--v-ref", "100", "--out", o], "top speed"),
        (
            vec!["bench", "governor", "--runs", "18446744073709551615"],
            "--runs 18446744073709551615 must be in",
        ),
        (
            vec!["data", "generate", "--uniform", "1000000000000", "--out", "/tmp/x.csv"],
            "--uniform = 1000000000000",
        ),
        (vec!["data", "generate", "--regime", "mu=1,mu=2", "--out", "/tmp/x.csv"], "given twice"),
        (vec!["data", "generate", "--regime", "mu=100", "--out", "/tmp/x.csv"], "(0, 10]"),
    ] {
        let (ok, _, err) = glassbox(&args);
        assert!(
            !ok && !err.contains("panicked") && err.contains(want),
            "{args:?}: expected `{want}` in {err}"
        );
    }
    let _ = std::fs::remove_dir_all(out);
}

/// Faults in closed loop: the car keeps driving, every fault is counted, and a bad spec is refused.
#[test]
fn faults_are_survived_and_counted() {
    let out = tmp("faults");
    let (ok, stdout, err) = glassbox(&[
        "simulate",
        "--tier",
        "1",
        "--duration",
        "4",
        "--shift-at",
        "2",
        "--solver",
        "rti",
        "--quiet",
        "--json",
        "--faults",
        "nan=3@1.0,drop=0.1,fail=0.05,spike=0.05:0.02,delay,seed=3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let f = &v["faults"];
    for k in [
        "nan_measurements",
        "dropped_measurements",
        "injected_solver_failures",
        "noise_spikes",
        "delayed_inputs",
    ] {
        assert!(f[k].as_u64().unwrap() > 0, "{k}: {f}");
    }
    assert_eq!(v["verdict"], "completed", "{v}");
    assert!(v["fallbacks"].as_u64().unwrap() >= f["nan_measurements"].as_u64().unwrap());
    for (spec, want) in [
        ("drop=2", "--faults = drop=2: expected a rate in [0, 1]"),
        ("boom=1", "unknown fault `boom`"),
        ("nan=x", "N@PERIOD_S"),
    ] {
        let (ok, _, err) = glassbox(&["simulate", "--faults", spec, "--out", out.to_str().unwrap()]);
        assert!(!ok && err.contains(want) && !err.contains("panicked"), "{spec}: {err}");
    }
    let _ = std::fs::remove_dir_all(out);
}

/// A run killed midway leaves a valid, truncated `samples.csv`: the header and whole lines.
#[test]
fn an_interrupted_run_leaves_a_valid_truncated_record() {
    let out = tmp("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_glassbox"))
        .args([
            "simulate",
            "--tier",
            "1",
            "--duration",
            "600",
            "--shift-at",
            "300",
            "--solver",
            "rti",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let csv = out.join("samples.csv");
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&csv).map_or(0, |s| s.lines().count()) < 50 && t0.elapsed().as_secs() < 120
    {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    let _ = child.wait();
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let fields = lines.next().unwrap().split(',').count();
    let rows: Vec<&str> = lines.collect();
    assert!(rows.len() >= 49, "{} rows", rows.len());
    assert!(text.ends_with('\n'), "the last line is whole");
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.split(',').count(), fields, "row {i}: {r}");
    }
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn bench_estimator_reports_the_ekf_and_the_joint_filters_preparation_and_feedback() {
    let (ok, stdout, err) = glassbox(&["bench", "estimator", "--runs", "20", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("JSON");
    let med = |k: &str| v[k]["median_us"].as_f64().unwrap();
    for k in ["ekf_us", "joint_us", "joint_preparation_us", "joint_feedback_us"] {
        assert_eq!(v[k]["runs"].as_u64(), Some(20), "{k}: {v}");
        assert!(med(k) > 0.0, "{k}: {v}");
    }
    assert_eq!(v["specialists"].as_u64(), Some(8));
    assert!((v["ratio"].as_f64().unwrap() - med("joint_us") / med("ekf_us")).abs() < 1e-9, "{v}");
    // the feedback is the update alone: far below the preparation's model evaluations
    assert!(med("joint_feedback_us") < med("joint_preparation_us"), "{v}");
    let (ok, _, err) = glassbox(&["bench", "estimator", "--runs", "0"]);
    assert!(!ok && err.contains("--runs"), "{err}");
}

#[test]
fn bench_surprise_reports_the_check_per_blend_size_against_the_preparation() {
    let (ok, stdout, err) = glassbox(&["bench", "surprise", "--runs", "20", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("JSON");
    assert_eq!(v["specialists"].as_u64(), Some(8));
    assert_eq!(v["active"], serde_json::json!([1, 2, 3]));
    let prep = v["preparation_us"]["median_us"].as_f64().unwrap();
    for k in 0..3 {
        let c = &v["check_us"][k];
        assert_eq!(c["runs"].as_u64(), Some(20), "{v}");
        let med = c["median_us"].as_f64().unwrap();
        assert!(med > 0.0 && (v["ratio"][k].as_f64().unwrap() - med / prep).abs() < 1e-9, "{v}");
    }
    // one to three gated specialists against all eight in the preparation
    assert!(v["check_us"][2]["median_us"].as_f64().unwrap() < prep, "{v}");
    let (ok, _, err) = glassbox(&["bench", "surprise", "--runs", "0"]);
    assert!(!ok && err.contains("--runs"), "{err}");
}

#[test]
fn bench_race_reports_the_feedback_and_its_preparation() {
    // tier 1 (no MLPs: quick in a debug build), one race of 2 s per racer
    let args = ["bench", "race", "--tier", "1", "--duration", "2", "--reps", "1", "--json", "--quiet"];
    let (ok, stdout, err) = glassbox(&args);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("JSON");
    for racer in ["physics", "ensemble"] {
        let (solve, prep) = (&v[format!("{racer}_solve_ms")], &v[format!("{racer}_preparation_ms")]);
        let n = solve["solves"].as_u64().unwrap();
        // every solve but the cold start's came from a preparation made between samples
        assert_eq!(n, 100, "{v}");
        assert_eq!(prep["solves"].as_u64().unwrap(), n - 1, "{v}");
        assert!(solve["median"].as_f64().unwrap() > 0.0 && prep["median"].as_f64().unwrap() > 0.0, "{v}");
        // a sample costs its feedback and its preparation
        let all = &v[format!("{racer}_per_sample_ms")];
        assert_eq!(all["solves"].as_u64().unwrap(), n, "{v}");
        assert!(all["max"].as_f64().unwrap() >= solve["max"].as_f64().unwrap(), "{v}");
    }
    assert!(v["ratio_median"].as_f64().unwrap().is_finite(), "{v}");
    assert!(v["library"].as_str().is_some_and(|l| l.contains("hybrid")), "the library it raced with: {v}");
    // a library that is not there is named
    let (ok, _, err) = glassbox(&[&args[..], &["--library", "/nonexistent/lib"]].concat());
    assert!(!ok && err.contains("/nonexistent/lib"), "{err}");
    // the converged racer iterates: more QP iterations per solve than RTI's one QP
    let (ok, stdout, err) = glassbox(&[&args[..], &["--solver", "sqp"]].concat());
    assert!(ok, "{err}");
    let s: serde_json::Value = serde_json::from_str(&stdout).expect("JSON");
    let its = |j: &serde_json::Value| j["ensemble"]["qp_iterations"]["median"].as_f64().unwrap();
    assert!(its(&s) > its(&v), "sqp {} against rti {}", its(&s), its(&v));
    // IPOPT solves the tracking OCP only (or is not built in)
    let (ok, _, err) = glassbox(&["bench", "race", "--solver", "ipopt", "--duration", "2", "--json"]);
    assert!(!ok && (err.contains("rti or sqp") || err.contains("feature `ipopt`")), "{err}");
}

/// Two QP backends on the same states in one process: the same solves (every one solved, the
/// same median SQP iterations: both solve each QP to its optimum), times in one JSON with their
/// ratio per round; a backend that does not exist, or a baseline for IPOPT, is refused.
#[test]
fn bench_solve_replays_a_baseline_qp_beside_the_chosen_one() {
    let args = ["bench", "solve", "--duration", "2", "--solver", "sqp", "--json", "--quiet"];
    let (ok, stdout, err) =
        glassbox(&[&args[..], &["--qp", "active-set", "--baseline-qp", "riccati"]].concat());
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("JSON");
    let (a, b) = (&v, &v["baseline"]);
    assert_eq!(a["qp"], "sqp/active-set", "{v}");
    assert_eq!(b["qp"], "sqp/riccati", "{v}");
    assert_eq!(a["solves"], b["solves"], "{v}");
    assert_eq!(a["status"], b["status"], "{v}");
    assert_eq!(a["iterations"]["median"], b["iterations"]["median"], "{v}");
    let rounds = v["ratio_rounds"].as_array().expect("rounds");
    assert_eq!(rounds.len(), 3, "{v}");
    assert!(rounds.iter().all(|r| r.as_f64().is_some_and(|r| r > 0.0)), "{v}");
    assert!(v["ratio_to_baseline"].as_f64().is_some_and(|r| r > 0.0), "{v}");
    let (ok, _, err) = glassbox(&[&args[..], &["--baseline-qp", "dense"]].concat());
    assert!(!ok && err.contains("--baseline-qp") && err.contains("active-set"), "{err}");
    let (ok, _, err) = glassbox(&["bench", "solve", "--solver", "ipopt", "--baseline-qp", "riccati"]);
    assert!(!ok && (err.contains("native solver") || err.contains("feature `ipopt`")), "{err}");
}

#[test]
fn a_recorded_run_is_redone_as_it_was_by_config() {
    let first = tmp("config_first");
    let lib = models().join("orca/hybrid");
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--tier",
        "2",
        "--scenario",
        "wet",
        "--duration",
        "3",
        "--shift-at",
        "1.5",
        "--solver",
        "rti",
        "--library",
        lib.to_str().unwrap(),
        "--no-timings",
        "--quiet",
        "--out",
        first.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    // the run folder (its run.json: spec and initial weights) gives the same samples, byte for byte
    let again = tmp("config_again");
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--config",
        first.to_str().unwrap(),
        "--no-timings",
        "--quiet",
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    for f in ["samples.csv", "summary.json"] {
        let (a, b) = (std::fs::read(first.join(f)).unwrap(), std::fs::read(again.join(f)).unwrap());
        assert!(a == b, "{f} differs between the run and its --config redo");
    }
    // an experiment option beside it is refused by name, nothing written
    let refused = tmp("config_refused");
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--config",
        first.to_str().unwrap(),
        "--tier",
        "1",
        "--out",
        refused.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("--tier") && err.contains("given beside it"), "{err}");
    assert!(!refused.join("samples.csv").exists());
    // a file that is not there, and a run name the run.json lacks
    let (ok, _, err) =
        glassbox(&["simulate", "--config", "/nonexistent/run", "--out", refused.to_str().unwrap()]);
    assert!(!ok && err.contains("--config /nonexistent/run"), "{err}");
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--config",
        first.to_str().unwrap(),
        "--run",
        "oracle",
        "--out",
        refused.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("oracle"), "{err}");
    for d in [first, again, refused] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn the_console_prints_the_summarys_adaptation_times_under_its_names() {
    let out = tmp("console_names");
    let (ok, stdout, err) = glassbox(&[
        "simulate",
        "--tier",
        "1",
        "--scenario",
        "wet",
        "--solver",
        "rti",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let shown = |key: &str| match summary[key].as_f64() {
        Some(t) => format!("{key} {t:.2} s"),
        None => format!("{key} never"),
    };
    // the wet shift's implied friction settles (the number the console must not hide)
    assert!(summary["mu_adaptation_time_s"].is_number(), "{summary}");
    for key in ["mu_adaptation_time_s", "adaptation_time_s"] {
        assert!(stdout.contains(&shown(key)), "the console lacks `{}`:\n{stdout}", shown(key));
    }
    assert!(!stdout.contains("adaptation time "), "the old unnamed line:\n{stdout}");
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn degenerate_options_are_refused_by_their_own_flag() {
    let out = tmp("degenerate");
    let o = out.to_str().unwrap();
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("race.json"), r#"{"q_contour": 1e308}"#).unwrap();
    let cases: &[(&[&str], &str)] = &[
        // a scale that shrinks the track to nothing: named as the scale, not as the duration
        (&["simulate", "--track-scale", "1e-9", "--out", o], "--track-scale"),
        // an empty track name
        (&["simulate", "--track", "", "--out", o], "--track = \"\""),
        // a racing setting on the tracking objective names itself
        (&["simulate", "--race-margin", "0.04", "--out", o], "--race-margin"),
        // a figure written under another format's name
        (&["track", "plot", "--out", &format!("{o}/x.png")], "*.svg"),
        // key=value lists: an empty entry, a key given twice (the last would win silently)
        (&["simulate", "--faults", "drop=0.1,,fail=0.1", "--out", o], "entry 2 is empty"),
        (&["simulate", "--faults", "drop=0.1,drop=0.2", "--out", o], "`drop` is given twice"),
        // options that would do nothing in the combination given
        (&["audit", "--library", "../../models/orca/hybrid", "--export", &format!("{o}/g.json")], "--export"),
        (&["audit", "--library", "../../models/orca/hybrid", "--graph", "--z", "1,0,0,0.3,0"], "--z"),
        (
            &["audit", "--library", "../../models/orca/hybrid", "--tier", "2", "--z", "1,0,0,0.3,0"],
            "--tier `2`",
        ),
        (&["simulate", "--controller", "physics", "--rho", "0.1", "--out", o], "--rho"),
        (&["simulate", "--controller", "oracle", "--governor", "paper", "--out", o], "--governor"),
        (
            &["simulate", "--controller", "physics", "--library", "../../models/orca/hybrid", "--out", o],
            "--library",
        ),
        (&["simulate", "--noise-target", "governor", "--out", o], "--noise-target"),
        (&["simulate", "--objective", "race", "--shift-at", "5", "--out", o], "--shift-at"),
        (&["study", "--objective", "race", "--shift-at", "5", "--out", o], "--shift-at"),
        // a racing weight that would make every solve non-finite, shown short and by its name
        (
            &["simulate", "--objective", "race", "--race-config", &format!("{o}/race.json"), "--out", o],
            "race.q_contour = 1e308",
        ),
        // library sizes that simulate would refuse, or that the grid cannot give
        (&["library", "build", "--size", "1", "--out", &format!("{o}/lib")], "--size 1 must be in 2..=36"),
        (&["library", "build", "--size", "37", "--out", &format!("{o}/lib")], "--size 37 must be in 2..=36"),
        // sizes that leave the validation set empty
        (
            &["data", "generate", "--uniform", "2", "--chirps", "0", "--out", &format!("{o}/d.csv")],
            "--uniform, --chirps = 2, 0: expected sizes that leave both sets non-empty",
        ),
    ];
    for (args, want) in cases {
        let (ok, _, err) = glassbox(args);
        assert!(!ok && err.contains(want), "{args:?}: {err}");
    }
    // a --from-library with fewer specialists than the library to build: refused before training
    let small = out.join("small");
    std::fs::create_dir_all(&small).unwrap();
    std::fs::write(small.join("library.json"), r#"{"specialists": [{}, {}]}"#).unwrap();
    let lib = format!("{o}/lib");
    let (ok, _, err) =
        glassbox(&["library", "build", "--from-library", small.to_str().unwrap(), "--out", &lib, "--quick"]);
    assert!(!ok && err.contains("2 specialists, this library needs 8"), "{err}");
    assert!(!out.join("samples.csv").exists() && !out.join("x.png").exists(), "nothing written");
    assert!(!out.join("lib").exists(), "no library written");
    assert!(!out.join("d.csv").exists() && !out.join("d.validation.csv").exists(), "no data set written");
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn an_interrupted_run_leaves_no_record_of_the_earlier_one_beside_its_samples() {
    let out = tmp("interrupted");
    let o = out.to_str().unwrap();
    let short =
        ["simulate", "--tier", "1", "--solver", "rti", "--duration", "3", "--shift-at", "1.5", "--quiet"];
    let (ok, _, err) = glassbox(&[&short[..], &["--out", o]].concat());
    assert!(ok && out.join("run.json").exists(), "{err}");
    // a long run into the same folder, killed once it is streaming its samples
    let mut child = Command::new(env!("CARGO_BIN_EXE_glassbox"))
        .args(["simulate", "--tier", "1", "--solver", "sqp", "--duration", "600", "--quiet", "--out", o])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let samples = out.join("samples.csv");
    let old = std::fs::read(&samples).unwrap();
    let started = std::time::Instant::now();
    // streaming: the file is the new run's (not the earlier one's) and holds some rows
    while std::fs::read(&samples).map_or(true, |now| now == old || now.len() < 10_000) {
        assert!(started.elapsed().as_secs() < 120, "the long run never streamed its samples");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    for f in ["run.json", "summary.json", "report.svg"] {
        assert!(!out.join(f).exists(), "{f} of the earlier run is left beside the interrupted one's samples");
    }
    // the truncated record is whole lines, and audit refuses a folder that describes no run
    let text = std::fs::read_to_string(&samples).unwrap();
    assert!(text.ends_with('\n') && text.lines().count() > 2);
    let (ok, _, err) = glassbox(&["audit", "--run", o, "--step", "1"]);
    assert!(!ok && err.contains("run.json"), "{err}");
    let _ = std::fs::remove_dir_all(out);
}

/// A condition beyond the named scenarios runs and is recorded by name in run.json; a degenerate
/// one is refused before anything is written, naming the value.
#[test]
fn conditions_run_and_degenerate_ones_are_refused() {
    let out = tmp("condition");
    let o = out.to_str().unwrap();
    let base = [
        "simulate",
        "--tier",
        "1",
        "--duration",
        "3",
        "--shift-at",
        "1.5",
        "--solver",
        "rti",
        "--no-timings",
    ];
    let (ok, stdout, err) = glassbox(&[&base[..], &["--scenario", "ramp:mu=1->0.4:1", "--out", o]].concat());
    assert!(ok, "{stdout}\n{err}");
    let manifest = std::fs::read_to_string(out.join("run.json")).unwrap();
    assert!(manifest.contains(r#""scenario": "ramp:mu=1->0.4:1""#), "{manifest}");
    let header = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    assert!(header.lines().next().unwrap().contains(",novelty,novelty_hull,unexplained,"));
    for (bad, names) in [
        ("ramp:mu=1->0.4:0", "(0, 3600]"),
        ("patch:mu=0.5:s=6..6", "positive length"),
        ("patch:mu=0.5:s=6..500", "track's length"),
        ("mu=0", "mu in (0"),
        ("mu=0.5,mu=0.4", "given twice"),
        ("rain", "a condition"),
    ] {
        let dir = tmp("condition_bad");
        let (ok, _, err) =
            glassbox(&[&base[..], &["--scenario", bad, "--out", dir.to_str().unwrap()]].concat());
        assert!(!ok, "{bad} was accepted");
        assert!(err.contains(names), "{bad}: {err}");
        assert!(!dir.exists(), "{bad}: wrote {}", dir.display());
    }
    let (ok, _, err) = glassbox(&[&base[..], &["--speed", "fast", "--out", o]].concat());
    assert!(!ok && err.contains("--speed") && err.contains("auto, fixed, grip"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

/// A `library.json` edited to name another car, or another regime for a specialist, than the
/// specialists' own manifests: refused by every command that loads it, naming both.
#[test]
fn an_edited_library_manifest_is_refused_naming_both_sides() {
    let root = tmp("edited_library");
    let lib = root.join("lib");
    let src = models().join("orca/hybrid");
    std::fs::create_dir_all(&lib).unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        if e.path().is_dir() {
            copy_dir(&e.path(), &lib.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), lib.join(e.file_name())).unwrap();
        }
    }
    let original = std::fs::read_to_string(lib.join("library.json")).unwrap();
    let l = lib.to_str().unwrap();
    let (ok, _, err) = glassbox(&["library", "info", "--library", l]);
    assert!(ok, "the copy loads: {err}");
    let edits = [
        (original.replacen("\"car\": \"orca\"", "\"car\": \"f1tenth\"", 1), "made for the `orca` car"),
        (original.replacen("\"mu\": 1.0", "\"mu\": 0.9", 1), "regime mu=0.9,mass=1,drag=1 in library.json"),
    ];
    for (text, want) in edits {
        assert_ne!(text, original);
        std::fs::write(lib.join("library.json"), text).unwrap();
        for args in [
            vec!["library", "info", "--library", l],
            vec!["audit", "--library", l, "--z", "1,0,0,0.2,0"],
            vec!["simulate", "--library", l, "--duration", "2", "--out", root.join("run").to_str().unwrap()],
        ] {
            let (ok, _, err) = glassbox(&args);
            assert!(!ok && err.contains(want), "{args:?}: expected `{want}` in {err}");
        }
    }
    let _ = std::fs::remove_dir_all(root);
}
