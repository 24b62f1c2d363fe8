//! Minimal SVG figures, written as strings (no system fonts or plotting stack needed).

use crate::track::Track;
use std::fmt::Write;

/// A polyline to draw in world coordinates.
pub struct Polyline<'a> {
    pub points: &'a [[f64; 2]],
    pub closed: bool,
    pub stroke: &'a str,
    /// Stroke width in pixels.
    pub width: f64,
}

/// Draws the track (centre line dashed, borders solid) and extra polylines, equal axis scaling,
/// with a title. `size` is the longer side in pixels.
pub fn track_figure(track: &Track, extra: &[Polyline<'_>], title: &str, size: f64) -> String {
    let n = 8 * track.points().len();
    let centre: Vec<[f64; 2]> =
        (0..n).map(|k| track.position(track.length() * k as f64 / n as f64)).collect();
    let mut lines = vec![Polyline { points: &centre, closed: true, stroke: "#999", width: 1.0 }];
    if let Some([a, b]) = track.borders() {
        lines.push(Polyline { points: a, closed: true, stroke: "#222", width: 1.5 });
        lines.push(Polyline { points: b, closed: true, stroke: "#222", width: 1.5 });
    }
    // a red stroke from the start line in the driving direction
    let marker = [track.position(0.0), track.position(0.15 * track.length().min(2.0))];
    lines.push(Polyline { points: &marker, closed: false, stroke: "#d62728", width: 3.0 });
    figure(&lines, extra, title, size)
}

/// Draws polylines with equal axis scaling into an SVG document.
pub fn figure(base: &[Polyline<'_>], extra: &[Polyline<'_>], title: &str, size: f64) -> String {
    let all: Vec<&Polyline> = base.iter().chain(extra).collect();
    let (mut x0, mut y0, mut x1, mut y1) =
        (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for l in &all {
        for p in l.points.iter().filter(|p| p[0].is_finite() && p[1].is_finite()) {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            y0 = y0.min(p[1]);
            y1 = y1.max(p[1]);
        }
    }
    if !x0.is_finite() {
        (x0, y0, x1, y1) = (0.0, 0.0, 1.0, 1.0);
    }
    let margin = 20.0;
    let top = 30.0;
    let span = (x1 - x0).max(y1 - y0).max(1e-9);
    let scale = (size - 2.0 * margin) / span;
    let (w, h) = ((x1 - x0) * scale + 2.0 * margin, (y1 - y0) * scale + 2.0 * margin + top);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.1} {h:.1}">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{margin}" y="20" font-family="sans-serif" font-size="14">{}</text>"#,
        escape(title)
    );
    for l in &all {
        let mut d = String::new();
        for p in l.points.iter().filter(|p| p[0].is_finite() && p[1].is_finite()) {
            let px = margin + (p[0] - x0) * scale;
            let py = top + margin + (y1 - p[1]) * scale;
            let _ = write!(d, "{}{px:.2},{py:.2}", if d.is_empty() { "M" } else { " L" });
        }
        if l.closed {
            d.push_str(" Z");
        }
        let _ = writeln!(
            s,
            r#"<path d="{d}" fill="none" stroke="{}" stroke-width="{}" stroke-linejoin="round"/>"#,
            l.stroke, l.width
        );
    }
    s.push_str("</svg>\n");
    s
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
