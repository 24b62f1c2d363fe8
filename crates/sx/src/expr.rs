//! Operator overloading and the [`Scalar`] implementation of [`Sx`].

use crate::graph::Sx;
use crate::ops::Op;
use crate::Scalar;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

macro_rules! binop {
    ($tr:ident, $m:ident, $op:expr) => {
        impl $tr for Sx {
            type Output = Sx;
            #[inline]
            fn $m(self, rhs: Sx) -> Sx {
                Sx::apply($op, self, rhs)
            }
        }
        impl $tr<f64> for Sx {
            type Output = Sx;
            #[inline]
            fn $m(self, rhs: f64) -> Sx {
                Sx::apply($op, self, Sx::from(rhs))
            }
        }
        impl $tr<Sx> for f64 {
            type Output = Sx;
            #[inline]
            fn $m(self, rhs: Sx) -> Sx {
                Sx::apply($op, Sx::from(self), rhs)
            }
        }
    };
}
binop!(Add, add, Op::Add);
binop!(Sub, sub, Op::Sub);
binop!(Mul, mul, Op::Mul);
binop!(Div, div, Op::Div);

impl Neg for Sx {
    type Output = Sx;
    #[inline]
    fn neg(self) -> Sx {
        Sx::apply(Op::Neg, self, Sx::ZERO)
    }
}
impl AddAssign for Sx {
    fn add_assign(&mut self, rhs: Sx) {
        *self = *self + rhs;
    }
}
impl SubAssign for Sx {
    fn sub_assign(&mut self, rhs: Sx) {
        *self = *self - rhs;
    }
}
impl MulAssign for Sx {
    fn mul_assign(&mut self, rhs: Sx) {
        *self = *self * rhs;
    }
}

impl std::iter::Sum for Sx {
    fn sum<I: Iterator<Item = Sx>>(iter: I) -> Sx {
        iter.fold(Sx::ZERO, |a, b| a + b)
    }
}

macro_rules! unary {
    ($($m:ident => $op:expr),*) => {
        $(#[inline] fn $m(self) -> Sx { Sx::apply($op, self, Sx::ZERO) })*
    };
}

impl Scalar for Sx {
    #[inline]
    fn cst(v: f64) -> Self {
        Sx::from(v)
    }
    unary!(sin => Op::Sin, cos => Op::Cos, tan => Op::Tan, atan => Op::Atan, tanh => Op::Tanh,
           exp => Op::Exp, ln => Op::Ln, sqrt => Op::Sqrt, abs => Op::Abs);
    #[inline]
    fn atan2(self, x: Sx) -> Sx {
        Sx::apply(Op::Atan2, self, x)
    }
    #[inline]
    fn powi(self, n: i32) -> Sx {
        Sx::apply(Op::Powi, self, Sx::from(n as f64))
    }
    #[inline]
    fn dot(xs: &[Sx], coefs: &[f64]) -> Sx {
        Sx::dot(xs, coefs)
    }
    fn to_f64(self) -> Option<f64> {
        self.constant_value()
    }
}
