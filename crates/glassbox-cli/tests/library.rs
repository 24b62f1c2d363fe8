//! `glassbox library build` end to end (quick settings): resumable, the same bits for any
//! `--jobs`, and a hybrid library that starts from an adam library's Adam phase equals one
//! trained from scratch, bit for bit;
//! `library verify` retrains it from its manifests and catches a manifest that does not.

use std::path::Path;
use std::process::Command;

fn glassbox(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_glassbox")).args(args).output().expect("the CLI runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// `glassbox library build --quick --size 2 EXTRA...` (two small specialists, seconds).
fn quick_build(extra: &[&str]) -> (bool, String, String) {
    let mut args = vec!["library", "build", "--quick", "--size", "2"];
    args.extend_from_slice(extra);
    glassbox(&args)
}

fn hashes(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("library.json")).expect("library.json written");
    let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    v["specialists"]
        .as_array()
        .expect("specialists")
        .iter()
        .map(|s| s["hash"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn hybrid_from_an_adam_library_equals_hybrid_from_scratch() {
    let root = std::env::temp_dir().join(format!("glassbox_library_test_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (adam, scratch, warm) = (root.join("adam"), root.join("scratch"), root.join("warm"));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let build = |extra: &[&str]| {
        let (ok, _, err) = quick_build(extra);
        assert!(ok, "library build {extra:?} failed: {err}");
        err
    };
    build(&["--protocol", "adam", "--out", &s(&adam)]);
    build(&["--protocol", "hybrid", "--out", &s(&scratch)]);
    build(&["--protocol", "hybrid", "--out", &s(&warm), "--from-library", &s(&adam)]);
    let (h_scratch, h_warm) = (hashes(&scratch), hashes(&warm));
    assert_eq!(h_scratch.len(), 2);
    assert_eq!(h_scratch, h_warm, "the warm-started library differs");
    assert_ne!(h_scratch, hashes(&adam), "L-BFGS changed nothing");
    // two specialists at a time: the same weights, listed in the same order
    let parallel = root.join("parallel");
    build(&["--protocol", "adam", "--out", &s(&parallel), "--jobs", "2"]);
    assert_eq!(hashes(&parallel), hashes(&adam), "--jobs 2 changed the weights or their order");
    let (ok, _, err) = quick_build(&["--out", &s(&root.join("nojobs")), "--jobs", "0"]);
    assert!(!ok && err.contains("--jobs 0"), "{err}");
    // resumable: a second build keeps what is trained
    let err = build(&["--protocol", "hybrid", "--out", &s(&warm), "--from-library", &s(&adam)]);
    assert_eq!(err.matches("already trained").count(), 2, "{err}");
    // info reads the library and checks its hashes
    let (ok, out, err) = glassbox(&["library", "info", "--library", &s(&warm), "--json"]);
    assert!(ok, "{err}");
    let info: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(info["protocol"], "hybrid");
    assert_eq!(info["specialists"].as_array().map(|a| a.len()), Some(2));
    // errors regenerates each validation set: its total is the manifest's validation RMSE
    let (ok, out, err) = glassbox(&["library", "errors", "--library", &s(&warm), "--json"]);
    assert!(ok, "{err}");
    let errors: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    for (e, i) in
        errors["specialists"].as_array().unwrap().iter().zip(info["specialists"].as_array().unwrap())
    {
        let (a, b) =
            (e["errors"]["rmse_normalized"].as_f64().unwrap(), i["val_rmse_normalized"].as_f64().unwrap());
        assert!((a - b).abs() <= 1e-9 * b, "errors {a} vs info {b}");
        assert_eq!(e["errors"]["regions"].as_array().map(|r| r.len()), Some(4));
    }
    // verify retrains from the manifests: the same bits, with or without the Adam library
    let (ok, out, err) = glassbox(&[
        "library",
        "verify",
        "--library",
        &s(&warm),
        "--from-library",
        &s(&adam),
        "--jobs",
        "2",
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(v["identical"], true, "{out}");
    assert_eq!(v["specialists"].as_array().map(|a| a.len()), Some(2));
    assert_eq!(v["specialists"][1]["dir"], "specialist_1", "listed in the library's order");
    let (ok, out, err) = glassbox(&["library", "verify", "--library", &s(&warm), "--specialist", "1"]);
    assert!(ok && out.contains("\"identical\": true"), "{out}{err}");
    let (ok, _, err) = glassbox(&["library", "verify", "--library", &s(&warm), "--specialist", "2"]);
    assert!(!ok && err.contains("--specialist 2"), "{err}");
    // a manifest whose settings do not give its weights is caught and named
    let tampered = root.join("tampered");
    for f in ["library.json", "specialist_0/weights.safetensors", "specialist_1/weights.safetensors"] {
        std::fs::create_dir_all(tampered.join(f).parent().unwrap()).unwrap();
        std::fs::copy(warm.join(f), tampered.join(f)).unwrap();
    }
    for k in [0, 1] {
        let f = format!("specialist_{k}/manifest.json");
        let mut m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(warm.join(&f)).unwrap()).unwrap();
        if k == 0 {
            let it = m["training"]["lbfgs_iterations"].as_u64().unwrap();
            m["training"]["lbfgs_iterations"] = (it - 1).into();
        }
        std::fs::write(tampered.join(&f), serde_json::to_string_pretty(&m).unwrap()).unwrap();
    }
    let (ok, out, err) =
        glassbox(&["library", "verify", "--library", &s(&tampered), "--jobs", "2", "--json"]);
    let line = err.lines().find(|l| l.contains("differ")).unwrap_or_default();
    assert!(!ok && line.contains("specialist_0") && !line.contains("specialist_1"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(v["identical"], false);
    assert_eq!(v["specialists"][1]["identical"], true);
    let (ok, _, err) = glassbox(&["library", "errors", "--library", &s(&warm), "--slip=-1"]);
    assert!(!ok && err.contains("--slip"), "{err}");
    // --chirp-margin 0: the held-out chirps stay inside the box (no sample outside it)
    let (ok, out, err) = glassbox(&["library", "errors", "--library", &s(&warm), "--chirp-margin", "0"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(v["chirp_margin"], 0.0);
    for sp in v["specialists"].as_array().unwrap() {
        for r in sp["errors"]["regions"].as_array().unwrap() {
            if r["inside_box"] == false {
                assert_eq!(r["samples"], 0, "{r}");
            }
        }
    }
    let (ok, _, err) = glassbox(&["library", "errors", "--library", &s(&warm), "--chirp-margin=-1"]);
    assert!(!ok && err.contains("--chirp-margin"), "{err}");
    let bad = s(&root.join("bad"));
    let (ok, _, err) =
        glassbox(&["library", "build", "--quick", "--size", "2", "--out", &bad, "--chirp-margin=-1"]);
    assert!(!ok && err.contains("--chirp-margin"), "{err}");
    // an adam library cannot start from another, and a mismatched one is refused by name
    let (x, y) = (s(&root.join("x")), s(&root.join("y")));
    let adam_path = s(&adam);
    let refused = |args: &str, out: &str| {
        let mut a: Vec<&str> = args.split(' ').collect();
        a.extend(["--out", out, "--from-library", &adam_path]);
        glassbox(&a)
    };
    let (ok, _, err) = refused("library build --quick --size 2 --protocol adam", &x);
    assert!(!ok && err.contains("--from-library"), "{err}");
    let (ok, _, err) = refused("library build --size 2 --protocol hybrid", &y);
    assert!(!ok && err.contains("specialist_0"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

/// `--operating-box racing` trains on the racing envelope and records it in every manifest: the
/// library's data reach beyond the tracking box, a tracking library's manifests stay as they were
/// (no box recorded), a hybrid library starts only from an adam library of the same box, the
/// closed loop counts the time outside the library's own box, and an unknown box is refused.
#[test]
fn a_racing_library_records_its_operating_box() {
    let root = std::env::temp_dir().join(format!("glassbox_box_test_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (race, track) = (s(&root.join("race")), s(&root.join("track")));
    let build = |extra: &[&str]| quick_build(&[&["--protocol", "adam"], extra].concat());
    let (ok, _, err) = build(&["--out", &race, "--operating-box", "racing"]);
    assert!(ok, "{err}");
    let (ok, _, err) = build(&["--out", &track]);
    assert!(ok, "{err}");
    let manifest = |lib: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(Path::new(lib).join("specialist_0/manifest.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    let bx = &manifest(&race)["data"]["operating_box"];
    assert_eq!(bx["vx"], serde_json::json!([0.15, 3.8]), "{bx}");
    assert_eq!(bx["vy"], serde_json::json!([-0.9, 0.9]), "{bx}");
    assert!(manifest(&track)["data"].get("operating_box").is_none(), "a tracking box is not recorded");
    // the racing box keeps its chirps inside it unless told otherwise; the tracking box, 0.5
    assert_eq!(manifest(&race)["data"]["chirp_margin"], 0.0);
    assert_eq!(manifest(&track)["data"]["chirp_margin"], 0.5);
    // the audit measures a point against the library's own box: 3 m/s is inside the racing box,
    // outside the tracking one (and says so)
    let audit = |lib: &str| {
        let (ok, out, err) = glassbox(&["audit", "--library", lib, "--z", "3.0,0.1,1.0,0.5,0.05"]);
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        (v["inside_operating_box"].as_bool().unwrap(), err.contains("outside the specialists' operating box"))
    };
    assert_eq!(audit(&race), (true, false));
    assert_eq!(audit(&track), (false, true));
    // `library errors --operating-box` evaluates on another box's held-out states: the tracking
    // library extrapolates on the racing envelope, and a bad name is refused
    let errors = |lib: &str, bx: &str| -> f64 {
        let (ok, out, err) =
            glassbox(&["library", "errors", "--library", lib, "--operating-box", bx, "--quiet"]);
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(v["operating_box"], bx);
        v["specialists"][0]["errors"]["rmse_normalized"].as_f64().unwrap()
    };
    let (own, wide) = (errors(&track, "tracking"), errors(&track, "racing"));
    assert!(wide > 2.0 * own, "tracking library: {own} on its box, {wide} on the racing one");
    let (ok, _, err) = glassbox(&["library", "errors", "--library", &track, "--operating-box", "wet"]);
    assert!(!ok && err.contains("--operating-box") && err.contains("tracking, racing"), "{err}");
    // the data cover the wider box: generate both and compare the largest speed
    let csv = |bxname: &str| {
        let out = s(&root.join(format!("{bxname}.csv")));
        let (ok, _, err) = glassbox(&[
            "data",
            "generate",
            "--uniform",
            "2000",
            "--chirps",
            "0",
            "--operating-box",
            bxname,
            "--out",
            &out,
        ]);
        assert!(ok, "{err}");
        let text = std::fs::read_to_string(&out).unwrap();
        text.lines().skip(1).map(|l| l.split(',').next().unwrap().parse::<f64>().unwrap()).fold(0.0, f64::max)
    };
    let (vx_race, vx_track) = (csv("racing"), csv("tracking"));
    assert!(vx_track <= 2.2 && vx_race > 3.5 && vx_race <= 3.8, "vx up to {vx_track} and {vx_race}");
    // a hybrid library starts only from an adam library of the same box
    let hybrid = s(&root.join("hybrid"));
    let (ok, _, err) = quick_build(&["--protocol", "hybrid", "--out", &hybrid, "--from-library", &race]);
    assert!(!ok && err.contains("specialist_0"), "{err}");
    // the closed loop's time outside the box is the library's box's: a 2.6 m/s tracking run is
    // outside the racing box less often than outside the tracking one
    let out_of_box = |lib: &str| {
        let out = s(&root.join("sim"));
        let (ok, stdout, err) = glassbox(&[
            "simulate",
            "--tier",
            "3a",
            "--library",
            lib,
            "--controller",
            "frozen",
            "--v-ref",
            "2.6",
            "--duration",
            "3",
            "--scenario",
            "nominal",
            "--support",
            "2",
            "--json",
            "--quiet",
            "--out",
            &out,
        ]);
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        v["out_of_box_fraction"].as_f64().unwrap()
    };
    let (inside_race, inside_track) = (out_of_box(&race), out_of_box(&track));
    assert!(inside_race < inside_track, "out of the box: racing {inside_race}, tracking {inside_track}");
    // a library whose specialists were trained on different boxes is refused by name
    let path = Path::new(&race).join("specialist_1/manifest.json");
    let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m["data"].as_object_mut().unwrap().remove("operating_box");
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--tier",
        "3a",
        "--library",
        &race,
        "--duration",
        "3",
        "--scenario",
        "nominal",
        "--quiet",
        "--out",
        &s(&root.join("sim")),
    ]);
    assert!(!ok && err.contains("library.json") && err.contains("specialist 1"), "{err}");
    let (ok, _, err) = build(&["--out", &s(&root.join("bad")), "--operating-box", "wide"]);
    assert!(!ok && err.contains("--operating-box") && err.contains("racing"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn the_network_width_is_a_build_setting_recorded_in_the_manifests() {
    let root = std::env::temp_dir().join(format!("glassbox_hidden_test_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let out = root.join("lib");
    let out_s = out.to_str().unwrap();
    let build = |hidden: &str| quick_build(&["--protocol", "adam", "--hidden", hidden, "--out", out_s]);
    // bad widths name the flag, before anything is written
    for (bad, why) in [("0,8", "none empty"), ("8,x", "not a layer width"), ("5000", "at most 4096")] {
        let (ok, _, err) = build(bad);
        assert!(!ok && err.contains("--hidden") && err.contains(why), "{bad}: {err}");
        assert!(!out.exists(), "nothing written for --hidden {bad}");
    }
    let (ok, _, err) = build("12,12");
    assert!(ok, "{err}");
    for k in 0..2 {
        let text = std::fs::read_to_string(out.join(format!("specialist_{k}/manifest.json"))).unwrap();
        let m: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(m["training"]["hidden"], serde_json::json!([12, 12]), "{m}");
    }
    // the ensemble runs on it (its graphs from the stored sizes); the default support of 3 fits
    // the 2-specialist library, a support given above its size is refused
    let sim = root.join("sim");
    let run = |extra: &[&str]| {
        let mut args =
            vec!["simulate", "--tier", "3a", "--library", out_s, "--duration", "2", "--shift-at", "1.5"];
        args.extend_from_slice(&["--no-timings", "--out", sim.to_str().unwrap()]);
        args.extend_from_slice(extra);
        glassbox(&args)
    };
    let (ok, _, err) = run(&[]);
    assert!(ok, "{err}");
    let (ok, _, err) = run(&["--support", "3"]);
    assert!(!ok && err.contains("--support") && err.contains("1..=2"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

/// `library extend` from a run beyond the library (mu 0.35, built-in track, tier 3b): the new
/// library holds the shipped specialists (same hashes) and one more, labelled near mu 0.35 and
/// recording its drive; the same condition driven with it is no longer flagged. Degenerate
/// requests are refused by name, and nothing is written.
#[test]
fn extend_learns_the_regime_of_a_drive() {
    let tmp = std::env::temp_dir().join(format!("glassbox_extend_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid");
    let run = tmp.join("run");
    let drive_for = |lib: &Path, out: &Path, duration: &str| {
        glassbox(&[
            "simulate",
            "--tier",
            "3b",
            "--scenario",
            "mu=0.35",
            "--shift-at",
            "1.5",
            "--duration",
            duration,
            "--solver",
            "rti",
            "--no-timings",
            "--library",
            lib.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let drive = |lib: &Path, out: &Path| drive_for(lib, out, "10");
    let (ok, stdout, err) = drive(&models, &run);
    assert!(ok, "{stdout}\n{err}");
    assert!(stdout.contains("unexplained_from_s"), "{stdout}");
    let lib = tmp.join("lib");
    let (ok, stdout, err) = glassbox(&[
        "library",
        "extend",
        "--from",
        run.to_str().unwrap(),
        "--out",
        lib.to_str().unwrap(),
        "--quick",
        "--json",
    ]);
    assert!(ok, "{stdout}\n{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("JSON");
    let mu = v["report"]["regime"]["mu"].as_f64().unwrap();
    assert!((mu - 0.35).abs() < 0.05, "labelled mu {mu}");
    let r = &v["report"];
    assert!(r["held_out_rmse_new"].as_f64() < r["held_out_rmse_hull"].as_f64());
    let (old, new) = (hashes(&models), hashes(&lib));
    assert_eq!(new.len(), old.len() + 1);
    assert_eq!(new[..old.len()], old[..], "the library's own specialists are copied as they are");
    let manifest = std::fs::read_to_string(lib.join("specialist_8/manifest.json")).unwrap();
    assert!(manifest.contains("\"drive\"") && manifest.contains("samples_hash"), "{manifest}");
    // the same condition with the grown library: explained
    let second = tmp.join("second");
    let (ok, stdout, err) = drive(&lib, &second);
    assert!(ok, "{stdout}\n{err}");
    assert!(!stdout.contains("unexplained_from_s"), "{stdout}");
    // refused: a run that never flagged, an existing folder, too few transitions; nothing written
    let nominal = tmp.join("nominal");
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--tier",
        "1",
        "--scenario",
        "nominal",
        "--duration",
        "3",
        "--shift-at",
        "1.5",
        "--solver",
        "rti",
        "--out",
        nominal.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    for (from, out, names) in
        [(&nominal, tmp.join("a"), "nothing to learn"), (&run, lib.clone(), "a new folder")]
    {
        let (ok, _, err) = glassbox(&[
            "library",
            "extend",
            "--from",
            from.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quick",
        ]);
        assert!(!ok && err.contains(names), "{err}");
    }
    assert!(!tmp.join("a").exists());
    // flagged from the first corner after the shift (4.06 s), a hundred transitions
    let short = tmp.join("short");
    let (ok, _, err) = glassbox(&[
        "simulate",
        "--tier",
        "3b",
        "--scenario",
        "mu=0.35",
        "--shift-at",
        "1.5",
        "--duration",
        "6",
        "--solver",
        "rti",
        "--no-timings",
        "--out",
        short.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let (ok, _, err) = glassbox(&[
        "library",
        "extend",
        "--from",
        short.to_str().unwrap(),
        "--out",
        tmp.join("b").to_str().unwrap(),
        "--quick",
    ]);
    assert!(!ok && err.contains("drive.transitions"), "{err}");
    assert!(!tmp.join("b").exists());
    // a log at twice the Governor's sample time (every other row of the run after its shift):
    // learned, with a warning that names both sample times
    let long = tmp.join("long");
    let (ok, stdout, err) = drive_for(&models, &long, "22");
    assert!(ok, "{stdout}\n{err}");
    let text = std::fs::read_to_string(long.join("samples.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let cols: Vec<usize> = ["t", "x", "y", "psi", "vx", "vy", "omega", "D", "delta"]
        .iter()
        .map(|c| header.iter().position(|h| h == c).unwrap())
        .collect();
    let mut log = String::from("t,x,y,psi,vx,vy,omega,D,delta\n");
    for (k, line) in lines.enumerate().filter(|(k, _)| k % 2 == 0) {
        let f: Vec<&str> = line.split(',').collect();
        if k >= 100 {
            log += &cols.iter().map(|c| f[*c]).collect::<Vec<_>>().join(",");
            log += "\n";
        }
    }
    let log_path = tmp.join("log.csv");
    std::fs::write(&log_path, log).unwrap();
    let (ok, _, err) = glassbox(&[
        "library",
        "extend",
        "--from",
        log_path.to_str().unwrap(),
        "--library",
        models.to_str().unwrap(),
        "--out",
        tmp.join("c").to_str().unwrap(),
        "--quick",
    ]);
    assert!(ok, "{err}");
    assert!(err.contains("sample time is 0.04 s, not the 0.02 s of the Governor"), "{err}");
    let _ = std::fs::remove_dir_all(&tmp);
}
