//! Whether a track is a simple loop: its centre line and each border never cross themselves, and
//! the borders never cross each other. A figure-eight whose lobes differ encloses area (so the
//! area test of the readers passes it), and a width larger than a turn's radius folds the inner
//! border over itself; either makes "on the track" and the arc length ambiguous.
//!
//! A border point on the other side of the centre line than its border has folded over (a width
//! beyond every radius turns the inner border inside out without a crossing). The test is the exact orientation test on every pair of non-adjacent segments of the closed
//! polylines (O(n^2) with a bounding-box reject), run once when
//! a track is built.

use super::Track;

/// Twice the signed area of the triangle `a b c`.
fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether segments `p q` and `r s` cross at a point interior to both (touching ends do not count:
/// neighbouring segments share one).
fn cross(p: [f64; 2], q: [f64; 2], r: [f64; 2], s: [f64; 2]) -> bool {
    if p[0].max(q[0]) < r[0].min(s[0])
        || r[0].max(s[0]) < p[0].min(q[0])
        || p[1].max(q[1]) < r[1].min(s[1])
        || r[1].max(s[1]) < p[1].min(q[1])
    {
        return false;
    }
    let (d1, d2) = (orient(p, q, r), orient(p, q, s));
    let (d3, d4) = (orient(r, s, p), orient(r, s, q));
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

/// Segments of one polyline fewer than this many points apart are not tested against each other:
/// an offset border makes a cusp of a few points at a turn as tight as the half-width (the ETHZ
/// centre line at its own 0.37 m makes one at its tightest turn, 0.199 m), which
/// [`Track::too_wide`] judges by the radius instead.
const LOCAL: usize = 4;

/// The first pair `(i, j)`, `i < j`, of segments `a[i] a[i+1]` and `b[j] b[j+1]` (indices modulo
/// the length, both polylines closed) that cross; `same` skips a polyline's pairs of segments
/// fewer than [`LOCAL`] points apart.
fn first_crossing(a: &[[f64; 2]], b: &[[f64; 2]], same: bool) -> Option<(usize, usize)> {
    let (n, m) = (a.len(), b.len());
    for i in 0..n {
        let (p, q) = (a[i], a[(i + 1) % n]);
        let from = if same { i + 1 } else { 0 };
        for j in from..m {
            if same && (j - i).min(n + i - j) < LOCAL {
                continue;
            }
            if cross(p, q, b[j], b[(j + 1) % m]) {
                return Some((i, j));
            }
        }
    }
    None
}

impl Track {
    /// `None` when half of the widest of `widths` (m) is within the tightest radius of the centre
    /// line ([`Track::min_radius`]); otherwise a sentence naming both: a border offset by more
    /// than a turn's radius folds over inside it.
    pub(super) fn too_wide(&self, widths: &[f64]) -> Option<String> {
        let half = 0.5 * widths.iter().copied().fold(0.0, f64::max);
        let r = self.min_radius();
        (half >= r).then(|| {
            format!(
                "half the width ({half:.3} m) is more than the tightest radius of the centre line ({r:.3} m): the inner border would fold over there; the track is wider there than its turn's radius allows"
            )
        })
    }

    /// `None` for a simple loop; otherwise which line crosses which, between which points
    /// (1-based, as in the files) and where, e.g. "the left border crosses itself between points
    /// 3-4 and 9-10, near (0.512, 0.250) m".
    pub fn crossing(&self) -> Option<String> {
        let near = |p: [f64; 2]| format!("near ({:.3}, {:.3}) m", p[0], p[1]);
        let seg = |i: usize, n: usize| format!("{}-{}", i + 1, (i + 1) % n + 1);
        let n = self.points.len();
        if let Some((i, j)) = first_crossing(&self.points, &self.points, true) {
            return Some(format!(
                "the centre line crosses itself between points {} and {}, {}: a track is a simple loop (no figure-eight)",
                seg(i, n),
                seg(j, n),
                near(self.points[i])
            ));
        }
        let [left, right] = self.borders.as_ref()?;
        let names = ["left border", "right border"];
        for (line, name) in [left, right].into_iter().zip(names) {
            if let Some((i, j)) = first_crossing(line, line, true) {
                return Some(format!(
                    "the {name} crosses itself between points {} and {}, {}: the track is wider there than its turn's radius allows",
                    seg(i, line.len()),
                    seg(j, line.len()),
                    near(line[i])
                ));
            }
        }
        // each border keeps to its side: a fold that crosses nothing (a width beyond every radius
        // turns the inner border inside out) puts its points on the other side of the centre line
        let side = |p: [f64; 2]| self.project(p, None).lateral.signum();
        let mut first = None;
        for (i, (&l, &r)) in left.iter().zip(right).enumerate() {
            let (sl, sr) = (side(l), side(r));
            if sl == sr || *first.get_or_insert(sl) != sl {
                return Some(format!(
                    "at point {} the borders are not one on each side of the centre line, {}: the track is wider there than its turn's radius allows",
                    i + 1,
                    near(self.points[i])
                ));
            }
        }
        for (line, name) in [left, right].into_iter().zip(names) {
            if let Some((i, j)) = first_crossing(line, &self.points, false) {
                return Some(format!(
                    "the {name} crosses the centre line (border segment {}, centre segment {}), {}: the track is wider there than its turn's radius allows",
                    seg(i, line.len()),
                    seg(j, n),
                    near(line[i])
                ));
            }
        }
        first_crossing(left, right, false).map(|(i, j)| {
            format!(
                "the borders cross each other (left segment {}, right segment {}), {}",
                seg(i, left.len()),
                seg(j, right.len()),
                near(left[i])
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ellipse(n: usize, a: f64, b: f64) -> Vec<[f64; 2]> {
        (0..n)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / n as f64;
                [a * t.cos(), b * t.sin()]
            })
            .collect()
    }

    #[test]
    fn simple_loops_pass_and_every_kind_of_crossing_is_found() {
        for n in [4, 7, 40, 301] {
            let e = ellipse(n, 2.0, 1.0);
            assert_eq!(first_crossing(&e, &e, true), None, "n={n}");
            // a figure-eight of unequal lobes: x = sin t, y = sin 2t scaled on one side
            let m = n.max(8);
            let eight: Vec<[f64; 2]> = (0..m)
                .map(|k| {
                    let t = std::f64::consts::TAU * (k as f64 + 0.5) / m as f64;
                    let s = if t.sin() > 0.0 { 2.0 } else { 1.0 };
                    [s * t.sin(), s * (2.0 * t).sin()]
                })
                .collect();
            assert!(first_crossing(&eight, &eight, true).is_some(), "n={n}");
            // two concentric ellipses never cross; an ellipse and a wider one that pokes out do
            let inner = ellipse(n, 1.0, 0.5);
            assert_eq!(first_crossing(&e, &inner, false), None);
            let poke = ellipse(n, 3.0, 0.5);
            assert!(first_crossing(&e, &poke, false).is_some() || n == 4, "n={n}");
        }
        // segments that only share an end point do not cross
        assert!(!cross([0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]));
        assert!(cross([0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0]));
    }

    #[test]
    fn a_width_beyond_the_radius_folds_the_inner_border() {
        // a 1 m square (the spline rounds it) and a rounded 4 m by 1 m rectangle
        let square = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let mut long: Vec<[f64; 2]> = (0..=8).map(|k| [0.5 * k as f64, 0.0]).collect();
        long.extend((0..=8).map(|k| [4.0 - 0.5 * k as f64, 1.0]));
        for pts in [square, long] {
            let t = Track::from_parts("t".into(), pts.clone(), None);
            assert_eq!(t.crossing(), None);
            let n = pts.len();
            assert_eq!(Track::with_width("t".into(), pts.clone(), &vec![0.2; n]).crossing(), None);
            let wt = Track::with_width("t".into(), pts, &vec![5.0; n]);
            let wide = wt.crossing();
            assert!(wt.too_wide(&[5.0]).is_some() && wt.too_wide(&[0.2]).is_none());
            assert!(wide.as_ref().is_some_and(|m| m.contains("border")), "{wide:?}");
        }
    }
}
