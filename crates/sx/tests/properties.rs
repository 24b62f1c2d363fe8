//! Property tests of the graph, AD and tape on random expressions: values against direct f64
//! evaluation, Jacobians against forward-mode dual numbers (num-dual) and central finite
//! differences, Hessians for symmetry and against differences of gradients, lane-batched against
//! scalar evaluation (bit for bit), and JSON round trips. Expressions include linear combinations
//! (`lin` nodes), and every reverse sweep builds them.
//!
//! Failing cases are persisted by proptest in `proptest-regressions/` (committed).

use num_dual::{Dual64, DualNum};
use proptest::prelude::*;
use proptest::test_runner::FileFailurePersistence;
use sx::{export, Function, Graph, Mode, Scalar, Sx, LANES};

/// A random expression over `NV` variables. Every operation is applied to an argument kept in a
/// safe domain (e.g. `ln(x^2 + 0.5)`), so values and derivatives are finite everywhere.
#[derive(Clone, Debug)]
enum E {
    Var(usize),
    Const(f64),
    Add(Box<E>, Box<E>),
    Sub(Box<E>, Box<E>),
    Mul(Box<E>, Box<E>),
    Div(Box<E>, Box<E>),
    Neg(Box<E>),
    Sin(Box<E>),
    Cos(Box<E>),
    Tanh(Box<E>),
    Atan(Box<E>),
    Exp(Box<E>),
    Ln(Box<E>),
    Sqrt(Box<E>),
    Tan(Box<E>),
    Atan2(Box<E>, Box<E>),
    Powi(Box<E>, i32),
    /// A linear combination with constant coefficients ([`Scalar::dot`]; one `lin` node).
    Dot(Vec<(E, f64)>),
}

const NV: usize = 3;

fn expr() -> impl Strategy<Value = E> {
    let leaf = prop_oneof![(0..NV).prop_map(E::Var), (-2.0..2.0f64).prop_map(E::Const)];
    leaf.prop_recursive(5, 48, 2, |inner| {
        let b = |e: E| Box::new(e);
        prop_oneof![
            (inner.clone(), inner.clone()).prop_map(move |(x, y)| E::Add(b(x), b(y))),
            (inner.clone(), inner.clone()).prop_map(move |(x, y)| E::Sub(b(x), b(y))),
            (inner.clone(), inner.clone()).prop_map(move |(x, y)| E::Mul(b(x), b(y))),
            (inner.clone(), inner.clone()).prop_map(move |(x, y)| E::Div(b(x), b(y))),
            inner.clone().prop_map(move |x| E::Neg(b(x))),
            inner.clone().prop_map(move |x| E::Sin(b(x))),
            inner.clone().prop_map(move |x| E::Cos(b(x))),
            inner.clone().prop_map(move |x| E::Tanh(b(x))),
            inner.clone().prop_map(move |x| E::Atan(b(x))),
            inner.clone().prop_map(move |x| E::Exp(b(x))),
            inner.clone().prop_map(move |x| E::Ln(b(x))),
            inner.clone().prop_map(move |x| E::Sqrt(b(x))),
            inner.clone().prop_map(move |x| E::Tan(b(x))),
            (inner.clone(), inner.clone()).prop_map(move |(x, y)| E::Atan2(b(x), b(y))),
            (inner.clone(), 2..4i32).prop_map(move |(x, n)| E::Powi(b(x), n)),
            // coefficients include 0 and +-1, which construction simplifies
            prop::collection::vec((inner, prop_oneof![Just(0.0), Just(1.0), Just(-1.0), -2.0..2.0f64]), 1..5)
                .prop_map(E::Dot),
        ]
    })
}

/// The operations the evaluator needs, for f64, Sx and dual numbers.
trait Num: Copy {
    fn k(v: f64) -> Self;
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    fn div(self, o: Self) -> Self;
    fn neg(self) -> Self;
    fn f(self, name: &str) -> Self;
    fn atan2(self, o: Self) -> Self;
    fn powi(self, n: i32) -> Self;
    fn dot(xs: &[Self], ks: &[f64]) -> Self;
}

macro_rules! num_via_scalar {
    ($t:ty) => {
        impl Num for $t {
            fn k(v: f64) -> Self {
                <$t as Scalar>::cst(v)
            }
            fn add(self, o: Self) -> Self {
                self + o
            }
            fn sub(self, o: Self) -> Self {
                self - o
            }
            fn mul(self, o: Self) -> Self {
                self * o
            }
            fn div(self, o: Self) -> Self {
                self / o
            }
            fn neg(self) -> Self {
                -self
            }
            fn f(self, name: &str) -> Self {
                match name {
                    "sin" => Scalar::sin(self),
                    "cos" => Scalar::cos(self),
                    "tanh" => Scalar::tanh(self),
                    "atan" => Scalar::atan(self),
                    "exp" => Scalar::exp(self),
                    "ln" => Scalar::ln(self),
                    "sqrt" => Scalar::sqrt(self),
                    "tan" => Scalar::tan(self),
                    _ => unreachable!(),
                }
            }
            fn atan2(self, o: Self) -> Self {
                Scalar::atan2(self, o)
            }
            fn powi(self, n: i32) -> Self {
                Scalar::powi(self, n)
            }
            fn dot(xs: &[Self], ks: &[f64]) -> Self {
                <$t as Scalar>::dot(xs, ks)
            }
        }
    };
}
num_via_scalar!(f64);
num_via_scalar!(Sx);

impl Num for Dual64 {
    fn k(v: f64) -> Self {
        Dual64::from(v)
    }
    fn add(self, o: Self) -> Self {
        self + o
    }
    fn sub(self, o: Self) -> Self {
        self - o
    }
    fn mul(self, o: Self) -> Self {
        self * o
    }
    fn div(self, o: Self) -> Self {
        self / o
    }
    fn neg(self) -> Self {
        -self
    }
    fn f(self, name: &str) -> Self {
        match name {
            "sin" => DualNum::sin(&self),
            "cos" => DualNum::cos(&self),
            "tanh" => DualNum::tanh(&self),
            "atan" => DualNum::atan(&self),
            "exp" => DualNum::exp(&self),
            "ln" => DualNum::ln(&self),
            "sqrt" => DualNum::sqrt(&self),
            "tan" => DualNum::tan(&self),
            _ => unreachable!(),
        }
    }
    fn atan2(self, o: Self) -> Self {
        DualNum::atan2(&self, o)
    }
    fn powi(self, n: i32) -> Self {
        DualNum::powi(&self, n)
    }
    fn dot(xs: &[Self], ks: &[f64]) -> Self {
        xs.iter().zip(ks).fold(Dual64::from(0.0), |acc, (x, k)| acc + *x * *k)
    }
}

/// Evaluates an expression; unsafe domains are mapped into safe ones the same way for every type.
fn ev<T: Num>(e: &E, x: &[T]) -> T {
    let sq_plus = |v: T, c: f64| v.mul(v).add(T::k(c));
    match e {
        E::Var(i) => x[*i],
        E::Const(c) => T::k(*c),
        E::Add(a, b) => ev(a, x).add(ev(b, x)),
        E::Sub(a, b) => ev(a, x).sub(ev(b, x)),
        E::Mul(a, b) => ev(a, x).mul(ev(b, x)),
        E::Div(a, b) => ev(a, x).div(sq_plus(ev(b, x), 0.5)),
        E::Neg(a) => ev(a, x).neg(),
        E::Sin(a) => ev(a, x).f("sin"),
        E::Cos(a) => ev(a, x).f("cos"),
        E::Tanh(a) => ev(a, x).f("tanh"),
        E::Atan(a) => ev(a, x).f("atan"),
        E::Exp(a) => ev(a, x).f("tanh").f("exp"),
        E::Ln(a) => sq_plus(ev(a, x), 0.5).f("ln"),
        E::Sqrt(a) => sq_plus(ev(a, x), 0.1).f("sqrt"),
        E::Tan(a) => ev(a, x).f("tanh").mul(T::k(0.7)).f("tan"),
        E::Atan2(a, b) => ev(a, x).atan2(sq_plus(ev(b, x), 0.3)),
        E::Powi(a, n) => ev(a, x).f("tanh").add(T::k(1.5)).powi(*n),
        E::Dot(terms) => {
            let xs: Vec<T> = terms.iter().map(|(a, _)| ev(a, x)).collect();
            let ks: Vec<f64> = terms.iter().map(|(_, k)| *k).collect();
            T::dot(&xs, &ks)
        }
    }
}

fn point() -> impl Strategy<Value = [f64; NV]> {
    prop::array::uniform3(-1.5..1.5f64)
}

/// `|a - b| <= tol (1 + max(|a|, |b|))`.
fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

struct Built {
    g: Graph,
    x: Vec<Sx>,
    f: Sx,
}

fn build(e: &E) -> Built {
    let g = Graph::new();
    let x = g.symbols("x", NV);
    let f = ev(e, &x);
    Built { g, x, f }
}

fn eval1(fun: &Function, x: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; fun.n_outputs()];
    let mut ws = fun.workspace();
    fun.eval(x, &mut out, &mut ws).unwrap();
    out
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 192,
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct("tests/proptest-regressions/properties.txt"))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn values_match_direct_evaluation(e in expr(), p in point()) {
        let b = build(&e);
        let fun = Function::compile("f", &b.g, &b.x, &[b.f]).unwrap();
        let tape = eval1(&fun, &p)[0];
        let direct = ev(&e, &p[..]);
        // the tape fuses multiply-adds: allow rounding differences
        prop_assert!(close(tape, direct, 1e-12), "tape {tape} direct {direct}");
    }

    #[test]
    fn jacobian_matches_dual_numbers_and_differences(e in expr(), p in point()) {
        let b = build(&e);
        for mode in [Mode::Forward, Mode::Reverse] {
            let j = b.g.jacobian_with(&[b.f], &b.x, mode);
            let fun = Function::compile("j", &b.g, &b.x, &j.entries).unwrap();
            let jv = eval1(&fun, &p);
            for k in 0..NV {
                let xd: Vec<Dual64> = (0..NV).map(|i| Dual64::new(p[i], if i == k { 1.0 } else { 0.0 })).collect();
                let dual = ev(&e, &xd).eps;
                prop_assert!(close(jv[k], dual, 1e-10), "{mode:?} d/dx{k}: tape {} dual {dual}", jv[k]);
                let h = 1e-6;
                let (mut xp, mut xm) = (p, p);
                xp[k] += h;
                xm[k] -= h;
                let fd = (ev(&e, &xp[..]) - ev(&e, &xm[..])) / (2.0 * h);
                prop_assert!(close(jv[k], fd, 1e-5), "{mode:?} d/dx{k}: tape {} fd {fd}", jv[k]);
            }
            // structural zeros are real zeros
            for k in 0..NV {
                if !j.sparsity.contains(0, k) {
                    prop_assert!(j.get(0, k).is_zero());
                }
            }
        }
    }

    #[test]
    fn hessian_is_symmetric_and_matches_gradient_differences(e in expr(), p in point()) {
        let b = build(&e);
        let hess = b.g.hessian(b.f, &b.x);
        let grad = b.g.gradient(b.f, &b.x);
        let hf = Function::compile("h", &b.g, &b.x, &hess.entries).unwrap();
        let gf = Function::compile("g", &b.g, &b.x, &grad).unwrap();
        let hv = eval1(&hf, &p);
        for i in 0..NV {
            for k in 0..NV {
                prop_assert!(close(hv[i * NV + k], hv[k * NV + i], 1e-9), "H[{i}][{k}] {} vs {}", hv[i * NV + k], hv[k * NV + i]);
            }
        }
        let h = 1e-5;
        for k in 0..NV {
            let (mut xp, mut xm) = (p, p);
            xp[k] += h;
            xm[k] -= h;
            let (gp, gm) = (eval1(&gf, &xp), eval1(&gf, &xm));
            for i in 0..NV {
                let fd = (gp[i] - gm[i]) / (2.0 * h);
                prop_assert!(close(hv[i * NV + k], fd, 1e-4), "H[{i}][{k}] {} fd {fd}", hv[i * NV + k]);
            }
        }
    }

    #[test]
    fn lanes_equal_scalar_bit_for_bit(e in expr(), pts in prop::collection::vec(point(), LANES)) {
        let b = build(&e);
        let j = b.g.jacobian(&[b.f], &b.x);
        let mut outs = vec![b.f];
        outs.extend_from_slice(&j.entries);
        let fun = Function::compile("fj", &b.g, &b.x, &outs).unwrap();
        let mut xin = vec![0.0; NV * LANES];
        for (l, p) in pts.iter().enumerate() {
            for i in 0..NV {
                xin[i * LANES + l] = p[i];
            }
        }
        let mut lo = vec![0.0; fun.n_outputs() * LANES];
        let mut lws = fun.lane_workspace();
        fun.eval_lanes(&xin, &mut lo, &mut lws).unwrap();
        for (l, p) in pts.iter().enumerate() {
            let s = eval1(&fun, p);
            for (o, v) in s.iter().enumerate() {
                prop_assert_eq!(v.to_bits(), lo[o * LANES + l].to_bits(), "output {} lane {}", o, l);
            }
        }
    }

    #[test]
    fn json_round_trip_keeps_hash_and_values(e in expr(), p in point()) {
        let b = build(&e);
        let j = b.g.jacobian(&[b.f], &b.x);
        let mut outs = vec![b.f];
        outs.extend_from_slice(&j.entries);
        let text = export::to_json(&b.g, &outs);
        let back = export::from_json(&text).unwrap();
        prop_assert_eq!(export::content_hash(&b.g, &outs), export::content_hash(&back.graph, &back.outputs));
        prop_assert_eq!(export::to_json(&back.graph, &back.outputs), text);
        // symbols come back in file order; map them to the original inputs by name
        let names: Vec<String> = back.symbols.iter().map(|s| back.graph.symbol_name(*s).unwrap()).collect();
        let inputs: Vec<Sx> = (0..NV)
            .map(|i| names.iter().position(|n| *n == format!("x[{i}]")).map(|k| back.symbols[k]))
            .map(|s| s.unwrap_or_else(|| back.graph.symbol("unused")))
            .collect();
        let f1 = Function::compile("a", &b.g, &b.x, &outs).unwrap();
        let f2 = Function::compile("b", &back.graph, &inputs, &back.outputs).unwrap();
        let (v1, v2) = (eval1(&f1, &p), eval1(&f2, &p));
        for (a, c) in v1.iter().zip(&v2) {
            prop_assert_eq!(a.to_bits(), c.to_bits());
        }
    }
}

/// Dense layers of several sizes: forward- and reverse-mode Jacobians agree with a hand-written
/// Jacobian, with a tolerance that scales with the size.
#[test]
fn dense_layers_of_several_sizes() {
    let mut seed = 12345u64;
    let mut rnd = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    for &(n, m) in &[(1, 1), (3, 2), (8, 5), (40, 17), (100, 3)] {
        let w: Vec<f64> = (0..n * m).map(|_| rnd()).collect();
        let x0: Vec<f64> = (0..n).map(|_| rnd()).collect();
        let g = Graph::new();
        let x = g.symbols("x", n);
        let y: Vec<Sx> = (0..m).map(|i| (0..n).map(|k| x[k] * w[i * n + k]).sum::<Sx>().tanh()).collect();
        for mode in [Mode::Forward, Mode::Reverse] {
            let j = g.jacobian_with(&y, &x, mode);
            let f = Function::compile("j", &g, &x, &j.entries).unwrap();
            let jv = eval1(&f, &x0);
            for i in 0..m {
                let pre: f64 = (0..n).map(|k| x0[k] * w[i * n + k]).sum();
                let d = 1.0 - pre.tanh().powi(2);
                for k in 0..n {
                    let exact = d * w[i * n + k];
                    let tol = 1e-15 * (n as f64) * 4.0;
                    assert!((jv[i * n + k] - exact).abs() <= tol, "{n}x{m} {mode:?} J[{i}][{k}]");
                }
            }
            assert_eq!(j.sparsity.nnz(), n * m);
        }
    }
}
