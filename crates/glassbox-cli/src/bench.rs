//! `glassbox bench ...`: benchmarks that print JSON.

use crate::{print_json, CmdResult};

#[derive(clap::Subcommand)]
pub enum Command {
    /// The symbolic tape: value + Jacobian of 8 blended MLPs (5-64-64-64-3) at 15 stages.
    Sx {
        /// Timed calls per variant.
        #[arg(long, default_value_t = 300)]
        runs: usize,
        /// Seed of the random MLP weights.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print JSON (the only output format of benchmarks; accepted for symmetry).
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: Command) -> CmdResult {
    match cmd {
        Command::Sx { runs, seed, json: _ } => {
            if runs == 0 {
                return Err("--runs must be at least 1".into());
            }
            print_json(&glassbox::bench::sx_bench(runs, seed))
        }
    }
}
