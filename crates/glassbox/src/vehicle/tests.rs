use super::*;

/// A deterministic pseudo-random sequence for tests (SplitMix64 mapped to [-1, 1)).
fn uniform(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *seed;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

fn random_state(seed: &mut u64, vmax: f64) -> ([f64; NX], [f64; NU]) {
    let x = [
        2.0 * uniform(seed),
        2.0 * uniform(seed),
        3.0 * uniform(seed),
        vmax * (0.55 + 0.45 * uniform(seed)),
        0.2 * vmax * uniform(seed),
        3.0 * uniform(seed),
    ];
    let u = [0.5 + 0.5 * uniform(seed), 0.35 * uniform(seed)];
    (x, u)
}

#[test]
fn mirrored_state_gives_mirrored_derivative() {
    let mut seed = 7;
    let regimes = [Regime::NOMINAL, Regime::WET, Regime::FLEET, Regime::GRIP];
    for (car, vmax) in [(CarParams::orca(), 2.0), (CarParams::f1tenth(), 8.0)] {
        for regime in &regimes {
            for _ in 0..200 {
                let (x, u) = random_state(&mut seed, vmax);
                let f = derivative(&car, regime, &x, &u);
                let fm = derivative(&car, regime, &mirror_state(&x), &mirror_input(&u));
                let expect = mirror_state(&f);
                for i in 0..NX {
                    let tol = 1e-12 * (1.0 + f[i].abs());
                    assert!(
                        (fm[i] - expect[i]).abs() <= tol,
                        "{} state {i}: {} vs {}",
                        car.name,
                        fm[i],
                        expect[i]
                    );
                }
            }
        }
    }
}

#[test]
fn full_pacejka_shifts_break_the_mirror_symmetry() {
    // orca-dd's horizontal/vertical tyre shifts are not symmetric: the test above must not pass for it,
    // which also shows that the symmetry test can fail.
    let car = CarParams::orca_dd();
    let x = [0.0, 0.0, 0.0, 1.0, 0.05, 0.5];
    let u = [0.5, 0.1];
    let f = derivative(&car, &Regime::NOMINAL, &x, &u);
    let fm = derivative(&car, &Regime::NOMINAL, &mirror_state(&x), &mirror_input(&u));
    assert!((fm[4] + f[4]).abs() > 1e-6);
}

#[test]
fn straight_driving_has_no_lateral_or_yaw_acceleration() {
    for car in [CarParams::orca(), CarParams::f1tenth()] {
        for &(vx, d) in &[(0.5, 0.3), (1.5, 1.0), (3.0, -0.1)] {
            let x = [0.3, -0.2, 0.7, vx, 0.0, 0.0];
            let f = derivative(&car, &Regime::FLEET, &x, &[d, 0.0]);
            assert_eq!(f[4], 0.0, "{} vy'", car.name);
            assert_eq!(f[5], 0.0, "{} omega'", car.name);
            assert!((f[0] - vx * 0.7f64.cos()).abs() < 1e-15);
            assert!((f[2]).abs() == 0.0);
        }
    }
}

#[test]
fn regime_scales_act_on_the_documented_parameters() {
    let car = CarParams::orca();
    let x = [0.0, 0.0, 0.0, 1.2, 0.03, 1.0];
    let u = [0.6, 0.12];
    let z = crate::vehicle::dynamic_input(&x, &u);
    let nominal = accelerations(&car, &Regime::NOMINAL, &z);
    // doubling mass and inertia halves the force-driven part of every acceleration
    let heavy = accelerations(&car, &Regime { mu: 1.0, mass: 2.0, drag: 1.0 }, &z);
    let coupling = [x[4] * x[5], -x[3] * x[5], 0.0];
    for i in 0..3 {
        let expect = 0.5 * (nominal[i] - coupling[i]) + coupling[i];
        assert!((heavy[i] - expect).abs() < 1e-12, "{i}");
    }
    // friction scales the lateral forces: omega' is linear in mu
    let half = accelerations(&car, &Regime { mu: 0.5, mass: 1.0, drag: 1.0 }, &z);
    assert!((half[2] - 0.5 * nominal[2]).abs() < 1e-12);
    // drag enters vx' only
    let drag = accelerations(&car, &Regime { mu: 1.0, mass: 1.0, drag: 3.0 }, &z);
    assert!((drag[0] - (nominal[0] - 2.0 * car.cr2 * x[3] * x[3] / car.m)).abs() < 1e-12);
    assert_eq!(drag[1], nominal[1]);
}

/// Observed order of convergence of `integrator` on a smooth cornering manoeuvre.
fn observed_order(integrator: Integrator, h: f64) -> f64 {
    let car = CarParams::orca();
    let u = [0.4, 0.15];
    let x0 = [0.0, 0.0, 0.3, 1.0, 0.0, 0.0];
    let f = |x: &[f64; NX]| derivative(&car, &Regime::NOMINAL, x, &u);
    let t_end = 0.064;
    let run = |h: f64| {
        let n = (t_end / h).round() as usize;
        let mut x = x0;
        for _ in 0..n {
            x = integrator.step(f, &x, h);
        }
        x
    };
    let exact = {
        let n = 4096;
        let mut x = x0;
        for _ in 0..n {
            x = Integrator::Rkf45.step(f, &x, t_end / n as f64);
        }
        x
    };
    let err = |x: [f64; NX]| (0..NX).map(|i| (x[i] - exact[i]).abs()).fold(0.0, f64::max);
    (err(run(h)) / err(run(h / 2.0))).log2()
}

#[test]
fn runge_kutta_schemes_converge_at_their_orders() {
    let p_euler = observed_order(Integrator::Euler, 0.001);
    let p_rk4 = observed_order(Integrator::Rk4 { substeps: 1 }, 0.004);
    let p_rkf = observed_order(Integrator::Rkf45, 0.008);
    assert!((p_euler - 1.0).abs() < 0.15, "euler order {p_euler}");
    assert!((p_rk4 - 4.0).abs() < 0.3, "rk4 order {p_rk4}");
    assert!((p_rkf - 5.0).abs() < 0.4, "rkf45 order {p_rkf}");
}

#[test]
fn rk4_substeps_equal_repeated_steps() {
    let car = CarParams::f1tenth();
    let u = [0.5, 0.2];
    let f = |x: &[f64; NX]| derivative(&car, &Regime::NOMINAL, x, &u);
    let x0 = [0.0, 0.0, 0.0, 4.0, 0.1, 0.5];
    let a = Integrator::Rk4 { substeps: 4 }.step(f, &x0, 0.02);
    let mut b = x0;
    for _ in 0..4 {
        b = Integrator::Rk4 { substeps: 1 }.step(f, &b, 0.005);
    }
    assert_eq!(a, b);
}

#[test]
fn parsing_names_and_regimes() {
    let err = CarParams::by_name("orka").unwrap_err().to_string();
    assert!(err.contains("orka") && err.contains("orca, orca-dd, f1tenth"), "{err}");
    assert_eq!(Integrator::parse("rk4:8").unwrap(), Integrator::Rk4 { substeps: 8 });
    assert!(Integrator::parse("rk5").unwrap_err().to_string().contains("rk5"));
    let r = Regime::parse("mu=0.5, drag=1.4").unwrap();
    assert_eq!(r, Regime { mu: 0.5, mass: 1.0, drag: 1.4 });
    assert!(Regime::parse("mu=abc").unwrap_err().to_string().contains("abc"));
    assert!(Regime::parse("grip=2").unwrap_err().to_string().contains("grip"));
    assert!(Regime::parse("mu=nan").is_err());
}

#[test]
fn f1tenth_derivation_reproduces_the_table() {
    // DESIGN §2.1: the published numbers follow from the f1tenth_gym constants.
    let (m, lf, lr, mu, g) = (3.74, 0.15875, 0.17145, 1.0489, 9.81);
    let (fzf, fzr) = (m * g * lr / (lf + lr), m * g * lf / (lf + lr));
    let car = CarParams::f1tenth();
    assert!((mu * fzf - car.front.d).abs() < 0.01);
    assert!((mu * fzr - car.rear.d).abs() < 0.01);
    assert!((mu * 4.718 * fzf / (1.2 * car.front.d) - car.front.b).abs() < 0.01);
    assert!((mu * 5.4562 * fzr / (1.2 * car.rear.d) - car.rear.b).abs() < 0.01);
    // top speed at full duty about 20 m/s
    let top = |v: f64| (car.cm1 - car.cm2 * v) - car.cr0 - car.cr2 * v * v;
    assert!(top(19.9) > 0.0 && top(20.1) < 0.0);
}
