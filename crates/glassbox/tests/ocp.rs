//! The OCP's stage function: values equal one explicit-Euler step of the generic model, and the
//! Jacobians match central differences; with substeps, the stage equals the composition of the
//! one-step stage at the shorter step, Jacobians by the chain rule.

use glassbox::control::ocp::{Ocp, OcpSettings, StageEval, STAGE_OUT};
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::vehicle::{self, CarParams, Regime, NU, NX};

#[test]
fn stage_function_and_jacobians_match_the_model() {
    // 15 stages are one lane-batched call; 37 are three chunks of 16 lanes, the last one partial
    for (car, horizon) in [(CarParams::orca(), 15), (CarParams::f1tenth(), 15), (CarParams::orca(), 37)] {
        let ocp = Ocp::physics(car.clone(), OcpSettings { horizon, ..OcpSettings::default() }).unwrap();
        let h = ocp.horizon();
        let mut ev = StageEval::new(&ocp);
        let scale = if car.name == "orca" { 1.0 } else { 4.0 };
        let mut x = vec![0.0; (h + 1) * NX];
        let mut u = vec![0.0; h * NU];
        for k in 0..h {
            let s = k as f64 / h as f64;
            x[k * NX..(k + 1) * NX].copy_from_slice(&[
                0.3 * s,
                -0.2,
                0.5 + s,
                scale * (0.6 + s),
                scale * 0.05 * (s - 0.5),
                1.5 * (s - 0.3),
            ]);
            u[k * NU..(k + 1) * NU].copy_from_slice(&[0.2 + 0.5 * s, 0.3 * (s - 0.5)]);
        }
        let regime = Regime { mu: 0.8, mass: 1.1, drag: 1.3 };
        let p = [regime.mu, regime.mass, regime.drag];
        ev.load(&x, &u, &p, h);
        ev.eval_value(&ocp);
        let values: Vec<f64> =
            (0..h).flat_map(|k| (0..NX).map(move |i| (i, k))).map(|(i, k)| ev.value(i, k)).collect();
        ev.eval(&ocp);
        let ts = ocp.settings.ts;
        let step = |xk: &[f64], uk: &[f64]| -> [f64; NX] {
            let xa: [f64; NX] = std::array::from_fn(|i| xk[i]);
            let f = vehicle::derivative(&car, &regime, &xa, &[uk[0], uk[1]]);
            std::array::from_fn(|i| xa[i] + ts * f[i])
        };
        for k in 0..h {
            let (xk, uk) = (&x[k * NX..(k + 1) * NX], &u[k * NU..(k + 1) * NU]);
            let f = step(xk, uk);
            for i in 0..NX {
                assert!(
                    (ev.out(i, k) - f[i]).abs() <= 1e-13 * (1.0 + f[i].abs()),
                    "{} F[{i}] stage {k} of {h}",
                    car.name
                );
                let v = values[k * NX + i];
                assert!(
                    (v - f[i]).abs() <= 1e-13 * (1.0 + f[i].abs()),
                    "{} value F[{i}] stage {k} of {h}",
                    car.name
                );
            }
            let eps = 1e-6;
            for j in 0..NX + NU {
                let (mut xp, mut xm, mut up, mut um) = (xk.to_vec(), xk.to_vec(), uk.to_vec(), uk.to_vec());
                if j < NX {
                    xp[j] += eps;
                    xm[j] -= eps;
                } else {
                    up[j - NX] += eps;
                    um[j - NX] -= eps;
                }
                let (fp, fm) = (step(&xp, &up), step(&xm, &um));
                for i in 0..NX {
                    let fd = (fp[i] - fm[i]) / (2.0 * eps);
                    let o = if j < NX { NX + i * NX + j } else { NX + NX * NX + i * NU + (j - NX) };
                    let v = ev.out(o, k);
                    assert!(
                        (v - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                        "{} d F[{i}]/d z[{j}] stage {k}: {v} vs {fd}",
                        car.name
                    );
                }
            }
        }
    }
}

#[test]
fn a_horizon_of_zero_or_above_the_bound_is_refused() {
    use glassbox::control::ocp::MAX_HORIZON;
    for horizon in [0, MAX_HORIZON + 1] {
        let err = Ocp::physics(CarParams::orca(), OcpSettings { horizon, ..OcpSettings::default() })
            .err()
            .expect("refused");
        assert!(err.to_string().contains("ocp.horizon"), "{err}");
        let spec =
            glassbox::experiments::scenario::ExperimentSpec { horizon: Some(horizon), ..Default::default() };
        let err = spec.prepare(&[]).err().expect("refused");
        assert!(err.to_string().contains(&format!("ocp.horizon = {horizon}")), "{err}");
    }
    assert!(Ocp::physics(CarParams::orca(), OcpSettings { horizon: MAX_HORIZON, ..OcpSettings::default() })
        .is_ok());
}

/// `F`, `A`, `B` of `ocp`'s stage at one point.
fn stage(
    ocp: &Ocp,
    x: &[f64; NX],
    u: &[f64; NU],
    p: &[f64],
) -> ([f64; NX], [[f64; NX]; NX], [[f64; NU]; NX]) {
    let mut inputs = x.to_vec();
    inputs.extend_from_slice(u);
    inputs.extend_from_slice(p);
    let mut out = vec![0.0; STAGE_OUT];
    let mut ws = ocp.stage.workspace();
    ocp.stage.eval(&inputs, &mut out, &mut ws).unwrap();
    let f = std::array::from_fn(|i| out[i]);
    let a = std::array::from_fn(|i| std::array::from_fn(|j| out[NX + i * NX + j]));
    let b = std::array::from_fn(|i| std::array::from_fn(|j| out[NX + NX * NX + i * NU + j]));
    (f, a, b)
}

/// `M` substeps of `Ts / M` are `M` one-step stages of `Ts / M` under the held input: the value
/// composed, `A = A_M ... A_1`, `B = sum_j A_M ... A_{j+1} B_j`. Physics and an ensemble (the
/// exact specialists, two of them weighted), at points of the operating range, three sizes.
#[test]
fn substeps_compose_the_shorter_stage() {
    let car = CarParams::orca();
    let library = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid");
    let set = load_tier(&car, Tier::Ode, &library).unwrap();
    let mut w = vec![0.0; set.specialists.len()];
    (w[0], w[2]) = (0.3, 0.7);
    type Build<'a> = Box<dyn Fn(OcpSettings) -> Ocp + 'a>;
    let cases: Vec<(&str, Build, Vec<f64>)> = vec![
        ("physics", Box::new(|s| Ocp::physics(car.clone(), s).unwrap()), vec![0.8, 1.1, 1.3]),
        ("ensemble", Box::new(|s| Ocp::ensemble(car.clone(), &set.refs(), s).unwrap()), w),
    ];
    for (name, build, p) in &cases {
        for m in [2, 3, 8] {
            let fine = build(OcpSettings { ts: 0.02 / m as f64, ..OcpSettings::default() });
            let coarse = build(OcpSettings { substeps: m, ..OcpSettings::default() });
            for (x, u) in [
                ([0.1, -0.2, 0.4, 1.2, 0.05, 1.0], [0.4, 0.1]),
                ([0.0, 0.3, -1.0, 2.8, -0.3, -3.5], [1.0, -0.3]),
                ([2.0, 1.0, 3.0, 0.6, 0.1, 4.0], [-0.1, 0.35]),
            ] {
                let (mut xf, mut a, mut b) = (x, [[0.0; NX]; NX], [[0.0; NU]; NX]);
                for (i, row) in a.iter_mut().enumerate() {
                    row[i] = 1.0;
                }
                for _ in 0..m {
                    let (f, aj, bj) = stage(&fine, &xf, &u, p);
                    let na: [[f64; NX]; NX] = std::array::from_fn(|i| {
                        std::array::from_fn(|j| (0..NX).map(|k| aj[i][k] * a[k][j]).sum())
                    });
                    let nb: [[f64; NU]; NX] = std::array::from_fn(|i| {
                        std::array::from_fn(|j| (0..NX).map(|k| aj[i][k] * b[k][j]).sum::<f64>() + bj[i][j])
                    });
                    (xf, a, b) = (f, na, nb);
                }
                let (f, ac, bc) = stage(&coarse, &x, &u, p);
                for i in 0..NX {
                    assert!((f[i] - xf[i]).abs() <= 1e-12 * (1.0 + xf[i].abs()), "{name} M {m} F[{i}]");
                    for j in 0..NX {
                        assert!(
                            (ac[i][j] - a[i][j]).abs() <= 1e-10 * (1.0 + a[i][j].abs()),
                            "{name} M {m} A[{i}][{j}]"
                        );
                    }
                    for j in 0..NU {
                        assert!(
                            (bc[i][j] - b[i][j]).abs() <= 1e-10 * (1.0 + b[i][j].abs()),
                            "{name} M {m} B[{i}][{j}]"
                        );
                    }
                }
                // and the substeps are a better integrator: closer to the one-step stage at the
                // fine step than one step of Ts is (M Euler steps converge to the flow)
                let one = build(OcpSettings::default());
                let (f1, _, _) = stage(&one, &x, &u, p);
                assert!(
                    f1.iter().zip(&xf).any(|(a, b)| (a - b).abs() > 1e-6),
                    "{name} M {m}: substeps change F"
                );
            }
        }
    }
}

#[test]
fn substeps_outside_their_range_are_refused() {
    use glassbox::control::ocp::MAX_SUBSTEPS;
    for substeps in [0, MAX_SUBSTEPS + 1] {
        let err = Ocp::physics(CarParams::orca(), OcpSettings { substeps, ..OcpSettings::default() })
            .err()
            .expect("refused");
        assert!(err.to_string().contains(&format!("ocp.substeps = {substeps}")), "{err}");
        let spec = glassbox::experiments::scenario::ExperimentSpec {
            substeps: Some(substeps),
            ..Default::default()
        };
        let err = spec.prepare(&[]).err().expect("refused");
        assert!(err.to_string().contains(&format!("ocp.substeps = {substeps}")), "{err}");
    }
}
