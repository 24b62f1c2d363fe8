//! A C program that includes the generated header drives the controller against the plant through
//! the C interface (tests/drive.c, built here with the system's `cc` against this crate's static
//! library), and its trajectory is `glassbox simulate`'s, to the bit: Tier 1 wet, Tier 2 wet with
//! the default estimator (the joint filter), and a fixed latency with delay compensation. The same
//! program's `--bad-input` mode checks the boundary's refusals.

use glassbox::experiments::scenario::controller_config;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The C program, compiled once per test process.
fn program() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
            // target/<profile>/deps/c_program-*: the static library cargo built for this test is
            // beside it (`cargo build` would copy it one folder up)
            let exe = std::env::current_exe().unwrap();
            let lib = exe.parent().unwrap().join("libglassbox_c.a");
            assert!(lib.exists(), "{} not built (cargo builds it with the tests)", lib.display());
            let out = std::env::temp_dir().join(format!("glassbox-drive-{}", std::process::id()));
            let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
            let status = Command::new(&cc)
                .args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-O1", "-I"])
                .arg(dir.join("include"))
                .arg(dir.join("tests/drive.c"))
                .arg(&lib)
                .args(["-lm", "-lpthread", "-ldl", "-o"])
                .arg(&out)
                .status()
                .unwrap_or_else(|e| panic!("{cc}: {e} (a C compiler is needed: apt-get install gcc)"));
            assert!(status.success(), "{cc} failed to build tests/drive.c");
            out
        })
        .clone()
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `glassbox simulate`'s trajectory of `settings` (in process, the same library) and the C
/// program's; the largest difference in any state at any sample.
fn compare(tag: &str, settings: &str) -> (usize, f64) {
    let (spec, initial) = controller_config(settings, None).unwrap();
    let p = spec.prepare(&[spec.controller]).unwrap();
    let (run, _) = p.run(spec.controller, initial.as_deref(), |_| {}).unwrap();
    let csv = std::env::temp_dir().join(format!("glassbox-drive-{}-{tag}.csv", std::process::id()));
    let out = Command::new(program())
        .current_dir(repo())
        .arg(settings)
        .arg(run.samples.len().to_string())
        .arg(&csv)
        .output()
        .unwrap();
    assert!(out.status.success(), "drive failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&csv).unwrap();
    let _ = std::fs::remove_file(&csv);
    let rows: Vec<Vec<f64>> =
        text.lines().map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect()).collect();
    assert_eq!(rows.len(), run.samples.len(), "the C loop's samples");
    let mut worst = 0.0_f64;
    for (row, s) in rows.iter().zip(&run.samples) {
        assert_eq!(row[0], s.t);
        for i in 0..6 {
            worst = worst.max((row[1 + i] - s.x[i]).abs());
        }
    }
    (rows.len(), worst)
}

#[test]
fn the_c_loop_reproduces_simulate_tier_1_wet() {
    let settings = r#"{"tier": "1", "scenario": "wet", "solver": "rti"}"#;
    let (n, worst) = compare("tier1", settings);
    eprintln!("tier 1 wet: {n} samples, max |x - x_simulate| = {worst:e}");
    assert!(n > 1000, "two laps: {n} samples");
    assert!(worst <= 1e-12, "max |x - x_simulate| = {worst:e}");
}

#[test]
fn the_c_loop_reproduces_simulate_tier_2_wet_with_the_default_estimator() {
    let settings = r#"{"tier": "2", "scenario": "wet", "solver": "rti"}"#;
    let (n, worst) = compare("tier2", settings);
    eprintln!("tier 2 wet (joint filter): {n} samples, max |x - x_simulate| = {worst:e}");
    assert!(worst <= 1e-12, "max |x - x_simulate| = {worst:e}");
}

#[test]
fn the_c_loop_reproduces_simulate_under_a_latency() {
    let settings = r#"{"tier": "1", "scenario": "fleet", "solver": "rti", "latency": "30",
                       "delay_compensation": true, "deadline_ms": 100000}"#;
    let (n, worst) = compare("latency", settings);
    eprintln!("tier 1 fleet, 30 ms compensated: {n} samples, max |x - x_simulate| = {worst:e}");
    assert!(worst <= 1e-12, "max |x - x_simulate| = {worst:e}");
}

#[test]
fn the_boundary_refuses_bad_input_and_keeps_the_fallback() {
    let out = Command::new(program())
        .current_dir(repo())
        .args(["--bad-input", r#"{"tier": "1", "solver": "rti"}"#])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}");
    assert!(out.status.success(), "a refusal did not hold: {}", String::from_utf8_lossy(&out.stderr));
    // the messages name what was wrong
    for needle in
        ["horizon_typo", "settings.v_ref", "y[3] = NaN", "5 values, expected 6", "not a live handle"]
    {
        assert!(stdout.contains(needle), "no message names `{needle}`:\n{stdout}");
    }
}
