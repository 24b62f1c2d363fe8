//! Re-simulation of BayesRace's recorded closed-loop run (shared/data/reference).

use glassbox::simulation::reference::{validate, Trajectory};
use glassbox::vehicle::{CarParams, Integrator, Regime};
use std::path::PathBuf;

#[path = "support/data.rs"]
mod support;

fn reference_file() -> Option<PathBuf> {
    Some(support::data_dir()?.join("reference/orca_nmpc_ethz_nocons.csv"))
}

#[test]
fn rkf45_reproduces_the_recorded_plant() {
    let Some(path) = reference_file() else { return };
    let traj = Trajectory::load(&path).unwrap();
    assert_eq!(traj.steps(), 405);
    let v = validate(&traj, &CarParams::orca(), &Regime::NOMINAL, Integrator::Rkf45);
    for (i, e) in v.max_abs_error_per_state.iter().enumerate() {
        assert!(*e <= 1e-9, "state {i}: max error {e}");
    }
    // the check discriminates: Euler, and the full-Pacejka parameter set, do not reproduce it
    let euler = validate(&traj, &CarParams::orca(), &Regime::NOMINAL, Integrator::Euler);
    assert!(euler.max_abs_error > 1e-4, "euler {}", euler.max_abs_error);
    let dd = validate(&traj, &CarParams::orca_dd(), &Regime::NOMINAL, Integrator::Rkf45);
    assert!(dd.max_abs_error > 1e-4, "orca-dd {}", dd.max_abs_error);
}

#[test]
fn malformed_trajectories_name_the_position() {
    let dir = std::env::temp_dir().join(format!("glassbox-ref-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let h = "t,x,y,psi,vx,vy,omega,D,delta\n";
    let cases = [
        ("a.csv", format!("{h}0,0,0,0,1,0,0,0.5,0\n0.02,0,0,0,1,0,nan,0.5,0\n0.04,0,0,0,1,0,0,,\n"), ":3:7:"),
        ("b.csv", format!("{h}0,0,0,0,1,0,0,0.5,0\n0.02,0,0,0,1,0,0\n"), ":3:"),
        ("c.csv", "t,x,y\n0,0,0\n".to_string(), ":1:1:"),
        ("d.csv", format!("{h}0,0,0,0,1,0,0,0.5,0\n0,0,0,0,1,0,0,0.5,0\n"), "does not increase"),
    ];
    for (name, text, expect) in cases {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        let e = Trajectory::load(&p).unwrap_err().to_string();
        assert!(e.contains(p.to_str().unwrap()) && e.contains(expect), "{name}: {e}");
    }
}
