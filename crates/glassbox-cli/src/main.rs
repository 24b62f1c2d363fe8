//! `glassbox`: the command-line front end. The library never prints; this binary formats output,
//! writes files and reports errors.

mod args;
mod commands;
mod progress;
mod render;

use commands::{audit, bench, demo, library, simulate, study, track, train, validate};

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// White-box adaptive nonlinear MPC for race cars.
#[derive(Parser)]
#[command(name = "glassbox", version, about, propagate_version = true, allow_negative_numbers = true)]
struct Cli {
    /// No progress bars (they are drawn only when stderr is a terminal anyway).
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the default job on the built-in track and write its report to `out/demo`.
    Demo(demo::Args),
    /// Re-simulate a recorded trajectory step by step and compare with the record.
    Validate(validate::Args),
    /// Drive a car around a track in closed loop with the NMPC.
    #[command(allow_negative_numbers = true)]
    Simulate(Box<simulate::Args>),
    /// Inspect and plot race tracks.
    #[command(subcommand)]
    Track(track::Command),
    /// Train one specialist (MLP) of a regime.
    Train(train::TrainArgs),
    /// Specialist training data.
    #[command(subcommand)]
    Data(library::DataCommand),
    /// Specialist libraries: regime selection.
    #[command(subcommand)]
    Library(library::LibraryCommand),
    /// Benchmarks that print JSON.
    #[command(subcommand)]
    Bench(bench::Command),
    /// Phase II: the closed-loop plasticity study (adaptive vs frozen over tiers, scenarios and
    /// seeds), resumable and shardable; `study report DIR`, `study merge --out DIR SHARD...`.
    #[command(allow_negative_numbers = true)]
    Study(study::Args),
    /// Which specialist made which entry of the Jacobian: at a point, at a sample of a recorded
    /// run, or the ensemble graph's statistics and export.
    #[command(allow_negative_numbers = true)]
    Audit(audit::Args),
}

/// The error of a command: a message for the user (already naming the file, field or value).
pub type CmdResult = Result<(), String>;

/// A closed stdout (`glassbox ... | head`) ends the command quietly with status 0, as `cat` or
/// `ls` do: `println!` panics on a broken pipe, and this hook turns exactly that panic into an
/// exit; every other panic is reported as usual.
fn exit_quietly_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = glassbox::util::panic_message(info.payload()).unwrap_or("");
        if msg.contains("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(0);
        }
        default(info);
    }));
}

fn main() -> ExitCode {
    exit_quietly_on_broken_pipe();
    let cli = Cli::parse();
    progress::set_quiet(cli.quiet);
    let result = match cli.command {
        Command::Study(a) => study::run(a),
        Command::Audit(a) => audit::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Validate(a) => validate::run(a),
        Command::Simulate(a) => simulate::run(*a),
        Command::Track(c) => track::run(c),
        Command::Bench(c) => bench::run(c),
        Command::Data(c) => library::run_data(c),
        Command::Train(a) => train::run_train(a),
        Command::Library(c) => library::run_library(c),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Prints a serialisable value as pretty JSON on stdout.
pub fn print_json<T: serde::Serialize>(value: &T) -> CmdResult {
    let s = serde_json::to_string_pretty(value).map_err(|e| format!("cannot serialise output: {e}"))?;
    println!("{s}");
    Ok(())
}

/// A serialisable value as the text of a JSON file: pretty, ending with a newline.
pub fn json_text<T: serde::Serialize>(value: &T) -> Result<String, String> {
    let mut s = serde_json::to_string_pretty(value).map_err(|e| format!("cannot serialise output: {e}"))?;
    s.push('\n');
    Ok(s)
}

/// The NMPC solver named on the command line: `sqp`, `rti` (native, with the QP backend `qp`:
/// `riccati`, `condensed`, `active-set` or `clarabel`) or `ipopt` (exact Hessian; `ipopt-lbfgs` for limited memory), the
/// latter with the `ipopt` feature.
pub fn nmpc_solver(
    name: &str,
    qp: &str,
    ocp: &glassbox::control::ocp::Ocp,
) -> Result<glassbox::control::factory::BoxedSolver, String> {
    nmpc_solver_with(name, qp, None, ocp)
}

/// [`nmpc_solver`] with IPOPT's tolerance set (`None`: its default).
pub fn nmpc_solver_with(
    name: &str,
    qp: &str,
    ipopt_tol: Option<f64>,
    ocp: &glassbox::control::ocp::Ocp,
) -> Result<glassbox::control::factory::BoxedSolver, String> {
    let spec = glassbox::control::factory::SolverSpec {
        ipopt_tol,
        ..glassbox::control::factory::SolverSpec::parse(name, qp).map_err(args::user_error)?
    };
    spec.build(ocp).map_err(args::user_error)
}

/// Writes a file atomically (a temporary file beside it, then a rename: a reader never sees half
/// a file), creating its folder; the error names the path.
pub fn write_file(path: &std::path::Path, contents: &str) -> CmdResult {
    glassbox::util::fs::write_atomic(path, contents.as_bytes()).map_err(|e| e.to_string())
}
