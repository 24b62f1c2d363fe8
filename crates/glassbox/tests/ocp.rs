//! The OCP's stage function: values equal one explicit-Euler step of the generic model, and the
//! Jacobians match central differences.

use glassbox::control::ocp::{Ocp, OcpSettings, StageEval};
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
