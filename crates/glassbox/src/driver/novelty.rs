//! Whether the library explains the car: a test on the Governor's window.
//!
//! After every update the Governor fits its window twice ([`WindowFit`]): the best blend on the
//! simplex (the library's hull) and the best affine blend (weights summing to 1, signs free: a
//! regime beyond the hull along the library's own directions). Both residuals are RMS per
//! regression row in units of the floor, what the specialists' validation errors and the
//! measurement noise explain. The statistic is what the hull's constraint costs,
//!
//! ```text
//! e = sqrt(max(0, hull^2 - affine^2)) / floor,
//! ```
//!
//! 0 when the best affine blend lies inside the hull (every regime the library spans, and a
//! window mixing two of them), large when the data point outside it. Evidence accumulates as a
//! CUSUM, `S <- min(cap, max(0, S + e^2 - drift))`: the flag is raised when `S >= raise` and
//! cleared when `S` returns to 0, so that a straight, where the data do not excite the grip and
//! `e` falls, does not clear it at once, and a single noisy window does not raise it. Where the
//! flag is up, the affine blend's implied regime says where the data point (`mu 0.33` where the
//! hull saturates at its face, `mu 0.50`). The measurements behind the defaults are in
//! docs/beyond-the-library.md.

use crate::adaptation::governor::WindowFit;
use serde::Serialize;

/// The test's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoveltySettings {
    /// The CUSUM's drift, in `e^2`: samples with `e` below `sqrt(drift)` take evidence away.
    pub drift: f64,
    /// The evidence at which the flag is raised.
    pub raise: f64,
    /// The most evidence kept (how long explained data take to clear the flag: `cap / drift`
    /// samples at `e = 0`).
    pub cap: f64,
    /// Fewest regression rows in the window for a test (right after a surprise cut the window
    /// holds only a few).
    pub min_rows: usize,
}

impl Default for NoveltySettings {
    fn default() -> Self {
        NoveltySettings { drift: 0.25, raise: 4.0, cap: 20.0, min_rows: 10 }
    }
}

impl NoveltySettings {
    /// Checks every value; the error names the setting.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let finite_pos = |v: f64| v.is_finite() && v > 0.0 && v <= 1e6;
        if !finite_pos(self.drift) {
            return Err(crate::Error::setting("novelty.drift", self.drift, "in (0, 1e6]"));
        }
        if !finite_pos(self.raise) {
            return Err(crate::Error::setting("novelty.raise", self.raise, "in (0, 1e6]"));
        }
        if !(finite_pos(self.cap) && self.cap >= self.raise) {
            return Err(crate::Error::setting(
                "novelty.cap",
                self.cap,
                format!("in [novelty.raise = {}, 1e6]", self.raise),
            ));
        }
        if self.min_rows == 0 || self.min_rows > 100_000 {
            return Err(crate::Error::setting("novelty.min_rows", self.min_rows, "in 1..=100000 rows"));
        }
        Ok(())
    }
}

/// What the test says at one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Novelty {
    /// The statistic `e` (NaN when the window is too short or nothing was fitted).
    pub statistic: f64,
    /// The best hull blend's residual over the floor (1: what the library's errors explain).
    pub hull_ratio: f64,
    /// The library does not explain the car (the flag).
    pub unexplained: bool,
    /// Where the data point: the affine blend's implied `(mu, mass, drag)` and grip `mu / mass`
    /// (NaN unless `unexplained`).
    pub beyond: [f64; 3],
    /// See `beyond`.
    pub beyond_grip: f64,
}

impl Novelty {
    /// Nothing tested (no Governor).
    pub const NONE: Novelty = Novelty {
        statistic: f64::NAN,
        hull_ratio: f64::NAN,
        unexplained: false,
        beyond: [f64::NAN; 3],
        beyond_grip: f64::NAN,
    };
}

/// The test's state across samples: the accumulated evidence and the flag.
#[derive(Clone, Debug, Default)]
pub struct NoveltyMonitor {
    settings: NoveltySettings,
    evidence: f64,
    flagged: bool,
}

impl NoveltyMonitor {
    /// A monitor with `settings`.
    pub fn new(settings: NoveltySettings) -> Self {
        NoveltyMonitor { settings, evidence: 0.0, flagged: false }
    }

    /// Whether the flag is up.
    pub fn flagged(&self) -> bool {
        self.flagged
    }

    /// The accumulated evidence `S`.
    pub fn evidence(&self) -> f64 {
        self.evidence
    }

    /// The statistic `e` of `fit` if the window is long enough to test (NaN otherwise).
    pub fn statistic(&self, fit: &WindowFit) -> f64 {
        if fit.rows < self.settings.min_rows || fit.floor.is_nan() || fit.floor <= 0.0 {
            return f64::NAN;
        }
        (fit.hull * fit.hull - fit.affine * fit.affine).max(0.0).sqrt() / fit.floor
    }

    /// One sample's test of `fit`; returns the flag. An untestable window changes nothing.
    pub fn update(&mut self, fit: &WindowFit) -> bool {
        let e = self.statistic(fit);
        if e.is_finite() {
            let s = &self.settings;
            self.evidence = (self.evidence + e * e - s.drift).clamp(0.0, s.cap);
            if self.evidence >= s.raise {
                self.flagged = true;
            } else if self.evidence == 0.0 {
                self.flagged = false;
            }
        }
        self.flagged
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window whose hull residual is `e` floors above an affine fit that explains it.
    fn fit(e: f64, rows: usize) -> WindowFit {
        WindowFit { rows, hull: (e * e + 1.0).sqrt(), affine: 1.0, floor: 1.0 }
    }

    #[test]
    fn evidence_raises_and_clears_the_flag() {
        let s = NoveltySettings { drift: 0.25, raise: 4.0, cap: 6.0, min_rows: 10 };
        let mut m = NoveltyMonitor::new(s);
        assert!((m.statistic(&fit(2.0, 20)) - 2.0).abs() < 1e-12);
        assert!(m.statistic(&fit(2.0, 9)).is_nan(), "too short a window");
        // e = 0.4 (below the drift's 0.5) never accumulates
        for _ in 0..1000 {
            assert!(!m.update(&fit(0.4, 20)));
        }
        assert_eq!(m.evidence(), 0.0);
        // e = 1.6: 2.31 per sample, raised at the second
        assert!(!m.update(&fit(1.6, 20)));
        assert!(m.update(&fit(1.6, 20)));
        for _ in 0..10 {
            m.update(&fit(3.0, 20));
        }
        assert_eq!(m.evidence(), 6.0, "capped");
        // explained data take cap / drift = 24 samples to clear it; a short window changes nothing
        assert!(m.update(&fit(0.0, 5)));
        for _ in 0..23 {
            assert!(m.update(&fit(0.0, 20)));
        }
        assert!(!m.update(&fit(0.0, 20)));
    }

    #[test]
    fn settings_are_checked_by_name() {
        assert!(NoveltySettings::default().validate().is_ok());
        let e = NoveltySettings { drift: 0.0, ..Default::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("novelty.drift"));
        let e = NoveltySettings { cap: 1.0, ..Default::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("novelty.cap"));
    }
}
