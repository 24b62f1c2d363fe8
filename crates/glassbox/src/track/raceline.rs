//! An offline racing line: the path inside the track and the speed along it that give a car the
//! shortest lap it can drive at a regime, under the car's g-g-v envelope (a point mass).
//!
//! **The reference.** The centre line is resampled at `M` points `c_i` of equal arc length `h`
//! and smoothed (Whittaker-Henderson, half power at the wavelength `smoothing`): the ETHZ data's
//! digitisation wiggles would otherwise reach the path's curvature, and the lap time would grow
//! with the resolution (unsmoothed: 9.02, 9.32, 9.51 s on the centre line at 360, 720, 1440
//! points). The path is `p_i = c_i + a_i n_i`, `n_i` the reference's left normal, and the offsets
//! `a = B c` a periodic uniform cubic B-spline of `K` control values `c`, whose box keeps every
//! point within `w/2 - margin` of the track's own centre line (a B-spline is a convex
//! combination of its control values). With an offset free at every point (tried: 360 points,
//! no smoothing) the optimiser folded the curvature into single points, which the trapezoidal
//! lap time undercounts: the lap was 0.28 s shorter than with 120 control values and its
//! cornering limit a comb of spikes.
//!
//! Two stages, as in TUM's global race trajectory optimisation (Heilmeier et al. 2019,
//! `trajectory_planning_helpers`):
//!
//! 1. **Minimum curvature.** The QP `min sum_i |p_{i+1} - 2 p_i + p_{i-1}|^2` (+ an optional
//!    weight on the length) over the box, by Clarabel. As in TUM's QP, the second differences
//!    are taken at the reference's spacing, so the objective is curvature times the path's
//!    stretch squared: it also shortens the path (on a ring it picks the inner edge).
//! 2. **Minimum time.** The objective `T(a) + 100 h sum_i max(0, |kappa_i| - kappa_max)^2 +
//!    1e-4 h sum_i kappa_i^2` (the lap time of the point mass below, the steering's curvature
//!    limit `kappa_max = tan(delta_max) / (lf + lr)` as a penalty, and a small weight that keeps
//!    out the wiggles that cost no time where the speed is capped) is minimised over the box by a
//!    projected L-BFGS (`min_time`), coarse to fine: 15 control values first, doubled up to `K`,
//!    the coarsest started from stage 1. The gradient is exact: the speed profile's passes are
//!    differentiated in reverse (adjoint) mode along the branch each point took, `O(M)` per
//!    gradient; `tests` checks it against central differences.
//!
//! **Speed profile** (forward-backward, for a fixed path). With `kappa_i` the signed Menger
//! curvature of `p_{i-1}, p_i, p_{i+1}` and `d_i = |p_{i+1} - p_i|`:
//!
//! ```text
//! v_lim,i = min(v_top, sqrt(a_lat / |kappa_i|))                         cornering
//! forward:  v_i^2 <= v_{i-1}^2 + 2 d_{i-1} a_up(v_{i-1}, kappa_{i-1})
//! backward: v_i^2 <= v_{i+1}^2 - 2 d_i a_down(v_{i+1}, kappa_{i+1})
//! T = sum_i 2 d_i / (v_i + v_{i+1})
//! ```
//!
//! both passes starting at the point of the lowest `v_lim` (on a closed lap nothing lowers it).
//! The car's envelope ([`EnvelopeKind::Car`]) is the single-track model's: `a_lat =
//! friction_use (mu / mass) (D_f + D_r) / m`, the racer's own friction limit (`control::mpcc`);
//! `a_up = ((Cm1 - Cm2 v) D_max - Cr0 - drag Cr2 v^2) / (mass m)`, the drivetrain, which the
//! model does not couple to the tyres (no combined slip); `a_down` the drivetrain at `D_min`
//! (about -2 m/s^2 for the ORCA car) minus `tyre_braking` times what the tyres' circle leaves,
//! `sqrt(a_tyre^2 - (v^2 kappa)^2)`: the car scrubs speed through its slip angles (the oracle
//! racer decelerates at up to 5 m/s^2, 1st percentile, on ETHZ). What the point mass does not
//! see: the yaw dynamics and the steering rate; docs/racing.md says how far the car is from the
//! line. [`EnvelopeKind::FrictionCircle`] is BayesRace's point mass, for comparison.

use crate::track::spline::dist;
use crate::track::Track;
use crate::vehicle::{CarParams, Regime};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use serde::{Deserialize, Serialize};

/// Version of the `line.json` format.
pub const FORMAT_VERSION: u32 = 1;

/// How the line is computed. `Default` is the racer's margin and friction use on a 1:43 track;
/// [`RacingLineSettings::for_car`] scales the margin with the car.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RacingLineSettings {
    /// Points the centre line is resampled at (equal arc length).
    pub points: usize,
    /// Control points of the offset, a periodic uniform cubic B-spline over the lap (fewer
    /// unknowns than points: the lap time's curvature term is then not dominated by
    /// point-to-point noise; the offsets stay inside the box, a B-spline being a convex
    /// combination of its control points).
    pub knots: usize,
    /// Distance the line keeps from each border, m (the racer's `margin`).
    pub margin: f64,
    /// Wavelength, m, that the smoother of the reference line halves (shorter wiggles of the
    /// centre line's digitisation are removed, longer ones kept; 0: no smoothing).
    pub smoothing: f64,
    /// Share of the tyres' peak lateral force the line may use (the racer's `friction_use`).
    pub friction_use: f64,
    /// Weight of the path's length against its curvature in stage 1, 1/m^2 (0: minimum
    /// curvature; large: shortest path).
    pub length_weight: f64,
    /// Share of the tyres' circle that braking may use beside the drivetrain (the car scrubs
    /// speed through its slip angles; docs/racing.md, "The racing line").
    pub tyre_braking: f64,
    /// The point mass's envelope.
    pub envelope: EnvelopeKind,
    /// The minimum-time stage starts with this many control points and doubles them up to
    /// `knots` (coarse to fine).
    pub coarsest_knots: usize,
    /// Most iterations of the minimum-time stage, per level.
    pub max_iterations: usize,
    /// The minimum-time stage stops at a level when its last 100 iterations shortened the lap by
    /// less than this share of it.
    pub tolerance: f64,
}

impl Default for RacingLineSettings {
    fn default() -> Self {
        RacingLineSettings {
            points: 1440,
            knots: 240,
            margin: 0.05,
            smoothing: 0.1,
            friction_use: 0.95,
            tyre_braking: 0.5,
            length_weight: 0.0,
            envelope: EnvelopeKind::Car,
            coarsest_knots: 15,
            max_iterations: 20000,
            tolerance: 1e-6,
        }
    }
}

impl RacingLineSettings {
    /// The defaults with the margin scaled to the car's track scale (as the racer's).
    pub fn for_car(car: &CarParams) -> Self {
        let d = Self::default();
        RacingLineSettings {
            margin: d.margin * car.track_scale(),
            smoothing: d.smoothing * car.track_scale(),
            ..d
        }
    }

    /// Checks every field; the error names it (`line.<field>`).
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |f: &str, v: &dyn std::fmt::Display, e: &str| {
            Err(crate::Error::setting(format!("line.{f}"), v, e))
        };
        if !(20..=100_000).contains(&self.points) {
            return bad("points", &self.points, "between 20 and 100000");
        }
        if !(8..=self.points).contains(&self.knots) {
            return bad("knots", &self.knots, &format!("between 8 and the points ({})", self.points));
        }
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return bad("margin", &self.margin, "finite and >= 0, m");
        }
        if !(self.smoothing.is_finite() && self.smoothing >= 0.0) {
            return bad("smoothing", &self.smoothing, "finite and >= 0, m");
        }
        if !(self.friction_use.is_finite() && self.friction_use > 0.0 && self.friction_use <= 1.0) {
            return bad("friction_use", &self.friction_use, "in (0, 1]");
        }
        if !(self.length_weight.is_finite() && self.length_weight >= 0.0) {
            return bad("length_weight", &self.length_weight, "finite and >= 0, 1/m^2");
        }
        if !(self.tyre_braking.is_finite() && (0.0..=1.0).contains(&self.tyre_braking)) {
            return bad("tyre_braking", &self.tyre_braking, "in [0, 1]");
        }
        if self.max_iterations > 1_000_000 {
            return bad("max_iterations", &self.max_iterations, "at most 1000000");
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return bad("tolerance", &self.tolerance, "finite and > 0");
        }
        Ok(())
    }
}

/// Which g-g-v envelope the point mass has.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum EnvelopeKind {
    /// The single-track model's (module doc): the drivetrain along the path, the tyres' lateral
    /// capacity for cornering and, a share `tyre_braking` of it, for scrubbing speed.
    #[default]
    Car,
    /// BayesRace's point mass (Jain and Morari 2020, `raceline/minimize_time.py`): `|a| <= mu g`,
    /// driving at most `mu g lf / (lf + lr)`, no drivetrain; for comparison with its line.
    FrictionCircle,
}

/// The point mass's accelerations at a speed and curvature: the cornering limit, and the most
/// it can speed up and slow down while cornering.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Envelope {
    /// Which envelope.
    pub kind: EnvelopeKind,
    /// Largest lateral acceleration, m/s^2.
    pub a_lat: f64,
    /// Top speed on a straight at full duty, m/s (infinite for the friction circle).
    pub v_top: f64,
    /// Radius of the tyres' circle the braking scrubs inside, m/s^2 (`Car`: the peak lateral
    /// force's; `FrictionCircle`: `mu g`).
    pub a_tyre: f64,
    /// Share of the tyres' circle braking may use (`Car`).
    pub tyre_braking: f64,
    /// Largest driving acceleration (`FrictionCircle`), m/s^2.
    pub a_drive: f64,
    /// Largest curvature the steering reaches, `tan(delta_max) / (lf + lr)` (`Car`; infinite
    /// for the friction circle, which has no steering), 1/m.
    pub kappa_max: f64,
    cm1: f64,
    cm2: f64,
    cr0: f64,
    cr2: f64,
    duty: [f64; 2],
    m: f64,
}

/// Standard gravity, m/s^2 (BayesRace's 9.81).
const G: f64 = 9.81;

impl Envelope {
    /// The envelope of `car` at `regime`: cornering at `friction_use` of the peak lateral force,
    /// braking with `tyre_braking` of the tyres' circle beside the drivetrain.
    pub fn new(
        car: &CarParams,
        regime: &Regime,
        friction_use: f64,
        tyre_braking: f64,
        kind: EnvelopeKind,
    ) -> Self {
        let grip = regime.mu / regime.mass;
        let cr2 = regime.drag * car.cr2;
        let duty = car.limits.duty;
        let common = |a_lat, v_top, a_tyre, a_drive, kappa_max| Envelope {
            kind,
            a_lat,
            v_top,
            a_tyre,
            tyre_braking,
            a_drive,
            kappa_max,
            cm1: car.cm1,
            cm2: car.cm2,
            cr0: car.cr0,
            cr2,
            duty,
            m: regime.mass * car.m,
        };
        match kind {
            EnvelopeKind::Car => {
                let a_tyre = grip * (car.front.d + car.rear.d) / car.m;
                // (Cm1 - Cm2 v) D_max - Cr0 - Cr2 v^2 = 0, the positive root
                let (a, b, c) = (cr2, car.cm2 * duty[1], car.cr0 - car.cm1 * duty[1]);
                let v_top = if a > 0.0 { (-b + (b * b - 4.0 * a * c).sqrt()) / (2.0 * a) } else { -c / b };
                let kappa_max = car.limits.steer.tan() / (car.lf + car.lr);
                common(friction_use * a_tyre, v_top.max(0.0), a_tyre, 0.0, kappa_max)
            }
            EnvelopeKind::FrictionCircle => {
                let a_tyre = regime.mu * G;
                common(
                    friction_use * a_tyre,
                    f64::INFINITY,
                    a_tyre,
                    a_tyre * car.lf / (car.lf + car.lr),
                    f64::INFINITY,
                )
            }
        }
    }

    /// `(a, da/dv)` of the drivetrain at duty `d` and speed `v`.
    fn drivetrain(&self, d: f64, v: f64) -> (f64, f64) {
        let a = ((self.cm1 - self.cm2 * v) * d - self.cr0 - self.cr2 * v * v) / self.m;
        (a, (-self.cm2 * d - 2.0 * self.cr2 * v) / self.m)
    }

    /// `(r, dr/dv, dr/dkappa)` of `sqrt(a_tyre^2 - (v^2 kappa)^2)`, the tyres' circle left by
    /// cornering at `v` on `kappa` (0 at and beyond its edge, with no slope there).
    fn circle_left(&self, v: f64, kappa: f64) -> (f64, f64, f64) {
        let ay = v * v * kappa;
        let r2 = self.a_tyre * self.a_tyre - ay * ay;
        if r2 <= 1e-12 * self.a_tyre * self.a_tyre {
            return (0.0, 0.0, 0.0);
        }
        let r = r2.sqrt();
        // dr/d ay = -ay / r; d ay/dv = 2 v kappa, d ay/dkappa = v^2
        (r, -ay / r * 2.0 * v * kappa, -ay / r * v * v)
    }

    /// `(a, da/dv, da/dkappa)`: the most the point mass speeds up at `v` on `kappa`, m/s^2
    /// (negative above the top speed).
    pub fn accel(&self, v: f64, kappa: f64) -> (f64, f64, f64) {
        match self.kind {
            EnvelopeKind::Car => {
                let (a, da) = self.drivetrain(self.duty[1], v);
                (a, da, 0.0)
            }
            EnvelopeKind::FrictionCircle => {
                let (r, dv, dk) = self.circle_left(v, kappa);
                if r < self.a_drive {
                    (r, dv, dk)
                } else {
                    (self.a_drive, 0.0, 0.0)
                }
            }
        }
    }

    /// `(a, da/dv, da/dkappa)`: the most it slows down (a negative acceleration), m/s^2.
    pub fn decel(&self, v: f64, kappa: f64) -> (f64, f64, f64) {
        let (r, dv, dk) = self.circle_left(v, kappa);
        match self.kind {
            EnvelopeKind::Car => {
                let (a, da) = self.drivetrain(self.duty[0], v);
                let s = self.tyre_braking;
                (a - s * r, da - s * dv, -s * dk)
            }
            EnvelopeKind::FrictionCircle => (-r, -dv, -dk),
        }
    }
}

/// One point of a racing line.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinePoint {
    /// Arc length of the centre-line point it is offset from, m.
    pub s: f64,
    /// Position, m.
    pub x: f64,
    /// Position, m.
    pub y: f64,
    /// Heading of the line, rad.
    pub psi: f64,
    /// Signed curvature, 1/m (positive to the left).
    pub kappa: f64,
    /// Speed, m/s.
    pub v: f64,
    /// Time since the first point, s.
    pub t: f64,
    /// Offset from the centre line along its left normal, m.
    pub offset: f64,
}

/// How the minimum-time stage ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LineStatus {
    /// The last 100 iterations shortened the lap by less than the tolerance, or no projected
    /// gradient step shortens it (a kink of the profile).
    Converged,
    /// `max_iterations` were done; the best line found is returned.
    MaxIterations,
}

/// What the computation found, beside the line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LineInfo {
    /// The line's lap time, s.
    pub lap_time_s: f64,
    /// Lap time of the same envelope on the centre line, s.
    pub centre_lap_time_s: f64,
    /// Lap time of the minimum-curvature path (stage 1), s.
    pub min_curvature_lap_time_s: f64,
    /// Length of the line, m.
    pub length_m: f64,
    /// Fastest point, m/s.
    pub top_speed_mps: f64,
    /// Slowest point, m/s.
    pub min_speed_mps: f64,
    /// The envelope's lateral acceleration, m/s^2.
    pub a_lat_mps2: f64,
    /// Largest `|kappa|` of the line, 1/m.
    pub max_curvature: f64,
    /// The steering's limit on it, `tan(delta_max) / (lf + lr)`, 1/m (`null`: none).
    pub steer_curvature_limit: Option<f64>,
    /// Iterations of the minimum-time stage, all levels.
    pub iterations: usize,
    /// How its finest level ended.
    pub status: LineStatus,
}

/// A racing line for a car on a track at a regime.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RacingLine {
    /// The points, one per resampled centre-line point, in driving order.
    pub points: Vec<LinePoint>,
    /// Figures of the computation.
    pub info: LineInfo,
}

/// The reference line the offsets are measured from: the centre line resampled at equal arc
/// length and smoothed (its digitisation noise would otherwise reach the path's curvature, and a
/// lap time from it would depend on the resolution), with the box each control value keeps so
/// that every point stays within `w/2 - margin` of the track's own centre line.
#[derive(Clone)]
struct Frame {
    /// Smoothed reference points and their left normals.
    c: Vec<[f64; 2]>,
    n: Vec<[f64; 2]>,
    /// The track's centre line at the same arc lengths, and its normals.
    c0: Vec<[f64; 2]>,
    n0: Vec<[f64; 2]>,
    s: Vec<f64>,
    /// `w/2 - margin`, and the smoothing the reference was made with.
    bound: f64,
    smoothing: f64,
    /// The box of each control value.
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Per point, the four control points of the offset's B-spline and their weights.
    basis: Vec<[(usize, f64); 4]>,
    knots: usize,
}

impl Frame {
    fn new(track: &Track, points: usize, knots: usize, margin: f64, smoothing: f64) -> crate::Result<Self> {
        let Some(width) = track.width() else {
            return Err(crate::Error::setting(
                "track.width",
                "none",
                format!("a track with borders or a width (--track-width): {} has none", track.name()),
            ));
        };
        let bound = 0.5 * width - margin;
        if bound <= 0.0 {
            return Err(crate::Error::setting(
                "line.margin",
                margin,
                format!("less than the half-width {:.4} m of {}: no line fits", 0.5 * width, track.name()),
            ));
        }
        let l = track.length();
        let h = l / points as f64;
        let s: Vec<f64> = (0..points).map(|i| l * i as f64 / points as f64).collect();
        let c0: Vec<[f64; 2]> = s.iter().map(|&s| track.position(s)).collect();
        let n0: Vec<[f64; 2]> = s
            .iter()
            .map(|&s| {
                let h = track.heading(s);
                [-h.sin(), h.cos()]
            })
            .collect();
        let c = if smoothing > 0.0 {
            // half power at the wavelength `smoothing`: 1 / (1 + lambda (2 sin(pi h / l))^4) = 1/2
            let lambda = if smoothing > 2.0 * h {
                (2.0 * (std::f64::consts::PI * h / smoothing).sin()).powi(-4)
            } else {
                1.0 / 16.0
            };
            let x = whittaker(&c0.iter().map(|p| p[0]).collect::<Vec<_>>(), lambda);
            let y = whittaker(&c0.iter().map(|p| p[1]).collect::<Vec<_>>(), lambda);
            x.into_iter().zip(y).map(|(x, y)| [x, y]).collect()
        } else {
            c0.clone()
        };
        let m = points;
        let n: Vec<[f64; 2]> = (0..m)
            .map(|i| {
                let (a, b) = (c[(i + m - 1) % m], c[(i + 1) % m]);
                let t = [b[0] - a[0], b[1] - a[1]];
                let l = t[0].hypot(t[1]).max(1e-300);
                [-t[1] / l, t[0] / l]
            })
            .collect();
        let mut frame = Frame {
            c,
            n,
            c0,
            n0,
            s,
            bound,
            smoothing,
            lo: Vec::new(),
            hi: Vec::new(),
            basis: Vec::new(),
            knots: 0,
        };
        frame.set_knots(knots)?;
        Ok(frame)
    }

    /// The same reference with `knots` control values (a level of the coarse-to-fine stage).
    fn with_knots(&self, knots: usize) -> crate::Result<Self> {
        let mut frame = self.clone();
        frame.set_knots(knots)?;
        Ok(frame)
    }

    /// The B-spline of `knots` control values over the points, and each control value's box.
    fn set_knots(&mut self, knots: usize) -> crate::Result<()> {
        let (m, bound) = (self.c.len(), self.bound);
        let (c, n, c0, n0) = (&self.c, &self.n, &self.c0, &self.n0);
        let basis: Vec<[(usize, f64); 4]> = (0..m)
            .map(|i| {
                let u = (i * knots) as f64 / m as f64;
                let k0 = u.floor() as usize;
                let t = u - k0 as f64;
                let w = [
                    (1.0 - t).powi(3) / 6.0,
                    (3.0 * t * t * t - 6.0 * t * t + 4.0) / 6.0,
                    (-3.0 * t * t * t + 3.0 * t * t + 3.0 * t + 1.0) / 6.0,
                    t * t * t / 6.0,
                ];
                std::array::from_fn(|j| ((k0 + knots + j - 1) % knots, w[j]))
            })
            .collect();
        // point i is at lateral (c_i - c0_i) . n0_i + a (n_i . n0_i) from the centre line: its
        // offset's bounds, then each control value's box as the tightest over the points it moves
        let (mut lo, mut hi) = (vec![f64::NEG_INFINITY; knots], vec![f64::INFINITY; knots]);
        for i in 0..m {
            let shift = (c[i][0] - c0[i][0]) * n0[i][0] + (c[i][1] - c0[i][1]) * n0[i][1];
            let cos = n[i][0] * n0[i][0] + n[i][1] * n0[i][1];
            let (l_i, h_i) = ((-bound - shift) / cos, (bound - shift) / cos);
            for &(k, w) in &basis[i] {
                if w > 0.0 {
                    lo[k] = lo[k].max(l_i);
                    hi[k] = hi[k].min(h_i);
                }
            }
        }
        if let Some(k) = (0..knots).find(|&k| lo[k] >= hi[k] || lo[k].is_nan() || hi[k].is_nan()) {
            return Err(crate::Error::setting(
                "line.smoothing",
                self.smoothing,
                format!(
                    "a smoothing that keeps the reference line inside the track: control point {k} has no room \
                     ({:.4} to {:.4} m)",
                    lo[k], hi[k]
                ),
            ));
        }
        (self.basis, self.lo, self.hi, self.knots) = (basis, lo, hi, knots);
        Ok(())
    }

    /// The offset of path point `p` at `i` from the track's centre line, m.
    fn lateral(&self, i: usize, p: [f64; 2]) -> f64 {
        (p[0] - self.c0[i][0]) * self.n0[i][0] + (p[1] - self.c0[i][1]) * self.n0[i][1]
    }

    /// The offsets at the points of control values `c`.
    fn offsets(&self, c: &[f64]) -> Vec<f64> {
        self.basis.iter().map(|b| b.iter().map(|(k, w)| w * c[*k]).sum()).collect()
    }

    /// `B' g`: a gradient over the offsets as one over the control values.
    fn pull(&self, g: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        for (b, g) in self.basis.iter().zip(g) {
            for (k, w) in b {
                out[*k] += w * g;
            }
        }
    }

    fn path(&self, a: &[f64]) -> Vec<[f64; 2]> {
        self.c.iter().zip(&self.n).zip(a).map(|((c, n), a)| [c[0] + a * n[0], c[1] + a * n[1]]).collect()
    }
}

/// Whittaker-Henderson smoothing of a periodic sequence: `argmin |z - y|^2 + lambda |D2 z|^2`
/// with `D2` the cyclic second difference, by conjugate gradients on `(I + lambda D2'D2) z = y`
/// (symmetric positive definite, pentadiagonal; converges in `O(sqrt(lambda))` iterations).
fn whittaker(y: &[f64], lambda: f64) -> Vec<f64> {
    let m = y.len();
    let apply = |x: &[f64], out: &mut [f64]| {
        for i in 0..m {
            let at = |k: isize| x[((i as isize + k).rem_euclid(m as isize)) as usize];
            out[i] = x[i] + lambda * (at(-2) - 4.0 * at(-1) + 6.0 * at(0) - 4.0 * at(1) + at(2));
        }
    };
    let mut z = y.to_vec();
    let mut az = vec![0.0; m];
    apply(&z, &mut az);
    let mut r: Vec<f64> = y.iter().zip(&az).map(|(y, a)| y - a).collect();
    let mut p = r.clone();
    let mut ap = vec![0.0; m];
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(a, b)| a * b).sum::<f64>();
    let mut rr = dot(&r, &r);
    let stop = 1e-28 * dot(y, y).max(1e-300);
    for _ in 0..10 * m {
        if rr <= stop {
            break;
        }
        apply(&p, &mut ap);
        let alpha = rr / dot(&p, &ap);
        for i in 0..m {
            z[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        let rr_new = dot(&r, &r);
        let beta = rr_new / rr;
        rr = rr_new;
        for i in 0..m {
            p[i] = r[i] + beta * p[i];
        }
    }
    z
}

/// Segment lengths `d_i = |p_{i+1} - p_i|` and signed Menger curvatures of a closed polyline.
fn geometry(p: &[[f64; 2]]) -> (Vec<f64>, Vec<f64>) {
    let m = p.len();
    let d = (0..m).map(|i| dist(p[i], p[(i + 1) % m])).collect();
    let k = (0..m).map(|i| menger(p[(i + m - 1) % m], p[i], p[(i + 1) % m]).0).collect();
    (d, k)
}

/// The signed curvature of the circle through `p0, p1, p2`, `2 (u x w) / (|u| |w| |u + w|)` with
/// `u = p1 - p0`, `w = p2 - p1`, and its gradients with respect to `u` and `w`.
fn menger(p0: [f64; 2], p1: [f64; 2], p2: [f64; 2]) -> (f64, [f64; 2], [f64; 2]) {
    let u = [p1[0] - p0[0], p1[1] - p0[1]];
    let w = [p2[0] - p1[0], p2[1] - p1[1]];
    let uw = [u[0] + w[0], u[1] + w[1]];
    let (nu2, nw2, nuw2) =
        (u[0] * u[0] + u[1] * u[1], w[0] * w[0] + w[1] * w[1], uw[0] * uw[0] + uw[1] * uw[1]);
    let den = (nu2 * nw2 * nuw2).sqrt();
    if den == 0.0 {
        return (0.0, [0.0; 2], [0.0; 2]);
    }
    let num = 2.0 * (u[0] * w[1] - u[1] * w[0]);
    let k = num / den;
    // d num / du = 2 (w_y, -w_x), d num / dw = 2 (-u_y, u_x); d ln den / du = u/|u|^2 + uw/|uw|^2
    let gu = [
        (2.0 * w[1] - k * den * (u[0] / nu2 + uw[0] / nuw2)) / den,
        (-2.0 * w[0] - k * den * (u[1] / nu2 + uw[1] / nuw2)) / den,
    ];
    let gw = [
        (-2.0 * u[1] - k * den * (w[0] / nw2 + uw[0] / nuw2)) / den,
        (2.0 * u[0] - k * den * (w[1] / nw2 + uw[1] / nuw2)) / den,
    ];
    (k, gu, gw)
}

/// Which constraint set a point's speed in the profile.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Branch {
    Corner,
    Capped,
    Drive,
}

/// The forward-backward speed profile of a closed path (module doc) and its lap time; with
/// `grad`, also `dT/dkappa` and `dT/dd` (reverse mode along the branches taken).
struct Profile {
    v: Vec<f64>,
    time: f64,
}

/// The cornering limit of a point: `min(v_top, sqrt(a_lat / |kappa|))`, and which of the two.
fn corner_limit(env: &Envelope, kappa: f64) -> (f64, Branch) {
    let v = (env.a_lat / kappa.abs()).sqrt();
    if v < env.v_top {
        (v, Branch::Corner)
    } else {
        (env.v_top, Branch::Capped)
    }
}

/// The forward and backward passes of the speed profile (module doc), allocation-free: `vf`
/// and `vb` receive the speeds after each pass in the order `j = 0..m` from the point `i0` of
/// the lowest cornering limit, which is returned (point `j` is `(i0 + j) % m`).
fn passes(kappa: &[f64], d: &[f64], env: &Envelope, vf: &mut [f64], vb: &mut [f64]) -> usize {
    let m = kappa.len();
    let i0 = (0..m)
        .min_by(|&a, &b| corner_limit(env, kappa[a]).0.total_cmp(&corner_limit(env, kappa[b]).0))
        .unwrap_or(0);
    let idx = |j: usize| (i0 + j) % m;
    // forward, from i0: v_j^2 <= v_{j-1}^2 + 2 d a_up(v_{j-1}, kappa_{j-1})
    vf[0] = corner_limit(env, kappa[i0]).0;
    for j in 1..m {
        let (i, ip) = (idx(j), idx(j - 1));
        let cand = (vf[j - 1] * vf[j - 1] + 2.0 * d[ip] * env.accel(vf[j - 1], kappa[ip]).0).max(0.0).sqrt();
        let lim = corner_limit(env, kappa[i]).0;
        vf[j] = if lim <= cand { lim } else { cand };
    }
    // backward, from i0 (j = m wraps to j = 0): v_j^2 <= v_{j+1}^2 - 2 d a_down(v_{j+1}, kappa_{j+1})
    vb.copy_from_slice(vf);
    for j in (1..m).rev() {
        let (i, jn) = (idx(j), (j + 1) % m);
        let next = vb[jn];
        let cand = (next * next - 2.0 * d[i] * env.decel(next, kappa[idx(jn)]).0).max(0.0).sqrt();
        if cand < vf[j] {
            vb[j] = cand;
        }
    }
    i0
}

fn profile(kappa: &[f64], d: &[f64], env: &Envelope, grad: Option<(&mut [f64], &mut [f64])>) -> Profile {
    let m = kappa.len();
    let (mut vf, mut vb) = (vec![0.0; m], vec![0.0; m]);
    let i0 = passes(kappa, d, env, &mut vf, &mut vb);
    let idx = |j: usize| (i0 + j) % m;
    let mut time = 0.0;
    for j in 0..m {
        time += 2.0 * d[idx(j)] / (vb[j] + vb[(j + 1) % m]);
    }
    if let Some((gk, gd)) = grad {
        // the branch each point took: its cornering limit (or the cap) unless the forward pass
        // lowered it (drive), and braking where the backward pass lowered it
        let vlim: Vec<(f64, Branch)> = kappa.iter().map(|k| corner_limit(env, *k)).collect();
        let bf: Vec<Branch> = (0..m)
            .map(|j| if j > 0 && vf[j] != vlim[idx(j)].0 { Branch::Drive } else { vlim[idx(j)].1 })
            .collect();
        let brake: Vec<bool> = (0..m).map(|j| vb[j] < vf[j]).collect();
        gk.fill(0.0);
        gd.fill(0.0);
        let mut gvb = vec![0.0; m];
        for j in 0..m {
            let (jn, s) = ((j + 1) % m, vb[j] + vb[(j + 1) % m]);
            gd[idx(j)] += 2.0 / s;
            let g = -2.0 * d[idx(j)] / (s * s);
            gvb[j] += g;
            gvb[jn] += g;
        }
        // backward pass in reverse: j = 1 .. m-1 (vb[j] was computed from vb[j + 1])
        let mut gvf = vec![0.0; m];
        for j in 1..m {
            if brake[j] {
                let (i, jn) = (idx(j), (j + 1) % m);
                let next = vb[jn];
                let (a, dav, dak) = env.decel(next, kappa[idx(jn)]);
                if vb[j] > 0.0 {
                    let g = gvb[j] / vb[j];
                    gvb[jn] += g * (next - d[i] * dav);
                    gd[i] -= g * a;
                    gk[idx(jn)] -= g * d[i] * dak;
                }
            } else {
                gvf[j] += gvb[j];
            }
        }
        gvf[0] += gvb[0];
        // forward pass in reverse: j = m-1 .. 1
        let mut gvl = vec![0.0; m];
        for j in (1..m).rev() {
            if bf[j] == Branch::Drive {
                let ip = idx(j - 1);
                let (a, dav, dak) = env.accel(vf[j - 1], kappa[ip]);
                if vf[j] > 0.0 {
                    let g = gvf[j] / vf[j];
                    gvf[j - 1] += g * (vf[j - 1] + d[ip] * dav);
                    gd[ip] += g * a;
                    gk[ip] += g * d[ip] * dak;
                }
            } else {
                gvl[j] += gvf[j];
            }
        }
        gvl[0] += gvf[0];
        for j in 0..m {
            let i = idx(j);
            // v = sqrt(a_lat / |kappa|) where the cornering limit set the speed: dv/dkappa = -v / (2 kappa)
            if bf[j] == Branch::Corner && kappa[i] != 0.0 {
                gk[i] += gvl[j] * (-0.5 * vlim[i].0 / kappa[i]);
            }
        }
    }
    let mut v = vec![0.0; m];
    for j in 0..m {
        v[idx(j)] = vb[j];
    }
    Profile { v, time }
}

/// Weight of the steering limit's penalty, s m: `STEER_PENALTY h sum_i max(0, |kappa_i| -
/// kappa_max)^2` is added to the lap time (a curvature 1/m above the limit over 1 m costs 100 s).
const STEER_PENALTY: f64 = 100.0;

/// Weight of the curvature's square in the objective, s m: `CURVATURE_WEIGHT h sum_i kappa_i^2`
/// (about 5 ms on an ETHZ lap) keeps out of the line the wiggles that cost no time where the
/// speed is capped; measured on ETHZ, 1e-5 to 1e-3 change the lap by under 0.5%.
const CURVATURE_WEIGHT: f64 = 1e-4;

/// The objective of offsets `a` on `frame`, the lap time plus the steering limit's penalty, and,
/// with `grad`, its gradient.
fn lap_time(frame: &Frame, env: &Envelope, a: &[f64], grad: Option<&mut [f64]>) -> f64 {
    let p = frame.path(a);
    let (d, kappa) = geometry(&p);
    let m = a.len();
    let h = frame.s.get(1).copied().unwrap_or(0.0);
    let mut penalty = 0.0;
    for k in &kappa {
        let excess = (k.abs() - env.kappa_max).max(0.0);
        penalty += STEER_PENALTY * h * excess * excess + CURVATURE_WEIGHT * h * k * k;
    }
    let Some(ga) = grad else {
        return profile(&kappa, &d, env, None).time + penalty;
    };
    let (mut gk, mut gd) = (vec![0.0; m], vec![0.0; m]);
    let time = profile(&kappa, &d, env, Some((&mut gk, &mut gd))).time + penalty;
    for (g, k) in gk.iter_mut().zip(&kappa) {
        let excess = (k.abs() - env.kappa_max).max(0.0);
        *g += 2.0 * STEER_PENALTY * h * excess * k.signum() + 2.0 * CURVATURE_WEIGHT * h * k;
    }
    ga.fill(0.0);
    let dot = |g: [f64; 2], n: [f64; 2]| g[0] * n[0] + g[1] * n[1];
    for i in 0..m {
        let (im, ip) = ((i + m - 1) % m, (i + 1) % m);
        // d_i = |p_{i+1} - p_i|
        if d[i] > 0.0 {
            let e = [(p[ip][0] - p[i][0]) / d[i], (p[ip][1] - p[i][1]) / d[i]];
            ga[ip] += gd[i] * dot(e, frame.n[ip]);
            ga[i] -= gd[i] * dot(e, frame.n[i]);
        }
        // kappa_i(p_{i-1}, p_i, p_{i+1}) through u = p_i - p_{i-1}, w = p_{i+1} - p_i
        if gk[i] != 0.0 {
            let (_, gu, gw) = menger(p[im], p[i], p[ip]);
            ga[im] -= gk[i] * dot(gu, frame.n[im]);
            ga[i] += gk[i] * (dot(gu, frame.n[i]) - dot(gw, frame.n[i]));
            ga[ip] += gk[i] * dot(gw, frame.n[ip]);
        }
    }
    time
}

/// Stage 1: the control values that minimise `sum |p_{i+1} - 2 p_i + p_{i-1}|^2` in the box.
fn min_curvature(frame: &Frame, length_weight: f64) -> crate::Result<Vec<f64>> {
    let (m, k) = (frame.c.len(), frame.knots);
    let h = frame.s.get(1).copied().unwrap_or(0.0);
    // residuals r_i = r0_i + sum_j w_j n_j a_j over a stencil (second differences w = 1, -2, 1;
    // first differences w = -1, 1 scaled by h sqrt(length_weight)), a = B c: the coefficient of
    // c_k in r_i is a 2-vector; P = 2 A'A, q = 2 A' r0
    let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    let mut q = vec![0.0; k];
    let mut row: Vec<(usize, [f64; 2])> = Vec::with_capacity(12);
    let first = h * length_weight.sqrt();
    for i in 0..m {
        let (im, ip) = ((i + m - 1) % m, (i + 1) % m);
        let stencils: [&[(usize, f64)]; 2] =
            [&[(im, 1.0), (i, -2.0), (ip, 1.0)], &[(i, -first), (ip, first)]];
        for stencil in stencils {
            if stencil[0].1 == 0.0 {
                continue;
            }
            row.clear();
            let mut r0 = [0.0; 2];
            for &(j, wj) in stencil {
                r0[0] += wj * frame.c[j][0];
                r0[1] += wj * frame.c[j][1];
                for &(col, b) in &frame.basis[j] {
                    let c = [wj * b * frame.n[j][0], wj * b * frame.n[j][1]];
                    match row.iter_mut().find(|(k, _)| *k == col) {
                        Some((_, v)) => {
                            v[0] += c[0];
                            v[1] += c[1];
                        }
                        None => row.push((col, c)),
                    }
                }
            }
            for &(ca, va) in &row {
                q[ca] += 2.0 * (va[0] * r0[0] + va[1] * r0[1]);
                for &(cb, vb) in &row {
                    if ca <= cb {
                        pi.push(ca);
                        pj.push(cb);
                        pv.push(2.0 * (va[0] * vb[0] + va[1] * vb[1]));
                    }
                }
            }
        }
    }
    let p = CscMatrix::new_from_triplets(k, k, pi, pj, pv);
    let (mut ai, mut aj, mut av) =
        (Vec::with_capacity(2 * k), Vec::with_capacity(2 * k), Vec::with_capacity(2 * k));
    for i in 0..k {
        ai.extend([i, k + i]);
        aj.extend([i, i]);
        av.extend([1.0, -1.0]);
    }
    let a = CscMatrix::new_from_triplets(2 * k, k, ai, aj, av);
    let b: Vec<f64> = frame.hi.iter().copied().chain(frame.lo.iter().map(|l| -l)).collect();
    let settings = DefaultSettings { verbose: false, ..DefaultSettings::default() };
    let cones = [SupportedConeT::NonnegativeConeT(2 * k)];
    let failed = |why: String| crate::Error::Failed(format!("racing line, minimum-curvature QP: {why}"));
    let mut solver =
        DefaultSolver::new(&p, &q, &a, &b, &cones, settings).map_err(|e| failed(format!("{e:?}")))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {}
        s => return Err(failed(format!("{s:?}"))),
    }
    Ok(solver.solution.x.iter().enumerate().map(|(k, x)| x.clamp(frame.lo[k], frame.hi[k])).collect())
}

/// The lap time of control values `c` and, with `grad`, its gradient over them.
fn lap_time_of(frame: &Frame, env: &Envelope, c: &[f64], grad: Option<&mut [f64]>) -> f64 {
    let a = frame.offsets(c);
    match grad {
        None => lap_time(frame, env, &a, None),
        Some(gc) => {
            let mut ga = vec![0.0; a.len()];
            let t = lap_time(frame, env, &a, Some(&mut ga));
            frame.pull(&ga, gc);
            t
        }
    }
}

/// Stage 2: projected L-BFGS on the lap time over the control values' box, from `a`.
///
/// Each iteration fixes the control values at a bound whose gradient points out of the box,
/// takes the L-BFGS direction (two-loop recursion, `MEMORY` pairs) on the others, and searches
/// along the projected path `P(a + alpha d)` with an Armijo test; a direction that is not a
/// descent falls back to the projected gradient. A plain projected gradient (spectral steps,
/// tried first) crawled: the lap time's sensitivity to a hairpin's offsets is orders of
/// magnitude above a straight's, and 3000 iterations left it 13% slower than a line the MPC
/// drives (docs/racing.md, "The racing line").
fn min_time(
    frame: &Frame,
    env: &Envelope,
    mut a: Vec<f64>,
    settings: &RacingLineSettings,
) -> (Vec<f64>, usize, LineStatus) {
    const MEMORY: usize = 20;
    const GAMMA: f64 = 1e-4;
    let m = a.len();
    let (lo, hi) = (&frame.lo, &frame.hi);
    let mut g = vec![0.0; m];
    let mut f = lap_time_of(frame, env, &a, Some(&mut g));
    let mut pairs: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> = std::collections::VecDeque::new();
    let (mut trial, mut gt, mut d) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    let mut free = vec![true; m];
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(x, y)| x * y).sum::<f64>();
    const WINDOW: usize = 100;
    // the gradient step that moves the largest control value by 1 mm
    let mm_step = |g: &[f64]| 1e-3 / g.iter().fold(0.0f64, |acc, x| acc.max(x.abs())).max(1e-300);
    let mut history = std::collections::VecDeque::with_capacity(WINDOW + 1);
    for it in 0..settings.max_iterations {
        history.push_back(f);
        if history.len() > WINDOW {
            let old = history.pop_front().unwrap_or(f);
            if old - f < settings.tolerance * f {
                return (a, it, LineStatus::Converged);
            }
        }
        for k in 0..m {
            let at_lo = a[k] <= lo[k] + 1e-15 && g[k] > 0.0;
            let at_hi = a[k] >= hi[k] - 1e-15 && g[k] < 0.0;
            free[k] = !(at_lo || at_hi);
        }
        // two-loop recursion on the free variables
        for k in 0..m {
            d[k] = if free[k] { g[k] } else { 0.0 };
        }
        let mut alphas = Vec::with_capacity(pairs.len());
        for (s, y, rho) in pairs.iter().rev() {
            let al = rho * dot(s, &d);
            for k in 0..m {
                if free[k] {
                    d[k] -= al * y[k];
                }
            }
            alphas.push(al);
        }
        if let Some((s, y, _)) = pairs.back() {
            let scale = dot(s, y) / dot(y, y).max(1e-300);
            d.iter_mut().for_each(|x| *x *= scale);
        } else {
            // first step: at most 1 mm on the largest control value
            let scale = mm_step(&g);
            d.iter_mut().for_each(|x| *x *= scale);
        }
        for ((s, y, rho), al) in pairs.iter().zip(alphas.iter().rev()) {
            let be = rho * dot(y, &d);
            for k in 0..m {
                if free[k] {
                    d[k] += s[k] * (al - be);
                }
            }
        }
        d.iter_mut().for_each(|x| *x = -*x);
        if dot(&d, &g) >= 0.0 {
            // not a descent direction: the projected gradient, and a fresh memory
            pairs.clear();
            let scale = mm_step(&g);
            for k in 0..m {
                d[k] = if free[k] { -g[k] * scale } else { 0.0 };
            }
        }
        let mut alpha = 1.0;
        let ft = loop {
            for k in 0..m {
                trial[k] = (a[k] + alpha * d[k]).clamp(lo[k], hi[k]);
            }
            let ft = lap_time_of(frame, env, &trial, Some(&mut gt));
            let decrease: f64 = (0..m).map(|k| g[k] * (trial[k] - a[k])).sum();
            if ft <= f + GAMMA * decrease || alpha < 1e-10 {
                break ft;
            }
            alpha *= 0.5;
        };
        if ft >= f {
            if pairs.is_empty() {
                // not even a projected gradient step descends: a kink of the profile
                return (a, it, LineStatus::Converged);
            }
            pairs.clear();
            continue;
        }
        let s: Vec<f64> = (0..m).map(|k| trial[k] - a[k]).collect();
        let y: Vec<f64> = (0..m).map(|k| gt[k] - g[k]).collect();
        let sy = dot(&s, &y);
        if sy > 1e-12 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() {
            pairs.push_back((s, y, 1.0 / sy));
            if pairs.len() > MEMORY {
                pairs.pop_front();
            }
        }
        std::mem::swap(&mut a, &mut trial);
        std::mem::swap(&mut g, &mut gt);
        f = ft;
    }
    (a, settings.max_iterations, LineStatus::MaxIterations)
}

/// Stage 2 over levels of control points, coarse to fine: the lap's long-wavelength modes (a
/// whole corner's line moved out) have a small curvature term and converge slowly among the
/// short ones. The coarsest level starts from stage 1 (or from the offsets `start`), each finer
/// one from the coarser one's offsets. Returns the offsets at the points, the iterations of all
/// levels and how the finest ended.
fn coarse_to_fine(
    frame: &Frame,
    env: &Envelope,
    settings: &RacingLineSettings,
    start: Option<f64>,
) -> crate::Result<(Vec<f64>, usize, LineStatus)> {
    let m = frame.c.len();
    let mut levels = vec![settings.knots];
    while levels[levels.len() - 1] / 2 >= settings.coarsest_knots.max(8) {
        let next = levels[levels.len() - 1] / 2;
        levels.push(next);
    }
    levels.reverse();
    let (mut a, mut iterations, mut status): (Vec<f64>, usize, LineStatus) =
        (Vec::new(), 0, LineStatus::Converged);
    for (l, &knots) in levels.iter().enumerate() {
        let level = frame.with_knots(knots)?;
        let first = match (l, start) {
            (0, None) => min_curvature(&level, settings.length_weight)?,
            (0, Some(x)) => (0..knots).map(|k| x.clamp(level.lo[k], level.hi[k])).collect(),
            // control k peaks at point k m / knots: sample the offsets there
            _ => (0..knots).map(|k| a[(k * m) / knots].clamp(level.lo[k], level.hi[k])).collect(),
        };
        let (c, it, st) = min_time(&level, env, first, settings);
        a = level.offsets(&c);
        iterations += it;
        status = st;
    }
    Ok((a, iterations, status))
}

impl RacingLine {
    /// The racing line of `car` at `regime` on `track`. Errors: invalid settings, a track without
    /// a width or too narrow for the margin, a car that cannot move at the regime, a failed QP.
    pub fn plan(
        track: &Track,
        car: &CarParams,
        regime: &Regime,
        settings: &RacingLineSettings,
    ) -> crate::Result<Self> {
        settings.validate()?;
        let env = Envelope::new(car, regime, settings.friction_use, settings.tyre_braking, settings.envelope);
        if !(env.v_top > 0.0 && env.a_lat > 0.0 && !env.v_top.is_nan() && env.a_lat.is_finite()) {
            return Err(crate::Error::setting(
                "line.regime",
                format!("mu={},mass={},drag={}", regime.mu, regime.mass, regime.drag),
                format!(
                    "a regime the car can drive in: top speed {:.3} m/s, lateral limit {:.3} m/s^2",
                    env.v_top, env.a_lat
                ),
            ));
        }
        let frame = Frame::new(track, settings.points, settings.knots, settings.margin, settings.smoothing)?;
        let m = settings.points;
        let time_of = |a: &[f64]| {
            let (d, k) = geometry(&frame.path(a));
            profile(&k, &d, &env, None).time
        };
        let centre_lap = time_of(&vec![0.0; m]);
        let c1 = min_curvature(&frame, settings.length_weight)?;
        let mc_lap = time_of(&frame.offsets(&c1));
        let (a, iterations, status) = coarse_to_fine(&frame, &env, settings, None)?;
        let p = frame.path(&a);
        let (d, kappa) = geometry(&p);
        let prof = profile(&kappa, &d, &env, None);
        let mut points = Vec::with_capacity(m);
        let mut t = 0.0;
        for i in 0..m {
            let ip = (i + 1) % m;
            let psi = (p[ip][1] - p[(i + m - 1) % m][1]).atan2(p[ip][0] - p[(i + m - 1) % m][0]);
            points.push(LinePoint {
                s: frame.s[i],
                x: p[i][0],
                y: p[i][1],
                psi,
                kappa: kappa[i],
                v: prof.v[i],
                t,
                offset: frame.lateral(i, p[i]),
            });
            t += 2.0 * d[i] / (prof.v[i] + prof.v[ip]);
        }
        let info = LineInfo {
            lap_time_s: prof.time,
            centre_lap_time_s: centre_lap,
            min_curvature_lap_time_s: mc_lap,
            length_m: d.iter().sum(),
            top_speed_mps: prof.v.iter().copied().fold(0.0, f64::max),
            min_speed_mps: prof.v.iter().copied().fold(f64::INFINITY, f64::min),
            a_lat_mps2: env.a_lat,
            max_curvature: kappa.iter().fold(0.0f64, |m, k| m.max(k.abs())),
            steer_curvature_limit: env.kappa_max.is_finite().then_some(env.kappa_max),
            iterations,
            status,
        };
        Ok(RacingLine { points, info })
    }
}

/// A line's path with its speed profile recomputed for another grip, without allocating: the
/// speed a racer may carry at the end of its horizon, from which the rest of the lap can still be
/// driven (the forward-backward profile is the largest such speed at each point).
#[derive(Clone, Debug)]
pub struct SpeedCeiling {
    /// Arc length of the centre-line point each line point is offset from, ascending.
    s: Vec<f64>,
    kappa: Vec<f64>,
    d: Vec<f64>,
    env: Envelope,
    length: f64,
    /// The profile for `a_lat`, and the passes' work space.
    v: Vec<f64>,
    vf: Vec<f64>,
    vb: Vec<f64>,
    a_lat: f64,
}

impl SpeedCeiling {
    /// The ceiling of `line` with the envelope it was planned with (`car`, `regime`, `settings`).
    pub fn new(
        line: &RacingLine,
        car: &CarParams,
        regime: &Regime,
        settings: &RacingLineSettings,
        length: f64,
    ) -> Self {
        let env = Envelope::new(car, regime, settings.friction_use, settings.tyre_braking, settings.envelope);
        let p: Vec<[f64; 2]> = line.points.iter().map(|p| [p.x, p.y]).collect();
        let (d, kappa) = geometry(&p);
        let v: Vec<f64> = line.points.iter().map(|p| p.v).collect();
        SpeedCeiling {
            s: line.points.iter().map(|p| p.s).collect(),
            kappa,
            d,
            env,
            length,
            vf: vec![0.0; v.len()],
            vb: vec![0.0; v.len()],
            v,
            a_lat: env.a_lat,
        }
    }

    /// Recomputes the profile for the lateral limit `a_lat` (the tyres' circle scaled with it),
    /// if it changed. `O(points)`, no allocation.
    pub fn update(&mut self, a_lat: f64) {
        if a_lat == self.a_lat || !(a_lat.is_finite() && a_lat > 0.0) {
            return;
        }
        let scale = a_lat / self.env.a_lat;
        let mut env = self.env;
        env.a_lat = a_lat;
        env.a_tyre *= scale;
        if env.kind == EnvelopeKind::FrictionCircle {
            env.a_drive *= scale;
        }
        let i0 = passes(&self.kappa, &self.d, &env, &mut self.vf, &mut self.vb);
        let m = self.v.len();
        for (j, v) in self.vb.iter().enumerate() {
            self.v[(i0 + j) % m] = *v;
        }
        self.a_lat = a_lat;
    }

    /// The ceiling at the centre line's arc length `s` (any lap), linear between the points.
    pub fn at(&self, s: f64) -> f64 {
        let m = self.s.len();
        let s = s.rem_euclid(self.length);
        let i = self.s.partition_point(|x| *x <= s).saturating_sub(1);
        let (s0, s1) = (self.s[i], if i + 1 < m { self.s[i + 1] } else { self.length + self.s[0] });
        let t = if s1 > s0 { ((s - s0) / (s1 - s0)).clamp(0.0, 1.0) } else { 0.0 };
        self.v[i] + t * (self.v[(i + 1) % m] - self.v[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ring track of centre radius `r` and width `w` (counter-clockwise), as a CSV.
    fn ring(r: f64, w: f64, n: usize) -> Track {
        let dir =
            std::env::temp_dir().join(format!("glassbox-raceline-ring-{r}-{w}-{n}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ring.csv");
        let mut text = String::from("x,y,width\n");
        for i in 0..n {
            let t = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
            text.push_str(&format!("{},{},{w}\n", r * t.cos(), r * t.sin()));
        }
        std::fs::write(&path, text).unwrap();
        Track::load(path.to_str().unwrap()).unwrap()
    }

    fn rng(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn menger_curvature_and_its_gradient() {
        // three points of a circle of radius 2 (left turn): kappa = 1/2
        let p = |t: f64| [2.0 * t.cos(), 2.0 * t.sin()];
        let (k, _, _) = menger(p(0.0), p(0.3), p(0.5));
        assert!((k - 0.5).abs() < 1e-12, "{k}");
        let (k, _, _) = menger(p(0.5), p(0.3), p(0.0));
        assert!((k + 0.5).abs() < 1e-12, "{k}");
        let mut r = rng(3);
        for _ in 0..20 {
            let q: Vec<[f64; 2]> = (0..3).map(|_| [r(), r()]).collect();
            let (_, gu, gw) = menger(q[0], q[1], q[2]);
            let h = 1e-6;
            // u = q1 - q0: move q0 by -e (u by +e, w unchanged); w = q2 - q1: move q2
            for c in 0..2 {
                let (mut a, mut b) = (q[0], q[0]);
                a[c] -= h;
                b[c] += h;
                let fd = (menger(a, q[1], q[2]).0 - menger(b, q[1], q[2]).0) / (2.0 * h);
                assert!((fd - gu[c]).abs() < 1e-5 * (1.0 + fd.abs()), "du{c}: {fd} vs {}", gu[c]);
                let (mut a, mut b) = (q[2], q[2]);
                a[c] += h;
                b[c] -= h;
                let fd = (menger(q[0], q[1], a).0 - menger(q[0], q[1], b).0) / (2.0 * h);
                assert!((fd - gw[c]).abs() < 1e-5 * (1.0 + fd.abs()), "dw{c}: {fd} vs {}", gw[c]);
            }
        }
    }

    #[test]
    fn the_lap_time_gradient_matches_central_differences() {
        let car = CarParams::orca();
        let track = Track::builtin();
        let envelopes =
            [(EnvelopeKind::Car, 0.0), (EnvelopeKind::Car, 0.5), (EnvelopeKind::FrictionCircle, 0.0)];
        for (seed, points) in [(1u64, 40usize), (2, 90), (3, 200)] {
            for (kind, share) in envelopes {
                let frame = Frame::new(&track, points, points / 3, 0.05, 0.1).unwrap();
                let env = Envelope::new(&car, &Regime::NOMINAL, 0.95, share, kind);
                let mut r = rng(seed);
                let a: Vec<f64> = (0..points).map(|_| (2.0 * r() - 1.0) * 0.5 * frame.hi[0]).collect();
                let mut g = vec![0.0; points];
                lap_time(&frame, &env, &a, Some(&mut g));
                let h = 1e-7;
                let (mut worst, mut scale) = (0.0f64, 0.0f64);
                for i in 0..points {
                    let (mut ap, mut am) = (a.clone(), a.clone());
                    ap[i] += h;
                    am[i] -= h;
                    let fd =
                        (lap_time(&frame, &env, &ap, None) - lap_time(&frame, &env, &am, None)) / (2.0 * h);
                    worst = worst.max((fd - g[i]).abs());
                    scale = scale.max(fd.abs());
                }
                assert!(scale > 0.0);
                assert!(
                    worst < 1e-4 * scale,
                    "{points} points, {kind:?} {share}: worst {worst:e} of {scale:e}"
                );
                // and over the B-spline's control values
                let c: Vec<f64> = (0..frame.knots).map(|_| (2.0 * r() - 1.0) * 0.5 * frame.hi[0]).collect();
                let mut gc = vec![0.0; frame.knots];
                lap_time_of(&frame, &env, &c, Some(&mut gc));
                let (mut worst, mut scale) = (0.0f64, 0.0f64);
                for k in 0..frame.knots {
                    let (mut cp, mut cm) = (c.clone(), c.clone());
                    cp[k] += h;
                    cm[k] -= h;
                    let fd = (lap_time_of(&frame, &env, &cp, None) - lap_time_of(&frame, &env, &cm, None))
                        / (2.0 * h);
                    worst = worst.max((fd - gc[k]).abs());
                    scale = scale.max(fd.abs());
                }
                assert!(
                    worst < 1e-4 * scale,
                    "control values, {points} points, {kind:?}: {worst:e} of {scale:e}"
                );
            }
        }
    }

    #[test]
    fn the_speed_profile_keeps_the_envelope() {
        let car = CarParams::orca();
        let track = Track::builtin();
        let frame = Frame::new(&track, 300, 100, 0.05, 0.1).unwrap();
        let (d, kappa) = geometry(&frame.path(&vec![0.0; 300]));
        for (kind, share) in
            [(EnvelopeKind::Car, 0.0), (EnvelopeKind::Car, 1.0), (EnvelopeKind::FrictionCircle, 0.0)]
        {
            let env = Envelope::new(&car, &Regime::WET, 0.95, share, kind);
            let prof = profile(&kappa, &d, &env, None);
            let m = d.len();
            for i in 0..m {
                let (v, vn) = (prof.v[i], prof.v[(i + 1) % m]);
                assert!(v * v * kappa[i].abs() <= env.a_lat * (1.0 + 1e-9), "corner at {i}");
                assert!(v <= env.v_top * (1.0 + 1e-12));
                let acc = (vn * vn - v * v) / (2.0 * d[i]);
                let (up, down) = (env.accel(v, kappa[i]).0, env.decel(vn, kappa[(i + 1) % m]).0);
                assert!(acc <= up + 1e-9, "{kind:?}: drive at {i}: {acc} > {up}");
                assert!(acc >= down - 1e-9, "{kind:?}: brake at {i}: {acc} < {down}");
            }
            // some point is at the cornering limit, some speeds up and some brakes at theirs
            assert!((0..m).any(|i| (prof.v[i] * prof.v[i] * kappa[i].abs() - env.a_lat).abs() < 1e-9));
            let at = |i: usize, f: &dyn Fn(f64, f64) -> f64| {
                let (v, vn) = (prof.v[i], prof.v[(i + 1) % m]);
                ((vn * vn - v * v) / (2.0 * d[i]) - f(v, vn)).abs() < 1e-9
            };
            assert!(
                (0..m).any(|i| at(i, &|v, _| env.accel(v, kappa[i]).0)),
                "{kind:?}: no point drives at the limit"
            );
            assert!(
                (0..m).any(|i| at(i, &|_, vn| env.decel(vn, kappa[(i + 1) % m]).0)),
                "{kind:?}: no point brakes at the limit"
            );
        }
        // more tyre braking, a faster lap; the drivetrain alone brakes at about 2 m/s^2
        let t = |share| {
            profile(&kappa, &d, &Envelope::new(&car, &Regime::NOMINAL, 0.95, share, EnvelopeKind::Car), None)
                .time
        };
        assert!(t(1.0) < t(0.5) && t(0.5) < t(0.0));
        let env = Envelope::new(&car, &Regime::NOMINAL, 0.95, 0.0, EnvelopeKind::Car);
        assert!((env.decel(0.0, 0.0).0 + 1.963).abs() < 1e-3, "{:?}", env.decel(0.0, 0.0));
    }

    #[test]
    fn on_a_ring_the_stages_find_the_known_lines() {
        // A ring: the least time is on the inner edge (the cornering speed sqrt(a_lat r) grows
        // slower than the distance 2 pi r), at T = 2 pi sqrt(r / a_lat) while that speed is below
        // the top speed. The second differences at a fixed angle step, 2 (r - a)(1 - cos h), are
        // least there too.
        let car = CarParams::orca();
        let env = Envelope::new(&car, &Regime::NOMINAL, 0.95, 0.5, EnvelopeKind::Car);
        for (r, n) in [(0.6, 80usize), (1.0, 150)] {
            let track = ring(r, 0.4, 400);
            let settings = RacingLineSettings { points: n, knots: n / 2, ..Default::default() };
            let frame =
                Frame::new(&track, n, settings.knots.min(n), settings.margin, settings.smoothing).unwrap();
            let bound = 0.2 - settings.margin;
            // the offset from the ring's own centre line, of every point
            let lateral = |c: &[f64]| -> Vec<f64> {
                let p = frame.path(&frame.offsets(c));
                p.iter().enumerate().map(|(i, p)| frame.lateral(i, *p)).collect()
            };
            let off = |a: &[f64]| a.iter().fold(0.0f64, |m, a| m.max((a - bound).abs()));
            let a1 = lateral(&min_curvature(&frame, 0.0).unwrap());
            assert!(off(&a1) < 1e-5, "stage 1: inner edge, {:e} off {a1:?}", off(&a1));
            // stage 2 from the outer edge and from the centre line finds the inner edge
            for start in [-bound, 0.0] {
                let (a, _, status) = coarse_to_fine(&frame, &env, &settings, Some(start)).unwrap();
                assert_eq!(status, LineStatus::Converged);
                let p = frame.path(&a);
                let a: Vec<f64> = p.iter().enumerate().map(|(i, p)| frame.lateral(i, *p)).collect();
                assert!(off(&a) < 1e-5, "stage 2 from {start}: {:e} off", off(&a));
            }
            let line = RacingLine::plan(&track, &car, &Regime::NOMINAL, &settings).unwrap();
            let r_in = r - bound;
            assert!((env.a_lat * r_in).sqrt() < env.v_top);
            // the polygon's curvature and length differ from the circle's by O(1/n^2)
            let exact = 2.0 * std::f64::consts::PI * (r_in / env.a_lat).sqrt();
            let rel = (line.info.lap_time_s - exact).abs() / exact;
            assert!(rel < 10.0 / (n * n) as f64, "r {r}: {} vs {exact}", line.info.lap_time_s);
            assert!(line.info.lap_time_s < line.info.centre_lap_time_s);
        }
    }

    #[test]
    fn the_ceiling_is_the_profile_of_the_line_at_each_grip() {
        let car = CarParams::orca();
        let track = Track::builtin();
        let settings = RacingLineSettings { points: 360, knots: 60, ..Default::default() };
        let line = RacingLine::plan(&track, &car, &Regime::NOMINAL, &settings).unwrap();
        let mut ceiling = SpeedCeiling::new(&line, &car, &Regime::NOMINAL, &settings, track.length());
        for (i, p) in line.points.iter().enumerate() {
            assert_eq!(ceiling.at(p.s), p.v, "point {i}");
        }
        // halfway between two points, the mean of their speeds
        let (a, b) = (&line.points[10], &line.points[11]);
        assert!((ceiling.at(0.5 * (a.s + b.s)) - 0.5 * (a.v + b.v)).abs() < 1e-12);
        assert!((ceiling.at(a.s + 3.0 * track.length()) - a.v).abs() < 1e-9, "any lap");
        // at the wet grip: the profile of the same path with the wet envelope
        let wet = Envelope::new(
            &car,
            &Regime::WET,
            settings.friction_use,
            settings.tyre_braking,
            settings.envelope,
        );
        ceiling.update(wet.a_lat);
        let p: Vec<[f64; 2]> = line.points.iter().map(|p| [p.x, p.y]).collect();
        let (d, k) = geometry(&p);
        let expected = profile(&k, &d, &wet, None).v;
        for (i, p) in line.points.iter().enumerate() {
            assert!(
                (ceiling.at(p.s) - expected[i]).abs() < 1e-12,
                "point {i}: {} vs {}",
                ceiling.at(p.s),
                expected[i]
            );
        }
        assert!(expected.iter().zip(&line.points).all(|(w, p)| *w <= p.v + 1e-12));
    }

    #[test]
    fn bad_settings_and_tracks_are_refused() {
        let car = CarParams::orca();
        let track = Track::builtin();
        let plan = |s: RacingLineSettings| {
            RacingLine::plan(&track, &car, &Regime::NOMINAL, &s).unwrap_err().to_string()
        };
        let e = plan(RacingLineSettings { margin: 0.2, ..Default::default() });
        assert!(e.contains("line.margin") && e.contains("half-width"), "{e}");
        let e = plan(RacingLineSettings { points: 3, ..Default::default() });
        assert!(e.contains("line.points"), "{e}");
        let e = plan(RacingLineSettings { friction_use: f64::NAN, ..Default::default() });
        assert!(e.contains("line.friction_use"), "{e}");
        let e = plan(RacingLineSettings { length_weight: -1.0, ..Default::default() });
        assert!(e.contains("line.length_weight"), "{e}");
        // a car whose drivetrain cannot overcome its rolling resistance
        let weak = CarParams { cr0: 1.0, ..CarParams::orca() };
        let e =
            RacingLine::plan(&track, &weak, &Regime::NOMINAL, &Default::default()).unwrap_err().to_string();
        assert!(e.contains("regime") && e.contains("top speed"), "{e}");
    }
}
