//! The four tiers of specialists (DESIGN 2.3, paper Table II) and how a library of each is made.
//!
//! * Tier 1 (`1`): the exact model at each regime of a library ([`OdeSpecialist`]): the ceiling.
//! * Tier 2 (`2`): the same models; the measurements the Governor (and by default the controller)
//!   see carry Gaussian noise ([`NoiseSpec`](super::NoiseSpec), applied by the closed loop).
//! * Tier 3a (`3a`): the MLPs of an Adam-only library (`models/<car>/adam`).
//! * Tier 3b (`3b`): the MLPs of a hybrid Adam + L-BFGS library (`models/<car>/hybrid`).
//!
//! Tiers 1 and 2 take their regimes from a library's `library.json`, so every tier blends the same
//! regimes in the same order.

use super::provenance::Protocol;
use super::store::{load_library, LibraryManifest};
use super::{MlpSpecialist, OdeSpecialist, Specialist, SpecialistKind};
use crate::vehicle::{CarParams, Regime};
use std::path::Path;

/// A tier of specialists.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum Tier {
    #[serde(rename = "1")]
    /// Tier 1: the exact model at each regime.
    Ode,
    #[serde(rename = "2")]
    /// Tier 2: the exact models with noisy measurements.
    NoisyOde,
    #[serde(rename = "3a")]
    /// Tier 3a: Adam-only MLPs.
    Adam,
    #[serde(rename = "3b")]
    /// Tier 3b: hybrid (Adam, then L-BFGS) MLPs.
    Hybrid,
}

/// The shipped library folder of `car` and `tier`: `models/<car>/<tier's library>` relative to
/// the working directory when it is there, else in the repository this crate was built from (so
/// that an installed CLI or Python package finds the shipped libraries), else the relative path
/// (for the error to name).
pub fn default_library_dir(car: &str, tier: Tier) -> std::path::PathBuf {
    shipped(&Path::new("models").join(car).join(tier.default_library())).unwrap_or_else(|rel| rel)
}

/// The library a run of `car` and `tier` takes when none is given: with `racing`, the one trained
/// on the racing envelope (`models/<car>/<library>-race`, `library build --operating-box
/// racing`) where it is shipped; otherwise, and for a car without one, [`default_library_dir`].
pub fn default_library_dir_for(car: &str, tier: Tier, racing: bool) -> std::path::PathBuf {
    let race = Path::new("models").join(car).join(format!("{}-race", tier.default_library()));
    match racing.then(|| shipped(&race).ok()).flatten() {
        Some(dir) => dir,
        None => default_library_dir(car, tier),
    }
}

/// `rel` where it is (the working directory, then the repository); `Err(rel)` where it is not.
fn shipped(rel: &Path) -> Result<std::path::PathBuf, std::path::PathBuf> {
    if rel.is_dir() {
        return Ok(rel.to_path_buf());
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel);
    if repo.is_dir() {
        Ok(repo)
    } else {
        Err(rel.to_path_buf())
    }
}

/// The tiers, in the paper's order.
pub const TIERS: [Tier; 4] = [Tier::Ode, Tier::NoisyOde, Tier::Adam, Tier::Hybrid];

impl Tier {
    /// Parses `1`, `2`, `3a` or `3b`.
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        match text.trim() {
            "1" => Ok(Tier::Ode),
            "2" => Ok(Tier::NoisyOde),
            "3a" => Ok(Tier::Adam),
            "3b" => Ok(Tier::Hybrid),
            other => Err(crate::Error::unknown("tier", other, "1, 2, 3a, 3b")),
        }
    }

    /// `1`, `2`, `3a` or `3b`.
    pub fn name(self) -> &'static str {
        match self {
            Tier::Ode => "1",
            Tier::NoisyOde => "2",
            Tier::Adam => "3a",
            Tier::Hybrid => "3b",
        }
    }

    /// The shipped library of this tier: `adam` for 3a, `hybrid` otherwise (tiers 1 and 2 take its
    /// regimes).
    pub fn default_library(self) -> &'static str {
        match self {
            Tier::Adam => "adam",
            _ => "hybrid",
        }
    }

    /// Whether the tier's measurements are noisy by default.
    pub fn noisy(self) -> bool {
        self == Tier::NoisyOde
    }
}

/// A library of specialists ready for the ensemble OCP and the Governor.
pub struct SpecialistSet {
    /// The tier.
    pub tier: Tier,
    /// The library it was made from, as given.
    pub library: String,
    /// The specialists' regimes, in order.
    pub regimes: Vec<Regime>,
    /// The specialists.
    pub specialists: Vec<Box<dyn Specialist + Send + Sync>>,
    /// The operating box the library's specialists were trained on (their manifests' data
    /// settings; the car's tracking box where they record none).
    pub operating_box: super::OperatingBox,
    /// The size of the specialists' prediction errors per output `(vx', vy', omega')`, physical
    /// units: the root mean square over the library of its manifests' validation RMSE for the MLP
    /// tiers, 0 for the exact models (tiers 1 and 2), `None` where a manifest records none
    /// (networks brought from elsewhere). The Governor does not fit errors of this size
    /// ([`crate::adaptation::governor::GovernorSettings::error_move`]).
    pub model_error: Option<[f64; 3]>,
}

impl SpecialistSet {
    /// The specialists as trait objects (the form [`crate::control::ocp::Ocp::ensemble`] takes).
    pub fn refs(&self) -> Vec<&dyn Specialist> {
        self.specialists.iter().map(|s| s.as_ref() as &dyn Specialist).collect()
    }

    /// Makes specialist `index` return NaN wherever `vx > vx_max` (fault injection).
    pub fn inject_nan(&mut self, index: usize, vx_max: f64) -> Result<(), crate::Error> {
        let n = self.specialists.len();
        if index >= n {
            return Err(crate::Error::setting(
                "faults.specialist_nan",
                index,
                format!("a specialist index in 0..{n}"),
            ));
        }
        let inner = self.specialists.remove(index);
        self.specialists.insert(index, Box::new(super::FaultySpecialist { inner, vx_max }));
        Ok(())
    }

    /// Index of the specialist whose regime is `r`, if any.
    pub fn position(&self, r: &Regime) -> Option<usize> {
        self.regimes.iter().position(|q| q == r)
    }
}

/// Smallest library an ensemble is made of.
pub const MIN_SPECIALISTS: usize = 2;

/// Loads the library in `dir` for `car` and makes the specialists of `tier` from it. Errors name
/// the folder: missing, not a library, trained for another car, fewer than [`MIN_SPECIALISTS`]
/// specialists, or of the wrong protocol for the tier (an Adam library for 3b, and vice versa).
pub fn load_tier(car: &CarParams, tier: Tier, dir: &Path) -> Result<SpecialistSet, crate::Error> {
    if !dir.is_dir() {
        return Err(crate::Error::invalid(dir, "library folder not found (it should hold library.json)"));
    }
    let (lib, mlps): (LibraryManifest, _) = load_library(dir)?;
    let path = dir.join("library.json");
    // the orca-dd car shares the orca library's regimes only if trained for it
    if lib.car != car.name {
        return Err(crate::Error::invalid(
            &path,
            format!("library trained for car `{}`, not `{}`", lib.car, car.name),
        ));
    }
    if lib.specialists.len() < MIN_SPECIALISTS {
        return Err(crate::Error::invalid(
            &path,
            format!("{} specialist(s): an ensemble needs at least {MIN_SPECIALISTS}", lib.specialists.len()),
        ));
    }
    let wanted = match tier {
        Tier::Adam => Some(Protocol::Adam),
        Tier::Hybrid => Some(Protocol::Hybrid),
        _ => None,
    };
    if let Some(p) = wanted {
        // networks brought from elsewhere serve either MLP tier
        if lib.protocol != p && lib.protocol != Protocol::External {
            return Err(crate::Error::invalid(
                &path,
                format!(
                    "a {:?} library cannot serve tier {} (it needs {p:?} specialists)",
                    lib.protocol,
                    tier.name()
                ),
            ));
        }
    }
    let regimes: Vec<Regime> = lib.specialists.iter().map(|e| e.regime).collect();
    // one box for the library: the closed loop reports the time spent outside it
    let boxes: Vec<super::OperatingBox> = mlps
        .iter()
        .map(|(m, _)| match (&m.data, &m.drive) {
            (Some(d), _) => d.operating_box(car),
            (None, Some(d)) => d.operating_box,
            (None, None) => super::OperatingBox::for_car(car),
        })
        .collect();
    if let Some(k) = boxes.iter().position(|b| *b != boxes[0]) {
        return Err(crate::Error::invalid(
            &path,
            format!(
                "specialist {k} was trained on another operating box than specialist 0: {:?} against {:?}",
                boxes[k], boxes[0]
            ),
        ));
    }
    let operating_box = boxes.first().copied().unwrap_or_else(|| super::OperatingBox::for_car(car));
    let specialists: Vec<Box<dyn Specialist + Send + Sync>> = match tier {
        Tier::Ode | Tier::NoisyOde => regimes
            .iter()
            .map(|r| {
                Box::new(OdeSpecialist { car: car.clone(), regime: *r }) as Box<dyn Specialist + Send + Sync>
            })
            .collect(),
        Tier::Adam | Tier::Hybrid => {
            let kind = if tier == Tier::Adam { SpecialistKind::MlpAdam } else { SpecialistKind::MlpHybrid };
            mlps.into_iter()
                .map(|(m, mlp)| {
                    Box::new(MlpSpecialist { mlp, regime: m.regime, kind })
                        as Box<dyn Specialist + Send + Sync>
                })
                .collect()
        }
    };
    let model_error = match tier {
        Tier::Ode | Tier::NoisyOde => Some([0.0; 3]),
        Tier::Adam | Tier::Hybrid => {
            let recorded: Option<Vec<[f64; 3]>> =
                lib.specialists.iter().map(|e| e.val_rmse_physical).collect();
            recorded.map(|v| {
                let n = v.len() as f64;
                std::array::from_fn(|d| (v.iter().map(|e| e[d] * e[d]).sum::<f64>() / n).sqrt())
            })
        }
    };
    Ok(SpecialistSet {
        tier,
        library: dir.display().to_string(),
        regimes,
        specialists,
        operating_box,
        model_error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Racing takes `<library>-race` where it is there, the tracking library otherwise; tracking
    /// always takes the tracking one (a made-up car's folders, relative to the working directory).
    #[test]
    fn racing_takes_the_racing_library_where_there_is_one() {
        let car = format!("test-car-{}", std::process::id());
        let root = Path::new("models").join(&car);
        let race = root.join("hybrid-race");
        std::fs::create_dir_all(&race).unwrap();
        let got = (
            default_library_dir_for(&car, Tier::Hybrid, true),
            default_library_dir_for(&car, Tier::Ode, true),
            default_library_dir_for(&car, Tier::Hybrid, false),
            default_library_dir_for(&car, Tier::Adam, true),
        );
        let _ = std::fs::remove_dir_all(&root);
        let _ = std::fs::remove_dir("models");
        assert_eq!(got.0, race);
        assert_eq!(got.1, race, "tier 1 takes the hybrid library's regimes");
        assert_eq!(got.2, root.join("hybrid"));
        // no adam-race: the tracking adam library
        assert_eq!(got.3, root.join("adam"));
    }
}
