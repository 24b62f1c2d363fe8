//! Training the specialists: data generation, the trainer (Adam, L-BFGS, the physics-informed
//! loss), the GEMM kernel it runs on, the greedy library selection, the validation-error
//! diagnostics, and a specialist learned from a drive ([`drive`]). The models themselves, and the record of how each was made, are in
//! [`crate::specialist`].

pub mod data;
pub mod diagnostics;
pub mod drive;
mod gemm;
pub mod selection;
pub mod train;
