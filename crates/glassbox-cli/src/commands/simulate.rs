//! `glassbox simulate`: one closed-loop experiment (scenario x tier x controller), and the
//! report writer `glassbox demo` shares.

use crate::args::user_error;
use crate::{print_json, write_file, CmdResult};
use glassbox::control::factory::{QpKind, SolverKind};
use glassbox::experiments::scenario::{
    ControllerKind, ExperimentSpec, Prepared, RunEntry, RunManifest, Scenario, RUN_MANIFEST_VERSION,
};
use glassbox::simulation;
use glassbox::specialist::tier::{default_library_dir_for, Tier};
use glassbox::specialist::NoiseTarget;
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
    /// Width of the track in m, for a track whose files give none (a centre line without borders
    /// or width column; such a track is refused otherwise: off-track detection needs the width).
    #[arg(long)]
    pub track_width: Option<f64>,
    /// adaptive (Governor on), frozen (weights fixed at their nominal estimate), physics (the
    /// physics model at the nominal regime) or oracle (the physics model at the true regime).
    #[arg(long, default_value = "adaptive")]
    pub controller: String,
    /// Specialists of the ensemble: 1 (exact models), 2 (exact, noisy measurements), 3a (Adam
    /// MLPs), 3b (hybrid MLPs).
    #[arg(long, default_value = "3b")]
    pub tier: String,
    /// Specialist library (default: models/<car>/hybrid, models/<car>/adam for tier 3a, and with
    /// `--objective race` models/<car>/hybrid-race and adam-race, trained on the racing envelope,
    /// where shipped; tiers 1 and 2 take its regimes).
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// The plant's regime shift: wet (mu 1 -> 0.5), fleet (mu 0.5, mass 1.2, drag 1.4), nominal
    /// (none), grip (mu 1 -> 1.25), or a condition: a step to any regime (`mu=0.35,mass=1.3`), a
    /// ramp from the shift (`ramp:mu=1->0.4:5`, over 5 s), a patch of the track from the shift on
    /// (`patch:mu=0.5:s=6..11`, arc lengths in m), and the tyre's `b=`/`c=` scales beside any of
    /// them (docs/beyond-the-library.md).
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
    /// sqp (converged), rti (one QP per sample), ipopt or ipopt-lbfgs (feature `ipopt`); default
    /// sqp, and rti with `--objective race` (sqp races too: damped iterations until the applied
    /// input settles, docs/racing.md).
    #[arg(long)]
    pub solver: Option<String>,
    /// QP backend of sqp/rti: riccati (structure-exploiting interior point), condensed (the same on
    /// the QP condensed to the inputs), active-set (Goldfarb-Idnani on the condensed QP: the
    /// fastest for the tracking horizon; docs/nmpc.md) or clarabel.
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
    /// matrix (it keeps the weights where the window does not excite a direction; default: 1e-1
    /// for the consistent Governor, 1e-2 on noisy measurements, 1e-6 for the paper's).
    #[arg(long)]
    pub rho: Option<f64>,
    /// The Governor: consistent (trapezoidal regression, proximal to the previous weights, at most
    /// 3 specialists, docs/closed-loop.md) or paper (the paper's: Euler, dense weights).
    #[arg(long, default_value = "consistent")]
    pub governor: String,
    /// The Governor's support limit: most specialists in the blend (default: 3; all for the
    /// paper's Governor).
    #[arg(long)]
    pub support: Option<usize>,
    /// The Governor's threshold: weights below it are set to 0 (default: 0.02; 0 for the paper's).
    #[arg(long)]
    pub threshold: Option<f64>,
    /// Samples per Governor regression row: the velocity change over M samples against the sum
    /// of the M one-step predictions (default 1; with noisy measurements 10 removes most of the
    /// noise's bias, docs/closed-loop.md).
    #[arg(long)]
    pub governor_span: Option<usize>,
    /// Transitions in the Governor's sliding window (default 20).
    #[arg(long)]
    pub governor_window: Option<usize>,
    /// The Governor's regime prior: among the blends the window cannot tell apart, the one whose
    /// implied mass and drag moved least, with this weight relative to the window's curvature
    /// (default 0: off; 0.3 acquires the wet mu faster at a biased grip; docs/closed-loop.md).
    #[arg(long)]
    pub regime_prior: Option<f64>,
    /// The most the specialists' own prediction errors (their validation RMSE) may move the
    /// Governor's weights (default 0.1; 0: off, as the paper's Governor; docs/closed-loop.md).
    #[arg(long)]
    pub error_move: Option<f64>,
    /// The surprise that cuts the Governor's window: a transition that misses the blend's
    /// prediction by more than this (scaled residual) starts a new window at once, unsmoothed
    /// (default 0.1; 0: off, as the paper's Governor and on noisy measurements; docs/closed-loop.md).
    #[arg(long)]
    pub surprise: Option<f64>,
    /// Shooting stages of the NMPC (default 15, the paper's; at most 200: the stages are
    /// evaluated 16 at a time).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Explicit-Euler steps per stage of the NMPC's prediction (default 1, the paper's; at most
    /// 16): M steps of Ts/M with the input held. At racing speeds one 20 ms step is centimetres
    /// off the plant; 4 keep the racer on the track on noisy measurements (docs/racing.md, "The
    /// prediction"). The estimators predict with the same model.
    #[arg(long)]
    pub substeps: Option<usize>,
    /// What the NMPC optimises: track (follow the centre line at --v-ref, the paper's protocol)
    /// or race (maximise progress within the track and tyre limits; the shift comes when the
    /// first lap is completed; --v-ref is the start speed). docs/racing.md.
    #[arg(long, default_value = "track")]
    pub objective: String,
    /// Racing: distance kept from each border, m (default 0.05, scaled with the track: 0.215 for
    /// f1tenth); the oracle, told each shift as it comes, keeps shift_margin less (0.01, 0.043;
    /// for the same margin, a --race-config file holding {"shift_margin": 0}). docs/racing.md.
    #[arg(long)]
    pub race_margin: Option<f64>,
    /// Racing: the MPCC's settings as JSON (any of q_contour, q_lag, q_terminal, q_progress, r,
    /// margin, shift_margin, friction_use, slack_l1, slack_l2, v_max, cold_iterations, proximal,
    /// sqp_max_iterations, sqp_tol; the rest the car's defaults).
    #[arg(long)]
    pub race_config: Option<PathBuf>,
    /// When the input reaches the plant: none (synchronous: the plant waits for the solve, the
    /// paper's protocol), measured (after the solve's own wall time; not reproducible) or a
    /// latency in ms (e.g. 20). A controller still busy at a sample starts no new solve.
    #[arg(long, default_value = "none")]
    pub latency: String,
    /// Predict the state forward by the latency with the controller's own model before solving.
    #[arg(long)]
    pub delay_compensation: bool,
    /// Wall-time budget of each solve in ms: the SQP returns its current iterate when it runs out
    /// (status `deadline`). Default: the sample time (20 ms) under a latency, none without.
    #[arg(long)]
    pub deadline_ms: Option<f64>,
    /// RTI's advanced step: between samples, one damped SQP iteration on the problem of the
    /// predicted next state, so that the feedback's QP starts nearly at its optimum (the
    /// tracking rti only; docs/nmpc.md).
    #[arg(long)]
    pub advanced_step: bool,
    /// State estimator between the sensors and the controller: auto (the default: joint on noisy
    /// measurements with the consistent Governor, else none), none (the controller sees the
    /// measurement, the paper's Tier 2), ekf (an extended Kalman filter on the controller's own
    /// model, measurement noise from the tier; the Governor still regresses on the raw
    /// measurement) or joint (the adaptive controller's state and blend weights in one filter, in
    /// place of the Governor's weights; the physics controllers take the ekf; docs/closed-loop.md).
    #[arg(long, default_value = "auto")]
    pub estimator: String,
    /// With --estimator ekf, what the Governor regresses on: raw (the measurement: noisy, but
    /// independent of the blend), filtered (the estimate: smooth, but partly the blend's own
    /// prediction) or regressors (the specialists at the estimate, the velocity changes raw: the
    /// noise no longer shrinks the fitted grip); docs/real-time.md.
    #[arg(long, default_value = "raw")]
    pub governor_input: String,
    /// The tracking controller's speed: auto (grip with the consistent Governor on the tracking
    /// objective, else fixed), fixed (v_ref as given: the paper's protocol, and the study's) or
    /// grip (v_ref as a ceiling under the speed the grip the controller believes can carry in the
    /// track's tightest corner; lowered at once, raised slowly; docs/beyond-the-library.md).
    #[arg(long, default_value = "auto")]
    pub speed: String,
    /// Opt-in: where the library does not explain the car, the adaptive controller plans with
    /// the best affine blend of its window (weights >= -1, summing to 1): the model leaves the
    /// specialists' convex hull along their own directions. Recorded in run.json
    /// (docs/beyond-the-library.md).
    #[arg(long)]
    pub extrapolate: bool,
    /// Leave wall-clock fields (solve times) out of the JSON and CSV, so that two runs compare
    /// byte for byte.
    #[arg(long)]
    pub no_timings: bool,
    /// Racing: a racing line as `glassbox track line` wrote it (its folder): the laps are
    /// compared with it, sector by sector (summary.json `race.line`, the console), and the
    /// report draws it under the path. A line planned for another track, scale or car is refused.
    #[arg(long, value_name = "DIR")]
    pub line: Option<PathBuf>,
    /// Redo a recorded run: its folder or its run.json, or a JSON file of experiment fields
    /// (simulate's options with underscores). The controller and the plant are built as recorded,
    /// the initial weights included; no other experiment option may be given with it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// With --config and a run.json of several runs: which one (adaptive, frozen, ...).
    #[arg(long, requires = "config")]
    pub run: Option<String>,
}

/// The flags' defaults, to tell which experiment options were given with `--config`.
#[derive(clap::Parser)]
struct Defaults {
    #[command(flatten)]
    args: Args,
}

impl Args {
    /// The racing settings of `--race-config` and `--race-margin` ([`race_settings`]).
    fn race_settings(&self) -> Result<Option<glassbox::control::mpcc::MpccSettings>, String> {
        race_settings(&self.car, &self.objective, self.race_config.as_deref(), self.race_margin)
    }

    /// Flags that would do nothing with the controller and noise given, refused by name.
    fn check_combination(&self, controller: ControllerKind) -> Result<(), String> {
        let idle = |flag: &str, why: String| Err(format!("{flag}: {why}; leave it out"));
        if !controller.uses_ensemble() {
            let governor = [
                ("--rho", self.rho.is_some()),
                ("--support", self.support.is_some()),
                ("--threshold", self.threshold.is_some()),
                ("--governor-span", self.governor_span.is_some()),
                ("--governor-window", self.governor_window.is_some()),
                ("--regime-prior", self.regime_prior.is_some()),
                ("--error-move", self.error_move.is_some()),
                ("--surprise", self.surprise.is_some()),
                ("--governor", self.governor != "consistent"),
            ];
            if let Some((flag, _)) = governor.iter().find(|(_, given)| *given) {
                return idle(flag, format!("the {} controller has no Governor", controller.name()));
            }
            if self.library.is_some() {
                return idle(
                    "--library",
                    format!("the {} controller drives the physics model", controller.name()),
                );
            }
        }
        if self.objective == "race" && self.shift_at.is_some() {
            return idle("--shift-at", "a racer's shift comes when it completes its first lap".into());
        }
        let noisy =
            self.noise_sigma.is_some_and(|s| s > 0.0) || (self.noise_sigma.is_none() && self.tier == "2");
        if self.noise_target != "both" && !noisy {
            return idle(
                "--noise-target",
                "the measurements are exact (no --noise-sigma, not tier 2)".into(),
            );
        }
        Ok(())
    }

    /// The experiment these flags describe (names parsed; the library defaulted to
    /// `models/<car>/<tier>`).
    pub fn spec(&self) -> Result<ExperimentSpec, String> {
        let scenario =
            Scenario::parse(&self.scenario).map_err(|e| format!("--scenario: {}", user_error(e)))?;
        let tier = Tier::parse(&self.tier).map_err(|e| format!("--tier: {}", user_error(e)))?;
        let controller = ControllerKind::parse(&self.controller)
            .map_err(|e| format!("--controller: {}", user_error(e)))?;
        self.check_combination(controller)?;
        let objective = glassbox::control::mpcc::Objective::parse(&self.objective)
            .map_err(|e| format!("--objective: {}", user_error(e)))?;
        let noise_target = match self.noise_target.as_str() {
            "governor" => NoiseTarget::Governor,
            "both" => NoiseTarget::GovernorAndController,
            other => return Err(format!("--noise-target `{other}` (valid: governor, both)")),
        };
        Ok(ExperimentSpec {
            car: self.car.clone(),
            track: self.track.clone(),
            track_scale: self.track_scale,
            track_width: self.track_width,
            controller,
            tier,
            library: Some(self.library.clone().unwrap_or_else(|| {
                default_library_dir_for(
                    &self.car,
                    tier,
                    objective == glassbox::control::mpcc::Objective::Race,
                )
            })),
            scenario,
            shift_at: self.shift_at,
            duration: self.duration,
            v_ref: self.v_ref,
            seed: self.seed,
            noise_sigma: self.noise_sigma,
            noise_target,
            solver: match &self.solver {
                Some(name) => SolverKind::parse(name).map_err(|e| format!("--solver: {}", user_error(e)))?,
                None => SolverKind::default_for(objective),
            },
            qp: QpKind::parse(&self.qp).map_err(|e| format!("--qp: {}", user_error(e)))?,
            integrator: self.integrator.clone(),
            faults: self.faults.clone(),
            rho: self.rho,
            governor: glassbox::adaptation::governor::GovernorKind::parse(&self.governor)
                .map_err(|e| format!("--governor: {}", user_error(e)))?,
            support: self.support,
            threshold: self.threshold,
            governor_span: self.governor_span,
            governor_window: self.governor_window,
            regime_prior: self.regime_prior,
            error_move: self.error_move,
            surprise: self.surprise,
            horizon: self.horizon,
            substeps: self.substeps,
            objective,
            race: self.race_settings()?,
            latency: self.latency.clone(),
            delay_compensation: self.delay_compensation,
            deadline_ms: self.deadline_ms,
            advanced_step: self.advanced_step,
            estimator: glassbox::driver::EstimatorChoice::parse(&self.estimator)
                .map_err(|e| format!("--estimator: {}", user_error(e)))?,
            governor_input: glassbox::driver::GovernorInput::parse(&self.governor_input)
                .map_err(|e| format!("--governor-input: {}", user_error(e)))?,
            speed: glassbox::driver::SpeedChoice::parse(&self.speed)
                .map_err(|e| format!("--speed: {}", user_error(e)))?,
            extrapolate: self.extrapolate,
        })
    }
}

/// Checks the experiment, loads the track and the library, and builds the OCPs; errors name the
/// flag.
pub fn prepare(spec: &ExperimentSpec, controllers: &[ControllerKind]) -> Result<Prepared, String> {
    spec.prepare(controllers).map_err(|e| match e {
        e
        @ (glassbox::Error::Io { .. } | glassbox::Error::Invalid { .. } | glassbox::Error::Parse { .. })
            if spec.library.as_ref().is_some_and(|l| e.to_string().contains(&*l.to_string_lossy())) =>
        {
            format!("--library: {e}")
        }
        e => user_error(e),
    })
}

/// Creates `out` and checks it is writable, before any work.
pub fn check_out(out: &Path) -> CmdResult {
    glassbox::util::fs::writable_dir(out).map_err(|e| format!("--out {e}"))
}

/// Removes the record of an earlier run from `out` (its `run.json`, summaries and figure, and the
/// samples of `names`), before a new run streams its samples there: an interrupted run then
/// leaves its own truncated samples and nothing that describes another run (`audit --run`
/// refuses a folder without `run.json`).
pub fn clear_run_record(out: &Path, names: &[&str]) -> CmdResult {
    let mut files =
        vec!["run.json".to_string(), "summary.json".into(), "samples.csv".into(), "report.svg".into()];
    for n in names {
        files.push(format!("{n}_samples.csv"));
        files.push(format!("{n}_summary.json"));
    }
    for f in files {
        let path = out.join(f);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(format!(
                    "--out: {}: {e} (the earlier run's record cannot be replaced)",
                    path.display()
                ))
            }
        }
    }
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
) -> Result<(simulation::Run, Option<Vec<f64>>), String> {
    use std::io::Write;
    let steps = (p.settings.duration / 0.02).round() as usize;
    let bar = crate::progress::Bar::new(label, steps);
    let mut file = match stream {
        Some((path, _)) => Some(std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?),
        None => None,
    };
    let timings = stream.is_none_or(|(_, t)| t);
    let mut header = false;
    let (run, initial) = p
        .run(controller, initial, |st| {
            bar.set_with(st.done, &format!("{:>5.1}/{:.1} s", st.done as f64 * 0.02, st.total as f64 * 0.02));
            if let Some(f) = file.as_mut() {
                if !header {
                    let _ = f.write_all(simulation::csv_header(st.weights.len(), timings).as_bytes());
                    header = true;
                }
                let _ = f.write_all(simulation::csv_row(st.sample, st.weights, timings).as_bytes());
            }
        })
        .map_err(user_error)?;
    bar.finish();
    Ok((run, initial))
}

/// The experiment and initial weights of `--config` (a run folder, a run.json, or a JSON file of
/// experiment fields); refuses experiment options given beside it, by name.
fn recorded(a: &Args, path: &Path) -> Result<(ExperimentSpec, Option<Vec<f64>>), String> {
    use clap::Parser;
    let file = if path.is_dir() { path.join("run.json") } else { path.to_path_buf() };
    let text = std::fs::read_to_string(&file).map_err(|e| format!("--config {}: {e}", file.display()))?;
    let given = serde_json::to_value(a.spec()?).map_err(|e| e.to_string())?;
    let defaults =
        serde_json::to_value(Defaults::parse_from(["simulate"]).args.spec()?).map_err(|e| e.to_string())?;
    let changed: Vec<String> = given
        .as_object()
        .into_iter()
        .flatten()
        .filter(|(k, v)| defaults.get(k.as_str()) != Some(v))
        .map(|(k, _)| format!("--{}", k.replace('_', "-")))
        .collect();
    if !changed.is_empty() {
        return Err(format!(
            "--config {}: {} given beside it; the recorded experiment is redone as it was (edit the file to change it)",
            file.display(),
            changed.join(", ")
        ));
    }
    glassbox::experiments::scenario::controller_config(&text, a.run.as_deref())
        .map_err(|e| format!("--config {}: {}", file.display(), user_error(e)))
}

pub fn run(a: Args) -> CmdResult {
    let (spec, recorded_initial) = match &a.config {
        Some(path) => recorded(&a, path)?,
        None => (a.spec()?, None),
    };
    let controller = spec.controller;
    let p = prepare(&spec, &[controller])?;
    let line = match &a.line {
        None => None,
        Some(_) if p.experiment.solver.race.is_none() => {
            return Err("--line needs --objective race (a tracking run follows the centre line)".into())
        }
        Some(dir) => {
            Some(p.racing_line(dir).map_err(|e| format!("--line {}: {}", dir.display(), user_error(e)))?)
        }
    };
    if p.settings.estimator.is_some() && !p.settings.noisy() {
        eprintln!(
            "warning: --estimator {}: the measurements are exact (no noise): the filter has nothing to remove",
            spec.estimator.name()
        );
    }
    check_out(&a.out)?;
    clear_run_record(&a.out, &[])?;
    let stream = a.out.join("samples.csv");
    let (mut run, initial) = run_controller(
        &p,
        controller,
        recorded_initial.as_deref(),
        controller.name(),
        Some((&stream, !a.no_timings)),
    )?;
    if let Some(line) = &line {
        p.compare_to_line(&mut run, line);
    }
    let when = match (p.experiment.solver.race.is_some(), run.summary.shift_at_s) {
        (false, _) => format!("at {:.1} s", p.settings.shift_at),
        (true, Some(t)) => format!("after the first lap ({t:.1} s), racing"),
        (true, None) => "after the first lap (not completed), racing".into(),
    };
    let title = format!(
        "{} on {}: {} controller, tier {}, {} {when}",
        spec.car,
        p.track.name(),
        controller.name(),
        p.settings.tier.name(),
        p.settings.scenario.name(),
    );
    let title =
        if spec.extrapolate { format!("{title}; extrapolating beyond the library's hull") } else { title };
    write_outputs(
        &a.out,
        &p,
        &[(controller.name(), &run, initial.as_deref())],
        &title,
        !a.no_timings,
        line.as_ref().map(|l| &l.line),
    )?;
    warn_summary(controller.name(), &run.summary);
    if a.json {
        print_json(&run.summary.to_json(!a.no_timings))?;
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
        "{name}: {}, {} steps, {:.2} laps, failures {}, fallbacks {}, off-track steps {}, max |cross-track| {:.3} m",
        s.verdict.as_str(),
        s.steps,
        s.laps,
        s.failures,
        s.fallbacks,
        s.off_track_steps,
        s.max_abs_cross_track_m
    );
    if !s.lap_times_s.is_empty() {
        let laps: Vec<String> = s.lap_times_s.iter().map(|t| format!("{t:.2}")).collect();
        println!(
            "  lap times {} s; speed mean {:.2} m/s, top {:.2} m/s",
            laps.join(", "),
            s.speed_mean_mps.unwrap_or(f64::NAN),
            s.speed_max_mps.unwrap_or(f64::NAN)
        );
    }
    if let Some(r) = &s.race {
        let post: Vec<String> = r.laps_post_shift_s.iter().map(|t| format!("{t:.2}")).collect();
        println!(
            "  race: margin {}, shift at {}, laps after it {} (mean {}); slack in {} solves (track {:.3} m, friction {:.2} m/s^2 at most)",
            r.margin_m.map_or("-".into(), |m| format!("{m:.3} m")),
            s.shift_at_s.map_or("none (no lap completed)".into(), |t| format!("{t:.2} s")),
            if post.is_empty() { "none".into() } else { format!("{} s", post.join(", ")) },
            r.lap_post_shift_mean_s.map_or("-".into(), |t| format!("{t:.2} s")),
            r.slack_solves,
            r.track_slack_max_m,
            r.friction_slack_max_mps2
        );
        if let Some(l) = &r.line {
            let gaps: Vec<String> = l.lap_gaps_s.iter().map(|g| format!("{g:+.2}")).collect();
            let worst =
                l.sectors.iter().max_by(|a, b| (a.driven_s - a.line_s).total_cmp(&(b.driven_s - b.line_s)));
            println!(
                "  against the racing line ({:.3} s a lap, planned at mu {}, mass {}, drag {}): laps {} s{}",
                l.line_lap_s,
                l.line_regime.mu,
                l.line_regime.mass,
                l.line_regime.drag,
                gaps.join(", "),
                worst.map_or(String::new(), |w| format!(
                    "; the last lap lost most from {:.1} to {:.1} m ({:+.3} s of {:.3} s)",
                    w.from_m,
                    w.to_m,
                    w.driven_s - w.line_s,
                    w.line_s
                ))
            );
        }
    }
    // (the centre-line RMSEs measure tracking: a racer leaves the centre line on purpose)
    let windows = if s.race.is_some() {
        &[][..]
    } else {
        &[(&s.pre_shift, "pre-shift "), (&s.post_shift, "post-shift")][..]
    };
    for (w, label) in windows {
        println!(
            "  {label} rmse: vx - v_ref {:.4} m/s  vy {:.4} m/s  position {:.4} m ({} samples)",
            w.rmse.vx, w.rmse.vy, w.rmse.position, w.samples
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
    // the adaptation times under the summary's own names (summary.json)
    if s.shift_at_s.is_some() {
        let time = |t: Option<f64>| t.map_or("never".to_string(), |t| format!("{t:.2} s"));
        println!(
            "  mu_adaptation_time_s {} (the implied friction within 0.05 of the plant's from then on); adaptation_time_s {} (the one-step prediction error back within twice its pre-shift level)",
            time(s.mu_adaptation_time_s),
            time(s.adaptation_time_s)
        );
    }
    // what the library could not explain, and what the controller did about it
    if let Some(t) = s.unexplained_from_s {
        let beyond = s.unexplained_regime.map_or(String::new(), |r| {
            format!("; the data point beyond it to mu {:.2}, mass {:.2}, drag {:.2}", r[0], r[1], r[2])
        });
        println!(
            "  unexplained_from_s {t:.2}: from then the library does not explain the car ({:.0} % of the samples, unexplained_fraction){beyond}",
            100.0 * s.unexplained_fraction.unwrap_or(0.0)
        );
    }
    if let (Some(t), Some(v)) = (s.slowed_from_s, s.v_ref_min_mps) {
        println!(
            "  slowed_from_s {t:.2}: the grip it believes cannot carry the reference speed; down to v_ref_min_mps {v:.3} m/s (--speed fixed keeps it)"
        );
    }
    println!(
        "  out of box {:.1} %, solve median {:.3} ms p95 {:.3} ms",
        100.0 * s.out_of_box_fraction,
        s.solve_ms.median,
        s.solve_ms.p95
    );
    let statuses: Vec<String> = s.solve_status.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!("  solves: {} ({} unusable: fell back)", statuses.join(", "), s.failures);
    if s.governor_surprises > 0 {
        println!(
            "  governor_surprises {}: transitions that cut the Governor's window (samples.csv: governor = surprised)",
            s.governor_surprises
        );
    }
    if let Some(rt) = s.real_time.as_ref().filter(|rt| rt.latency != "none") {
        let deadline = rt.deadline_ms.map_or("none".to_string(), |d| format!("{d} ms"));
        println!(
            "  real time: latency {}{}, deadline {deadline} ({} hits), {} solves, {} busy samples, largest latency {:.2} ms{}",
            rt.latency,
            if rt.delay_compensation { " compensated" } else { "" },
            rt.deadline_hits,
            rt.solves,
            rt.busy_samples,
            rt.max_latency_ms,
            if rt.reproducible { "" } else { "; not reproducible (wall-clock timing)" }
        );
    }
    if let Some(e) = &s.estimation {
        println!(
            "  estimator {}: position error RMSE {:.4} m, mean NEES {:.2} (6 if consistent)",
            e.estimator, e.position_rmse_m, e.nees_mean
        );
    }
}

/// The summary's warnings on stderr, whatever the output format.
pub fn warn_summary(name: &str, s: &simulation::Summary) {
    for w in &s.warnings {
        eprintln!("warning: {name}: {w}");
    }
}

/// Writes `samples.csv` and `summary.json` of each run (prefixed by its name when there are
/// several), `report.svg`, and `run.json` (the folder's manifest: each run's spec and initial
/// weights, what `glassbox audit --run` re-evaluates); without `timings`, no wall-clock values.
pub fn write_outputs(
    out: &Path,
    p: &Prepared,
    runs: &[(&str, &simulation::Run, Option<&[f64]>)],
    title: &str,
    timings: bool,
    line: Option<&glassbox::track::raceline::RacingLine>,
) -> CmdResult {
    let mut manifest = RunManifest { version: RUN_MANIFEST_VERSION, runs: Vec::new() };
    for (name, run, initial) in runs {
        let prefix = if runs.len() > 1 { format!("{name}_") } else { String::new() };
        let (samples, summary) = (format!("{prefix}samples.csv"), format!("{prefix}summary.json"));
        write_file(
            &out.join(&samples),
            &simulation::to_csv(&run.samples, &run.weights, run.n_weights, timings),
        )?;
        write_file(&out.join(&summary), &crate::json_text(&run.summary.to_json(timings))?)?;
        let controller = ControllerKind::parse(name).unwrap_or(p.spec.controller);
        manifest.runs.push(RunEntry {
            name: name.to_string(),
            samples,
            summary,
            spec: ExperimentSpec { controller, ..p.spec.clone() },
            initial_weights: initial.map(<[f64]>::to_vec),
        });
    }
    let figures: Vec<(&str, &simulation::Run)> = runs.iter().map(|(n, r, _)| (*n, *r)).collect();
    write_file(
        &out.join("report.svg"),
        &crate::render::report::run_figure_with_line(&p.track, &figures, title, line),
    )?;
    write_file(&out.join("run.json"), &crate::json_text(&manifest)?)
}

/// The racing settings of `--race-config` (its fields over the car's defaults) and
/// `--race-margin` (`None`: neither given, the car's defaults); either is refused by its own name
/// unless `objective` is `race`.
pub(crate) fn race_settings(
    car: &str,
    objective: &str,
    config: Option<&Path>,
    margin: Option<f64>,
) -> Result<Option<glassbox::control::mpcc::MpccSettings>, String> {
    use glassbox::control::mpcc::MpccSettings;
    if config.is_none() && margin.is_none() {
        return Ok(None);
    }
    if objective != "race" {
        let flag = if margin.is_some() { "--race-margin" } else { "--race-config" };
        return Err(format!(
            "{flag}: a racing setting, only with --objective race (the objective is `{objective}`)"
        ));
    }
    let car = glassbox::vehicle::CarParams::by_name(car).map_err(|e| format!("--car: {}", user_error(e)))?;
    let mut race = MpccSettings::for_car(&car);
    if let Some(path) = config {
        let bad = |e: &dyn std::fmt::Display| format!("--race-config {}: {e}", path.display());
        let text = std::fs::read_to_string(path).map_err(|e| bad(&e))?;
        let given: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(&e))?;
        let serde_json::Value::Object(given) = given else {
            return Err(bad(&"expected a JSON object of racing settings"));
        };
        let mut merged = serde_json::to_value(&race).expect("serialisable");
        for (k, v) in given {
            merged[k] = v;
        }
        race = serde_json::from_value(merged).map_err(|e| bad(&e))?;
    }
    if let Some(m) = margin {
        race.margin = m;
    }
    Ok(Some(race))
}
