//! Records a user can trust: each defect found by trying the tool as a new user would, with the
//! behaviour that replaced it.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn glassbox_in(dir: Option<&Path>, args: &[&str]) -> (bool, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_glassbox"));
    if let Some(d) = dir {
        c.current_dir(d);
    }
    let out = c.args(args).output().expect("the CLI runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn glassbox(args: &[&str]) -> (bool, String, String) {
    glassbox_in(None, args)
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("glassbox_records_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A short run (tier 1, RTI) into `out` with extra flags.
fn short_run(out: &Path, extra: &[&str]) -> (bool, String, String) {
    let o = out.to_str().unwrap();
    let mut a = vec!["simulate", "--tier", "1", "--duration", "2", "--solver", "rti", "--quiet", "--out", o];
    a.extend_from_slice(extra);
    glassbox(&a)
}

#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    let lib = repo().join("models/orca/hybrid");
    let mut child = Command::new(env!("CARGO_BIN_EXE_glassbox"))
        .args(["library", "info", "--library", lib.to_str().unwrap(), "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // the reader goes away before the command writes (as `| head -0` or `| true` do)
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "status {:?}: {err}", out.status);
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn run_json_describes_the_run_and_audit_reads_it_from_anywhere() {
    let out = tmp("manifest");
    let (ok, _, err) = short_run(&out, &["--controller", "frozen", "--rho", "0.01", "--integrator", "rk4:8"]);
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(out.join("run.json")).unwrap();
    assert!(text.ends_with('\n'), "run.json does not end with a newline");
    assert!(std::fs::read_to_string(out.join("summary.json")).unwrap().ends_with('\n'));
    let m: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(m["version"], 1);
    let spec = &m["runs"][0]["spec"];
    assert_eq!(spec["controller"], "frozen", "{spec}");
    assert_eq!(spec["integrator"], "rk4:8");
    assert_eq!(spec["rho"], 0.01);
    assert_eq!(spec["track_scale"], 1.0);
    assert_eq!(spec["shift_at"], 1.5, "the default shift of a 2 s run: halfway after the settle time");
    let library = PathBuf::from(spec["library"].as_str().unwrap());
    assert!(library.is_absolute() && library.join("library.json").exists(), "{library:?}");
    assert_eq!(m["runs"][0]["initial_weights"].as_array().unwrap().len(), 8);
    // audit --run works from another working directory
    let elsewhere = std::env::temp_dir();
    let (ok, stdout, err) =
        glassbox_in(Some(&elsewhere), &["audit", "--run", out.to_str().unwrap(), "--step", "40", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["name"], "frozen");
    // and --library with --run is not ignored
    let (ok, _, err) =
        glassbox(&["audit", "--run", out.to_str().unwrap(), "--step", "40", "--library", "/nonexistent/lib"]);
    assert!(!ok && err.contains("/nonexistent/lib"), "{err}");
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn a_track_without_width_is_refused_unless_given_one() {
    let dir = tmp("no_borders");
    std::fs::create_dir_all(&dir).unwrap();
    let ethz = repo().join("data/ethz/ethz_center.txt");
    std::fs::copy(&ethz, dir.join("ethz_center.txt")).unwrap();
    let out = tmp("no_borders_out");
    let (ok, _, err) = short_run(&out, &["--track", dir.to_str().unwrap()]);
    assert!(!ok && err.contains("--track-width") && err.contains("no borders"), "{err}");
    let (ok, stdout, err) =
        short_run(&out, &["--track", dir.to_str().unwrap(), "--track-width", "0.37", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!((v["track_half_width_m"].as_f64().unwrap() - 0.185).abs() < 1e-12, "{v}");
    assert_eq!(v["warnings"].as_array().unwrap().len(), 0, "{v}");
    // one border without the other is a broken folder, named
    std::fs::copy(repo().join("data/ethz/ethz_inner.txt"), dir.join("ethz_inner.txt")).unwrap();
    let (ok, _, err) = short_run(&out, &["--track", dir.to_str().unwrap()]);
    assert!(!ok && err.contains("ethz_outer.txt") && err.contains("missing"), "{err}");
    let _ = std::fs::remove_dir_all(dir);
    let _ = std::fs::remove_dir_all(out);
}

/// A centre line that crosses itself (a figure-eight of unequal lobes encloses area, so the area
/// test passes it) and a width beyond a turn's radius (the inner border folds): refused by the
/// readers and by `--track-width`, naming the file or flag and where.
#[test]
fn a_track_that_crosses_itself_or_folds_its_border_is_refused() {
    let dir = tmp("crossing");
    std::fs::create_dir_all(&dir).unwrap();
    let eight = dir.join("eight.csv");
    let mut text = String::from("x,y\n");
    for k in 0..40 {
        let t = std::f64::consts::TAU * (k as f64 + 0.5) / 40.0;
        let s = if t.sin() > 0.0 { 2.0 } else { 1.0 };
        text += &format!("{},{}\n", s * t.sin(), s * (2.0 * t).sin());
    }
    std::fs::write(&eight, text).unwrap();
    let (ok, _, err) = glassbox(&["track", "info", "--track", eight.to_str().unwrap()]);
    assert!(!ok && err.contains("eight.csv") && err.contains("centre line crosses itself"), "{err}");
    let square = dir.join("square.csv");
    std::fs::write(&square, "x,y,width\n0,0,5\n1,0,5\n1,1,5\n0,1,5\n").unwrap();
    let (ok, _, err) = glassbox(&["track", "info", "--track", square.to_str().unwrap()]);
    assert!(!ok && err.contains("square.csv") && err.contains("wider there than its turn"), "{err}");
    std::fs::write(&square, "x,y,width\n0,0,0.2\n1,0,0.2\n1,1,0.2\n0,1,0.2\n").unwrap();
    let (ok, _, err) = glassbox(&["track", "info", "--track", square.to_str().unwrap()]);
    assert!(ok, "{err}");
    // the ETHZ centre line without borders, given a width wider than its hairpins
    let ethz = dir.join("ethz");
    std::fs::create_dir_all(&ethz).unwrap();
    std::fs::copy(repo().join("data/ethz/ethz_center.txt"), ethz.join("ethz_center.txt")).unwrap();
    let out = tmp("crossing_out");
    let (ok, _, err) = short_run(&out, &["--track", ethz.to_str().unwrap(), "--track-width", "1.5"]);
    assert!(!ok && err.contains("--track-width") && err.contains("wider there than its turn"), "{err}");
    assert!(!out.join("samples.csv").exists());
    let _ = std::fs::remove_dir_all(dir);
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn short_runs_keep_both_windows_or_are_refused() {
    let out = tmp("short");
    let (ok, stdout, err) = short_run(&out, &["--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    for w in ["pre_shift", "post_shift"] {
        assert!(v[w]["samples"].as_u64().unwrap() > 0, "{w}: {v}");
        assert!(v[w]["rmse"]["position"].as_f64().unwrap() > 0.0, "{w}: {v}");
    }
    let (ok, _, err) = short_run(&out, &["--shift-at", "1"]);
    assert!(!ok && err.contains("--shift-at = 1") && err.contains("pre-shift window"), "{err}");
    let (ok, _, err) = short_run(&out, &["--shift-at", "1.99"]);
    assert!(!ok && err.contains("post-shift window"), "{err}");
    // the study resolves a short run's shift as simulate does
    let study = tmp("short_study");
    let (ok, _, err) = glassbox(&[
        "study",
        "--tiers",
        "1",
        "--scenarios",
        "wet",
        "--seeds",
        "1",
        "--duration",
        "2",
        "--quiet",
        "--out",
        study.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(study.join("study.json")).unwrap()).unwrap();
    assert_eq!(s["shift_at"], 1.5, "{s}");
    let _ = std::fs::remove_dir_all(out);
    let _ = std::fs::remove_dir_all(study);
}

#[test]
fn repeated_or_empty_list_entries_are_refused() {
    let out = tmp("lists");
    let o = out.to_str().unwrap();
    for (flag, list, want) in
        [("--scenarios", "wet,wet", "`wet` is given twice"), ("--tiers", "1,,1", "entry 2 is empty")]
    {
        let (ok, _, err) = glassbox(&["study", flag, list, "--out", o]);
        assert!(!ok && err.contains(want), "{flag} {list}: {err}");
    }
    let (ok, _, err) = glassbox(&["bench", "phase1", "--cars", "orca,orca"]);
    assert!(!ok && err.contains("given twice"), "{err}");
}

#[test]
fn numeric_options_are_bounded_before_any_work() {
    for (args, want) in [
        (vec!["library", "select", "--probes", "1000000000000000"], "--probes 1000000000000000 must be in"),
        (vec!["library", "select", "--size", "0"], "--size 0 must be in"),
        (
            vec!["train", "--out", "/tmp/glassbox_never", "--max-epochs", "10000000000"],
            "--max-epochs = 10000000000",
        ),
        (
            vec!["train", "--out", "/tmp/glassbox_never", "--lbfgs-memory", "100000000"],
            "--lbfgs-memory = 100000000",
        ),
    ] {
        let (ok, _, err) = glassbox(&args);
        assert!(!ok && !err.contains("panicked") && err.contains(want), "{args:?}: {err}");
    }
    assert!(!Path::new("/tmp/glassbox_never").exists());
}

#[test]
fn bad_governor_settings_are_refused_before_any_work() {
    let out = tmp("governor_settings");
    for (flag, value, want) in [
        ("--support", "0", "--support = 0: expected in 1..=8"),
        ("--support", "9", "--support = 9"),
        ("--threshold", "-0.1", "--threshold = -0.1"),
        ("--threshold", "NaN", "--threshold = NaN"),
        ("--rho", "-1", "--rho = -1"),
        ("--rho", "inf", "--rho = inf"),
        ("--error-move", "-1", "--error-move = -1: expected in [0, 1]"),
        ("--error-move", "NaN", "--error-move = NaN"),
        ("--surprise", "-1", "--surprise = -1: expected finite and >= 0"),
        ("--surprise", "inf", "--surprise = inf"),
        ("--governor", "best", "unknown governor `best`"),
    ] {
        let (ok, _, err) = short_run(&out, &[flag, value]);
        assert!(!ok && err.contains(want) && !err.contains("panicked"), "{flag} {value}: {err}");
        assert!(!out.join("samples.csv").exists(), "{flag} {value} wrote samples");
    }
}

#[test]
fn the_report_shows_the_implied_regime_first_and_no_weights_of_a_frozen_run() {
    for (controller, weights_panel) in [("adaptive", true), ("frozen", false)] {
        let out = tmp(&format!("figure_{controller}"));
        let (ok, _, err) = short_run(&out, &["--controller", controller]);
        assert!(ok, "{err}");
        let svg = std::fs::read_to_string(out.join("report.svg")).unwrap();
        let implied = svg.find("implied regime").expect("an implied-regime panel");
        let track = svg.find("post-shift position RMSE").expect("a track panel");
        assert!(implied < track, "the implied regime is not the first panel");
        assert_eq!(svg.contains("blend weights"), weights_panel, "{controller}");
        if weights_panel {
            assert!(svg.contains("w0: mu 1, mass 1, drag 1"), "weights labelled by regime");
        }
        let _ = std::fs::remove_dir_all(out);
    }
}

#[test]
fn text_and_json_use_the_same_names() {
    let out = tmp("names");
    let (ok, stdout, err) = short_run(&out, &[]);
    assert!(ok, "{err}");
    assert!(stdout.contains("adaptive: completed,"), "{stdout}");
    assert!(stdout.contains("rmse: vx - v_ref"), "{stdout}");
    let _ = std::fs::remove_dir_all(out);
}

/// `track plot` gives the longer side of the track 800 px and the other what the aspect needs: the
/// built-in circuit (long straights) is wide and low, the ETHZ track taller than wide.
#[test]
fn track_plot_follows_the_track_aspect() {
    let dir = tmp("track_plot");
    std::fs::create_dir_all(&dir).unwrap();
    let size = |track: &str| {
        let out = dir.join("t.svg");
        let (ok, _, err) = glassbox(&["track", "plot", "--track", track, "--out", out.to_str().unwrap()]);
        assert!(ok, "{err}");
        let svg = std::fs::read_to_string(&out).unwrap();
        let attr = |name: &str| -> u32 {
            let at = svg.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
            svg[at..].split('"').next().unwrap().parse().unwrap()
        };
        (attr("width"), attr("height"))
    };
    let (w, h) = size("builtin");
    assert!(w == 800 && h < 600, "builtin {w}x{h}");
    let (w, h) = size(repo().join("data/ethz").to_str().unwrap());
    assert!(h == 800 && w < 800, "ethz {w}x{h}");
    let _ = std::fs::remove_dir_all(dir);
}

/// `track line`: the racing line's files, its lap against the centre line's and the
/// minimum-curvature path's, every point inside the margin; under BayesRace's envelope
/// (`|a| <= g`, 0.95 of the width) the lap is no slower than BayesRace's own line on ETHZ (6.69 s,
/// from a standing start); bad settings name their flag and write nothing.
#[test]
fn track_line_writes_a_line_inside_the_track_and_refuses_what_cannot_race() {
    let dir = tmp("track_line");
    let _ = std::fs::remove_dir_all(&dir);
    let ethz = repo().join("data/ethz");
    let ethz = ethz.to_str().unwrap();
    let out = dir.join("line");
    let args = vec!["track", "line", "--track", ethz, "--out", out.to_str().unwrap(), "--json"];
    let (ok, stdout, err) = glassbox(&args);
    assert!(ok, "{err}");
    let record: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(record["version"], 1);
    let info = &record["info"];
    let lap = info["lap_time_s"].as_f64().unwrap();
    assert!(lap < info["min_curvature_lap_time_s"].as_f64().unwrap(), "{info}");
    assert!(info["min_curvature_lap_time_s"].as_f64().unwrap() < info["centre_lap_time_s"].as_f64().unwrap());
    // the oracle racer's lap on ETHZ is 7.5 s: the line must be faster than the MPC
    assert!((6.5..7.5).contains(&lap), "lap {lap}");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("line.json")).unwrap()).unwrap();
    assert_eq!(written, record);
    let csv = std::fs::read_to_string(out.join("line.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("s,x,y,psi,kappa,v,t,offset"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|x| x.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 1440);
    let room =
        0.5 * record["track_width_m"].as_f64().unwrap() - record["settings"]["margin"].as_f64().unwrap();
    let widest = rows.iter().map(|r| r[7].abs()).fold(0.0, f64::max);
    assert!(widest <= room + 1e-4 && widest > 0.8 * room, "widest offset {widest} of {room}");
    assert!(rows.windows(2).all(|w| w[1][6] > w[0][6]), "time increases along the line");
    assert!(rows.last().unwrap()[6] < lap && rows.last().unwrap()[6] > 0.99 * lap);
    let svg = std::fs::read_to_string(out.join("line.svg")).unwrap();
    assert!(svg.contains("racing line") && svg.contains("speed along the line"));

    // BayesRace's point mass on its own 0.95 of the width
    let bayes = dir.join("bayes");
    let mut args = vec!["track", "line", "--track", ethz, "--out", bayes.to_str().unwrap(), "--json"];
    args.extend(["--envelope", "friction-circle", "--friction-use", "1", "--margin", "0.00925"]);
    let (ok, stdout, err) = glassbox(&args);
    assert!(ok, "{err}");
    let record: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let lap = record["info"]["lap_time_s"].as_f64().unwrap();
    assert!((6.3..6.69).contains(&lap), "BayesRace's envelope: {lap} s against its 6.69 s");

    // bad input: the flag named, nothing written
    let bad = dir.join("bad");
    for (extra, expected) in [
        (vec!["--margin", "0.2"], "--margin = 0.2"),
        (vec!["--tyre-braking", "2"], "--tyre-braking = 2"),
        (vec!["--knots", "5"], "--knots = 5"),
        (vec!["--envelope", "ice"], "--envelope ice"),
        (vec!["--regime", "mu=0"], "--regime"),
        (vec!["--smoothing=-1"], "--smoothing = -1"),
        (vec!["--length-weight=-1"], "--length-weight = -1"),
    ] {
        let mut args = vec!["track", "line", "--track", ethz, "--out", bad.to_str().unwrap()];
        args.extend(extra.iter().copied());
        let (ok, _, err) = glassbox(&args);
        assert!(!ok && err.contains(expected), "{extra:?}: {err}");
        assert!(!bad.exists(), "{extra:?} wrote {}", bad.display());
    }
    // a centre line with no width
    let open = dir.join("no_width.csv");
    let text: String = (0..60)
        .map(|i| {
            let t = std::f64::consts::TAU * i as f64 / 60.0;
            format!("{},{}\n", 2.0 * t.cos(), t.sin())
        })
        .collect();
    std::fs::write(&open, text).unwrap();
    let (ok, _, err) =
        glassbox(&["track", "line", "--track", open.to_str().unwrap(), "--out", bad.to_str().unwrap()]);
    assert!(!ok && err.contains("--track-width"), "{err}");
    assert!(!bad.exists());

    // a race takes the line back (drawn under the path) ...
    let run = dir.join("race");
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--track",
        ethz,
        "--objective",
        "race",
        "--controller",
        "oracle",
        "--duration",
        "2",
        "--line",
        out.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let report = std::fs::read_to_string(run.join("report.svg")).unwrap();
    assert!(report.contains("racing line") && report.contains("speed along the last full lap"));
    // ... and refuses one that does not belong to its track or car, or a tracking run, by
    // file and value, writing nothing
    let edited = |name: &str, file: &str, edit: &dyn Fn(&str) -> String| {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        for f in ["line.json", "line.csv"] {
            let text = std::fs::read_to_string(out.join(f)).unwrap();
            std::fs::write(d.join(f), if f == file { edit(&text) } else { text }).unwrap();
        }
        d
    };
    let moved = edited("moved", "line.csv", &|t| {
        // the 100th point moved 1 m in X
        t.lines()
            .enumerate()
            .map(|(i, l)| {
                if i != 100 {
                    return format!("{l}\n");
                }
                let mut v: Vec<String> = l.split(',').map(String::from).collect();
                v[1] = (v[1].parse::<f64>().unwrap() + 1.0).to_string();
                format!("{}\n", v.join(","))
            })
            .collect()
    });
    let other_car = edited("car", "line.json", &|t| t.replace("\"car\": \"orca\"", "\"car\": \"f1tenth\""));
    let version = edited("version", "line.json", &|t| t.replace("\"version\": 1", "\"version\": 2"));
    let line = out.to_str().unwrap();
    for (track, objective, dir_, expected) in [
        ("builtin", "race", line, "does not match the track"),
        (ethz, "race", moved.to_str().unwrap(), "line.csv:101:2: point"),
        (ethz, "race", other_car.to_str().unwrap(), "car = f1tenth"),
        (ethz, "race", version.to_str().unwrap(), "version = 2: expected 1"),
        (ethz, "track", line, "--line needs --objective race"),
    ] {
        let (ok, _, err) = glassbox(&[
            "simulate",
            "--track",
            track,
            "--objective",
            objective,
            "--duration",
            "2",
            "--line",
            dir_,
            "--out",
            bad.to_str().unwrap(),
        ]);
        assert!(!ok && err.contains(expected), "{track} {dir_}: expected `{expected}` in {err}");
        assert!(!bad.exists(), "{dir_} wrote {}", bad.display());
    }
    let _ = std::fs::remove_dir_all(dir);
}
