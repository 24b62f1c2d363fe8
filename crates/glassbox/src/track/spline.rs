//! Periodic cubic interpolating splines in the plane, parametrised by arc length.

/// A closed C2 cubic spline through `n` points, periodic with period [`PeriodicSpline::length`].
///
/// The parameter is arc length at the knots: the knots are refitted until the knot spacing equals
/// the arc length of the spline segment between them (a few fixed-point iterations, starting from
/// chord lengths). Between knots `|c'(s)| = 1 + O(h^2 kappa^2)`, which is below 1e-4 for the tracks
/// here.
#[derive(Clone, Debug)]
pub struct PeriodicSpline {
    /// Knot parameters `s_0 = 0 < s_1 < ... < s_{n-1}`; the period is `s_n = length`.
    knots: Vec<f64>,
    length: f64,
    /// Per segment and coordinate: `y(t) = c0 + c1 t + c2 t^2 + c3 t^3`, `t = s - s_i`.
    coef: Vec<[[f64; 4]; 2]>,
}

/// Gauss-Legendre nodes and weights on [0, 1], 5 points.
const GL5: [(f64, f64); 5] = [
    (0.046_910_077_030_668, 0.118_463_442_528_094_54),
    (0.230_765_344_947_158_45, 0.239_314_335_249_683_23),
    (0.5, 0.284_444_444_444_444_44),
    (0.769_234_655_052_841_6, 0.239_314_335_249_683_23),
    (0.953_089_922_969_332, 0.118_463_442_528_094_54),
];

impl PeriodicSpline {
    /// Fits the spline through `points` (the loop closes from the last point back to the first).
    /// Requires at least 3 distinct consecutive points; the caller validates the input.
    pub fn fit(points: &[[f64; 2]]) -> Self {
        let n = points.len();
        assert!(n >= 3, "a periodic spline needs at least 3 points");
        let mut seg: Vec<f64> = (0..n).map(|i| dist(points[i], points[(i + 1) % n])).collect();
        let mut spline = Self::fit_with_spacing(points, &seg);
        for _ in 0..4 {
            for (i, h) in seg.iter_mut().enumerate() {
                *h = spline.segment_length(i);
            }
            spline = Self::fit_with_spacing(points, &seg);
        }
        spline
    }

    fn fit_with_spacing(points: &[[f64; 2]], h: &[f64]) -> Self {
        let n = points.len();
        let mut knots = Vec::with_capacity(n);
        let mut s = 0.0;
        for hi in h {
            knots.push(s);
            s += hi;
        }
        let mut coef = vec![[[0.0; 4]; 2]; n];
        for c in 0..2 {
            let y: Vec<f64> = points.iter().map(|p| p[c]).collect();
            let d: Vec<f64> = (0..n).map(|i| (y[(i + 1) % n] - y[i]) / h[i]).collect();
            // h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (d_i - d_{i-1})
            let sub: Vec<f64> = (0..n).map(|i| h[(i + n - 1) % n]).collect();
            let diag: Vec<f64> = (0..n).map(|i| 2.0 * (h[(i + n - 1) % n] + h[i])).collect();
            let sup: Vec<f64> = h.to_vec();
            let rhs: Vec<f64> = (0..n).map(|i| 6.0 * (d[i] - d[(i + n - 1) % n])).collect();
            let m = solve_cyclic_tridiagonal(&sub, &diag, &sup, &rhs);
            for i in 0..n {
                let (mi, mj) = (m[i], m[(i + 1) % n]);
                coef[i][c] = [y[i], d[i] - h[i] * (2.0 * mi + mj) / 6.0, 0.5 * mi, (mj - mi) / (6.0 * h[i])];
            }
        }
        PeriodicSpline { knots, length: s, coef }
    }

    /// The period (total arc length).
    pub fn length(&self) -> f64 {
        self.length
    }

    /// Number of segments (= number of fitted points).
    pub fn segments(&self) -> usize {
        self.knots.len()
    }

    /// Knot parameter of point `i`.
    pub fn knot(&self, i: usize) -> f64 {
        self.knots[i]
    }

    /// Index of the segment that holds `s`.
    pub fn segment_of(&self, s: f64) -> usize {
        self.locate(s).0
    }

    /// Parameter span of segment `i`.
    pub fn segment_span(&self, i: usize) -> f64 {
        self.knots.get(i + 1).copied().unwrap_or(self.length) - self.knots[i]
    }

    /// Maps any `s` to `[0, length)`.
    pub fn wrap(&self, s: f64) -> f64 {
        let w = s.rem_euclid(self.length);
        if w >= self.length {
            0.0
        } else {
            w
        }
    }

    /// Segment index and local parameter of `s`.
    #[inline]
    fn locate(&self, s: f64) -> (usize, f64) {
        let s = self.wrap(s);
        let i = self.knots.partition_point(|&k| k <= s).saturating_sub(1);
        (i, s - self.knots[i])
    }

    /// Position, first and second derivative with respect to `s`.
    #[inline]
    pub fn eval(&self, s: f64) -> ([f64; 2], [f64; 2], [f64; 2]) {
        let (i, t) = self.locate(s);
        let mut p = [0.0; 2];
        let mut d1 = [0.0; 2];
        let mut d2 = [0.0; 2];
        for c in 0..2 {
            let [a, b, cc, d] = self.coef[i][c];
            p[c] = a + t * (b + t * (cc + t * d));
            d1[c] = b + t * (2.0 * cc + 3.0 * d * t);
            d2[c] = 2.0 * cc + 6.0 * d * t;
        }
        (p, d1, d2)
    }

    /// Arc length of segment `i`, by 5-point Gauss-Legendre quadrature of `|c'|`.
    fn segment_length(&self, i: usize) -> f64 {
        let h = self.segment_span(i);
        GL5.iter()
            .map(|&(x, w)| {
                let t = x * h;
                let mut sp = 0.0;
                for c in 0..2 {
                    let [_, b, cc, d] = self.coef[i][c];
                    let v = b + t * (2.0 * cc + 3.0 * d * t);
                    sp += v * v;
                }
                w * sp.sqrt()
            })
            .sum::<f64>()
            * h
    }
}

/// Euclidean distance of two points.
pub(super) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Solves a cyclic tridiagonal system (Sherman-Morrison on the Thomas algorithm).
///
/// Row `i` reads `sub[i] x[i-1] + diag[i] x[i] + sup[i] x[i+1] = rhs[i]`, indices modulo `n`.
fn solve_cyclic_tridiagonal(sub: &[f64], diag: &[f64], sup: &[f64], rhs: &[f64]) -> Vec<f64> {
    let n = diag.len();
    let beta = sub[0]; // A[0][n-1]
    let alpha = sup[n - 1]; // A[n-1][0]
    let gamma = -diag[0];
    let mut bb = diag.to_vec();
    bb[0] -= gamma;
    bb[n - 1] -= alpha * beta / gamma;
    let x = solve_tridiagonal(sub, &bb, sup, rhs);
    let mut u = vec![0.0; n];
    u[0] = gamma;
    u[n - 1] = alpha;
    let z = solve_tridiagonal(sub, &bb, sup, &u);
    let fact = (x[0] + beta * x[n - 1] / gamma) / (1.0 + z[0] + beta * z[n - 1] / gamma);
    x.iter().zip(&z).map(|(xi, zi)| xi - fact * zi).collect()
}

/// Thomas algorithm; `sub[0]` and `sup[n-1]` are ignored.
fn solve_tridiagonal(sub: &[f64], diag: &[f64], sup: &[f64], rhs: &[f64]) -> Vec<f64> {
    let n = diag.len();
    let mut c = vec![0.0; n];
    let mut x = vec![0.0; n];
    let mut beta = diag[0];
    x[0] = rhs[0] / beta;
    for i in 1..n {
        c[i] = sup[i - 1] / beta;
        beta = diag[i] - sub[i] * c[i];
        x[i] = (rhs[i] - sub[i] * x[i - 1]) / beta;
    }
    for i in (0..n - 1).rev() {
        x[i] -= c[i + 1] * x[i + 1];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclic_solver_matches_dense_product() {
        let n = 7;
        let sub: Vec<f64> = (0..n).map(|i| 0.3 + 0.1 * i as f64).collect();
        let sup: Vec<f64> = (0..n).map(|i| 0.7 - 0.05 * i as f64).collect();
        let diag: Vec<f64> = (0..n).map(|i| 3.0 + 0.2 * i as f64).collect();
        let rhs: Vec<f64> = (0..n).map(|i| (i as f64).sin() + 1.0).collect();
        let x = solve_cyclic_tridiagonal(&sub, &diag, &sup, &rhs);
        for i in 0..n {
            let r = sub[i] * x[(i + n - 1) % n] + diag[i] * x[i] + sup[i] * x[(i + 1) % n];
            assert!((r - rhs[i]).abs() < 1e-12, "row {i}: {r} vs {}", rhs[i]);
        }
    }

    #[test]
    fn circle_is_reproduced_with_unit_speed() {
        let n = 200;
        let r = 1.3;
        let pts: Vec<[f64; 2]> = (0..n)
            .map(|i| {
                let a = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
                [r * a.cos(), r * a.sin()]
            })
            .collect();
        let sp = PeriodicSpline::fit(&pts);
        let exact = 2.0 * std::f64::consts::PI * r;
        assert!((sp.length() - exact).abs() < 1e-6, "length {} vs {exact}", sp.length());
        for k in 0..1000 {
            let s = sp.length() * k as f64 / 1000.0;
            let (p, d1, _) = sp.eval(s);
            assert!(((p[0].hypot(p[1])) - r).abs() < 1e-7);
            assert!((d1[0].hypot(d1[1]) - 1.0).abs() < 1e-5);
        }
    }
}
