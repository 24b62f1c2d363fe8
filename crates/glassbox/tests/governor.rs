//! The consistent Governor on data whose answer is known: random sparse convex mixtures of the
//! library's Tier 1 models as the plant, exciting inputs, and what the blend must recover; and its
//! settings refused when they make no sense.

use glassbox::adaptation::governor::{GovernorKind, GovernorSettings};
use glassbox::adaptation::{implied_regime, output_scales, Adaptation, GovernorStatus};
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::specialist::OperatingBox;
use glassbox::util::rng::Rng;
use glassbox::vehicle::{self, CarParams, Integrator, Regime, NU, NX};
use std::path::PathBuf;

fn library() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid")
}

/// The library's Tier 1 (exact) models, their ensemble OCP and the nominal specialist's index.
fn exact_library() -> (CarParams, glassbox::specialist::tier::SpecialistSet, Ocp, usize) {
    let car = CarParams::orca();
    let set = load_tier(&car, Tier::Ode, &library()).unwrap();
    let ocp = Ocp::ensemble(car.clone(), &set.refs(), OcpSettings::default()).unwrap();
    let nominal = set.regimes.iter().position(|r| *r == Regime::NOMINAL).unwrap();
    (car, set, ocp, nominal)
}

/// What the data determine of a blend (DESIGN 2.4): the lateral forces scale with
/// `sum w mu / mass` (the grip), the drive force with `sum w / mass`, the drag with
/// `sum w drag / mass`. Each must be recovered to [`TOLERANCE`].
fn determined(w: &[f64], regimes: &[Regime]) -> [f64; 3] {
    let mut f = [0.0; 3];
    for (w, r) in w.iter().zip(regimes) {
        f[0] += w * r.mu / r.mass;
        f[1] += w / r.mass;
        f[2] += w * r.drag / r.mass;
    }
    f
}

/// Relative tolerance of the recovered functionals. Not 1%: the trapezoidal prediction leaves a
/// 2-4% one-step residual on this car at Ts = 0.02 (its lateral modes are fast, Ts lambda ~ 0.3-0.6;
/// `the_trapezoidal_prediction_is_an_order_better_than_euler`), and that residual biases the fit.
const TOLERANCE: f64 = 0.03;

/// One-step residual of the trapezoidal and the Euler prediction on a smooth trajectory of a
/// 50/50 mixture of two regimes: the trapezoid is at least 10x better (measured 0.019 against 0.39
/// for the nominal model alone, 0.036 against 0.39).
#[test]
fn the_trapezoidal_prediction_is_an_order_better_than_euler() {
    let car = CarParams::orca();
    let r2 = Regime { mu: 0.5, mass: 1.2, drag: 1.4 };
    let mut rng = Rng::new(7);
    let acc = |r: &Regime, x: &[f64; NX], u: &[f64; NU]| {
        vehicle::accelerations(&car, r, &vehicle::dynamic_input(x, u))
    };
    let mix = |s: &[f64; NX], u: &[f64; NU]| -> [f64; NX] {
        let (a, b) =
            (vehicle::derivative(&car, &Regime::NOMINAL, s, u), vehicle::derivative(&car, &r2, s, u));
        std::array::from_fn(|i| 0.5 * a[i] + 0.5 * b[i])
    };
    let (mut e_trap, mut e_euler, mut sig) = (0.0, 0.0, 0.0);
    let mut x = [0.0, 0.0, 0.0, 1.2, 0.0, 0.0];
    let mut duty: f64 = 0.3;
    for step in 0..2000 {
        let t = step as f64 * 0.02;
        duty = (duty + 0.02 * rng.normal()).clamp(0.1, 0.5);
        let u = [duty, 0.15 * (2.0 * std::f64::consts::PI * (0.3 + 0.2 * (0.1 * t).sin()) * t).sin()];
        let next = Integrator::Rk4 { substeps: 4 }.step(|s: &[f64; NX]| mix(s, &u), &x, 0.02);
        let (a0, b0, a1, b1) = (
            acc(&Regime::NOMINAL, &x, &u),
            acc(&r2, &x, &u),
            acc(&Regime::NOMINAL, &next, &u),
            acc(&r2, &next, &u),
        );
        for k in 0..3 {
            let dv = next[3 + k] - x[3 + k];
            e_trap += (dv - 0.01 * 0.5 * (a0[k] + a1[k] + b0[k] + b1[k])).powi(2);
            e_euler += (dv - 0.02 * 0.5 * (a0[k] + b0[k])).powi(2);
            sig += dv * dv;
        }
        x = next;
        if !(0.6..2.0).contains(&x[3]) {
            x[3] = 1.2;
        }
    }
    let (trap, euler) = ((e_trap / sig).sqrt(), (e_euler / sig).sqrt());
    eprintln!("one-step relative residual: trapezoid {trap:.3e}, Euler {euler:.3e}");
    assert!(trap < 0.1 * euler && trap < 0.05, "trapezoid {trap}, Euler {euler}");
}

#[test]
fn sparse_convex_mixtures_of_the_library_are_recovered() {
    let (car, set, ocp, nominal) = exact_library();
    let n = ocp.np;
    let mut rng = Rng::new(7);
    for case in 0..6 {
        // a random mixture of 1 to 3 of the library's models: the plant
        let k = 1 + case % 3;
        let mut truth = vec![0.0; n];
        let mut picked = Vec::new();
        while picked.len() < k {
            let i = ((rng.uniform() * n as f64) as usize).min(n - 1);
            if !picked.contains(&i) {
                picked.push(i);
            }
        }
        for &i in &picked {
            truth[i] = 0.2 + rng.uniform();
        }
        let s: f64 = truth.iter().sum();
        truth.iter_mut().for_each(|w| *w /= s);
        let plant = |x: &[f64; NX], u: &[f64; NU]| {
            let mut d = [0.0; NX];
            for (w, r) in truth.iter().zip(&set.regimes) {
                if *w > 0.0 {
                    let f = vehicle::derivative(&car, r, x, u);
                    for j in 0..NX {
                        d[j] += w * f[j];
                    }
                }
            }
            d
        };
        let mut prior = vec![0.0; n];
        prior[nominal] = 1.0;
        let settings = GovernorSettings { scales: output_scales(&car), ..GovernorSettings::default() };
        let mut gov = Adaptation::new(&ocp, settings, &prior).unwrap();
        // exciting inputs: a frequency-swept steering chirp and a random-walk throttle
        let mut x = [0.0, 0.0, 0.0, 1.2, 0.0, 0.0];
        let mut duty: f64 = 0.3;
        for step in 0..1500 {
            let t = step as f64 * 0.02;
            duty = (duty + 0.02 * rng.normal()).clamp(0.1, 0.5);
            let steer = 0.15 * (2.0 * std::f64::consts::PI * (0.3 + 0.2 * (0.1 * t).sin()) * t).sin();
            let u = [duty, steer];
            let next = Integrator::Rk4 { substeps: 4 }.step(|s: &[f64; NX]| plant(s, &u), &x, 0.02);
            assert_eq!(gov.observe(&x, &u, &next), GovernorStatus::Updated);
            x = next;
            if !(0.6..2.0).contains(&x[3]) {
                x[3] = 1.2;
            }
        }
        let w = gov.weights();
        let (want, got) = (determined(&truth, &set.regimes), determined(w, &set.regimes));
        // the drag functional is not checked: at 1-2 m/s the drag force Cr2 vx^2 is ~0.5% of the
        // drive force, below the prediction's own error, so driving at these speeds cannot
        // identify it (docs/closed-loop.md)
        for d in 0..2 {
            assert!(
                (want[d] - got[d]).abs() <= TOLERANCE * want[d],
                "case {case}: functional {d}: {} vs {} (truth {truth:.3?}, blend {w:.3?})",
                got[d],
                want[d]
            );
        }
        let (implied, grip) = implied_regime(w, &set.regimes);
        let (true_implied, true_grip) = implied_regime(&truth, &set.regimes);
        // a sparse answer with exact zeros
        assert!(w.iter().filter(|v| **v != 0.0).count() <= 3, "{w:?}");
        eprintln!(
            "case {case}: support {k}, implied {implied:.3?} (truth {true_implied:.3?}), grip {grip:.4} ({true_grip:.4}), blend {w:.3?}"
        );
    }
}

#[test]
fn nonsensical_governor_settings_are_refused() {
    let ok = GovernorSettings::default();
    for (s, field) in [
        (GovernorSettings { support: 0, ..ok.clone() }, "governor.support"),
        (GovernorSettings { span: 0, ..ok.clone() }, "governor.span"),
        (GovernorSettings { support: 9, ..ok.clone() }, "governor.support"),
        (GovernorSettings { rho: -1.0, ..ok.clone() }, "governor.rho"),
        (GovernorSettings { rho: f64::NAN, ..ok.clone() }, "governor.rho"),
        (GovernorSettings { threshold: -0.1, ..ok.clone() }, "governor.threshold"),
        (GovernorSettings { threshold: f64::INFINITY, ..ok.clone() }, "governor.threshold"),
        (GovernorSettings { alpha: 0.0, ..ok.clone() }, "governor.alpha"),
        (GovernorSettings { window: 0, ..ok.clone() }, "governor.window"),
        (GovernorSettings { regime_prior: -0.1, ..ok.clone() }, "governor.regime_prior"),
        (GovernorSettings { regime_prior: f64::NAN, ..ok.clone() }, "governor.regime_prior"),
        (GovernorSettings { error_move: -0.1, ..ok.clone() }, "governor.error_move"),
        (GovernorSettings { error_move: 1.5, ..ok.clone() }, "governor.error_move"),
        (GovernorSettings { error_move: f64::NAN, ..ok.clone() }, "governor.error_move"),
        (GovernorSettings { surprise: -0.1, ..ok.clone() }, "governor.surprise"),
        (GovernorSettings { surprise: f64::NAN, ..ok.clone() }, "governor.surprise"),
        (GovernorSettings { surprise: f64::INFINITY, ..ok.clone() }, "governor.surprise"),
        (GovernorSettings { surprise_rho: -1.0, ..ok.clone() }, "governor.surprise_rho"),
        (GovernorSettings { surprise_rho: f64::NAN, ..ok.clone() }, "governor.surprise_rho"),
    ] {
        match s.validate(8) {
            Err(glassbox::Error::Setting { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    assert!(ok.validate(8).is_ok());
    assert!(GovernorSettings::paper().validate(8).is_ok());
    assert_eq!(GovernorKind::parse("paper").unwrap(), GovernorKind::Paper);
    assert!(matches!(GovernorKind::parse("best"), Err(glassbox::Error::UnknownName { .. })));
}

#[test]
fn a_manifest_without_a_regime_is_refused_naming_the_file() {
    let src = library();
    let dir = std::env::temp_dir().join(format!("glassbox_no_regime_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    copy_dir(&src, &dir);
    let first =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_dir()).min().unwrap();
    let manifest = first.join("manifest.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("regime");
    std::fs::write(&manifest, serde_json::to_string(&v).unwrap()).unwrap();
    let e = load_tier(&CarParams::orca(), Tier::Hybrid, &dir).err().expect("refused").to_string();
    assert!(e.contains("regime") && e.contains(&*first.to_string_lossy()), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let q = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &q);
        } else {
            std::fs::copy(&p, &q).unwrap();
        }
    }
}

/// On noisy measurements (Tier 2's sigma 0.05 in every state) of the nominal plant, one-step
/// rows bias the blend towards low grip (the specialists are evaluated at noisy states: the
/// errors-in-variables bias, docs/closed-loop.md); rows that span 10 samples average the noise out
/// of the predictions. The mean implied grip `sum w mu / mass` over the last 20 s of a 30 s
/// exciting drive, per span, averaged over 3 noise seeds.
#[test]
fn a_longer_span_removes_most_of_the_noise_bias() {
    let (car, set, ocp, nominal) = exact_library();
    let n = ocp.np;
    let grip_error = |span: usize, seed: u64| {
        let mut rng = Rng::new(seed);
        let mut prior = vec![0.0; n];
        prior[nominal] = 1.0;
        let settings = GovernorSettings { scales: output_scales(&car), span, ..GovernorSettings::default() };
        let mut gov = Adaptation::new(&ocp, settings, &prior).unwrap();
        let measure = |x: &[f64; NX], rng: &mut Rng| -> [f64; NX] {
            std::array::from_fn(|j| x[j] + 0.05 * rng.normal())
        };
        let mut x = [0.0, 0.0, 0.0, 1.2, 0.0, 0.0];
        let mut y = measure(&x, &mut rng);
        let mut duty: f64 = 0.3;
        let (mut sum, mut count) = (0.0, 0);
        for step in 0..1500 {
            let t = step as f64 * 0.02;
            duty = (duty + 0.02 * rng.normal()).clamp(0.1, 0.5);
            let steer = 0.2 * (2.0 * std::f64::consts::PI * (0.3 + 0.2 * (0.1 * t).sin()) * t).sin();
            let u = [duty, steer];
            let next = Integrator::Rk4 { substeps: 4 }.step(
                |s: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, s, &u),
                &x,
                0.02,
            );
            let y_next = measure(&next, &mut rng);
            assert_eq!(gov.observe(&y, &u, &y_next), GovernorStatus::Updated);
            (x, y) = (next, y_next);
            if !(0.6..2.0).contains(&x[3]) {
                x[3] = 1.2;
            }
            if step >= 500 {
                sum += implied_regime(gov.weights(), &set.regimes).1;
                count += 1;
            }
        }
        (sum / count as f64 - 1.0).abs()
    };
    let (mut one, mut ten) = (0.0, 0.0);
    for seed in 1..=3 {
        let (e1, e10) = (grip_error(1, seed), grip_error(10, seed));
        eprintln!("seed {seed}: implied grip error, span 1 {e1:.3}, span 10 {e10:.3}");
        one += e1 / 3.0;
        ten += e10 / 3.0;
    }
    // measured: 0.21 (span 1) against 0.08 (span 10), mean of the 3 seeds
    assert!(ten <= 0.1, "span 10: the implied grip is off by {ten:.3} on average");
    assert!(one > 2.0 * ten, "span 1 ({one:.3}) is not clearly worse than span 10 ({ten:.3})");
}

/// On noisy measurements the consistent Governor's default smoothing and proximal weight become
/// the slower pair; anything set by hand, and the paper's Governor, stay as they are.
#[test]
fn noisy_measurements_slow_only_the_default_consistent_governor() {
    let d = GovernorSettings::default();
    let noisy = d.on_noisy_measurements();
    assert_eq!((noisy.alpha, noisy.rho, noisy.surprise), (0.1, 1e-2, 0.0));
    assert_eq!(GovernorSettings { alpha: d.alpha, rho: d.rho, surprise: d.surprise, ..noisy.clone() }, d);
    let hand = GovernorSettings { rho: 0.5, surprise: 0.3, ..d.clone() };
    assert_eq!(hand.on_noisy_measurements(), hand);
    let paper = GovernorSettings::paper();
    assert_eq!(paper.on_noisy_measurements(), paper);
    assert_eq!((paper.alpha, paper.rho), (0.1, 1e-6));
}

/// A regime change in a corner surprises the blend: the first transitions after it miss the
/// nominal prediction by far more than [`GovernorSettings::surprise`], the window is cut there,
/// and the weights are re-fitted at that very feedback. Before the change (exact models, exciting
/// inputs) nothing surprises it; after it the implied grip is near the plant's within a few
/// samples, where the smoothed window (surprise off) has hardly started.
#[test]
fn a_regime_change_surprises_the_blend_and_is_fitted_at_once() {
    let (car, set, ocp, nominal) = exact_library();
    let n = ocp.np;
    let wet = Regime { mu: 0.5, ..Regime::NOMINAL };
    let mut prior = vec![0.0; n];
    prior[nominal] = 1.0;
    // the feedback / preparation order of the closed loop; returns each sample's status and the
    // implied grip after it
    let run = |surprise: f64, trained_on: Option<OperatingBox>| {
        let settings =
            GovernorSettings { scales: output_scales(&car), surprise, ..GovernorSettings::default() };
        let mut gov = Adaptation::new(&ocp, settings, &prior).unwrap();
        if let Some(b) = trained_on {
            // the same models, declared learned on the box `b`
            let mut learned = load_tier(&car, Tier::Ode, &library()).unwrap();
            learned.tier = Tier::Hybrid;
            learned.operating_box = b;
            gov.set_library(&learned);
        }
        let mut x = [0.0, 0.0, 0.0, 1.5, 0.0, 0.0];
        let mut out = Vec::new();
        for step in 0..400 {
            let t = step as f64 * 0.02;
            let st = gov.feedback(&x);
            out.push((st, implied_regime(gov.weights(), &set.regimes).0[0]));
            // a steady corner (0.2 rad of steering), so that the grip is excited at the change
            let u = [0.3, 0.2 + 0.05 * (3.0 * t).sin()];
            gov.prepare(&x, &u);
            let r = if step >= 300 { wet } else { Regime::NOMINAL };
            x = Integrator::Rk4 { substeps: 4 }.step(
                |s: &[f64; NX]| vehicle::derivative(&car, &r, s, &u),
                &x,
                0.02,
            );
        }
        (out, gov.surprises())
    };
    let tau = GovernorSettings::default().surprise;
    let (on, surprises) = run(tau, None);
    let (off, none) = run(0.0, None);
    assert_eq!(none, 0);
    // learned specialists are trusted inside their box only: a car outside it is never
    // surprised (vx 1.5 m/s against a box from 2 m/s), one inside it is, as the exact models
    let (outside, not_checked) =
        run(tau, Some(OperatingBox { vx: [2.0, 3.0], ..OperatingBox::for_car(&car) }));
    assert_eq!((not_checked, &outside), (0, &off));
    let (inside, checked) = run(tau, Some(OperatingBox::racing(&car)));
    assert_eq!((checked, &inside), (surprises, &on));
    // the first 300 samples are the nominal plant: no surprise, the nominal blend kept
    assert!(on[..301].iter().all(|(st, _)| *st != GovernorStatus::Surprised), "a false alarm");
    assert!(on[..301].iter().all(|(_, mu)| (mu - 1.0).abs() < 1e-9));
    assert_eq!(on[..301], off[..301]);
    // the transition 300 -> 301 is the first on the wet plant; it is closed at the feedback of 301
    let first = on.iter().position(|(st, _)| *st == GovernorStatus::Surprised).expect("no surprise");
    assert!((301..304).contains(&first), "surprised at {first}");
    assert!(surprises >= 1);
    let (mu_on, mu_off) = (on[first + 2].1, off[first + 2].1);
    eprintln!("implied mu two samples after the surprise: {mu_on:.3} (surprise off: {mu_off:.3})");
    assert!((mu_on - 0.5).abs() < 0.02, "{mu_on}");
    assert!((mu_off - 0.5).abs() > 0.3, "{mu_off}");
    // and both end at the wet grip
    assert!((on[399].1 - 0.5).abs() < 0.05 && (off[399].1 - 0.5).abs() < 0.05);
}
