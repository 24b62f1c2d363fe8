//! The adaptive white-box ensemble NMPC: the ensemble OCP against the physics OCP, the sparse
//! ensemble, the Governor in the loop after a regime shift, and non-finite measurements.

use glassbox::adaptation::governor::GovernorSettings;
use glassbox::adaptation::{output_scales, Adaptation, GovernorStatus};
use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::factory::SolverSpec;
use glassbox::control::ocp::{Ocp, OcpSettings, StageEval};
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::sqp::{HessianKind, Sqp, SqpSettings};
use glassbox::experiments::scenario::{ControllerKind, Experiment, Scenario, ScenarioSettings};
use glassbox::simulation::start_state;
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::track::Track;
use glassbox::vehicle::{self, CarParams, Integrator, Regime, NX};
use std::path::PathBuf;
use sx::LANES;

fn library(car: &str, kind: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models").join(car).join(kind)
}

/// With the weights one-hot on the nominal specialist, the Tier 1 ensemble NMPC is the physics
/// NMPC at the nominal regime: driving in lockstep, their planned inputs agree to 1e-9 at every
/// sample (RTI and converged SQP, both with the full exact Hessian).
#[test]
fn one_hot_tier1_ensemble_drives_the_physics_lap() {
    let car = CarParams::orca();
    let track = Track::builtin();
    let set = load_tier(&car, Tier::Ode, &library("orca", "hybrid")).unwrap();
    let k0 = set.position(&Regime::NOMINAL).expect("the library holds the nominal regime");
    let mut onehot = vec![0.0; set.regimes.len()];
    onehot[k0] = 1.0;
    // horizon 15: one lane-batched call per tape; 40: three chunks of 16 lanes
    for (settings, horizon) in [
        (SqpSettings::rti(), 15),
        (SqpSettings::default(), 15),
        (SqpSettings::rti(), 40),
        (SqpSettings::default(), 40),
    ] {
        // the full tape at every iteration: the same steps as the physics OCP's
        let settings = SqpSettings {
            hessian: HessianKind::Exact,
            full_hessian_after: 0,
            curvature_refresh: 1,
            carry_curvature: false,
            ..settings
        };
        let os = OcpSettings { horizon, ..OcpSettings::default() };
        let phys = Ocp::physics(car.clone(), os.clone()).unwrap();
        let ens = Ocp::ensemble_with_hessian(car.clone(), &set.refs(), os).unwrap();
        let sp = Sqp::new(&phys, settings.clone(), RiccatiQp::default()).unwrap();
        let se = Sqp::new(&ens, settings.clone(), RiccatiQp::default()).unwrap();
        let mut cp = Controller::new(phys, sp, MpcSettings { v_ref: 1.0 });
        let mut ce = Controller::new(ens, se, MpcSettings { v_ref: 1.0 });
        let (mut xp, mut xe) = (start_state(&track, 1.0), start_state(&track, 1.0));
        let mut worst: f64 = 0.0;
        let rti = settings.mode == glassbox::control::sqp::Mode::Rti;
        let steps = match (rti, horizon) {
            (true, 15) => 900,
            (false, 15) => 400,
            (true, _) => 300,
            (false, _) => 150,
        };
        for k in 0..steps {
            let rp = cp.step(&track, &xp, &[1.0, 1.0, 1.0]);
            let re = ce.step(&track, &xe, &onehot);
            assert!(!rp.fallback && !re.fallback, "sample {k}: a solve failed");
            let d =
                cp.sqp.plan().1.iter().zip(ce.sqp.plan().1).fold(0.0f64, |d, (a, b)| d.max((a - b).abs()));
            worst = worst.max(d);
            assert!(d <= 1e-9, "{:?} H {horizon} sample {k}: planned inputs differ by {d:e}", settings.mode);
            let f = |x: &[f64; NX], u: [f64; 2]| {
                Integrator::Rkf45.step(
                    |s: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, s, &u),
                    x,
                    0.02,
                )
            };
            xp = f(&xp, rp.u);
            xe = f(&xe, re.u);
        }
        eprintln!(
            "{:?} H {horizon}: {steps} samples, largest planned-input difference {worst:.2e}",
            settings.mode
        );
    }
}

/// A specialist whose weight is exactly 0 is skipped, and the stage tapes give the full
/// evaluation's results bit for bit (hybrid MLP library).
#[test]
fn zero_weight_skipping_equals_the_full_evaluation() {
    let car = CarParams::orca();
    let set = load_tier(&car, Tier::Hybrid, &library("orca", "hybrid")).unwrap();
    let ocp = Ocp::ensemble(car, &set.refs(), OcpSettings::default()).unwrap();
    let mut ev = StageEval::new(&ocp);
    let mut rng = glassbox::util::rng::Rng::new(7);
    let x: Vec<f64> = (0..16)
        .flat_map(|_| {
            [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-3.0, 3.0),
                rng.range(0.6, 2.0),
                rng.range(-0.3, 0.3),
                rng.range(-5.0, 5.0),
            ]
        })
        .collect();
    let u: Vec<f64> = (0..15).flat_map(|_| [rng.range(-0.1, 1.0), rng.range(-0.35, 0.35)]).collect();
    for w in [vec![0.0, 0.6, 0.0, 0.0, 0.0, 0.4, 0.0, 0.0], vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]] {
        ev.load(&x, &u, &w, 15);
        let (n_in, n_out) = (ocp.stage.n_inputs(), ocp.stage.n_outputs());
        assert_eq!(ev.inputs.len(), n_in * LANES);
        let mut full = vec![0.0; n_out * LANES];
        let mut ws = ocp.stage.lane_workspace();
        ocp.stage.eval_lanes_full(&ev.inputs, &mut full, &mut ws).unwrap();
        let mut skipped = vec![0.0; n_out * LANES];
        let info = ocp.stage.eval_lanes(&ev.inputs, &mut skipped, &mut ws).unwrap();
        let zeros = w.iter().filter(|v| **v == 0.0).count();
        assert_eq!(info.skipped_gates.count_ones() as usize, zeros, "{w:?}");
        for (i, (a, b)) in full.iter().zip(&skipped).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "output {} lane {}: {a} vs {b}", i / LANES, i % LANES);
        }
        // and the blend is the weighted sum of the specialists evaluated one by one in f64
        for k in 0..15 {
            let z = [x[k * NX + 3], x[k * NX + 4], x[k * NX + 5], u[2 * k], u[2 * k + 1]];
            for d in 0..3 {
                let direct: f64 = set.specialists.iter().zip(&w).map(|(s, wi)| wi * s.eval(&z)[d]).sum();
                let want = x[k * NX + 3 + d] + 0.02 * direct;
                let got = skipped[(3 + d) * LANES + k];
                assert!(
                    (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
                    "stage {k} row {d}: {got} vs {want}"
                );
            }
        }
    }
}

fn tier1_experiment() -> Experiment {
    let car = CarParams::orca();
    let set = load_tier(&car, Tier::Ode, &library("orca", "hybrid")).unwrap();
    Experiment::new(car, Some(set), SolverSpec::parse("rti", "riccati").unwrap()).unwrap()
}

/// Tier 1, wet shift (RTI): the Governor's blend predicts the wet car's accelerations to 1e-3
/// (normalised) again 1.34 s after the shift (1.46 s with `surprise` 0: the window of 20
/// transitions takes 0.4 s to hold only wet ones, and the smoothing closes the rest), and it is
/// there at the end of the run; the adaptive controller tracks better than the frozen one. In between, the blend
/// fitted on a straight mispredicts the next hairpin for a moment (1.9e-2 at 8.7 s): a window that
/// does not excite the lateral dynamics cannot pin their blend down.
#[test]
fn governor_recovers_the_wet_blend_with_tier1() {
    let experiment = tier1_experiment();
    let track = Track::builtin();
    let mut s = ScenarioSettings::defaults(&experiment.car, &track);
    s.tier = Tier::Ode;
    s.scenario = Scenario::Wet;
    s.shift_at = 6.0;
    s.duration = 12.0;
    let w0 = experiment.nominal_weights(&s, &track).unwrap();
    s.controller = ControllerKind::Adaptive;
    let run = experiment.run(&s, &track, Some(&w0), |_| {}).unwrap();
    // from the first sample whose transition the shift made miss, to the first that is predicted
    // to 1e-3 again
    let missed = run
        .samples
        .iter()
        .position(|m| m.t > s.shift_at && m.prediction_error > 0.05)
        .expect("the shift should be visible");
    let first = run.samples[missed..]
        .iter()
        .find(|m| m.prediction_error <= 1e-3)
        .map(|m| m.t - s.shift_at)
        .expect("the prediction error comes back to 1e-3");
    let end = run
        .samples
        .iter()
        .filter(|m| m.t >= s.duration - 1.0)
        .map(|m| m.prediction_error)
        .fold(0.0, f64::max);
    // the largest miss in the first 0.1 s (the surprise re-fits at the first shifted transition)
    let shift_error = run
        .samples
        .iter()
        .filter(|m| m.t > s.shift_at && m.t <= s.shift_at + 0.1)
        .map(|m| m.prediction_error)
        .fold(0.0, f64::max);
    eprintln!("prediction error {shift_error:.2e} just after the shift, <= 1e-3 after {first:.2} s, {end:.2e} in the last second");
    assert!(shift_error > 0.05, "the shift should be visible: {shift_error}");
    assert!(first <= 1.5, "back to 1e-3 only {first} s after the shift");
    assert!(end <= 1e-3, "prediction error {end:e} at the end");
    s.controller = ControllerKind::Frozen;
    let frozen = experiment.run(&s, &track, Some(&w0), |_| {}).unwrap();
    let (a, f) = (run.summary.post_shift.rmse.position, frozen.summary.post_shift.rmse.position);
    eprintln!("post-shift position RMSE: adaptive {a:.4} m, frozen {f:.4} m");
    assert!(a < f, "adaptive {a} vs frozen {f}");
    let (ea, ef) = (run.summary.prediction_error_post, frozen.summary.prediction_error_post);
    eprintln!("mean post-shift prediction error: adaptive {ea:.2e}, frozen {ef:.2e}");
    assert!(ef > 3.0 * ea, "adaptive {ea} vs frozen {ef}");
}

/// A non-finite measurement is not added to the Governor's window (weights unchanged), and the
/// controller keeps driving on its last plan.
#[test]
fn nan_measurement_is_skipped_by_the_governor_and_survived_by_the_controller() {
    let experiment = tier1_experiment();
    let ocp = experiment.ensemble.as_ref().unwrap();
    let track = Track::builtin();
    let n = ocp.np;
    let gs = GovernorSettings { scales: output_scales(&experiment.car), ..GovernorSettings::default() };
    let mut a = Adaptation::new(ocp, gs, &vec![1.0 / n as f64; n]).unwrap();
    let sqp = Sqp::new(ocp, SqpSettings::rti(), RiccatiQp::default()).unwrap();
    let mut ctrl = Controller::new(ocp.clone(), sqp, MpcSettings { v_ref: 1.0 });
    let car = experiment.car.clone();
    let mut x = start_state(&track, 1.0);
    let mut prev: Option<([f64; NX], [f64; 2])> = None;
    for k in 0..60 {
        let meas = if (30..33).contains(&k) { [f64::NAN; NX] } else { x };
        if let Some((xp, up)) = prev {
            let before = a.weights().to_vec();
            let st = a.observe(&xp, &up, &meas);
            if (30..34).contains(&k) {
                // the transitions into and out of the NaN samples
                assert_eq!(st, GovernorStatus::Rejected, "sample {k}");
                assert_eq!(a.weights(), &before[..]);
            } else {
                assert_eq!(st, GovernorStatus::Updated, "sample {k}");
            }
        }
        let w = a.weights().to_vec();
        let rep = ctrl.step(&track, &meas, &w);
        assert_eq!(rep.fallback, (30..33).contains(&k), "sample {k}");
        assert!(rep.u.iter().all(|v| v.is_finite()));
        prev = Some((meas, rep.u));
        x = Integrator::Rkf45.step(
            |s: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, s, &rep.u),
            &x,
            0.02,
        );
    }
    let pr = track.project([x[0], x[1]], None);
    assert!(pr.lateral.abs() < 0.05, "cross-track {}", pr.lateral);
}

/// A NaN weight in an otherwise valid specialist (its hash updated to match) is refused at load,
/// naming the tensor.
#[test]
fn a_nan_weight_is_refused_at_load() {
    use glassbox::specialist::store;
    let src = library("orca", "hybrid").join("specialist_0");
    let dir = std::env::temp_dir().join(format!("glassbox_nan_weight_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    let mpath = dir.join("manifest.json");
    let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&mpath).unwrap()).unwrap();
    let wpath = dir.join(m["weights"].as_str().unwrap());
    let mut bytes = std::fs::read(&wpath).unwrap();
    // the last 8 bytes are the last value of the last tensor in the data section
    let n = bytes.len();
    bytes[n - 8..].copy_from_slice(&f64::NAN.to_le_bytes());
    std::fs::write(&wpath, &bytes).unwrap();
    m["weights_hash"] = serde_json::json!(store::fnv_hex(&bytes));
    std::fs::write(&mpath, m.to_string()).unwrap();
    let e = store::load(&dir).unwrap_err().to_string();
    assert!(e.contains("non-finite") && e.contains("tensor `layer"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A specialist that turns NaN in part of its domain is taken out of the blend: its weight is
/// exactly 0 from then on, and the car keeps driving (Tier 3b, wet, built-in track).
#[test]
fn a_specialist_that_returns_nan_is_quarantined() {
    let car = CarParams::orca();
    let mut set = load_tier(&car, Tier::Hybrid, &library("orca", "hybrid")).unwrap();
    set.inject_nan(1, 1.05).unwrap();
    let experiment = Experiment::new(car, Some(set), SolverSpec::parse("rti", "riccati").unwrap()).unwrap();
    let track = Track::builtin();
    let mut s = ScenarioSettings::defaults(&experiment.car, &track);
    s.shift_at = 4.0;
    s.duration = 10.0;
    s.warmup_s = 0.0;
    let run = experiment.run(&s, &track, None, |_| {}).unwrap();
    let f = run.summary.faults;
    eprintln!("{f:?}, fallbacks {}, verdict {:?}", run.summary.fallbacks, run.summary.verdict);
    assert_eq!(f.quarantined_specialists, 1);
    assert_eq!(run.summary.verdict, glassbox::simulation::Verdict::Completed);
    assert_eq!(run.summary.weights_final.as_ref().unwrap()[1], 0.0);
    // once it is out, its NaN does not make the Governor refuse the transitions where it is NaN
    let above = run.samples.iter().filter(|m| m.x[3] > 1.05).count();
    eprintln!(
        "{above} samples above the NaN threshold, {} transitions rejected",
        run.summary.governor_rejected
    );
    assert!(above > 0, "the run should enter the specialist's NaN region");
    assert_eq!(run.summary.governor_rejected, 0);
    assert!(run.samples.iter().all(|m| m.u.iter().all(|v| v.is_finite())));
}
