//! Storage of trained specialists: the weights as safetensors (little-endian `F64` tensors
//! `layer{k}.weight` (`out x in`) and `layer{k}.bias`), described by a versioned JSON manifest
//! (car, regime, normalisation, architecture, protocol, seed, data and training settings,
//! validation RMSE) that carries the FNV-1a hash of the weights file. Loading checks the format,
//! the version, the tensor shapes and the hash, and names the file in every error. Reading goes
//! through the `safetensors` crate (so any valid file, e.g. one written by PyTorch, is read);
//! writing is [`to_safetensors`]'s, for the reason its doc gives.

use super::mlp::{Dense, Mlp, Normalization};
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
    /// Layer sizes, input first (`[5, 64, 64, 64, 3]`); hidden activations tanh.
    pub architecture: Vec<usize>,
    /// Normalisation of the inputs.
    pub input_normalization: Normalization,
    /// Normalisation of the outputs.
    pub output_normalization: Normalization,
    /// How the data were made.
    pub data: DataSettings,
    /// How it was trained.
    pub training: TrainSettings,
    /// What training did.
    pub report: TrainReport,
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
    let mlp = Mlp {
        layers,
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
            input_normalization: mlp.input.clone(),
            output_normalization: mlp.output.clone(),
            data: DataSettings::quick(),
            training: TrainSettings::quick(),
            report: TrainReport {
                protocol: Protocol::Hybrid,
                adam_epochs: 1,
                adam_best_val_loss: 0.1,
                lbfgs_iterations: 0,
                lbfgs_best_iteration: 0,
                final_train_loss: 0.1,
                val_rmse_normalized: 0.1,
                val_rmse_physical: [0.1; 3],
            },
            weights: "weights.safetensors".into(),
            weights_hash: String::new(),
            command: "test".into(),
        };
        (mlp, manifest)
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
/// The version of [`LibraryManifest`]'s format.
pub const LIBRARY_VERSION: u32 = 1;

/// One specialist of a library.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LibraryEntry {
    /// Folder of the specialist, relative to the library.
    pub dir: String,
    /// The specialist's regime.
    pub regime: Regime,
    /// Its validation RMSE (normalised outputs).
    pub val_rmse_normalized: f64,
    /// Its validation RMSE per output, physical units.
    pub val_rmse_physical: [f64; 3],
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
        specialists.push((m, mlp));
    }
    Ok((lib, specialists))
}
