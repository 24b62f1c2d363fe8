//! Small utilities with no domain knowledge: a deterministic random number generator, SIMD
//! dispatch, minimal SVG.

pub mod rng;
pub(crate) mod simd;
pub mod svg;
