//! Experiments built on the closed loop: scenarios (the adaptive closed loop as an experiment),
//! the Phase II study, and benchmark routines.

pub mod bench;
pub mod phase1;
pub mod scenario;
pub mod study;
