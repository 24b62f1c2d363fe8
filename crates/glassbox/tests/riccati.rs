//! The interior-point QP backends, the Riccati recursion and the condensed dense method, against
//! Clarabel (the oracle) and each other: random feasible OCP-QPs of several sizes with active
//! bounds and general constraints, QPs recorded in closed loop (with the exact, indefinite stage
//! Hessians the SQP gives them), and infeasible QPs.

use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::qp::clarabel::{ClarabelQp, ClarabelSettings};
use glassbox::control::qp::condensed::CondensedQp;
use glassbox::control::qp::riccati::{RiccatiQp, RiccatiSettings};
use glassbox::control::qp::{Dims, OcpQp, QpSolution, QpSolver, QpStatus};
use glassbox::control::sqp::{Sqp, SqpSettings};
use glassbox::simulation::start_state;
use glassbox::track::Track;
use glassbox::util::rng::Rng;
use glassbox::vehicle::{CarParams, Integrator, Regime};

/// A random strictly convex OCP-QP that is feasible by construction (bounds around a rolled-out
/// trajectory) and whose linear cost pushes the solution onto some of its bounds.
fn random_qp(rng: &mut Rng, dims: Dims) -> OcpQp {
    let Dims { n, nx, nu, ng } = dims;
    let mut qp = OcpQp::new(dims);
    let nz = nx + nu;
    for v in qp.x0.iter_mut() {
        *v = rng.normal();
    }
    for k in 0..n {
        for i in 0..nx {
            for j in 0..nx {
                qp.a[(k * nx + i) * nx + j] = if i == j { 1.0 } else { 0.0 } + 0.1 * rng.normal();
            }
            for j in 0..nu {
                qp.b[(k * nx + i) * nu + j] = 0.5 * rng.normal();
            }
            qp.c[k * nx + i] = 0.1 * rng.normal();
        }
    }
    // stage Hessians [Q S'; S R] = L L' / nz + 0.1 I
    for k in 0..=n {
        let l: Vec<f64> = (0..nz * nz).map(|_| rng.normal()).collect();
        let h = |i: usize, j: usize| {
            let mut s = 0.0;
            for p in 0..nz {
                s += l[i * nz + p] * l[j * nz + p];
            }
            s / nz as f64 + if i == j { 0.1 } else { 0.0 }
        };
        for i in 0..nx {
            for j in 0..nx {
                qp.q_mat[(k * nx + i) * nx + j] = h(i, j);
            }
            qp.q[k * nx + i] = 3.0 * rng.normal();
        }
        if k < n {
            for i in 0..nu {
                for j in 0..nx {
                    qp.s_mat[(k * nu + i) * nx + j] = h(nx + i, j);
                }
                for j in 0..nu {
                    qp.r_mat[(k * nu + i) * nu + j] = h(nx + i, nx + j);
                }
                qp.r[k * nu + i] = 3.0 * rng.normal();
            }
        }
    }
    // a feasible trajectory and bounds around it
    let mut x = qp.x0.clone();
    for k in 0..n {
        let u: Vec<f64> = (0..nu).map(|_| rng.range(-1.0, 1.0)).collect();
        for (j, uj) in u.iter().enumerate() {
            qp.u_lb[k * nu + j] = uj - rng.range(0.05, 0.5);
            qp.u_ub[k * nu + j] = if rng.uniform() < 0.2 { f64::INFINITY } else { uj + rng.range(0.05, 0.5) };
        }
        for i in 0..ng {
            let row = k * ng + i;
            let mut g = 0.0;
            for j in 0..nx {
                let c = rng.normal();
                qp.cg[row * nx + j] = c;
                g += c * x[j];
            }
            for j in 0..nu {
                let d = rng.normal();
                qp.dg[row * nu + j] = d;
                g += d * u[j];
            }
            qp.g_lb[row] = g - rng.range(0.05, 0.5);
            qp.g_ub[row] = g + rng.range(0.05, 0.5);
        }
        let mut xn = vec![0.0; nx];
        for i in 0..nx {
            xn[i] = qp.c[k * nx + i];
            for j in 0..nx {
                xn[i] += qp.a[(k * nx + i) * nx + j] * x[j];
            }
            for j in 0..nu {
                xn[i] += qp.b[(k * nx + i) * nu + j] * u[j];
            }
        }
        x = xn;
        // bounds on some states
        for j in 0..nx {
            if rng.uniform() < 0.3 {
                qp.x_lb[(k + 1) * nx + j] = x[j] - rng.range(0.05, 0.5);
                qp.x_ub[(k + 1) * nx + j] = x[j] + rng.range(0.05, 0.5);
            }
        }
    }
    qp
}

/// Clarabel with tight tolerances (its defaults stop at 1e-9 duality gap, where nearly flat
/// directions of the NMPC's QPs are determined to only ~1e-6).
fn oracle() -> ClarabelQp {
    ClarabelQp::new(ClarabelSettings {
        max_iter: 200,
        tol_gap_abs: 1e-12,
        tol_gap_rel: 1e-12,
        tol_feas: 1e-12,
    })
}

/// Number of inequality sides active (within 1e-7) at the solution.
fn active(qp: &OcpQp, s: &QpSolution) -> usize {
    let mut count = 0;
    let mut check = |v: f64, lb: f64, ub: f64| {
        count += usize::from((v - lb).abs() < 1e-7) + usize::from((v - ub).abs() < 1e-7);
    };
    for (i, v) in s.u.iter().enumerate() {
        check(*v, qp.u_lb[i], qp.u_ub[i]);
    }
    for (i, v) in s.x.iter().enumerate().skip(qp.dims.nx) {
        check(*v, qp.x_lb[i], qp.x_ub[i]);
    }
    count
}

fn assert_same(qp: &OcpQp, a: &QpSolution, b: &QpSolution, what: &str) {
    eprintln!("{what}: objective {:.15e} vs {:.15e}", a.objective, b.objective);
    for (i, (x, y)) in a.x.iter().zip(&b.x).enumerate() {
        assert!((x - y).abs() <= 1e-6, "{what}: x[{i}] {x} vs {y}");
    }
    for (i, (x, y)) in a.u.iter().zip(&b.u).enumerate() {
        assert!((x - y).abs() <= 1e-6, "{what}: u[{i}] {x} vs {y}");
    }
    let rel = (a.objective - b.objective).abs() / b.objective.abs().max(1.0);
    assert!(rel <= 1e-8, "{what}: objective {} vs {} (relative {rel:e})", a.objective, b.objective);
    let _ = qp;
}

/// The dynamics multipliers of two solutions agree (relative to their size): the condensed
/// method recovers them by the adjoint recursion, the Riccati recursion iterates on them.
fn assert_same_multipliers(a: &QpSolution, b: &QpSolution, what: &str) {
    let scale = a.pi.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for (i, (x, y)) in a.pi.iter().zip(&b.pi).enumerate() {
        assert!((x - y).abs() <= 1e-6 * scale, "{what}: pi[{i}] {x} vs {y}");
    }
}

#[test]
fn random_feasible_qps_match_clarabel() {
    let mut rng = Rng::new(20261213);
    let mut total_active = 0;
    let mut cases = 0;
    for n in [5, 15, 50] {
        for nx in [3, 6] {
            for nu in [1, 2] {
                for ng in [0, 1] {
                    let dims = Dims { n, nx, nu, ng };
                    let mut riccati = RiccatiQp::default();
                    let mut condensed = CondensedQp::default();
                    let mut active_set = CondensedQp::active_set();
                    for rep in 0..3 {
                        let qp = random_qp(&mut rng, dims);
                        let (mut a, mut b) = (QpSolution::new(dims), QpSolution::new(dims));
                        let what = format!("{dims:?} #{rep}");
                        assert_eq!(oracle().solve(&qp, &mut b), QpStatus::Solved, "{what}");
                        assert_eq!(
                            riccati.solve(&qp, &mut a),
                            QpStatus::Solved,
                            "{what}: {:?}",
                            riccati.info()
                        );
                        assert_same(&qp, &a, &b, &what);
                        // the dynamics hold and the multipliers satisfy stationarity in u_0
                        assert!(riccati.info().res_eq <= 1e-8, "{what}");
                        // condensing is for short horizons: the random dynamics grow like
                        // 1.2^N, and 50 stages of them leave the dense system ill-conditioned
                        if n <= 15 {
                            for solver in [&mut condensed, &mut active_set] {
                                let mut c = QpSolution::new(dims);
                                let name = solver.name();
                                assert_eq!(
                                    solver.solve(&qp, &mut c),
                                    QpStatus::Solved,
                                    "{what}, {name}: {:?}",
                                    solver.info()
                                );
                                assert_same(&qp, &c, &b, &format!("{what}, {name}"));
                                assert_same_multipliers(&a, &c, &format!("{what}, {name}"));
                            }
                            // the active-set method's own solution, not its fallback's
                            assert_eq!(active_set.fallbacks(), 0, "{what}");
                        }
                        total_active += active(&qp, &a);
                        cases += 1;
                    }
                }
            }
        }
    }
    // the set is not trivial: bounds are active at the solutions
    assert!(total_active >= cases * 2, "{total_active} active bounds over {cases} QPs");
}

#[test]
fn warm_start_gives_the_same_solution() {
    let mut rng = Rng::new(7);
    let dims = Dims { n: 15, nx: 6, nu: 2, ng: 1 };
    let settings = RiccatiSettings { warm_start: true, ..RiccatiSettings::default() };
    let mut warm = RiccatiQp::new(settings.clone()).unwrap();
    let base = random_qp(&mut rng, dims);
    let mut s = QpSolution::new(dims);
    assert_eq!(warm.solve(&base, &mut s), QpStatus::Solved);
    // a perturbed QP, warm started from the last solution
    let mut qp = base.clone();
    for v in qp.q.iter_mut() {
        *v += 0.05 * rng.normal();
    }
    let (mut a, mut b) = (QpSolution::new(dims), QpSolution::new(dims));
    assert_eq!(warm.solve(&qp, &mut a), QpStatus::Solved);
    assert_eq!(oracle().solve(&qp, &mut b), QpStatus::Solved);
    assert_same(&qp, &a, &b, "warm");
    let mut condensed = CondensedQp::new(settings).unwrap();
    let mut c = QpSolution::new(dims);
    assert_eq!(condensed.solve(&base, &mut c), QpStatus::Solved);
    assert_eq!(condensed.solve(&qp, &mut c), QpStatus::Solved);
    assert_same(&qp, &c, &b, "warm, condensed");
    let mut active_set = CondensedQp::active_set();
    assert_eq!(active_set.solve(&qp, &mut c), QpStatus::Solved);
    assert_same(&qp, &c, &b, "active set");
    assert_eq!(active_set.fallbacks(), 0);
}

#[test]
fn unreachable_state_bound_is_infeasible() {
    let mut rng = Rng::new(3);
    for (n, nx, nu) in [(5, 3, 1), (15, 6, 2)] {
        let dims = Dims { n, nx, nu, ng: 0 };
        let mut qp = random_qp(&mut rng, dims);
        // x_2[0] beyond anything the bounded inputs can reach from x_0
        let k = 2;
        qp.x_lb[k * nx] = 1e3;
        qp.x_ub[k * nx] = 1e3 + 1.0;
        let (mut a, mut b) = (QpSolution::new(dims), QpSolution::new(dims));
        assert_eq!(oracle().solve(&qp, &mut b), QpStatus::Infeasible);
        let mut riccati = RiccatiQp::default();
        assert_eq!(riccati.solve(&qp, &mut a), QpStatus::Infeasible, "{dims:?}: {:?}", riccati.info());
        for mut solver in [CondensedQp::default(), CondensedQp::active_set()] {
            let st = solver.solve(&qp, &mut a);
            assert_eq!(st, QpStatus::Infeasible, "{dims:?}, {}: {:?}", solver.name(), solver.info());
        }
    }
}

#[test]
fn crossed_bounds_are_infeasible_and_non_finite_data_is_reported() {
    let mut rng = Rng::new(5);
    let dims = Dims { n: 5, nx: 3, nu: 1, ng: 0 };
    let mut qp = random_qp(&mut rng, dims);
    qp.u_lb[2] = qp.u_ub[2] + 0.1;
    let mut s = QpSolution::new(dims);
    assert_eq!(RiccatiQp::default().solve(&qp, &mut s), QpStatus::Infeasible);
    let mut qp = random_qp(&mut rng, dims);
    qp.a[4] = f64::NAN;
    assert_eq!(RiccatiQp::default().solve(&qp, &mut s), QpStatus::NonFinite);
    assert_eq!(CondensedQp::default().solve(&qp, &mut s), QpStatus::NonFinite);
    assert_eq!(CondensedQp::active_set().solve(&qp, &mut s), QpStatus::NonFinite);
    let mut qp = random_qp(&mut rng, dims);
    qp.u_lb[2] = qp.u_ub[2] + 0.1;
    assert_eq!(CondensedQp::default().solve(&qp, &mut s), QpStatus::Infeasible);
    assert_eq!(CondensedQp::active_set().solve(&qp, &mut s), QpStatus::Infeasible);
}

/// A Hessian that is indefinite on the dynamics (negative curvature in one input) is reported as
/// not convex by both backends, and an indefinite stage Hessian that the rest of the problem
/// makes convex is solved by both, to the same point.
#[test]
fn non_convex_qps_are_reported_by_both_backends() {
    let mut rng = Rng::new(11);
    let dims = Dims { n: 8, nx: 3, nu: 2, ng: 0 };
    let mut qp = random_qp(&mut rng, dims);
    qp.r_mat[3 * 4] -= 50.0;
    let mut s = QpSolution::new(dims);
    assert_eq!(RiccatiQp::default().solve(&qp, &mut s), QpStatus::NonConvex);
    assert_eq!(CondensedQp::default().solve(&qp, &mut s), QpStatus::NonConvex);
    assert_eq!(CondensedQp::active_set().solve(&qp, &mut s), QpStatus::NonConvex);
    // a slightly negative curvature of one input, outweighed by the states it moves
    let mut qp = random_qp(&mut rng, dims);
    qp.r_mat[3 * 4] = -0.02;
    let (mut a, mut b) = (QpSolution::new(dims), QpSolution::new(dims));
    assert_eq!(RiccatiQp::default().solve(&qp, &mut a), QpStatus::Solved);
    assert_eq!(CondensedQp::default().solve(&qp, &mut b), QpStatus::Solved);
    assert_same(&qp, &b, &a, "indefinite stage, convex on the dynamics");
    assert_eq!(CondensedQp::active_set().solve(&qp, &mut b), QpStatus::Solved);
    assert_same(&qp, &b, &a, "indefinite stage, convex on the dynamics (active set)");
}

#[test]
fn settings_are_validated() {
    assert!(RiccatiQp::new(RiccatiSettings { tol: 0.0, ..Default::default() }).is_err());
    assert!(RiccatiQp::new(RiccatiSettings { tau: 1.0, ..Default::default() }).is_err());
    assert!(RiccatiQp::new(RiccatiSettings { max_iter: 0, ..Default::default() }).is_err());
    for mu in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let Err(err) = RiccatiQp::new(RiccatiSettings { cold_start_mu: mu, ..Default::default() }) else {
            panic!("cold_start_mu {mu} accepted");
        };
        assert!(err.to_string().contains("riccati.cold_start_mu"), "{err}");
    }
}

/// The cold-start options change the path, not the solution: from the caller's primal guess
/// (near the solution, far from it, outside the bounds, or non-finite and then ignored), with
/// multipliers from the cost gradient and a smaller barrier, every QP converges to Clarabel's
/// solution.
#[test]
fn cold_start_options_give_the_same_solution() {
    let mut rng = Rng::new(20261222);
    let settings = RiccatiSettings {
        warm_start: false,
        primal_guess: true,
        cold_start_mu: 0.1,
        bound_multipliers_from_gradient: true,
        ..RiccatiSettings::default()
    };
    let mut riccati = RiccatiQp::new(settings.clone()).unwrap();
    let mut condensed = CondensedQp::new(settings).unwrap();
    for n in [5, 15, 50] {
        for (nx, nu, ng) in [(3, 1, 0), (6, 2, 1)] {
            let dims = Dims { n, nx, nu, ng };
            let qp = random_qp(&mut rng, dims);
            let mut exact = QpSolution::new(dims);
            assert_eq!(oracle().solve(&qp, &mut exact), QpStatus::Solved);
            for guess in ["near", "far", "nan"] {
                let mut a = QpSolution::new(dims);
                for (g, e) in a.x.iter_mut().chain(a.u.iter_mut()).zip(exact.x.iter().chain(&exact.u)) {
                    *g = match guess {
                        "near" => e + 0.01 * rng.normal(),
                        "far" => e + 3.0 * rng.normal(),
                        _ => f64::NAN,
                    };
                }
                let what = format!("{dims:?}, guess {guess}");
                let mut c = a.clone();
                assert_eq!(riccati.solve(&qp, &mut a), QpStatus::Solved, "{what}: {:?}", riccati.info());
                assert_same(&qp, &a, &exact, &what);
                if n <= 15 {
                    assert_eq!(
                        condensed.solve(&qp, &mut c),
                        QpStatus::Solved,
                        "{what}: {:?}",
                        condensed.info()
                    );
                    assert_same(&qp, &c, &exact, &format!("{what}, condensed"));
                }
            }
        }
    }
}

/// The NMPC's own QPs along a closed-loop run (RTI on the built-in track; SQP iterations from a
/// cold start add QPs far from the solution).
#[test]
fn closed_loop_nmpc_qps_match_clarabel() {
    let track = Track::builtin();
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    let sqp = Sqp::new(&ocp, SqpSettings::rti(), ClarabelQp::default()).unwrap();
    let mut ctrl = Controller::new(ocp, sqp, MpcSettings::default());
    let car = CarParams::orca();
    let mut x = start_state(&track, 1.0);
    let model = [1.0, 1.0, 1.0];
    let mut riccati = RiccatiQp::default();
    let mut condensed = CondensedQp::default();
    let mut active_set = CondensedQp::active_set();
    let mut compared = 0;
    for k in 0..150 {
        let rep = ctrl.step(&track, &x, &model);
        if k % 5 == 0 {
            let qp = ctrl.sqp.qp();
            let (mut a, mut b) = (QpSolution::new(qp.dims), QpSolution::new(qp.dims));
            assert_eq!(oracle().solve(qp, &mut b), QpStatus::Solved);
            assert_eq!(riccati.solve(qp, &mut a), QpStatus::Solved, "sample {k}: {:?}", riccati.info());
            assert_same(qp, &a, &b, &format!("sample {k}"));
            for solver in [&mut condensed, &mut active_set] {
                let mut c = QpSolution::new(qp.dims);
                let name = solver.name();
                assert_eq!(
                    solver.solve(qp, &mut c),
                    QpStatus::Solved,
                    "sample {k}, {name}: {:?}",
                    solver.info()
                );
                assert_same(qp, &c, &b, &format!("sample {k}, {name}"));
                assert_same_multipliers(&a, &c, &format!("sample {k}, {name}"));
            }
            compared += 1;
        }
        x = Integrator::Rkf45.step(
            |s| glassbox::vehicle::derivative(&car, &Regime::NOMINAL, s, &rep.u),
            &x,
            0.02,
        );
    }
    assert_eq!(compared, 30);
    // the active-set method's own solution: no QP fell back to the interior point
    assert_eq!(active_set.fallbacks(), 0);
}
