//! The converged SQP on the ensemble with the full stage Hessian: keeping the specialists' share of
//! the curvature between refreshes and carrying it to the next sample changes how the solver gets
//! to the solution, not the solution.

#[path = "support/data.rs"]
mod support;

use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::ocp::{Ocp, OcpSettings};
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::solver::{SolveInfo, SolveStatus};
use glassbox::control::sqp::{Sqp, SqpSettings};
use glassbox::driver::Driver;
use glassbox::simulation::{self, replay, SimConfig};
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Regime};
use std::path::PathBuf;

/// The bench's states: the physics controller with RTI at 1.5 m/s on the built-in track, for
/// `duration` s.
fn bench_states(car: &CarParams, track: &Track, duration: f64) -> Vec<glassbox::simulation::Sample> {
    let v_ref = 1.5;
    let ocp = Ocp::physics(car.clone(), OcpSettings::default()).unwrap();
    let sqp = Sqp::new(&ocp, SqpSettings::rti(), RiccatiQp::default()).unwrap();
    let cfg = SimConfig::steady(car.clone(), Regime::NOMINAL, duration, v_ref);
    let mut driver = Driver::physics(Controller::new(ocp, sqp, MpcSettings { v_ref }), Regime::NOMINAL);
    simulation::run(&cfg, track, &mut driver, |_| {}).samples
}

/// The ensemble OCP with the full stage Hessian (the hybrid library) and uniform weights.
fn ensemble(car: &CarParams) -> (Ocp, Vec<f64>) {
    let library = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/orca/hybrid");
    let set = load_tier(car, Tier::Hybrid, &library).unwrap();
    let ocp = Ocp::ensemble_with_hessian(car.clone(), &set.refs(), OcpSettings::default()).unwrap();
    let w = vec![1.0 / set.regimes.len() as f64; set.regimes.len()];
    (ocp, w)
}

/// Every state solved by a fresh SQP of `settings`, warm started and shifted as in closed loop.
fn replay_with(
    ocp: &Ocp,
    w: &[f64],
    track: &Track,
    record: &[glassbox::simulation::Sample],
    settings: SqpSettings,
) -> Vec<SolveInfo> {
    let mut sqp = Sqp::new(ocp, settings, RiccatiQp::default()).unwrap();
    let mut infos = Vec::new();
    let shape = (1.5, ocp.settings.ts, ocp.horizon());
    replay::replay_models(track, record, shape, replay::Models::Fixed(w), |_, p| {
        infos.push(sqp.solve(ocp, p));
        sqp.shift(ocp, p.model);
        // the preparation between samples (the advanced step's; nothing for the others)
        sqp.prepare(ocp, p.model);
    });
    infos
}

/// The bench's states (`bench solve`: the physics controller at 1.5 m/s on the built-in track),
/// replayed through the ensemble SQP with uniform weights, with the curvature kept and carried
/// (the defaults) and with the full tape at every iteration after the kinematic ones: both solve
/// every state to the same objective (1e-6 relative), and the first needs fewer full tapes.
#[test]
fn kept_and_carried_curvature_reaches_the_same_solutions_with_fewer_full_tapes() {
    let car = CarParams::orca();
    let track = Track::builtin();
    let record = bench_states(&car, &track, 6.0);
    let (ocp, w) = ensemble(&car);
    let every = SqpSettings { curvature_refresh: 1, carry_curvature: false, ..SqpSettings::default() };
    let runs: Vec<Vec<SolveInfo>> = [SqpSettings::default(), every]
        .into_iter()
        .map(|s| replay_with(&ocp, &w, &track, &record, s))
        .collect();
    let full = |r: &[SolveInfo]| r.iter().map(|i| i.full_hessian_iterations).sum::<usize>();
    for (k, (a, b)) in runs[0].iter().zip(&runs[1]).enumerate() {
        assert_eq!(a.status, SolveStatus::Solved, "state {k}, kept curvature: {:?}", a.status);
        assert_eq!(b.status, SolveStatus::Solved, "state {k}, full tape every iteration: {:?}", b.status);
        let rel = (a.objective - b.objective).abs() / b.objective.abs().max(1e-6);
        assert!(rel <= 1e-6, "state {k}: objectives {} and {} differ by {rel:.1e}", a.objective, b.objective);
    }
    let (kept, each) = (full(&runs[0]), full(&runs[1]));
    eprintln!("{} states: full tapes {kept} kept and carried, {each} at every iteration", record.len());
    assert!(each > 0, "no state needed the full Hessian: the test does not exercise it");
    assert!(kept < each, "kept and carried curvature took {kept} full tapes, every iteration {each}");
}

/// The line search's full-step trial point evaluated with the `F, A, B` tape and, once accepted,
/// reused as the next linearisation (`reuse_trial`): the same iterates as evaluating `F` alone
/// there and the tape again at the next iteration (the same iterations, merit evaluations and
/// objectives to 1e-12), with one stage-tape evaluation fewer per accepted full step.
#[test]
fn reusing_the_trial_point_gives_the_same_iterates() {
    let car = CarParams::orca();
    let track = Track::builtin();
    let record = bench_states(&car, &track, 4.0);
    let (ocp, w) = ensemble(&car);
    let runs: Vec<Vec<SolveInfo>> = [true, false]
        .into_iter()
        .map(|reuse_trial| {
            replay_with(&ocp, &w, &track, &record, SqpSettings { reuse_trial, ..SqpSettings::default() })
        })
        .collect();
    let mut multi = 0;
    for (k, (a, b)) in runs[0].iter().zip(&runs[1]).enumerate() {
        assert_eq!((a.status, a.iterations), (b.status, b.iterations), "state {k}");
        assert_eq!(a.merit_evaluations, b.merit_evaluations, "state {k}");
        let rel = (a.objective - b.objective).abs() / b.objective.abs().max(1e-6);
        assert!(
            rel <= 1e-12,
            "state {k}: objectives {} and {} differ by {rel:.1e}",
            a.objective,
            b.objective
        );
        multi += usize::from(a.iterations > 1);
    }
    assert!(multi > 100, "only {multi} solves took more than one iteration: nothing was reused");
}

/// The physics RTI's plans on the states `record` of `track` against the converged SQP's:
/// `settings`' relative objective gaps, sorted, over the instances SQP solved.
fn rti_gaps(track: &Track, record: &[glassbox::simulation::Sample], settings: SqpSettings) -> Vec<f64> {
    let ocp = Ocp::physics(CarParams::orca(), OcpSettings::default()).unwrap();
    let p = [1.0, 1.0, 1.0];
    let converged = replay_with(&ocp, &p, track, record, SqpSettings::default());
    let rti = replay_with(&ocp, &p, track, record, settings);
    let mut gaps: Vec<f64> = rti
        .iter()
        .zip(&converged)
        .filter(|(_, c)| c.status == SolveStatus::Solved)
        .map(|(r, c)| ((r.objective - c.objective) / c.objective.abs()).abs())
        .collect();
    gaps.sort_by(f64::total_cmp);
    gaps
}

/// RTI along the loop: with the proximal weight carried from sample to sample (the default),
/// the one-iteration plans of the bench's states (physics model) come within 1e-3 of the
/// converged SQP's objective (median, relative); started at `prox` again every sample they stop
/// more than 1e-2 short (a few percent: the proximal term holds each step back).
#[test]
fn rti_with_the_proximal_weight_carried_converges_along_the_loop() {
    let track = Track::builtin();
    let record = bench_states(&CarParams::orca(), &track, 6.0);
    let median_gap = |settings: SqpSettings| {
        let gaps = rti_gaps(&track, &record, settings);
        gaps[gaps.len() / 2]
    };
    let carried = median_gap(SqpSettings::rti());
    let restarted = median_gap(SqpSettings { carry_prox: false, ..SqpSettings::rti() });
    assert!(carried < 1e-3, "carried: median gap {carried:e}");
    assert!(restarted > 1e-2, "restarted at prox every sample: median gap {restarted:e}");
}

/// RTI's advanced step on the ETHZ track's states (the shipped data): each feedback prepared on
/// the predicted next state comes closer to the converged optimum than plain RTI, in the median
/// and by more in the tail (`bench solve --solver rti --track data/ethz [--advanced-step]`:
/// median 1.3e-4 -> 3.7e-5, p95 9.2e-3 -> 1.1e-3).
#[test]
fn rti_with_the_advanced_step_comes_closer_to_the_optimum() {
    let Some(data) = support::data_dir() else { return };
    let track = Track::load(data.join("ethz").to_str().unwrap()).unwrap();
    let record = bench_states(&CarParams::orca(), &track, 8.0);
    let gaps = |settings: SqpSettings| {
        let gaps = rti_gaps(&track, &record, settings);
        (gaps[gaps.len() / 2], gaps[gaps.len() * 95 / 100])
    };
    let plain = gaps(SqpSettings::rti());
    let advanced = gaps(SqpSettings { advanced_step: true, ..SqpSettings::rti() });
    eprintln!("median, p95 gap: plain {plain:?}, advanced {advanced:?}");
    assert!(
        advanced.0 < plain.0 && advanced.1 < 0.5 * plain.1,
        "advanced {advanced:?} against plain {plain:?}"
    );
}
