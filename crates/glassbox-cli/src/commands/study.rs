//! `glassbox study`: Phase II in one command (docs/study.md).
//!
//! Files of a study folder:
//! * `study.json`: the configuration ([`StudySettings`]); a rerun with another configuration into
//!   the same folder is refused, naming the difference;
//! * `runs/<name>-<hash>.json`: one finished run each, written atomically (temporary file and
//!   rename), keyed by the hash of the configuration and the run; a rerun skips them, and a file
//!   that does not parse or does not match is reported by name and rerun;
//! * `table.json`, `table.md`, `report.html`: the analysis (`study report DIR` redoes it);
//!   `table.json` holds no wall-clock value, so it is the same bytes whatever `--jobs` is;
//! * `timing.json`: wall time, runs run and skipped, jobs.

use crate::args::user_error;
use crate::commands::simulate::default_library;
use crate::{write_file, CmdResult};
use glassbox::experiments::scenario::{run_times, Experiment, Scenario, ScenarioSettings};
use glassbox::experiments::study::{self, RunKey, RunRecord, StudySettings, Table, STUDY_VERSION};
use glassbox::specialist::tier::{self, Tier};
use glassbox::track::Track;
use glassbox::vehicle::CarParams;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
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
    /// Scenarios, comma separated: wet, fleet, nominal, grip.
    #[arg(long, default_value = "wet,fleet,nominal")]
    scenarios: String,
    /// Seeds of the configurations with randomness (1..=N).
    #[arg(long, default_value_t = 100)]
    seeds: u64,
    /// rti (one QP per sample; the full study in ~4 min here) or sqp (converged; with Tier 2's
    /// noisy measurements its solves take many iterations, and the study hours).
    #[arg(long, default_value = "rti")]
    solver: String,
    /// QP backend: riccati or clarabel.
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
    /// State estimator of every run: none (the paper's Tier 2: the controller sees the noisy
    /// measurement) or ekf (see `simulate --estimator`).
    #[arg(long, default_value = "none")]
    estimator: String,
    /// Jitter of the shift time, +- S seconds, per seed (off by default).
    #[arg(long, default_value_t = 0.0)]
    shift_jitter: f64,
    /// Hybrid library (tiers 1, 2 take its regimes; 3b its MLPs). Default: models/<car>/hybrid.
    #[arg(long)]
    library_hybrid: Option<PathBuf>,
    /// Adam library of tier 3a. Default: models/<car>/adam.
    #[arg(long)]
    library_adam: Option<PathBuf>,
    /// Time of the shift, s (default: one lap at v_ref).
    #[arg(long)]
    shift_at: Option<f64>,
    /// Simulated time per run, s (default: two laps at v_ref).
    #[arg(long)]
    duration: Option<f64>,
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

fn hash_file(path: &Path) -> Result<String, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(glassbox::specialist::store::fnv_hex(&bytes))
}

fn load_track(car: &CarParams, source: &str) -> Result<Track, String> {
    let t = Track::load(source).map_err(crate::args::user_error)?;
    Ok(if car.track_scale() != 1.0 { t.scaled(car.track_scale()) } else { t })
}

fn track_hash(t: &Track) -> String {
    let text: String = t.points().iter().map(|p| format!("{:.17e},{:.17e};", p[0], p[1])).collect();
    glassbox::specialist::store::fnv_hex(text.as_bytes())
}

/// The library folder of each tier.
fn libraries(car: &str, tiers: &[Tier], hybrid: Option<&Path>, adam: Option<&Path>) -> Vec<(Tier, PathBuf)> {
    tiers
        .iter()
        .map(|&t| {
            let given = if t == Tier::Adam { adam } else { hybrid };
            (t, given.map(Path::to_path_buf).unwrap_or_else(|| default_library(car, t)))
        })
        .collect()
}

/// The experiments: one per tier (its specialists), and one for the references.
struct Experiments {
    tiers: BTreeMap<Tier, Experiment>,
    reference: Experiment,
}

fn build_experiments(settings: &StudySettings, car: &CarParams) -> Result<Experiments, String> {
    let spec = study::solver_spec(settings);
    let mut tiers = BTreeMap::new();
    for (t, dir) in &settings.libraries {
        let set = tier::load_tier(car, *t, Path::new(dir)).map_err(|e| format!("tier {}: {e}", t.name()))?;
        let mut e = Experiment::new(car.clone(), Some(set), spec.clone()).map_err(user_error)?;
        e.governor =
            glassbox::adaptation::governor::GovernorSettings::of(settings.governor, e.governor.scales);
        tiers.insert(*t, e);
    }
    Ok(Experiments { tiers, reference: Experiment::new(car.clone(), None, spec).map_err(user_error)? })
}

fn run_path(dir: &Path, settings: &StudySettings, key: &RunKey) -> PathBuf {
    dir.join("runs").join(format!("{}-{}.json", key.name(), key.hash(settings)))
}

/// A stored run, if it is there and valid: `Ok(None)` missing, `Err(why)` corrupted.
fn read_run(path: &Path, settings: &StudySettings, key: &RunKey) -> Result<Option<RunRecord>, String> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e.to_string()),
    };
    let r: RunRecord = serde_json::from_str(&text).map_err(|e| format!("not a run record: {e}"))?;
    if r.version != STUDY_VERSION || r.key != *key || r.hash != key.hash(settings) {
        return Err("its key, hash or version does not match this study".into());
    }
    Ok(Some(r))
}

/// Writes or checks `study.json`.
fn settle_config(dir: &Path, settings: &StudySettings) -> CmdResult {
    let path = dir.join("study.json");
    if let Ok(text) = std::fs::read_to_string(&path) {
        let old: StudySettings = serde_json::from_str(&text)
            .map_err(|e| format!("{}: not a study configuration: {e}", path.display()))?;
        if let Some(d) = old.difference(settings) {
            return Err(format!(
                "{} holds a study of another configuration ({d}); use another --out",
                path.display()
            ));
        }
        return Ok(());
    }
    write_file(&path, &serde_json::to_string_pretty(settings).map_err(|e| e.to_string())?)
}

fn run_study(a: RunArgs) -> CmdResult {
    let start = Instant::now();
    let car = CarParams::by_name(&a.car).map_err(crate::args::user_error)?;
    let tiers = parse_list(&a.tiers, "--tiers", Tier::parse)?;
    let scenarios = parse_list(&a.scenarios, "--scenarios", Scenario::parse)?;
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs == 0 || jobs > 1024 {
        return Err(format!("--jobs {jobs} must be in 1..=1024"));
    }
    let spec = glassbox::control::factory::SolverSpec::new(&a.solver, &a.qp);
    if !matches!(a.solver.as_str(), "sqp" | "rti") {
        return Err(format!("--solver `{}` (valid: sqp, rti)", a.solver));
    }
    spec.validate().map_err(user_error)?;
    let track = load_track(&car, &a.track)?;
    let defaults = ScenarioSettings::defaults(&car, &track);
    let libs = libraries(&car.name, &tiers, a.library_hybrid.as_deref(), a.library_adam.as_deref());
    let mut library_hashes = Vec::new();
    for (t, dir) in &libs {
        library_hashes.push((
            *t,
            hash_file(&dir.join("library.json")).map_err(|e| format!("tier {} library: {e}", t.name()))?,
        ));
    }
    let settings = StudySettings {
        version: STUDY_VERSION,
        car: car.name.clone(),
        track: a.track.clone(),
        track_hash: track_hash(&track),
        tiers,
        scenarios,
        seeds: a.seeds,
        solver: a.solver.clone(),
        qp: a.qp.clone(),
        measurement_noise: a.measurement_noise,
        governor: glassbox::adaptation::governor::GovernorKind::parse(&a.governor)
            .map_err(|e| format!("--governor: {}", user_error(e)))?,
        shift_jitter: a.shift_jitter,
        libraries: libs.iter().map(|(t, d)| (*t, d.display().to_string())).collect(),
        library_hashes,
        v_ref: defaults.v_ref,
        shift_at: run_times(&track, defaults.v_ref, defaults.settle_s, a.shift_at, a.duration).0,
        duration: run_times(&track, defaults.v_ref, defaults.settle_s, a.shift_at, a.duration).1,
        estimator: a.estimator.clone(),
    };
    settings.validate().map_err(user_error)?;
    // the scenario settings' own checks (duration, shift inside the run)
    let mut probe = defaults.clone();
    probe.shift_at = settings.shift_at;
    probe.duration = settings.duration;
    probe.validate().map_err(user_error)?;
    crate::commands::simulate::check_out(&a.out)?;
    std::fs::create_dir_all(a.out.join("runs")).map_err(|e| format!("{}: {e}", a.out.display()))?;
    settle_config(&a.out, &settings)?;
    let experiments = build_experiments(&settings, &car)?;
    // what is left to run
    let plan = settings.plan();
    let mine: Vec<(usize, RunKey)> =
        plan.iter().copied().enumerate().filter(|(i, _)| shard.is_none_or(|(k, n)| i % n == k - 1)).collect();
    let mut todo = Vec::new();
    for (i, key) in &mine {
        let path = run_path(&a.out, &settings, key);
        match read_run(&path, &settings, key) {
            Ok(Some(_)) => {}
            Ok(None) => todo.push((*i, *key)),
            Err(why) => {
                eprintln!("note: {} is corrupted ({why}): running it again", path.display());
                todo.push((*i, *key));
            }
        }
    }
    let skipped = mine.len() - todo.len();
    eprintln!(
        "study: {} runs in the plan{}, {} to run, {skipped} already done, {jobs} jobs -> {}",
        plan.len(),
        shard.map_or(String::new(), |(k, n)| format!(" ({} in shard {k}/{n})", mine.len())),
        todo.len(),
        a.out.display()
    );
    let bar = crate::progress::Bar::new("study", todo.len());
    let next = AtomicUsize::new(0);
    let errors: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let first_seed = 1;
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(todo.len().max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some((_, key)) = todo.get(i) else { break };
                let experiment = match key.tier {
                    Some(t) => &experiments.tiers[&t],
                    None => &experiments.reference,
                };
                let result = study::execute(&settings, experiment, &track, key, key.seed == first_seed)
                    .map_err(|e| format!("{}: {}", key.name(), user_error(e)))
                    .and_then(|r| {
                        let text = serde_json::to_string(&r).map_err(|e| e.to_string())?;
                        write_file(&run_path(&a.out, &settings, key), &text)
                    });
                if let Err(e) = result {
                    errors.lock().expect("no panics while holding it").push(e);
                }
                bar.inc();
            });
        }
    });
    bar.finish();
    let errors = errors.into_inner().expect("threads joined");
    if !errors.is_empty() {
        return Err(format!("{} runs failed; first: {}", errors.len(), errors[0]));
    }
    let wall_s = start.elapsed().as_secs_f64();
    let timing = serde_json::json!({ "wall_s": wall_s, "runs_run": todo.len(), "runs_skipped": skipped, "jobs": jobs, "shard": a.shard });
    write_file(
        &a.out.join("timing.json"),
        &serde_json::to_string_pretty(&timing).map_err(|e| e.to_string())?,
    )?;
    eprintln!("study: {} runs in {wall_s:.1} s", todo.len());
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
    let path = dir.join("study.json");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| format!("{}: {e} (not a study folder?)", path.display()))?;
    let settings: StudySettings = serde_json::from_str(&text)
        .map_err(|e| format!("{}: not a study configuration: {e}", path.display()))?;
    let mut records = Vec::new();
    for key in settings.plan() {
        let p = run_path(dir, &settings, &key);
        match read_run(&p, &settings, &key) {
            Ok(Some(r)) => records.push(r),
            Ok(None) => {}
            Err(why) => return Err(format!("{}: {why}; rerun the study to redo it", p.display())),
        }
    }
    let table = study::analyse(&settings, &records).map_err(user_error)?;
    write_file(&dir.join("table.json"), &serde_json::to_string_pretty(&table).map_err(|e| e.to_string())?)?;
    write_file(&dir.join("table.md"), &markdown(&table))?;
    let car = CarParams::by_name(&settings.car).map_err(crate::args::user_error)?;
    let track = load_track(&car, &settings.track).ok();
    write_file(
        &dir.join("report.html"),
        &crate::render::report::study_html(&table, &records, track.as_ref()),
    )?;
    Ok(table)
}

fn print_table_summary(t: &Table, dir: &Path) {
    for r in t.rows.iter().filter(|r| r.metric == "position") {
        println!(
            "{:>7} tier {:>2}: post-shift position RMSE frozen {:.4} m, adaptive {:.4} m, mitigation {:+.1} %{}",
            r.scenario.name(),
            r.tier.name(),
            r.post_frozen.mean,
            r.post_adaptive.mean,
            r.mitigation_pct,
            r.p_value.map_or(String::new(), |p| format!(", p = {p:.2e}"))
        );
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
    let mut settings: Option<(PathBuf, StudySettings)> = None;
    for d in shards {
        let p = d.join("study.json");
        let text =
            std::fs::read_to_string(&p).map_err(|e| format!("{}: {e} (not a study folder?)", p.display()))?;
        let s: StudySettings = serde_json::from_str(&text)
            .map_err(|e| format!("{}: not a study configuration: {e}", p.display()))?;
        if let Some((first, s0)) = &settings {
            if let Some(diff) = s0.difference(&s) {
                return Err(format!(
                    "{} and {} are studies of different configurations ({diff}); refusing to merge",
                    first.display(),
                    d.display()
                ));
            }
        } else {
            settings = Some((d.clone(), s));
        }
    }
    let (_, settings) = settings.ok_or("no shards given")?;
    std::fs::create_dir_all(out.join("runs")).map_err(|e| format!("{}: {e}", out.display()))?;
    settle_config(out, &settings)?;
    let mut copied = 0;
    for key in settings.plan() {
        let dst = run_path(out, &settings, &key);
        for d in shards {
            let src = run_path(d, &settings, &key);
            match read_run(&src, &settings, &key) {
                Ok(Some(r)) => {
                    write_file(&dst, &serde_json::to_string(&r).map_err(|e| e.to_string())?)?;
                    copied += 1;
                    break;
                }
                Ok(None) => {}
                Err(why) => return Err(format!("{}: {why}; rerun that shard", src.display())),
            }
        }
    }
    eprintln!("merged {copied} runs of {} shards into {}", shards.len(), out.display());
    let table = report(out)?;
    print_table_summary(&table, out);
    Ok(())
}
