//! Specialists: models of the accelerations `(vx', vy', omega')` of one regime.

pub mod mlp;

pub use mlp::{Dense, Mlp, Normalization};
