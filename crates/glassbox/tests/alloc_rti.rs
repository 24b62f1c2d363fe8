//! Allocations in the control loop: a counting allocator around warm-started RTI and SQP solves.
//! With the Riccati QP backend nothing allocates. Clarabel allocates inside its `solve` (its
//! timers, once per QP); with it the QP backend is wrapped and its allocations counted apart:
//! everything else in a solve must allocate nothing.

use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::qp::clarabel::ClarabelQp;
use glassbox::control::qp::condensed::CondensedQp;
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::qp::{OcpQp, QpSolution, QpSolver, QpStatus};
use glassbox::control::solver::Params;
use glassbox::control::sqp::{Sqp, SqpSettings};
use glassbox::simulation::start_state;
use glassbox::track::Track;
use glassbox::vehicle::CarParams;
use std::cell::Cell;

#[path = "../../sx/tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{allocations, uncount, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

thread_local! {
    static IN_BACKEND: Cell<usize> = const { Cell::new(0) };
}

/// Clarabel, with the allocations it makes moved to their own counter.
struct Backend(ClarabelQp);

impl QpSolver for Backend {
    fn solve(&mut self, qp: &OcpQp, sol: &mut QpSolution) -> QpStatus {
        let before = allocations();
        let s = self.0.solve(qp, sol);
        let n = allocations() - before;
        uncount(n);
        IN_BACKEND.with(|c| c.set(c.get() + n));
        s
    }
    fn name(&self) -> &'static str {
        "clarabel (counted)"
    }
}

#[test]
fn warm_started_solves_do_not_allocate() {
    let track = Track::builtin();
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    let x0 = start_state(&track, 1.0);
    let reference = track.reference(0.0, 1.5, 0.02, 15);
    let model = [1.0, 1.0, 1.0];
    for settings in [SqpSettings::rti(), SqpSettings::default()] {
        let mut sqp = Sqp::new(&ocp, settings.clone(), Backend(ClarabelQp::default())).unwrap();
        let p = Params { x0: &x0, u_prev: &[0.5, 0.0], reference: &reference, model: &model };
        // the first solve builds the QP solver
        sqp.solve(&ocp, &p);
        sqp.shift(&ocp, &model);
        let before = allocations();
        IN_BACKEND.with(|c| c.set(0));
        for _ in 0..5 {
            sqp.solve(&ocp, &p);
            sqp.shift(&ocp, &model);
        }
        let n = allocations() - before;
        let backend = IN_BACKEND.with(Cell::get);
        eprintln!("{:?}: {n} allocations outside the QP backend in 5 warm-started solves ({backend} inside Clarabel)", settings.mode);
        assert_eq!(n, 0, "{:?} allocated {n} times", settings.mode);
    }
}

#[test]
fn warm_started_solves_with_the_riccati_qp_do_not_allocate_at_all() {
    no_allocation_with(RiccatiQp::default);
}

#[test]
fn warm_started_solves_with_the_condensed_qp_do_not_allocate_at_all() {
    no_allocation_with(CondensedQp::default);
    no_allocation_with(CondensedQp::active_set);
}

/// RTI, SQP and the advanced step with the QP backend `make` builds: no allocation per solve.
fn no_allocation_with<Q: glassbox::control::qp::QpSolver>(make: impl Fn() -> Q) {
    let track = Track::builtin();
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    let mut x0 = start_state(&track, 1.0);
    let reference = track.reference(0.0, 1.5, 0.02, 15);
    let model = [1.0, 1.0, 1.0];
    let advanced = SqpSettings { advanced_step: true, ..SqpSettings::rti() };
    for settings in [SqpSettings::rti(), SqpSettings::default(), advanced] {
        let mut sqp = Sqp::new(&ocp, settings.clone(), make()).unwrap();
        assert!(sqp.exact_hessian());
        let p = Params { x0: &x0, u_prev: &[0.5, 0.0], reference: &reference, model: &model };
        // the first solve sizes the QP workspace
        sqp.solve(&ocp, &p);
        sqp.shift(&ocp, &model);
        let before = allocations();
        let mut iterations = 0;
        for k in 0..5 {
            x0[3] = 1.0 + 0.01 * k as f64;
            let p = Params { x0: &x0, u_prev: &[0.5, 0.0], reference: &reference, model: &model };
            let info = sqp.solve(&ocp, &p);
            iterations += info.iterations;
            sqp.shift(&ocp, &model);
            // the advanced step's preparation (nothing for the others)
            sqp.prepare(&ocp, &model);
        }
        let n = allocations() - before;
        eprintln!("{:?}: {n} allocations in 5 warm-started solves ({iterations} iterations)", settings.mode);
        assert_eq!(n, 0, "{:?} allocated {n} times", settings.mode);
    }
}

/// The controller's sample ([`Driver::step`] and [`Driver::prepare`]: the estimator, the
/// Governor's update from the measured transition, the weights injected, the warm-started ensemble
/// solve from the (delay-compensated) estimate, the shift, the next preparation) allocates
/// nothing, for every control law, with RTI and with SQP, synchronous or under a latency, with
/// no estimator, the EKF or the joint filter.
#[test]
fn the_controllers_sample_does_not_allocate() {
    use glassbox::adaptation::governor::GovernorSettings;
    use glassbox::adaptation::{output_scales, Adaptation, AdaptiveMpc, GovernorStatus};
    use glassbox::control::controller::{Controller, MpcSettings};
    use glassbox::driver::{Driver, DriverSettings, Latency, Law, RealTime, Told};
    use glassbox::estimation::{EkfSettings, JointSettings};
    use glassbox::specialist::tier::{load_tier, Tier};
    use glassbox::vehicle::{self, Integrator, Regime, NX};
    let car = CarParams::orca();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid");
    let set = load_tier(&car, Tier::Hybrid, &dir).unwrap();
    let ensemble = Ocp::ensemble(car.clone(), &set.refs(), OcpSettings::default()).unwrap();
    let physics = Ocp::physics(car.clone(), OcpSettings::default()).unwrap();
    let track = Track::builtin();
    let late = RealTime { latency: Latency::Fixed(0.03), delay_compensation: true };
    let configs = [
        ("sync", DriverSettings::default()),
        (
            "ekf, regressors at the estimate",
            DriverSettings {
                estimator: Some(EkfSettings::with_measurement_sigma(0.01)),
                governor_regressors_on_estimate: true,
                ..Default::default()
            },
        ),
        (
            "joint, 30 ms compensated",
            DriverSettings {
                estimator: Some(EkfSettings::with_measurement_sigma(0.01)),
                joint: Some(JointSettings::with_measurement_sigma(0.01)),
                real_time: late,
                ..Default::default()
            },
        ),
    ];
    for settings in [SqpSettings::rti(), SqpSettings::default()] {
        for (name, ds) in &configs {
            for kind in ["adaptive", "physics", "oracle"] {
                let ocp = if kind == "adaptive" { &ensemble } else { &physics };
                let sqp = Sqp::new(ocp, settings.clone(), RiccatiQp::default()).unwrap();
                let ctrl = Controller::new(ocp.clone(), sqp, MpcSettings { v_ref: 1.0 });
                let law = match kind {
                    "adaptive" => {
                        let n = ocp.np;
                        let gs =
                            GovernorSettings { scales: output_scales(&car), ..GovernorSettings::default() };
                        let gov = Adaptation::new(ocp, gs, &vec![1.0 / n as f64; n]).unwrap();
                        Law::Adaptive(Box::new(AdaptiveMpc::new(ctrl, gov).unwrap()))
                    }
                    "physics" => Law::Physics(ctrl, Regime::NOMINAL),
                    _ => Law::Oracle(ctrl),
                };
                let mut driver = Driver::new(law, *ds).unwrap();
                let mut x = start_state(&track, 1.0);
                let told = Told { last: Regime::WET, now: Regime::WET, next: Regime::WET };
                let mut step = |x: &mut [f64; NX], k: usize| {
                    driver.tell_regime(told);
                    let d = driver.step(k as f64 * 0.02, &track, x);
                    driver.prepare();
                    if kind == "adaptive" && ds.joint.is_none() {
                        // the consistent Governor closes a transition one sample later (in the preparation)
                        let expected = if k < 2 { GovernorStatus::Idle } else { GovernorStatus::Updated };
                        assert_eq!(d.governor, expected, "sample {k}");
                    }
                    assert!(d.command.u.iter().all(|v| v.is_finite()));
                    let u = d.command.u;
                    *x = Integrator::Rkf45.step(
                        |s: &[f64; NX]| vehicle::derivative(&car, &Regime::WET, s, &u),
                        x,
                        0.02,
                    );
                };
                for k in 0..3 {
                    step(&mut x, k);
                }
                let before = allocations();
                for k in 3..13 {
                    step(&mut x, k);
                }
                let n = allocations() - before;
                eprintln!("{:?} {kind} ({name}): {n} allocations in 10 samples", settings.mode);
                assert_eq!(n, 0, "{:?} {kind} ({name}) allocated {n} times", settings.mode);
            }
        }
    }
}
