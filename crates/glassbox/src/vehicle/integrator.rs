//! Fixed-step integrators for `x' = f(x)` (the input is held over the step by the caller's closure).
//!
//! * explicit Euler, the NMPC's discretisation (as in the paper);
//! * classical RK4 with `substeps` equal sub-steps;
//! * one Runge-Kutta-Fehlberg step returning the 5th-order solution of the 6-stage RKF45 tableau,
//!   the plant of BayesRace (and of the reference trajectory in `shared/data/reference`).

use serde::{Deserialize, Serialize};
use std::fmt;
use sx::Scalar;

/// A fixed-step integration scheme.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// `x + h f(x)`.
    Euler,
    /// Classical 4th-order Runge-Kutta over `substeps` equal sub-steps of `h / substeps`.
    /// Classical RK4 with `substeps` steps per sample.
    Rk4 {
        /// Steps per sample.
        substeps: usize,
    },
    /// One Fehlberg step, 5th-order solution.
    Rkf45,
}

impl Integrator {
    /// Most RK4 sub-steps per sample (`rk4:N`): beyond it the time per sample, not the accuracy,
    /// is what changes.
    pub const MAX_SUBSTEPS: usize = 1000;

    /// Parses `euler`, `rk4` (4 sub-steps), `rk4:N` (`1 <= N <= 1000`) or `rkf45`.
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        match text {
            "euler" => Ok(Integrator::Euler),
            "rk4" => Ok(Integrator::Rk4 { substeps: 4 }),
            "rkf45" => Ok(Integrator::Rkf45),
            t => match t.strip_prefix("rk4:").map(str::parse::<usize>) {
                Some(Ok(n)) if (1..=Self::MAX_SUBSTEPS).contains(&n) => Ok(Integrator::Rk4 { substeps: n }),
                Some(_) => Err(crate::Error::setting(
                    "integrator",
                    t,
                    format!("rk4:N with the sub-steps N an integer in 1..={}", Self::MAX_SUBSTEPS),
                )),
                None => Err(crate::Error::unknown("integrator", t, "euler, rk4, rk4:N, rkf45")),
            },
        }
    }

    /// Advances `x` by `h` through `f`.
    pub fn step<S: Scalar, const N: usize>(
        &self,
        f: impl Fn(&[S; N]) -> [S; N],
        x: &[S; N],
        h: f64,
    ) -> [S; N] {
        match *self {
            Integrator::Euler => axpy(x, h, &f(x)),
            Integrator::Rk4 { substeps } => {
                let n = substeps.max(1);
                let hs = h / n as f64;
                let mut y = *x;
                for _ in 0..n {
                    y = rk4_step(&f, &y, hs);
                }
                y
            }
            Integrator::Rkf45 => rkf45_step(&f, x, h),
        }
    }
}

impl fmt::Display for Integrator {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Integrator::Euler => write!(f, "euler"),
            Integrator::Rk4 { substeps } => write!(f, "rk4:{substeps}"),
            Integrator::Rkf45 => write!(f, "rkf45"),
        }
    }
}

/// `x + h k`.
#[inline]
fn axpy<S: Scalar, const N: usize>(x: &[S; N], h: f64, k: &[S; N]) -> [S; N] {
    std::array::from_fn(|i| x[i] + k[i] * h)
}

/// `x + h sum_j c_j k_j`.
#[inline]
fn combine<S: Scalar, const N: usize>(x: &[S; N], h: f64, terms: &[(f64, &[S; N])]) -> [S; N] {
    std::array::from_fn(|i| {
        let mut acc = terms[0].1[i] * terms[0].0;
        for (c, k) in &terms[1..] {
            acc += k[i] * *c;
        }
        x[i] + acc * h
    })
}

fn rk4_step<S: Scalar, const N: usize>(f: &impl Fn(&[S; N]) -> [S; N], x: &[S; N], h: f64) -> [S; N] {
    let k1 = f(x);
    let k2 = f(&axpy(x, 0.5 * h, &k1));
    let k3 = f(&axpy(x, 0.5 * h, &k2));
    let k4 = f(&axpy(x, h, &k3));
    combine(x, h, &[(1.0 / 6.0, &k1), (1.0 / 3.0, &k2), (1.0 / 3.0, &k3), (1.0 / 6.0, &k4)])
}

fn rkf45_step<S: Scalar, const N: usize>(f: &impl Fn(&[S; N]) -> [S; N], x: &[S; N], h: f64) -> [S; N] {
    let k1 = f(x);
    let k2 = f(&combine(x, h, &[(1.0 / 4.0, &k1)]));
    let k3 = f(&combine(x, h, &[(3.0 / 32.0, &k1), (9.0 / 32.0, &k2)]));
    let k4 = f(&combine(x, h, &[(1932.0 / 2197.0, &k1), (-7200.0 / 2197.0, &k2), (7296.0 / 2197.0, &k3)]));
    let k5 = f(&combine(
        x,
        h,
        &[(439.0 / 216.0, &k1), (-8.0, &k2), (3680.0 / 513.0, &k3), (-845.0 / 4104.0, &k4)],
    ));
    let k6 = f(&combine(
        x,
        h,
        &[
            (-8.0 / 27.0, &k1),
            (2.0, &k2),
            (-3544.0 / 2565.0, &k3),
            (1859.0 / 4104.0, &k4),
            (-11.0 / 40.0, &k5),
        ],
    ));
    combine(
        x,
        h,
        &[
            (16.0 / 135.0, &k1),
            (6656.0 / 12825.0, &k3),
            (28561.0 / 56430.0, &k4),
            (-9.0 / 50.0, &k5),
            (2.0 / 55.0, &k6),
        ],
    )
}
