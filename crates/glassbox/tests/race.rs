//! The racing objective (MPCC): its QPs keep the track and friction constraints with zero slack
//! where they can, a start outside the track is recovered through the slacks instead of a QP
//! failure, a lap on the ETHZ track is raced faster than tracking drives it, and bad settings are
//! refused by name.

#[path = "support/data.rs"]
mod support;

use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::factory::SolverKind;
use glassbox::control::mpcc::{self, Mpcc, MpccSettings, NGR, NUR, NXR};
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::solver::NmpcSolver;
use glassbox::track::Track;
use glassbox::vehicle::{self, CarParams, Integrator, Regime, NX};

fn ethz() -> Option<Track> {
    let dir = support::data_dir()?;
    Some(Track::load(dir.join("ethz").to_str().unwrap()).unwrap())
}

fn racer(track: &Track) -> Controller<Mpcc<RiccatiQp>> {
    let ocp =
        Ocp::physics(CarParams::orca(), OcpSettings { horizon: mpcc::RACE_HORIZON, ..Default::default() })
            .unwrap();
    let qp = RiccatiQp::new(mpcc::race_qp_settings()).unwrap();
    let solver = Mpcc::new(&ocp, track, MpccSettings::default(), qp).unwrap();
    Controller::new(ocp, solver, MpcSettings { v_ref: 1.0 })
}

/// Drives the nominal plant for `steps` samples from `x`; calls `check` after every solve.
fn drive(
    track: &Track,
    ctrl: &mut Controller<Mpcc<RiccatiQp>>,
    mut x: [f64; NX],
    steps: usize,
    mut check: impl FnMut(usize, &Controller<Mpcc<RiccatiQp>>, &[f64; NX]),
) -> [f64; NX] {
    let car = CarParams::orca();
    let model = [1.0, 1.0, 1.0];
    for k in 0..steps {
        let rep = ctrl.step(track, &x, &model);
        assert!(rep.status.usable(), "sample {k}: {:?}", rep.status);
        check(k, ctrl, &x);
        let u = rep.u;
        x = Integrator::Rkf45.step(
            |x: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, x, &u),
            &x,
            0.02,
        );
    }
    x
}

/// The largest violation of the QP's general constraints and input bounds at its solution.
fn qp_violation(ctrl: &Controller<Mpcc<RiccatiQp>>) -> f64 {
    let (qp, sol) = (ctrl.sqp.qp(), ctrl.sqp.qp_solution());
    let mut worst = 0.0f64;
    for k in 0..qp.dims.n {
        let (xk, uk) = (&sol.x[k * NXR..(k + 1) * NXR], &sol.u[k * NUR..(k + 1) * NUR]);
        for g in k * NGR..(k + 1) * NGR {
            let v: f64 = (0..NXR).map(|j| qp.cg[g * NXR + j] * xk[j]).sum::<f64>()
                + (0..NUR).map(|j| qp.dg[g * NUR + j] * uk[j]).sum::<f64>();
            worst = worst.max(qp.g_lb[g] - v).max(v - qp.g_ub[g]);
        }
        for i in 0..NUR {
            worst = worst.max(qp.u_lb[k * NUR + i] - uk[i]).max(uk[i] - qp.u_ub[k * NUR + i]);
        }
    }
    worst
}

#[test]
fn the_plan_keeps_the_track_and_the_friction_limit_with_zero_slack() {
    let Some(track) = ethz() else { return };
    let mut ctrl = racer(&track);
    let x0 = glassbox::simulation::start_state(&track, 1.0);
    let a_max = mpcc::lateral_limit(&ctrl.ocp, &[1.0, 1.0, 1.0], MpccSettings::default().friction_use);
    let hw = ctrl.sqp.half_width() - MpccSettings::default().margin;
    let (mut slack_free, mut start_slack) = (0, 0.0f64);
    drive(&track, &mut ctrl, x0, 250, |k, c, _| {
        let viol = qp_violation(c);
        assert!(viol <= 1e-5, "sample {k}: the QP solution violates its constraints by {viol}");
        let [st, sf] = c.sqp.slack();
        if (10..30).contains(&k) {
            start_slack = start_slack.max(st).max(sf);
        }
        // (after the cold start's transient: its first linearisation is the centre line's, and
        // the planned accelerations exceed the limit by up to 9% in the first 8 samples)
        if k >= 10 && st <= 1e-6 && sf <= 1e-6 {
            slack_free += 1;
            // then the plan itself is inside: the linearised half-spaces at the planned points
            // and the planned lateral accelerations within the limit (to the linearisation's
            // error, which the next sample's relinearisation removes)
            let (px, _) = c.sqp.plan();
            let (theta, _) = c.sqp.progress();
            // the near stages, where the linearisation at the shifted plan is tight
            const NEAR: usize = 5;
            for j in 1..theta.len() {
                let lat = track.project([px[j * NX], px[j * NX + 1]], Some(theta[j])).lateral;
                // to the linearisation's error (the far stages are linearised at the rough end of
                // the shifted plan, the last one at an extrapolated guess, and may lie centimetres
                // out in a hairpin: later samples pull them in)
                assert!(
                    j > NEAR || lat.abs() <= hw + 2e-3,
                    "sample {k}, stage {j}: lateral {lat} beyond {hw}"
                );
                let a = px[j * NX + 3] * px[j * NX + 5];
                // (vx omega is linearised at the shifted plan: the far stages, where the plan moves
                // most between samples, overshoot the limit by up to 50% in a few samples; the
                // near ones by up to 3.2%, measured)
                assert!(
                    j > NEAR || a.abs() <= 1.05 * a_max,
                    "sample {k}, stage {j}: lateral acceleration {a} beyond {a_max}"
                );
            }
        }
    });
    // accelerating out of the start on the centre line the constraints are feasible: no slack;
    // in the corners at racing speed the car runs into the margin (the plant integrates what the
    // plan predicts by Euler steps, centimetres apart at 3 m/s) and the first stages take some
    // (measured: 160 of 250 solves without, the rest up to 3 cm in the first stage)
    assert!(start_slack <= 1e-6, "slack {start_slack} in the first 0.6 s");
    assert!(slack_free >= 125, "only {slack_free} of 250 solves without slack");
}

/// The racing QP's cold start from the linearisation point, with multipliers from the cost
/// gradient, solves the racing QPs to Clarabel's solution, in fewer iterations than the plain
/// cold start (inputs at mid-bounds, rolled-out states, `mu / s` multipliers) at the same
/// tolerance, which at times does not converge at all.
#[test]
fn the_racing_cold_start_saves_iterations_and_keeps_the_solution() {
    use glassbox::control::qp::clarabel::{ClarabelQp, ClarabelSettings};
    use glassbox::control::qp::riccati::RiccatiSettings;
    use glassbox::control::qp::{QpSolution, QpSolver, QpStatus};
    let Some(track) = ethz() else { return };
    let mut ctrl = racer(&track);
    let x0 = glassbox::simulation::start_state(&track, 1.0);
    let plain = RiccatiSettings {
        primal_guess: false,
        cold_start_mu: 1.0,
        bound_multipliers_from_gradient: false,
        ..mpcc::race_qp_settings()
    };
    let mut plain = RiccatiQp::new(plain).unwrap();
    let mut oracle = ClarabelQp::new(ClarabelSettings {
        max_iter: 200,
        tol_gap_abs: 1e-10,
        tol_gap_rel: 1e-10,
        tol_feas: 1e-10,
    });
    let (mut fast, mut slow, mut stalled, mut worst, mut applied) = (0usize, 0usize, 0usize, 0.0f64, 0.0f64);
    drive(&track, &mut ctrl, x0, 200, |k, c, _| {
        let (qp, sol) = (c.sqp.qp(), c.sqp.qp_solution());
        assert_eq!(sol.status, QpStatus::Solved, "sample {k}");
        let (mut other, mut exact) = (QpSolution::new(qp.dims), QpSolution::new(qp.dims));
        stalled += usize::from(plain.solve(qp, &mut other) != QpStatus::Solved);
        fast += sol.iterations;
        slow += other.iterations;
        assert_eq!(oracle.solve(qp, &mut exact), QpStatus::Solved, "sample {k}");
        // the interior point stops at the racing tolerance (1e-7 relative to the L1 weights of
        // 1000): the plan agrees with Clarabel's to 1e-2, the applied input to 2e-3 (measured
        // 6.3e-3 and 1.3e-3 over 200 samples with the proximal term, 8.6e-3 and 7.6e-4 without;
        // the largest at a steering input 1e-3 from its bound)
        // (the plan's first half: at its end the cost is flat in the yaw rate, and the two
        // differ by up to 0.02 rad/s in 3-4)
        let half = qp.dims.n / 2;
        let (xs, us) = (..half * NXR, ..half * NUR);
        for (a, b) in sol.x[xs].iter().chain(&sol.u[us]).zip(exact.x[xs].iter().chain(&exact.u[us])) {
            worst = worst.max((a - b).abs());
        }
        for j in 0..2 {
            let (a, b) = (sol.u[j], exact.u[j]);
            applied = applied.max((a - b).abs());
            assert!((a - b).abs() <= 2e-3, "sample {k}: applied input {j} {a} vs {b}");
        }
        let rel = (sol.objective - exact.objective).abs() / exact.objective.abs().max(1.0);
        assert!(rel <= 1e-6, "sample {k}: objective {} vs {}", sol.objective, exact.objective);
    });
    eprintln!("iterations {fast} vs {slow} plain ({stalled} stopped), largest difference {worst:e}, applied {applied:e}");
    assert!(worst <= 1e-2, "the plans differ by {worst}");
    assert!((fast as f64) <= 0.85 * slow as f64, "{fast} iterations against {slow} plain");
}

/// The Levenberg-Marquardt term `lambda_j (u_j - u_bar_j)^2` on the racing QP: centred at the
/// undamped QP's own solution it changes nothing (the iteration's fixed points are the OCP's), and
/// otherwise it only shortens the step from the linearisation point (a proximal step: in the
/// `lambda`-weighted norm, never longer than the undamped one). Checked on the QPs of a lap's
/// first 4 s, each solved by Clarabel.
#[test]
fn the_proximal_term_damps_the_step_and_keeps_the_fixed_points() {
    use glassbox::control::qp::clarabel::{ClarabelQp, ClarabelSettings};
    use glassbox::control::qp::{OcpQp, QpSolution, QpSolver, QpStatus};
    let Some(track) = ethz() else { return };
    let mut ctrl = racer(&track);
    let lam = MpccSettings::default().proximal;
    assert!(lam[0] > 0.0 && lam[1] > 0.0, "the default damps D and delta");
    let x0 = glassbox::simulation::start_state(&track, 1.0);
    let mut exact = ClarabelQp::new(ClarabelSettings {
        max_iter: 200,
        tol_gap_abs: 1e-10,
        tol_gap_rel: 1e-10,
        tol_feas: 1e-10,
    });
    // the QP with its proximal term centred at `centre` (per stage (D, delta)), or removed
    let recentre = |qp: &OcpQp, centre: Option<&[f64]>| -> OcpQp {
        let mut q = qp.clone();
        for k in 0..q.dims.n {
            for j in 0..2 {
                let i = k * NUR + j;
                match centre {
                    Some(c) => q.r[i] = -2.0 * lam[j] * c[i],
                    None => {
                        q.r[i] = 0.0;
                        q.r_mat[k * NUR * NUR + j * NUR + j] -= 2.0 * lam[j];
                    }
                }
            }
        }
        q
    };
    let (mut damped_steps, mut undamped_steps, mut fixed_worst) = (0.0f64, 0.0f64, 0.0f64);
    drive(&track, &mut ctrl, x0, 200, |k, c, _| {
        if k < 10 || k % 10 != 0 {
            return;
        }
        let qp = c.sqp.qp();
        // the linearisation point, from the proximal term's linear part: r = -2 lambda u_bar
        let u_bar: Vec<f64> = (0..qp.dims.n * NUR)
            .map(|i| if i % NUR < 2 { -qp.r[i] / (2.0 * lam[i % NUR]) } else { 0.0 })
            .collect();
        // ... which is the plan the controller linearised at (its first stage is reported)
        let (_, u_lin) = c.sqp.linearization().unwrap();
        assert!((u_bar[0] - u_lin[0]).abs() < 1e-12 && (u_bar[1] - u_lin[1]).abs() < 1e-12, "sample {k}");
        let mut damped = QpSolution::new(qp.dims);
        let mut undamped = QpSolution::new(qp.dims);
        assert_eq!(exact.solve(qp, &mut damped), QpStatus::Solved, "sample {k}");
        assert_eq!(exact.solve(&recentre(qp, None), &mut undamped), QpStatus::Solved, "sample {k}");
        // the step from u_bar in the lambda-weighted norm
        let step = |sol: &QpSolution| -> f64 {
            (0..qp.dims.n)
                .flat_map(|k| (0..2).map(move |j| (k, j)))
                .map(|(k, j)| lam[j] * (sol.u[k * NUR + j] - u_bar[k * NUR + j]).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let (sd, su) = (step(&damped), step(&undamped));
        assert!(sd <= su * (1.0 + 1e-6) + 1e-7, "sample {k}: damped step {sd} longer than undamped {su}");
        damped_steps += sd;
        undamped_steps += su;
        // centred at the undamped solution, the damped QP returns it
        let mut again = QpSolution::new(qp.dims);
        assert_eq!(exact.solve(&recentre(qp, Some(&undamped.u)), &mut again), QpStatus::Solved);
        // (the objectives agree once the dropped constant sum lambda c^2 is added back; the
        // solutions to Clarabel's own precision at 1e-10, ~1e-4 in the inputs)
        let constant: f64 = (0..qp.dims.n)
            .flat_map(|k| (0..2).map(move |j| (k, j)))
            .map(|(k, j)| lam[j] * undamped.u[k * NUR + j].powi(2))
            .sum();
        let rel = (again.objective + constant - undamped.objective).abs() / undamped.objective.abs().max(1.0);
        assert!(
            rel <= 1e-8,
            "sample {k}: objective {} vs {}",
            again.objective + constant,
            undamped.objective
        );
        for (a, b) in again.u[..2].iter().zip(&undamped.u[..2]) {
            fixed_worst = fixed_worst.max((a - b).abs());
        }
    });
    eprintln!(
        "steps: damped {damped_steps:.3}, undamped {undamped_steps:.3}; applied input moved {fixed_worst:e}"
    );
    assert!(fixed_worst <= 1e-4, "the proximal term centred at the solution moved it by {fixed_worst}");
    // and the damping is not idle on a race: the steps are markedly shorter
    assert!(damped_steps <= 0.8 * undamped_steps, "damped {damped_steps} vs undamped {undamped_steps}");
}

/// With the proximal term the racing QPs start nearer their solutions: fewer interior-point
/// iterations over a lap's first 4 s than without it (measured on a wet ETHZ race: median 12
/// against 15).
#[test]
fn the_proximal_term_saves_qp_iterations() {
    let Some(track) = ethz() else { return };
    let x0 = glassbox::simulation::start_state(&track, 1.0);
    let count = |proximal: [f64; 3]| {
        let ocp = Ocp::physics(
            CarParams::orca(),
            OcpSettings { horizon: mpcc::RACE_HORIZON, ..Default::default() },
        )
        .unwrap();
        let qp = RiccatiQp::new(mpcc::race_qp_settings()).unwrap();
        let solver = Mpcc::new(&ocp, &track, MpccSettings { proximal, ..Default::default() }, qp).unwrap();
        let mut ctrl = Controller::new(ocp, solver, MpcSettings { v_ref: 1.0 });
        let mut total = 0usize;
        drive(&track, &mut ctrl, x0, 200, |_, c, _| total += c.sqp.qp_solution().iterations);
        total
    };
    let (damped, plain) = (count(MpccSettings::default().proximal), count([0.0; 3]));
    eprintln!("QP iterations over 200 samples: {damped} damped, {plain} undamped");
    assert!((damped as f64) <= 0.9 * plain as f64, "{damped} iterations against {plain} undamped");
}

/// Drives `steps` samples of the ETHZ start with the converged racer of `settings` (deadline
/// `deadline_s`); returns each solve's status and iteration count.
fn drive_converged(
    track: &Track,
    settings: MpccSettings,
    deadline_s: Option<f64>,
    steps: usize,
) -> Vec<(glassbox::control::solver::SolveStatus, usize)> {
    let ocp =
        Ocp::physics(CarParams::orca(), OcpSettings { horizon: mpcc::RACE_HORIZON, ..Default::default() })
            .unwrap();
    let qp = RiccatiQp::new(mpcc::race_qp_settings()).unwrap();
    let solver = Mpcc::new(&ocp, track, settings, qp).unwrap().converged(deadline_s).unwrap();
    assert_eq!(solver.name(), "race-sqp/riccati");
    let mut ctrl = Controller::new(ocp, solver, MpcSettings { v_ref: 1.0 });
    let (car, model) = (CarParams::orca(), [1.0, 1.0, 1.0]);
    let mut x = glassbox::simulation::start_state(track, 1.0);
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        let rep = ctrl.step(track, &x, &model);
        assert!(rep.status.usable(), "{:?}", rep.status);
        out.push((rep.status, rep.info.iterations));
        let u = rep.u;
        x = Integrator::Rkf45.step(
            |x: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, x, &u),
            &x,
            0.02,
        );
    }
    out
}

#[test]
fn the_converged_racer_iterates_until_the_applied_input_settles() {
    use glassbox::control::solver::SolveStatus;
    let Some(track) = ethz() else { return };
    let share = |runs: &[(SolveStatus, usize)]| {
        // the first solve is the cold start's fixed number of iterations
        let warm = &runs[1..];
        warm.iter().filter(|(st, _)| *st == SolveStatus::Solved).count() as f64 / warm.len() as f64
    };
    // the defaults: every warm solve stops at the tolerance, after 2 iterations at least (the first
    // step is from the shifted plan), or at the limit of 4 with its status saying so
    let runs = drive_converged(&track, MpccSettings::default(), None, 200);
    assert!(
        runs[1..].iter().all(|&(st, i)| st == SolveStatus::Solved && (2..=4).contains(&i)
            || st == SolveStatus::MaxIterations && i == 4),
        "{runs:?}"
    );
    // most samples settle; the rest cycle between two linearisations (the steering at its rate
    // bounds, docs/racing.md): a longer limit settles more of them, a tighter tolerance fewer
    let (default, longer) = (
        share(&runs),
        share(&drive_converged(
            &track,
            MpccSettings { sqp_max_iterations: 20, ..Default::default() },
            None,
            200,
        )),
    );
    let tight =
        share(&drive_converged(&track, MpccSettings { sqp_tol: 1e-4, ..Default::default() }, None, 200));
    eprintln!("settled: {default:.2} (defaults), {longer:.2} (20 iterations), {tight:.2} (tolerance 1e-4)");
    assert!(default >= 0.5 && longer > default && tight < default, "{default} {longer} {tight}");
    // a deadline shorter than one iteration stops every warm solve after its first
    let runs = drive_converged(&track, MpccSettings::default(), Some(1e-6), 20);
    assert!(runs[1..].iter().all(|&(st, i)| st == SolveStatus::Deadline && i == 1), "{runs:?}");
}

#[test]
fn the_prepared_feedback_is_the_qp_alone_and_the_same_qp_at_the_predicted_state() {
    let Some(track) = ethz() else { return };
    let (car, model) = (CarParams::orca(), [1.0, 1.0, 1.0]);
    // A and B see the same states; until sample 60 neither prepares, so they stay bit-identical
    let (mut a, mut b) = (racer(&track), racer(&track));
    let mut x = glassbox::simulation::start_state(&track, 1.0);
    let mut checked = 0;
    for k in 0..200 {
        let prepare = k >= 60 && k % 7 == 0;
        if prepare {
            // A prepares; the next measurement is the plan's own prediction, where B's
            // linearisation at the measurement is the preparation's: the same QP, the same bits
            a.prepare(&model);
            x.copy_from_slice(&a.sqp.plan().0[..NX]);
        }
        let (ra, rb) = (a.step(&track, &x, &model), b.step(&track, &x, &model));
        assert!(ra.status.usable() && rb.status.usable(), "sample {k}");
        assert_eq!(ra.u, rb.u, "sample {k}");
        assert_eq!(a.sqp.plan(), b.sqp.plan(), "sample {k}");
        if prepare {
            // the feedback evaluated nothing: its linearisation came from the preparation
            assert!(ra.info.time.eval_s == 0.0 && ra.info.time.preparation_s > 0.0, "sample {k}");
            assert!(rb.info.time.eval_s > 0.0 && rb.info.time.preparation_s == 0.0, "sample {k}");
            checked += 1;
        }
        let u = ra.u;
        x = Integrator::Rkf45.step(
            |x: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, x, &u),
            &x,
            0.02,
        );
    }
    assert_eq!(checked, 20);
    // a preparation for other parameters, or of a plan that has moved since, is not used
    a.prepare(&[0.5, 1.0, 1.0]);
    let r = a.step(&track, &x, &model);
    assert!(r.info.time.eval_s > 0.0 && r.info.time.preparation_s == 0.0);
    a.prepare(&model);
    a.sqp.shift(&a.ocp, &model);
    let r = a.step(&track, &x, &model);
    assert!(r.info.time.eval_s > 0.0 && r.info.time.preparation_s == 0.0);
}

#[test]
fn a_start_outside_the_track_is_recovered_through_the_slack() {
    let Some(track) = ethz() else { return };
    let mut ctrl = racer(&track);
    let mut x0 = glassbox::simulation::start_state(&track, 1.0);
    // 0.3 m to the right of the centre line (the outside of the first corner): beyond the border
    let psi = x0[2];
    x0[0] += 0.3 * psi.sin();
    x0[1] -= 0.3 * psi.cos();
    let lat0 = track.project([x0[0], x0[1]], None).lateral;
    assert!(lat0 < -0.2, "starts at {lat0}");
    let mut first_slack = 0.0;
    let x = drive(&track, &mut ctrl, x0, 100, |k, c, _| {
        if k == 0 {
            first_slack = c.sqp.slack()[0];
        }
        assert!(qp_violation(c) <= 1e-5);
    });
    assert!(first_slack > 0.05, "the first plan starts outside: slack {first_slack}");
    let lat = track.project([x[0], x[1]], None).lateral;
    assert!(lat.abs() < 0.5 * track.width().unwrap(), "after 2 s the car is back on the track: {lat}");
    assert!(ctrl.sqp.slack()[0] <= 1e-6, "and plans without slack: {:?}", ctrl.sqp.slack());
}

#[test]
fn a_raced_lap_is_faster_than_the_tracking_lap_and_keeps_the_track() {
    use glassbox::prelude::*;
    let Some(dir) = support::data_dir() else { return };
    let track = dir.join("ethz").display().to_string();
    let base = ExperimentSpec {
        controller: ControllerKind::Oracle,
        scenario: Scenario::Nominal,
        solver: SolverKind::Rti,
        track,
        duration: Some(10.0),
        ..Default::default()
    };
    let race = ExperimentSpec { objective: glassbox::control::mpcc::Objective::Race, ..base.clone() };
    let p = race.prepare(&[ControllerKind::Oracle]).unwrap();
    assert_eq!(p.experiment.physics.horizon(), mpcc::RACE_HORIZON);
    let (run, _) = p.run(ControllerKind::Oracle, None, |_| {}).unwrap();
    let s = &run.summary;
    assert_eq!(s.lap_times_s.len(), 1, "{:?}", s.lap_times_s);
    // tracking drives the 17.8 m lap at 1 m/s; racing, from a 1 m/s start, in under 8 s
    assert!(s.lap_times_s[0] < 8.0, "lap {:?}", s.lap_times_s);
    assert_eq!(s.off_track_steps, 0);
    assert_eq!(s.boundary_violation_max_m, Some(0.0));
    assert!(s.speed_max_mps.unwrap() > 2.5);
    // no shift in a nominal race: every lap before it
    let race = s.race.as_ref().expect("racing metrics");
    assert_eq!(race.laps_pre_shift_s, s.lap_times_s);
    // the oracle, told every shift as it comes, keeps the shift's share of the margin less; the
    // controllers that learn or assume the regime keep all of it, and the record says which
    let d = MpccSettings::default();
    assert_eq!(race.margin_m, Some(d.margin - d.shift_margin));
    assert_eq!(p.experiment.race_margin(ControllerKind::Oracle), Some(0.04));
    assert_eq!(p.experiment.race_margin(ControllerKind::Physics), Some(0.05));
    assert_eq!(p.experiment.race_margin(ControllerKind::Adaptive), Some(0.05));
    assert!(race.track_slack_max_m >= 0.0 && race.slack_solves <= s.steps);
}

#[test]
fn bad_racing_settings_are_refused_by_name() {
    use glassbox::prelude::*;
    let track = Track::builtin();
    let bad = |s: MpccSettings, field: &str| {
        let e = s.validate(&track).unwrap_err().to_string();
        assert!(e.contains(field), "`{e}` should name {field}");
    };
    bad(MpccSettings { margin: -0.01, ..Default::default() }, "race.margin");
    bad(MpccSettings { margin: 0.2, ..Default::default() }, "race.margin");
    bad(MpccSettings { margin: f64::NAN, ..Default::default() }, "race.margin");
    bad(MpccSettings { q_progress: -1.0, ..Default::default() }, "race.q_progress");
    bad(MpccSettings { friction_use: 1.5, ..Default::default() }, "race.friction_use");
    bad(MpccSettings { slack_l1: [0.0, 10.0], ..Default::default() }, "race.slack_l1[0]");
    bad(MpccSettings { v_max: f64::INFINITY, ..Default::default() }, "race.v_max");
    bad(MpccSettings { cold_iterations: 0, ..Default::default() }, "race.cold_iterations");
    bad(MpccSettings { proximal: [3.0, -1.0, 0.0], ..Default::default() }, "race.proximal[1]");
    bad(MpccSettings { proximal: [f64::NAN, 3.0, 0.0], ..Default::default() }, "race.proximal[0]");
    bad(MpccSettings { sqp_max_iterations: 0, ..Default::default() }, "race.sqp_max_iterations");
    bad(MpccSettings { sqp_tol: -1e-3, ..Default::default() }, "race.sqp_tol");
    bad(MpccSettings { shift_margin: -0.01, ..Default::default() }, "race.shift_margin");
    bad(MpccSettings { shift_margin: f64::NAN, ..Default::default() }, "race.shift_margin");
    // the oracle's margin: the shift's share less, never below the border
    assert_eq!(MpccSettings::default().told_the_regime().margin, 0.05 - 0.01);
    let thin = MpccSettings { margin: 0.005, ..Default::default() }.told_the_regime();
    assert_eq!((thin.margin, thin.shift_margin), (0.0, 0.0));
    assert!(thin.validate(&track).is_ok());
    // a record written before `shift_margin` existed means what its oracle did: the full margin
    let mut old = serde_json::to_value(MpccSettings::default()).unwrap();
    old.as_object_mut().unwrap().remove("shift_margin");
    let old: MpccSettings = serde_json::from_value(old).unwrap();
    assert_eq!((old.shift_margin, old.told_the_regime().margin), (0.0, 0.05));
    // the car's defaults scale with its track: f1tenth's fit its 4.3 times wider track, not the
    // ORCA car's
    let f1 = CarParams::by_name("f1tenth").unwrap();
    let (s, big) = (MpccSettings::for_car(&f1), track.scaled(f1.track_scale()));
    assert!((s.margin - 0.05 * 4.3).abs() < 1e-12 && s.validate(&big).is_ok());
    assert!((s.shift_margin - 0.01 * 4.3).abs() < 1e-12);
    assert_eq!(MpccSettings::for_car(&CarParams::orca()), MpccSettings::default());
    // through the experiment: a margin wider than the half-width, a horizon out of range, race
    // settings without the race objective
    let race = ExperimentSpec {
        controller: ControllerKind::Oracle,
        objective: glassbox::control::mpcc::Objective::Race,
        ..Default::default()
    };
    let err = |s: ExperimentSpec| s.prepare(&[ControllerKind::Oracle]).err().expect("refused").to_string();
    let e = err(ExperimentSpec {
        race: Some(MpccSettings { margin: 0.3, ..Default::default() }),
        ..race.clone()
    });
    assert!(e.contains("race.margin") && e.contains("half-width"), "{e}");
    for h in [0, 201] {
        let e = err(ExperimentSpec { horizon: Some(h), ..race.clone() });
        assert!(e.contains("ocp.horizon"), "{e}");
    }
    let e = err(ExperimentSpec {
        objective: glassbox::control::mpcc::Objective::Track,
        race: Some(MpccSettings::default()),
        ..race.clone()
    });
    assert!(e.contains("experiment.race"), "{e}");
    // a deadline that is not a positive time
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    let qp = RiccatiQp::new(mpcc::race_qp_settings()).unwrap();
    let e = Mpcc::new(&ocp, &track, MpccSettings::default(), qp).unwrap().converged(Some(0.0)).err();
    assert!(e.expect("refused").to_string().contains("sqp.deadline_s"));
    // IPOPT solves the tracking OCP only
    let spec =
        SolverSpec { race: Some(MpccSettings::default()), ..SolverSpec::parse("ipopt", "riccati").unwrap() };
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    assert!(spec.build_on(&ocp, &track).is_err());
    assert!(SolverSpec {
        race: Some(MpccSettings::default()),
        ..SolverSpec::parse("rti", "riccati").unwrap()
    }
    .build(&ocp)
    .is_err());
}
