//! The joint state and weight filter: its simplex projection, its prediction and Jacobian
//! against finite differences and the plant's integrator, and what it learns from noisy
//! measurements.

use glassbox::adaptation::implied_regime;
use glassbox::control::factory::SolverKind;
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::driver::EstimatorChoice;
use glassbox::estimation::joint::project_simplex;
use glassbox::estimation::{JointEkf, JointSettings};
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::util::rng::Rng;
use glassbox::vehicle::{self, CarParams, Integrator, Regime, NX};
use std::path::PathBuf;

fn library() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid")
}

/// The exact specialists (Tier 1) and their ensemble OCP at sample time `ts`.
fn tier1(ts: f64) -> (Ocp, Vec<Regime>) {
    let car = CarParams::orca();
    let set = load_tier(&car, Tier::Ode, &library()).unwrap();
    let ocp = Ocp::ensemble(car, &set.refs(), OcpSettings { ts, ..OcpSettings::default() }).unwrap();
    (ocp, set.regimes.clone())
}

#[test]
fn the_simplex_projection_is_the_nearest_point_of_the_simplex() {
    let mut buf = [0.0; 8];
    for (x, want) in [
        (vec![0.5, 0.5], vec![0.5, 0.5]),
        (vec![2.0, 0.0], vec![1.0, 0.0]),
        (vec![0.6, 0.6, -1.0], vec![0.5, 0.5, 0.0]),
        (vec![0.0, 0.0, 0.0, 0.0], vec![0.25; 4]),
    ] {
        let mut w = x.clone();
        project_simplex(&mut w, &mut buf[..x.len()]);
        for (a, b) in w.iter().zip(&want) {
            assert!((a - b).abs() < 1e-12, "{x:?}: {w:?} against {want:?}");
        }
    }
    // random points of several sizes: on the simplex, and no random simplex point is nearer
    let mut rng = Rng::new(3);
    for n in [2, 3, 8, 17] {
        let mut buf = vec![0.0; n];
        for _ in 0..50 {
            let x: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
            let mut w = x.clone();
            project_simplex(&mut w, &mut buf);
            assert!(w.iter().all(|v| *v >= 0.0));
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12 * n as f64);
            let d = |p: &[f64]| x.iter().zip(p).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
            for _ in 0..20 {
                let mut q: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
                let s: f64 = q.iter().sum();
                q.iter_mut().for_each(|v| *v /= s);
                assert!(d(&w) <= d(&q) + 1e-12, "n {n}: a nearer simplex point");
            }
        }
    }
}

#[test]
fn the_heun_transition_and_its_jacobian_match_finite_differences() {
    let (ocp, regimes) = tier1(0.02);
    let n = ocp.np;
    let m = NX + n;
    let mut rng = Rng::new(11);
    for heun in [true, false] {
        let settings = JointSettings { heun, ..JointSettings::with_measurement_sigma(0.05) };
        let mut f = JointEkf::new(&ocp, settings, &vec![1.0 / n as f64; n]).unwrap();
        for _ in 0..5 {
            let x = [
                rng.normal(),
                rng.normal(),
                0.5 * rng.normal(),
                1.0 + 0.5 * rng.uniform(),
                0.1 * rng.normal(),
                rng.normal(),
            ];
            let u = [0.2 + 0.2 * rng.uniform(), 0.2 * rng.normal()];
            let mut w: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
            let s: f64 = w.iter().sum();
            w.iter_mut().for_each(|v| *v /= s);
            f.set_estimate(&x, &w);
            let (_, phi) = f.transition(&ocp, &u);
            let phi = phi.to_vec();
            for j in 0..m {
                let h = 1e-6;
                let mut at = |d: f64| {
                    let (mut xp, mut wp) = (x, w.clone());
                    if j < NX {
                        xp[j] += d;
                    } else {
                        wp[j - NX] += d;
                    }
                    f.set_estimate(&xp, &wp);
                    f.transition(&ocp, &u).0
                };
                let (hi, lo) = (at(h), at(-h));
                for i in 0..NX {
                    let fd = (hi[i] - lo[i]) / (2.0 * h);
                    let tol = 1e-5 * (1.0 + fd.abs());
                    assert!(
                        (phi[i * m + j] - fd).abs() < tol,
                        "heun {heun}: dF[{i}]/ds[{j}] {} fd {fd}",
                        phi[i * m + j]
                    );
                }
            }
            // the weights' rows are the identity
            for i in NX..m {
                for j in 0..m {
                    assert_eq!(phi[i * m + j], if i == j { 1.0 } else { 0.0 });
                }
            }
        }
    }
    let _ = regimes;
}

#[test]
fn the_heun_prediction_is_second_order_against_the_plants_integrator() {
    // one step of the filter's prediction against RK4 (the plant's, 4 sub-steps), with the
    // nominal specialist's weight at 1: halving Ts divides Heun's local error by ~8, Euler's by ~4
    let car = CarParams::orca();
    let x = [0.0, 0.0, 0.3, 1.8, 0.15, 3.0];
    let u = [0.35, 0.25];
    let err = |ts: f64, heun: bool| {
        let (ocp, regimes) = tier1(ts);
        let n = ocp.np;
        let mut w = vec![0.0; n];
        w[regimes.iter().position(|r| *r == Regime::NOMINAL).unwrap()] = 1.0;
        let settings = JointSettings { heun, ..JointSettings::with_measurement_sigma(0.05) };
        let mut f = JointEkf::new(&ocp, settings, &w).unwrap();
        f.set_estimate(&x, &w);
        let (next, _) = f.transition(&ocp, &u);
        let truth = Integrator::Rk4 { substeps: 16 }.step(
            |s: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, s, &u),
            &x,
            ts,
        );
        next.iter().zip(&truth).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt()
    };
    let (h1, h2) = (err(0.02, true), err(0.01, true));
    let (e1, e2) = (err(0.02, false), err(0.01, false));
    eprintln!("one-step error: heun {h1:.3e} -> {h2:.3e}, euler {e1:.3e} -> {e2:.3e}");
    assert!(h1 / h2 > 6.0 && h1 / h2 < 10.0, "heun ratio {}", h1 / h2);
    assert!(e1 / e2 > 3.0 && e1 / e2 < 5.0, "euler ratio {}", e1 / e2);
    assert!(h1 < 0.2 * e1, "heun {h1} is not far below euler {e1}");
}

/// Noisy measurements (sigma 0.05) of the plant under exciting inputs; the regime switches from
/// nominal to wet at `switch` s. Returns the implied mu and grip per sample, and the samples at
/// which the filter was re-acquiring after a covariance reset.
fn implied_mu_on_noisy_plant(seed: u64, switch: f64, steps: usize) -> (Vec<[f64; 2]>, Vec<usize>) {
    let car = CarParams::orca();
    let (ocp, regimes) = tier1(0.02);
    let n = ocp.np;
    let mut w0 = vec![0.0; n];
    w0[regimes.iter().position(|r| *r == Regime::NOMINAL).unwrap()] = 1.0;
    // this plant's gentle steering (0.2 rad at 1.2 m/s) excites less than a closed-loop lap's
    // corners: the reset's threshold is lowered from its default 1.5
    let settings = JointSettings { nis_threshold: 1.2, ..JointSettings::with_measurement_sigma(0.05) };
    let mut f = JointEkf::new(&ocp, settings, &w0).unwrap();
    let mut rng = Rng::new(seed);
    let measure =
        |x: &[f64; NX], rng: &mut Rng| -> [f64; NX] { std::array::from_fn(|j| x[j] + 0.05 * rng.normal()) };
    let wet = Regime { mu: 0.5, ..Regime::NOMINAL };
    let mut x = [0.0, 0.0, 0.0, 1.2, 0.0, 0.0];
    let mut duty: f64 = 0.3;
    let mut u_last = [duty, 0.0];
    let mut mus = Vec::with_capacity(steps);
    let mut reacquiring = Vec::new();
    for step in 0..steps {
        let t = step as f64 * 0.02;
        f.step(&ocp, &u_last, &measure(&x, &mut rng));
        let (theta, grip) = implied_regime(f.weights(), &regimes);
        mus.push([theta[0], grip]);
        if f.reacquiring() {
            reacquiring.push(step);
        }
        // a speed loop around 1.2 m/s with a random walk on top (the plant stays in the
        // specialists' box without resets, which the filter would see as jumps)
        duty = (duty + 0.02 * rng.normal() + 0.05 * (1.2 - x[3])).clamp(0.1, 0.5);
        let steer = 0.2 * (2.0 * std::f64::consts::PI * (0.3 + 0.2 * (0.1 * t).sin()) * t).sin();
        let u = [duty, steer];
        let regime = if t < switch { Regime::NOMINAL } else { wet };
        x = Integrator::Rk4 { substeps: 4 }.step(
            |s: &[f64; NX]| vehicle::derivative(&car, &regime, s, &u),
            &x,
            0.02,
        );
        u_last = u;
    }
    (mus, reacquiring)
}

#[test]
fn on_noisy_measurements_the_joint_filter_holds_the_grip_and_finds_the_wet_one() {
    // measured (3 seeds): nominal implied mu within 0.967 .. 1.021; the wet grip 0.72-0.76 after
    // 2 s and 0.53-0.55 at the end, 18-20 s after the switch (with the Euler prediction,
    // `heun: false`, the nominal grip is biased low: docs/closed-loop.md)
    for seed in 1..=3 {
        let (v, reacquiring) = implied_mu_on_noisy_plant(seed, 20.0, 2000);
        // no reset before the switch; one within 1 s after it, then 0.5 s (25 samples) of
        // re-acquisition (no faster estimator here: the filter goes on alone)
        let first = *reacquiring.first().unwrap_or_else(|| panic!("seed {seed}: no reset after the switch"));
        assert!((1000..1050).contains(&first), "seed {seed}: first reset at sample {first}");
        assert!(reacquiring.windows(2).take(24).all(|w| w[1] == w[0] + 1), "seed {seed}: {reacquiring:?}");
        let (lo, hi) = v[50..1000].iter().fold((f64::MAX, f64::MIN), |(a, b), m| (a.min(m[0]), b.max(m[0])));
        let grip_2s = v[1100][1];
        let grip_end = v[1900..].iter().map(|m| m[1]).sum::<f64>() / 100.0;
        eprintln!("seed {seed}: nominal implied mu {lo:.3} .. {hi:.3}; wet grip after 2 s {grip_2s:.3}, at the end {grip_end:.3}");
        assert!(lo > 0.9 && hi < 1.1, "seed {seed}: nominal implied mu {lo:.3} .. {hi:.3}");
        assert!(
            grip_2s < 0.85,
            "seed {seed}: the grip has not left the nominal 2 s after the switch: {grip_2s:.3}"
        );
        assert!((grip_end - 0.5).abs() < 0.1, "seed {seed}: wet grip {grip_end:.3} at the end");
    }
}

#[test]
fn bad_joint_settings_are_refused_with_the_field() {
    let (ocp, _) = tier1(0.02);
    let n = ocp.np;
    let d = JointSettings::with_measurement_sigma(0.05);
    for (s, field) in [
        (JointSettings { weight_sigma: -1.0, ..d }, "joint.weight_sigma"),
        (JointSettings { weight_sigma: f64::NAN, ..d }, "joint.weight_sigma"),
        (JointSettings { prior_sigma: 0.0, ..d }, "joint.prior_sigma"),
        (JointSettings { nis_alpha: 0.0, ..d }, "joint.nis_alpha"),
        (JointSettings { nis_threshold: 0.5, ..d }, "joint.nis_threshold"),
        (JointSettings { reset_sigma: f64::INFINITY, ..d }, "joint.reset_sigma"),
        (JointSettings { reseed_s: -1.0, ..d }, "joint.reseed_s"),
        (JointSettings { reseed_s: f64::NAN, ..d }, "joint.reseed_s"),
        (JointSettings { process_sigma: [f64::NAN; NX], ..d }, "joint.process_sigma"),
    ] {
        let e = JointEkf::new(&ocp, s, &vec![1.0 / n as f64; n]).err().expect("accepted");
        assert!(e.to_string().contains(field), "{field}: {e}");
    }
    assert!(JointEkf::new(&ocp, d, &[1.0]).is_err(), "one weight for {n} specialists accepted");
    let physics = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    assert!(JointEkf::new(&physics, d, &[1.0, 1.0, 1.0]).is_err(), "a physics OCP accepted");
}

#[test]
fn in_closed_loop_the_joint_filter_sets_the_weights_and_holds_the_nominal_blend() {
    // Tier 2 (sigma 0.05 on every state, the controller's too), ETHZ, nominal, RTI: the Governor
    // with the EKF implies mu 0.60 on average (measured), the joint filter 0.99
    use glassbox::prelude::*;
    let spec = ExperimentSpec {
        tier: Tier::NoisyOde,
        scenario: Scenario::Nominal,
        solver: SolverKind::Rti,
        estimator: EstimatorChoice::Joint,
        track: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/ethz").display().to_string(),
        duration: Some(20.0),
        library: Some(library()),
        ..Default::default()
    };
    let p = spec.prepare(&[ControllerKind::Adaptive]).unwrap();
    let (run, _) = p.run(ControllerKind::Adaptive, None, |_| {}).unwrap();
    let s = &run.summary;
    assert_eq!(s.estimation.as_ref().map(|e| e.estimator.as_str()), Some("joint"));
    assert!(s.warnings.iter().all(|w| !w.contains("joint")), "{:?}", s.warnings);
    assert_eq!(s.off_track_steps, 0);
    let mu: Vec<f64> = run.samples.iter().filter(|x| x.t >= 1.0).map(|x| x.belief[0]).collect();
    let (lo, hi) = mu.iter().fold((f64::MAX, f64::MIN), |(a, b), m| (a.min(*m), b.max(*m)));
    assert!(lo > 0.9 && hi < 1.1, "implied mu {lo:.3} .. {hi:.3}");
    // the frozen baseline keeps its weights (the EKF estimates its state)
    let (frozen, _) = p.run(ControllerKind::Frozen, None, |_| {}).unwrap();
    let w0 = &frozen.weights[..frozen.weights.len() / frozen.samples.len()];
    assert!(frozen.weights.chunks(w0.len()).all(|w| w == w0), "the frozen weights moved");
    assert_eq!(frozen.summary.estimation.as_ref().map(|e| e.estimator.as_str()), Some("ekf"));
    // an unknown estimator names the valid ones
    let _ = spec;
    let e = ExperimentSpec::from_json(r#"{"estimator": "ukf"}"#).unwrap_err().to_string();
    assert!(e.contains("settings.estimator") && e.contains("joint"), "{e}");
}

#[test]
fn after_a_shift_the_governor_reseeds_the_joint_filter_and_the_wet_regime_is_found_sooner() {
    // ETHZ, tier 2, wet, seed 3, RTI: the reset comes 0.24 s after the shift; re-seeded from
    // the Governor for 0.5 s the implied mu is 0.515 on average after the shift (measured), the
    // filter alone 0.576
    use glassbox::prelude::*;
    let spec = ExperimentSpec {
        tier: Tier::NoisyOde,
        scenario: Scenario::Wet,
        solver: SolverKind::Rti,
        estimator: EstimatorChoice::Joint,
        seed: 3,
        track: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/ethz").display().to_string(),
        library: Some(library()),
        ..Default::default()
    };
    let mut p = spec.prepare(&[ControllerKind::Adaptive]).unwrap();
    let mut post_mu = |reseed_s: f64| {
        p.settings.joint = p.settings.joint.map(|j| JointSettings { reseed_s, ..j });
        let (run, _) = p.run(ControllerKind::Adaptive, None, |_| {}).unwrap();
        let s = &run.summary;
        assert_eq!(s.off_track_steps, 0, "reseed {reseed_s}");
        let resets = s.estimation.as_ref().and_then(|e| e.covariance_resets.clone()).unwrap();
        let shift = s.shift_at_s.unwrap();
        assert!(
            resets.first().is_some_and(|t| (shift..shift + 0.5).contains(t)),
            "resets {resets:?}, shift {shift}"
        );
        s.belief_post.unwrap()[0]
    };
    let (with, without) = (post_mu(0.5), post_mu(0.0));
    assert!((with - 0.5).abs() < 0.03, "re-seeded: implied mu {with:.3} after the shift");
    assert!(
        without - 0.5 > 2.0 * (with - 0.5).abs(),
        "alone {without:.3} is not clearly slower than re-seeded {with:.3}"
    );
}

#[test]
fn the_preparation_and_the_feedback_are_the_step_split_in_two() {
    // prepared between samples (twice is once) and corrected at the measurement, the filter is
    // the one-call step bit for bit
    let (ocp, _) = tier1(0.02);
    let n = ocp.np;
    let settings = JointSettings::with_measurement_sigma(0.05);
    let w = vec![1.0 / n as f64; n];
    let (mut a, mut b) =
        (JointEkf::new(&ocp, settings, &w).unwrap(), JointEkf::new(&ocp, settings, &w).unwrap());
    let mut rng = Rng::new(5);
    for _ in 0..50 {
        let y = [
            rng.normal(),
            rng.normal(),
            rng.normal(),
            1.2 + 0.1 * rng.normal(),
            0.05 * rng.normal(),
            rng.normal(),
        ];
        let u = [0.3, 0.1 * rng.normal()];
        a.step(&ocp, &u, &y);
        b.prepare(&ocp, &u);
        b.prepare(&ocp, &u);
        b.feedback(&y);
        assert_eq!(a.state(), b.state());
        assert_eq!(a.weights(), b.weights());
    }
}
