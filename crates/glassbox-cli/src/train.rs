//! `glassbox train` (one specialist), `glassbox library build` (select and train a library,
//! resumable) and `glassbox library info`.

use crate::progress::Bar;
use crate::{print_json, CmdResult};
use glassbox::specialist::data::{self, DataSettings, OperatingBox};
use glassbox::specialist::store::{self, LibraryEntry, LibraryManifest, Manifest};
use glassbox::specialist::train::{self, Progress, Protocol, TrainSettings};
use glassbox::specialist::{library, Mlp};
use glassbox::vehicle::{CarParams, Regime};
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
    #[arg(long)]
    pub json: bool,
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

/// Generates the data of `regime`, trains, and saves into `dir`.
fn train_one(
    car: &CarParams,
    regime: &Regime,
    (ds, ts): (&DataSettings, &TrainSettings),
    dir: &Path,
    label: &str,
    command: &str,
) -> Result<(Manifest, Mlp), String> {
    let bx = OperatingBox::for_car(car);
    let split = data::generate(car, regime, &bx, ds);
    let bar = Bar::new(
        label,
        ts.max_epochs + if ts.protocol == Protocol::Hybrid { ts.lbfgs_iterations } else { 0 },
    );
    let (mlp, report) = train::train(&split.train, &split.validation, ts, |p| match p {
        Progress::Adam { epoch, val_loss, .. } => {
            bar.set_with(epoch, &format!("adam {epoch} val {val_loss:.2e}"))
        }
        Progress::Lbfgs { iteration, loss, .. } => {
            bar.set_with(ts.max_epochs + iteration, &format!("l-bfgs {iteration} loss {loss:.2e}"))
        }
    })
    .map_err(|e| e.to_string())?;
    bar.finish();
    let mut manifest = Manifest {
        format: store::MANIFEST_FORMAT.into(),
        version: store::MANIFEST_VERSION,
        car: car.name.clone(),
        regime: *regime,
        architecture: mlp.layers.iter().map(|l| l.n_in).chain([mlp.n_out()]).collect(),
        input_normalization: mlp.input.clone(),
        output_normalization: mlp.output.clone(),
        data: ds.clone(),
        training: ts.clone(),
        report,
        weights: "weights.safetensors".into(),
        weights_hash: String::new(),
        command: command.into(),
    };
    store::save(dir, &mlp, &mut manifest).map_err(|e| e.to_string())?;
    Ok((manifest, mlp))
}

fn command_line() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!("glassbox {}", args.join(" "))
}

pub fn run_train(a: TrainArgs) -> CmdResult {
    let car = CarParams::by_name(&a.car).map_err(|e| e.to_string())?;
    let regime = Regime::parse(&a.regime).map_err(|e| format!("--regime: {e}"))?;
    let (ds, ts) = settings(protocol(&a.protocol)?, a.quick, a.seed);
    let (m, _) = train_one(&car, &regime, (&ds, &ts), &a.out, "training", &command_line())?;
    if a.json {
        print_json(&m.report)
    } else {
        println!(
            "validation RMSE {:.3e} (normalised), {:?} (physical) -> {}",
            m.report.val_rmse_normalized,
            m.report.val_rmse_physical,
            a.out.display()
        );
        Ok(())
    }
}

/// Selects the library's regimes and trains every specialist not yet trained with the same
/// settings (so an interrupted build resumes where it stopped).
pub fn run_build(
    car: &str,
    protocol_name: &str,
    out: &Path,
    quick: bool,
    seed: u64,
    size: usize,
) -> CmdResult {
    let car = CarParams::by_name(car).map_err(|e| e.to_string())?;
    let protocol = protocol(protocol_name)?;
    let (ds, ts) = settings(protocol, quick, seed);
    let bx = OperatingBox::for_car(&car);
    let probe = library::probe_states(&bx, 2000, seed);
    let scales = library::output_scales(&car, &probe);
    let sel = library::select(&car, &library::candidate_grid(), &probe, &scales, size);
    let command = command_line();
    let mut entries = Vec::new();
    for (i, regime) in sel.regimes.iter().enumerate() {
        let name = format!("specialist_{i}");
        let dir = out.join(&name);
        let done = store::load(&dir)
            .ok()
            .filter(|(m, _)| m.regime == *regime && m.training == ts && m.data == ds && m.car == car.name);
        let (m, _) = match done {
            Some(x) => {
                eprintln!("{name}: already trained ({:?}), kept", regime);
                x
            }
            None => train_one(
                &car,
                regime,
                (&ds, &ts),
                &dir,
                &format!("{name} mu={} mass={} drag={}", regime.mu, regime.mass, regime.drag),
                &command,
            )?,
        };
        entries.push(LibraryEntry {
            dir: name,
            regime: *regime,
            val_rmse_normalized: m.report.val_rmse_normalized,
            val_rmse_physical: m.report.val_rmse_physical,
            hash: m.weights_hash.clone(),
        });
        // the library manifest after every specialist: a partial library is readable
        let lib = LibraryManifest {
            format: store::LIBRARY_FORMAT.into(),
            version: store::LIBRARY_VERSION,
            car: car.name.clone(),
            protocol,
            command: command.clone(),
            specialists: entries.clone(),
        };
        crate::write_file(
            &out.join("library.json"),
            &serde_json::to_string_pretty(&lib).expect("serialisable"),
        )?;
    }
    run_info(out)
}

pub fn run_info(dir: &Path) -> CmdResult {
    let (lib, _) = store::load_library(dir).map_err(|e| e.to_string())?;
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
