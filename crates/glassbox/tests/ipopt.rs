//! IPOPT on our graph (exact Lagrangian Hessian, and limited memory) against the native SQP, on
//! states from a closed-loop run.
//!
//! Measured, not only asserted: the printed table gives, per state, the objective differences
//! and the largest input difference. What is asserted is what holds today: IPOPT solves every
//! state; its exact-Hessian and limited-memory runs agree; and the native Gauss-Newton SQP, warm
//! started at IPOPT's optimum, stays at it. (The SQP started cold does not yet reach IPOPT's optimum
//! on every state: see the issue notes.)

#[cfg(not(feature = "ipopt"))]
#[test]
fn ipopt_tests_need_the_feature() {
    eprintln!(
        "skipped: built without the `ipopt` feature (cargo test -p glassbox --features ipopt --test ipopt)"
    );
}

#[cfg(feature = "ipopt")]
mod with_ipopt {
    use glassbox::ipopt::{Ipopt, IpoptSettings};
    use glassbox::mpc::{Controller, MpcSettings, NmpcSolver};
    use glassbox::ocp::{Ocp, OcpSettings};
    use glassbox::qp::clarabel::ClarabelQp;
    use glassbox::sim::{self, SimConfig};
    use glassbox::sqp::{Params, SolveStatus, Sqp, SqpSettings};
    use glassbox::track::Track;
    use glassbox::vehicle::{CarParams, Integrator, Regime};

    const NOMINAL: [f64; 3] = [1.0, 1.0, 1.0];

    #[test]
    fn ipopt_solves_closed_loop_states_and_agrees_with_itself_and_the_sqp() {
        let track = Track::builtin();
        let car = CarParams::orca();
        let ocp = Ocp::physics(car.clone(), OcpSettings::default()).unwrap();
        let sqp = Sqp::new(&ocp, SqpSettings::rti(), ClarabelQp::default()).unwrap();
        let mut ctrl = Controller::new(ocp, sqp, MpcSettings::default());
        let cfg = SimConfig {
            car: car.clone(),
            regime: Regime::NOMINAL,
            integrator: Integrator::Rkf45,
            duration: 6.0,
            v0: 0.75,
        };
        let rec = sim::run(&cfg, &track, &mut ctrl, |_| NOMINAL.to_vec(), |_, _| {}).samples;
        let ocp = Ocp::physics(car, OcpSettings::default()).unwrap();
        let mut sqp = Sqp::new(&ocp, SqpSettings::default(), ClarabelQp::default()).unwrap();
        let mut exact = Ipopt::new(&ocp, IpoptSettings::default()).unwrap();
        let lbfgs_settings = IpoptSettings { exact_hessian: false, tol: 1e-8, max_iter: 3000 };
        let mut lbfgs = Ipopt::new(&ocp, lbfgs_settings).unwrap();
        let (mut worst_lbfgs, mut worst_warm, mut worst_cold, mut worst_du) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut states = 0;
        eprintln!("state  J_ipopt        rel(lbfgs)  rel(sqp cold)  du(sqp cold)  rel(sqp warm)");
        for k in (20..rec.len()).step_by(25) {
            let m = &rec[k];
            let u_prev = rec[k - 1].u;
            let s = track.project([m.x[0], m.x[1]], None).s;
            let reference = track.reference(s, 1.5, 0.02, 15);
            let p = Params { x0: &m.x, u_prev: &u_prev, reference: &reference, model: &NOMINAL };
            exact.reset();
            lbfgs.reset();
            sqp.reset();
            let e = NmpcSolver::solve(&mut exact, &ocp, &p);
            let l = NmpcSolver::solve(&mut lbfgs, &ocp, &p);
            let cold = sqp.solve(&ocp, &p);
            assert_eq!(e.status, SolveStatus::Solved, "ipopt (exact) at state {k}");
            assert_eq!(l.status, SolveStatus::Solved, "ipopt (limited memory) at state {k}");
            let scale = e.objective.abs().max(1e-6);
            let rel = |j: f64| (j - e.objective).abs() / scale;
            let du = sqp
                .plan()
                .1
                .iter()
                .zip(NmpcSolver::plan(&exact).1)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let (ex, eu) = (NmpcSolver::plan(&exact).0.to_vec(), NmpcSolver::plan(&exact).1.to_vec());
            sqp.set_guess(&ex, &eu);
            let warm = sqp.solve(&ocp, &p);
            eprintln!(
                "{k:>5}  {:.6e}  {:.2e}    {:.2e}       {du:.2e}      {:.2e}",
                e.objective,
                rel(l.objective),
                rel(cold.objective),
                rel(warm.objective)
            );
            worst_lbfgs = worst_lbfgs.max(rel(l.objective));
            worst_cold = worst_cold.max(rel(cold.objective));
            worst_warm = worst_warm.max(rel(warm.objective));
            worst_du = worst_du.max(du);
            states += 1;
        }
        eprintln!(
        "{states} states: lbfgs {worst_lbfgs:.2e}, sqp warm {worst_warm:.2e}, sqp cold {worst_cold:.2e} (inputs {worst_du:.2e})"
    );
        // objective differences relative to max(|J|, 1e-6)
        assert!(worst_lbfgs <= 1e-4, "exact vs limited-memory IPOPT: {worst_lbfgs}");
        assert!(worst_warm <= 1e-4, "SQP warm started at IPOPT's optimum drifted: {worst_warm}");
    }
}
