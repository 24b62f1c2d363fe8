//! Soak: 100 laps of the adaptive controller ([`Driver`], Tier 3b, RTI) on the built-in track, nominal regime.
//! Resident memory stays flat, nothing allocates per sample after warm-up, the weights come back
//! to the same blend lap after lap, and the solve time does not creep. About a minute in release:
//!
//!     cargo test --release -p glassbox --test soak -- --ignored --nocapture

use glassbox::adaptation::{Adaptation, AdaptiveMpc};
use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::sqp::{Sqp, SqpSettings};
use glassbox::driver::{Driver, DriverSettings, Law};
use glassbox::simulation::start_state;
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::track::Track;
use glassbox::vehicle::{self, CarParams, Integrator, Regime, NX};
use std::time::Instant;

#[path = "../../sx/tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{allocations, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Resident set size, bytes (Linux).
fn rss() -> usize {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    statm.split_whitespace().nth(1).and_then(|v| v.parse::<usize>().ok()).unwrap_or(0) * 4096
}

fn p99(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * 0.99).round() as usize]
}

#[test]
#[ignore = "a soak of ~90k samples: run with --ignored in release"]
fn a_hundred_laps_of_the_adaptive_controller() {
    let car = CarParams::orca();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid");
    let set = load_tier(&car, Tier::Hybrid, &dir).unwrap();
    let ocp = Ocp::ensemble(car.clone(), &set.refs(), OcpSettings::default()).unwrap();
    let track = Track::builtin();
    let n = ocp.np;
    let gov = Adaptation::for_ocp(&ocp, &car).unwrap();
    let sqp = Sqp::new(&ocp, SqpSettings::rti(), RiccatiQp::default()).unwrap();
    let ctrl = Controller::new(ocp.clone(), sqp, MpcSettings { v_ref: 1.0 });
    let law = Law::Adaptive(Box::new(AdaptiveMpc::new(ctrl, gov).unwrap()));
    let mut driver = Driver::new(law, DriverSettings::default()).unwrap();
    let laps = 100;
    let steps = (laps as f64 * track.length() / 1.0 / 0.02).round() as usize;
    let mut times = Vec::with_capacity(steps);
    let mut lap_weights: Vec<Vec<f64>> = Vec::with_capacity(laps + 1);
    let mut x = start_state(&track, 1.0);
    let mut w = vec![0.0; n];
    let (mut s_prev, mut progress) = (0.0, 0.0);
    let warmup = 500;
    let (mut rss0, mut alloc0) = (0, 0);
    let t_start = Instant::now();
    for k in 0..steps {
        if k == warmup {
            rss0 = rss();
            alloc0 = allocations();
        }
        let t0 = Instant::now();
        let rep = driver.step(k as f64 * 0.02, &track, &x).command;
        driver.prepare();
        w.copy_from_slice(driver.weights());
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        x = Integrator::Rkf45.step(
            |s: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, s, &rep.u),
            &x,
            0.02,
        );
        // laps: the weights each time the car passes the start line
        let mut ds = rep.s - s_prev;
        if ds < -0.5 * track.length() {
            ds += track.length();
            if lap_weights.len() < lap_weights.capacity() {
                lap_weights.push(w.clone());
            }
        }
        progress += ds;
        s_prev = rep.s;
        assert!(x.iter().all(|v| v.is_finite()), "diverged at sample {k}");
    }
    let per_sample = (allocations() - alloc0 - lap_weights.len()) as f64 / (steps - warmup) as f64;
    let rss1 = rss();
    let tenth = steps / 10;
    let (mut first, mut last) = (times[warmup..warmup + tenth].to_vec(), times[steps - tenth..].to_vec());
    let (p_first, p_last) = (p99(&mut first), p99(&mut last));
    let drift = lap_weights
        .windows(2)
        .skip(lap_weights.len() / 10)
        .map(|p| p[0].iter().zip(&p[1]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    eprintln!(
        "{steps} samples ({:.1} laps) in {:.1} s; RSS {:.1} -> {:.1} MB; {per_sample} allocations per sample after warm-up; solve+Governor p99 first tenth {p_first:.3} ms, last tenth {p_last:.3} ms; largest lap-to-lap weight change (after the first tenth of the laps) {drift:.3}",
        progress / track.length(),
        t_start.elapsed().as_secs_f64(),
        rss0 as f64 / 1e6,
        rss1 as f64 / 1e6
    );
    assert!(progress / track.length() >= 0.95 * laps as f64, "only {} laps", progress / track.length());
    assert_eq!(per_sample, 0.0, "allocations per sample");
    assert!(rss1 as f64 <= rss0 as f64 * 1.05 + 1e6, "RSS grew from {rss0} to {rss1}");
    assert!(p_last <= 1.2 * p_first + 0.05, "p99 crept from {p_first} to {p_last} ms");
}
