//! `glassbox bench ...`: benchmarks that print JSON.

use crate::CmdResult;

#[derive(clap::Subcommand)]
pub enum Command {}

pub fn run(cmd: Command) -> CmdResult {
    match cmd {}
}
