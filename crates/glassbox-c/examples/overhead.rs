//! The C interface's cost per sample: the same controller driven through `gb_controller_step` and
//! `gb_controller_prepare` (the path a C program takes: handle lookup, lock, panic guard,
//! conversions) and through `Driver::step` directly, in one process, on the same trajectory (the
//! two loops are bit-identical, so sample k is the same solve in both). Prints JSON: per-sample
//! medians, min and max in microseconds, the paired overhead (C minus Rust, sample by sample), and
//! the ratio.
//!
//!     cargo run --release -p glassbox-c --example overhead [-- SETTINGS_JSON [ROUNDS]]

use glassbox::experiments::scenario::controller_config;
use glassbox_c::{
    gb_controller_new, gb_controller_prepare, gb_controller_step_with, GbCode, GbHandle, GbReport,
};
use std::ffi::CString;
use std::time::Instant;

fn stats(mut v: Vec<f64>) -> serde_json::Value {
    v.sort_by(f64::total_cmp);
    let m = v[v.len() / 2];
    serde_json::json!({ "median": m, "min": v[0], "max": v[v.len() - 1], "samples": v.len() })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let settings = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| r#"{"tier": "3b", "scenario": "wet", "solver": "rti"}"#.into());
    let rounds: usize = args.get(2).and_then(|r| r.parse().ok()).unwrap_or(3);
    let (spec, initial) = controller_config(&settings, None).expect("settings");
    let p = spec.prepare(&[spec.controller]).expect("prepare");
    let initial = initial.or_else(|| {
        spec.controller
            .uses_ensemble()
            .then(|| p.experiment.nominal_weights(&p.settings, &p.track).expect("warm-up"))
    });
    let steps = (p.settings.duration / 0.02).round() as usize;
    // the recorded weights, so that both controllers start alike without a warm-up each
    let text = serde_json::to_string(&serde_json::json!({
        "version": 1,
        "runs": [{"name": "bench", "samples": "", "summary": "", "spec": p.spec, "initial_weights": initial}]
    }))
    .unwrap();
    let c_text = CString::new(text.clone()).unwrap();
    let (mut rust_us, mut c_us, mut paired) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rounds {
        // the Rust call
        let (spec_r, init_r) = controller_config(&text, None).unwrap();
        let pr = spec_r.prepare(&[spec_r.controller]).unwrap();
        let mut driver = pr.controller(init_r.as_deref()).unwrap();
        let mut plant = pr.plant(&driver);
        let mut times_r = Vec::with_capacity(steps);
        for _ in 0..steps {
            let m = plant.measure();
            let t = plant.time();
            let t0 = Instant::now();
            let d = driver.step_with(t, &pr.track, &m.controller, &m.governor);
            driver.prepare();
            times_r.push(t0.elapsed().as_secs_f64() * 1e6);
            if d.solved {
                plant.actuate(&d.command.u, d.latency_s);
            }
            plant.advance();
        }
        // the C call, on the same trajectory
        let mut h: GbHandle = 0;
        // SAFETY: a NUL-terminated string and a writable handle.
        assert_eq!(unsafe { gb_controller_new(c_text.as_ptr(), std::ptr::null(), &mut h) }, GbCode::Ok);
        let mut plant = pr.plant(&driver);
        let mut r = std::mem::MaybeUninit::<GbReport>::uninit();
        for k in 0..steps {
            let m = plant.measure();
            let t = plant.time();
            let t0 = Instant::now();
            // SAFETY: 6 readable doubles each, a writable report.
            let code = unsafe {
                gb_controller_step_with(h, t, m.controller.as_ptr(), m.governor.as_ptr(), 6, r.as_mut_ptr())
            };
            gb_controller_prepare(h);
            let dt = t0.elapsed().as_secs_f64() * 1e6;
            assert!(matches!(code, GbCode::Ok | GbCode::Fallback));
            // SAFETY: written by the step.
            let rep = unsafe { r.assume_init() };
            if rep.solved {
                plant.actuate(&rep.u, rep.latency_s);
            }
            plant.advance();
            c_us.push(dt);
            paired.push(dt - times_r[k]);
        }
        glassbox_c::gb_controller_free(h);
        rust_us.extend(times_r);
    }
    let (r, c) = (stats(rust_us), stats(c_us));
    let ratio = c["median"].as_f64().unwrap() / r["median"].as_f64().unwrap();
    let out = serde_json::json!({
        "benchmark": "controller step + prepare per sample, C ABI against the Rust call",
        "settings": serde_json::from_str::<serde_json::Value>(&settings).unwrap(),
        "rounds": rounds,
        "rust_us": r,
        "c_us": c,
        "c_minus_rust_us": stats(paired),
        "ratio_c_to_rust": ratio,
    });
    println!("{}", serde_json::to_string_pretty(&out).unwrap());
}
