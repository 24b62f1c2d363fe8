//! The inequality rows' part of the primal-dual interior-point method that the Riccati and the
//! condensed backends share: slacks `s`, multipliers `lambda`, their directions, and the
//! Mehrotra predictor-corrector's right-hand sides and steps on them. The backends differ only
//! in how they solve the Newton system (a Riccati recursion over the stages, or one dense
//! Cholesky factorisation of the condensed system).

/// Per inequality row: the iterate, its residual, the complementarity right-hand side and the
/// direction.
#[derive(Debug, Default)]
pub(super) struct RowIterate {
    /// Slacks.
    pub s: Vec<f64>,
    /// Multipliers.
    pub lam: Vec<f64>,
    /// Residuals `a' z + s - h`.
    pub ri: Vec<f64>,
    /// Complementarity right-hand side.
    pub rc: Vec<f64>,
    /// Slack direction.
    pub ds: Vec<f64>,
    /// Multiplier direction.
    pub dl: Vec<f64>,
}

impl RowIterate {
    /// Room for `m` rows (nothing allocates up to that).
    pub fn with_capacity(m: usize) -> Self {
        let v = || Vec::with_capacity(m);
        RowIterate { s: v(), lam: v(), ri: v(), rc: v(), ds: v(), dl: v() }
    }

    /// `m` rows, all zero.
    #[inline(always)]
    pub fn reset(&mut self, m: usize) {
        for v in [&mut self.s, &mut self.lam, &mut self.ri, &mut self.rc, &mut self.ds, &mut self.dl] {
            v.clear();
            v.resize(m, 0.0);
        }
    }

    /// The largest complementarity `max_i s_i lambda_i` (the stopping test's).
    #[inline(always)]
    pub fn comp_max(&self) -> f64 {
        self.s.iter().zip(&self.lam).fold(0.0f64, |c, (s, l)| c.max(s * l))
    }

    /// The predictor's (affine-scaling) right-hand side, `rc = s lambda`.
    #[inline(always)]
    pub fn affine_rhs(&mut self) {
        for ((rc, s), l) in self.rc.iter_mut().zip(&self.s).zip(&self.lam) {
            *rc = s * l;
        }
    }

    /// Largest step in `(0, 1]` that keeps slacks and multipliers non-negative.
    #[inline(always)]
    pub fn max_step(&self) -> f64 {
        let mut alpha: f64 = 1.0;
        for r in 0..self.s.len() {
            if self.ds[r] < 0.0 {
                alpha = alpha.min(-self.s[r] / self.ds[r]);
            }
            if self.dl[r] < 0.0 {
                alpha = alpha.min(-self.lam[r] / self.dl[r]);
            }
        }
        alpha
    }

    /// After the predictor's direction: the corrector's right-hand side, with Mehrotra's
    /// centring `sigma = (mu_aff / mu)^3` of the barrier `mu`; the target is kept above a tenth
    /// of the complementarity tolerance (beyond it the barrier weights only lose conditioning).
    #[inline(always)]
    pub fn corrector_rhs(&mut self, mu: f64, tol_comp: f64) {
        let m = self.s.len();
        let alpha_aff = self.max_step();
        let mut mu_aff = 0.0;
        for r in 0..m {
            mu_aff += (self.s[r] + alpha_aff * self.ds[r]) * (self.lam[r] + alpha_aff * self.dl[r]);
        }
        mu_aff /= m as f64;
        let sigma = (mu_aff / mu).powi(3).clamp(0.0, 1.0);
        let target = (sigma * mu).max(0.1 * tol_comp);
        // second-order term and centring
        for r in 0..m {
            self.rc[r] = self.s[r] * self.lam[r] + self.ds[r] * self.dl[r] - target;
        }
    }

    /// The step `alpha` along the rows' direction.
    #[inline(always)]
    pub fn step(&mut self, alpha: f64) {
        for r in 0..self.s.len() {
            self.s[r] += alpha * self.ds[r];
            self.lam[r] += alpha * self.dl[r];
        }
    }
}
