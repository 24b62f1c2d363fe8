//! `glassbox study`: Phase II in one command (docs/study.md). The folder, its resumable runs and
//! the table are the library's ([`glassbox::experiments::study_folder`]); this module adds the
//! flags, the progress bar, `table.md` and `report.html`.

use crate::args::user_error;
use crate::{write_file, CmdResult};
use glassbox::experiments::scenario::Scenario;
use glassbox::experiments::study::{RunRecord, Table};
use glassbox::experiments::study_folder::{load_track, StudyFolder, StudySpec};
use glassbox::specialist::tier::Tier;
use glassbox::vehicle::CarParams;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    command: Option<Sub>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(clap::Subcommand)]
enum Sub {
    /// Redo the analysis of a study folder (table.json, table.md, report.html).
    Report {
        /// The study folder.
        dir: PathBuf,
    },
    /// Combine the run files of shards (same configuration) into one folder and report.
    Merge {
        /// The merged study folder.
        #[arg(long)]
        out: PathBuf,
        /// The shards' folders.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// orca or f1tenth.
    #[arg(long, default_value = "orca")]
    car: String,
    /// `builtin`, or a track folder or file (e.g. data/ethz).
    #[arg(long, default_value = "builtin")]
    track: String,
    /// Tiers, comma separated: 1, 2, 3a, 3b.
    #[arg(long, default_value = "1,2,3a,3b")]
    tiers: String,
    /// Scenarios, comma separated: wet, fleet, nominal, grip, or conditions as `simulate
    /// --scenario` takes them; separate by `;` when a condition has commas of its own
    /// (`wet;mu=0.35,mass=1.3`).
    #[arg(long, default_value = "wet,fleet,nominal")]
    scenarios: String,
    /// Seeds of the configurations with randomness (1..=N).
    #[arg(long, default_value_t = 100)]
    seeds: u64,
    /// rti (one QP per sample; the full study in ~4 min here) or sqp (converged; with Tier 2's
    /// noisy measurements its solves take many iterations, and the study hours).
    #[arg(long, default_value = "rti")]
    solver: String,
    /// QP backend: riccati, condensed, active-set or clarabel.
    #[arg(long, default_value = "riccati")]
    qp: String,
    /// Parallel runs (default: the cores). Results do not depend on it.
    #[arg(long)]
    jobs: Option<usize>,
    /// Run only the deterministic slice I of N (1-based), e.g. 3/8, for an array job.
    #[arg(long)]
    shard: Option<String>,
    /// Measurement noise on every tier (standard deviation in each state's units; off by default).
    #[arg(long)]
    measurement_noise: Option<f64>,
    /// The Governor: consistent (default) or paper (the paper's, for the fidelity comparison).
    #[arg(long, default_value = "consistent")]
    governor: String,
    /// State estimator of every run: auto (the default: joint for the noisy tiers with the
    /// consistent Governor, none otherwise and for the paper's Governor), none (the paper's Tier
    /// 2: the controller sees the noisy measurement), ekf or joint (see `simulate --estimator`).
    #[arg(long, default_value = "auto")]
    estimator: String,
    /// The tracking controllers' speed: fixed (the default: the paper's protocol, the tables of
    /// docs/study.md), grip (v_ref as a ceiling under the speed the grip each controller believes
    /// can carry) or auto (grip with the consistent Governor); see `simulate --speed`.
    #[arg(long, default_value = "fixed")]
    speed: String,
    /// Jitter of the shift time, +- S seconds, per seed (off by default).
    #[arg(long, default_value_t = 0.0)]
    shift_jitter: f64,
    /// Hybrid library (tiers 1, 2 take its regimes; 3b its MLPs). Default: models/<car>/hybrid
    /// (hybrid-race with `--objective race`, where shipped).
    #[arg(long)]
    library_hybrid: Option<PathBuf>,
    /// Adam library of tier 3a. Default: models/<car>/adam (adam-race with `--objective race`,
    /// where shipped).
    #[arg(long)]
    library_adam: Option<PathBuf>,
    /// Time of the shift, s (default: one lap at v_ref).
    #[arg(long)]
    shift_at: Option<f64>,
    /// Simulated time per run, s (default: two laps at v_ref).
    #[arg(long)]
    duration: Option<f64>,
    /// What the controllers optimise: track (the centre line at v_ref, the paper's protocol) or
    /// race (progress within the track and tyre limits at 40 stages, the shift after the first
    /// lap; the table adds lap times and limits).
    #[arg(long, default_value = "track")]
    objective: String,
    /// Racing: distance kept from each border, m (default 0.05, scaled with the track: 0.215 for
    /// f1tenth); the oracle keeps shift_margin less (0.01, 0.043), as for `simulate`.
    #[arg(long)]
    race_margin: Option<f64>,
    /// Racing: the MPCC's settings as JSON (any of its fields, as for `simulate`; the rest the
    /// car's defaults).
    #[arg(long)]
    race_config: Option<PathBuf>,
    /// Explicit-Euler steps per stage of every run's NMPC (default 1, the paper's), as for
    /// `simulate`.
    #[arg(long)]
    substeps: Option<usize>,
    /// The study folder.
    #[arg(long, default_value = "out/study")]
    out: PathBuf,
}

pub fn run(a: Args) -> CmdResult {
    match a.command {
        Some(Sub::Report { dir }) => report(&dir).map(|t| print_table_summary(&t, &dir)),
        Some(Sub::Merge { out, shards }) => merge(&out, &shards),
        None => run_study(a.run),
    }
}

/// The study's scenarios: a comma list, or a `;` list when a condition has commas of its own.
fn parse_scenarios(text: &str) -> Result<Vec<Scenario>, String> {
    if !text.contains(';') {
        return parse_list(text, "--scenarios", Scenario::parse);
    }
    let mut out: Vec<Scenario> = Vec::new();
    for (i, entry) in text.split(';').enumerate() {
        let entry = entry.trim();
        if entry.is_empty() {
            return Err(format!("--scenarios `{text}`: entry {} is empty", i + 1));
        }
        let sc = Scenario::parse(entry).map_err(|e| format!("--scenarios: {}", user_error(e)))?;
        if out.contains(&sc) {
            return Err(format!("--scenarios `{text}`: `{entry}` is given twice"));
        }
        out.push(sc);
    }
    Ok(out)
}

fn parse_list<T: PartialEq>(
    text: &str,
    what: &str,
    parse: impl Fn(&str) -> Result<T, glassbox::Error>,
) -> Result<Vec<T>, String> {
    crate::args::parse_list(text, what, |s| parse(s).map_err(user_error))
}

/// `I/N` with `1 <= I <= N`.
fn parse_shard(text: &str) -> Result<(usize, usize), String> {
    let bad = || format!("--shard `{text}` must be I/N with 1 <= I <= N (e.g. 3/8)");
    let (i, n) = text.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
    if n == 0 || i == 0 || i > n || n > 1_000_000 {
        return Err(bad());
    }
    Ok((i, n))
}

fn run_study(a: RunArgs) -> CmdResult {
    let start = Instant::now();
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs == 0 || jobs > 1024 {
        return Err(format!("--jobs {jobs} must be in 1..=1024"));
    }
    if !matches!(a.solver.as_str(), "sqp" | "rti") {
        return Err(format!("--solver `{}` (valid: sqp, rti)", a.solver));
    }
    if a.objective == "race" && a.shift_at.is_some() {
        return Err("--shift-at: a racer's shift comes when it completes its first lap; leave it out".into());
    }
    if a.objective == "race" && a.solver != "rti" {
        return Err(format!(
            "--solver `{}`: the racing study runs rti (the solver its results are measured with, docs/racing.md)",
            a.solver
        ));
    }
    let spec = StudySpec {
        car: a.car.clone(),
        track: a.track.clone(),
        tiers: parse_list(&a.tiers, "--tiers", Tier::parse)?,
        scenarios: parse_scenarios(&a.scenarios)?,
        seeds: a.seeds,
        solver: glassbox::control::factory::SolverKind::parse(&a.solver)
            .map_err(|e| format!("--solver: {}", user_error(e)))?,
        qp: glassbox::control::factory::QpKind::parse(&a.qp)
            .map_err(|e| format!("--qp: {}", user_error(e)))?,
        measurement_noise: a.measurement_noise,
        governor: glassbox::adaptation::governor::GovernorKind::parse(&a.governor)
            .map_err(|e| format!("--governor: {}", user_error(e)))?,
        estimator: glassbox::driver::EstimatorChoice::parse(&a.estimator)
            .map_err(|e| format!("--estimator: {}", user_error(e)))?,
        speed: glassbox::driver::SpeedChoice::parse(&a.speed)
            .map_err(|e| format!("--speed: {}", user_error(e)))?,
        shift_jitter: a.shift_jitter,
        library_hybrid: a.library_hybrid.clone(),
        library_adam: a.library_adam.clone(),
        shift_at: a.shift_at,
        duration: a.duration,
        objective: glassbox::control::mpcc::Objective::parse(&a.objective)
            .map_err(|e| format!("--objective: {}", user_error(e)))?,
        race: crate::commands::simulate::race_settings(
            &a.car,
            &a.objective,
            a.race_config.as_deref(),
            a.race_margin,
        )?,
        substeps: a.substeps,
    };
    let (settings, _) = spec.settings().map_err(user_error)?;
    crate::commands::simulate::check_out(&a.out)?;
    let folder = StudyFolder::create(&a.out, &settings).map_err(user_error)?;
    let pending = folder.pending(shard).map_err(user_error)?;
    for (path, why) in &pending.corrupted {
        eprintln!("note: {} is corrupted ({why}): running it again", path.display());
    }
    eprintln!(
        "study: {} runs in the plan{}, {} to run, {} already done, {jobs} jobs -> {}",
        pending.planned,
        shard.map_or(String::new(), |(k, n)| format!(" ({} in shard {k}/{n})", pending.mine)),
        pending.todo.len(),
        pending.skipped(),
        a.out.display()
    );
    let bar = crate::progress::Bar::new("study", pending.todo.len());
    let result = folder.run(&pending.todo, jobs, |_| bar.inc());
    bar.finish();
    let ran = result.map_err(user_error)?;
    let wall_s = start.elapsed().as_secs_f64();
    folder.write_timing(wall_s, &pending, jobs, a.shard.as_deref()).map_err(user_error)?;
    let others = pending.todo.len() - ran;
    eprintln!(
        "study: {ran} runs in {wall_s:.1} s{}",
        if others > 0 { format!(" ({others} run by another process on this folder)") } else { String::new() }
    );
    if shard.is_some() {
        eprintln!("shard done; combine the shards with `glassbox study merge --out DIR SHARD...`");
        return Ok(());
    }
    let table = report(&a.out)?;
    print_table_summary(&table, &a.out);
    Ok(())
}

/// Reads every run of the study in `dir`, analyses, and writes table.json, table.md and
/// report.html.
fn report(dir: &Path) -> Result<Table, String> {
    let folder = StudyFolder::open(dir).map_err(|e| format!("{} (not a study folder?)", user_error(e)))?;
    let (table, records) = folder.analyse().map_err(user_error)?;
    write_report(dir, folder.settings(), &table, &records)?;
    Ok(table)
}

/// `table.md` and `report.html` of an analysed study.
fn write_report(
    dir: &Path,
    settings: &glassbox::experiments::study::StudySettings,
    table: &Table,
    records: &[RunRecord],
) -> CmdResult {
    write_file(&dir.join("table.md"), &markdown(table))?;
    let track = CarParams::by_name(&settings.car).ok().and_then(|car| load_track(&car, &settings.track).ok());
    write_file(&dir.join("report.html"), &crate::render::report::study_html(table, records, track.as_ref()))
}

fn print_table_summary(t: &Table, dir: &Path) {
    let mut empty = 0;
    for r in t.rows.iter().filter(|r| r.metric == "position") {
        let (b, a, m) = (r.post_frozen.mean, r.post_adaptive.mean, r.mitigation_pct);
        if !(b.is_finite() && a.is_finite() && m.is_finite()) {
            empty += 1;
            println!(
                "{:>7} tier {:>2}: no post-shift samples (the shift never came: a race with no lap completed?)",
                r.scenario.name(),
                r.tier.name()
            );
            continue;
        }
        println!(
            "{:>7} tier {:>2}: post-shift position RMSE frozen {b:.4} m, adaptive {a:.4} m, mitigation {m:+.1} % (standardised to the Tier 1 pre-shift RMSE, table.md){}",
            r.scenario.name(),
            r.tier.name(),
            r.p_value.map_or(String::new(), |p| format!(", p = {p:.2e}"))
        );
    }
    if empty > 0 {
        let rows = if empty == 1 { "1 row has".to_string() } else { format!("{empty} rows have") };
        eprintln!("warning: {rows} no post-shift samples: a longer --duration gives the shift room");
    }
    if !t.race.is_empty() {
        print!("{}", crate::render::table::race_table(t).markdown());
    }
    println!("wrote {}/{{table.json,table.md,report.html}}", dir.display());
}

/// The paper's bottom table: per scenario and tier, Post B / Post A / Mitigation for vx, vy and
/// position, the no-shift figures in parentheses.
pub fn markdown(t: &Table) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let st = &t.settings;
    let _ = writeln!(s, "# Phase II: closed-loop plasticity ({}, {}, {} runs)\n", st.car, st.track, t.runs);
    let _ = writeln!(
        s,
        "RMSE after the shift; B = frozen (baseline), A = adaptive; (no shift) from the nominal scenario; 95% bootstrap CI in brackets where seeds vary; mitigation standardised to the Tier 1 pre-shift value. Solver {}, Governor {}, v_ref {} m/s, shift at {} s of {} s.\n",
        st.solver, st.governor.name(), st.v_ref, st.shift_at, st.duration
    );
    s.push_str(&crate::render::table::study_table(t).markdown());
    let _ = writeln!(s, "\nReferences (post-shift RMSE vx, vy, position; off-track steps):\n");
    for r in &t.references {
        let _ = writeln!(
            s,
            "* {} {}: {:.4}, {:.4}, {:.4}; {}",
            r.scenario.name(),
            r.controller.name(),
            r.post[0],
            r.post[1],
            r.post[2],
            r.off_track_steps
        );
    }
    if !t.race.is_empty() {
        let _ = writeln!(
            s,
            "\nRacing (objective race; the RMSEs above measure distance from the centre line, which a racer leaves on purpose): mean lap times before and after the shift (the first lap from the standing start at v_ref), off-track steps, deepest excursion beyond the half-width, share of solves whose plan used a slack.\n"
        );
        s.push_str(&crate::render::table::race_table(t).markdown());
    }
    if !t.incidents.is_empty() {
        let _ = writeln!(s, "\nRuns that left the track or diverged:\n");
        for i in &t.incidents {
            let _ = writeln!(s, "* {i}");
        }
    }
    s
}

/// `study merge`: the shards' run files into `out`, after checking their configurations agree.
fn merge(out: &Path, shards: &[PathBuf]) -> CmdResult {
    let mut first: Option<StudyFolder> = None;
    let mut folders = Vec::new();
    for d in shards {
        let f = StudyFolder::open(d).map_err(|e| format!("{} (not a study folder?)", user_error(e)))?;
        if let Some(f0) = &first {
            if let Some(diff) = f0.settings().difference(f.settings()) {
                return Err(format!(
                    "{} and {} are studies of different configurations ({diff}); refusing to merge",
                    f0.dir().display(),
                    d.display()
                ));
            }
        } else {
            first = Some(f.clone());
        }
        folders.push(f);
    }
    let settings = first.ok_or("no shards given")?.settings().clone();
    let merged = StudyFolder::create(out, &settings).map_err(user_error)?;
    let mut copied = 0;
    for key in settings.plan() {
        for f in &folders {
            match f.read_run(&key) {
                Ok(Some(r)) => {
                    merged.write_run(&r).map_err(user_error)?;
                    copied += 1;
                    break;
                }
                Ok(None) => {}
                Err(why) => return Err(format!("{}: {why}; rerun that shard", f.run_path(&key).display())),
            }
        }
    }
    eprintln!("merged {copied} runs of {} shards into {}", shards.len(), out.display());
    let table = report(out)?;
    print_table_summary(&table, out);
    Ok(())
}
