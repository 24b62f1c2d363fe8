//! Real time and state estimation: a latency of 0 is the synchronous run bit for bit, a solve cut
//! by its deadline still returns a plan within the input bounds, the EKF recovers the truth from
//! exact measurements and is consistent (its NEES inside the chi-square band) with noisy ones,
//! and bad latencies and deadlines are refused before any work.

use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::factory::SolverKind;
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::solver::{Params, SolveStatus};
use glassbox::control::sqp::{Sqp, SqpSettings};
use glassbox::driver::{Driver, DriverSettings, Law};
use glassbox::driver::{EstimatorChoice, GovernorInput};
use glassbox::estimation::{nees, Ekf, EkfSettings};
use glassbox::experiments::scenario::{ControllerKind, ExperimentSpec};
use glassbox::simulation::{self, start_state, Latency, RealTime, SimConfig};
use glassbox::track::Track;
use glassbox::util::rng::Rng;
use glassbox::vehicle::{CarParams, Regime, NX};

/// `cfg` on the built-in track, driven by the physics RTI controller at the nominal regime with
/// the controller's `settings`.
fn run_physics(cfg: &SimConfig, settings: DriverSettings) -> simulation::Run {
    let ocp = Ocp::physics(cfg.car.clone(), OcpSettings::default()).unwrap();
    let sqp = Sqp::new(&ocp, SqpSettings::rti(), RiccatiQp::default()).unwrap();
    let law = Law::Physics(Controller::new(ocp, sqp, MpcSettings { v_ref: 1.0 }), Regime::NOMINAL);
    let mut driver = Driver::new(law, settings).unwrap();
    simulation::run(cfg, &Track::builtin(), &mut driver, |_| {})
}

fn physics_run(real_time: RealTime) -> simulation::Run {
    let cfg = SimConfig::steady(CarParams::orca(), Regime::WET, 6.0, 1.0);
    run_physics(&cfg, DriverSettings { real_time, ..Default::default() })
}

#[test]
fn latency_zero_is_the_synchronous_run_bit_for_bit() {
    let sync = physics_run(RealTime::default());
    let zero = physics_run(RealTime { latency: Latency::Fixed(0.0), delay_compensation: true });
    let a = simulation::to_csv(&sync.samples, &sync.weights, 0, false);
    let b = simulation::to_csv(&zero.samples, &zero.weights, 0, false);
    assert_eq!(a, b);
    // and a latency moves the plant differently (the check can fail)
    let late = physics_run(RealTime { latency: Latency::Fixed(0.015), delay_compensation: false });
    assert_ne!(a, simulation::to_csv(&late.samples, &late.weights, 0, false));
}

#[test]
fn a_latency_above_the_sample_time_skips_samples_and_delivers_every_input() {
    // 50 ms: the controller starts a solve every third sample and its input arrives 50 ms later
    let run = physics_run(RealTime { latency: Latency::Fixed(0.05), delay_compensation: false });
    let rt = run.summary.real_time.as_ref().unwrap();
    assert_eq!(rt.solves + rt.busy_samples, run.samples.len());
    assert_eq!(rt.solves, run.samples.len().div_ceil(3));
    assert!(run.samples[1].latency_ms.is_nan() && run.samples[3].latency_ms == 50.0);
    // the input computed at sample 0 is in force from 50 ms (sample 2's interval) on
    let u0 = run.samples[0].u;
    assert_eq!(run.samples[2].u, run.samples[3].u);
    assert_ne!(run.samples[2].u, u0);
}

#[test]
fn a_solve_cut_by_its_deadline_returns_a_plan_within_the_input_bounds() {
    let car = CarParams::orca();
    let track = Track::builtin();
    let ocp = Ocp::physics(car.clone(), OcpSettings::default()).unwrap();
    let lim = ocp.limits();
    let h = ocp.horizon();
    // a budget far below one iteration: the first iteration runs, then the deadline cuts
    let settings = SqpSettings { deadline_s: Some(1e-9), ..SqpSettings::default() };
    let mut sqp = Sqp::new(&ocp, settings, RiccatiQp::default()).unwrap();
    let mut rng = Rng::new(7);
    let mut cut = 0;
    for _ in 0..20 {
        // a state off the centre line, so that the solve has work to do
        let mut x = start_state(&track, 1.0);
        x[1] += 0.1 * rng.normal();
        x[2] += 0.3 * rng.normal();
        let mut reference = vec![[0.0; 2]; h];
        track.reference_into(0.0, 1.0, ocp.settings.ts, &mut reference);
        let p = Params { x0: &x, u_prev: &[0.2, 0.0], reference: &reference, model: &[1.0, 1.0, 1.0] };
        sqp.reset();
        let info = sqp.solve(&ocp, &p);
        assert!(info.status.usable(), "{:?}", info.status);
        if info.status == SolveStatus::Deadline {
            cut += 1;
            assert_eq!(info.iterations, 1);
        }
        let (_, u) = sqp.plan();
        for k in 0..h {
            let (d, delta) = (u[2 * k], u[2 * k + 1]);
            assert!(d >= lim.duty[0] - 1e-9 && d <= lim.duty[1] + 1e-9, "duty {d}");
            assert!(delta.abs() <= lim.steer + 1e-9, "steering {delta}");
            let prev = if k == 0 { 0.0 } else { u[2 * k - 1] };
            assert!((delta - prev).abs() <= lim.steer_rate * ocp.settings.ts + 1e-9, "steering rate");
        }
    }
    assert!(cut > 0, "no solve was cut by the deadline");
    // a deadline of 0, negative or NaN is refused
    for d in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let s = SqpSettings { deadline_s: Some(d), ..SqpSettings::default() };
        let e = Sqp::new(&ocp, s, RiccatiQp::default()).err().expect("refused");
        assert!(e.to_string().contains("sqp.deadline_s"), "{e}");
    }
}

/// The process model's own trajectory from a start state under exciting inputs, with process
/// noise `q` per sample (standard deviations), and the true states.
fn model_trajectory(
    ocp: &Ocp,
    steps: usize,
    q: &[f64; NX],
    rng: &mut Rng,
) -> (Vec<[f64; NX]>, Vec<[f64; 2]>) {
    let mut eval = glassbox::control::ocp::StageEval::new(ocp);
    let mut x = [0.0, 0.0, 0.3, 1.0, 0.0, 0.0];
    let (mut xs, mut us) = (vec![x], Vec::new());
    for k in 0..steps {
        let u = [0.3 + 0.2 * (0.05 * k as f64).sin(), 0.2 * (0.11 * k as f64).sin()];
        let next = eval.value_one(ocp, &x, &u, &[1.0, 1.0, 1.0]);
        x = std::array::from_fn(|i| next[i] + q[i] * rng.normal());
        xs.push(x);
        us.push(u);
    }
    (xs, us)
}

#[test]
fn the_ekf_on_exact_measurements_equals_the_truth() {
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    // measurement noise 0: the gain is the identity and the estimate is the measurement
    let settings = EkfSettings::with_measurement_sigma(0.0);
    let mut ekf = Ekf::new(&ocp, settings);
    let mut rng = Rng::new(3);
    let (xs, us) = model_trajectory(&ocp, 300, &[0.01; NX], &mut rng);
    let mut worst: f64 = 0.0;
    for k in 0..xs.len() {
        let u = if k == 0 { [0.0; 2] } else { us[k - 1] };
        ekf.step(&ocp, &u, &[1.0, 1.0, 1.0], &xs[k]);
        let e = ekf.estimate();
        worst = worst.max((0..NX).map(|i| (e[i] - xs[k][i]).abs()).fold(0.0, f64::max));
    }
    assert!(worst <= 1e-9, "largest error {worst:e}");
}

#[test]
fn the_ekf_is_consistent_its_nees_inside_the_chi_square_band() {
    // Bar-Shalom's test: the process is the filter's own model with its process noise, the
    // measurement the truth with its measurement noise; the NEES averaged over M seeds, times M,
    // is chi-square with 6 M degrees of freedom at every sample, and so is its time average
    // (with many more): inside the two-sided 95% band
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    let settings = EkfSettings {
        measurement_sigma: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05],
        process_sigma: [2e-3, 2e-3, 2e-3, 0.03, 0.03, 0.1],
    };
    let (seeds, steps) = (50, 200);
    let mut total = 0.0;
    let mut count = 0;
    for seed in 0..seeds {
        let mut rng = Rng::new(1000 + seed);
        let (xs, us) = model_trajectory(&ocp, steps, &settings.process_sigma, &mut rng);
        let mut ekf = Ekf::new(&ocp, settings);
        for k in 0..xs.len() {
            let y: [f64; NX] =
                std::array::from_fn(|i| xs[k][i] + settings.measurement_sigma[i] * rng.normal());
            let u = if k == 0 { [0.0; 2] } else { us[k - 1] };
            ekf.step(&ocp, &u, &[1.0, 1.0, 1.0], &y);
            if k >= 10 {
                total += nees(ekf.estimate(), ekf.covariance(), &xs[k]);
                count += 1;
            }
        }
    }
    // mean of `count` chi-square(6) draws (correlated in time, so the band is widened by the
    // correlation time: 10 samples bounds the filter's memory here)
    let mean = total / count as f64;
    let dof = 6.0 * count as f64 / 10.0;
    let half = 1.96 * (2.0 * dof).sqrt() / dof * 6.0;
    assert!((mean - 6.0).abs() <= half, "mean NEES {mean:.3}, band 6 +- {half:.3}");
    // and an inconsistent filter (process noise 100x too small) falls outside it
    let tight = EkfSettings { process_sigma: settings.process_sigma.map(|q| q * 0.01), ..settings };
    let mut rng = Rng::new(1000);
    let (xs, us) = model_trajectory(&ocp, steps, &settings.process_sigma, &mut rng);
    let mut ekf = Ekf::new(&ocp, tight);
    let mut bad = 0.0;
    for k in 0..xs.len() {
        let y: [f64; NX] = std::array::from_fn(|i| xs[k][i] + settings.measurement_sigma[i] * rng.normal());
        ekf.step(&ocp, &if k == 0 { [0.0; 2] } else { us[k - 1] }, &[1.0, 1.0, 1.0], &y);
        if k >= 10 {
            bad += nees(ekf.estimate(), ekf.covariance(), &xs[k]);
        }
    }
    assert!(bad / (xs.len() - 10) as f64 > 6.0 + half, "the overconfident filter's NEES is inside the band");
}

#[test]
fn bad_latencies_and_deadlines_are_refused_before_any_work() {
    let base =
        ExperimentSpec { controller: ControllerKind::Physics, duration: Some(4.0), ..Default::default() };
    for (latency, deadline, field) in [
        ("-5", None, "experiment.latency"),
        ("NaN", None, "experiment.latency"),
        ("inf", None, "experiment.latency"),
        ("soon", None, "experiment.latency"),
        ("5000", None, "experiment.latency"),
        ("20", Some(0.0), "experiment.deadline_ms"),
        ("20", Some(-1.0), "experiment.deadline_ms"),
        ("20", Some(f64::NAN), "experiment.deadline_ms"),
        ("none", Some(f64::INFINITY), "experiment.deadline_ms"),
    ] {
        let spec = ExperimentSpec { latency: latency.into(), deadline_ms: deadline, ..base.clone() };
        let e = spec.prepare(&[]).err().unwrap_or_else(|| panic!("{latency} / {deadline:?} accepted"));
        assert!(e.to_string().contains(field), "{latency} / {deadline:?}: {e}");
    }
    let spec = ExperimentSpec { delay_compensation: true, ..base.clone() };
    assert!(spec.prepare(&[]).err().unwrap().to_string().contains("experiment.delay_compensation"));
    let e = ExperimentSpec::from_json(r#"{"estimator": "ukf"}"#).unwrap_err().to_string();
    assert!(e.contains("settings.estimator") && e.contains("ukf"), "{e}");
    for input in [GovernorInput::Filtered, GovernorInput::Regressors] {
        let spec = ExperimentSpec { governor_input: input, ..base.clone() };
        assert!(spec.prepare(&[]).err().unwrap().to_string().contains("experiment.governor_input"));
    }
    // and good ones pass
    let spec = ExperimentSpec { latency: "measured".into(), estimator: EstimatorChoice::Ekf, ..base };
    let p = spec.prepare(&[]).unwrap();
    assert_eq!(p.spec.deadline_ms, Some(20.0));
}

/// A physics run on the built-in track with noisy sensors (sigma 0.05 in every state, the
/// controller's too) and, optionally, the EKF and faults.
fn noisy_run(ekf: bool, faults: &str) -> simulation::Run {
    let mut cfg = SimConfig::steady(CarParams::orca(), Regime::NOMINAL, 8.0, 1.0);
    cfg.noise = Some(glassbox::simulation::MeasurementNoise {
        sigma: 0.05,
        target: glassbox::specialist::NoiseTarget::GovernorAndController,
        seed: 5,
    });
    cfg.faults = glassbox::simulation::Faults::parse(faults).unwrap();
    let estimator = ekf.then(|| EkfSettings::with_measurement_sigma(0.05));
    run_physics(&cfg, DriverSettings { estimator, ..Default::default() })
}

#[test]
fn in_closed_loop_the_ekf_beats_the_raw_measurement_and_carries_the_car_through_nan_bursts() {
    let raw = noisy_run(false, "");
    let filtered = noisy_run(true, "");
    assert!(raw.summary.estimation.is_none());
    let e = filtered.summary.estimation.as_ref().expect("an estimator ran");
    // the raw position error is 0.05 sqrt(2) = 0.071 m; the filter's must be well below
    assert!(e.position_rmse_m < 0.03, "estimate position RMSE {}", e.position_rmse_m);
    assert!(e.nees_mean > 1.0 && e.nees_mean < 30.0, "mean NEES {}", e.nees_mean);
    let rms = |r: &simulation::Run| r.summary.rmse.position;
    assert!(rms(&filtered) < rms(&raw), "tracking: filtered {} raw {}", rms(&filtered), rms(&raw));
    // bursts of NaN measurements: without the filter the controller falls back at each, with it
    // the filter predicts and the controller keeps solving
    let nan = "nan=3@2.0";
    let without = noisy_run(false, nan);
    let with = noisy_run(true, nan);
    assert!(without.summary.faults.nan_measurements > 0);
    assert_eq!(with.summary.faults.nan_measurements, without.summary.faults.nan_measurements);
    assert!(without.summary.fallbacks > 0);
    assert_eq!(with.summary.fallbacks, 0);
    assert!(with.samples.iter().all(|s| s.estimate.iter().all(|v| v.is_finite())));
}

#[test]
fn regressors_at_the_estimate_remove_the_noise_bias_of_the_fitted_grip() {
    // Tier 2 (sigma 0.05 on every state) on the nominal plant, the EKF in the loop: regressed on
    // the raw measurement the Governor's effective grip sum_i w_i mu_i / mass_i shrinks (errors in
    // the regressors Psi_i(z) bias least squares toward a weaker response: 0.84, 0.72 measured);
    // with the specialists evaluated at the estimate and the velocity changes raw, it is unbiased
    // (0.98, 1.00)
    use glassbox::prelude::*;
    let grip = |input: &str| {
        let spec = ExperimentSpec {
            tier: Tier::NoisyOde,
            scenario: Scenario::Nominal,
            solver: SolverKind::Rti,
            estimator: EstimatorChoice::Ekf,
            governor_input: GovernorInput::parse(input).unwrap(),
            duration: Some(20.0),
            library: Some(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid")),
            ..Default::default()
        };
        let p = spec.prepare(&[ControllerKind::Adaptive]).unwrap();
        let (run, _) = p.run(ControllerKind::Adaptive, None, |_| {}).unwrap();
        let s = &run.summary;
        assert_eq!(s.off_track_steps, 0, "{input}");
        [s.belief_pre.unwrap()[3], s.belief_post.unwrap()[3]]
    };
    let (raw, reg) = (grip("raw"), grip("regressors"));
    assert!(reg.iter().all(|g| (g - 1.0).abs() < 0.05), "regressors at the estimate: {reg:?}");
    assert!(raw.iter().all(|g| *g < 0.9), "raw: {raw:?}");
}
