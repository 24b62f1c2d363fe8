use super::*;
use std::path::PathBuf;

/// Circular distance of two arc lengths on a loop of length `l`.
fn circ(a: f64, b: f64, l: f64) -> f64 {
    let d = (a - b).rem_euclid(l);
    d.min(l - d)
}

#[path = "../../tests/support/data.rs"]
mod support;
use support::data_dir;

fn check_projection_inverts_parametrisation(track: &Track) {
    let l = track.length();
    let mut samples: Vec<f64> = (0..997).map(|k| l * k as f64 / 997.0).collect();
    samples.extend([0.0, 1e-12, 1e-7, l - 1e-7, l - 1e-12, 0.5 * l]);
    for &s in &samples {
        let p = track.position(s);
        let global = track.project(p, None);
        assert!(circ(global.s, s, l) < 1e-9, "{}: s={s} projected to {}", track.name(), global.s);
        assert!(global.lateral.abs() < 1e-9);
        // warm started from a guess on the other side of the seam
        let warm = track.project(p, Some(s + 0.03));
        assert!(circ(warm.s, s, l) < 1e-9, "warm: s={s} projected to {}", warm.s);
        assert!((0.0..l).contains(&warm.s));
        // laterally offset points project back to the same s with the offset as cross-track error
        let d = track.centre().eval(s).1;
        let nrm = d[0].hypot(d[1]);
        let n = [-d[1] / nrm, d[0] / nrm];
        for off in [-0.08, 0.08] {
            let q = [p[0] + off * n[0], p[1] + off * n[1]];
            let pr = track.project(q, Some(s - 0.02));
            assert!(circ(pr.s, s, l) < 1e-9, "offset {off}: s={s} projected to {}", pr.s);
            assert!((pr.lateral - off).abs() < 1e-9, "lateral {} vs {off}", pr.lateral);
        }
    }
}

fn check_reference_advances(track: &Track) {
    let (v, ts, h) = (1.5, 0.02, 15);
    let l = track.length();
    for s0 in [0.0, 0.37 * l, l - 0.1] {
        let r = track.reference(s0, v, ts, h);
        assert_eq!(r.len(), h);
        let mut prev = track.position(s0);
        for (k, p) in r.iter().enumerate() {
            let expect = s0 + (k + 1) as f64 * v * ts;
            let s = track.project(*p, Some(expect)).s;
            assert!(circ(s, expect, l) < 1e-9, "k={k}: {s} vs {expect}");
            // the chord is the arc for these small steps, up to curvature and spline-speed effects
            let chord = (p[0] - prev[0]).hypot(p[1] - prev[1]);
            assert!((chord - v * ts).abs() < 2e-4, "chord {chord}");
            prev = *p;
        }
    }
}

#[test]
fn builtin_circuit_figures() {
    let t = Track::builtin();
    assert_eq!(t.crossing(), None);
    let info = t.info();
    assert!((info.length_m - 17.85).abs() < 0.02, "length {}", info.length_m);
    assert!((info.width_m.unwrap() - 0.37).abs() < 1e-12);
    assert_eq!(info.direction, Direction::CounterClockwise);
    assert!((info.min_radius_m - 0.2).abs() < 0.005, "min radius {}", info.min_radius_m);
    // the loop closes smoothly: heading continuous across the seam
    let dh = (t.heading(t.length() - 1e-6) - t.heading(1e-6)).rem_euclid(2.0 * std::f64::consts::PI);
    assert!(dh.min(2.0 * std::f64::consts::PI - dh) < 1e-4);
    // parts more than 1 m apart along the track are further apart than the width: no overlap
    let n = 600;
    let p: Vec<[f64; 2]> = (0..n).map(|k| t.position(t.length() * k as f64 / n as f64)).collect();
    for i in 0..n {
        for j in i + 1..n {
            let along = circ(i as f64, j as f64, n as f64) * t.length() / n as f64;
            if along > 1.0 {
                let d = (p[i][0] - p[j][0]).hypot(p[i][1] - p[j][1]);
                assert!(d > 0.37, "centre points {i} and {j} are {d} m apart");
            }
        }
    }
    // the 0.5 m arc after the first straight
    let k = t.curvature(3.8 + 0.125 * std::f64::consts::PI);
    assert!((k - 2.0).abs() < 0.05, "curvature {k}");
}

#[test]
fn spline_speed_is_unit() {
    let t = Track::builtin();
    for k in 0..5000 {
        let d = t.centre().eval(t.length() * k as f64 / 5000.0).1;
        assert!((d[0].hypot(d[1]) - 1.0).abs() < 1e-3);
    }
}

#[test]
fn builtin_projection_inverts_parametrisation() {
    check_projection_inverts_parametrisation(&Track::builtin());
}

#[test]
fn builtin_reference_advances_by_v_ref_ts() {
    check_reference_advances(&Track::builtin());
}

#[test]
fn ethz_track_figures_and_projection() {
    let Some(dir) = data_dir() else { return };
    let t = Track::load(dir.join("ethz").to_str().unwrap()).unwrap();
    let info = t.info();
    assert_eq!(t.crossing(), None, "the ETHZ borders are a simple loop");
    assert_eq!(info.points, 666);
    assert!((info.length_m - 17.84).abs() <= 0.01, "length {}", info.length_m);
    assert!((info.width_m.unwrap() - 0.37).abs() < 0.005, "width {:?}", info.width_m);
    assert_eq!(info.direction, Direction::CounterClockwise);
    assert!((0.17..0.21).contains(&info.min_radius_m), "min radius {}", info.min_radius_m);
    assert!((t.position(0.0)[0] + 0.84574).abs() < 1e-12);
    check_projection_inverts_parametrisation(&t);
    check_reference_advances(&t);
    let scaled = t.scaled(4.3);
    assert!((scaled.length() - 4.3 * t.length()).abs() < 1e-6 * scaled.length());
}

// ---- bad input -------------------------------------------------------------------------------

fn temp_file(name: &str, contents: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("glassbox-track-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, contents).unwrap();
    p
}

fn load_err(name: &str, contents: &str) -> String {
    let p = temp_file(name, contents);
    let e = Track::load(p.to_str().unwrap()).unwrap_err().to_string();
    assert!(e.contains(p.to_str().unwrap()), "error does not name the file: {e}");
    e
}

#[test]
fn malformed_tracks_are_rejected_with_positions() {
    let e = load_err("a.csv", "x,y\n0,0\n1,0\n1,abc\n0,1\n");
    assert!(e.contains(":4:2:") && e.contains("abc"), "{e}");
    let e = load_err("b.csv", "0,0\n1,0,0.3\n1,1\n0,1\n");
    assert!(e.contains(":2:") && e.contains("fields"), "{e}");
    let e = load_err("c.csv", "0,0\n1,0\n1,1\n");
    assert!(e.contains("3 points") && e.contains("at least 4"), "{e}");
    let e = load_err("d.csv", "0,0\n1,0\nNaN,1\n0,1\n");
    assert!(e.contains(":3:1:") && e.contains("not finite"), "{e}");
    let e = load_err("e.csv", "0,0\n1,0\n1,0\n1,1\n0,1\n");
    assert!(e.contains("point 3 repeats point 2"), "{e}");
    let e = load_err("f_center.txt", "0,1,1,0\n0,0,1\n");
    assert!(e.contains(":2:") && e.contains("3 values"), "{e}");
    let e = load_err("g_center.txt", "0,1,x,0\n0,0,1,1\n");
    assert!(e.contains(":1:3:"), "{e}");
    let e = load_err("h_center.txt", "0,1,1,1,0\n0,0,0,1,1\n");
    assert!(e.contains(":1:3:") && e.contains("repeats"), "{e}");
    let e = load_err("i_center.txt", "0,1,1,0\n0,0,inf,1\n");
    assert!(e.contains(":2:3:") && e.contains("not finite"), "{e}");
    let e = load_err("j.txt", "0,0\n");
    assert!(e.contains("unknown track format"), "{e}");
    // a centre line that doubles back on itself encloses no area
    let e = load_err("k.csv", "0,0\n1,0\n2,0\n3,0\n");
    assert!(e.contains("degenerate centre line"), "{e}");
    // three quarters of a circle: open, unless the file closes it itself
    let arc: String = (0..=30)
        .map(|k| {
            let t = 1.5 * std::f64::consts::PI * k as f64 / 30.0;
            format!("{},{}\n", t.cos(), t.sin())
        })
        .collect();
    let e = load_err("l.csv", &arc);
    assert!(e.contains("centre line is open") && e.contains("times the widest spacing"), "{e}");
    let dir = std::env::temp_dir().join(format!("glassbox_closed_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let closed = dir.join("m.csv");
    std::fs::write(&closed, format!("{arc}1,0\n")).unwrap();
    assert!(Track::load(closed.to_str().unwrap()).is_ok(), "explicitly closed");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_track_folder_with_one_border_is_refused() {
    let dir = std::env::temp_dir().join(format!("glassbox_one_border_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("t_center.txt"), "0,1,1,0\n0,0,1,1\n").unwrap();
    std::fs::write(dir.join("t_inner.txt"), "0.1,0.9,0.9,0.1\n0.1,0.1,0.9,0.9\n").unwrap();
    let e = Track::load(dir.to_str().unwrap()).unwrap_err().to_string();
    assert!(e.contains("t_outer.txt") && e.contains("missing"), "{e}");
    // without either border it loads, and has no width
    std::fs::remove_file(dir.join("t_inner.txt")).unwrap();
    assert_eq!(Track::load(dir.to_str().unwrap()).unwrap().width(), None);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn csv_tracks_load_with_and_without_width() {
    let n = 40;
    let mut plain = String::from("x,y\n");
    let mut wide = String::new();
    for k in 0..=n {
        // an explicitly closed circle: the last row copies the first and is dropped
        let a = 2.0 * std::f64::consts::PI * (k % n) as f64 / n as f64;
        plain += &format!("{},{}\n", a.cos(), a.sin());
        wide += &format!("{},{},0.3\n", a.cos(), a.sin());
    }
    let t = Track::load(temp_file("circle.csv", &plain).to_str().unwrap()).unwrap();
    assert_eq!(t.points().len(), n);
    assert!((t.length() - 2.0 * std::f64::consts::PI).abs() < 1e-4);
    assert!(t.width().is_none());
    let w = Track::load(temp_file("wide.csv", &wide).to_str().unwrap()).unwrap();
    assert!((w.width().unwrap() - 0.3).abs() < 1e-12);
    assert_eq!(w.borders().unwrap()[0].len(), n);
}
