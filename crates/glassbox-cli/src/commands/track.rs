//! `glassbox track info|plot|line`.

use crate::args::user_error;
use crate::{json_text, print_json, write_file, CmdResult};
use glassbox::track::raceline::{EnvelopeKind, RacingLine, RacingLineSettings, FORMAT_VERSION};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Regime};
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
    /// The offline racing line of a car at a regime: the path and speed profile of the fastest
    /// lap of its point-mass envelope (docs/racing.md, "The racing line"). Writes line.csv,
    /// line.json and line.svg into --out.
    Line(LineArgs),
}

#[derive(clap::Args)]
pub struct LineArgs {
    /// As for `track info`.
    #[arg(long, default_value = "builtin")]
    track: String,
    /// Parameter set: orca, orca-dd or f1tenth.
    #[arg(long, default_value = "orca")]
    car: String,
    /// Scale the track (default: 4.3 for f1tenth, 1 otherwise).
    #[arg(long)]
    track_scale: Option<f64>,
    /// Width of the track in m, for a track whose files give none.
    #[arg(long)]
    track_width: Option<f64>,
    /// The regime the line is planned for, `mu=0.5,mass=1.2,drag=1.4` (any subset).
    #[arg(long, default_value = "mu=1")]
    regime: String,
    /// Distance kept from each border, m (default: the racer's, 0.05 m on a 1:43 track).
    #[arg(long)]
    margin: Option<f64>,
    /// Share of the tyres' peak lateral force the line may use.
    #[arg(long, default_value_t = RacingLineSettings::default().friction_use)]
    friction_use: f64,
    /// Wavelength, m, that the smoother of the reference line halves (default: 0.1 m on a 1:43
    /// track; 0: none).
    #[arg(long)]
    smoothing: Option<f64>,
    /// Weight of the path's length against its curvature in the first stage, 1/m^2.
    #[arg(long, default_value_t = RacingLineSettings::default().length_weight)]
    length_weight: f64,
    /// Share of the tyres' circle braking may use beside the drivetrain, in [0, 1].
    #[arg(long, default_value_t = RacingLineSettings::default().tyre_braking)]
    tyre_braking: f64,
    /// The point mass's envelope: car (the single-track model's drivetrain and tyres) or
    /// friction-circle (BayesRace's `|a| <= mu g`, to compare with its line).
    #[arg(long, default_value = "car")]
    envelope: String,
    /// Points the centre line is resampled at.
    #[arg(long, default_value_t = RacingLineSettings::default().points)]
    points: usize,
    /// Control points of the line's offset (a periodic cubic B-spline), at most --points.
    #[arg(long, default_value_t = RacingLineSettings::default().knots)]
    knots: usize,
    /// Control points the minimum-time stage starts with (doubled up to --knots).
    #[arg(long, default_value_t = RacingLineSettings::default().coarsest_knots)]
    coarsest_knots: usize,
    /// Most iterations of the minimum-time stage, per level.
    #[arg(long, default_value_t = RacingLineSettings::default().max_iterations)]
    max_iterations: usize,
    /// Output folder (line.csv, line.json, line.svg).
    #[arg(long)]
    out: PathBuf,
    /// Print line.json's content on stdout instead of the summary.
    #[arg(long)]
    json: bool,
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
        Command::Line(a) => line(a),
    }
}

/// `track line`: plans, then writes the three files (nothing if planning fails).
fn line(a: LineArgs) -> CmdResult {
    let car = CarParams::by_name(&a.car).map_err(|e| format!("--car: {}", user_error(e)))?;
    let regime = Regime::parse(&a.regime).map_err(|e| format!("--regime: {e}"))?;
    let mut track = Track::load_for(&a.track, &car, a.track_scale).map_err(user_error)?;
    if let Some(w) = a.track_width {
        track = track.with_uniform_width(w).map_err(user_error)?;
    }
    let envelope = match a.envelope.as_str() {
        "car" => EnvelopeKind::Car,
        "friction-circle" => EnvelopeKind::FrictionCircle,
        other => return Err(format!("--envelope {other}: expected car or friction-circle")),
    };
    let defaults = RacingLineSettings::for_car(&car);
    let settings = RacingLineSettings {
        points: a.points,
        knots: a.knots,
        coarsest_knots: a.coarsest_knots,
        tyre_braking: a.tyre_braking,
        length_weight: a.length_weight,
        envelope,
        friction_use: a.friction_use,
        max_iterations: a.max_iterations,
        margin: a.margin.unwrap_or(defaults.margin),
        smoothing: a.smoothing.unwrap_or(defaults.smoothing),
        ..defaults
    };
    let started = std::time::Instant::now();
    let line = RacingLine::plan(&track, &car, &regime, &settings).map_err(user_error)?;
    let seconds = started.elapsed().as_secs_f64();
    let record = serde_json::json!({
        "version": FORMAT_VERSION,
        "track": track.name(),
        "track_source": a.track,
        "track_length_m": track.length(),
        "track_width_m": track.width(),
        "car": car.name,
        "regime": regime,
        "settings": settings,
        "info": line.info,
    });
    let csv = glassbox::track::line_file::csv_text(&line);
    let title = format!(
        "{} on {}: racing line {:.3} s (centre line {:.3} s)",
        car.name,
        track.name(),
        line.info.lap_time_s,
        line.info.centre_lap_time_s
    );
    let svg = crate::render::report::line_figure(&track, &line, &title);
    write_file(&a.out.join("line.csv"), &csv)?;
    write_file(&a.out.join("line.json"), &json_text(&record)?)?;
    write_file(&a.out.join("line.svg"), &svg)?;
    if a.json {
        return print_json(&record);
    }
    let i = &line.info;
    println!(
        "racing line: {:.3} s a lap ({:.2} m, {:.2}-{:.2} m/s); centre line {:.3} s, minimum curvature {:.3} s",
        i.lap_time_s, i.length_m, i.min_speed_mps, i.top_speed_mps, i.centre_lap_time_s, i.min_curvature_lap_time_s
    );
    if i.status != glassbox::track::raceline::LineStatus::Converged {
        eprintln!(
            "warning: the minimum-time stage stopped after {} iterations (--max-iterations) before it converged",
            i.iterations
        );
    }
    eprintln!("wrote {}/line.csv, line.json, line.svg in {seconds:.1} s", a.out.display());
    Ok(())
}
