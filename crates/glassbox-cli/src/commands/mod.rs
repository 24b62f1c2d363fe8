//! One module per subcommand (`library` and `data` together, with the training they drive in
//! `train`).

pub mod audit;
pub mod bench;
pub mod demo;
pub mod library;
pub mod simulate;
pub mod study;
pub mod track;
pub mod train;
pub mod validate;
