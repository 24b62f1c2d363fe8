//! Experiments built on the closed loop: scenarios (the adaptive closed loop as an experiment),
//! the Phase II study and its folder on disk, and benchmark routines.

pub mod bench;
pub mod extend;
pub mod phase1;
pub mod scenario;
pub mod study;
pub mod study_folder;
