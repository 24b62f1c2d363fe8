//! Drive the built-in circuit with the adaptive white-box ensemble NMPC through the library API:
//! a dry lap, then the track turns wet (friction 1 -> 0.5) and the Governor re-blends the 8
//! hybrid specialists from the measured transitions. The loop is a car's: the plant here is
//! the ground-truth model, integrated by hand; the controller is the [`Driver`] that `glassbox
//! simulate` drives (same estimator, Governor, solver and fallback).
//!
//!     cargo run --release -p glassbox --example adaptive_lap

use glassbox::prelude::*;

fn main() -> glassbox::Result<()> {
    let car = CarParams::orca();
    let track = Track::builtin();
    let library = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid");
    let set = load_tier(&car, Tier::Hybrid, &library)?;
    let ocp = Ocp::ensemble(car.clone(), &set.refs(), OcpSettings::default())?;
    let solver = Sqp::new(&ocp, SqpSettings::rti(), RiccatiQp::default())?;
    let governor = Adaptation::for_ocp(&ocp, &car)?;
    let mpc = AdaptiveMpc::new(Controller::new(ocp, solver, MpcSettings { v_ref: 1.0 }), governor)?;
    let mut driver = Driver::new(Law::Adaptive(Box::new(mpc)), DriverSettings::default())?;

    let (ts, lap_s) = (0.02, track.length() / 1.0);
    let mut x = start_state(&track, 1.0);
    // per lap: squared cross-track error, samples, worst
    let mut laps = [(0.0, 0, 0.0_f64); 2];
    for k in 0..(2.0 * lap_s / ts) as usize {
        let t = k as f64 * ts;
        let regime = if t < lap_s { Regime::NOMINAL } else { Regime::WET };
        // the critical path: estimator, Governor feedback, weights injected, RTI solve
        let report = driver.step(t, &track, &x);
        let u = report.command.u;
        // the command goes to the car; the preparation runs while it moves
        driver.prepare();
        x = Integrator::Rkf45.step(|s| vehicle::derivative(&car, &regime, s, &u), &x, ts);
        let lap = &mut laps[usize::from(regime == Regime::WET)];
        lap.0 += report.command.cross_track.powi(2);
        lap.1 += 1;
        lap.2 = lap.2.max(report.command.cross_track.abs());
    }
    for (name, (sq, n, worst)) in ["dry lap", "wet lap"].iter().zip(laps) {
        println!("{name}: cross-track RMSE {:.4} m, max {:.3} m", (sq / n as f64).sqrt(), worst);
    }
    let w = driver.weights();
    let mu: f64 = w.iter().zip(&set.regimes).map(|(w, r)| w * r.mu).sum();
    println!("blend weights at the end: {:?}", w.iter().map(|w| (w * 1e3).round() / 1e3).collect::<Vec<_>>());
    println!("implied friction sum_i w_i mu_i = {mu:.3} (the plant's: 0.5)");
    Ok(())
}
