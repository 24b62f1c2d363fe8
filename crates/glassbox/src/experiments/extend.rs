//! `library extend`: a library grown by a specialist learned from a drive
//! ([`crate::training::drive`]), from a recorded run where the library did not explain the car, or
//! from a log of a real car.
//!
//! The new library is the old one's specialists (copied, their hashes kept) and the new one,
//! whose manifest records where its data came from ([`DriveProvenance`]); it is written into a
//! fresh folder beside the old library, renamed into place when complete, so that an error leaves
//! nothing behind.

use crate::experiments::scenario::RunManifest;
use crate::specialist::provenance::DriveSettings;
use crate::specialist::store::{self, DriveProvenance, LibraryEntry, LibraryManifest, Manifest};
use crate::specialist::tier::{self, Tier};
use crate::training::drive::{self, Drive, DriveReport};
use crate::vehicle::CarParams;
use std::path::{Path, PathBuf};

/// What to learn from and where to write.
#[derive(Clone, Debug)]
pub struct ExtendRequest {
    /// A run folder (its `run.json` and `samples.csv`), or a log file (`t,x,y,psi,vx,vy,omega,D,delta`).
    pub from: PathBuf,
    /// The run of a folder that holds several.
    pub run: Option<String>,
    /// The library to extend (default: the run's).
    pub library: Option<PathBuf>,
    /// The car of a log (a run names its own); default `orca`.
    pub car: Option<String>,
    /// The new library's folder (must not exist, or be empty).
    pub out: PathBuf,
    /// How to learn.
    pub settings: DriveSettings,
    /// The command that asked for it (recorded in the manifests).
    pub command: String,
}

/// The extended library.
#[derive(Clone, Debug)]
pub struct Extended {
    /// What learning found and made.
    pub report: DriveReport,
    /// The new `library.json`.
    pub library: LibraryManifest,
    /// The new specialist's folder.
    pub specialist_dir: PathBuf,
    /// What a person should know before using it (the drive's sample time against the
    /// Governor's); empty when nothing.
    pub warnings: Vec<String>,
}

fn bad(field: &str, value: impl std::fmt::Display, expected: impl Into<String>) -> crate::Error {
    crate::Error::setting(field, value, expected)
}

/// Learns a specialist from `req.from` and writes the extended library into `req.out`;
/// `progress` sees the training.
pub fn extend(
    req: &ExtendRequest,
    progress: impl FnMut(crate::training::train::Progress),
) -> Result<Extended, crate::Error> {
    req.settings.validate()?;
    // the drive and, for a run, its car and library
    let (drive, samples_path, car_name, run_library, run_tier) = if req.from.is_dir() {
        let m = RunManifest::load(&req.from)?;
        let entry = m.entry(req.run.as_deref())?;
        let path = req.from.join(&entry.samples);
        let d = Drive::from_samples(&path)?;
        if !d.unexplained.iter().any(|f| *f) {
            return Err(bad(
                "extend.from",
                path.display(),
                "a run in which the library did not explain the car (no sample of its `unexplained` column is true): nothing to learn",
            ));
        }
        (d, path, entry.spec.car.clone(), entry.spec.library.clone(), Some(entry.spec.tier))
    } else {
        let tr = crate::simulation::reference::Trajectory::load(&req.from)?;
        let n = tr.steps();
        let d = Drive { t: tr.t, x: tr.x, u: tr.u, unexplained: vec![true; n] };
        (d, req.from.clone(), req.car.clone().unwrap_or_else(|| "orca".into()), None, None)
    };
    // the learnt specialist is differenced at the Governor's sample time: a drive at another
    // spacing (or with gaps) fits mean accelerations over other intervals than it will predict
    let governor_ts = crate::adaptation::governor::GovernorSettings::default().ts;
    let warnings: Vec<String> = crate::util::sampling::Spacing::of(&drive.t)
        .and_then(|s| s.disagreement(&format!("{}", samples_path.display()), governor_ts, "the Governor"))
        .into_iter()
        .collect();
    if let (Some(c), Some(_)) = (&req.car, &run_tier) {
        if *c != car_name {
            return Err(bad("extend.car", c, format!("the run's car, {car_name} (or none)")));
        }
    }
    let car = CarParams::by_name(&car_name)?;
    let lib_dir = req
        .library
        .clone()
        .or(run_library)
        .ok_or_else(|| bad("extend.library", "none", "the library to extend (a log names none)"))?;
    // the new folder: fresh, not the library itself
    if req.out.exists() {
        let empty = std::fs::read_dir(&req.out).map(|mut d| d.next().is_none()).unwrap_or(false);
        if !empty {
            return Err(bad(
                "extend.out",
                req.out.display(),
                "a new folder (this one exists and is not empty)",
            ));
        }
    }
    let lib_json = lib_dir.join("library.json");
    let lib_bytes = std::fs::read(&lib_json).map_err(|e| crate::Error::io(&lib_json, e))?;
    let (lib, _) = store::load_library(&lib_dir)?;
    if lib.car != car.name {
        return Err(bad(
            "extend.library",
            lib_dir.display(),
            format!("a library of the {} car (it is the {} car's)", car.name, lib.car),
        ));
    }
    let tier = match run_tier {
        Some(t @ (Tier::Adam | Tier::Hybrid)) => t,
        _ if lib.protocol == crate::training::train::Protocol::Adam => Tier::Adam,
        _ => Tier::Hybrid,
    };
    let set = tier::load_tier(&car, tier, &lib_dir)?;
    let scales = crate::specialist::operating_box::nominal_output_scales(&car);
    let data = drive.flagged();
    let (mlp, report) = drive::learn(&set, &scales, &data, &req.settings, progress)?;
    // the new library, complete in a folder beside, then renamed into place
    let parent = req.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| crate::Error::io(parent, e))?;
    let name = req.out.file_name().map_or("library".into(), |n| n.to_string_lossy().into_owned());
    let tmp = parent.join(format!(".{name}.extending-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let written =
        write_library(&tmp, &lib_dir, &lib, &mlp, &report, req, &car, &samples_path, &lib_bytes, &set);
    let out = match written {
        Ok(out) => out,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if req.out.exists() {
        std::fs::remove_dir(&req.out).map_err(|e| crate::Error::io(&req.out, e))?;
    }
    std::fs::rename(&tmp, &req.out).map_err(|e| crate::Error::io(&req.out, e))?;
    let specialist_dir = req.out.join(&out.1);
    Ok(Extended { report, library: out.0, specialist_dir, warnings })
}

#[allow(clippy::too_many_arguments)]
fn write_library(
    tmp: &Path,
    lib_dir: &Path,
    lib: &LibraryManifest,
    mlp: &crate::specialist::Mlp,
    report: &DriveReport,
    req: &ExtendRequest,
    car: &CarParams,
    samples_path: &Path,
    lib_bytes: &[u8],
    set: &tier::SpecialistSet,
) -> Result<(LibraryManifest, String), crate::Error> {
    std::fs::create_dir_all(tmp).map_err(|e| crate::Error::io(tmp, e))?;
    for e in &lib.specialists {
        let (src, dst) = (lib_dir.join(&e.dir), tmp.join(&e.dir));
        std::fs::create_dir_all(&dst).map_err(|err| crate::Error::io(&dst, err))?;
        for f in std::fs::read_dir(&src).map_err(|err| crate::Error::io(&src, err))? {
            let f = f.map_err(|err| crate::Error::io(&src, err))?;
            if f.path().is_file() {
                std::fs::copy(f.path(), dst.join(f.file_name()))
                    .map_err(|err| crate::Error::io(f.path(), err))?;
            }
        }
    }
    let dir = (lib.specialists.len()..)
        .map(|k| format!("specialist_{k}"))
        .find(|d| lib.specialists.iter().all(|e| e.dir != *d))
        .expect("a free name");
    let samples = std::fs::read(samples_path).map_err(|e| crate::Error::io(samples_path, e))?;
    let mut manifest = Manifest {
        format: store::MANIFEST_FORMAT.into(),
        version: store::MANIFEST_VERSION,
        car: car.name.clone(),
        regime: report.regime,
        architecture: mlp.sizes(),
        activations: Vec::new(),
        input_normalization: mlp.input.clone(),
        output_normalization: mlp.output.clone(),
        data: None,
        training: Some(req.settings.training.clone()),
        report: Some(report.training.clone()),
        source: None,
        drive: Some(DriveProvenance {
            from: req.from.display().to_string(),
            samples_hash: store::fnv_hex(&samples),
            transitions: report.transitions,
            held_out: report.held_out,
            library_hash: store::fnv_hex(lib_bytes),
            affine_weights: report.affine_weights.clone(),
            operating_box: set.operating_box,
            settings: req.settings.clone(),
            held_out_rmse: [report.held_out_rmse_hull, report.held_out_rmse_affine, report.held_out_rmse_new],
        }),
        weights: "weights.safetensors".into(),
        weights_hash: String::new(),
        command: req.command.clone(),
    };
    store::save(&tmp.join(&dir), mlp, &mut manifest)?;
    let mut new = lib.clone();
    new.command = req.command.clone();
    new.specialists.push(LibraryEntry {
        dir: dir.clone(),
        regime: report.regime,
        val_rmse_normalized: Some(report.training.val_rmse_normalized),
        val_rmse_physical: Some(report.held_out_rmse_new_physical),
        hash: manifest.weights_hash.clone(),
    });
    new.write(tmp)?;
    // what was written loads as a library
    store::load_library(tmp)?;
    Ok((new, dir))
}
