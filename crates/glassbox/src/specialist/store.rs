//! Storage of trained specialists: the weights as safetensors (little-endian `F64` tensors
//! `layer{k}.weight` (`out x in`) and `layer{k}.bias`), described by a versioned JSON manifest
//! (car, regime, normalisation, architecture, protocol, seed, data and training settings,
//! validation RMSE) that carries the FNV-1a hash of the weights file. Loading checks the format,
//! the version, the tensor shapes and the hash, and names the file in every error. Reading goes
//! through the `safetensors` crate (so any valid file, e.g. one written by PyTorch, is read);
//! writing is [`to_safetensors`]'s, for the reason its doc gives.

use super::mlp::{Activation, Dense, Mlp, Normalization};
use super::provenance::{DataSettings, Protocol, TrainReport, TrainSettings};
use crate::vehicle::Regime;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Format name and version of a specialist manifest.
pub const MANIFEST_FORMAT: &str = "glassbox-specialist";
/// The version of [`Manifest`]'s format.
pub const MANIFEST_VERSION: u32 = 1;

/// The manifest of one trained specialist.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    /// `glassbox-specialist`.
    pub format: String,
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// The car it was trained for.
    pub car: String,
    /// The regime it models.
    pub regime: Regime,
    /// Layer sizes, input first (`[5, 64, 64, 64, 3]`).
    pub architecture: Vec<usize>,
    /// The activation after each hidden layer; absent: tanh after every one (what the trainer
    /// makes).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub activations: Vec<Activation>,
    /// Normalisation of the inputs.
    pub input_normalization: Normalization,
    /// Normalisation of the outputs.
    pub output_normalization: Normalization,
    /// How the data were made (absent for a network brought from elsewhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<DataSettings>,
    /// How it was trained (absent for a network brought from elsewhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<TrainSettings>,
    /// What training did (absent for a network brought from elsewhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<TrainReport>,
    /// Where a network brought from elsewhere came from (`numpy`, `torch`; absent when the
    /// trainer made it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Learned from a drive ([`crate::training::drive`]): where its data came from (absent for
    /// a specialist trained on generated data).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drive: Option<DriveProvenance>,
    /// The weights file, relative to the manifest.
    pub weights: String,
    /// FNV-1a 64 of the weights file, hex.
    pub weights_hash: String,
    /// The command line that produced it.
    pub command: String,
}

/// FNV-1a 64-bit hash of `bytes`, hex.
pub fn fnv_hex(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf29ce484222325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x100000001b3);
    }
    format!("{h:016x}")
}

#[derive(Serialize, Deserialize)]
struct TensorInfo {
    dtype: String,
    shape: Vec<usize>,
    data_offsets: [usize; 2],
}

/// The MLP's layers as safetensors bytes: the header's tensors by name, the data in layer order
/// (`layer0.weight`, `layer0.bias`, `layer1.weight`, ...).
///
/// Written here rather than by `safetensors::serialize`, which lays the data out by name
/// (`layer0.bias` first): its files are valid and equal tensor for tensor, but not byte for byte,
/// and every shipped library's manifest records the FNV-1a hash of its weights' bytes, which
/// `glassbox library verify` compares after retraining (`tests` below: the crate reads these
/// files, and its own bytes differ).
pub fn to_safetensors(mlp: &Mlp) -> Vec<u8> {
    let mut header = BTreeMap::new();
    let mut data: Vec<u8> = Vec::new();
    for (k, l) in mlp.layers.iter().enumerate() {
        for (name, shape, vals) in [
            (format!("layer{k}.weight"), vec![l.n_out, l.n_in], &l.w),
            (format!("layer{k}.bias"), vec![l.n_out], &l.b),
        ] {
            let begin = data.len();
            for v in vals {
                data.extend_from_slice(&v.to_le_bytes());
            }
            header.insert(name, TensorInfo { dtype: "F64".into(), shape, data_offsets: [begin, data.len()] });
        }
    }
    let mut json = serde_json::to_string(&header).expect("serialisable header").into_bytes();
    // the header is padded with spaces to a multiple of 8 bytes (safetensors alignment)
    while json.len() % 8 != 0 {
        json.push(b' ');
    }
    let mut out = (json.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&json);
    out.extend_from_slice(&data);
    out
}

/// Tensors by name: shape and values.
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f64>)>;

/// Reads the tensors of a safetensors file with the `safetensors` crate (`path` names it in
/// errors); every tensor must be `F64`.
pub fn read_safetensors(path: &Path, bytes: &[u8]) -> crate::Result<Tensors> {
    let bad = |m: String| crate::Error::invalid(path, m);
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| {
        use safetensors::SafeTensorError as E;
        bad(match e {
            E::HeaderTooSmall => format!("truncated: {} bytes, no header length", bytes.len()),
            E::InvalidHeaderLength | E::MetadataIncompleteBuffer => {
                format!("truncated: the header or the data runs past the file's {} bytes", bytes.len())
            }
            E::InvalidHeaderDeserialization | E::InvalidHeader | E::InvalidHeaderStart => {
                format!("header is not valid safetensors JSON ({e:?})")
            }
            e => format!("not a valid safetensors file ({e:?})"),
        })
    })?;
    let mut out = BTreeMap::new();
    for (name, t) in st.tensors() {
        if t.dtype() != safetensors::Dtype::F64 {
            return Err(bad(format!("tensor `{name}`: dtype {:?} (expected F64)", t.dtype())));
        }
        let vals =
            t.data().chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect();
        out.insert(name, (t.shape().to_vec(), vals));
    }
    Ok(out)
}

/// Writes `manifest.json` and the weights into `dir`.
pub fn save(dir: &Path, mlp: &Mlp, manifest: &mut Manifest) -> crate::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    let bytes = to_safetensors(mlp);
    manifest.weights_hash = fnv_hex(&bytes);
    let wpath = dir.join(&manifest.weights);
    std::fs::write(&wpath, &bytes).map_err(|e| crate::Error::io(&wpath, e))?;
    let mpath = dir.join("manifest.json");
    let json = serde_json::to_string_pretty(manifest).expect("serialisable manifest");
    std::fs::write(&mpath, json).map_err(|e| crate::Error::io(&mpath, e))
}

/// Loads a specialist from `dir` (its `manifest.json` and weights), checking version, hash and
/// shapes.
pub fn load(dir: &Path) -> crate::Result<(Manifest, Mlp)> {
    let mpath = dir.join("manifest.json");
    let text = std::fs::read_to_string(&mpath).map_err(|e| crate::Error::io(&mpath, e))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| crate::Error::invalid(&mpath, format!("not valid JSON: {e}")))?;
    let format = value.get("format").and_then(|v| v.as_str()).unwrap_or("");
    let version = value.get("version").and_then(|v| v.as_u64());
    if format != MANIFEST_FORMAT {
        return Err(crate::Error::invalid(&mpath, format!("format `{format}` (expected {MANIFEST_FORMAT})")));
    }
    if version != Some(u64::from(MANIFEST_VERSION)) {
        return Err(crate::Error::invalid(
            &mpath,
            format!("unknown manifest version {version:?} (this build reads {MANIFEST_VERSION})"),
        ));
    }
    let manifest: Manifest = serde_json::from_value(value)
        .map_err(|e| crate::Error::invalid(&mpath, format!("malformed manifest: {e}")))?;
    let wpath = dir.join(&manifest.weights);
    let bytes = std::fs::read(&wpath).map_err(|e| crate::Error::io(&wpath, e))?;
    let hash = fnv_hex(&bytes);
    if hash != manifest.weights_hash {
        return Err(crate::Error::invalid(
            &wpath,
            format!(
                "hash {hash} does not match the manifest's {} (corrupted or replaced)",
                manifest.weights_hash
            ),
        ));
    }
    let mut tensors = read_safetensors(&wpath, &bytes)?;
    let sizes = &manifest.architecture;
    if sizes.len() < 2 {
        return Err(crate::Error::invalid(&mpath, format!("architecture {sizes:?} has no layer")));
    }
    let mut layers = Vec::new();
    for (k, s) in sizes.windows(2).enumerate() {
        let (n_in, n_out) = (s[0], s[1]);
        let mut take = |name: String, shape: Vec<usize>| -> crate::Result<Vec<f64>> {
            let (got, vals) = tensors
                .remove(&name)
                .ok_or_else(|| crate::Error::invalid(&wpath, format!("tensor `{name}` is missing")))?;
            if got != shape {
                return Err(crate::Error::invalid(
                    &wpath,
                    format!("tensor `{name}` has shape {got:?}, the architecture needs {shape:?}"),
                ));
            }
            if let Some(i) = vals.iter().position(|v| !v.is_finite()) {
                return Err(crate::Error::invalid(
                    &wpath,
                    format!("tensor `{name}` holds a non-finite value ({}) at index {i}", vals[i]),
                ));
            }
            Ok(vals)
        };
        let w = take(format!("layer{k}.weight"), vec![n_out, n_in])?;
        let b = take(format!("layer{k}.bias"), vec![n_out])?;
        layers.push(Dense { n_in, n_out, w, b });
    }
    let hidden = layers.len() - 1;
    if !manifest.activations.is_empty() && manifest.activations.len() != hidden {
        return Err(crate::Error::invalid(
            &mpath,
            format!(
                "activations: {} given, the architecture {sizes:?} has {hidden} hidden layer(s)",
                manifest.activations.len()
            ),
        ));
    }
    let mlp = Mlp {
        layers,
        activations: manifest.activations.clone(),
        input: manifest.input_normalization.clone(),
        output: manifest.output_normalization.clone(),
    };
    for (what, n) in [("input_normalization", &mlp.input), ("output_normalization", &mlp.output)] {
        let bad_std = n.std.iter().position(|s| !(s.is_finite() && *s > 0.0));
        if n.mean.iter().any(|m| !m.is_finite()) || bad_std.is_some() {
            return Err(crate::Error::invalid(
                &mpath,
                format!("{what}: means must be finite and standard deviations finite and positive"),
            ));
        }
    }
    Ok((manifest, mlp))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::training::train::{Protocol, TrainReport};

    #[test]
    fn the_crate_reads_our_files_and_writes_the_same_tensors_in_another_byte_order() {
        let (mlp, _) = sample();
        let ours = to_safetensors(&mlp);
        let read = read_safetensors(Path::new("ours.safetensors"), &ours).unwrap();
        assert_eq!(read.len(), 2 * mlp.layers.len());
        for (k, l) in mlp.layers.iter().enumerate() {
            assert_eq!(read[&format!("layer{k}.weight")], (vec![l.n_out, l.n_in], l.w.clone()));
            assert_eq!(read[&format!("layer{k}.bias")], (vec![l.n_out], l.b.clone()));
        }
        // the crate's own writer: the same tensors, other bytes (why ours writes)
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = read
            .iter()
            .map(|(n, (shape, v))| {
                (n.clone(), shape.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect())
            })
            .collect();
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
            .iter()
            .map(|(n, shape, b)| {
                (
                    n.clone(),
                    safetensors::tensor::TensorView::new(safetensors::Dtype::F64, shape.clone(), b).unwrap(),
                )
            })
            .collect();
        let theirs = safetensors::serialize(views, &None).unwrap();
        assert_eq!(read_safetensors(Path::new("theirs.safetensors"), &theirs).unwrap(), read);
        assert_ne!(theirs, ours);
    }

    fn sample() -> (Mlp, Manifest) {
        let mlp = Mlp::random(&[5, 8, 3], 4);
        let manifest = Manifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            car: "orca".into(),
            regime: Regime::WET,
            architecture: vec![5, 8, 3],
            activations: Vec::new(),
            input_normalization: mlp.input.clone(),
            output_normalization: mlp.output.clone(),
            data: Some(DataSettings::quick()),
            training: Some(TrainSettings::quick()),
            source: None,
            drive: None,
            report: Some(TrainReport {
                protocol: Protocol::Hybrid,
                adam_epochs: 1,
                adam_best_val_loss: 0.1,
                lbfgs_iterations: 0,
                lbfgs_best_iteration: 0,
                final_train_loss: 0.1,
                val_rmse_normalized: 0.1,
                val_rmse_physical: [0.1; 3],
            }),
            weights: "weights.safetensors".into(),
            weights_hash: String::new(),
            command: "test".into(),
        };
        (mlp, manifest)
    }

    /// A library of networks brought from elsewhere: written with their activations and no
    /// training record, loaded as tier 3b, evaluated as the networks themselves; a network with
    /// the wrong number of activations is refused before anything is written.
    #[test]
    fn an_external_library_round_trips_and_bad_networks_are_refused() {
        use crate::specialist::mlp::Activation;
        use crate::specialist::tier::{load_tier, Tier};
        use crate::vehicle::CarParams;
        let dir = std::env::temp_dir().join(format!("glassbox-external-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let nets: Vec<(Regime, Mlp)> =
            [(Regime::NOMINAL, Activation::Gelu), (Regime::WET, Activation::Softplus)]
                .into_iter()
                .enumerate()
                .map(|(k, (r, a))| {
                    let mut m = Mlp::random(&[5, 16, 16, 3], k as u64);
                    m.activations = vec![a, Activation::Relu];
                    (r, m)
                })
                .collect();
        let lib = save_external_library(&dir, "orca", &nets, "numpy", "test", false).unwrap();
        assert_eq!(lib.protocol, Protocol::External);
        let (m0, _) = load(&dir.join("specialist_0")).unwrap();
        assert!(m0.report.is_none() && m0.data.is_none() && m0.source.as_deref() == Some("numpy"));
        let set = load_tier(&CarParams::orca(), Tier::Hybrid, &dir).unwrap();
        let z = [1.1, 0.05, -0.4, 0.3, 0.1];
        for (s, (r, m)) in set.specialists.iter().zip(&nets) {
            assert_eq!(s.regime(), *r);
            let want = m.forward(&z);
            assert_eq!(s.eval(&z).to_vec(), want);
        }
        assert!(save_external_library(&dir, "orca", &nets, "numpy", "test", false)
            .unwrap_err()
            .to_string()
            .contains("already"));
        let mut bad = nets.clone();
        bad[1].1.activations = vec![Activation::Tanh];
        let other = dir.join("bad");
        let e = save_external_library(&other, "orca", &bad, "numpy", "test", false).unwrap_err().to_string();
        assert!(e.contains("specialist 1") && e.contains("activations"), "{e}");
        assert!(!other.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn round_trip_and_bad_files_are_reported_with_their_name() {
        let dir = std::env::temp_dir().join(format!("glassbox-store-{}", std::process::id()));
        let (mlp, mut manifest) = sample();
        save(&dir, &mlp, &mut manifest).unwrap();
        let (m2, back) = load(&dir).unwrap();
        assert_eq!(back, mlp);
        assert_eq!(m2.weights_hash, manifest.weights_hash);
        let wpath = dir.join("weights.safetensors");
        let good = std::fs::read(&wpath).unwrap();
        // a flipped byte: the hash no longer matches
        let mut bad = good.clone();
        let last = bad.len() - 1;
        bad[last] ^= 1;
        std::fs::write(&wpath, &bad).unwrap();
        let e = load(&dir).unwrap_err().to_string();
        assert!(e.contains("weights.safetensors") && e.contains("hash"), "{e}");
        // truncated, with a matching hash: the reader itself reports it
        let cut = &good[..good.len() - 16];
        let e = read_safetensors(&wpath, cut).unwrap_err().to_string();
        assert!(e.contains("weights.safetensors") && e.contains("truncated"), "{e}");
        assert!(read_safetensors(&wpath, &good[..4]).unwrap_err().to_string().contains("truncated"));
        // wrong shapes: an architecture that does not match the tensors
        std::fs::write(&wpath, &good).unwrap();
        let mut wrong = manifest.clone();
        wrong.architecture = vec![5, 9, 3];
        std::fs::write(dir.join("manifest.json"), serde_json::to_string(&wrong).unwrap()).unwrap();
        let e = load(&dir).unwrap_err().to_string();
        assert!(e.contains("shape"), "{e}");
        // unknown version
        let mut v = serde_json::to_value(&manifest).unwrap();
        v["version"] = serde_json::json!(99);
        std::fs::write(dir.join("manifest.json"), v.to_string()).unwrap();
        let e = load(&dir).unwrap_err().to_string();
        assert!(e.contains("manifest.json") && e.contains("version"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// Format name and version of a library manifest (`library.json`).
pub const LIBRARY_FORMAT: &str = "glassbox-library";
/// Where a specialist learned from a drive got its data: enough to find them again and to redo
/// the training (`glassbox library extend` with the same run and settings).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DriveProvenance {
    /// The run folder or log file, as given.
    pub from: String,
    /// FNV-1a 64 of its samples file, hex.
    pub samples_hash: String,
    /// Transitions learned from, and held back for the check.
    pub transitions: usize,
    /// See `transitions`.
    pub held_out: usize,
    /// The library it extends (its `library.json` hash) and the affine blend of its specialists
    /// that labelled the prior.
    pub library_hash: String,
    /// See `library_hash`.
    pub affine_weights: Vec<f64>,
    /// The operating box of the prior's states (the library's).
    pub operating_box: crate::specialist::OperatingBox,
    /// The settings (the trainer's are also in the manifest's `training`).
    pub settings: crate::specialist::provenance::DriveSettings,
    /// Held-back RMSE, scaled: the hull's blend, the affine blend, the new specialist.
    pub held_out_rmse: [f64; 3],
}

/// The version of [`LibraryManifest`]'s format.
pub const LIBRARY_VERSION: u32 = 1;

/// One specialist of a library.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LibraryEntry {
    /// Folder of the specialist, relative to the library.
    pub dir: String,
    /// The specialist's regime.
    pub regime: Regime,
    /// Its validation RMSE (normalised outputs; absent for a network brought from elsewhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_rmse_normalized: Option<f64>,
    /// Its validation RMSE per output, physical units (absent likewise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_rmse_physical: Option<[f64; 3]>,
    /// The specialist's weights hash (as in its manifest).
    pub hash: String,
}

/// `library.json`: the specialists of a library, in selection order.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LibraryManifest {
    /// `glassbox-library`.
    pub format: String,
    /// [`LIBRARY_VERSION`].
    pub version: u32,
    /// The car.
    pub car: String,
    /// Adam only or hybrid.
    pub protocol: Protocol,
    /// The command that built it.
    pub command: String,
    /// The specialists, in order.
    pub specialists: Vec<LibraryEntry>,
}

impl LibraryManifest {
    /// Writes this manifest as `dir/library.json` (atomically: a reader never sees half a file).
    /// The one writer of the file, for trained and for external libraries.
    pub fn write(&self, dir: &Path) -> crate::Result<()> {
        let json = serde_json::to_string_pretty(self).expect("serialisable library manifest");
        crate::util::fs::write_atomic(&dir.join("library.json"), json.as_bytes())
    }
}

/// Loads `library.json` of `dir` and every specialist it lists (each checked as in [`load`]).
pub fn load_library(dir: &Path) -> crate::Result<(LibraryManifest, Vec<(Manifest, Mlp)>)> {
    let path = dir.join("library.json");
    let text = std::fs::read_to_string(&path).map_err(|e| crate::Error::io(&path, e))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| crate::Error::invalid(&path, format!("not valid JSON: {e}")))?;
    if value.get("format").and_then(|v| v.as_str()) != Some(LIBRARY_FORMAT) {
        return Err(crate::Error::invalid(&path, format!("not a {LIBRARY_FORMAT} manifest")));
    }
    let version = value.get("version").and_then(|v| v.as_u64());
    if version != Some(u64::from(LIBRARY_VERSION)) {
        return Err(crate::Error::invalid(
            &path,
            format!("unknown library version {version:?} (this build reads {LIBRARY_VERSION})"),
        ));
    }
    let lib: LibraryManifest =
        serde_json::from_value(value).map_err(|e| crate::Error::invalid(&path, format!("malformed: {e}")))?;
    let mut specialists = Vec::with_capacity(lib.specialists.len());
    for e in &lib.specialists {
        let (m, mlp) = load(&dir.join(&e.dir))?;
        if m.weights_hash != e.hash {
            return Err(crate::Error::invalid(
                &path,
                format!(
                    "specialist `{}`: hash {} in library.json, {} in its manifest",
                    e.dir, e.hash, m.weights_hash
                ),
            ));
        }
        // library.json and each specialist's own manifest agree on what it models: an edit of
        // one (another car, another regime) would otherwise pass with the other's weights
        if m.car != lib.car {
            return Err(crate::Error::invalid(
                &path,
                format!(
                    "car `{}`, but specialist `{}` was made for the `{}` car (its manifest)",
                    lib.car, e.dir, m.car
                ),
            ));
        }
        if m.regime != e.regime {
            return Err(crate::Error::invalid(
                &path,
                format!(
                    "specialist `{}`: regime {} in library.json, {} in its manifest",
                    e.dir,
                    regime_text(&e.regime),
                    regime_text(&m.regime)
                ),
            ));
        }
        specialists.push((m, mlp));
    }
    Ok((lib, specialists))
}

fn regime_text(r: &Regime) -> String {
    format!("mu={},mass={},drag={}", r.mu, r.mass, r.drag)
}

/// Checks a network brought from elsewhere: `z` (5) in, accelerations (3) out, layers that chain,
/// weights and normalisation finite (standard deviations positive), one activation per hidden
/// layer or none. The error names the network (`specialist {k}`) and the field.
pub fn check_external(k: usize, mlp: &Mlp) -> crate::Result<()> {
    use crate::vehicle::{NV, NZ};
    let bad = |field: String, value: String, expected: &str| {
        crate::Error::setting(format!("specialist {k}: {field}"), value, expected)
    };
    if mlp.layers.is_empty() {
        return Err(bad("layers".into(), "0".into(), "at least one layer"));
    }
    if mlp.n_in() != NZ || mlp.n_out() != NV {
        return Err(bad(
            "architecture".into(),
            format!("{:?}", mlp.sizes()),
            "5 inputs (vx, vy, omega, D, delta) and 3 outputs (vx', vy', omega')",
        ));
    }
    for (i, l) in mlp.layers.iter().enumerate() {
        if i > 0 && l.n_in != mlp.layers[i - 1].n_out {
            return Err(bad(
                format!("layer {i}"),
                format!("{} inputs", l.n_in),
                "the previous layer's outputs",
            ));
        }
        if l.w.len() != l.n_in * l.n_out || l.b.len() != l.n_out {
            return Err(bad(
                format!("layer {i}"),
                format!("{} weights, {} biases", l.w.len(), l.b.len()),
                "out x in weights and out biases",
            ));
        }
        if let Some(j) = l.w.iter().chain(&l.b).position(|v| !v.is_finite()) {
            return Err(bad(
                format!("layer {i}"),
                format!("non-finite value at {j}"),
                "finite weights and biases",
            ));
        }
    }
    if !mlp.activations.is_empty() && mlp.activations.len() + 1 != mlp.layers.len() {
        return Err(bad(
            "activations".into(),
            format!("{}", mlp.activations.len()),
            "one per hidden layer (the layers less one)",
        ));
    }
    for (what, n, len) in [("input_normalization", &mlp.input, NZ), ("output_normalization", &mlp.output, NV)]
    {
        let ok = n.mean.len() == len
            && n.std.len() == len
            && n.mean.iter().all(|m| m.is_finite())
            && n.std.iter().all(|s| s.is_finite() && *s > 0.0);
        if !ok {
            return Err(bad(
                what.into(),
                format!("mean {:?}, std {:?}", n.mean, n.std),
                "finite means and positive finite standard deviations, one per component",
            ));
        }
    }
    Ok(())
}

/// Writes a library of networks brought from elsewhere into `dir`: `specialist_{i}/` (manifest
/// with the regime, architecture, activations and normalisation; the weights as safetensors,
/// hashed) and `library.json` with protocol `external`. `source` says where they came from
/// (`numpy`, `torch`). Everything is checked before anything is written ([`check_external`]);
/// an existing library in `dir` is replaced only with `overwrite`.
pub fn save_external_library(
    dir: &Path,
    car: &str,
    specialists: &[(Regime, Mlp)],
    source: &str,
    command: &str,
    overwrite: bool,
) -> crate::Result<LibraryManifest> {
    if specialists.is_empty() {
        return Err(crate::Error::setting("specialists", 0, "at least one network"));
    }
    for (k, (r, mlp)) in specialists.iter().enumerate() {
        if ![r.mu, r.mass, r.drag].iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(crate::Error::setting(
                format!("specialist {k}: regime"),
                format!("{r:?}"),
                "finite positive (mu, mass, drag) scales",
            ));
        }
        check_external(k, mlp)?;
    }
    let path = dir.join("library.json");
    if path.exists() && !overwrite {
        return Err(crate::Error::invalid(&path, "a library is already here (pass overwrite to replace it)"));
    }
    let mut entries = Vec::with_capacity(specialists.len());
    for (k, (regime, mlp)) in specialists.iter().enumerate() {
        let name = format!("specialist_{k}");
        let mut manifest = Manifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            car: car.into(),
            regime: *regime,
            architecture: mlp.sizes(),
            activations: mlp.activations.clone(),
            input_normalization: mlp.input.clone(),
            output_normalization: mlp.output.clone(),
            data: None,
            training: None,
            report: None,
            source: Some(source.into()),
            drive: None,
            weights: "weights.safetensors".into(),
            weights_hash: String::new(),
            command: command.into(),
        };
        save(&dir.join(&name), mlp, &mut manifest)?;
        entries.push(LibraryEntry {
            dir: name,
            regime: *regime,
            val_rmse_normalized: None,
            val_rmse_physical: None,
            hash: manifest.weights_hash,
        });
    }
    let lib = LibraryManifest {
        format: LIBRARY_FORMAT.into(),
        version: LIBRARY_VERSION,
        car: car.into(),
        protocol: Protocol::External,
        command: command.into(),
        specialists: entries,
    };
    lib.write(dir)?;
    Ok(lib)
}
