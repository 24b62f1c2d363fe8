//! `glassbox track info|plot`.

use crate::{print_json, write_file, CmdResult};
use glassbox::track::Track;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Length, width, tightest radius and direction of a track.
    Info {
        /// A folder with `<name>_center.txt` (ETHZ format), such a file, a CSV `x,y[,width]`, or `builtin`.
        #[arg(long, default_value = "builtin")]
        track: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Draw the centre line and borders as SVG.
    Plot {
        /// As for `track info`.
        #[arg(long, default_value = "builtin")]
        track: String,
        /// Output SVG file.
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run(cmd: Command) -> CmdResult {
    match cmd {
        Command::Info { track, json } => {
            let t = Track::load(&track).map_err(crate::args::user_error)?;
            let info = t.info();
            if json {
                print_json(&info)
            } else {
                println!("track      {}", info.name);
                println!("points     {}", info.points);
                println!("length     {:.3} m", info.length_m);
                match info.width_m {
                    Some(w) => println!("width      {w:.3} m"),
                    None => println!("width      unknown (no borders)"),
                }
                println!("min radius {:.3} m", info.min_radius_m);
                println!(
                    "direction  {}",
                    serde_json::to_value(info.direction).unwrap_or_default().as_str().unwrap_or("")
                );
                Ok(())
            }
        }
        Command::Plot { track, out } => {
            if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg")) {
                return Err(format!("--out {}: the figure is SVG; name the file *.svg", out.display()));
            }
            let t = Track::load(&track).map_err(crate::args::user_error)?;
            let title = format!("{}: {:.2} m", t.name(), t.length());
            write_file(&out, &crate::render::report::track_figure(&t, &title))?;
            eprintln!("wrote {}", out.display());
            Ok(())
        }
    }
}
