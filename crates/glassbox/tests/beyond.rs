//! Beyond the library: plant conditions outside the specialists' hull, the window test that says
//! the library cannot explain the car, and the grip-aware speed that keeps it on the track.

use glassbox::control::factory::SolverSpec;
use glassbox::experiments::scenario::{ControllerKind, Experiment, Scenario, ScenarioSettings};
use glassbox::simulation::Condition;
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Regime};
use std::path::PathBuf;

fn experiment() -> Experiment {
    let car = CarParams::orca();
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid");
    let set = load_tier(&car, Tier::Ode, &dir).unwrap();
    Experiment::new(car, Some(set), SolverSpec::parse("rti", "riccati").unwrap()).unwrap()
}

/// Tier 1 on the built-in track, the shift at 6 s: at mu 0.35 (outside the hull, whose lowest
/// friction is 0.5) the test flags within 0.5 s and the affine blend points to mu within 0.05
/// of the truth, and the grip-aware speed keeps the car on the track; at mu 0.7 and in the wet
/// (inside) nothing is flagged.
#[test]
fn flags_a_friction_beyond_the_hull_and_slows_down() {
    let experiment = experiment();
    let track = Track::builtin();
    let mut s = ScenarioSettings::defaults(&experiment.car, &track);
    s.tier = Tier::Ode;
    s.shift_at = 6.0;
    s.duration = 11.0;
    s.grip_speed = Some(Default::default());
    let w0 = experiment.nominal_weights(&s, &track).unwrap();
    s.controller = ControllerKind::Adaptive;
    for (condition, beyond) in [("mu=0.35", true), ("mu=0.7", false), ("mu=0.5", false)] {
        s.scenario = Scenario::parse(condition).unwrap();
        let run = experiment.run(&s, &track, Some(&w0), |_| {}).unwrap();
        let sum = &run.summary;
        assert_eq!(sum.off_track_steps, 0, "{condition}");
        if !beyond {
            assert_eq!(sum.unexplained_from_s, None, "{condition}: a false flag");
            continue;
        }
        let from = sum.unexplained_from_s.expect("mu 0.35 is beyond the hull");
        assert!(from >= s.shift_at && from <= s.shift_at + 0.5, "flagged at {from}");
        let flagged: Vec<_> = run.samples.iter().filter(|m| m.unexplained).collect();
        let mut mu: Vec<f64> = flagged.iter().map(|m| m.beyond[0]).collect();
        mu.sort_by(f64::total_cmp);
        let median = mu[mu.len() / 2];
        assert!((median - 0.35).abs() < 0.05, "the data point to mu {median}");
        // the saturated blend believes the hull's face, the test does not
        let belief = run.samples.last().unwrap().belief[0];
        assert!(belief >= 0.49, "the blend stays in the hull: {belief}");
        let v_min = sum.v_ref_min_mps.expect("slowed down");
        assert!(v_min < 0.9 && v_min > 0.7, "v_ref down to {v_min}");
        assert!(sum.slowed_from_s.unwrap() >= s.shift_at);
    }
}

/// The plant follows its conditions: a ramp's regime midway, a patch on its arc lengths only.
#[test]
fn the_plant_follows_ramps_and_patches() {
    let experiment = experiment();
    let track = Track::builtin();
    let mut s = ScenarioSettings::defaults(&experiment.car, &track);
    s.tier = Tier::Ode;
    s.controller = ControllerKind::Oracle;
    s.shift_at = 2.0;
    s.duration = 8.0;
    s.scenario = Scenario::Condition(Condition::parse("ramp:mu=0.5:4").unwrap());
    let run = experiment.run(&s, &track, None, |_| {}).unwrap();
    let at = |t: f64| run.samples.iter().find(|m| (m.t - t).abs() < 1e-9).unwrap();
    assert_eq!(at(1.0).truth[0], 1.0);
    assert!((at(4.0).truth[0] - 0.75).abs() < 1e-9, "{}", at(4.0).truth[0]);
    assert_eq!(at(7.0).truth[0], 0.5);
    // the oracle is told the ramp
    assert!((at(4.0).belief[0] - 0.75).abs() < 0.01);
    let (from, to) = (3.0, 5.0);
    s.scenario = Scenario::Condition(Condition::parse(&format!("patch:mu=0.5:s={from}..{to}")).unwrap());
    let run = experiment.run(&s, &track, None, |_| {}).unwrap();
    let mut on = 0;
    for m in run.samples.iter().filter(|m| m.t >= s.shift_at) {
        let p = track.project([m.x[0], m.x[1]], None);
        // the record's state is the sample's end; the regime was the start's: allow one step
        let inside = (from + 0.05..to - 0.05).contains(&p.s);
        let outside = !(from - 0.05..to + 0.05).contains(&p.s);
        if inside {
            assert_eq!(m.truth[0], 0.5, "s = {}", p.s);
            on += 1;
        } else if outside {
            assert_eq!(m.truth[0], 1.0, "s = {}", p.s);
        }
    }
    assert!(on > 10, "the car drove through the patch ({on} samples)");
    assert_eq!(Scenario::parse("patch:mu=0.5:s=3..5").unwrap().after(), Regime::WET);
}
