//! Reading tracks from files. Every error names the file and the line and field (1-based).

use super::Track;
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Fewest centre points a track may have.
const MIN_POINTS: usize = 4;

/// A centre line whose last point lies farther from its first than this many times the widest
/// spacing of its other points is open (unless the file repeats its first point at the end).
const OPEN_RATIO: f64 = 4.0;

pub(super) fn load(path: &Path) -> Result<Track> {
    if path.is_dir() {
        let centre = find_centre_file(path)?;
        return load_ethz(&centre);
    }
    if !path.exists() {
        return Err(Error::invalid(
            path,
            "no such file or folder (give a folder, a *_center.txt, a .csv, or `builtin`)",
        ));
    }
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if name.ends_with("_center.txt") {
        load_ethz(path)
    } else if name.ends_with(".csv") {
        load_csv(path)
    } else {
        Err(Error::invalid(path, "unknown track format (expected a folder, a *_center.txt or a .csv file)"))
    }
}

fn find_centre_file(dir: &Path) -> Result<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.ends_with("_center.txt")))
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(Error::invalid(dir, "no <name>_center.txt in this folder")),
        _ => Err(Error::invalid(
            dir,
            format!(
                "several centre files, name one of them: {}",
                found.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
            ),
        )),
    }
}

/// ETHZ format: two comma-separated lines, the x and then the y values.
fn load_ethz(centre_path: &Path) -> Result<Track> {
    let centre = validate(centre_path, read_two_lines(centre_path)?, false)?;
    let stem = centre_path.file_name().and_then(|n| n.to_str()).unwrap_or("").trim_end_matches("_center.txt");
    let name = stem.to_string();
    let sibling = |suffix: &str| centre_path.with_file_name(format!("{stem}_{suffix}.txt"));
    let (inner, outer) = (sibling("inner"), sibling("outer"));
    // one border without the other is a broken track folder, not a track without borders
    for (have, missing) in [(&inner, &outer), (&outer, &inner)] {
        if have.exists() && !missing.exists() {
            return Err(Error::invalid(
                missing,
                format!(
                    "missing (or unreadable), while {} exists: a track needs both borders or none",
                    have.display()
                ),
            ));
        }
    }
    let borders = if inner.exists() && outer.exists() {
        let mut b = Vec::new();
        for p in [&inner, &outer] {
            let pts = read_two_lines(p)?;
            if pts.len() != centre.len() {
                return Err(Error::invalid(
                    p,
                    format!(
                        "has {} points, the centre line {} has {}",
                        pts.len(),
                        centre_path.display(),
                        centre.len()
                    ),
                ));
            }
            b.push(pts);
        }
        let outer = b.pop().unwrap_or_default();
        let inner = b.pop().unwrap_or_default();
        Some([inner, outer])
    } else {
        None
    };
    simple(centre_path, Track::from_parts(name, centre, borders))
}

/// The track if it is a simple loop ([`Track::crossing`]), else the error naming `path`.
fn simple(path: &Path, track: Track) -> Result<Track> {
    match track.crossing() {
        None => Ok(track),
        Some(c) => Err(Error::invalid(path, c)),
    }
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

fn parse_field(path: &Path, line: usize, field: usize, text: &str) -> Result<f64> {
    let t = text.trim();
    let v: f64 = t.parse().map_err(|_| Error::parse(path, line, field, format!("`{t}` is not a number")))?;
    if !v.is_finite() {
        return Err(Error::parse(path, line, field, format!("`{t}` is not finite")));
    }
    Ok(v)
}

/// The records of a comma-separated file (the `csv` crate; blank and `#` lines skipped).
fn read_records(path: &Path) -> Result<Vec<(usize, Vec<String>)>> {
    let text = read_text(path)?;
    crate::util::table::records(&text).map_err(|(line, m)| Error::parse(path, line, 1, m))
}

fn read_two_lines(path: &Path) -> Result<Vec<[f64; 2]>> {
    let lines = read_records(path)?;
    if lines.len() != 2 {
        return Err(Error::invalid(
            path,
            format!("expected 2 lines (x values, then y values), found {}", lines.len()),
        ));
    }
    let mut rows = Vec::with_capacity(2);
    for (ln, fields) in &lines {
        let vals = fields
            .iter()
            .enumerate()
            .map(|(j, f)| parse_field(path, *ln, j + 1, f))
            .collect::<Result<Vec<f64>>>()?;
        rows.push((*ln, vals));
    }
    if rows[0].1.len() != rows[1].1.len() {
        return Err(Error::parse(
            path,
            rows[1].0,
            rows[1].1.len().min(rows[0].1.len()) + 1,
            format!(
                "line {} has {} values, line {} has {}",
                rows[1].0,
                rows[1].1.len(),
                rows[0].0,
                rows[0].1.len()
            ),
        ));
    }
    Ok(rows[0].1.iter().zip(&rows[1].1).map(|(&x, &y)| [x, y]).collect())
}

/// CSV of `x,y` or `x,y,width` rows, with an optional header line.
fn load_csv(path: &Path) -> Result<Track> {
    let mut pts = Vec::new();
    let mut widths = Vec::new();
    let mut ncols = None;
    for (ln, fields) in read_records(path)? {
        if ncols.is_none() && fields[0].parse::<f64>().is_err() {
            let header: Vec<String> = fields.iter().map(|f| f.to_lowercase()).collect();
            if header != ["x", "y"] && header != ["x", "y", "width"] {
                return Err(Error::parse(
                    path,
                    ln,
                    1,
                    format!("header `{}` is not `x,y` or `x,y,width`", fields.join(",")),
                ));
            }
            ncols = Some(header.len());
            continue;
        }
        let n = *ncols.get_or_insert(fields.len());
        if fields.len() != n || !(2..=3).contains(&n) {
            return Err(Error::parse(
                path,
                ln,
                fields.len().min(n) + 1,
                format!("row has {} fields, expected {} (x,y or x,y,width)", fields.len(), n.clamp(2, 3)),
            ));
        }
        let x = parse_field(path, ln, 1, &fields[0])?;
        let y = parse_field(path, ln, 2, &fields[1])?;
        pts.push([x, y]);
        if n == 3 {
            let w = parse_field(path, ln, 3, &fields[2])?;
            if w <= 0.0 {
                return Err(Error::parse(path, ln, 3, format!("width {w} must be positive")));
            }
            widths.push(w);
        }
    }
    let had_closing_copy = pts.len() >= 2 && pts.first() == pts.last();
    let pts = validate(path, pts, true)?;
    if had_closing_copy {
        widths.pop();
    }
    let name = path.file_stem().and_then(|n| n.to_str()).unwrap_or("track").to_string();
    let track = if widths.is_empty() {
        Track::from_parts(name, pts, None)
    } else {
        let t = Track::with_width(name, pts, &widths);
        if let Some(why) = t.too_wide(&widths) {
            return Err(Error::invalid(path, why));
        }
        t
    };
    simple(path, track)
}

/// Checks the point count, that no point repeats its predecessor, that the line encloses area and
/// that it is closed ([`OPEN_RATIO`]). A last point that copies the first (an explicitly closed
/// loop) is dropped. `rows` says whether positions are reported as
/// lines (CSV) or as fields (ETHZ, one point per field).
fn validate(path: &Path, mut pts: Vec<[f64; 2]>, rows: bool) -> Result<Vec<[f64; 2]>> {
    let closed_explicitly = pts.len() >= 2 && pts.first() == pts.last();
    if closed_explicitly {
        pts.pop();
    }
    if pts.len() < MIN_POINTS {
        return Err(Error::invalid(
            path,
            format!("{} points, a track needs at least {MIN_POINTS}", pts.len()),
        ));
    }
    for i in 1..pts.len() {
        if pts[i] == pts[i - 1] {
            let msg = format!("point {} repeats point {} ({}, {})", i + 1, i, pts[i][0], pts[i][1]);
            // positions: CSV rows are not known after filtering, so name the point; ETHZ: field i+1
            return Err(if rows { Error::invalid(path, msg) } else { Error::parse(path, 1, i + 1, msg) });
        }
    }
    // a closed curve that encloses (almost) no area doubles back on itself: no track
    let n = pts.len();
    let (mut area2, mut perimeter) = (0.0, 0.0);
    for i in 0..n {
        let (p, q) = (pts[i], pts[(i + 1) % n]);
        area2 += p[0] * q[1] - q[0] * p[1];
        perimeter += (q[0] - p[0]).hypot(q[1] - p[1]);
    }
    let enclosed = 0.5 * area2.abs() > 1e-4 * perimeter * perimeter;
    if !enclosed {
        return Err(Error::invalid(
            path,
            format!(
                "degenerate centre line: it encloses an area of {:.3e} m^2 for a length of {perimeter:.3} m \
                 (it doubles back on itself or is not finite)",
                0.5 * area2.abs()
            ),
        ));
    }
    // an open line (a lap cut short, a file of one stretch) would be closed by the periodic spline
    // with a straight it does not have: refused unless the file closes it itself
    if !closed_explicitly {
        let widest = pts.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).fold(0.0, f64::max);
        let (first, last) = (pts[0], pts[n - 1]);
        let closing = (first[0] - last[0]).hypot(first[1] - last[1]);
        if closing > OPEN_RATIO * widest {
            return Err(Error::invalid(
                path,
                format!(
                    "the centre line is open: its last point ({}, {}) is {closing:.3} m from its first, {:.1} times the widest spacing of the others ({widest:.3} m); a track is a closed loop (if it is meant to close with that straight, end the file with its first point again)",
                    last[0],
                    last[1],
                    closing / widest
                ),
            ));
        }
    }
    Ok(pts)
}
