//! Small utilities with no domain knowledge: a deterministic random number generator, SIMD
//! dispatch, statistics, minimal SVG.

pub mod rng;
pub(crate) mod simd;
pub mod stats;
pub mod svg;
