//! `glassbox demo`: the default job on built-in data.

use crate::{write_file, CmdResult};
use glassbox::svg;
use glassbox::track::Track;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
}

pub fn run(a: Args) -> CmdResult {
    let t = Track::builtin();
    let info = t.info();
    let json = serde_json::to_string_pretty(&info).map_err(|e| e.to_string())?;
    write_file(&a.out.join("track.json"), &json)?;
    write_file(&a.out.join("track.svg"), &svg::track_figure(&t, &[], "built-in circuit", 800.0))?;
    println!("{json}");
    eprintln!("wrote {}/track.json and track.svg", a.out.display());
    Ok(())
}
