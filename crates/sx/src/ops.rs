//! The operator table: each operation's name, arity, numeric value and symbolic partial
//! derivatives, defined together in one place.
//!
//! The partials of `r = op(a, b)` are given as expressions in `a`, `b` and the result `r` (so that
//! e.g. `d tanh(a)/da = 1 - r^2` reuses the value already computed).

use crate::graph::{Arena, NodeId};

/// A scalar operation of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Op {
    /// A constant (its value is stored in the node).
    Const,
    /// A free symbol (input or parameter of a function).
    Symbol,
    Add,
    Sub,
    Mul,
    Div,
    Neg,
    Sin,
    Cos,
    Tan,
    Atan,
    /// `atan2(a, b)`: the angle of the point `(b, a)`.
    Atan2,
    Tanh,
    Exp,
    Ln,
    Sqrt,
    Abs,
    /// `sign(a)` in {-1, 0, 1}; the derivative of `abs`.
    Sign,
    /// `a^n` with `n` an integer constant node in the second argument.
    Powi,
    /// A linear combination `k_1 a_1 + ... + k_n a_n` of any number of nodes with constant
    /// coefficients, summed left to right (`(a_1 k_1 + a_2 k_2) + ...`). Its terms live in the
    /// arena (see [`Arena::operands`] and [`Arena::lin_terms`]), not in the node's argument slots,
    /// so `arity` is 0. A dense layer `W x` and a reverse-mode adjoint `W^T ybar` are one such node
    /// per output instead of a chain of `n` products and `n - 1` sums.
    Lin,
}

/// Everything the graph, the AD and the tape need to know about an operation.
pub struct OpInfo {
    pub op: Op,
    /// Name in DOT and JSON.
    pub name: &'static str,
    /// Number of node arguments (0 for leaves, and for `lin`, whose terms are in the arena).
    pub arity: usize,
    /// Commutative binary operation (its arguments are stored in canonical order).
    pub commutative: bool,
    /// Numeric value.
    pub eval: fn(f64, f64) -> f64,
    /// Partial derivatives with respect to the arguments, built as new nodes from `(a, b, r)`.
    pub partials: fn(&mut Arena, NodeId, NodeId, NodeId) -> [NodeId; 2],
}

fn no_eval(_: f64, _: f64) -> f64 {
    f64::NAN
}
fn no_partials(e: &mut Arena, _: NodeId, _: NodeId, _: NodeId) -> [NodeId; 2] {
    let z = e.constant(0.0);
    [z, z]
}

macro_rules! table {
    ($($op:ident $name:literal $arity:literal $comm:literal,
       eval: |$ea:ident, $eb:ident| $ev:expr,
       partials: |$e:ident, $a:ident, $b:ident, $r:ident| $pd:block;)*) => {
        /// The table, indexed by `Op as usize`.
        pub static OPS: [OpInfo; 20] = [
            OpInfo { op: Op::Const, name: "const", arity: 0, commutative: false, eval: no_eval, partials: no_partials },
            OpInfo { op: Op::Symbol, name: "symbol", arity: 0, commutative: false, eval: no_eval, partials: no_partials },
            $(OpInfo {
                op: Op::$op,
                name: $name,
                arity: $arity,
                commutative: $comm,
                #[allow(unused_variables)]
                eval: |$ea, $eb| $ev,
                #[allow(unused_variables)]
                partials: |$e, $a, $b, $r| $pd,
            },)*
            // partials d r / d a_m = k_m: constants, read from the terms by the AD itself
            OpInfo { op: Op::Lin, name: "lin", arity: 0, commutative: false, eval: no_eval, partials: no_partials },
        ];
    };
}

// name, arity, commutative; value; partials d r / d a, d r / d b (`e` builds nodes: `e.c(v)` is a
// constant, `e.mul(x, y)` etc. apply an operation with simplification).
table! {
    Add "add" 2 true, eval: |a, b| a + b, partials: |e, a, b, r| { let one = e.c(1.0); [one, one] };
    Sub "sub" 2 false, eval: |a, b| a - b, partials: |e, a, b, r| { [e.c(1.0), e.c(-1.0)] };
    Mul "mul" 2 true, eval: |a, b| a * b, partials: |e, a, b, r| { [b, a] };
    // d(a/b)/da = 1/b, d(a/b)/db = -r/b
    Div "div" 2 false, eval: |a, b| a / b, partials: |e, a, b, r| {
        let one = e.c(1.0);
        let q = e.div(r, b);
        [e.div(one, b), e.neg(q)]
    };
    Neg "neg" 1 false, eval: |a, b| -a, partials: |e, a, b, r| { [e.c(-1.0), e.c(0.0)] };
    Sin "sin" 1 false, eval: |a, b| a.sin(), partials: |e, a, b, r| { [e.un(Op::Cos, a), e.c(0.0)] };
    Cos "cos" 1 false, eval: |a, b| a.cos(), partials: |e, a, b, r| {
        let s = e.un(Op::Sin, a);
        [e.neg(s), e.c(0.0)]
    };
    // d tan = 1 + tan^2
    Tan "tan" 1 false, eval: |a, b| a.tan(), partials: |e, a, b, r| {
        let rr = e.mul(r, r);
        let one = e.c(1.0);
        [e.add(one, rr), e.c(0.0)]
    };
    Atan "atan" 1 false, eval: |a, b| a.atan(), partials: |e, a, b, r| {
        let aa = e.mul(a, a);
        let one = e.c(1.0);
        let d = e.add(one, aa);
        [e.div(one, d), e.c(0.0)]
    };
    // d atan2(y, x) = (x dy - y dx) / (x^2 + y^2)
    Atan2 "atan2" 2 false, eval: |a, b| a.atan2(b), partials: |e, a, b, r| {
        let aa = e.mul(a, a);
        let bb = e.mul(b, b);
        let d = e.add(aa, bb);
        let q = e.div(a, d);
        [e.div(b, d), e.neg(q)]
    };
    // d tanh = 1 - tanh^2
    Tanh "tanh" 1 false, eval: |a, b| a.tanh(), partials: |e, a, b, r| {
        let rr = e.mul(r, r);
        let one = e.c(1.0);
        [e.sub(one, rr), e.c(0.0)]
    };
    Exp "exp" 1 false, eval: |a, b| a.exp(), partials: |e, a, b, r| { [r, e.c(0.0)] };
    Ln "ln" 1 false, eval: |a, b| a.ln(), partials: |e, a, b, r| {
        let one = e.c(1.0);
        [e.div(one, a), e.c(0.0)]
    };
    Sqrt "sqrt" 1 false, eval: |a, b| a.sqrt(), partials: |e, a, b, r| {
        let half = e.c(0.5);
        [e.div(half, r), e.c(0.0)]
    };
    Abs "abs" 1 false, eval: |a, b| a.abs(), partials: |e, a, b, r| { [e.un(Op::Sign, a), e.c(0.0)] };
    Sign "sign" 1 false, eval: |a, b| sign(a, b), partials: |e, a, b, r| { let z = e.c(0.0); [z, z] };
    // d a^n / da = n a^(n-1); the exponent (a constant node) has no derivative
    Powi "powi" 2 false, eval: |a, n| a.powi(n as i32), partials: |e, a, n, r| {
        let k = e.const_value(n).unwrap_or(f64::NAN);
        let km1 = e.c(k - 1.0);
        let p = e.apply(Op::Powi, a, km1);
        let kk = e.c(k);
        [e.mul(p, kk), e.c(0.0)]
    };
}

/// `sign(a)`: -1, 0 or 1 (NaN stays NaN).
pub fn sign(a: f64, _: f64) -> f64 {
    if a > 0.0 {
        1.0
    } else if a < 0.0 {
        -1.0
    } else {
        a * 0.0
    }
}

impl Op {
    /// The table entry.
    #[inline]
    pub fn info(self) -> &'static OpInfo {
        &OPS[self as usize]
    }

    /// Looks an operation up by its table name.
    pub fn from_name(name: &str) -> Option<Op> {
        OPS.iter().find(|i| i.name == name).map(|i| i.op)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_indexed_by_discriminant() {
        for (i, info) in OPS.iter().enumerate() {
            assert_eq!(info.op as usize, i, "{}", info.name);
            assert_eq!(Op::from_name(info.name), Some(info.op));
        }
    }
}
