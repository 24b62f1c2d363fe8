//! `glassbox demo`: the adaptive white-box ensemble NMPC on built-in data. The orca car drives the
//! built-in circuit with the hybrid specialist library; after one lap the track turns wet
//! (friction 1 -> 0.5). The adaptive controller (Governor on) and the frozen baseline (weights
//! fixed at their nominal estimate) drive the same scenario; both post-shift RMSEs are printed and
//! the report goes to `out/demo`. With `--objective race` both race instead (docs/racing.md): the
//! shift after the first lap, the lap times printed, the path on the report coloured by speed.

use crate::args::user_error;
use crate::commands::simulate::{self, check_out, prepare, print_summary, run_controller, warn_summary};
use crate::{print_json, CmdResult};
use glassbox::control::factory::{QpKind, SolverKind};
use glassbox::control::mpcc::Objective;
use glassbox::experiments::scenario::{ControllerKind, ExperimentSpec, Scenario};
use glassbox::specialist::tier::Tier;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// sqp (converged), rti (one QP per sample), ipopt or ipopt-lbfgs (feature `ipopt`); default
    /// sqp, rti when racing.
    #[arg(long)]
    solver: Option<String>,
    /// track (the centre line at 1 m/s, the paper's protocol) or race (progress within the track
    /// and tyre limits).
    #[arg(long, default_value = "track")]
    objective: String,
    /// QP backend of sqp/rti: riccati, condensed, active-set or clarabel.
    #[arg(long, default_value = "riccati")]
    qp: String,
    /// Scenario: wet, fleet, nominal or grip.
    #[arg(long, default_value = "wet")]
    scenario: String,
    /// Print both summaries as JSON: {"adaptive": ..., "frozen": ...}.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> CmdResult {
    let scenario = Scenario::parse(&a.scenario).map_err(|e| format!("--scenario: {}", user_error(e)))?;
    let objective = Objective::parse(&a.objective).map_err(|e| format!("--objective: {}", user_error(e)))?;
    let spec = ExperimentSpec {
        scenario,
        solver: match &a.solver {
            Some(name) => SolverKind::parse(name).map_err(|e| format!("--solver: {}", user_error(e)))?,
            None => SolverKind::default_for(objective),
        },
        objective,
        qp: QpKind::parse(&a.qp).map_err(|e| format!("--qp: {}", user_error(e)))?,
        library: Some(glassbox::specialist::tier::default_library_dir_for(
            "orca",
            Tier::Hybrid,
            objective == Objective::Race,
        )),
        ..ExperimentSpec::default()
    };
    let controllers = [ControllerKind::Adaptive, ControllerKind::Frozen];
    let p = prepare(&spec, &controllers)?;
    check_out(&a.out)?;
    simulate::clear_run_record(&a.out, &["adaptive", "frozen"])?;
    if !a.json {
        let n = p.experiment.ensemble.as_ref().map_or(0, |o| o.np);
        if objective == Objective::Race {
            println!(
                "orca on the built-in track, hybrid specialists ({n} of them), racing for {:.1} s, {} after the first lap",
                p.settings.duration,
                p.settings.scenario.name()
            );
        } else {
            println!(
                "orca on the built-in track, hybrid specialists ({n} of them), {} at {:.1} s of {:.1} s, v_ref {} m/s",
                p.settings.scenario.name(),
                p.settings.shift_at,
                p.settings.duration,
                p.settings.v_ref
            );
        }
    }
    let w0 = p.experiment.nominal_weights(&p.settings, &p.track).map_err(user_error)?;
    let (sa, sf) = (a.out.join("adaptive_samples.csv"), a.out.join("frozen_samples.csv"));
    let (adaptive, _) =
        run_controller(&p, ControllerKind::Adaptive, Some(&w0), "adaptive", Some((&sa, true)))?;
    let (frozen, _) = run_controller(&p, ControllerKind::Frozen, Some(&w0), "frozen", Some((&sf, true)))?;
    let title = match (objective, adaptive.summary.shift_at_s) {
        (Objective::Race, Some(t)) => format!(
            "glassbox demo: racing, {} shift after the first lap ({t:.1} s), adaptive vs frozen (orca, built-in track, tier 3b)",
            p.settings.scenario.name()
        ),
        _ => format!(
            "glassbox demo: {} shift at {:.1} s, adaptive vs frozen (orca, built-in track, tier 3b)",
            p.settings.scenario.name(),
            p.settings.shift_at
        ),
    };
    let runs = [("adaptive", &adaptive, Some(&w0[..])), ("frozen", &frozen, Some(&w0[..]))];
    simulate::write_outputs(&a.out, &p, &runs, &title, true, None)?;
    warn_summary("adaptive", &adaptive.summary);
    warn_summary("frozen", &frozen.summary);
    if a.json {
        return print_json(&serde_json::json!({ "adaptive": adaptive.summary, "frozen": frozen.summary }));
    }
    print_summary("adaptive", &adaptive.summary);
    print_summary("frozen", &frozen.summary);
    if let (Some(ra), Some(rf)) = (&adaptive.summary.race, &frozen.summary.race) {
        let lap = |r: &glassbox::simulation::RaceSummary| {
            r.lap_post_shift_mean_s.map_or("-".into(), |t| format!("{t:.2} s"))
        };
        println!(
            "lap after the shift: adaptive {} ({} off-track samples), frozen {} ({} off-track samples)",
            lap(ra),
            adaptive.summary.off_track_steps,
            lap(rf),
            frozen.summary.off_track_steps
        );
    } else {
        let (pa, pf) = (adaptive.summary.post_shift.rmse.position, frozen.summary.post_shift.rmse.position);
        println!(
            "post-shift position RMSE: adaptive {pa:.4} m, frozen {pf:.4} m ({:+.1} %)",
            100.0 * (pa - pf) / pf
        );
    }
    println!("wrote {}/{{report.svg,run.json,adaptive_*,frozen_*}}", a.out.display());
    Ok(())
}
