//! The racing line's files, as `glassbox track line` writes them and a race reads them back:
//! `line.csv` (one row per point: `s,x,y,psi,kappa,v,t,offset`) and `line.json` (the format's
//! version, the track, car and regime it was planned for, its settings and figures).
//!
//! Reading checks that the line belongs to the track it is used on, since a line from another
//! track (or the same track at another scale) would drive the car off it: the recorded track
//! length must agree within 0.5%, and every point must lie within the track's half-width of its
//! centre line. Every error names the file, and the row or field.

use super::raceline::{LineInfo, LinePoint, RacingLine, RacingLineSettings, FORMAT_VERSION};
use super::Track;
use crate::vehicle::Regime;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The header of `line.csv`.
pub const CSV_HEADER: &str = "s,x,y,psi,kappa,v,t,offset";

/// How far the recorded track length may be from the track's, relative.
const LENGTH_TOLERANCE: f64 = 5e-3;

/// The fewest points a line file may hold.
const MIN_POINTS: usize = 10;

/// `line.json`: what the line was planned for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LineRecord {
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// The track's name.
    pub track: String,
    /// The track as given to `track line`.
    pub track_source: String,
    /// Its centre line's length, m.
    pub track_length_m: f64,
    /// Its width, m (`null`: none given).
    pub track_width_m: Option<f64>,
    /// The car.
    pub car: String,
    /// The regime the line was planned at.
    pub regime: Regime,
    /// The planner's settings.
    pub settings: RacingLineSettings,
    /// The planner's figures.
    pub info: LineInfo,
}

/// `line.csv`'s text for `line`.
pub fn csv_text(line: &RacingLine) -> String {
    let mut csv = format!("{CSV_HEADER}\n");
    for p in &line.points {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            p.s, p.x, p.y, p.psi, p.kappa, p.v, p.t, p.offset
        ));
    }
    csv
}

/// Reads the line in `dir` (`line.json` and `line.csv`) and checks it against `track` and the
/// car named `car`.
pub fn read(dir: &Path, track: &Track, car: &str) -> crate::Result<(RacingLine, LineRecord)> {
    let json_path = dir.join("line.json");
    let text = std::fs::read_to_string(&json_path).map_err(|e| crate::Error::io(&json_path, e))?;
    let invalid = |path: &PathBuf, message: String| crate::Error::Invalid { path: path.clone(), message };
    let version: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| invalid(&json_path, format!("not JSON: {e}")))?;
    match version.get("version").and_then(|v| v.as_u64()) {
        Some(v) if v == u64::from(FORMAT_VERSION) => {}
        other => {
            return Err(invalid(
                &json_path,
                format!(
                    "version = {}: expected {FORMAT_VERSION} (written by `glassbox track line`)",
                    other.map_or("missing".to_string(), |v| v.to_string())
                ),
            ))
        }
    }
    let record: LineRecord = serde_json::from_str(&text).map_err(|e| invalid(&json_path, e.to_string()))?;
    if record.car != car {
        return Err(invalid(
            &json_path,
            format!(
                "car = {}: the line was planned for another car than this run's {car} (`track line --car {car}`)",
                record.car
            ),
        ));
    }
    let length = track.length();
    if !(record.track_length_m.is_finite()
        && (record.track_length_m - length).abs() <= LENGTH_TOLERANCE * length)
    {
        return Err(invalid(
            &json_path,
            format!(
                "track_length_m = {}: the line was planned on a track of that length ({}), this one ({}) is {length:.3} m: a line file that does not match the track",
                record.track_length_m,
                record.track,
                track.name()
            ),
        ));
    }
    let csv_path = dir.join("line.csv");
    let text = std::fs::read_to_string(&csv_path).map_err(|e| crate::Error::io(&csv_path, e))?;
    let parse = |line: usize, field: usize, message: String| crate::Error::Parse {
        path: csv_path.clone(),
        line,
        field,
        message,
    };
    let mut rows = text.lines();
    match rows.next() {
        Some(h) if h.trim() == CSV_HEADER => {}
        h => return Err(parse(1, 1, format!("header {:?}: expected `{CSV_HEADER}`", h.unwrap_or("")))),
    }
    let half = track.width().map(|w| 0.5 * w);
    let mut points: Vec<LinePoint> = Vec::new();
    let mut guess: Option<f64> = None;
    // progress along the track's centre line, wrapped: a line of this track goes round it once
    let mut progress = 0.0;
    for (i, row) in rows.enumerate().filter(|(_, r)| !r.trim().is_empty()) {
        let n = i + 2;
        let v: Vec<&str> = row.split(',').collect();
        if v.len() != 8 {
            return Err(parse(n, 1, format!("{} fields: expected 8 ({CSV_HEADER})", v.len())));
        }
        let mut f = [0.0; 8];
        for (j, (s, out)) in v.iter().zip(&mut f).enumerate() {
            *out = s
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| parse(n, j + 1, format!("{s:?}: expected a finite number")))?;
        }
        let p =
            LinePoint { s: f[0], x: f[1], y: f[2], psi: f[3], kappa: f[4], v: f[5], t: f[6], offset: f[7] };
        if let Some(prev) = points.last() {
            if p.s <= prev.s || p.t < prev.t {
                return Err(parse(
                    n,
                    1,
                    format!("s = {}, t = {}: expected both to grow along the line", p.s, p.t),
                ));
            }
        }
        if p.v <= 0.0 {
            return Err(parse(n, 6, format!("v = {}: expected a positive speed", p.v)));
        }
        let pr = track.project([p.x, p.y], guess);
        if let Some(g) = guess {
            progress += track.arc_step(g, pr.s);
        }
        guess = Some(pr.s);
        if let Some(h) = half {
            if pr.lateral.abs() > h + 1e-3 {
                return Err(parse(
                    n,
                    2,
                    format!(
                        "point ({}, {}) lies {:.3} m from the centre line of {}, whose half-width is {h:.3} m: a line file that does not match the track",
                        p.x,
                        p.y,
                        pr.lateral.abs(),
                        track.name()
                    ),
                ));
            }
        }
        points.push(p);
    }
    if points.len() < MIN_POINTS {
        return Err(parse(
            points.len() + 2,
            1,
            format!("{} points: expected at least {MIN_POINTS}", points.len()),
        ));
    }
    // the gap from the last point back to the first closes the lap
    let gap = length / points.len() as f64;
    if (progress + gap - length).abs() > 0.05 * length {
        return Err(invalid(
            &csv_path,
            format!(
                "the points go {progress:.2} m along {}'s centre line, not once round its {length:.2} m: a line file that does not match the track",
                track.name()
            ),
        ));
    }
    Ok((RacingLine { points, info: record.info.clone() }, record))
}

/// Sectors a lap is cut into for [`LineComparison`].
pub const SECTORS: usize = 8;

/// A drive against its racing line: each full lap beside the line's lap time, and where the
/// last full lap lost time, sector by sector (eighths of the centre line's length, from where
/// the car started, as its laps are counted).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LineComparison {
    /// The line's lap time, s.
    pub line_lap_s: f64,
    /// The regime the line was planned at.
    pub line_regime: Regime,
    /// Each full lap's time minus the line's, s.
    pub lap_gaps_s: Vec<f64>,
    /// The last full lap, sector by sector.
    pub sectors: Vec<SectorTime>,
}

/// One sector of [`LineComparison`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SectorTime {
    /// Where it starts on the centre line, m (the sectors run from the car's start).
    pub from_m: f64,
    /// Its end, m.
    pub to_m: f64,
    /// The line's time through it, s.
    pub line_s: f64,
    /// The car's, s.
    pub driven_s: f64,
}

impl LineComparison {
    /// Compares the drive `(t, position)` on `track`, whose full laps took `laps` s (the run's
    /// lap times, from the start line), with `line`. `None` without a full lap.
    pub fn of(
        line: &RacingLine,
        regime: Regime,
        track: &Track,
        t: &[f64],
        position: &[[f64; 2]],
        laps: &[f64],
    ) -> Option<Self> {
        if laps.is_empty() || t.len() != position.len() || t.len() < 2 {
            return None;
        }
        let length = track.length();
        // the car's unwrapped progress along the centre line
        let progress: Vec<f64> = track.project_path(position.iter().copied()).iter().map(|p| p.s).collect();
        // the time the car first reaches unwrapped progress `target` (interpolated)
        let reach = |target: f64| -> Option<f64> {
            let k = progress.iter().position(|&q| q >= target)?;
            if k == 0 {
                return Some(t[0]);
            }
            let (q0, q1) = (progress[k - 1], progress[k]);
            let f = if q1 > q0 { (target - q0) / (q1 - q0) } else { 1.0 };
            Some(t[k - 1] + f * (t[k] - t[k - 1]))
        };
        // the line's time at arc length s (its points' s, wrapped to the lap)
        let pts = &line.points;
        let first = pts[0].s;
        let line_t = |s: f64| -> f64 {
            let s = first + (s - first).rem_euclid(length);
            match pts.iter().position(|p| p.s >= s) {
                Some(0) => 0.0,
                Some(k) => {
                    let (a, b) = (&pts[k - 1], &pts[k]);
                    a.t + (s - a.s) / (b.s - a.s) * (b.t - a.t)
                }
                None => {
                    let last = pts[pts.len() - 1];
                    let f = (s - last.s) / (first + length - last.s);
                    last.t + f * (line.info.lap_time_s - last.t)
                }
            }
        };
        let lap_gaps_s = laps.iter().map(|l| l - line.info.lap_time_s).collect();
        // the laps count from where the car started (progress p0): the last full one spans
        // p0 + (n - 1) L .. p0 + n L
        let p0 = progress[0];
        let lap0 = p0 + (laps.len() - 1) as f64 * length;
        let sector = length / SECTORS as f64;
        let lap_time = line.info.lap_time_s;
        let mut sectors = Vec::with_capacity(SECTORS);
        for i in 0..SECTORS {
            let (a, b) = (i as f64 * sector, (i + 1) as f64 * sector);
            let driven_s = reach(lap0 + b)? - reach(lap0 + a)?;
            let line_s = (line_t(p0 + b) - line_t(p0 + a)).rem_euclid(lap_time);
            sectors.push(SectorTime {
                from_m: (p0 + a).rem_euclid(length),
                to_m: (p0 + b).rem_euclid(length),
                line_s,
                driven_s,
            });
        }
        Some(LineComparison { line_lap_s: line.info.lap_time_s, line_regime: regime, lap_gaps_s, sectors })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::raceline::LineStatus;

    /// A "line" on the built-in track's centre line at a constant speed.
    fn centre_line(track: &Track, n: usize, v: f64) -> RacingLine {
        let length = track.length();
        let points = (0..n)
            .map(|i| {
                let s = length * i as f64 / n as f64;
                let p = track.position(s);
                LinePoint { s, x: p[0], y: p[1], psi: 0.0, kappa: 0.0, v, t: s / v, offset: 0.0 }
            })
            .collect();
        let info = LineInfo {
            lap_time_s: length / v,
            centre_lap_time_s: length / v,
            min_curvature_lap_time_s: length / v,
            length_m: length,
            top_speed_mps: v,
            min_speed_mps: v,
            a_lat_mps2: 1.0,
            max_curvature: 0.0,
            steer_curvature_limit: None,
            iterations: 0,
            status: LineStatus::Converged,
        };
        RacingLine { points, info }
    }

    /// A drive along the line at its own speed loses nothing in any sector; one at a slower
    /// speed loses what the speeds say, from wherever it starts. Several sizes and starts.
    #[test]
    fn a_drive_at_the_lines_speed_matches_it_sector_by_sector() {
        let track = Track::builtin();
        let length = track.length();
        for (n, v, drive_v, start) in [(200, 2.0, 2.0, 0.0), (400, 2.0, 1.6, 3.7), (90, 3.0, 2.5, 11.0)] {
            let line = centre_line(&track, n, v);
            let ts = 0.02;
            let steps = (2.5 * length / drive_v / ts) as usize;
            let t: Vec<f64> = (0..steps).map(|k| k as f64 * ts).collect();
            let xy: Vec<[f64; 2]> =
                t.iter().map(|t| track.position((start + drive_v * t).rem_euclid(length))).collect();
            let lap = length / drive_v;
            let c = LineComparison::of(&line, Regime::NOMINAL, &track, &t, &xy, &[lap, lap]).unwrap();
            assert_eq!(c.sectors.len(), SECTORS);
            for g in &c.lap_gaps_s {
                assert!((g - (lap - length / v)).abs() < 1e-12, "{g}");
            }
            let (mut driven, mut planned) = (0.0, 0.0);
            for s in &c.sectors {
                let want = (s.to_m - s.from_m).rem_euclid(length);
                // the projection of a point of the centre line is the point itself, to the
                // spline's accuracy
                assert!((s.driven_s - want / drive_v).abs() < 2e-3, "n {n}: {s:?}");
                assert!((s.line_s - want / v).abs() < 2e-3, "n {n}: {s:?}");
                driven += s.driven_s;
                planned += s.line_s;
            }
            assert!(
                (driven - lap).abs() < 5e-3 && (planned - line.info.lap_time_s).abs() < 1e-9,
                "{driven} {planned}"
            );
            assert!((c.sectors[0].from_m - start).abs() < 1e-2, "{:?}", c.sectors[0]);
        }
        // without a full lap there is nothing to compare
        let line = centre_line(&track, 100, 2.0);
        assert!(
            LineComparison::of(&line, Regime::NOMINAL, &track, &[0.0, 0.02], &[[0.0; 2]; 2], &[]).is_none()
        );
    }
}
