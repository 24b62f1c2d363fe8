//! Small utilities with no domain knowledge: a deterministic random number generator, SIMD
//! dispatch, statistics, a dot product, comma-separated records (the `csv` crate), atomic file
//! writes, `key=value` lists.

pub mod fs;
pub(crate) mod linalg;
pub mod list;
pub mod rng;
pub(crate) mod simd;
pub mod stats;
pub(crate) mod table;
