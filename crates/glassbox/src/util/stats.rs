//! Statistics of the project, each defined once: mean, median, quantiles, percentiles, the
//! percentile bootstrap and the Wilcoxon signed-rank test.
//!
//! The median is the mean of the two middle values for an even count; quantiles interpolate
//! linearly between order statistics (Hyndman and Fan's type 7, numpy's default).

use crate::util::rng::Rng;

/// Arithmetic mean (NaN for no values).
pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// The 95% percentile-bootstrap interval of the mean of `v`: `resamples` resamples with
/// replacement from a generator seeded with `seed`; the 2.5% and 97.5% quantiles of the resampled
/// means (linear interpolation between order statistics). One value: a zero-width interval.
pub fn bootstrap_ci(v: &[f64], resamples: usize, seed: u64) -> [f64; 2] {
    bootstrap_ci_of(v, resamples, seed, mean)
}

/// The 95% percentile-bootstrap interval of the statistic `stat` (e.g. [`median`]) of `v`, as
/// [`bootstrap_ci`].
pub fn bootstrap_ci_of(v: &[f64], resamples: usize, seed: u64, stat: impl Fn(&[f64]) -> f64) -> [f64; 2] {
    if v.len() <= 1 {
        let m = stat(v);
        return [m, m];
    }
    let mut rng = Rng::new(seed);
    let n = v.len();
    let mut buf = vec![0.0; n];
    let mut stats: Vec<f64> = (0..resamples)
        .map(|_| {
            for b in buf.iter_mut() {
                *b = v[((rng.uniform() * n as f64) as usize).min(n - 1)];
            }
            stat(&buf)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    [quantile(&stats, 0.025), quantile(&stats, 0.975)]
}

/// The median (mean of the two middle values for an even count; NaN for none).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// The `q` quantile of sorted values (linear interpolation, the "type 7" definition).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Wilcoxon signed-rank test of paired differences `d` (two-sided): zero differences dropped,
/// ties given mean ranks, the normal approximation with continuity and tie correction. Returns
/// the p-value and the matched-pairs rank-biserial correlation `(W+ - W-) / (W+ + W-)`; `None`
/// when no difference is non-zero.
pub fn wilcoxon_signed_rank(d: &[f64]) -> Option<(f64, f64)> {
    let mut nz: Vec<f64> = d.iter().copied().filter(|x| *x != 0.0 && x.is_finite()).collect();
    if nz.is_empty() {
        return None;
    }
    nz.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    let n = nz.len();
    let mut ranks = vec![0.0; n];
    let mut tie_term = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && nz[j + 1].abs() == nz[i].abs() {
            j += 1;
        }
        let r = 0.5 * ((i + 1) + (j + 1)) as f64;
        for rk in &mut ranks[i..=j] {
            *rk = r;
        }
        let t = (j - i + 1) as f64;
        tie_term += t * t * t - t;
        i = j + 1;
    }
    let w_plus: f64 = nz.iter().zip(&ranks).filter(|(x, _)| **x > 0.0).map(|(_, r)| r).sum();
    let total = n as f64 * (n as f64 + 1.0) / 2.0;
    let w_minus = total - w_plus;
    let mean_w = total / 2.0;
    let var = n as f64 * (n as f64 + 1.0) * (2.0 * n as f64 + 1.0) / 24.0 - tie_term / 48.0;
    let p = if var <= 0.0 {
        1.0
    } else {
        let z = ((w_plus - mean_w).abs() - 0.5).max(0.0) / var.sqrt();
        (2.0 * normal_sf(z)).min(1.0)
    };
    Some((p, (w_plus - w_minus) / total))
}

/// Upper tail of the standard normal distribution, `P(Z > z)` (W. J. Cody's erfc rational
/// approximation via `0.5 erfc(z / sqrt 2)`, relative error below 1e-7 here).
pub fn normal_sf(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// Complementary error function (Numerical Recipes' `erfcc`, fractional error < 1.2e-7).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.26551223
            + t * (1.00002368
                + t * (0.37409196
                    + t * (0.09678418
                        + t * (-0.18628806
                            + t * (0.27886807
                                + t * (-1.13520398
                                    + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277)))))))))
            .exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Median, 95th percentile and maximum of a sample (sorted internally; all NaN for none) by
/// [`quantile`].
pub fn percentiles(values: &[f64]) -> (f64, f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    (quantile(&v, 0.5), quantile(&v, 0.95), v[v.len() - 1])
}
