//! The controller in closed loop: it drives the car around the track, falls back to the previous
//! plan on a failed solve, rejects non-finite measurements, and reports an infeasible QP.

use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::qp::clarabel::ClarabelQp;
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::qp::{QpSolver, QpStatus};
use glassbox::control::solver::{Params, SolveStatus};
use glassbox::control::sqp::{Sqp, SqpSettings};
use glassbox::simulation::{self, start_state, SimConfig};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Integrator, Regime};

/// The controller with the default (Riccati) QP backend.
fn controller(settings: SqpSettings) -> Controller<Sqp<RiccatiQp>> {
    controller_with(settings, RiccatiQp::default())
}

fn controller_with<Q: QpSolver>(settings: SqpSettings, qp: Q) -> Controller<Sqp<Q>> {
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    let sqp = Sqp::new(&ocp, settings, qp).unwrap();
    Controller::new(ocp, sqp, MpcSettings::default())
}

#[path = "support/data.rs"]
mod support;

const NOMINAL: [f64; 3] = [1.0, 1.0, 1.0];

/// 13 s of closed loop with RTI on `track`, from 0.75 m/s.
fn lap(track: &Track) -> simulation::Run {
    lap_with(track, controller(SqpSettings::rti()))
}

fn lap_with<Q: QpSolver>(track: &Track, ctrl: Controller<Sqp<Q>>) -> simulation::Run {
    let cfg = SimConfig::steady(CarParams::orca(), Regime::NOMINAL, 13.0, 0.75);
    simulation::run(&cfg, track, &mut glassbox::driver::Driver::physics(ctrl, Regime::NOMINAL), |_| {})
}

#[test]
fn rti_drives_a_lap_of_the_builtin_track() {
    let run = lap(&Track::builtin());
    let s = &run.summary;
    assert_eq!(s.failures, 0);
    assert_eq!(s.fallbacks, 0);
    assert!(s.laps >= 1.0, "laps {}", s.laps);
    assert!(s.rmse.position < 0.05, "cross-track rmse {}", s.rmse.position);
    // the car stays on the track (0.37 m wide)
    let worst = run.samples.iter().map(|m| m.cross_track.abs()).fold(0.0, f64::max);
    assert!(worst < 0.185, "left the track: {worst} m");
}

/// The converged SQP (exact Hessian, second-order corrections) solves every sample of a lap,
/// hairpins included.
#[test]
fn sqp_solves_every_sample_of_a_lap() {
    let run = lap_with(&Track::builtin(), controller(SqpSettings::default()));
    let s = &run.summary;
    assert_eq!(s.failures, 0, "iterations {:?}", s.iterations);
    assert_eq!(s.fallbacks, 0);
    assert!(s.laps >= 1.0, "laps {}", s.laps);
    assert!(s.iterations.max < 30.0);
}

#[test]
fn rti_with_clarabel_qps_drives_a_lap_like_with_riccati() {
    let track = Track::builtin();
    let a = lap(&track).summary;
    let b = lap_with(&track, controller_with(SqpSettings::rti(), ClarabelQp::default())).summary;
    assert_eq!(b.failures, 0);
    assert!(b.laps >= 1.0);
    // the same controller up to the QP backends' tolerances (and the Hessian: Clarabel's QPs are
    // Gauss-Newton, Riccati's carry the dynamics' curvature)
    assert!((a.rmse.position - b.rmse.position).abs() < 5e-3, "{:?} vs {:?}", a.rmse, b.rmse);
}

#[test]
fn injected_failure_falls_back_to_the_previous_plan() {
    let track = Track::builtin();
    let mut ctrl = controller(SqpSettings::rti());
    let mut x = start_state(&track, 1.0);
    let car = CarParams::orca();
    let mut planned = None;
    for k in 0..30 {
        if k == 20 {
            ctrl.inject_failure = true;
        }
        let rep = ctrl.step(&track, &x, &NOMINAL);
        if k == 19 {
            planned = Some(ctrl.sqp.plan().1.to_vec()); // the plan after the shift: u_1, u_2, ...
        }
        if k == 20 {
            assert!(rep.fallback);
            assert_eq!(rep.status, SolveStatus::QpFailure);
            let p = planned.clone().unwrap();
            // sample 19's plan was shifted by one: its first entry is the input for sample 20
            assert_eq!(rep.u, [p[0], p[1]]);
        } else {
            assert!(!rep.fallback, "sample {k}");
        }
        x = Integrator::Rkf45.step(
            |s| glassbox::vehicle::derivative(&car, &Regime::NOMINAL, s, &rep.u),
            &x,
            0.02,
        );
    }
}

#[test]
fn non_finite_measurement_is_rejected_and_the_car_keeps_driving() {
    let track = Track::builtin();
    let mut ctrl = controller(SqpSettings::rti());
    let x = start_state(&track, 1.0);
    let first = ctrl.step(&track, &x, &NOMINAL);
    assert_eq!(first.status, SolveStatus::Solved);
    let mut bad = x;
    bad[3] = f64::NAN;
    let rep = ctrl.step(&track, &bad, &NOMINAL);
    assert_eq!(rep.status, SolveStatus::InvalidInput);
    assert!(rep.fallback);
    assert!(rep.u.iter().all(|v| v.is_finite()));
    let mut inf = x;
    inf[0] = f64::INFINITY;
    assert_eq!(ctrl.step(&track, &inf, &NOMINAL).status, SolveStatus::InvalidInput);
    // a good measurement afterwards is solved again
    assert_eq!(ctrl.step(&track, &x, &NOMINAL).status, SolveStatus::Solved);
}

#[test]
fn previous_input_beyond_the_rate_limit_makes_the_qp_infeasible() {
    infeasible_rate_limit(ClarabelQp::default());
    infeasible_rate_limit(RiccatiQp::default());
}

fn infeasible_rate_limit<Q: QpSolver>(qp: Q) {
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    let mut sqp = Sqp::new(&ocp, SqpSettings::default(), qp).unwrap();
    let track = Track::builtin();
    let x0 = start_state(&track, 1.0);
    let reference = track.reference(0.0, 1.5, 0.02, 15);
    // |delta_0 - delta_prev| <= 0.1 and |delta_0| <= 0.35 cannot both hold for delta_prev = 0.6
    let info =
        sqp.solve(&ocp, &Params { x0: &x0, u_prev: &[0.5, 0.6], reference: &reference, model: &NOMINAL });
    assert_eq!(info.status, SolveStatus::QpFailure, "{}", sqp.qp_name());
    assert_eq!(info.qp_status, QpStatus::Infeasible, "{}", sqp.qp_name());
    // within the limit it solves
    sqp.reset();
    let info =
        sqp.solve(&ocp, &Params { x0: &x0, u_prev: &[0.5, 0.3], reference: &reference, model: &NOMINAL });
    assert_ne!(info.status, SolveStatus::QpFailure);
    assert!(info.status == SolveStatus::Solved || info.status == SolveStatus::MaxIterations);
}

#[test]
fn ethz_lap_with_rti() {
    let Some(dir) = support::data_dir() else { return };
    let track = Track::load(std::path::Path::new(&dir).join("ethz").to_str().unwrap()).unwrap();
    let run = lap(&track);
    assert_eq!(run.summary.failures, 0);
    assert!(run.summary.laps >= 1.0, "laps {}", run.summary.laps);
    assert!(run.summary.rmse.position < 0.06, "{}", run.summary.rmse.position);
}
