//! The sample time of a recorded time axis, and the one check that it agrees with the sample
//! time it is used at: a log at 10 ms read by a Governor that differences at 20 ms, or a run whose
//! rows are not the run's own spacing, compares things that do not correspond. Readers return the
//! disagreement as a warning (the library prints nothing); the CLI shows it.

/// The spacing `t[k+1] - t[k]` of a time axis, s.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spacing {
    /// Median spacing.
    pub median: f64,
    /// Smallest spacing.
    pub min: f64,
    /// Largest spacing.
    pub max: f64,
}

/// Relative tolerance of [`Spacing::disagreement`]: a recorded time column printed with a few
/// digits spaces its rows within this of the nominal sample time.
pub const TOLERANCE: f64 = 0.01;

impl Spacing {
    /// The spacing of the finite, increasing pairs of `t`; `None` with fewer than two times.
    pub fn of(t: &[f64]) -> Option<Self> {
        let mut d: Vec<f64> =
            t.windows(2).map(|w| w[1] - w[0]).filter(|d| d.is_finite() && *d > 0.0).collect();
        if d.is_empty() {
            return None;
        }
        d.sort_by(f64::total_cmp);
        Some(Spacing { median: crate::util::stats::quantile(&d, 0.5), min: d[0], max: d[d.len() - 1] })
    }

    /// `None` when every spacing is within [`TOLERANCE`] of `expected`; otherwise a sentence
    /// naming both: `what`'s sample time and the `used_by`'s, e.g. "`log.csv`'s sample time is
    /// 0.01 s (median; 0.01 to 0.01 s), not the 0.02 s of the Governor".
    pub fn disagreement(&self, what: &str, expected: f64, used_by: &str) -> Option<String> {
        let off = |v: f64| (v - expected).abs() > TOLERANCE * expected;
        if !(off(self.median) || off(self.min) || off(self.max)) {
            return None;
        }
        let g = |v: f64| format!("{:.4}", v).trim_end_matches('0').trim_end_matches('.').to_string();
        let spread = if g(self.min) == g(self.max) {
            String::new()
        } else {
            format!(" (median; {} to {} s)", g(self.min), g(self.max))
        };
        Some(format!(
            "{what}'s sample time is {} s{spread}, not the {} s of {used_by}: the comparison is made at another spacing than the one recorded",
            g(self.median),
            g(expected)
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::Spacing;

    #[test]
    fn a_matching_axis_passes_and_another_spacing_is_named_with_both_values() {
        let at = |h: f64, n: usize| (0..n).map(|k| k as f64 * h).collect::<Vec<_>>();
        let s = Spacing::of(&at(0.02, 50)).unwrap();
        assert!((s.median - 0.02).abs() < 1e-15);
        assert_eq!(s.disagreement("a", 0.02, "b"), None);
        let w = Spacing::of(&at(0.01, 50)).unwrap().disagreement("`log.csv`", 0.02, "the Governor").unwrap();
        assert!(w.contains("sample time is 0.01 s, not the 0.02 s of the Governor"), "{w}");
        // one gap in an otherwise regular log: the median agrees, the largest spacing does not
        let mut t = at(0.02, 50);
        t.extend((0..10).map(|k| 2.0 + k as f64 * 0.02));
        let w = Spacing::of(&t).unwrap().disagreement("x", 0.02, "y").unwrap();
        assert!(w.contains("(median; 0.02 to 1.02 s)"), "{w}");
        assert_eq!(Spacing::of(&[1.0]), None);
        assert_eq!(Spacing::of(&[]), None);
    }
}
