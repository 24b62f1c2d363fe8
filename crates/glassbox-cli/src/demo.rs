//! `glassbox demo`: the default job on built-in data: the physics NMPC drives the orca car one
//! lap of the built-in circuit, and the report goes to `out/demo`.

use crate::{simulate, CmdResult};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// sqp or rti.
    #[arg(long, default_value = "rti")]
    solver: String,
    /// QP backend: riccati or clarabel.
    #[arg(long, default_value = "riccati")]
    qp: String,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> CmdResult {
    simulate::run(simulate::Args {
        car: "orca".into(),
        track: "builtin".into(),
        track_scale: 1.0,
        controller: "physics".into(),
        solver: a.solver,
        qp: a.qp,
        duration: 14.0,
        regime: String::new(),
        v_ref: 1.5,
        integrator: "rkf45".into(),
        out: a.out,
        json: a.json,
    })
}
