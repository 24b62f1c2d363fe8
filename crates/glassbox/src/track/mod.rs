//! Race tracks: a smooth periodic centre line parametrised by arc length, projection of a point to
//! arc length, curvature, cross-track error and the NMPC's position reference.
//!
//! Sources (see [`Track::load`]): a folder with a `<name>_center.txt` (and optional `_inner.txt`,
//! `_outer.txt`) in the ETHZ format of BayesRace, a CSV of centre points, or the built-in circuit.

mod builtin;
mod crossing;
mod io;
pub mod line_file;
pub mod raceline;
mod spline;

use spline::dist;
pub use spline::PeriodicSpline;

use serde::Serialize;

/// A closed race track.
#[derive(Clone, Debug)]
pub struct Track {
    name: String,
    /// The centre points as read (the spline interpolates them).
    points: Vec<[f64; 2]>,
    centre: PeriodicSpline,
    /// Borders (inner/left and outer/right as given), point-aligned with `points`.
    borders: Option<[Vec<[f64; 2]>; 2]>,
    width: Option<f64>,
}

/// The closest centre-line point to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// Arc length in `[0, length)`.
    pub s: f64,
    /// Signed cross-track error, positive to the left of the driving direction.
    pub lateral: f64,
}

/// Driving direction of a closed track.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Direction {
    /// Counter-clockwise.
    CounterClockwise,
    /// Clockwise.
    Clockwise,
}

/// Summary figures of a track.
#[derive(Clone, Debug, Serialize)]
pub struct TrackInfo {
    /// The track's name.
    pub name: String,
    /// Centre-line points.
    pub points: usize,
    /// Length of the centre line, m.
    pub length_m: f64,
    /// Mean width, m (`null` without borders).
    pub width_m: Option<f64>,
    /// Smallest radius of curvature, m.
    pub min_radius_m: f64,
    /// Driving direction.
    pub direction: Direction,
}

impl Track {
    /// Builds a track from validated centre points and optional borders.
    fn from_parts(name: String, points: Vec<[f64; 2]>, borders: Option<[Vec<[f64; 2]>; 2]>) -> Self {
        let centre = PeriodicSpline::fit(&points);
        let width = borders.as_ref().map(|[a, b]| {
            a.iter().zip(b).map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1])).sum::<f64>() / a.len() as f64
        });
        Track { name, points, centre, borders, width }
    }

    /// Builds a track of constant `width` around validated centre points; borders are offset along
    /// the spline normal (left first).
    fn with_width(name: String, points: Vec<[f64; 2]>, widths: &[f64]) -> Self {
        let centre = PeriodicSpline::fit(&points);
        let mut left = Vec::with_capacity(points.len());
        let mut right = Vec::with_capacity(points.len());
        for (i, w) in widths.iter().enumerate() {
            let (p, d, _) = centre.eval(centre.knot(i));
            let norm = d[0].hypot(d[1]);
            let n = [-d[1] / norm, d[0] / norm];
            left.push([p[0] + 0.5 * w * n[0], p[1] + 0.5 * w * n[1]]);
            right.push([p[0] - 0.5 * w * n[0], p[1] - 0.5 * w * n[1]]);
        }
        let width = widths.iter().sum::<f64>() / widths.len() as f64;
        Track { name, points, centre, borders: Some([left, right]), width: Some(width) }
    }

    /// The same centre line with borders at a constant `width` (m), replacing any it has: for a
    /// track whose files give no width. `width` must be finite and positive.
    pub fn with_uniform_width(&self, width: f64) -> crate::Result<Self> {
        if !(width.is_finite() && width > 0.0) {
            return Err(crate::Error::setting("track.width", width, "finite and positive, m"));
        }
        let widths = vec![width; self.points.len()];
        let t = Self::with_width(self.name.clone(), self.points.clone(), &widths);
        match t.too_wide(&widths).or_else(|| t.crossing()) {
            None => Ok(t),
            Some(c) => {
                Err(crate::Error::setting("track.width", width, format!("a width the track allows: {c}")))
            }
        }
    }

    /// Loads a track: `builtin`, a folder holding one `<name>_center.txt` (ETHZ format, borders from
    /// `<name>_inner.txt` and `<name>_outer.txt` if present), such a `_center.txt` file, or a `.csv`
    /// file of `x,y[,width]` rows (optional header).
    pub fn load(source: &str) -> crate::Result<Self> {
        if source == "builtin" {
            return Ok(Self::builtin());
        }
        if source.trim().is_empty() {
            return Err(crate::Error::setting(
                "experiment.track",
                "\"\"",
                "a folder, a *_center.txt, a .csv, or `builtin` (the name is empty)",
            ));
        }
        io::load(std::path::Path::new(source))
    }

    /// Loads a track for `car`: [`Track::load`], then scaled by `scale` (`None`: the car's
    /// [`CarParams::track_scale`](crate::vehicle::CarParams::track_scale), 4.3 for the 1:10 car on
    /// a 1:43 track). The one place a track is fitted to a car.
    pub fn load_for(
        source: &str,
        car: &crate::vehicle::CarParams,
        scale: Option<f64>,
    ) -> crate::Result<Self> {
        let scale = scale.unwrap_or(car.track_scale());
        if !(scale.is_finite() && scale > 0.0 && scale <= 1000.0) {
            return Err(crate::Error::setting("experiment.track_scale", scale, "in (0, 1000]"));
        }
        let t = Self::load(source)?;
        Ok(if scale != 1.0 { t.scaled(scale) } else { t })
    }

    /// The built-in 1:43 circuit: straights and arcs, 17.85 m, 0.37 m wide, two 0.2 m and two
    /// 0.25 m hairpins, counter-clockwise. Needs no data files.
    pub fn builtin() -> Self {
        builtin::circuit()
    }

    /// The same track scaled by `factor` about the origin (e.g. 4.3 to turn the 1:43 ETHZ track into
    /// a track for the 1:10 car).
    pub fn scaled(&self, factor: f64) -> Self {
        let sc = |v: &Vec<[f64; 2]>| v.iter().map(|p| [p[0] * factor, p[1] * factor]).collect();
        let borders = self.borders.as_ref().map(|[a, b]| [sc(a), sc(b)]);
        Self::from_parts(format!("{}x{factor}", self.name), sc(&self.points), borders)
    }

    /// The track's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Centre points as read.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// Border polylines, if known.
    pub fn borders(&self) -> Option<&[Vec<[f64; 2]>; 2]> {
        self.borders.as_ref()
    }

    /// Mean width between the borders, if known.
    pub fn width(&self) -> Option<f64> {
        self.width
    }

    /// Length of the closed centre line.
    pub fn length(&self) -> f64 {
        self.centre.length()
    }

    /// The centre-line spline.
    pub fn centre(&self) -> &PeriodicSpline {
        &self.centre
    }

    /// Centre-line point at arc length `s` (any real `s`; the track is periodic).
    pub fn position(&self, s: f64) -> [f64; 2] {
        self.centre.eval(s).0
    }

    /// Heading of the centre line at `s`, rad.
    pub fn heading(&self, s: f64) -> f64 {
        let d = self.centre.eval(s).1;
        d[1].atan2(d[0])
    }

    /// Signed curvature at `s`, positive for left turns: `(x' y'' - y' x'') / |c'|^3`.
    pub fn curvature(&self, s: f64) -> f64 {
        let (_, d1, d2) = self.centre.eval(s);
        let sp = d1[0].hypot(d1[1]);
        (d1[0] * d2[1] - d1[1] * d2[0]) / (sp * sp * sp)
    }

    /// Smallest radius of the centre line at the scale of the car: the minimum over `s` of the radius
    /// of the circle through `c(s - 0.1)`, `c(s)`, `c(s + 0.1)` (sampled 8 times per segment).
    ///
    /// On an arc this is the arc's radius; unlike the pointwise curvature of the interpolant it is
    /// not dominated by digitisation noise (the ETHZ data, a 5-digit export, has a kink near
    /// s = 6.59 m where the interpolating spline's pointwise radius drops to 0.09 m).
    pub fn min_radius(&self) -> f64 {
        const HALF_CHORD: f64 = 0.1;
        let n = 8 * self.centre.segments();
        (0..n)
            .map(|k| {
                let s = self.length() * k as f64 / n as f64;
                circumradius(self.position(s - HALF_CHORD), self.position(s), self.position(s + HALF_CHORD))
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Driving direction, from the signed area of the centre polygon.
    pub fn direction(&self) -> Direction {
        let n = self.points.len();
        let area2: f64 = (0..n)
            .map(|i| {
                let (p, q) = (self.points[i], self.points[(i + 1) % n]);
                p[0] * q[1] - q[0] * p[1]
            })
            .sum();
        if area2 >= 0.0 {
            Direction::CounterClockwise
        } else {
            Direction::Clockwise
        }
    }

    /// Summary figures.
    pub fn info(&self) -> TrackInfo {
        TrackInfo {
            name: self.name.clone(),
            points: self.points.len(),
            length_m: self.length(),
            width_m: self.width,
            min_radius_m: self.min_radius(),
            direction: self.direction(),
        }
    }

    /// Projects `p` to the centre line.
    ///
    /// With `guess` (the previous arc length, e.g. of the last sample) the search is local: the
    /// nearest knot within +-`WINDOW` metres of the guess seeds a Newton iteration on
    /// `d/ds |c(s) - p|^2 / 2 = 0`. Without a guess every knot is a candidate. Arc length wraps at
    /// the lap seam, so guesses near `0` or near `length` both work.
    pub fn project(&self, p: [f64; 2], guess: Option<f64>) -> Projection {
        const WINDOW: f64 = 1.0;
        let sp = &self.centre;
        let n = sp.segments();
        let d2 = |i: usize| {
            let q = self.points[i];
            (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)
        };
        let best = match guess {
            Some(g) if 2.0 * WINDOW < sp.length() => {
                let g = sp.wrap(g);
                let i0 = sp.segment_of(g);
                // walk both ways from the guess's segment over the window
                let mut best = (i0, d2(i0));
                for dir in [1isize, -1] {
                    let mut i = i0;
                    let mut travelled = 0.0;
                    while travelled < WINDOW {
                        let j = (i as isize + dir).rem_euclid(n as isize) as usize;
                        travelled += sp.segment_span(if dir > 0 { i } else { j });
                        i = j;
                        let dj = d2(i);
                        if dj < best.1 {
                            best = (i, dj);
                        }
                    }
                }
                best.0
            }
            _ => (0..n).map(|i| (i, d2(i))).fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a }).0,
        };
        let mut s = sp.knot(best);
        for _ in 0..50 {
            let (c, d1, dd) = sp.eval(s);
            let e = [c[0] - p[0], c[1] - p[1]];
            let g = e[0] * d1[0] + e[1] * d1[1];
            let tt = d1[0] * d1[0] + d1[1] * d1[1];
            let mut h = tt + e[0] * dd[0] + e[1] * dd[1];
            if h < 0.1 * tt {
                h = tt; // far outside the osculating circle: fall back to a gradient step
            }
            let step = (-g / h).clamp(-0.05, 0.05);
            s += step;
            if step.abs() < 1e-14 {
                break;
            }
        }
        let s = sp.wrap(s);
        let (c, d1, _) = sp.eval(s);
        let norm = d1[0].hypot(d1[1]);
        let lateral = ((p[0] - c[0]) * -d1[1] + (p[1] - c[1]) * d1[0]) / norm;
        Projection { s, lateral }
    }

    /// The signed arc length from `from` to `to` along the centre line, the shorter way round the
    /// lap (both in `[0, length)`).
    pub fn arc_step(&self, from: f64, to: f64) -> f64 {
        let length = self.length();
        (to - from + 1.5 * length).rem_euclid(length) - 0.5 * length
    }

    /// The projections of a path's `points`, in order, each search started at the last one, with
    /// the arc length unwrapped: it starts at the first point's and grows past the track's length
    /// lap after lap (each step taken the shorter way round the lap).
    pub fn project_path(&self, points: impl IntoIterator<Item = [f64; 2]>) -> Vec<Projection> {
        let mut out: Vec<Projection> = Vec::new();
        let (mut guess, mut total) = (None::<f64>, 0.0);
        for p in points {
            let pr = self.project(p, guess);
            total = match guess {
                Some(g) => total + self.arc_step(g, pr.s),
                None => pr.s,
            };
            guess = Some(pr.s);
            out.push(Projection { s: total, lateral: pr.lateral });
        }
        out
    }

    /// The NMPC position reference: `out[k-1] = c(s0 + k v_ref Ts)` for `k = 1..=out.len()`.
    /// Allocation-free.
    pub fn reference_into(&self, s0: f64, v_ref: f64, ts: f64, out: &mut [[f64; 2]]) {
        for (k, o) in out.iter_mut().enumerate() {
            *o = self.position(s0 + (k + 1) as f64 * v_ref * ts);
        }
    }

    /// [`Track::reference_into`] into a new vector of `horizon` points.
    pub fn reference(&self, s0: f64, v_ref: f64, ts: f64, horizon: usize) -> Vec<[f64; 2]> {
        let mut out = vec![[0.0; 2]; horizon];
        self.reference_into(s0, v_ref, ts, &mut out);
        out
    }
}

/// Radius of the circle through three points (infinite for collinear points).
fn circumradius(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    let (ab, bc, ca) = (dist(a, b), dist(b, c), dist(c, a));
    let cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if cross == 0.0 {
        f64::INFINITY
    } else {
        ab * bc * ca / (2.0 * cross.abs())
    }
}

#[cfg(test)]
mod tests;
