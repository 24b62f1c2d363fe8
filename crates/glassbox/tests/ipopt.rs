//! IPOPT on our graph (exact Lagrangian Hessian, and limited memory) against the native SQP, on
//! states from a closed-loop run.
//!
//! Asserted: IPOPT solves every state; its exact-Hessian and limited-memory runs agree; and the
//! native SQP (Riccati QPs, exact Hessian), warm started from its own shifted plan as in closed
//! loop, reaches IPOPT's optimum: objective within 1e-6 relative (objectives below 1e-6 compared
//! absolutely) and every planned input within 1e-5. `glassbox bench parity` runs the same
//! comparison on a full lap.

#[cfg(not(feature = "ipopt"))]
#[test]
fn ipopt_tests_need_the_feature() {
    eprintln!(
        "skipped: built without the `ipopt` feature (cargo test -p glassbox --features ipopt --test ipopt)"
    );
}

#[cfg(feature = "ipopt")]
mod with_ipopt {
    use glassbox::control::controller::{Controller, MpcSettings};
    use glassbox::control::ipopt::{Ipopt, IpoptSettings};
    use glassbox::control::ocp::{Ocp, OcpSettings};
    use glassbox::control::qp::riccati::RiccatiQp;
    use glassbox::control::solver::NmpcSolver;
    use glassbox::control::solver::{Params, SolveStatus};
    use glassbox::control::sqp::{Sqp, SqpSettings};
    use glassbox::experiments::bench::parity;
    use glassbox::simulation::{self, SimConfig};
    use glassbox::track::Track;
    use glassbox::vehicle::{CarParams, Regime};

    const NOMINAL: [f64; 3] = [1.0, 1.0, 1.0];

    /// A closed-loop record (RTI) of `duration` seconds on the built-in track, through a hairpin.
    fn record(duration: f64) -> (Ocp, Track, Vec<simulation::Sample>) {
        let track = Track::builtin();
        let car = CarParams::orca();
        let ocp = Ocp::physics(car.clone(), OcpSettings::default()).unwrap();
        let sqp = Sqp::new(&ocp, SqpSettings::rti(), RiccatiQp::default()).unwrap();
        let ctrl = Controller::new(ocp, sqp, MpcSettings::default());
        let cfg = SimConfig::steady(car.clone(), Regime::NOMINAL, duration, 0.75);
        let rec = simulation::run(
            &cfg,
            &track,
            &mut glassbox::driver::Driver::physics(ctrl, Regime::NOMINAL),
            |_| {},
        )
        .samples;
        (Ocp::physics(car, OcpSettings::default()).unwrap(), track, rec)
    }

    #[test]
    fn sqp_reaches_the_ipopt_optimum_on_closed_loop_states() {
        let (ocp, track, rec) = record(4.0);
        let states: Vec<_> = rec.into_iter().step_by(4).collect();
        let mut sqp = Sqp::new(&ocp, SqpSettings::default(), RiccatiQp::default()).unwrap();
        assert!(sqp.exact_hessian());
        // IPOPT to a tight tolerance: the last input has no cost but its rate, and where it sits on
        // its bound (weakly active) an interior point is off by about sqrt(tolerance)
        let mut ipopt = Ipopt::new(&ocp, IpoptSettings { tol: 1e-12, ..IpoptSettings::default() }).unwrap();
        let out = parity(
            &ocp,
            [&mut sqp, &mut ipopt],
            &track,
            &states,
            1.5,
            &NOMINAL,
            (1e-6, 1e-5, 1e-6),
            |_, _| {},
        );
        for s in &out.per_state {
            eprintln!(
                "state {:>3}: J {:.9e} / {:.9e}  rel {:.1e}  du {:.1e}  {:?} {:?}",
                s.index,
                s.objective[0],
                s.objective[1],
                s.objective_rel_diff,
                s.input_diff,
                s.status,
                s.iterations
            );
        }
        assert_eq!(out.agreeing, out.states, "{} of {} states agree", out.agreeing, out.states);
        assert!(out.states >= 20);
    }

    #[test]
    fn exact_and_limited_memory_ipopt_agree() {
        let (ocp, track, rec) = record(6.0);
        let mut exact = Ipopt::new(&ocp, IpoptSettings::default()).unwrap();
        let lbfgs_settings = IpoptSettings { exact_hessian: false, tol: 1e-8, max_iter: 3000 };
        let mut lbfgs = Ipopt::new(&ocp, lbfgs_settings).unwrap();
        let mut worst = 0.0f64;
        for k in (20..rec.len()).step_by(50) {
            let m = &rec[k];
            let u_prev = rec[k - 1].u;
            let s = track.project([m.x[0], m.x[1]], None).s;
            let reference = track.reference(s, 1.5, 0.02, 15);
            let p = Params { x0: &m.x, u_prev: &u_prev, reference: &reference, model: &NOMINAL };
            exact.reset();
            lbfgs.reset();
            let e = NmpcSolver::solve(&mut exact, &ocp, &p);
            let l = NmpcSolver::solve(&mut lbfgs, &ocp, &p);
            assert_eq!(e.status, SolveStatus::Solved, "ipopt (exact) at state {k}");
            assert_eq!(l.status, SolveStatus::Solved, "ipopt (limited memory) at state {k}");
            worst = worst.max((l.objective - e.objective).abs() / e.objective.abs().max(1e-6));
        }
        assert!(worst <= 1e-4, "exact vs limited-memory IPOPT: {worst}");
    }
}
