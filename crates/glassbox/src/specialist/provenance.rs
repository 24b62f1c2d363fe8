//! How a specialist was made, as its manifest records it: the data and training settings and the
//! training report. The settings are plain data with defaults and validation; the algorithms that
//! use them are in [`crate::training`].

use super::operating_box::OperatingBox;
use crate::vehicle::{CarParams, NV};
use serde::{Deserialize, Serialize};

/// How much data, and from which seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataSettings {
    /// Uniform samples over the box.
    pub uniform: usize,
    /// Chirp trajectories, each `chirp_seconds` long at `Ts = 0.02 s`.
    pub chirps: usize,
    /// Length of a chirp trajectory, s.
    pub chirp_seconds: f64,
    /// Chirp frequency sweep, Hz.
    pub chirp_hz: [f64; 2],
    /// Share of the samples held out for validation.
    pub validation_fraction: f64,
    /// A chirp trajectory is kept while it stays inside the box widened by this fraction of each
    /// range (0: inside the box). Absent in manifests written before it existed: 0.5.
    #[serde(default = "default_chirp_margin")]
    pub chirp_margin: f64,
    /// Seed of the samples and chirps.
    pub seed: u64,
    /// The box the uniform samples cover and the chirps stay near. Absent: the car's tracking
    /// box ([`OperatingBox::for_car`]), what every manifest written before it existed used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub operating_box: Option<OperatingBox>,
}

fn default_chirp_margin() -> f64 {
    0.5
}

impl Default for DataSettings {
    fn default() -> Self {
        DataSettings {
            uniform: 20_000,
            chirps: 40,
            chirp_seconds: 5.0,
            chirp_hz: [0.2, 3.0],
            validation_fraction: 0.2,
            chirp_margin: default_chirp_margin(),
            seed: 1,
            operating_box: None,
        }
    }
}

impl DataSettings {
    /// A small set for tests and `--quick` runs.
    pub fn quick() -> Self {
        DataSettings { uniform: 1500, chirps: 4, ..Self::default() }
    }

    /// Most uniform samples and chirp trajectories a data set takes (memory and time scale with
    /// them: 10^7 samples are ~0.8 GB of `f64`).
    pub const MAX_UNIFORM: usize = 10_000_000;
    /// Most chirp trajectories.
    pub const MAX_CHIRPS: usize = 10_000;

    /// The box of these data for `car`: the recorded one, or the car's tracking box.
    pub fn operating_box(&self, car: &CarParams) -> OperatingBox {
        self.operating_box.unwrap_or_else(|| OperatingBox::for_car(car))
    }

    /// Sets the box of these data for `car`; the tracking box is recorded as absent, as in every
    /// manifest written before the box was recorded (so their settings compare equal).
    pub fn set_operating_box(&mut self, bx: OperatingBox, car: &CarParams) {
        self.operating_box = (bx != OperatingBox::for_car(car)).then_some(bx);
    }

    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), crate::Error> {
        if let Some(bx) = &self.operating_box {
            bx.validate()?;
        }
        if self.uniform > Self::MAX_UNIFORM || self.chirps > Self::MAX_CHIRPS {
            let (field, value, max) = if self.uniform > Self::MAX_UNIFORM {
                ("data.uniform", self.uniform, Self::MAX_UNIFORM)
            } else {
                ("data.chirps", self.chirps, Self::MAX_CHIRPS)
            };
            return Err(crate::Error::setting(field, value, format!("at most {max}")));
        }
        if self.uniform + self.chirps == 0 {
            return Err(crate::Error::setting("data.uniform", 0, "at least 1 sample when data.chirps is 0"));
        }
        if !(self.validation_fraction > 0.0 && self.validation_fraction < 1.0) {
            return Err(crate::Error::setting(
                "data.validation_fraction",
                self.validation_fraction,
                "in (0, 1)",
            ));
        }
        let chirp_ok = self.chirp_seconds.is_finite()
            && self.chirp_seconds > 0.0
            && self.chirp_hz[0] > 0.0
            && self.chirp_hz[1] >= self.chirp_hz[0];
        if !chirp_ok {
            return Err(crate::Error::setting(
                "data.chirp_seconds, data.chirp_hz",
                format!("{}, {:?}", self.chirp_seconds, self.chirp_hz),
                "positive and finite, chirp_hz increasing",
            ));
        }
        if !(self.chirp_margin.is_finite() && self.chirp_margin >= 0.0) {
            return Err(crate::Error::setting("data.chirp_margin", self.chirp_margin, "finite and >= 0"));
        }
        Ok(())
    }
}

/// Adam only, or Adam then L-BFGS.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Adam only (Tier 3a).
    Adam,
    /// Adam, then L-BFGS from the best Adam weights (Tier 3b).
    Hybrid,
    /// Brought from elsewhere (numpy, PyTorch: `glassbox.specialists.save`): no training record
    /// here; such a library serves either MLP tier (3a, 3b).
    External,
}

/// Training settings (the paper's values by default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// Adam only or hybrid.
    pub protocol: Protocol,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Adam's learning rate.
    pub lr: f64,
    /// Minibatch size.
    pub batch: usize,
    /// Adam epoch limit.
    pub max_epochs: usize,
    /// Early stopping: epochs without a better validation loss.
    pub patience: usize,
    /// Learning-rate drops of the Adam phase: when `patience` epochs bring no better validation
    /// loss, divide the rate by 10 and go on from the best weights, up to this many times, then
    /// stop (0, the paper's: stop at the first). Absent in manifests written before it existed.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub lr_drops: usize,
    /// `lambda_phy`.
    pub phy_weight: f64,
    /// Collocation states per physics evaluation (taken from the training inputs).
    pub collocation: usize,
    /// L-BFGS iteration limit.
    pub lbfgs_iterations: usize,
    /// L-BFGS memory (pairs kept).
    pub lbfgs_memory: usize,
    /// L-BFGS over the hidden layers only, the linear output layer eliminated by solving its
    /// least-squares problem exactly at every evaluation (variable projection). Absent in
    /// manifests written before it existed, which trained all layers jointly (`false`).
    #[serde(default)]
    pub lbfgs_projection: bool,
    /// Early stopping of L-BFGS on the validation set: stop after this many iterations without a
    /// better validation loss and keep the best weights. `None` (and manifests written before
    /// it existed): run all iterations and keep the last.
    #[serde(default)]
    pub lbfgs_patience: Option<usize>,
    /// Ridge on the projected output layer, relative to the mean diagonal of its Gram matrix.
    #[serde(default = "default_ridge")]
    pub lbfgs_ridge: f64,
    /// Seed of the initialisation and the batches.
    pub seed: u64,
}

impl Default for TrainSettings {
    fn default() -> Self {
        TrainSettings {
            protocol: Protocol::Hybrid,
            hidden: vec![64, 64, 64],
            lr: 1e-3,
            batch: 256,
            max_epochs: 300,
            patience: 25,
            lr_drops: 0,
            phy_weight: 0.1,
            collocation: 256,
            lbfgs_iterations: 1000,
            lbfgs_memory: 300,
            lbfgs_projection: true,
            lbfgs_patience: Some(100),
            lbfgs_ridge: default_ridge(),
            seed: 1,
        }
    }
}

fn default_ridge() -> f64 {
    1e-14
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl TrainSettings {
    /// Seconds, for tests and `--quick`.
    pub fn quick() -> Self {
        TrainSettings {
            hidden: vec![16, 16],
            max_epochs: 30,
            patience: 10,
            lbfgs_iterations: 150,
            collocation: 64,
            ..Self::default()
        }
    }

    /// Whether `other` runs the same Adam phase (so its Adam result can start this training).
    pub fn same_adam_phase(&self, other: &TrainSettings) -> bool {
        (&self.hidden, self.lr, self.batch, self.max_epochs, self.patience, self.lr_drops)
            == (&other.hidden, other.lr, other.batch, other.max_epochs, other.patience, other.lr_drops)
            && (self.phy_weight, self.collocation, self.seed)
                == (other.phy_weight, other.collocation, other.seed)
    }

    /// Whether `other` trains the same network: the same Adam phase, and for `hybrid` the same
    /// L-BFGS phase (the L-BFGS fields do not matter to an Adam-only training).
    pub fn same_training(&self, other: &TrainSettings) -> bool {
        self.protocol == other.protocol
            && self.same_adam_phase(other)
            && (self.protocol == Protocol::Adam
                || (
                    self.lbfgs_iterations,
                    self.lbfgs_memory,
                    self.lbfgs_projection,
                    self.lbfgs_patience,
                    self.lbfgs_ridge,
                ) == (
                    other.lbfgs_iterations,
                    other.lbfgs_memory,
                    other.lbfgs_projection,
                    other.lbfgs_patience,
                    other.lbfgs_ridge,
                ))
    }

    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let bad =
            |field: &str, value: String, expected: &str| Err(crate::Error::setting(field, value, expected));
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("train.hidden", format!("{:?}", self.hidden), "at least one layer, none empty");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("train.lr", self.lr.to_string(), "finite and positive");
        }
        if self.batch == 0 {
            return bad("train.batch", "0".into(), "at least 1");
        }
        if self.max_epochs == 0 {
            return bad("train.max_epochs", "0".into(), "at least 1");
        }
        if !(self.phy_weight.is_finite() && self.phy_weight >= 0.0) {
            return bad("train.phy_weight", self.phy_weight.to_string(), "finite and >= 0");
        }
        if self.lbfgs_memory == 0 {
            return bad("train.lbfgs_memory", "0".into(), "at least 1");
        }
        // upper bounds, so that a typo fails at once instead of allocating or running for days
        let caps: [(&str, usize, usize); 8] = [
            ("train.hidden (widest layer)", self.hidden.iter().copied().max().unwrap_or(0), 4096),
            ("train.batch", self.batch, 1_000_000),
            ("train.max_epochs", self.max_epochs, 1_000_000),
            ("train.patience", self.patience, 1_000_000),
            ("train.lr_drops", self.lr_drops, 10),
            ("train.collocation", self.collocation, 10_000_000),
            ("train.lbfgs_iterations", self.lbfgs_iterations, 10_000_000),
            ("train.lbfgs_memory", self.lbfgs_memory, 10_000),
        ];
        for (field, v, max) in caps {
            if v > max {
                return bad(field, v.to_string(), &format!("at most {max}"));
            }
        }
        if self.lbfgs_patience.is_some_and(|p| p > 10_000_000) {
            return bad("train.lbfgs_patience", format!("{:?}", self.lbfgs_patience), "at most 10000000");
        }
        if self.hidden.len() > 64 {
            return bad("train.hidden", format!("{} layers", self.hidden.len()), "at most 64 layers");
        }
        if !(self.lbfgs_ridge.is_finite() && self.lbfgs_ridge >= 0.0) {
            return bad("train.lbfgs_ridge", self.lbfgs_ridge.to_string(), "finite and >= 0");
        }
        Ok(())
    }
}

/// What a training run did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainReport {
    /// Adam only or hybrid.
    pub protocol: Protocol,
    /// Adam epochs run.
    pub adam_epochs: usize,
    /// Best validation loss of the Adam phase.
    pub adam_best_val_loss: f64,
    /// L-BFGS iterations run.
    pub lbfgs_iterations: usize,
    /// The L-BFGS iteration whose weights were kept (the best on validation; 0: the Adam weights,
    /// with the output layer projected under variable projection).
    #[serde(default)]
    pub lbfgs_best_iteration: usize,
    /// Training loss at the end.
    pub final_train_loss: f64,
    /// Validation RMSE of the normalised outputs (all three), and per output in physical units.
    pub val_rmse_normalized: f64,
    /// Validation RMSE per output in physical units.
    pub val_rmse_physical: [f64; NV],
}

/// The settings of a specialist learned from a drive.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveSettings {
    /// Fewest transitions to learn from (after the held-back ones are taken out).
    pub min_transitions: usize,
    /// Every `held_out_every`-th transition is held back for the check.
    pub held_out_every: usize,
    /// Uniform states of the operating box labelled by the affine blend (the prior).
    pub prior: usize,
    /// The trainer's settings.
    pub training: TrainSettings,
    /// Seed of the prior's states.
    pub seed: u64,
}

impl Default for DriveSettings {
    fn default() -> Self {
        DriveSettings {
            min_transitions: 200,
            held_out_every: 5,
            prior: 4000,
            training: TrainSettings::default(),
            seed: 1,
        }
    }
}

impl DriveSettings {
    /// Small data and networks (tests, `--quick`).
    pub fn quick() -> Self {
        DriveSettings { prior: 500, training: TrainSettings::quick(), ..Self::default() }
    }

    /// Checks every value; the error names the setting.
    pub fn validate(&self) -> Result<(), crate::Error> {
        if self.min_transitions < 10 {
            return Err(crate::Error::setting("drive.min_transitions", self.min_transitions, "at least 10"));
        }
        if !(2..=1000).contains(&self.held_out_every) {
            return Err(crate::Error::setting("drive.held_out_every", self.held_out_every, "in 2..=1000"));
        }
        if self.prior > 10_000_000 {
            return Err(crate::Error::setting("drive.prior", self.prior, "at most 1e7 states"));
        }
        self.training.validate()
    }
}
