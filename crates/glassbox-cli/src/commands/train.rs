//! `glassbox train` (one specialist), `glassbox library build` (select and train a library,
//! resumable) and `glassbox library info`.

use crate::progress::Bar;
use crate::{print_json, CmdResult};
use glassbox::specialist::store::{self, LibraryEntry, LibraryManifest, Manifest};
use glassbox::specialist::Mlp;
use glassbox::training::data::{self, DataSettings, OperatingBox};
use glassbox::training::selection;
use glassbox::training::train::{self, Progress, Protocol, TrainSettings};
use glassbox::vehicle::{CarParams, Regime};
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct TrainArgs {
    /// orca or f1tenth.
    #[arg(long, default_value = "orca")]
    pub car: String,
    /// e.g. `mu=0.5,mass=1.2,drag=1.4` (missing fields nominal).
    #[arg(long, default_value = "")]
    pub regime: String,
    /// adam or hybrid (Adam, then L-BFGS).
    #[arg(long, default_value = "hybrid")]
    pub protocol: String,
    /// Output folder (manifest.json and weights.safetensors).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Small data and network: seconds (for tests).
    #[arg(long)]
    pub quick: bool,
    #[command(flatten)]
    pub data: DataArgs,
    #[command(flatten)]
    pub training: TrainingArgs,
    /// Start from this specialist's weights (an Adam-only training of the same regime and
    /// settings) and skip the Adam phase.
    #[arg(long)]
    pub from: Option<PathBuf>,
    /// Write the training curve as CSV (`phase,step,loss,seconds`).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Print the training report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Overrides of the network and of the Adam and L-BFGS phases (`glassbox train` and `glassbox
/// library build`).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct TrainingArgs {
    /// Hidden layer widths, e.g. `96,96,96` (default: the paper's 64,64,64; `--quick`: smaller).
    /// Recorded in the manifests; a wider network is more accurate on a wider box and costs the
    /// ensemble's evaluation time in proportion to its weights.
    #[arg(long)]
    pub hidden: Option<String>,
    /// Override the Adam epoch limit (300, the paper's).
    #[arg(long)]
    pub max_epochs: Option<usize>,
    /// Override the L-BFGS iteration limit.
    #[arg(long)]
    pub lbfgs_iterations: Option<usize>,
    /// Override the L-BFGS memory (curvature pairs).
    #[arg(long)]
    pub lbfgs_memory: Option<usize>,
    /// L-BFGS over all layers jointly (the paper's protocol) instead of over the hidden layers
    /// with the output layer solved exactly (variable projection, the default).
    #[arg(long)]
    pub lbfgs_joint: bool,
    /// L-BFGS early stopping: iterations without a better validation loss (0: run them all and
    /// keep the last weights).
    #[arg(long)]
    pub lbfgs_patience: Option<usize>,
    /// Ridge of the projected output layer (relative to its Gram matrix's mean diagonal).
    #[arg(long)]
    pub lbfgs_ridge: Option<f64>,
    /// Adam's learning-rate drops: at a validation plateau (the patience) divide the rate by 10
    /// and go on from the best weights, up to N times (default 0, the paper's: stop there).
    #[arg(long)]
    pub lr_drops: Option<usize>,
}

/// Data overrides shared by `train` and `library build`.
#[derive(clap::Args, Debug, Default)]
pub struct DataArgs {
    /// Keep chirp trajectories while they stay inside the operating box widened by this fraction
    /// of each range (default 0.5 on the tracking box, 0 on the racing box; 0: inside the box).
    /// The racing box's lower speed, 0.15 m/s, widened by half its range reaches a standing car,
    /// where the slip angles are singular: with 0.5 its libraries fit up to 11x worse
    /// (docs/racing.md).
    #[arg(long)]
    pub chirp_margin: Option<f64>,
    /// The operating box the data cover: tracking (the default: vx 0.5-2.2 m/s, |vy| <= 0.4 m/s,
    /// scaled with the car's track) or racing (vx 0.15-3.8 m/s, |vy| <= 0.9 m/s; docs/racing.md).
    /// Recorded in the manifests (a tracking box is recorded as absent, as before).
    #[arg(long)]
    pub operating_box: Option<String>,
}

impl DataArgs {
    fn apply(&self, ds: &mut DataSettings, car: &CarParams) -> Result<(), String> {
        if let Some(name) = &self.operating_box {
            let bx = OperatingBox::by_name(name, car).map_err(|e| format!("--operating-box: {e}"))?;
            ds.set_operating_box(bx, car);
        }
        // a box other than the tracking one (the racing box) keeps its chirps inside it
        let own = if ds.operating_box.is_some() { 0.0 } else { ds.chirp_margin };
        ds.chirp_margin = self.chirp_margin.unwrap_or(own);
        ds.validate().map_err(crate::args::user_error)
    }
}

impl TrainingArgs {
    fn apply(&self, ts: &mut TrainSettings) -> Result<(), String> {
        if let Some(text) = &self.hidden {
            ts.hidden = text
                .split(',')
                .map(|w| {
                    w.trim().parse::<usize>().map_err(|_| {
                        format!("--hidden `{text}`: `{}` is not a layer width (e.g. 64,64,64)", w.trim())
                    })
                })
                .collect::<Result<_, _>>()?;
        }
        ts.lbfgs_iterations = self.lbfgs_iterations.unwrap_or(ts.lbfgs_iterations);
        ts.lbfgs_memory = self.lbfgs_memory.unwrap_or(ts.lbfgs_memory);
        ts.lbfgs_projection &= !self.lbfgs_joint;
        match self.lbfgs_patience {
            Some(0) => ts.lbfgs_patience = None,
            Some(p) => ts.lbfgs_patience = Some(p),
            None => {}
        }
        ts.lbfgs_ridge = self.lbfgs_ridge.unwrap_or(ts.lbfgs_ridge);
        ts.lr_drops = self.lr_drops.unwrap_or(ts.lr_drops);
        ts.max_epochs = self.max_epochs.unwrap_or(ts.max_epochs);
        Ok(())
    }
}

fn protocol(name: &str) -> Result<Protocol, String> {
    match name {
        "adam" => Ok(Protocol::Adam),
        "hybrid" => Ok(Protocol::Hybrid),
        other => Err(format!("--protocol `{other}` (valid: adam, hybrid)")),
    }
}

fn settings(protocol: Protocol, quick: bool, seed: u64) -> (DataSettings, TrainSettings) {
    let (d, t) = if quick {
        (DataSettings::quick(), TrainSettings::quick())
    } else {
        (DataSettings::default(), TrainSettings::default())
    };
    (DataSettings { seed, ..d }, TrainSettings { protocol, seed, ..t })
}

/// The training report of a specialist the trainer made.
fn trained_report(m: &Manifest) -> Result<&glassbox::specialist::provenance::TrainReport, String> {
    m.report
        .as_ref()
        .ok_or_else(|| format!("specialist of regime {:?}: its manifest has no training report", m.regime))
}

/// The error for a specialist brought from elsewhere where a training record is needed.
fn no_record(dir: &Path, k: usize, m: &Manifest) -> String {
    if let Some(d) = &m.drive {
        return format!(
            "{}: specialist {k} was learned from the drive {} (its record is in the manifest's `drive`); redo it with `glassbox library extend --from {}`",
            dir.display(),
            d.from,
            d.from
        );
    }
    format!(
        "{}: specialist {k} came from {} and has no training record (data and training settings) to redo",
        dir.display(),
        m.source.as_deref().unwrap_or("elsewhere")
    )
}

/// Whether the specialist of `m` was trained on the data of this car, regime and data settings.
fn same_data(m: &Manifest, car: &CarParams, regime: &Regime, ds: &DataSettings) -> bool {
    m.car == car.name && m.regime == *regime && m.data.as_ref() == Some(ds)
}

/// Generates the data of `regime`, trains, and saves into `dir`.
fn train_one(
    car: &CarParams,
    regime: &Regime,
    (ds, ts): (&DataSettings, &TrainSettings),
    dir: &Path,
    label: &str,
    command: &str,
    (log, start): (Option<&Path>, Option<&Path>),
) -> Result<(Manifest, Mlp), String> {
    let warm = match start {
        Some(dir) => {
            let (m, mlp) = store::load(dir).map_err(crate::args::user_error)?;
            let same = same_data(&m, car, regime, ds)
                && m.training.as_ref().is_some_and(|t| t.protocol == Protocol::Adam && t.same_adam_phase(ts));
            let report = m.report.clone().filter(|_| same);
            let Some(report) = report else {
                return Err(format!(
                    "{}: not an Adam-only training of this car, regime, data and settings; it cannot \
                     start this one",
                    dir.display()
                ));
            };
            Some((mlp, report))
        }
        None => None,
    };
    let bx = ds.operating_box(car);
    let split = data::generate(car, regime, &bx, ds).map_err(crate::args::user_error)?;
    // (a warm start skips the Adam phase: the bar counts only L-BFGS then)
    let adam_steps = if warm.is_some() { 0 } else { ts.max_epochs };
    let bar =
        Bar::new(label, adam_steps + if ts.protocol == Protocol::Hybrid { ts.lbfgs_iterations } else { 0 });
    let start = std::time::Instant::now();
    // the curve is written as it goes, so a long run can be watched
    let mut curve = match log {
        Some(path) => {
            let mut f = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
            writeln!(f, "phase,step,loss,seconds").map_err(|e| format!("{}: {e}", path.display()))?;
            Some(f)
        }
        None => None,
    };
    let mut log_line = |line: String| {
        if let Some(f) = curve.as_mut() {
            // a full disk mid-run loses only the curve, never the model
            let _ = writeln!(f, "{line}");
        }
    };
    let warm = warm.as_ref().map(|(m, r)| (m, r));
    let (mlp, report) = train::train_from(&split.train, &split.validation, ts, warm, |p| {
        let t = start.elapsed().as_secs_f64();
        match p {
            Progress::Adam { epoch, val_loss, .. } => {
                log_line(format!("adam_val,{epoch},{val_loss:e},{t:.3}"));
                bar.set_with(epoch, &format!("adam {epoch} val {val_loss:.2e}"))
            }
            Progress::Lbfgs { iteration, loss, val_loss, .. } => {
                log_line(format!("lbfgs_train,{iteration},{loss:e},{t:.3}"));
                log_line(format!("lbfgs_val,{iteration},{val_loss:e},{t:.3}"));
                bar.set_with(
                    adam_steps + iteration,
                    &format!("l-bfgs {iteration} loss {loss:.2e} val {val_loss:.2e}"),
                )
            }
        }
    })
    .map_err(crate::args::user_error)?;
    bar.finish();
    let mut manifest = Manifest {
        format: store::MANIFEST_FORMAT.into(),
        version: store::MANIFEST_VERSION,
        car: car.name.clone(),
        regime: *regime,
        architecture: mlp.sizes(),
        input_normalization: mlp.input.clone(),
        output_normalization: mlp.output.clone(),
        data: Some(ds.clone()),
        training: Some(ts.clone()),
        report: Some(report),
        activations: Vec::new(),
        source: None,
        drive: None,
        weights: "weights.safetensors".into(),
        weights_hash: String::new(),
        command: command.into(),
    };
    store::save(dir, &mlp, &mut manifest).map_err(crate::args::user_error)?;
    Ok((manifest, mlp))
}

fn command_line() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!("glassbox {}", args.join(" "))
}

pub fn run_train(a: TrainArgs) -> CmdResult {
    let car = CarParams::by_name(&a.car).map_err(crate::args::user_error)?;
    let regime = Regime::parse(&a.regime).map_err(|e| format!("--regime: {e}"))?;
    let (mut ds, mut ts) = settings(protocol(&a.protocol)?, a.quick, a.seed);
    a.data.apply(&mut ds, &car)?;
    a.training.apply(&mut ts)?;
    ts.validate().map_err(crate::args::user_error)?;
    let (m, _) = train_one(
        &car,
        &regime,
        (&ds, &ts),
        &a.out,
        "training",
        &command_line(),
        (a.log.as_deref(), a.from.as_deref()),
    )?;
    let report = trained_report(&m)?;
    if a.json {
        print_json(report)
    } else {
        println!(
            "validation RMSE {:.3e} (normalised), {:?} (physical) -> {}",
            report.val_rmse_normalized,
            report.val_rmse_physical,
            a.out.display()
        );
        Ok(())
    }
}

/// Selects the library's regimes and trains every specialist not yet trained with the same
/// settings (so an interrupted build resumes where it stopped), `jobs` of them at a time.
///
/// Each specialist's training is single-threaded and depends only on its own regime, data and
/// seed, so the weights are the same bits for any `jobs`; `library.json` is rewritten after every
/// specialist with those finished so far, in the library's order (a partial library is readable).
pub fn run_build(
    car: &str,
    protocol_name: &str,
    out: &Path,
    (quick, seed, size, jobs): (bool, u64, usize, usize),
    from_library: Option<&Path>,
    (data, training): (&DataArgs, &TrainingArgs),
) -> CmdResult {
    let car = CarParams::by_name(car).map_err(crate::args::user_error)?;
    let protocol = protocol(protocol_name)?;
    if from_library.is_some() && protocol != Protocol::Hybrid {
        return Err("--from-library: only a hybrid library starts from an adam library".into());
    }
    if jobs == 0 {
        return Err("--jobs 0: at least one specialist must train at a time".into());
    }
    let candidates = selection::candidate_grid().len();
    if !(2..=candidates).contains(&size) {
        return Err(format!(
            "--size {size} must be in 2..={candidates}: a blend needs two specialists, and the candidate grid has {candidates} regimes"
        ));
    }
    if let Some(from) = from_library {
        // every specialist of this library starts from the one of the same index there: check
        // before the first training, not after it
        let path = from.join("library.json");
        let text =
            std::fs::read_to_string(&path).map_err(|e| format!("--from-library {}: {e}", path.display()))?;
        let lib: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("--from-library {}: {e}", path.display()))?;
        let have = lib["specialists"].as_array().map_or(0, Vec::len);
        if have < size {
            return Err(format!(
                "--from-library {}: {have} specialists, this library needs {size} (--size)",
                from.display()
            ));
        }
    }
    let (mut ds, mut ts) = settings(protocol, quick, seed);
    data.apply(&mut ds, &car)?;
    training.apply(&mut ts)?;
    ts.validate().map_err(crate::args::user_error)?;
    // the regimes are selected on the tracking box whatever box the data cover, so that a racing
    // library holds the same regimes as the tracking one (the scenarios' among them)
    let bx = OperatingBox::for_car(&car);
    let probe = selection::probe_states(&bx, 2000, seed);
    let scales = selection::output_scales(&car, &probe);
    let sel = selection::select(&car, &selection::candidate_grid(), &probe, &scales, size);
    let command = command_line();
    let started = std::time::Instant::now();
    let name = |i: usize| format!("specialist_{i}");
    let mut done: Vec<Option<Manifest>> = sel
        .regimes
        .iter()
        .enumerate()
        .map(|(i, regime)| {
            store::load(&out.join(name(i))).ok().map(|(m, _)| m).filter(|m| {
                same_data(m, &car, regime, &ds) && m.training.as_ref().is_some_and(|t| t.same_training(&ts))
            })
        })
        .collect();
    for (i, m) in done.iter().enumerate() {
        if m.is_some() {
            crate::progress::message(&format!("{}: already trained ({:?}), kept", name(i), sel.regimes[i]));
        }
    }
    let todo: Vec<usize> = (0..done.len()).filter(|&i| done[i].is_none()).collect();
    let write_library = |done: &[Option<Manifest>]| -> CmdResult {
        let mut specialists = Vec::new();
        for (i, m) in done.iter().enumerate() {
            let Some(m) = m else { continue };
            let report = trained_report(m)?;
            specialists.push(LibraryEntry {
                dir: name(i),
                regime: sel.regimes[i],
                val_rmse_normalized: Some(report.val_rmse_normalized),
                val_rmse_physical: Some(report.val_rmse_physical),
                hash: m.weights_hash.clone(),
            });
        }
        let lib = LibraryManifest {
            format: store::LIBRARY_FORMAT.into(),
            version: store::LIBRARY_VERSION,
            car: car.name.clone(),
            protocol,
            command: command.clone(),
            specialists,
        };
        lib.write(out).map_err(crate::args::user_error)
    };
    if done.iter().any(Option::is_some) {
        write_library(&done)?;
    }
    let trained = in_parallel(
        jobs,
        todo.len(),
        |k| {
            let i = todo[k];
            let regime = &sel.regimes[i];
            let from = from_library.map(|d| d.join(name(i)));
            let t0 = std::time::Instant::now();
            let label = format!("{} mu={} mass={} drag={}", name(i), regime.mu, regime.mass, regime.drag);
            let (m, _) = train_one(
                &car,
                regime,
                (&ds, &ts),
                &out.join(name(i)),
                &label,
                &command,
                (None, from.as_deref()),
            )?;
            Ok((m, t0.elapsed().as_secs_f64()))
        },
        |k, (m, seconds)| {
            let i = todo[k];
            crate::progress::message(&format!(
                "{}: validation RMSE {:.3e} (normalised), trained in {seconds:.0} s ({:.1} min so far)",
                name(i),
                trained_report(&m)?.val_rmse_normalized,
                started.elapsed().as_secs_f64() / 60.0
            ));
            done[i] = Some(m);
            write_library(&done)
        },
    );
    trained.and_then(|()| run_info(out))
}

/// Runs `work(0..count)` on `jobs` threads, each taking the next index, and hands every result to
/// `done` on this thread as it comes (in completion order). The first error, from either, stops
/// the workers taking more and is returned once the running ones have finished.
fn in_parallel<T: Send>(
    jobs: usize,
    count: usize,
    work: impl Fn(usize) -> Result<T, String> + Sync,
    mut done: impl FnMut(usize, T) -> CmdResult,
) -> CmdResult {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let (next, failed) = (AtomicUsize::new(0), AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<T, String>)>();
    let mut first_error = None;
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(count) {
            let (tx, next, failed, work) = (tx.clone(), &next, &failed, &work);
            scope.spawn(move || loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                if k >= count || failed.load(Ordering::Relaxed) {
                    break;
                }
                let result = work(k);
                if result.is_err() {
                    failed.store(true, Ordering::Relaxed);
                }
                let _ = tx.send((k, result));
            });
        }
        drop(tx);
        for (k, result) in rx {
            if let Err(e) = result.and_then(|r| done(k, r)) {
                failed.store(true, Ordering::Relaxed);
                first_error.get_or_insert(e);
            }
        }
    });
    first_error.map_or(Ok(()), Err)
}

/// `library errors`: each specialist's validation error by output and region.
pub fn run_errors(
    dir: &Path,
    slip: f64,
    operating_box: Option<&str>,
    chirp_margin: Option<f64>,
) -> CmdResult {
    if !(slip.is_finite() && slip >= 0.0) {
        return Err(format!("--slip {slip}: must be a finite angle >= 0 (rad)"));
    }
    if let Some(m) = chirp_margin.filter(|m| !(m.is_finite() && *m >= 0.0 && *m <= 10.0)) {
        return Err(format!("--chirp-margin {m}: must be in [0, 10] (a fraction of each range)"));
    }
    let (lib, specialists) = store::load_library(dir).map_err(crate::args::user_error)?;
    let bar = Bar::new("errors", specialists.len());
    let mut out = Vec::with_capacity(specialists.len());
    for (k, (m, mlp)) in specialists.iter().enumerate() {
        bar.set_with(k, &format!("specialist {k}: generating its validation set"));
        let car = CarParams::by_name(&m.car).map_err(|e| format!("{}: {e}", dir.display()))?;
        let mut ds = m.data.clone().ok_or_else(|| no_record(dir, k, m))?;
        // (a bad name fails here at the first specialist, before its data are generated)
        if let Some(name) = operating_box {
            let other = glassbox::specialist::OperatingBox::by_name(name, &car)
                .map_err(|e| format!("--operating-box: {}", crate::args::user_error(e)))?;
            ds.set_operating_box(other, &car);
        }
        if let Some(m) = chirp_margin {
            ds.chirp_margin = m;
        }
        let bx = ds.operating_box(&car);
        let split = data::generate(&car, &m.regime, &bx, &ds).map_err(crate::args::user_error)?;
        let b = glassbox::training::diagnostics::breakdown(mlp, &split.validation, &bx, slip);
        out.push(serde_json::json!({ "regime": m.regime, "errors": b }));
    }
    bar.finish();
    print_json(&serde_json::json!({
        "car": lib.car,
        "protocol": lib.protocol,
        "operating_box": operating_box.unwrap_or("own"),
        "chirp_margin": chirp_margin.map_or(serde_json::json!("own"), |m| serde_json::json!(m)),
        "specialists": out,
    }))
}

/// `library verify`: retrains specialists from their manifests into a scratch folder and compares
/// the weights' hash with the manifest's.
pub fn run_verify(dir: &Path, only: Option<usize>, from_library: Option<&Path>, jobs: usize) -> CmdResult {
    let (lib, specialists) = store::load_library(dir).map_err(crate::args::user_error)?;
    if let Some(k) = only.filter(|&k| k >= specialists.len()) {
        return Err(format!("--specialist {k}: {} has {} specialists", dir.display(), specialists.len()));
    }
    if jobs == 0 {
        return Err("--jobs 0: at least one specialist must train at a time".into());
    }
    let scratch = std::env::temp_dir().join(format!("glassbox-verify-{}", std::process::id()));
    let todo: Vec<usize> = (0..specialists.len()).filter(|k| only.is_none_or(|o| o == *k)).collect();
    let mut results: Vec<Option<serde_json::Value>> = vec![None; specialists.len()];
    let checked = in_parallel(
        jobs,
        todo.len(),
        |t| {
            let k = todo[t];
            let ((m, _), e) = (&specialists[k], &lib.specialists[k]);
            let car =
                CarParams::by_name(&m.car).map_err(|err| format!("{}: {err}", dir.join(&e.dir).display()))?;
            let from = from_library.map(|d| d.join(&e.dir));
            let t0 = std::time::Instant::now();
            let tmp = scratch.join(&e.dir);
            let trained = train_one(
                &car,
                &m.regime,
                (
                    m.data.as_ref().ok_or_else(|| no_record(dir, k, m))?,
                    m.training.as_ref().ok_or_else(|| no_record(dir, k, m))?,
                ),
                &tmp,
                &format!("verify {}", e.dir),
                &m.command,
                (None, from.as_deref()),
            );
            let _ = std::fs::remove_dir_all(&tmp);
            Ok((trained?.0.weights_hash, t0.elapsed().as_secs_f64()))
        },
        |t, (got, seconds)| {
            let k = todo[t];
            let ((m, _), e) = (&specialists[k], &lib.specialists[k]);
            let identical = got == m.weights_hash;
            results[k] = Some(serde_json::json!({
                "dir": e.dir,
                "regime": m.regime,
                "hash": m.weights_hash,
                "retrained_hash": got,
                "identical": identical,
                "seconds": seconds,
            }));
            Ok(())
        },
    );
    let _ = std::fs::remove_dir_all(&scratch);
    checked?;
    let out: Vec<serde_json::Value> = results.into_iter().flatten().collect();
    let differ: Vec<&str> =
        out.iter().filter(|r| r["identical"] == false).filter_map(|r| r["dir"].as_str()).collect();
    print_json(&serde_json::json!({
        "car": lib.car,
        "protocol": lib.protocol,
        "identical": differ.is_empty(),
        "specialists": out,
    }))?;
    if differ.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "{}: retrained weights differ from the manifest for {}",
            dir.display(),
            differ.join(", ")
        ))
    }
}

pub fn run_info(dir: &Path) -> CmdResult {
    let (lib, _) = store::load_library(dir).map_err(crate::args::user_error)?;
    print_json(&serde_json::json!({
        "car": lib.car,
        "protocol": lib.protocol,
        "command": lib.command,
        "specialists": lib.specialists.iter().map(|e| serde_json::json!({
            "regime": e.regime,
            "val_rmse_normalized": e.val_rmse_normalized,
            "val_rmse_physical": e.val_rmse_physical,
            "hash": e.hash,
        })).collect::<Vec<_>>(),
    }))
}
