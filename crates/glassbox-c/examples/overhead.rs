//! The C interface's cost per sample: the same controller driven through `gb_controller_step` and
//! `gb_controller_prepare` (the path a C program takes: handle lookup, lock, panic guard,
//! conversions) and through `Driver::step` directly, in one process: two identical controllers in
//! lockstep on one plant, so that sample k is the same solve in both (checked), the order of the
//! two calls alternating from sample to sample. Prints JSON: per-sample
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
    let (mut rust_us, mut c_us) = (Vec::new(), Vec::new());
    // C minus Rust at the samples where the Rust call went first, and where the C call did
    let (mut rust_first, mut c_first) = (Vec::new(), Vec::new());
    let mut boundary_ns = Vec::new();
    for _ in 0..rounds {
        // two identical controllers in lockstep on one plant: the Rust call and the C call see the
        // same measurement and compute the same command; which goes first alternates
        let (spec_r, init_r) = controller_config(&text, None).unwrap();
        let pr = spec_r.prepare(&[spec_r.controller]).unwrap();
        let mut driver = pr.controller(init_r.as_deref()).unwrap();
        let mut plant = pr.plant(&driver);
        let mut h: GbHandle = 0;
        // SAFETY: a NUL-terminated string and a writable handle.
        assert_eq!(unsafe { gb_controller_new(c_text.as_ptr(), std::ptr::null(), &mut h) }, GbCode::Ok);
        let mut r = std::mem::MaybeUninit::<GbReport>::uninit();
        for k in 0..steps {
            let m = plant.measure();
            let t = plant.time();
            let mut rust = || {
                let t0 = Instant::now();
                let d = driver.step_with(t, &pr.track, &m.controller, &m.governor);
                driver.prepare();
                (t0.elapsed().as_secs_f64() * 1e6, d)
            };
            let mut c = || {
                let t0 = Instant::now();
                // SAFETY: 6 readable doubles each, a writable report.
                let code = unsafe {
                    gb_controller_step_with(
                        h,
                        t,
                        m.controller.as_ptr(),
                        m.governor.as_ptr(),
                        6,
                        r.as_mut_ptr(),
                    )
                };
                gb_controller_prepare(h);
                let dt = t0.elapsed().as_secs_f64() * 1e6;
                assert!(matches!(code, GbCode::Ok | GbCode::Fallback));
                // SAFETY: written by the step.
                (dt, unsafe { r.assume_init() })
            };
            let ((tr, d), (tc, rep)) = if k % 2 == 0 {
                let a = rust();
                (a, c())
            } else {
                let b = c();
                (rust(), b)
            };
            assert_eq!(d.command.u, rep.u, "the two controllers agree at sample {k}");
            if d.solved {
                plant.actuate(&d.command.u, d.latency_s);
            }
            plant.advance();
            rust_us.push(tr);
            c_us.push(tc);
            if k % 2 == 0 {
                rust_first.push(tc - tr)
            } else {
                c_first.push(tc - tr)
            }
        }
        // the boundary's own cost per call: a call that does no work behind it (the weights
        // copied out: handle lookup, lock, panic guard) against the same copy in Rust
        let mut w = [0.0; 64];
        let mut n = 0usize;
        for _ in 0..1000 {
            let t0 = Instant::now();
            // SAFETY: 64 writable doubles and a writable length.
            unsafe { glassbox_c::gb_controller_weights(h, w.as_mut_ptr(), w.len(), &mut n) };
            let c_ns = t0.elapsed().as_secs_f64() * 1e9;
            let t0 = Instant::now();
            let k = driver.weights().len();
            w[..k].copy_from_slice(driver.weights());
            std::hint::black_box(&w);
            boundary_ns.push(c_ns - t0.elapsed().as_secs_f64() * 1e9);
        }
        glassbox_c::gb_controller_free(h);
    }
    let (r, c) = (stats(rust_us), stats(c_us));
    let (rf, cf) = (stats(rust_first), stats(c_first));
    // the order effect (the second call finds the caches warm) cancels in the mean of the two
    let overhead = 0.5 * (rf["median"].as_f64().unwrap() + cf["median"].as_f64().unwrap());
    let ratio = c["median"].as_f64().unwrap() / r["median"].as_f64().unwrap();
    let out = serde_json::json!({
        "benchmark": "controller step + prepare per sample, C ABI against the Rust call",
        "settings": serde_json::from_str::<serde_json::Value>(&settings).unwrap(),
        "rounds": rounds,
        "rust_us": r,
        "c_us": c,
        "c_minus_rust_us_rust_called_first": rf,
        "c_minus_rust_us_c_called_first": cf,
        "c_overhead_us": overhead,
        "boundary_call_ns": stats(boundary_ns),
        "ratio_c_to_rust": ratio,
    });
    println!("{}", serde_json::to_string_pretty(&out).unwrap());
}
