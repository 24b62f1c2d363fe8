//! `glassbox simulate`: one closed-loop experiment (scenario x tier x controller), and the
//! report writer `glassbox demo` shares.

use crate::{print_json, write_file, CmdResult};
use glassbox::control::factory::SolverSpec;
use glassbox::experiments::scenario::{ControllerKind, Experiment, Scenario, ScenarioSettings};
use glassbox::simulation;
use glassbox::specialist::tier::{self, Tier};
use glassbox::specialist::{NoiseSpec, NoiseTarget};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Integrator};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Clone)]
pub struct Args {
    /// Parameter set: orca, orca-dd or f1tenth.
    #[arg(long, default_value = "orca")]
    pub car: String,
    /// A folder with `<name>_center.txt` (ETHZ format), such a file, a CSV `x,y[,width]`, or `builtin`.
    #[arg(long, default_value = "builtin")]
    pub track: String,
    /// Scale the track (default: 4.3 for f1tenth, the 1:10 car on a 1:43 track; 1 otherwise).
    #[arg(long)]
    pub track_scale: Option<f64>,
    /// adaptive (Governor on), frozen (weights fixed at their nominal estimate), physics (the
    /// physics model at the nominal regime) or oracle (the physics model at the true regime).
    #[arg(long, default_value = "adaptive")]
    pub controller: String,
    /// Specialists of the ensemble: 1 (exact models), 2 (exact, noisy measurements), 3a (Adam
    /// MLPs), 3b (hybrid MLPs).
    #[arg(long, default_value = "3b")]
    pub tier: String,
    /// Specialist library (default: models/<car>/hybrid, models/<car>/adam for tier 3a; tiers 1 and
    /// 2 take its regimes).
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// The plant's regime shift: wet (mu 1 -> 0.5), fleet (mu 0.5, mass 1.2, drag 1.4), nominal
    /// (none) or grip (mu 1 -> 1.25).
    #[arg(long, default_value = "wet")]
    pub scenario: String,
    /// Time of the shift, s (default: one lap at v_ref).
    #[arg(long)]
    pub shift_at: Option<f64>,
    /// Simulated time, s (default: two laps at v_ref).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Reference speed, m/s (default: 1.0; 2.5 for f1tenth).
    #[arg(long)]
    pub v_ref: Option<f64>,
    /// Seed of the measurement noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Measurement noise (standard deviation in each state's units) for any tier (default: 0.05
    /// for tier 2, none otherwise).
    #[arg(long)]
    pub noise_sigma: Option<f64>,
    /// Who sees the noisy measurement: governor, or both (the Governor and the controller).
    #[arg(long, default_value = "both")]
    pub noise_target: String,
    /// sqp (converged), rti (one QP per sample), ipopt or ipopt-lbfgs (feature `ipopt`).
    #[arg(long, default_value = "sqp")]
    pub solver: String,
    /// QP backend of sqp/rti: riccati (structure-exploiting interior point) or clarabel.
    #[arg(long, default_value = "riccati")]
    pub qp: String,
    /// Experiment integrator: rkf45, rk4 (4 sub-steps), rk4:N.
    #[arg(long, default_value = "rkf45")]
    pub integrator: String,
    /// Output folder (samples.csv, summary.json, report.svg).
    #[arg(long, default_value = "out/simulate")]
    pub out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Faults to inject, e.g. `nan=3@2.0,drop=0.05,fail=0.02,spike=0.01:0.5,delay,specialist-nan=3@1.08`:
    /// bursts of N NaN/inf measurements every S s, dropped (stale) measurements, solver failures,
    /// noise spikes (rate:sigma), a one-sample actuator delay, specialist I returning NaN above vx.
    #[arg(long, default_value = "")]
    pub faults: String,
    /// The Governor's proximal weight `rho`, relative to the mean diagonal of its window's Gram
    /// matrix (it keeps the weights where the window does not excite a direction).
    #[arg(long)]
    pub rho: Option<f64>,
    /// Leave wall-clock fields (solve times) out of the JSON and CSV, so that two runs compare
    /// byte for byte.
    #[arg(long)]
    pub no_timings: bool,
}

/// Everything `simulate` checks before any work: car, track, library, settings, solver.
pub struct Prepared {
    pub track: Track,
    pub settings: ScenarioSettings,
    pub experiment: Experiment,
}

/// The default library folder `models/<car>/<kind>`: relative to the working directory, else to
/// the repository this binary was built from.
pub fn default_library(car: &str, tier: Tier) -> PathBuf {
    let rel = Path::new("models").join(car).join(tier.default_library());
    if rel.is_dir() {
        return rel;
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(&rel);
    if repo.is_dir() {
        repo
    } else {
        rel
    }
}

/// Parses and checks the arguments, loads the track and the library, and builds the OCPs.
pub fn prepare(a: &Args, controllers: &[ControllerKind]) -> Result<Prepared, String> {
    let e = |e: glassbox::Error| e.to_string();
    let car = CarParams::by_name(&a.car).map_err(e)?;
    let scenario = Scenario::parse(&a.scenario).map_err(|e| format!("--scenario: {}", strip(e)))?;
    let tier = Tier::parse(&a.tier).map_err(|e| format!("--tier: {}", strip(e)))?;
    let integrator = Integrator::parse(&a.integrator).map_err(|e| format!("--integrator: {e}"))?;
    if a.integrator == "euler" {
        return Err(
            "--integrator: the plant needs rkf45 or rk4 (euler is the controller's discretisation)".into()
        );
    }
    let target = match a.noise_target.as_str() {
        "governor" => NoiseTarget::Governor,
        "both" => NoiseTarget::GovernorAndController,
        other => return Err(format!("--noise-target `{other}` (valid: governor, both)")),
    };
    let solver = SolverSpec::new(&a.solver, &a.qp);
    solver.validate().map_err(strip)?;
    let scale = a.track_scale.unwrap_or(car.track_scale());
    if !(scale.is_finite() && scale > 0.0 && scale <= 1000.0) {
        return Err(format!("--track-scale {scale} must be in (0, 1000]"));
    }
    let mut track = Track::load(&a.track).map_err(e)?;
    if scale != 1.0 {
        track = track.scaled(scale);
    }
    let mut s = ScenarioSettings::defaults(&car, &track);
    s.scenario = scenario;
    s.tier = tier;
    s.integrator = integrator;
    s.seed = a.seed;
    if let Some(v) = a.v_ref {
        let top = car.top_speed();
        if !(v.is_finite() && v > 0.0 && v <= top) {
            return Err(format!(
                "--v-ref = {v} must be in (0, {top:.1}] m/s (the {} car's top speed at full duty)",
                car.name
            ));
        }
        s.v_ref = v;
        s.shift_at = glassbox::experiments::scenario::lap_time(&track, v);
        s.duration = 2.0 * s.shift_at;
    }
    if let Some(d) = a.duration {
        s.duration = d;
        if a.shift_at.is_none() {
            s.shift_at = s.shift_at.min(0.5 * d);
        }
    }
    if let Some(t) = a.shift_at {
        s.shift_at = t;
    }
    if let Some(sigma) = a.noise_sigma {
        s.noise = Some(NoiseSpec { sigma, target });
    } else if tier.noisy() {
        s.noise = Some(NoiseSpec { target, ..NoiseSpec::default() });
    }
    s.faults = glassbox::simulation::Faults::parse(&a.faults).map_err(strip)?;
    s.validate().map_err(strip)?;
    let needs_library = controllers.iter().any(|c| c.uses_ensemble());
    let set = if needs_library {
        let dir = a.library.clone().unwrap_or_else(|| default_library(&car.name, tier));
        let mut set = tier::load_tier(&car, tier, &dir).map_err(|e| format!("--library: {e}"))?;
        if let Some((i, vx)) = s.faults.specialist_nan {
            set.inject_nan(i, vx).map_err(strip)?;
        }
        Some(set)
    } else {
        None
    };
    let mut experiment = Experiment::new(car.clone(), set, solver).map_err(strip)?;
    if let Some(rho) = a.rho {
        if !(rho.is_finite() && (0.0..=1e6).contains(&rho)) {
            return Err(format!("--rho {rho} must be in [0, 1e6]"));
        }
        experiment.governor.rho = rho;
    }
    Ok(Prepared { track, settings: s, experiment })
}

/// A library error as the user reads it (see [`crate::args::user_error`]).
pub fn strip(e: glassbox::Error) -> String {
    crate::args::user_error(e)
}

/// Creates `out` and checks it is writable, before any work.
pub fn check_out(out: &Path) -> CmdResult {
    std::fs::create_dir_all(out).map_err(|e| format!("--out {}: {e}", out.display()))?;
    let probe = out.join(".glassbox-write-test");
    std::fs::write(&probe, b"").map_err(|e| format!("--out {}: not writable: {e}", out.display()))?;
    let _ = std::fs::remove_file(probe);
    Ok(())
}

/// Runs one controller of a prepared experiment, with a progress bar. With `stream`, the samples
/// are also written to that CSV as they come (whole lines), so that an interrupted run leaves a
/// valid, truncated record; the complete file replaces it at the end.
pub fn run_controller(
    p: &Prepared,
    controller: ControllerKind,
    initial: Option<&[f64]>,
    label: &str,
    stream: Option<(&Path, bool)>,
) -> Result<simulation::Run, String> {
    use std::io::Write;
    let mut s = p.settings.clone();
    s.controller = controller;
    let steps = (s.duration / 0.02).round() as usize;
    let bar = crate::progress::Bar::new(label, steps);
    let mut file = match stream {
        Some((path, _)) => Some(std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?),
        None => None,
    };
    let timings = stream.is_none_or(|(_, t)| t);
    let mut header = false;
    let run = p
        .experiment
        .run(&s, &p.track, initial, |st| {
            bar.set_with(st.done, &format!("{:>5.1}/{:.1} s", st.done as f64 * 0.02, st.total as f64 * 0.02));
            if let Some(f) = file.as_mut() {
                if !header {
                    let _ = f.write_all(simulation::csv_header(st.weights.len(), timings).as_bytes());
                    header = true;
                }
                let _ = f.write_all(simulation::csv_row(st.sample, st.weights, timings).as_bytes());
            }
        })
        .map_err(strip)?;
    bar.finish();
    Ok(run)
}

pub fn run(a: Args) -> CmdResult {
    let controller =
        ControllerKind::parse(&a.controller).map_err(|e| format!("--controller: {}", strip(e)))?;
    let p = prepare(&a, &[controller])?;
    check_out(&a.out)?;
    let initial = if controller.uses_ensemble() {
        Some(p.experiment.nominal_weights(&p.settings, &p.track).map_err(strip)?)
    } else {
        None
    };
    let stream = a.out.join("samples.csv");
    let run = run_controller(
        &p,
        controller,
        initial.as_deref(),
        controller.name(),
        Some((&stream, !a.no_timings)),
    )?;
    let title = format!(
        "{} on {}: {} controller, tier {}, {} at {:.1} s",
        a.car,
        p.track.name(),
        controller.name(),
        p.settings.tier.name(),
        p.settings.scenario.name(),
        p.settings.shift_at
    );
    write_outputs(&a.out, &p.track, &[(controller.name(), &run)], &title, !a.no_timings)?;
    // what `glassbox audit --run` needs to re-evaluate a sample
    let cfg = serde_json::json!({
        "car": a.car,
        "track": a.track,
        "controller": controller.name(),
        "tier": p.settings.tier.name(),
        "library": p.experiment.set.as_ref().map(|s| s.library.clone()),
        "scenario": p.settings.scenario.name(),
        "solver": p.experiment.solver,
        "settings": p.settings,
    });
    write_file(&a.out.join("run.json"), &serde_json::to_string_pretty(&cfg).map_err(|e| e.to_string())?)?;
    if a.json {
        print_json(&summary_json(&run.summary, !a.no_timings))?;
    } else {
        print_summary(controller.name(), &run.summary);
        println!("wrote {}/{{samples.csv,summary.json,report.svg}}", a.out.display());
    }
    if run.summary.verdict == simulation::Verdict::Diverged {
        return Err(format!(
            "the run diverged at t = {:.2} s (non-finite state)",
            run.summary.steps as f64 * 0.02
        ));
    }
    Ok(())
}

/// Prints a summary for a person.
pub fn print_summary(name: &str, s: &simulation::Summary) {
    println!(
        "{name}: {:?}, {} steps, {:.2} laps, failures {}, fallbacks {}, off-track steps {}, max |cross-track| {:.3} m",
        s.verdict, s.steps, s.laps, s.failures, s.fallbacks, s.off_track_steps, s.max_abs_cross_track_m
    );
    for (w, label) in [(&s.pre_shift, "pre-shift "), (&s.post_shift, "post-shift")] {
        println!(
            "  {label} rmse: vx {:.4} m/s  vy {:.4} m/s  position {:.4} m",
            w.rmse.vx, w.rmse.vy, w.rmse.position
        );
    }
    let f = &s.faults;
    if f.nan_measurements
        + f.dropped_measurements
        + f.injected_solver_failures
        + f.noise_spikes
        + f.delayed_inputs
        + f.non_finite_solves
        > 0
    {
        println!(
            "  faults: {} NaN/inf measurements, {} dropped, {} injected solver failures, {} noise spikes, {} delayed inputs, {} non-finite solves; {} Governor rejections",
            f.nan_measurements, f.dropped_measurements, f.injected_solver_failures, f.noise_spikes, f.delayed_inputs, f.non_finite_solves, s.governor_rejected
        );
    }
    let adapt = s.adaptation_time_s.map_or("never".to_string(), |t| format!("{t:.2} s"));
    println!(
        "  adaptation time {adapt}, out of box {:.1} %, solve median {:.3} ms p95 {:.3} ms",
        100.0 * s.out_of_box_fraction,
        s.solve_ms.median,
        s.solve_ms.p95
    );
}

/// A summary as JSON; without `timings`, no wall-clock field (`solve_ms`, `breakdown_ms`).
pub fn summary_json(s: &simulation::Summary, timings: bool) -> serde_json::Value {
    let mut v = serde_json::to_value(s).unwrap_or_default();
    if !timings {
        if let Some(o) = v.as_object_mut() {
            o.remove("solve_ms");
            o.remove("breakdown_ms");
        }
    }
    v
}

/// Writes `samples.csv` and `summary.json` of each run (prefixed by its name when there are
/// several) and `report.svg`; without `timings`, no wall-clock values.
pub fn write_outputs(
    out: &Path,
    track: &Track,
    runs: &[(&str, &simulation::Run)],
    title: &str,
    timings: bool,
) -> CmdResult {
    for (name, run) in runs {
        let prefix = if runs.len() > 1 { format!("{name}_") } else { String::new() };
        write_file(
            &out.join(format!("{prefix}samples.csv")),
            &simulation::to_csv(&run.samples, &run.weights, run.n_weights, timings),
        )?;
        let json =
            serde_json::to_string_pretty(&summary_json(&run.summary, timings)).map_err(|e| e.to_string())?;
        write_file(&out.join(format!("{prefix}summary.json")), &json)?;
    }
    write_file(&out.join("report.svg"), &crate::render::report::run_figure(track, runs, title))
}
