//! Lap timing: on synthetic progress traces whose lap times are known, and on a closed-loop run
//! whose lap must take the track's length over the speed it was driven at.

use glassbox::control::factory::SolverKind;
use glassbox::simulation::lap_times;

fn assert_close(got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "laps {got:?} against {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= tol, "lap {g} against {w} ({got:?})");
    }
}

#[test]
fn lap_times_of_synthetic_progress() {
    let ts = 0.02;
    let t: Vec<f64> = (0..=1500).map(|k| k as f64 * ts).collect();
    // constant 1 m/s on a 5 m track: a lap every 5 s (6 laps in 30 s)
    let p: Vec<f64> = t.iter().map(|t| 1.0 * t).collect();
    assert_close(&lap_times(&t, &p, 5.0), &[5.0; 6], 1e-9);
    // 2 m/s for 10 s, then 0.5 m/s: laps of 4 m end at 2, 4, 6, 8, 10 s, then every 8 s
    let p: Vec<f64> = t.iter().map(|&t| if t <= 10.0 { 2.0 * t } else { 20.0 + 0.5 * (t - 10.0) }).collect();
    assert_close(&lap_times(&t, &p, 4.0), &[2.0, 2.0, 2.0, 2.0, 2.0, 8.0, 8.0], 1e-9);
    // a crossing between samples is interpolated: 1.3 m/s on a 1 m track (lap 1/1.3 s)
    let p: Vec<f64> = t.iter().map(|t| 1.3 * t).collect();
    let laps = lap_times(&t, &p, 1.0);
    assert_eq!(laps.len(), 39);
    assert_close(&laps[..3], &[1.0 / 1.3; 3], 1e-9);
    // backwards over the line and forwards again: the lap ends at the first crossing, and the
    // next one is counted from there
    // forwards to 4 m, back to 3 m, forwards again, on a 3.5 m track: lap 1 ends at 3.5 s, and
    // lap 2 when the progress first reaches 7 m, at 9 s
    let p: Vec<f64> = t
        .iter()
        .map(|&t| {
            if t <= 4.0 {
                t
            } else if t <= 5.0 {
                8.0 - t
            } else {
                t - 2.0
            }
        })
        .collect();
    assert_close(&lap_times(&t, &p, 3.5), &[3.5, 5.5, 3.5, 3.5, 3.5, 3.5, 3.5, 3.5], 1e-9);
    // a run shorter than a lap, a bad length, mismatched arrays: no laps
    assert!(lap_times(&t[..100], &p[..100], 5.0).is_empty());
    assert!(lap_times(&t, &p, 0.0).is_empty() && lap_times(&t, &p, f64::NAN).is_empty());
    assert!(lap_times(&t, &p[..10], 1.0).is_empty());
}

#[test]
fn racing_laps_split_at_the_shift() {
    use glassbox::simulation::RaceSummary;
    // the shift comes with the second sample after the line is crossed at 7.5 s
    let r = RaceSummary::of(&[7.5, 10.0, 10.2], Some(7.54), 0.02, &[]);
    assert_eq!((r.laps_pre_shift_s, r.laps_post_shift_s.clone()), (vec![7.5], vec![10.0, 10.2]));
    assert!((r.lap_post_shift_mean_s.unwrap() - 10.1).abs() < 1e-12);
    // a shift in the middle of lap 2: lap 2 is neither wholly before nor after; it counts before
    let r = RaceSummary::of(&[7.5, 10.0, 10.2], Some(12.0), 0.02, &[]);
    assert_eq!((r.laps_pre_shift_s, r.laps_post_shift_s), (vec![7.5, 10.0], vec![10.2]));
    // no shift (the first lap never completed) and no laps
    let r = RaceSummary::of(&[7.5], None, 0.02, &[]);
    assert!(r.laps_post_shift_s.is_empty() && r.lap_post_shift_mean_s.is_none());
    assert_eq!((r.slack_solves, r.track_slack_max_m), (0, 0.0));
}

#[test]
fn a_closed_loop_lap_takes_the_length_over_the_speed() {
    use glassbox::prelude::*;
    let spec =
        ExperimentSpec { controller: ControllerKind::Physics, solver: SolverKind::Rti, ..Default::default() };
    let p = spec.prepare(&[ControllerKind::Physics]).unwrap();
    let (run, _) = p.run(ControllerKind::Physics, None, |_| {}).unwrap();
    let s = &run.summary;
    assert_eq!(s.lap_times_s.len(), s.laps.floor() as usize, "{:?} for {} laps", s.lap_times_s, s.laps);
    let (mean, top) = (s.speed_mean_mps.unwrap(), s.speed_max_mps.unwrap());
    assert!(top >= mean && mean > 0.5, "speeds {mean} {top}");
    // the centre line's length over the mean speed, within the difference between the car's
    // path and the centre line (2%)
    let want = p.track.length() / mean;
    assert!((s.lap_times_s[0] - want).abs() <= 0.02 * want, "lap {} against {want}", s.lap_times_s[0]);
    assert_eq!(s.boundary_violation_max_m, Some(0.0));
    // the tracking objective has no racing metrics (and summary.json no `race` field)
    assert!(s.race.is_none() && !serde_json::to_string(s).unwrap().contains("\"race\""));
}
