//! `glassbox study` end to end on a small study: results independent of `--jobs`, shards merged
//! equal the whole, an interrupted study resumed equals one run straight through, a corrupted run
//! file is reported and rerun, two identical studies on one folder run each run once, the report is well-formed and holds every figure, bad input refused.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const SMALL: &[&str] = &[
    "--tiers",
    "1,2",
    "--scenarios",
    "wet,nominal",
    "--seeds",
    "3",
    "--duration",
    "3",
    "--shift-at",
    "1.5",
    "--quiet",
];

fn glassbox(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_glassbox")).args(args).output().expect("the CLI runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("glassbox_study_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn study(out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["study", "--out", out.to_str().unwrap()];
    args.extend_from_slice(SMALL);
    args.extend_from_slice(extra);
    let (ok, stdout, err) = glassbox(&args);
    assert!(ok, "study {extra:?} failed: {err}");
    assert!(!err.contains("panicked"));
    stdout + &err
}

fn table(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("table.json")).expect("table.json written")
}

#[test]
fn jobs_shards_resume_and_corruption_give_the_same_table() {
    let (one, two) = (tmp("jobs1"), tmp("jobs2"));
    study(&one, &["--jobs", "1"]);
    study(&two, &["--jobs", "2"]);
    let reference = table(&one);
    assert_eq!(reference, table(&two), "--jobs 1 and --jobs 2 differ");
    let v: serde_json::Value = serde_json::from_str(&reference).unwrap();
    assert_eq!(v["runs"], 20, "2 scenarios x (2 references + tier 1 once x 2 + tier 2 three seeds x 2)");
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 6, "wet x 2 tiers x 3 metrics");
    for r in rows {
        let deterministic = r["tier"] == "1";
        assert_eq!(r["p_value"].is_null(), deterministic, "{r}");
        let ci = &r["post_adaptive"]["ci95"];
        assert_eq!(ci[0] == ci[1], deterministic, "{r}");
        assert!(r["noshift_frozen"]["mean"].is_number());
        assert!(r["mitigation_pct"].is_number());
    }

    // shards
    let (s1, s2, merged) = (tmp("shard1"), tmp("shard2"), tmp("merged"));
    study(&s1, &["--shard", "1/2"]);
    study(&s2, &["--shard", "2/2"]);
    assert!(!s1.join("table.json").exists(), "a shard alone does not report");
    let (ok, _, err) = glassbox(&[
        "study",
        "merge",
        "--out",
        merged.to_str().unwrap(),
        s1.to_str().unwrap(),
        s2.to_str().unwrap(),
    ]);
    assert!(ok, "merge failed: {err}");
    assert_eq!(reference, table(&merged), "merged shards differ from the whole");

    // interrupted, then resumed
    let resumed = tmp("resumed");
    let mut args: Vec<String> =
        vec!["study".into(), "--out".into(), resumed.display().to_string(), "--jobs".into(), "1".into()];
    args.extend(SMALL.iter().map(|s| s.to_string()));
    let mut child = Command::new(env!("CARGO_BIN_EXE_glassbox"))
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let runs = resumed.join("runs");
    let t0 = std::time::Instant::now();
    loop {
        let n = std::fs::read_dir(&runs)
            .map(|d| {
                d.filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "json")).count()
            })
            .unwrap_or(0);
        if n >= 3 || t0.elapsed().as_secs() > 120 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    let _ = child.wait();
    assert!(!resumed.join("table.json").exists(), "killed before the end");
    let log = study(&resumed, &["--jobs", "2"]);
    assert!(log.contains("already done"), "{log}");
    assert_eq!(reference, table(&resumed), "resumed study differs");

    // two identical studies started at once into one folder: every run is done once, by one of
    // them, and both report the same table
    let twice = tmp("twice");
    let mut args: Vec<String> =
        vec!["study".into(), "--out".into(), twice.display().to_string(), "--jobs".into(), "1".into()];
    args.extend(SMALL.iter().map(|s| s.to_string()));
    let children: Vec<_> = (0..2)
        .map(|_| {
            Command::new(env!("CARGO_BIN_EXE_glassbox"))
                .args(&args)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let mut ran = 0;
    for c in children {
        let out = c.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "{err}");
        let line = err
            .lines()
            .find(|l| l.starts_with("study: ") && l.contains(" runs in ") && !l.contains("plan"))
            .unwrap();
        ran += line["study: ".len()..].split(' ').next().unwrap().parse::<usize>().unwrap();
    }
    assert_eq!(ran, 20, "each of the 20 runs once");
    assert_eq!(reference, table(&twice), "two processes on one folder");
    let left: Vec<_> = std::fs::read_dir(twice.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "lock"))
        .collect();
    assert!(left.is_empty(), "claims left behind: {left:?}");

    // a corrupted run file is named and rerun
    let victim = std::fs::read_dir(&runs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "json"))
        .unwrap();
    std::fs::write(&victim, "{ not json").unwrap();
    let (ok, _, err) = glassbox(&["study", "report", resumed.to_str().unwrap()]);
    assert!(
        !ok && err.contains(victim.file_name().unwrap().to_str().unwrap()),
        "report must refuse a corrupted run: {err}"
    );
    let log = study(&resumed, &[]);
    assert!(
        log.contains("corrupted") && log.contains(victim.file_name().unwrap().to_str().unwrap()),
        "{log}"
    );
    assert_eq!(reference, table(&resumed));

    // the report: well-formed XHTML with the bar chart and one figure per tier x scenario
    let html = std::fs::read_to_string(one.join("report.html")).unwrap();
    let mut reader = quick_xml::Reader::from_str(&html);
    let (mut svgs, mut depth) = (0, 0i32);
    loop {
        match reader.read_event() {
            Ok(quick_xml::events::Event::Start(e)) => {
                depth += 1;
                if e.name().as_ref() == b"svg" {
                    svgs += 1;
                }
            }
            Ok(quick_xml::events::Event::End(_)) => depth -= 1,
            Ok(quick_xml::events::Event::Eof) => break,
            Ok(_) => {}
            Err(e) => panic!("report.html does not parse at {}: {e}", reader.buffer_position()),
        }
    }
    assert_eq!(depth, 0, "unbalanced tags");
    assert_eq!(svgs, 1 + 2 * 2, "the bar chart and tiers x scenarios figures");
    assert!(html.contains("regime shift") && html.contains("X [m]") && html.contains("RMSE [m]"));
    let md = std::fs::read_to_string(one.join("table.md")).unwrap();
    assert!(md.contains("| wet | 2 | position |"));
    for d in [one, two, s1, s2, merged, resumed, twice] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn bad_study_input_is_refused() {
    let out = tmp("bad");
    for (args, want) in [
        (vec!["--tiers", "5"], "unknown tier `5`"),
        (vec!["--scenarios", "ice"], "unknown scenario `ice`"),
        (vec!["--seeds", "0"], "--seeds = 0"),
        (vec!["--shard", "3/2"], "--shard `3/2`"),
        (vec!["--shard", "0/0"], "--shard `0/0`"),
        (vec!["--solver", "ipopt"], "--solver `ipopt`"),
    ] {
        let mut a = vec!["study", "--out", out.to_str().unwrap()];
        a.extend_from_slice(&args);
        let (ok, _, err) = glassbox(&a);
        assert!(!ok && !err.contains("panicked") && err.contains(want), "{args:?}: {err}");
    }
    // merging studies of different configurations is refused, naming the difference
    let (a, b, m) = (tmp("cfg_a"), tmp("cfg_b"), tmp("cfg_m"));
    for (d, seeds) in [(&a, "1"), (&b, "2")] {
        let (ok, _, err) = glassbox(&[
            "study",
            "--out",
            d.to_str().unwrap(),
            "--tiers",
            "1",
            "--scenarios",
            "wet",
            "--seeds",
            seeds,
            "--duration",
            "2",
            "--shift-at",
            "1.5",
            "--shard",
            "1/4",
            "--quiet",
        ]);
        assert!(ok, "{err}");
    }
    let (ok, _, err) =
        glassbox(&["study", "merge", "--out", m.to_str().unwrap(), a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(!ok && err.contains("seeds") && err.contains("different configurations"), "{err}");
    // and so is a rerun with another configuration into the same folder
    let (ok, _, err) = glassbox(&[
        "study",
        "--out",
        a.to_str().unwrap(),
        "--tiers",
        "1",
        "--scenarios",
        "wet",
        "--seeds",
        "7",
        "--duration",
        "2",
        "--shift-at",
        "1.5",
        "--quiet",
    ]);
    assert!(!ok && err.contains("another configuration") && err.contains("seeds"), "{err}");
    for d in [out, a, b, m] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_racing_study_tabulates_lap_times() {
    let out = tmp("race");
    let dir = out.to_str().unwrap();
    let args =
        ["study", "--out", dir, "--tiers", "1", "--scenarios", "wet", "--seeds", "1", "--duration", "18"];
    let (ok, stdout, err) = glassbox(&[&args[..], &["--objective", "race", "--quiet"]].concat());
    assert!(ok, "{err}");
    assert!(stdout.contains("| lap before, s |"), "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&table(&out)).unwrap();
    assert_eq!(v["settings"]["objective"], "race");
    let race = v["race"].as_array().expect("a racing table");
    assert_eq!(race.len(), 4, "physics, oracle, tier 1 adaptive and frozen");
    for r in race {
        // the first lap (dry, from the 1 m/s start) under 8 s, one wet lap after the shift
        let (pre, post) = (r["lap_pre_s"].as_f64().unwrap(), r["lap_post_s"].as_f64());
        assert!(pre < 8.0, "{r}");
        if r["controller"] == "oracle" || r["controller"] == "adaptive" {
            assert!(post.is_some_and(|p| p > pre), "the wet lap is slower: {r}");
        }
        // the oracle, never told a shift late, keeps the shift's centimetre less
        let margin = if r["controller"] == "oracle" { 0.04 } else { 0.05 };
        assert!((r["margin_m"].as_f64().unwrap() - margin).abs() < 1e-12, "{r}");
    }
    assert!(stdout.contains("| margin, m |") && stdout.contains("| 0.040 |"), "{stdout}");
    let off =
        |c: &str| race.iter().find(|r| r["controller"] == c).unwrap()["off_track_steps"].as_f64().unwrap();
    // the oracle keeps the track (one sample 0.2 mm over since its RTI's stage 0 is linearised at
    // the plan's prediction, docs/racing.md "Real time"); the adaptive car slides out for a few
    // samples at the shift (5-8 here), the frozen one loses it for most of the 10 s after it
    // (93-100+)
    let oracle = race.iter().find(|r| r["controller"] == "oracle").unwrap();
    assert!(off("oracle") <= 1.0 && oracle["boundary_violation_max_m"].as_f64().unwrap() < 1e-3, "{oracle}");
    assert!(off("adaptive") < 20.0 && off("frozen") > 50.0 + 5.0 * off("adaptive"), "{race:?}");
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("Racing (objective race"), "{md}");
    // the report leads a race with its laps: a lap-time chart, and in each run's figure the laps
    // lap by lap, the speed, and the room to the border with the border marked; the speed scale
    // starts at the slowest speed driven, not at a stop the car never made
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("wet: mean lap time") && html.contains("before the shift"), "no lap chart");
    for want in
        ["lap times (lap 1 from the standing start)", "room to the nearer border", "the border", "speed |v|"]
    {
        assert!(html.contains(want), "the racing figure has no `{want}`");
    }
    assert!(!html.contains("speed 0.00 m/s"), "the speed scale starts at a stop");
    assert!(!html.contains("cross-track position error"), "a racer's figure leads with the centre line");
    // the racing study runs rti (as its help and docs say): the converged racer is refused by name
    let (ok, _, err) =
        glassbox(&[&args[..], &["--objective", "race", "--solver", "sqp", "--quiet"]].concat());
    assert!(!ok && err.contains("--solver `sqp`") && err.contains("rti"), "{err}");
    // the racing settings are the study's: recorded, and a resume with others is refused
    let recorded: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("study.json")).unwrap()).unwrap();
    assert_eq!(recorded["race"]["margin"], 0.05, "{recorded}");
    let (ok, _, err) =
        glassbox(&[&args[..], &["--objective", "race", "--race-margin", "0.04", "--quiet"]].concat());
    assert!(!ok && err.contains("another configuration") && err.contains("race"), "{err}");
    // bad racing settings name their flag, before any work
    let fresh = tmp("race_bad");
    let fresh_args =
        ["study", "--out", fresh.to_str().unwrap(), "--tiers", "1", "--scenarios", "wet", "--seeds", "1"];
    let (ok, _, err) =
        glassbox(&[&fresh_args[..], &["--objective", "race", "--race-margin", "0.3", "--quiet"]].concat());
    assert!(!ok && err.contains("--race-margin") && err.contains("half-width"), "{err}");
    let (ok, _, err) = glassbox(&[&fresh_args[..], &["--race-margin", "0.04", "--quiet"]].concat());
    assert!(!ok && err.contains("--race-margin") && err.contains("--objective race"), "{err}");
    assert!(!fresh.join("study.json").exists(), "nothing written for a refused study");
}

#[test]
fn a_race_too_short_for_a_lap_says_so_instead_of_printing_nan() {
    let out = tmp("race_short");
    let (ok, stdout, err) = glassbox(&[
        "study",
        "--out",
        out.to_str().unwrap(),
        "--tiers",
        "1",
        "--scenarios",
        "wet",
        "--seeds",
        "1",
        "--objective",
        "race",
        "--duration",
        "3",
        "--quiet",
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("no post-shift samples") && !stdout.contains("NaN"), "{stdout}");
    assert!(err.contains("1 row has no post-shift samples"), "{err}");
    let _ = std::fs::remove_dir_all(out);
}
