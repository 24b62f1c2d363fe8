//! Drive the built-in circuit with the adaptive white-box ensemble NMPC through the library API:
//! a dry lap, then the track turns wet (friction 1 -> 0.5) and the Governor re-blends the 8
//! hybrid specialists from the measured transitions.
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
    let mut mpc = AdaptiveMpc::new(Controller::new(ocp, solver, MpcSettings { v_ref: 1.0 }), governor)?;

    let (ts, lap_s) = (0.02, track.length() / 1.0);
    let mut x = start_state(&track, 1.0);
    let (mut sq_err, mut n, mut worst) = (0.0, 0, 0.0_f64);
    for k in 0..(2.0 * lap_s / ts) as usize {
        let regime = if k as f64 * ts < lap_s { Regime::NOMINAL } else { Regime::WET };
        let step = mpc.step(&track, &x); // Governor feedback, weights injected, RTI solve, preparation
        let u = step.report.u;
        x = Integrator::Rkf45.step(|s| vehicle::derivative(&car, &regime, s, &u), &x, ts);
        if regime == Regime::WET {
            sq_err += step.report.cross_track.powi(2);
            n += 1;
            worst = worst.max(step.report.cross_track.abs());
        }
    }
    let w = mpc.weights();
    let mu: f64 = w.iter().zip(&set.regimes).map(|(w, r)| w * r.mu).sum();
    println!("wet lap: cross-track RMSE {:.4} m, max {:.3} m", (sq_err / n as f64).sqrt(), worst);
    println!("blend weights at the end: {:?}", w.iter().map(|w| (w * 1e3).round() / 1e3).collect::<Vec<_>>());
    println!("implied friction sum_i w_i mu_i = {mu:.3} (the plant's: 0.5)");
    Ok(())
}
