//! sx: symbolic scalar expression graphs for white-box optimal control.
//!
//! Model code is written once against [`Scalar`]; with `f64` it evaluates numerically.

pub mod scalar;

pub use scalar::Scalar;
