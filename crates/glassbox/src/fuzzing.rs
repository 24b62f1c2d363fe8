//! Entry points for the fuzz targets in `fuzz/` (cargo-fuzz, nightly) and for the corpus replay
//! test that runs on stable (`tests/fuzz_corpus.rs`): each takes arbitrary bytes, feeds them to one
//! of the project's parsers, and must return (an `Ok` or a named error) without panicking, hanging
//! or allocating without bound. Parsers that read files get the bytes through a temporary file in
//! a folder of this process's.

use std::path::{Path, PathBuf};

/// The targets, by name (the folder names under `fuzz/corpus/`).
pub const TARGETS: [&str; 8] = [
    "track_ethz",
    "track_csv",
    "reference_csv",
    "safetensors",
    "manifest",
    "library_json",
    "sx_graph",
    "regime",
];

/// Runs target `name` on `data`; `false` for an unknown target.
pub fn run(name: &str, data: &[u8]) -> bool {
    match name {
        "track_ethz" => track_ethz(data),
        "track_csv" => track_csv(data),
        "reference_csv" => reference_csv(data),
        "safetensors" => safetensors(data),
        "manifest" => manifest(data),
        "library_json" => library_json(data),
        "sx_graph" => sx_graph(data),
        "regime" => regime(data),
        _ => return false,
    }
    true
}

/// A scratch folder of this process and thread.
fn scratch(sub: &str) -> PathBuf {
    let d = std::env::temp_dir()
        .join(format!("glassbox_fuzz_{}_{:?}", std::process::id(), std::thread::current().id()))
        .join(sub);
    let _ = std::fs::create_dir_all(&d);
    d
}

fn write(path: &Path, data: &[u8]) {
    let _ = std::fs::write(path, data);
}

/// An ETHZ centre-line file (`x` values on line 1, `y` on line 2), with no border files.
pub fn track_ethz(data: &[u8]) {
    let d = scratch("ethz");
    let p = d.join("fuzz_center.txt");
    write(&p, data);
    if let Some(s) = p.to_str() {
        let _ = crate::track::Track::load(s);
    }
}

/// A track CSV `x,y[,width]`.
pub fn track_csv(data: &[u8]) {
    let p = scratch("csv").join("track.csv");
    write(&p, data);
    if let Some(s) = p.to_str() {
        let _ = crate::track::Track::load(s);
    }
}

/// A recorded trajectory CSV.
pub fn reference_csv(data: &[u8]) {
    let p = scratch("reference").join("run.csv");
    write(&p, data);
    let _ = crate::simulation::reference::Trajectory::load(&p);
}

/// A safetensors file.
pub fn safetensors(data: &[u8]) {
    let _ = crate::specialist::store::read_safetensors(Path::new("fuzz.safetensors"), data);
}

/// A specialist manifest (with whatever weights file it names, absent or not).
pub fn manifest(data: &[u8]) {
    let d = scratch("manifest");
    write(&d.join("manifest.json"), data);
    let _ = crate::specialist::store::load(&d);
}

/// A library's `library.json` (its specialist folders absent).
pub fn library_json(data: &[u8]) {
    let d = scratch("library");
    write(&d.join("library.json"), data);
    let _ = crate::specialist::store::load_library(&d);
}

/// An sx graph in its JSON format.
pub fn sx_graph(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = sx::export::from_json(text);
    }
}

/// A regime string `mu=..,mass=..,drag=..`.
pub fn regime(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = crate::vehicle::Regime::parse(text);
    }
}
