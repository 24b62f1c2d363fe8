//! `glassbox data generate` and `glassbox library select`.

use crate::{print_json, write_file, CmdResult};
use glassbox::training::data::{self, DataSettings, OperatingBox};
use glassbox::training::selection;
use glassbox::vehicle::{CarParams, Regime};
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum DataCommand {
    /// Training data of one regime: uniform samples plus chirp trajectories, exact labels, as CSV
    /// (`<out>` for training, `<out stem>.validation.csv` for validation).
    Generate {
        /// orca or f1tenth.
        #[arg(long, default_value = "orca")]
        car: String,
        /// e.g. `mu=0.5,mass=1.2,drag=1.4` (missing fields nominal).
        #[arg(long, default_value = "")]
        regime: String,
        /// Output CSV of the training set (the validation set goes to `<stem>.validation.csv`).
        #[arg(long)]
        out: PathBuf,
        /// Seed of the samples and the chirps.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Uniform samples over the operating box.
        #[arg(long, default_value_t = DataSettings::default().uniform)]
        uniform: usize,
        /// Chirp trajectories (5 s each).
        #[arg(long, default_value_t = DataSettings::default().chirps)]
        chirps: usize,
        /// Keep chirps while they stay inside the box widened by this fraction of each range.
        #[arg(long, default_value_t = DataSettings::default().chirp_margin)]
        chirp_margin: f64,
        /// The operating box: tracking or racing (see `library build --help`).
        #[arg(long, default_value = "tracking")]
        operating_box: String,
        /// Print a JSON summary.
        #[arg(long)]
        json: bool,
    },
}

// (parsed once per process: the size of the `Build` variant costs nothing)
#[allow(clippy::large_enum_variant)]
#[derive(clap::Subcommand)]
pub enum LibraryCommand {
    /// Select the regimes and train every specialist of a library (resumable).
    Build {
        /// orca or f1tenth.
        #[arg(long, default_value = "orca")]
        car: String,
        /// adam or hybrid.
        #[arg(long, default_value = "hybrid")]
        protocol: String,
        /// Library folder (library.json and one folder per specialist).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 8)]
        size: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Small data and networks (for tests).
        #[arg(long)]
        quick: bool,
        /// An `adam` library of the same car, seed and settings: each hybrid specialist starts
        /// from its Adam result (the same weights the Adam phase would give) and runs only L-BFGS.
        #[arg(long)]
        from_library: Option<PathBuf>,
        /// Specialists trained at a time, one thread each (each training is single-threaded, so
        /// the weights are the same bits for any value; the 8 of a library take about 1/jobs of
        /// the time on as many free cores).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        #[command(flatten)]
        data: crate::commands::train::DataArgs,
        #[command(flatten)]
        training: crate::commands::train::TrainingArgs,
    },
    /// The specialists of a library with their validation errors (checks every hash).
    Info {
        /// The library folder (library.json and one folder per specialist).
        #[arg(long)]
        library: PathBuf,
        /// Print JSON (the only output format).
        #[arg(long)]
        json: bool,
    },
    /// Retrain specialists from their manifests (car, regime, data and training settings, seed)
    /// and check that the weights come out bit for bit: the manifest's hash. Exits non-zero when
    /// any differs. Takes as long as the training did (minutes to an hour per specialist).
    Verify {
        /// The library folder (library.json and one folder per specialist).
        #[arg(long)]
        library: PathBuf,
        /// Only this specialist (its index in library.json).
        #[arg(long)]
        specialist: Option<usize>,
        /// The `adam` library a hybrid library was built from: its Adam phase is reused instead
        /// of repeated (the same weights either way, only faster).
        #[arg(long)]
        from_library: Option<PathBuf>,
        /// Specialists retrained at a time, one thread each (as `library build --jobs`).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Print JSON (the only output format).
        #[arg(long)]
        json: bool,
    },
    /// Where each specialist's validation error lies: RMSE per output, and per region (inside or
    /// outside the operating box, low or high slip angle) with its share of the squared error.
    /// Regenerates each specialist's validation set from its manifest.
    Errors {
        /// The library folder (library.json and one folder per specialist).
        #[arg(long)]
        library: PathBuf,
        /// Slip angle |atan2(vy, vx)| (rad) that separates low from high slip.
        #[arg(long, default_value_t = 0.2)]
        slip: f64,
        /// Evaluate on the validation set of another operating box, tracking or racing (the
        /// manifest's data settings otherwise): to compare a tracking and a racing library on
        /// the same held-out states. Default: each specialist's own box.
        #[arg(long)]
        operating_box: Option<String>,
        /// Keep the validation set's chirps inside the box widened by this fraction of each range
        /// (the manifest's otherwise): libraries trained with different margins are then compared
        /// on the same held-out states.
        #[arg(long)]
        chirp_margin: Option<f64>,
        /// Print JSON (the only output format).
        #[arg(long)]
        json: bool,
    },
    /// Grow a library by a specialist learned from a drive: the transitions of a recorded run
    /// where the library did not explain the car (its samples.csv's `unexplained`), or every
    /// transition of a car's log (`t,x,y,psi,vx,vy,omega,D,delta`, as `validate` reads). The new
    /// specialist's regime is where the data point (the library's best affine blend); it is
    /// checked on held-back transitions and kept only if it predicts them better than the
    /// library's blend. Writes a new library folder (docs/beyond-the-library.md).
    Extend {
        /// A run folder (`simulate --out`) or a log CSV.
        #[arg(long)]
        from: PathBuf,
        /// The run of a folder that holds several.
        #[arg(long)]
        run: Option<String>,
        /// The library to extend (default: the run's).
        #[arg(long)]
        library: Option<PathBuf>,
        /// The car of a log (a run names its own).
        #[arg(long)]
        car: Option<String>,
        /// The new library's folder (must not exist, or be empty).
        #[arg(long)]
        out: PathBuf,
        /// Small networks and data (for tests): seconds instead of minutes.
        #[arg(long)]
        quick: bool,
        /// Seed of the training and the prior's states.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Greedy worst-case selection of the regimes of a library from a candidate grid.
    Select {
        /// orca or f1tenth.
        #[arg(long, default_value = "orca")]
        car: String,
        /// Library size.
        #[arg(long, default_value_t = 8)]
        size: usize,
        /// Probe states (uniform over the operating box).
        #[arg(long, default_value_t = 2000)]
        probes: usize,
        /// Seed of the probe states.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print JSON (the only output format).
        #[arg(long)]
        json: bool,
    },
}

pub fn run_data(cmd: DataCommand) -> CmdResult {
    let DataCommand::Generate { car, regime, out, seed, uniform, chirps, chirp_margin, operating_box, json } =
        cmd;
    let car = CarParams::by_name(&car).map_err(crate::args::user_error)?;
    let regime = Regime::parse(&regime).map_err(|e| format!("--regime: {e}"))?;
    let bx = OperatingBox::by_name(&operating_box, &car).map_err(|e| format!("--operating-box: {e}"))?;
    let mut settings = DataSettings { uniform, chirps, chirp_margin, seed, ..DataSettings::default() };
    settings.set_operating_box(bx, &car);
    settings.validate().map_err(crate::args::user_error)?;
    let split = data::generate(&car, &regime, &bx, &settings).map_err(crate::args::user_error)?;
    let stem = out.with_extension("");
    let val_path = PathBuf::from(format!("{}.validation.csv", stem.display()));
    write_file(&out, &split.train.to_csv())?;
    write_file(&val_path, &split.validation.to_csv())?;
    let summary = serde_json::json!({
        "car": car.name,
        "regime": regime,
        "box": bx,
        "settings": settings,
        "train": split.train.len(),
        "validation": split.validation.len(),
        "chirp_samples": split.chirp_samples,
        "files": [out.display().to_string(), val_path.display().to_string()],
    });
    if json {
        print_json(&summary)
    } else {
        println!(
            "{} training and {} validation samples ({} from chirps) -> {}, {}",
            split.train.len(),
            split.validation.len(),
            split.chirp_samples,
            out.display(),
            val_path.display()
        );
        Ok(())
    }
}

pub fn run_library(cmd: LibraryCommand) -> CmdResult {
    let (car, size, probes, seed) = match cmd {
        LibraryCommand::Select { car, size, probes, seed, json: _ } => (car, size, probes, seed),
        LibraryCommand::Build {
            car,
            protocol,
            out,
            size,
            seed,
            quick,
            from_library,
            jobs,
            data,
            training,
        } => {
            return crate::commands::train::run_build(
                &car,
                &protocol,
                &out,
                (quick, seed, size, jobs),
                from_library.as_deref(),
                (&data, &training),
            )
        }
        LibraryCommand::Info { library, json: _ } => return crate::commands::train::run_info(&library),
        LibraryCommand::Extend { from, run, library, car, out, quick, seed, json } => {
            return run_extend(from, run, library, car, out, (quick, seed, json))
        }
        LibraryCommand::Verify { library, specialist, from_library, jobs, json: _ } => {
            return crate::commands::train::run_verify(&library, specialist, from_library.as_deref(), jobs)
        }
        LibraryCommand::Errors { library, slip, operating_box, chirp_margin, json: _ } => {
            return crate::commands::train::run_errors(&library, slip, operating_box.as_deref(), chirp_margin)
        }
    };
    let car = CarParams::by_name(&car).map_err(crate::args::user_error)?;
    let candidates = selection::candidate_grid().len();
    if !(1..=candidates).contains(&size) {
        return Err(format!("--size {size} must be in 1..={candidates} (the candidate grid's regimes)"));
    }
    if !(1..=1_000_000).contains(&probes) {
        return Err(format!("--probes {probes} must be in 1..=1000000"));
    }
    let bx = OperatingBox::for_car(&car);
    let probe = selection::probe_states(&bx, probes, seed);
    let scales = selection::output_scales(&car, &probe);
    let candidates = selection::candidate_grid();
    let sel = selection::select(&car, &candidates, &probe, &scales, size);
    print_json(&serde_json::json!({
        "car": car.name,
        "candidates": candidates.len(),
        "probes": probes,
        "output_scales": scales,
        "regimes": sel.regimes,
        "coverage": sel.coverage,
        "worst_after_each_pick": sel.worst,
    }))
}

fn run_extend(
    from: PathBuf,
    run: Option<String>,
    library: Option<PathBuf>,
    car: Option<String>,
    out: PathBuf,
    (quick, seed, json): (bool, u64, bool),
) -> CmdResult {
    use glassbox::experiments::extend::{extend, ExtendRequest};
    use glassbox::training::drive::DriveSettings;
    let mut settings = if quick { DriveSettings::quick() } else { DriveSettings::default() };
    settings.seed = seed;
    settings.training.seed = seed;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let req = ExtendRequest {
        from,
        run,
        library,
        car,
        out,
        settings,
        command: format!("glassbox {}", args.join(" ")),
    };
    let total = req.settings.training.max_epochs + req.settings.training.lbfgs_iterations;
    let bar = crate::progress::Bar::new("learning from the drive", total);
    let adam = req.settings.training.max_epochs;
    let done = extend(&req, |p| match p {
        glassbox::training::train::Progress::Adam { epoch, val_loss, .. } => {
            bar.set_with(epoch, &format!("adam {epoch} val {val_loss:.2e}"))
        }
        glassbox::training::train::Progress::Lbfgs { iteration, val_loss, .. } => {
            bar.set_with(adam + iteration, &format!("l-bfgs {iteration} val {val_loss:.2e}"))
        }
    })
    .map_err(crate::args::user_error)?;
    bar.finish();
    for w in &done.warnings {
        eprintln!("warning: {w}");
    }
    let r = &done.report;
    if json {
        return crate::print_json(&serde_json::json!({
            "out": req.out.display().to_string(),
            "specialist": done.specialist_dir.display().to_string(),
            "report": r,
            "warnings": done.warnings,
        }));
    }
    println!(
        "learned from {} transitions ({} held back): the data point to mu {:.3}, mass {:.3}, drag {:.3}",
        r.transitions, r.held_out, r.regime.mu, r.regime.mass, r.regime.drag
    );
    println!(
        "  held-back RMSE (scaled): the library's blend {:.3e}, its affine blend {:.3e}, the new specialist {:.3e}",
        r.held_out_rmse_hull, r.held_out_rmse_affine, r.held_out_rmse_new
    );
    println!(
        "wrote {} ({} specialists; the new one in {})",
        req.out.display(),
        done.library.specialists.len(),
        done.specialist_dir.display()
    );
    Ok(())
}
