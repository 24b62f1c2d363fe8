//! The scalar trait that model code is generic over.
//!
//! The vehicle model, the MLP specialists and the OCP are written once against [`Scalar`]. With `f64`
//! they evaluate numerically; with [`crate::Sx`] the same code builds a symbolic graph that can be
//! differentiated, compiled to a tape and audited.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real scalar: `f64`, or a symbolic expression.
///
/// Only smooth operations plus `abs` are provided: model code must not branch on values, so that
/// the same function can build a graph.
pub trait Scalar:
    Copy
    + Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    /// A constant.
    fn cst(v: f64) -> Self;
    fn sin(self) -> Self;
    fn cos(self) -> Self;
    fn tan(self) -> Self;
    fn atan(self) -> Self;
    /// Four-quadrant arctangent of `self / x` (`self` is y), as `f64::atan2`.
    fn atan2(self, x: Self) -> Self;
    fn tanh(self) -> Self;
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    fn powi(self, n: i32) -> Self;
    /// `self * self`.
    fn sq(self) -> Self {
        self * self
    }
    /// `self * a + b`; fused where the backend supports it.
    fn mul_add(self, a: Self, b: Self) -> Self {
        self * a + b
    }
    /// The dot product `xs[0] coefs[0] + ... + xs[n-1] coefs[n-1]` with constant coefficients,
    /// accumulated left to right with [`Scalar::mul_add`] (`0` when empty). On graphs it is one
    /// linear-combination node ([`crate::ops::Op::Lin`]) instead of a chain of `2n - 1` nodes.
    fn dot(xs: &[Self], coefs: &[f64]) -> Self {
        assert_eq!(xs.len(), coefs.len(), "dot: one coefficient per term");
        let Some((&x0, rest)) = xs.split_first() else { return Self::cst(0.0) };
        let mut acc = x0 * coefs[0];
        for (x, &k) in rest.iter().zip(&coefs[1..]) {
            acc = x.mul_add(Self::cst(k), acc);
        }
        acc
    }
    /// The numeric value if this scalar is a known constant (always for `f64`).
    fn to_f64(self) -> Option<f64>;
}

impl Scalar for f64 {
    #[inline]
    fn cst(v: f64) -> Self {
        v
    }
    #[inline]
    fn sin(self) -> Self {
        f64::sin(self)
    }
    #[inline]
    fn cos(self) -> Self {
        f64::cos(self)
    }
    #[inline]
    fn tan(self) -> Self {
        f64::tan(self)
    }
    #[inline]
    fn atan(self) -> Self {
        f64::atan(self)
    }
    #[inline]
    fn atan2(self, x: Self) -> Self {
        f64::atan2(self, x)
    }
    #[inline]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline]
    fn powi(self, n: i32) -> Self {
        f64::powi(self, n)
    }
    #[inline]
    fn to_f64(self) -> Option<f64> {
        Some(self)
    }
}
