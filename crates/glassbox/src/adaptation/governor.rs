//! The Governor: blend weights on the simplex from recent measurements.
//!
//! Over a sliding window of the last `W` transitions `(x_{k-1}, u_{k-1}) -> x_k` it solves
//!
//! ```text
//! min_w  sum_k || S (x_k - x_{k-1} - Ts sum_i w_i Psi_i(x_{k-1}, u_{k-1})) ||^2 + rho ||w - w_prev||^2
//!        + lambda sum_p (theta_p . (w - w_prev))^2
//! s.t.   w_i >= 0,  sum_i w_i = 1
//! ```
//!
//! over the dynamic states (`vx, vy, omega`), with `S` the inverse output scales so that `omega'`
//! does not dominate, then smooths `w <- alpha w_new + (1 - alpha) w_old`. The small proximal term
//! `rho` (relative to the data's curvature) keeps the problem strictly convex when the window does
//! not excite every specialist (straight driving), so the weights do not drift there.
//!
//! The QP has `N` (8) variables; it is solved exactly by a primal active-set method on the simplex
//! (equality-constrained KKT solves on the free set, blocking-step ratio test, dropping the most
//! negative multiplier), allocation-free after construction.
//!
//! Two Governors ([`GovernorKind`]):
//! * `paper`: the paper's, as above with the Euler prediction `Ts Psi_i(z_{k-1})`, `rho = 1e-6`
//!   and dense weights (kept for the fidelity comparison);
//! * `consistent` (the default): the prediction is the trapezoidal average
//!   `Ts/2 (Psi_i(x_{k-1}, u_{k-1}) + Psi_i(x_k, u_{k-1}))`, second order in `Ts` like the plant's
//!   integrator and still linear in `w` ([`super::Adaptation`] evaluates the end point in the
//!   preparation phase, so the transition ending at `x_k` enters the window one sample later, off
//!   the critical path); among the blends the window cannot tell apart it picks the one nearest
//!   to the previous weights (`rho = 1e-1`; with the optional regime prior `lambda`, off by
//!   default, the one whose implied mass and drag moved least: over the specialists'
//!   standardised masses and drags `theta_p`), smooths with `alpha = 0.2` (the paper: 0.1), and
//!   after the smoothing it keeps at most `support` specialists and zeroes weights below
//!   `threshold` (renormalised), so that the blend is sparse with exact zeros and the gated tapes
//!   skip the others. Where the specialists' own errors are known (the library's validation
//!   RMSE, [`Governor::set_model_error`]) the proximal weight has a floor, so that errors of that
//!   size cannot move the QP's solution by more than `error_move` (0.1): a window that tells the
//!   specialists apart by less than their errors, a steady straight, keeps the blend
//!   ([`Governor::error_floor`]). The measurements behind each choice are in docs/closed-loop.md
//!   ("The Governor in the loop").

/// A direction of the simplex counts as excited when its eigenvalue of the window's Gram matrix
/// is above this fraction of the largest: the data determine it to ~0.1% of the best one.
pub const EXCITATION_CUTOFF: f64 = 1e-6;

/// Which Governor (see the module docs).
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum GovernorKind {
    /// The paper's: Euler regression, tiny proximal term, dense weights.
    Paper,
    /// Trapezoidal regression, proximal to the previous weights, sparse support.
    #[default]
    Consistent,
}

impl GovernorKind {
    /// Parses `paper` or `consistent`.
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        match text.trim() {
            "paper" => Ok(Self::Paper),
            "consistent" => Ok(Self::Consistent),
            other => Err(crate::Error::unknown("governor", other, "consistent, paper")),
        }
    }

    /// The name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Consistent => "consistent",
        }
    }
}

/// Settings of the Governor (the paper's values by default).
#[derive(Clone, Debug, PartialEq)]
pub struct GovernorSettings {
    /// Window length `W` (transitions).
    pub window: usize,
    /// EMA factor `alpha`.
    pub alpha: f64,
    /// Proximal weight relative to the mean diagonal of the data's Gram matrix.
    pub rho: f64,
    /// Per-state output scales of `(vx', vy', omega')` (residuals are divided by them).
    pub scales: [f64; 3],
    /// Sample time, s.
    pub ts: f64,
    /// Which regression (the paper's Euler, or the consistent trapezoidal one).
    pub kind: GovernorKind,
    /// Most specialists kept in the blend after the smoothing (the largest weights).
    pub support: usize,
    /// Weights below this are set to exactly 0 after the smoothing (the rest renormalised).
    pub threshold: f64,
    /// Transitions per regression row `m`: each row is the velocity change over `m` samples,
    /// `x_k - x_{k-m}`, against the sum of the `m` one-step predictions (1: one-step rows). With
    /// noisy measurements a longer span averages the noise out of the predictions (the
    /// errors-in-variables bias; docs/closed-loop.md).
    pub span: usize,
    /// Weight of the regime prior, relative to the mean diagonal of the window's Gram matrix:
    /// `lambda sum_p (theta_p . (w - w_prev))^2` over the specialists' standardised masses and
    /// drags `theta_p` ([`Governor::set_regimes`]). Among the blends the window cannot tell apart
    /// it takes the one whose implied mass and drag moved least: grip changes in a sample (a wet
    /// patch), mass and drag do not. 0 (the default): off. At 0.3 the wet mu is acquired within
    /// 0.7 s on both tracks, but the sparse blend it settles on believes 13% less grip than the
    /// plant has, and 0.1 and 1 fail elsewhere (docs/closed-loop.md, "The regime prior").
    pub regime_prior: f64,
    /// The most the specialists' own prediction errors may move the QP's solution, in the
    /// Euclidean norm of the weight change (0: off). With the errors' size known
    /// ([`Governor::set_model_error`]: the library's validation RMSE), the proximal weight is
    /// kept at least at `||e||^2 / delta^2`, `||e||` the window's residual norm that errors of
    /// that size can make: a fit of model error alone then moves the weights by at most `delta`,
    /// below the [`ENTER`] pull a specialist needs to join the blend. What the data determine
    /// beyond the specialists' errors (a real shift) is not held back. 0.1 (the default): on the
    /// ETHZ start straight the racing library's nominal specialist (errors 1e-3 m/s^2, within its
    /// validation RMSE) no longer pulls a wet specialist in (docs/closed-loop.md, "The model-error
    /// floor"); exact models (tier 1, 2) have no error and are unchanged.
    pub error_move: f64,
    /// The surprise that cuts the window (0: off): when the newest transition misses the current
    /// blend's trapezoidal prediction by more than this, in the scaled residual norm
    /// `||S (x_k - x_{k-1} - Ts/2 (a(z_{k-1}) + a(x_k, u_{k-1})))|| / Ts` (`a` the blend's
    /// accelerations, `S` the inverse output scales), the regime has changed under the window:
    /// its older transitions describe another car. [`super::Adaptation`] checks it at the
    /// feedback, and [`Governor::update_surprised`] drops the transitions before it and re-fits
    /// at once, unsmoothed, so that the next solve (not the one after) plans with the new
    /// regime. 0.1 (the default): the nominal residual stays below 0.04 on both tracks,
    /// tracking and racing, tiers 1 and 3b, and a shift's first transition is at 0.14-0.57
    /// (docs/closed-loop.md, "The surprise"); learned specialists are checked only inside their
    /// training box ([`super::Adaptation::set_library`]); noisy measurements turn it off
    /// ([`GovernorSettings::on_noisy_measurements`]: one transition's noise is above it).
    pub surprise: f64,
    /// The proximal weight of a surprised fit, relative as `rho` (the model-error floor still
    /// applies): the previous weights are known to be wrong in the directions the new transition
    /// excites, so they pull less. With `rho` (0.1) there, one transition left a tenth of the
    /// nominal weight in the blend (the built-in track's wet shift at a corner exit: implied mu
    /// 0.57 until the next corner, 4.4 s later); 1e-2 (the default) and 1e-3 reach 0.500 in that
    /// transition on both tracks, tiers 1 and 3b (docs/closed-loop.md, "The surprise"). The
    /// directions the transition does not excite keep the previous weights either way.
    pub surprise_rho: f64,
}

impl Default for GovernorSettings {
    /// The consistent Governor.
    fn default() -> Self {
        GovernorSettings {
            window: 20,
            alpha: 0.2,
            rho: 1e-1,
            scales: [1.0; 3],
            ts: 0.02,
            kind: GovernorKind::Consistent,
            support: 3,
            threshold: 0.02,
            span: 1,
            regime_prior: 0.0,
            error_move: 0.1,
            surprise: 0.1,
            surprise_rho: 1e-2,
        }
    }
}

impl GovernorSettings {
    /// The paper's Governor: Euler regression, `alpha = 0.1`, `rho = 1e-6`, dense weights, no
    /// model-error floor.
    pub fn paper() -> Self {
        GovernorSettings {
            alpha: 0.1,
            rho: 1e-6,
            kind: GovernorKind::Paper,
            support: usize::MAX,
            threshold: 0.0,
            regime_prior: 0.0,
            error_move: 0.0,
            surprise: 0.0,
            ..Self::default()
        }
    }

    /// The settings for noisy measurements (Tier 2, `--measurement-noise`): the consistent
    /// Governor with its default smoothing and proximal weight smooths more slowly there (alpha
    /// 0.1, rho 1e-2): with the EKF on ETHZ, 100 seeds, the faster pair (alpha 0.2, rho 1e-1) lost
    /// the fleet track in 11 runs, this one in 5 (docs/closed-loop.md); and the default surprise
    /// is off (sigma 0.05 puts one transition's residual far above it). Settings changed from
    /// the defaults, and the paper's Governor, are kept as they are.
    pub fn on_noisy_measurements(&self) -> Self {
        let d = Self::default();
        let mut s = self.clone();
        if self.kind == GovernorKind::Consistent && self.alpha == d.alpha && self.rho == d.rho {
            s.alpha = 0.1;
            s.rho = 1e-2;
        }
        if self.kind == GovernorKind::Consistent && self.surprise == d.surprise {
            s.surprise = 0.0;
        }
        s
    }

    /// The settings of `kind` (its defaults), with `scales`.
    pub fn of(kind: GovernorKind, scales: [f64; 3]) -> Self {
        let base = if kind == GovernorKind::Paper { Self::paper() } else { Self::default() };
        GovernorSettings { scales, ..base }
    }

    /// Checks the settings for `n` specialists; the error names the field.
    pub fn validate(&self, n: usize) -> Result<(), crate::Error> {
        if self.window == 0 || self.window > 100_000 {
            return Err(crate::Error::setting("governor.window", self.window, "in 1..=100000 transitions"));
        }
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(crate::Error::setting("governor.alpha", self.alpha, "in (0, 1]"));
        }
        if !(self.rho.is_finite() && self.rho >= 0.0) {
            return Err(crate::Error::setting("governor.rho", self.rho, "finite and >= 0"));
        }
        if self.scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(crate::Error::setting(
                "governor.scales",
                format!("{:?}", self.scales),
                "finite and positive",
            ));
        }
        if self.support == 0 || (self.support != usize::MAX && self.support > n) {
            return Err(crate::Error::setting(
                "governor.support",
                self.support,
                format!("in 1..={n} (the library's specialists)"),
            ));
        }
        if !(self.threshold.is_finite() && (0.0..0.5).contains(&self.threshold)) {
            return Err(crate::Error::setting("governor.threshold", self.threshold, "in [0, 0.5)"));
        }
        if !(self.ts.is_finite() && self.ts > 0.0) {
            return Err(crate::Error::setting("governor.ts", self.ts, "finite and positive, s"));
        }
        if !(self.regime_prior.is_finite() && (0.0..=1e6).contains(&self.regime_prior)) {
            return Err(crate::Error::setting("governor.regime_prior", self.regime_prior, "in [0, 1e6]"));
        }
        if !(self.error_move.is_finite() && (0.0..=1.0).contains(&self.error_move)) {
            return Err(crate::Error::setting(
                "governor.error_move",
                self.error_move,
                "in [0, 1] (0: off), a weight change",
            ));
        }
        if !(self.surprise.is_finite() && self.surprise >= 0.0) {
            return Err(crate::Error::setting(
                "governor.surprise",
                self.surprise,
                "finite and >= 0 (0: off), a scaled residual",
            ));
        }
        if !(self.surprise_rho.is_finite() && self.surprise_rho >= 0.0) {
            return Err(crate::Error::setting("governor.surprise_rho", self.surprise_rho, "finite and >= 0"));
        }
        if self.span == 0 || self.span > 1000 {
            return Err(crate::Error::setting("governor.span", self.span, "in 1..=1000 transitions"));
        }
        Ok(())
    }
}

/// Why an update was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateStatus {
    /// The weights were re-estimated.
    Updated,
    /// A non-finite measurement or prediction: the transition was rejected, weights unchanged.
    Rejected,
}

/// The Governor: a window of transitions, the simplex QP and the smoothed weights.
#[derive(Clone, Debug)]
pub struct Governor {
    /// The settings it was built with.
    pub settings: GovernorSettings,
    n: usize,
    /// Ring buffer of the last `W + m - 1` transitions, per transition: observed `dv` (3), then
    /// `Ts Psi_i` (3 per specialist).
    buf: Vec<f64>,
    cap: usize,
    len: usize,
    head: usize,
    /// One regression row (the sum of `m` transitions).
    row: Vec<f64>,
    weights: Vec<f64>,
    w_new: Vec<f64>,
    /// The data's normal matrix (without the proximal term) and right-hand side.
    g_data: Vec<f64>,
    /// Scratch of [`Governor::excitation`] (`n x n` and `n`), so that it allocates nothing.
    ex_m: Vec<f64>,
    ex_mean: Vec<f64>,
    g: Vec<f64>,
    c: Vec<f64>,
    qp: SimplexQp,
    /// Specialists taken out of the blend (weight pinned at exactly 0).
    excluded: Vec<bool>,
    /// The regime prior's directions, `n` values each: the specialists' standardised masses and
    /// drags (none until [`Governor::set_regimes`]).
    prior: Vec<f64>,
    /// The specialists' prediction error per output `(vx', vy', omega')`, physical units (0 until
    /// [`Governor::set_model_error`]).
    model_error: [f64; 3],
    /// Transitions added since the window was last cut at a surprise (`None`: never cut).
    since_cut: Option<usize>,
    /// The data's right-hand side (without the proximal and prior terms) and `sum |S dv|^2` over
    /// the window's rows: with `g_data` the window's residual `R(w)` at any weights.
    c_data: Vec<f64>,
    y2: f64,
    /// The best blend of the window on the simplex without the proximal term (its own QP), and
    /// the best affine blend (the simplex's sign constraints dropped), with its scratch.
    ls_qp: SimplexQp,
    w_ls: Vec<f64>,
    w_aff: Vec<f64>,
    aff_m: Vec<f64>,
    aff_b: Vec<f64>,
    aff_one: Vec<f64>,
    /// The measurement noise on the velocities the window's rows difference (0: exact).
    noise: [f64; 3],
    /// The specialists' errors are known ([`Governor::set_model_error`]): without them the
    /// window test has no floor and is off.
    floor_known: bool,
    fit: WindowFit,
}

/// How well the window's transitions are explained: by the best blend on the simplex (the
/// library's hull) and by the best affine blend (weights summing to 1, signs free: a regime
/// beyond the hull along the library's directions), against what the specialists' own errors and
/// the measurement noise explain ([`Governor::window_fit`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WindowFit {
    /// Regression rows in the window (0: nothing fitted yet).
    pub rows: usize,
    /// RMS scaled residual per row of the best simplex blend, `sqrt(R(w_hull) / rows)`.
    pub hull: f64,
    /// The same of the best affine blend (`<= hull`).
    pub affine: f64,
    /// What the specialists' errors and the noise explain per row (the same units).
    pub floor: f64,
}

impl WindowFit {
    /// `hull / floor`: 1 where the library explains the window as well as its own errors allow;
    /// NaN before anything was fitted.
    pub fn ratio(&self) -> f64 {
        if self.rows == 0 {
            f64::NAN
        } else {
            self.hull / self.floor
        }
    }
}

/// The affine fit's ridge toward the best hull blend, relative to the data's mean curvature, on
/// exact measurements: only the directions the window does not excite stay at the hull (ETHZ,
/// mu 0.35 and 0.25: the affine blend implies mu 0.340 and 0.269).
pub const AFFINE_RIDGE: f64 = 1e-3;

/// The same on noisy measurements ([`Governor::set_measurement_noise`]): 1e-3 chased the noise out
/// of the hull (Tier 2, sigma 0.05, nominal: flags in 5 of 10 seeds, implied mu below 0); at 1e-1
/// none in those seeds, and the test sees only a shift whose misfit stands above the noise.
pub const AFFINE_RIDGE_NOISY: f64 = 1e-1;

/// The smallest residual per row the window test takes as explained, relative to the output
/// scales times `Ts` (1%): exact specialists (tier 1) have no validation error, but a blend of
/// regimes is exact only where the regime enters linearly (`mu`; not `mass`).
pub const FIT_FLOOR: f64 = 0.01;

impl Governor {
    /// A Governor for `n` specialists starting at `initial` weights (on the simplex).
    pub fn new(settings: GovernorSettings, initial: &[f64]) -> Result<Self, crate::Error> {
        let n = initial.len();
        let sum: f64 = initial.iter().sum();
        if n == 0 || initial.iter().any(|w| !(w.is_finite() && *w >= 0.0)) || (sum - 1.0).abs() > 1e-9 {
            return Err(crate::Error::setting(
                "governor.initial",
                format!("{initial:?}"),
                "weights on the simplex",
            ));
        }
        settings.validate(n)?;
        let stride = 3 + 3 * n;
        let cap = settings.window + settings.span - 1;
        Ok(Governor {
            buf: vec![0.0; cap * stride],
            settings,
            n,
            cap,
            len: 0,
            head: 0,
            row: vec![0.0; stride],
            weights: initial.to_vec(),
            w_new: initial.to_vec(),
            g_data: vec![0.0; n * n],
            ex_m: vec![0.0; n * n],
            ex_mean: vec![0.0; n],
            g: vec![0.0; n * n],
            c: vec![0.0; n],
            qp: SimplexQp::new(n),
            excluded: vec![false; n],
            prior: Vec::with_capacity(2 * n),
            model_error: [0.0; 3],
            since_cut: None,
            c_data: vec![0.0; n],
            y2: 0.0,
            ls_qp: SimplexQp::new(n),
            w_ls: initial.to_vec(),
            w_aff: initial.to_vec(),
            aff_m: vec![0.0; n * n],
            aff_b: vec![0.0; n],
            aff_one: vec![0.0; n],
            noise: [0.0; 3],
            floor_known: false,
            fit: WindowFit::default(),
        })
    }

    /// The specialists' regimes, in weight order, for the regime prior
    /// ([`GovernorSettings::regime_prior`]): its directions are the masses and the drags, each
    /// centred and divided by its standard deviation over the library (the prior is then in units
    /// of the library's spread, and a constant offset, which the simplex cancels, does not
    /// matter). A parameter the library does not vary, or does not record (non-finite), gives no
    /// direction. Refused (`false`, nothing set) when the count is not one per specialist.
    pub fn set_regimes(&mut self, regimes: &[crate::vehicle::Regime]) -> bool {
        if regimes.len() != self.n {
            return false;
        }
        self.prior.clear();
        for theta in [|r: &crate::vehicle::Regime| r.mass, |r: &crate::vehicle::Regime| r.drag] {
            let v: Vec<f64> = regimes.iter().map(theta).collect();
            if !v.iter().all(|x| x.is_finite()) {
                continue;
            }
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt();
            if sd > 1e-12 * m.abs().max(1.0) {
                self.prior.extend(v.iter().map(|x| (x - m) / sd));
            }
        }
        true
    }

    /// The size of the specialists' own prediction errors per output `(vx', vy', omega')`, in
    /// physical units (the library's validation RMSE,
    /// [`crate::specialist::tier::SpecialistSet::model_error`]): the floor under the proximal
    /// weight ([`GovernorSettings::error_move`]). Refused (`false`, nothing set) unless finite and
    /// non-negative.
    pub fn set_model_error(&mut self, sigma: [f64; 3]) -> bool {
        if !sigma.iter().all(|s| s.is_finite() && *s >= 0.0) {
            return false;
        }
        self.model_error = sigma;
        self.floor_known = true;
        true
    }

    /// The proximal weight's floor for the current window: `||e||^2 / delta^2`, with `||e||^2 =
    /// rows (m Ts)^2 sum_d (sigma_d / s_d)^2` the squared residual norm the specialists' errors can
    /// make over the window's rows (each the sum of `m` transitions; the error systematic: at a
    /// steady state every row carries the same one). Why this bounds the move: when the previous
    /// weights fit the data but for a residual `e`, the QP's step `dw` (on the simplex, which holds
    /// `dw = 0`) has `||e - Psi dw||^2 + rho ||dw||^2 <= ||e||^2`, so `||dw|| <= ||e|| /
    /// sqrt(rho)`, at most `delta` at this floor (without the simplex, `||e|| / (2 sqrt(rho))`).
    /// 0 when off or without errors.
    pub fn error_floor(&self) -> f64 {
        let delta = self.settings.error_move;
        if delta <= 0.0 || self.len == 0 {
            return 0.0;
        }
        let (span, rows) = self.rows();
        let st = span as f64 * self.settings.ts;
        let e2: f64 = rows as f64
            * (0..3).map(|d| (st * self.model_error[d] / self.settings.scales[d]).powi(2)).sum::<f64>();
        e2 / (delta * delta)
    }

    /// The standard deviation of the measurement noise on `(vx, vy, omega)` the window's rows
    /// difference (0, the default: exact measurements), for the window test's floor
    /// ([`Governor::window_fit`]). Refused (`false`) unless finite and non-negative.
    pub fn set_measurement_noise(&mut self, sigma: [f64; 3]) -> bool {
        if !sigma.iter().all(|s| s.is_finite() && *s >= 0.0) {
            return false;
        }
        self.noise = sigma;
        true
    }

    /// How well the library explains the window after the last update ([`WindowFit`]; no rows
    /// when the specialists' errors are unknown, [`Governor::set_model_error`]: a library that
    /// records none, such as one brought from elsewhere, cannot be tested). Its
    /// floor per row is `sqrt(sum_d ((m Ts sigma_d)^2 + 2 n_d^2 + (FIT_FLOOR Ts)^2) / s_d^2)`
    /// with `sigma_d` the specialists' validation errors, `n_d` the measurement noise (a velocity
    /// change differences two measurements), `s_d` the output scales.
    pub fn window_fit(&self) -> WindowFit {
        self.fit
    }

    /// Whether the window test runs: the specialists' errors are known.
    pub fn window_test_on(&self) -> bool {
        self.floor_known
    }

    /// The best affine blend of the window (weights sum to 1, signs free), after the last update:
    /// where the data point when the hull cannot explain them.
    pub fn affine_weights(&self) -> &[f64] {
        &self.w_aff
    }

    /// The best blend of the window on the simplex without the proximal term.
    pub fn hull_weights(&self) -> &[f64] {
        &self.w_ls
    }

    /// The window's scaled residual `R(w) = sum_rows |S (dv - Ts Psi w)|^2` at weights `w`.
    fn residual(&self, w: &[f64]) -> f64 {
        let n = self.n;
        let mut r = self.y2;
        for i in 0..n {
            r -= 2.0 * self.c_data[i] * w[i];
            for j in 0..n {
                r += w[i] * self.g_data[i * n + j] * w[j];
            }
        }
        r.max(0.0)
    }

    /// The window test after an update: the best simplex blend without the proximal term, the
    /// best affine blend near it (a ridge toward it, [`AFFINE_RIDGE`] or [`AFFINE_RIDGE_NOISY`]), and their residuals against the floor.
    fn fit_window(&mut self, mean_diag: f64) {
        if !self.floor_known {
            return;
        }
        let n = self.n;
        let (span, rows) = self.rows();
        // the simplex fit: the data alone, a vanishing ridge for the directions not excited
        self.g.copy_from_slice(&self.g_data);
        self.c.copy_from_slice(&self.c_data);
        let ridge = 1e-9 * mean_diag.max(1e-300);
        for i in 0..n {
            self.g[i * n + i] += ridge;
            self.c[i] += ridge * self.weights[i];
        }
        self.w_ls.copy_from_slice(&self.weights);
        self.ls_qp.solve(&self.g, &self.c, &mut self.w_ls);
        // the affine fit: (G + eps I) w = c + eps w_ls + lambda 1, 1'w = 1 (excluded pinned at 0)
        let ridge_rel = if self.noise.iter().any(|n| *n > 0.0) { AFFINE_RIDGE_NOISY } else { AFFINE_RIDGE };
        let eps = ridge_rel * mean_diag.max(1e-300);
        for i in 0..n {
            for j in 0..n {
                let open = !self.excluded[i] && !self.excluded[j];
                self.aff_m[i * n + j] = if open { self.g_data[i * n + j] } else { 0.0 };
            }
            if self.excluded[i] {
                self.aff_m[i * n + i] = 1.0;
                self.aff_b[i] = 0.0;
                self.aff_one[i] = 0.0;
            } else {
                self.aff_m[i * n + i] += eps;
                self.aff_b[i] = self.c_data[i] + eps * self.w_ls[i];
                self.aff_one[i] = 1.0;
            }
        }
        // the QP's dense kernels (the trainer uses them too)
        use crate::control::qp::riccati::{chol_solve, cholesky};
        if cholesky(&mut self.aff_m, n) {
            chol_solve(&self.aff_m, n, &mut self.aff_b);
            chol_solve(&self.aff_m, n, &mut self.aff_one);
            let sb: f64 = self.aff_b.iter().sum();
            let so: f64 = self.aff_one.iter().sum();
            let lambda = (1.0 - sb) / so;
            for i in 0..n {
                self.w_aff[i] = self.aff_b[i] + lambda * self.aff_one[i];
            }
        } else {
            self.w_aff.copy_from_slice(&self.w_ls);
        }
        let st = span as f64 * self.settings.ts;
        let floor2: f64 = (0..3)
            .map(|d| {
                let e = st * self.model_error[d];
                let f = FIT_FLOOR * self.settings.ts * self.settings.scales[d];
                (e * e + 2.0 * self.noise[d] * self.noise[d] + f * f) / self.settings.scales[d].powi(2)
            })
            .sum();
        let per = |r: f64| (r / rows as f64).sqrt();
        let hull = per(self.residual(&self.w_ls));
        let affine = per(self.residual(&self.w_aff)).min(hull);
        self.fit = WindowFit { rows, hull, affine, floor: floor2.sqrt() };
    }

    /// The smoothed weights.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Takes specialist `i` out of the blend for good: its weight becomes exactly 0 (the others are
    /// renormalised), the QP keeps it there, and its values are ignored (they may be NaN). With
    /// the gated tapes a zero weight also means its graph is not evaluated. Refused (`false`) for
    /// the last specialist left.
    pub fn exclude(&mut self, i: usize) -> bool {
        if i >= self.n || self.excluded[i] || self.excluded.iter().filter(|e| !**e).count() <= 1 {
            return false;
        }
        self.excluded[i] = true;
        self.qp.set_fixed(i, true);
        self.ls_qp.set_fixed(i, true);
        self.weights[i] = 0.0;
        let sum: f64 = self.weights.iter().sum();
        let open = self.excluded.iter().filter(|e| !**e).count() as f64;
        for (k, w) in self.weights.iter_mut().enumerate() {
            *w = if self.excluded[k] {
                0.0
            } else if sum > 0.0 {
                *w / sum
            } else {
                1.0 / open
            };
        }
        // the window's stored values of the excluded specialist no longer count
        let stride = 3 + 3 * self.n;
        for row in self.buf.chunks_mut(stride) {
            row[3 + 3 * i..6 + 3 * i].fill(0.0);
        }
        true
    }

    /// Which specialists are out of the blend.
    pub fn excluded(&self) -> &[bool] {
        &self.excluded
    }

    /// Adds the transition with observed velocity change `dv = v_k - v_{k-1}` and the specialists'
    /// accelerations `psi[i] = Psi_i(x_{k-1}, u_{k-1})`, re-estimates and smooths the weights.
    pub fn update(&mut self, dv: &[f64; 3], psi: &[[f64; 3]]) -> UpdateStatus {
        self.add_and_fit(dv, psi, false)
    }

    /// [`Governor::update`] for a transition that surprised the blend
    /// ([`GovernorSettings::surprise`]): the window is cut first, so that only this transition and
    /// those after it count (unless it was cut less than a window ago: then it already holds
    /// only transitions since the change, and keeps them), the proximal weight is
    /// [`GovernorSettings::surprise_rho`], and the new weights are taken unsmoothed.
    pub fn update_surprised(&mut self, dv: &[f64; 3], psi: &[[f64; 3]]) -> UpdateStatus {
        self.add_and_fit(dv, psi, true)
    }

    /// Transitions added since the window was last cut at a surprise (`None`: never cut).
    pub fn since_cut(&self) -> Option<usize> {
        self.since_cut
    }

    fn add_and_fit(&mut self, dv: &[f64; 3], psi: &[[f64; 3]], surprised: bool) -> UpdateStatus {
        let n = self.n;
        let finite = psi
            .iter()
            .enumerate()
            .all(|(i, p)| self.excluded.get(i) == Some(&true) || p.iter().all(|v| v.is_finite()));
        if psi.len() != n || !finite || !dv.iter().all(|v| v.is_finite()) {
            return UpdateStatus::Rejected;
        }
        let stride = 3 + 3 * n;
        if surprised && self.since_cut.is_none_or(|c| c >= self.cap) {
            self.len = 0;
            self.head = 0;
            self.since_cut = Some(0);
        }
        if let Some(c) = &mut self.since_cut {
            *c += 1;
        }
        let row = &mut self.buf[self.head * stride..(self.head + 1) * stride];
        row[..3].copy_from_slice(dv);
        for (i, p) in psi.iter().enumerate() {
            for d in 0..3 {
                row[3 + 3 * i + d] = if self.excluded[i] { 0.0 } else { self.settings.ts * p[d] };
            }
        }
        self.head = (self.head + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
        self.normal_equations();
        let mean_diag = (0..n).map(|i| self.g[i * n + i]).sum::<f64>() / n as f64;
        let rel = if surprised { self.settings.surprise_rho } else { self.settings.rho };
        let rho = (rel * mean_diag.max(1e-300)).max(self.error_floor());
        for i in 0..n {
            self.g[i * n + i] += rho;
            self.c[i] += rho * self.weights[i];
        }
        // the regime prior: lambda (theta . (w - w_prev))^2 for each direction theta
        let lam = self.settings.regime_prior * mean_diag.max(1e-300);
        if lam > 0.0 {
            for d in self.prior.chunks_exact(n) {
                let before: f64 = d.iter().zip(&self.weights).map(|(a, b)| a * b).sum();
                for i in 0..n {
                    for j in 0..n {
                        self.g[i * n + j] += lam * d[i] * d[j];
                    }
                    self.c[i] += lam * d[i] * before;
                }
            }
        }
        self.w_new.copy_from_slice(&self.weights);
        self.qp.solve(&self.g, &self.c, &mut self.w_new);
        let a = if surprised { 1.0 } else { self.settings.alpha };
        for (w, wn) in self.weights.iter_mut().zip(&self.w_new) {
            *w = a * wn + (1.0 - a) * *w;
        }
        sparsify(&mut self.weights, &self.w_new, self.settings.support, self.settings.threshold);
        self.fit_window(mean_diag);
        UpdateStatus::Updated
    }

    /// Specialists with a non-zero weight.
    pub fn active(&self) -> usize {
        self.weights.iter().filter(|w| **w != 0.0).count()
    }

    /// How much the window excites the blend: the numerical rank (eigenvalues above
    /// [`EXCITATION_CUTOFF`] times the largest) of the scaled prediction
    /// differences `Ts (Psi_i - Psi_j)` over the window (directions the data can tell apart, of
    /// `n - 1`), and the ratio of the largest to the smallest eigenvalue of their Gram matrix
    /// kept in that rank (1 for one direction; infinite for none).
    pub fn excitation(&mut self) -> (usize, f64) {
        let n = self.n;
        if self.len == 0 || n < 2 {
            return (0, f64::INFINITY);
        }
        // the data's Gram matrix G, once; P = I - 11'/n projects onto the simplex's tangent space:
        // P G P = G - (row means) - (column means) + (grand mean); its eigenvalues by Jacobi
        let (m, rmean) = (&mut self.ex_m, &mut self.ex_mean);
        m.copy_from_slice(&self.g_data);
        for i in 0..n {
            rmean[i] = m[i * n..(i + 1) * n].iter().sum::<f64>() / n as f64;
        }
        let tmean = rmean.iter().sum::<f64>() / n as f64;
        for i in 0..n {
            for j in 0..n {
                m[i * n + j] += tmean - rmean[i] - rmean[j];
            }
        }
        symmetric_eigenvalues(m, n);
        let ev = (0..n).map(|i| m[i * n + i]);
        let top = ev.clone().fold(0.0, f64::max);
        if top <= 0.0 {
            return (0, f64::INFINITY);
        }
        let kept = ev.filter(|e| *e > EXCITATION_CUTOFF * top);
        let low = kept.clone().fold(f64::INFINITY, f64::min);
        (kept.count(), top / low)
    }

    /// The transitions per regression row and the rows of the window as it is (`len - m + 1`;
    /// fewer transitions than `m`: one row of them all). `len >= 1`.
    fn rows(&self) -> (usize, usize) {
        let span = self.settings.span.min(self.len);
        (span, self.len + 1 - span)
    }

    /// The normal equations of the window's scaled residuals into `g_data`, `c`, and `g` (a copy
    /// of `g_data`, the proximal term added by the caller). With span 1 every stored transition
    /// is a row, in storage order; with span `m` the rows are the sums of `m` consecutive
    /// transitions, oldest first (`len - m + 1` rows, at most `W`; fewer transitions than `m`:
    /// one row of them all).
    fn normal_equations(&mut self) {
        let n = self.n;
        let stride = 3 + 3 * n;
        self.g.fill(0.0);
        self.c.fill(0.0);
        self.y2 = 0.0;
        let (span, rows) = self.rows();
        for k in 0..rows {
            let r: &[f64] = if self.settings.span == 1 {
                &self.buf[k * stride..(k + 1) * stride]
            } else {
                // chronological: transition t of the len stored is at (head - len + t) mod cap
                let start = (self.head + self.cap - self.len + k) % self.cap;
                self.row.fill(0.0);
                for t in 0..span {
                    let at = (start + t) % self.cap;
                    for (acc, v) in self.row.iter_mut().zip(&self.buf[at * stride..(at + 1) * stride]) {
                        *acc += v;
                    }
                }
                &self.row
            };
            for d in 0..3 {
                let s2 = 1.0 / (self.settings.scales[d] * self.settings.scales[d]);
                add_observation((&mut self.g, &mut self.c), |i| r[3 + 3 * i + d], r[d], s2);
                self.y2 += s2 * r[d] * r[d];
            }
        }
        self.g_data.copy_from_slice(&self.g);
        self.c_data.copy_from_slice(&self.c);
    }
}

/// A specialist enters the blend when the QP's solution gives it `ENTER` times the threshold (a
/// hysteresis: a weak, noisy pull does not add a specialist; docs/closed-loop.md).
pub const ENTER: f64 = 10.0;

/// Keeps the `support` largest smoothed weights `w`, zeroes those below `threshold` that the QP's
/// solution `wanted` does not hold at [`ENTER`] times the threshold (a specialist entering the
/// blend is kept while the smoothing ramps it up; one leaving it is cut once it decays below the
/// threshold), and renormalises the rest to the simplex (the largest weight always stays). Exact
/// zeros stay zero.
pub fn sparsify(w: &mut [f64], wanted: &[f64], support: usize, threshold: f64) {
    let n = w.len();
    if support >= n && threshold <= 0.0 {
        return;
    }
    // the support-th largest weight, by a partial selection on a small copy (n <= 64)
    let mut order = [0usize; 64];
    let k = n.min(64);
    for (i, o) in order.iter_mut().enumerate().take(k) {
        *o = i;
    }
    order[..k].sort_by(|a, b| w[*b].total_cmp(&w[*a]).then(a.cmp(b)));
    let keep = support.min(n);
    for (rank, &i) in order[..k].iter().enumerate() {
        let fading = w[i] < threshold && wanted.get(i).is_none_or(|v| *v < ENTER * threshold);
        if rank >= keep || (rank > 0 && fading) {
            w[i] = 0.0;
        }
    }
    let sum: f64 = w.iter().sum();
    if sum > 0.0 {
        for v in w.iter_mut() {
            *v /= sum;
        }
    }
}

/// Eigenvalues of the symmetric `n x n` matrix `a` (row-major) by cyclic Jacobi, left on its
/// diagonal (the rest destroyed).
fn symmetric_eigenvalues(a: &mut [f64], n: usize) {
    for _sweep in 0..50 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |j| *j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j].powi(2))
            .sum();
        let diag: f64 = (0..n).map(|i| a[i * n + i].powi(2)).sum();
        if off <= 1e-30 * diag.max(1e-300) {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let sign = if theta >= 0.0 { 1.0 } else { -1.0 };
                let t = sign / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
            }
        }
    }
}

/// Adds one scaled scalar observation `t ~ sum_i w_i p_i` (weight `s2`) to the normal equations
/// of a blend's least squares: `G += s2 p p'`, `c += s2 p t` (`G` row-major, `p_i = p(i)`).
#[inline(always)]
pub(crate) fn add_observation((g, c): (&mut [f64], &mut [f64]), p: impl Fn(usize) -> f64, t: f64, s2: f64) {
    let n = c.len();
    for i in 0..n {
        let pi = p(i);
        c[i] += s2 * pi * t;
        for j in 0..n {
            g[i * n + j] += s2 * pi * p(j);
        }
    }
}

/// Exact minimiser of `1/2 w' G w - c' w` on the simplex, for small dimension (active set).
#[derive(Clone, Debug)]
pub struct SimplexQp {
    n: usize,
    /// KKT matrix and right-hand side of the free set, and the factorisation work space.
    kkt: Vec<f64>,
    rhs: Vec<f64>,
    free: Vec<bool>,
    /// Variables pinned at 0 (never freed).
    fixed: Vec<bool>,
    idx: Vec<usize>,
    step: Vec<f64>,
}

impl SimplexQp {
    /// A QP for `n` weights, its buffers sized once.
    pub fn new(n: usize) -> Self {
        SimplexQp {
            n,
            kkt: vec![0.0; (n + 1) * (n + 1)],
            rhs: vec![0.0; n + 1],
            free: vec![true; n],
            fixed: vec![false; n],
            idx: Vec::with_capacity(n),
            step: vec![0.0; n],
        }
    }

    /// Pins variable `i` at 0 (`true`) or releases it.
    pub fn set_fixed(&mut self, i: usize, fixed: bool) {
        self.fixed[i] = fixed;
    }

    /// Solves the equality-constrained problem on the free set: `w_F` and the multiplier `nu` of
    /// `sum w = 1`; returns `false` if the KKT matrix is singular.
    fn solve_free(&mut self, g: &[f64], c: &[f64], out: &mut [f64]) -> (bool, f64) {
        let n = self.n;
        self.idx.clear();
        self.idx.extend((0..n).filter(|&i| self.free[i]));
        let m = self.idx.len() + 1;
        for (a, &i) in self.idx.iter().enumerate() {
            for (b, &j) in self.idx.iter().enumerate() {
                self.kkt[a * m + b] = g[i * n + j];
            }
            self.kkt[a * m + m - 1] = 1.0;
            self.kkt[(m - 1) * m + a] = 1.0;
            self.rhs[a] = c[i];
        }
        self.kkt[(m - 1) * m + m - 1] = 0.0;
        self.rhs[m - 1] = 1.0;
        // Gaussian elimination with partial pivoting on the m x m system
        for col in 0..m {
            let piv =
                (col..m).max_by(|&a, &b| self.kkt[a * m + col].abs().total_cmp(&self.kkt[b * m + col].abs()));
            let Some(p) = piv else { return (false, 0.0) };
            if self.kkt[p * m + col].abs() < 1e-300 {
                return (false, 0.0);
            }
            if p != col {
                for k in 0..m {
                    self.kkt.swap(p * m + k, col * m + k);
                }
                self.rhs.swap(p, col);
            }
            for r in col + 1..m {
                let f = self.kkt[r * m + col] / self.kkt[col * m + col];
                if f != 0.0 {
                    for k in col..m {
                        self.kkt[r * m + k] -= f * self.kkt[col * m + k];
                    }
                    self.rhs[r] -= f * self.rhs[col];
                }
            }
        }
        for r in (0..m).rev() {
            let mut v = self.rhs[r];
            for k in r + 1..m {
                v -= self.kkt[r * m + k] * self.rhs[k];
            }
            self.rhs[r] = v / self.kkt[r * m + r];
        }
        out.fill(0.0);
        for (a, &i) in self.idx.iter().enumerate() {
            out[i] = self.rhs[a];
        }
        // stationarity: G_F w_F - c_F + nu 1 = 0 (the system solved above has +nu in the last column)
        (true, self.rhs[m - 1])
    }

    /// Minimises `1/2 w' G w - c' w` over the simplex, starting from the feasible `w` (overwritten
    /// with the minimiser). `G` must be positive definite. Returns the number of active-set
    /// iterations.
    pub fn solve(&mut self, g: &[f64], c: &[f64], w: &mut [f64]) -> usize {
        let n = self.n;
        for i in 0..n {
            if self.fixed[i] {
                w[i] = 0.0;
            }
            self.free[i] = w[i] > 0.0;
        }
        if !self.free.iter().any(|&f| f) {
            let open = self.fixed.iter().filter(|f| !**f).count().max(1);
            for i in 0..n {
                self.free[i] = !self.fixed[i];
                w[i] = if self.fixed[i] { 0.0 } else { 1.0 / open as f64 };
            }
        }
        let mut cand = std::mem::take(&mut self.step);
        for it in 1..=4 * n + 10 {
            let (ok, nu) = self.solve_free(g, c, &mut cand);
            if !ok {
                break;
            }
            // step towards the free-set optimum, blocked by the first bound that would be crossed
            let mut t = 1.0;
            let mut block = None;
            for i in 0..n {
                if self.free[i] && cand[i] < 0.0 {
                    let ti = w[i] / (w[i] - cand[i]);
                    if ti < t {
                        t = ti;
                        block = Some(i);
                    }
                }
            }
            for i in 0..n {
                w[i] += t * (cand[i] - w[i]);
            }
            if let Some(i) = block {
                w[i] = 0.0;
                self.free[i] = false;
                continue;
            }
            // at the free-set optimum: multipliers of the active bounds, mu_i = (G w - c)_i + nu
            let mut worst = (0.0, None);
            for i in 0..n {
                if !self.free[i] && !self.fixed[i] {
                    let gi: f64 = (0..n).map(|j| g[i * n + j] * w[j]).sum::<f64>() - c[i] + nu;
                    if gi < worst.0 {
                        worst = (gi, Some(i));
                    }
                }
            }
            match worst.1 {
                Some(i) if worst.0 < -1e-14 * (1.0 + nu.abs()) => self.free[i] = true,
                _ => {
                    self.step = cand;
                    return it;
                }
            }
        }
        self.step = cand;
        4 * n + 10
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SupportedConeT};

    fn clarabel_simplex(g: &[f64], c: &[f64], n: usize) -> Vec<f64> {
        // P upper triangle, q = -c; constraints: sum w = 1 (zero cone), -w <= 0
        let mut col = vec![0usize; n + 1];
        let mut rows = Vec::new();
        let mut vals = Vec::new();
        for j in 0..n {
            for i in 0..=j {
                rows.push(i);
                vals.push(g[i * n + j]);
            }
            col[j + 1] = rows.len();
        }
        let p = CscMatrix::new(n, n, col, rows, vals);
        let mut acol = vec![0usize; n + 1];
        let (mut arow, mut aval) = (Vec::new(), Vec::new());
        for j in 0..n {
            arow.push(0);
            aval.push(1.0);
            arow.push(1 + j);
            aval.push(-1.0);
            acol[j + 1] = arow.len();
        }
        let a = CscMatrix::new(n + 1, n, acol, arow, aval);
        let mut b = vec![0.0; n + 1];
        b[0] = 1.0;
        let q: Vec<f64> = c.iter().map(|v| -v).collect();
        let cones = [SupportedConeT::ZeroConeT(1), SupportedConeT::NonnegativeConeT(n)];
        let settings = DefaultSettings {
            verbose: false,
            tol_gap_abs: 1e-12,
            tol_gap_rel: 1e-12,
            tol_feas: 1e-12,
            ..DefaultSettings::default()
        };
        let mut s = DefaultSolver::new(&p, &q, &a, &b, &cones, settings).unwrap();
        s.solve();
        s.solution.x.clone()
    }

    fn random_psi(rng: &mut Rng, n: usize) -> Vec<[f64; 3]> {
        (0..n).map(|_| [rng.range(-3.0, 3.0), rng.range(-3.0, 3.0), rng.range(-50.0, 50.0)]).collect()
    }

    #[test]
    fn recovers_the_weights_of_a_blend_from_noise_free_data() {
        let mut rng = Rng::new(5);
        let n = 8;
        let truth = [0.0, 0.3, 0.0, 0.0, 0.5, 0.0, 0.2, 0.0];
        let settings =
            GovernorSettings { alpha: 1.0, scales: [1.0, 1.0, 20.0], ..GovernorSettings::default() };
        let mut gov = Governor::new(settings.clone(), &[1.0 / n as f64; 8]).unwrap();
        for _ in 0..20 {
            let psi = random_psi(&mut rng, n);
            let mut dv = [0.0; 3];
            for d in 0..3 {
                dv[d] = settings.ts * (0..n).map(|i| truth[i] * psi[i][d]).sum::<f64>();
            }
            assert_eq!(gov.update(&dv, &psi), UpdateStatus::Updated);
        }
        for (w, t) in gov.weights().iter().zip(&truth) {
            assert!((w - t).abs() < 1e-5, "{:?}", gov.weights());
        }
    }

    #[test]
    fn the_regime_prior_picks_the_blend_whose_mass_stays() {
        // specialists 1 and 2 predict the same accelerations (the data cannot tell them apart);
        // 1 has the previous blend's mass, 2 a heavier one. Without the prior the proximal term
        // splits the weight evenly; with it the weight goes to the one whose mass stays.
        use crate::vehicle::Regime;
        let regimes = [
            Regime { mu: 1.0, mass: 1.0, drag: 1.0 },
            Regime { mu: 0.5, mass: 1.0, drag: 1.0 },
            Regime { mu: 0.5, mass: 1.2, drag: 1.0 },
        ];
        let dense = GovernorSettings {
            alpha: 1.0,
            support: 3,
            threshold: 0.0,
            scales: [1.0, 1.0, 20.0],
            ..GovernorSettings::default()
        };
        let mut kept_mass = 0.5;
        for (prior, seed) in [(0.0, 3), (0.3, 3), (3.0, 5)] {
            let settings = GovernorSettings { regime_prior: prior, ..dense.clone() };
            let mut gov = Governor::new(settings.clone(), &[1.0, 0.0, 0.0]).unwrap();
            assert!(gov.set_regimes(&regimes));
            let mut rng = Rng::new(seed);
            for _ in 0..40 {
                let p = random_psi(&mut rng, 2);
                let psi = [p[0], p[1], p[1]];
                let dv: [f64; 3] = std::array::from_fn(|d| settings.ts * p[1][d]);
                assert_eq!(gov.update(&dv, &psi), UpdateStatus::Updated);
            }
            let w = gov.weights();
            assert!(w[0] < 1e-3, "prior {prior}: {w:?}");
            if prior == 0.0 {
                assert!((w[1] - w[2]).abs() < 1e-9, "{w:?}");
            } else {
                // 0.3: 0.935 / 0.065 against rho's 0.1; a stronger prior leans further
                assert!(w[1] > 0.9 && w[1] > 10.0 * w[2], "prior {prior}: {w:?}");
                assert!(w[1] > kept_mass, "prior {prior}: {w:?}, weaker prior {kept_mass}");
                kept_mass = w[1];
            }
        }
        // one regime per specialist, or nothing is set
        let mut gov = Governor::new(dense, &[1.0, 0.0, 0.0]).unwrap();
        assert!(!gov.set_regimes(&regimes[..2]));
    }

    #[test]
    fn sparse_weights_keep_their_zeros_without_excitation() {
        // the consistent Governor from a sparse blend: smoothing and sparsifying keep the zeros
        let start = [0.0, 0.6, 0.0, 0.4];
        let mut gov = Governor::new(GovernorSettings::default(), &start).unwrap();
        for _ in 0..200 {
            let psi = vec![[0.7, 0.0, 0.0]; 4];
            assert_eq!(gov.update(&[0.02 * 0.7, 0.0, 0.0], &psi), UpdateStatus::Updated);
        }
        assert_eq!(gov.weights()[0], 0.0);
        assert_eq!(gov.weights()[2], 0.0);
        assert!((gov.weights()[1] - 0.6).abs() < 1e-9, "{:?}", gov.weights());
        assert_eq!(gov.active(), 2);
    }

    /// A surprised update forgets the window before it and is not smoothed: from the same weights
    /// it gives, bit for bit, what a Governor with an empty window and `alpha = 1` gives on the
    /// same transitions; a second surprise within the window does not cut the first one's data.
    #[test]
    fn a_surprise_cuts_the_window_and_skips_the_smoothing() {
        let mut rng = Rng::new(11);
        for n in [2, 3, 5, 8] {
            let settings = GovernorSettings {
                scales: [1.0, 1.0, 20.0],
                support: 3.min(n),
                ..GovernorSettings::default()
            };
            let mut gov = Governor::new(settings.clone(), &vec![1.0 / n as f64; n]).unwrap();
            // a window of a blend of specialist 0, then two transitions of specialist n - 1
            for _ in 0..30 {
                let psi = random_psi(&mut rng, n);
                let dv: [f64; 3] = std::array::from_fn(|d| settings.ts * psi[0][d]);
                gov.update(&dv, &psi);
            }
            let start = gov.weights().to_vec();
            let mut fresh = Governor::new(
                GovernorSettings { alpha: 1.0, rho: settings.surprise_rho, ..settings.clone() },
                &start,
            )
            .unwrap();
            let mut smoothed = gov.clone();
            for _ in 0..2 {
                let psi = random_psi(&mut rng, n);
                let dv: [f64; 3] = std::array::from_fn(|d| settings.ts * psi[n - 1][d]);
                assert_eq!(gov.update_surprised(&dv, &psi), UpdateStatus::Updated);
                fresh.update(&dv, &psi);
                smoothed.update(&dv, &psi);
                assert_eq!(gov.weights(), fresh.weights(), "n = {n}");
            }
            assert_eq!(gov.since_cut(), Some(2));
            assert_eq!(smoothed.since_cut(), None);
            // the cut window moved toward specialist n - 1 further than the smoothed one
            assert!(gov.weights()[n - 1] > smoothed.weights()[n - 1] + 0.1, "n = {n}: {:?}", gov.weights());
        }
    }

    #[test]
    fn sparsify_keeps_the_support_and_renormalises() {
        let mut w = [0.05, 0.5, 0.01, 0.3, 0.14];
        sparsify(&mut w, &[0.0; 5], 3, 0.02);
        assert_eq!(w[0], 0.0);
        assert_eq!(w[2], 0.0);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        assert!((w[1] - 0.5 / 0.94).abs() < 1e-15, "{w:?}");
        // below the threshold everywhere but the largest: one-hot
        let mut w = [0.01, 0.98, 0.01];
        sparsify(&mut w, &[0.0, 1.0, 0.0], 3, 0.02);
        assert_eq!(w, [0.0, 1.0, 0.0]);
        // a weight the QP wants stays while the smoothing ramps it up
        let mut w = [0.03 * 0.1, 0.997, 0.0];
        sparsify(&mut w, &[ENTER * 0.02, 1.0 - ENTER * 0.02, 0.0], 3, 0.02);
        assert!(w[0] > 0.0 && w[2] == 0.0, "{w:?}");
        // a weak pull (below ENTER times the threshold) does not
        let mut w = [0.005, 0.995, 0.0];
        sparsify(&mut w, &[0.5 * ENTER * 0.02, 0.9, 0.0], 3, 0.02);
        assert_eq!(w, [0.0, 1.0, 0.0]);
    }

    #[test]
    fn excitation_counts_the_directions_the_window_separates() {
        let settings = GovernorSettings { support: 3, ..GovernorSettings::default() };
        let mut gov = Governor::new(settings, &[1.0, 0.0, 0.0]).unwrap();
        assert_eq!(gov.excitation().0, 0);
        // identical predictions: nothing separates them
        gov.update(&[0.0; 3], &[[1.0, 0.0, 0.0]; 3]);
        assert_eq!(gov.excitation().0, 0);
        // specialist 2 differs in one component: one direction
        gov.update(&[0.0; 3], &[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]]);
        assert_eq!(gov.excitation().0, 1);
        // all three differ independently: the full tangent space (n - 1 = 2)
        gov.update(&[0.0; 3], &[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0]]);
        let (rank, cond) = gov.excitation();
        assert_eq!(rank, 2);
        assert!(cond.is_finite() && cond >= 1.0);
    }

    #[test]
    fn jacobi_finds_the_eigenvalues_of_a_known_matrix() {
        // eigenvalues of [[2,1,0],[1,2,0],[0,0,5]]: 1, 3, 5
        let mut a = [2.0, 1.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 5.0];
        symmetric_eigenvalues(&mut a, 3);
        let mut ev = [a[0], a[4], a[8]];
        ev.sort_by(f64::total_cmp);
        for (e, want) in ev.iter().zip([1.0, 3.0, 5.0]) {
            assert!((e - want).abs() < 1e-12, "{ev:?}");
        }
    }

    /// The ETHZ start straight with the racing library (vx 1 m/s, D 0.2242, no steering): the
    /// plant's accelerations and the eight tier 3b specialists' (`glassbox audit --library
    /// models/orca/hybrid-race --tier 1|3b --z 1,0,0,0.2242,0`). The nominal network is off by
    /// (-8e-4, -6e-4, -1.2e-2), within its validation RMSE; the (0.5, 0.8, 0.7) specialist's
    /// predictions cancel part of that. Without the floor the Governor pulls it in; with the
    /// library's errors known the blend stays at the nominal specialist.
    #[test]
    fn errors_within_the_validation_rmse_do_not_pull_a_specialist_in() {
        let plant = [-0.00057, 0.0, 0.0];
        let psi = [
            [-0.00140, -0.00063, -0.01159],
            [-0.00287, -0.00114, -0.02117],
            [-0.00555, -0.00086, 0.00223],
            [0.00225, 0.00044, 0.02574],
            [-0.00341, 0.00043, -0.07702],
            [-0.00501, 0.00080, -0.02791],
            [0.00203, -0.00181, 0.00009],
            [0.00238, -0.00239, -0.02573],
        ];
        let scales = crate::adaptation::output_scales(&crate::vehicle::CarParams::orca());
        let library_rmse = [0.000964, 0.00274, 0.103];
        let start = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let run = |error_move: f64| {
            let settings = GovernorSettings { scales, error_move, ..GovernorSettings::default() };
            let mut gov = Governor::new(settings.clone(), &start).unwrap();
            assert!(gov.set_model_error(library_rmse));
            let dv: [f64; 3] = std::array::from_fn(|d| settings.ts * plant[d]);
            for _ in 0..100 {
                assert_eq!(gov.update(&dv, &psi), UpdateStatus::Updated);
            }
            gov.weights().to_vec()
        };
        let free = run(0.0);
        assert!(free[0] < 0.9 && free[3] > 0.1, "without the floor the error pulls: {free:?}");
        assert_eq!(run(GovernorSettings::default().error_move), start);
        // errors are sizes: non-finite or negative ones are refused
        let mut gov = Governor::new(GovernorSettings::default(), &start).unwrap();
        assert!(!gov.set_model_error([0.0, -1.0, 0.0]) && !gov.set_model_error([f64::NAN, 0.0, 0.0]));
        assert_eq!(gov.error_floor(), 0.0);
    }

    /// The floor's bound on seeded random windows: at every update the QP's step from the previous
    /// weights is at most `||r(w_prev)|| / sqrt(floor)` (`r` the window's scaled residual at the
    /// previous weights), and from a blend that fits the data but for errors of the given size, at
    /// most `error_move`.
    #[test]
    fn the_model_error_floor_bounds_the_step() {
        let mut rng = Rng::new(23);
        let scales = [2.0, 9.0, 90.0];
        let sigma = [1e-3, 3e-3, 1e-1];
        for n in [2usize, 3, 5, 8] {
            for trial in 0..6 {
                let delta = [0.05, 0.1, 0.3][trial % 3];
                let settings = GovernorSettings {
                    alpha: 1.0,
                    rho: 0.0,
                    support: n,
                    threshold: 0.0,
                    scales,
                    error_move: delta,
                    window: 10,
                    ..GovernorSettings::default()
                };
                // a sparse blend on the simplex
                let mut truth = vec![0.0; n];
                for _ in 0..2 {
                    truth[(rng.range(0.0, n as f64) as usize).min(n - 1)] += rng.range(0.1, 1.0);
                }
                let sum: f64 = truth.iter().sum();
                truth.iter_mut().for_each(|w| *w /= sum);
                let mut gov = Governor::new(settings.clone(), &truth).unwrap();
                assert!(gov.set_model_error(sigma));
                let mut rows: Vec<([f64; 3], Vec<[f64; 3]>)> = Vec::new();
                for k in 0..30 {
                    // small differences between the specialists (a weakly exciting window)
                    let base = [rng.range(-1.0, 1.0), rng.range(-3.0, 3.0), rng.range(-30.0, 30.0)];
                    let psi: Vec<[f64; 3]> = (0..n)
                        .map(|_| std::array::from_fn(|d| base[d] + 0.01 * scales[d] * rng.range(-1.0, 1.0)))
                        .collect();
                    // the blend's prediction plus an error of at most sigma per output
                    let dv: [f64; 3] = std::array::from_fn(|d| {
                        settings.ts
                            * ((0..n).map(|i| truth[i] * psi[i][d]).sum::<f64>()
                                + sigma[d] * rng.range(-1.0, 1.0))
                    });
                    rows.push((dv, psi.clone()));
                    let window = &rows[rows.len().saturating_sub(settings.window)..];
                    let prev = gov.weights().to_vec();
                    let r2: f64 = window
                        .iter()
                        .map(|(dv, psi)| {
                            (0..3)
                                .map(|d| {
                                    let p = (0..n).map(|i| prev[i] * psi[i][d]).sum::<f64>();
                                    ((dv[d] - settings.ts * p) / scales[d]).powi(2)
                                })
                                .sum::<f64>()
                        })
                        .sum();
                    assert_eq!(gov.update(&dv, &psi), UpdateStatus::Updated);
                    let step =
                        gov.weights().iter().zip(&prev).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                    let floor = gov.error_floor();
                    assert!(floor > 0.0);
                    let bound = (r2 / floor).sqrt();
                    assert!(
                        step <= bound * (1.0 + 1e-6) + 1e-12,
                        "n {n} trial {trial} update {k}: {step} > {bound}"
                    );
                    if k == 0 {
                        assert!(step <= delta * (1.0 + 1e-6), "n {n}: first step {step} > {delta}");
                    }
                }
            }
        }
    }

    #[test]
    fn unexciting_windows_keep_the_weights() {
        // every specialist predicts the same (straight driving): the data cannot tell them apart
        let n = 4;
        let start = [0.1, 0.2, 0.3, 0.4];
        // a dense start: no support limit or threshold (the paper's Governor, rho as the default's)
        let mut gov =
            Governor::new(GovernorSettings { rho: 1e-2, ..GovernorSettings::paper() }, &start).unwrap();
        for _ in 0..200 {
            let psi = vec![[0.7, 0.0, 0.0]; n];
            assert_eq!(gov.update(&[0.02 * 0.7, 0.0, 0.0], &psi), UpdateStatus::Updated);
        }
        let w = gov.weights().to_vec();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12 && w.iter().all(|&v| v >= 0.0));
        for (a, b) in w.iter().zip(&start) {
            assert!((a - b).abs() < 1e-9, "drift: {w:?}");
        }
        // non-finite input is rejected and changes nothing
        assert_eq!(gov.update(&[f64::NAN, 0.0, 0.0], &vec![[0.0; 3]; n]), UpdateStatus::Rejected);
        assert_eq!(gov.weights(), &w[..]);
        assert!(Governor::new(GovernorSettings::default(), &[0.5, 0.6]).is_err());
    }

    #[test]
    fn active_set_matches_clarabel_on_random_problems() {
        let mut rng = Rng::new(11);
        for n in [2usize, 3, 5, 8] {
            for trial in 0..40 {
                // G = M'M + eps I (positive definite), c arbitrary: optima on faces and inside
                let m: Vec<f64> = (0..n * n).map(|_| rng.range(-1.0, 1.0)).collect();
                let mut g = vec![0.0; n * n];
                for i in 0..n {
                    for j in 0..n {
                        g[i * n + j] = (0..n).map(|k| m[k * n + i] * m[k * n + j]).sum::<f64>()
                            + if i == j { 1e-3 } else { 0.0 };
                    }
                }
                let c: Vec<f64> = (0..n).map(|_| rng.range(-2.0, 2.0)).collect();
                let mut w = vec![1.0 / n as f64; n];
                let mut qp = SimplexQp::new(n);
                let iters = qp.solve(&g, &c, &mut w);
                assert!(iters < 4 * n + 10, "n {n} trial {trial}: the active set did not settle");
                let reference = clarabel_simplex(&g, &c, n);
                assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
                assert!(w.iter().all(|&v| v >= 0.0));
                for i in 0..n {
                    assert!(
                        (w[i] - reference[i]).abs() < 1e-8,
                        "n {n} trial {trial}: {w:?} vs {reference:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn an_excluded_specialist_keeps_weight_zero_even_when_the_data_favour_it() {
        let n = 3;
        let settings = GovernorSettings { alpha: 1.0, ..GovernorSettings::default() };
        let mut gov = Governor::new(settings, &[1.0 / 3.0; 3]).unwrap();
        assert!(gov.exclude(1));
        assert_eq!(gov.weights()[1], 0.0);
        assert!((gov.weights().iter().sum::<f64>() - 1.0).abs() < 1e-15);
        let mut rng = Rng::new(4);
        for _ in 0..30 {
            // transitions generated by specialist 1 alone, whose values are also NaN at times
            let psi: Vec<[f64; 3]> =
                (0..n).map(|_| [rng.range(-2.0, 2.0), rng.range(-1.0, 1.0), rng.range(-5.0, 5.0)]).collect();
            let dv = [0.02 * psi[1][0], 0.02 * psi[1][1], 0.02 * psi[1][2]];
            let mut psi = psi;
            if rng.uniform() < 0.3 {
                psi[1] = [f64::NAN; 3];
            }
            assert_eq!(gov.update(&dv, &psi), UpdateStatus::Updated);
            assert_eq!(gov.weights()[1], 0.0);
            assert!(gov.weights().iter().all(|w| w.is_finite() && *w >= 0.0));
        }
        // the last one cannot go
        assert!(gov.exclude(0));
        assert!(!gov.exclude(2));
        assert_eq!(gov.weights(), &[0.0, 0.0, 1.0]);
    }
}
