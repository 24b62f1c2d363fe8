//! Adaptation: the Governor (blend weights on the simplex from recent transitions) and the
//! Governor in the loop, its weights injected into the ensemble OCP as parameters.

mod adaptive_mpc;
pub mod governor;
mod online;

pub use adaptive_mpc::{implied_regime, AdaptiveMpc, AdaptiveStep};
pub use online::{output_scales, Adaptation, GovernorStatus};
