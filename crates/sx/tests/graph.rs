//! Construction-time simplification, scopes, gated (sparse-ensemble) evaluation, audit views,
//! exports and error handling.

use sx::{export, Function, Gate, Graph, Scalar, Sx, SxError, LANES};

#[test]
fn hash_consing_and_simplification() {
    let g = Graph::new();
    let x = g.symbol("x");
    let y = g.symbol("y");
    assert_eq!(x * y, y * x, "commutative operations share a node");
    assert_eq!((x + y).sin(), (y + x).sin());
    assert_eq!(x * 1.0, x);
    assert_eq!(1.0 * x, x);
    assert_eq!(x + 0.0, x);
    assert_eq!(x - 0.0, x);
    assert!((x * 0.0).is_zero());
    assert!((x - x).is_zero());
    assert_eq!(-(-x), x);
    assert_eq!(x / 1.0, x);
    assert_eq!(x.powi(1), x);
    assert_eq!(Sx::from(2.0) * 3.0 + 1.0, Sx::from(7.0), "constant folding");
    assert_eq!(Scalar::sin(Sx::from(0.5)).constant_value(), Some(0.5f64.sin()));
    let n0 = g.len();
    let _again = (x + y).sin() * x;
    let _same = (y + x).sin() * x;
    assert_eq!(g.len(), n0 + 1, "only the new product is a new node");
}

/// Hash-consing across many regions of the consing tables and through their growth: building
/// the same expressions again finds every node (no new ones), and different constants stay
/// distinct, for several graph sizes.
#[test]
fn hash_consing_survives_table_growth() {
    for n in [100usize, 5_000, 60_000] {
        let g = Graph::new();
        let x = g.symbol("x");
        let build = |g: &Graph| {
            // many constants (the leaves table grows), chains over old and new nodes (region tables)
            let mut acc = x;
            let mut out = Vec::with_capacity(n);
            for i in 0..n {
                let k = g.constant(1.0 + i as f64 * 1e-3);
                acc = acc * k + x;
                out.push(acc);
                if i % 7 == 0 {
                    out.push(out[i / 2] * out[i / 3]);
                }
            }
            out
        };
        let first = build(&g);
        let len = g.len();
        let second = build(&g);
        assert_eq!(g.len(), len, "n = {n}: rebuilding created nodes");
        assert_eq!(first, second, "n = {n}");
        assert_ne!(g.constant(1.0), g.constant(1.0 + 1e-3));
    }
}

#[test]
fn scopes_are_recorded_and_nested() {
    let g = Graph::new();
    let x = g.symbol("x");
    let (a, b) = g.scope("specialist[3]", || {
        let a = x.tanh();
        let b = g.scope("layer[2]", || a * 2.0);
        (a, b)
    });
    assert_eq!(g.scope_of(a), "specialist[3]");
    assert_eq!(g.scope_of(b), "specialist[3]/layer[2]");
    assert_eq!(g.scope_of(x), "");
    let st = export::stats(&g, &[b]);
    // the product and its constant operand
    assert_eq!(st.scopes["specialist[3]/layer[2]"], 2);
    assert_eq!(st.depth, 2);
}

/// A small ensemble: `y = sum_i w_i f_i(z)` with each `f_i` in its own scope.
fn ensemble(g: &Graph, n: usize) -> (Vec<Sx>, Vec<Sx>, Vec<Sx>) {
    let z = g.symbols("z", 2);
    let w = g.symbols("w", n);
    let mut y = vec![Sx::ZERO; 2];
    for i in 0..n {
        let f = g.scope(&format!("specialist[{i}]"), || {
            let c = 0.3 + 0.1 * i as f64;
            let h = (z[0] * c + z[1] * (1.0 - c)).tanh();
            let h2 = (h * z[0] * (0.5 + c) - z[1]).tanh();
            [h2 * 1.5 + c, (h2 * h).sin()]
        });
        y[0] += w[i] * f[0];
        y[1] += w[i] * f[1];
    }
    (z, w, y)
}

#[test]
fn skipped_gates_equal_zero_weights() {
    let g = Graph::new();
    let n = 5;
    let (z, w, y) = ensemble(&g, n);
    let j = g.jacobian(&y, &z);
    let mut outs = y.clone();
    outs.extend_from_slice(&j.entries);
    let mut inputs = z.clone();
    inputs.extend_from_slice(&w);
    let gates: Vec<Gate> = (0..n).map(|i| Gate { scope: format!("specialist[{i}]"), weight: w[i] }).collect();
    let f = Function::compile_gated("ens", &g, &inputs, &outs, &gates).unwrap();
    for (g_, size) in f.stats().gates.iter().map(|(s, k)| (s.clone(), *k)) {
        assert!(size > 0, "{g_} skips nothing");
    }
    let mut ws = f.workspace();
    let mut full = vec![0.0; f.n_outputs()];
    let mut sparse = vec![0.0; f.n_outputs()];
    // every subset of zero weights
    for pattern in 0u32..(1 << n) {
        let mut x = vec![0.4, -0.7];
        x.extend((0..n).map(|i| if pattern >> i & 1 == 1 { 0.0 } else { 0.1 + 0.2 * i as f64 }));
        f.eval_full(&x, &mut full, &mut ws).unwrap();
        let info = f.eval(&x, &mut sparse, &mut ws).unwrap();
        assert_eq!(info.skipped_gates, pattern as u64);
        assert_eq!(full, sparse, "pattern {pattern:b}");
    }
    // lanes: a gate is skipped only if its weight is zero in every lane
    let mut xl = vec![0.0; f.n_inputs() * LANES];
    for l in 0..LANES {
        xl[l] = 0.1 * l as f64;
        xl[LANES + l] = -0.05 * l as f64;
        for i in 0..n {
            xl[(2 + i) * LANES + l] = if i == 1 || (i == 3 && l == 7) { 0.5 } else { 0.0 };
        }
    }
    let mut lf = vec![0.0; f.n_outputs() * LANES];
    let mut ls = vec![0.0; f.n_outputs() * LANES];
    let mut lws = f.lane_workspace();
    f.eval_lanes_full(&xl, &mut lf, &mut lws).unwrap();
    let info = f.eval_lanes(&xl, &mut ls, &mut lws).unwrap();
    assert_eq!(info.skipped_gates, 0b10101);
    assert_eq!(lf, ls);
}

#[test]
fn skipping_ignores_non_finite_values_behind_a_zero_weight() {
    let g = Graph::new();
    let x = g.symbol("x");
    let w = g.symbols("w", 2);
    let a = g.scope("a", || (x - 1.0).ln()); // NaN for x < 1
    let b = g.scope("b", || x * 2.0);
    let y = w[0] * a + w[1] * b;
    let gates = [Gate { scope: "a".into(), weight: w[0] }, Gate { scope: "b".into(), weight: w[1] }];
    let f = Function::compile_gated("f", &g, &[x, w[0], w[1]], &[y], &gates).unwrap();
    let mut ws = f.workspace();
    let mut out = [0.0];
    f.eval(&[0.5, 0.0, 1.0], &mut out, &mut ws).unwrap();
    assert_eq!(out[0], 1.0, "the zero-weight specialist's NaN does not leak");
    f.eval_full(&[0.5, 0.0, 1.0], &mut out, &mut ws).unwrap();
    assert!(out[0].is_nan(), "without skipping, 0 * NaN is NaN");
}

#[test]
fn derivative_contributions_by_scope_sum_to_the_derivative() {
    let g = Graph::new();
    let n = 3;
    let (z, w, y) = ensemble(&g, n);
    let parts = export::derivative_by_scope(&g, y[0], z[0], 1);
    let scopes: Vec<&str> = parts.iter().map(|c| c.scope.as_str()).collect();
    for i in 0..n {
        assert!(scopes.contains(&format!("specialist[{i}]").as_str()), "{scopes:?}");
    }
    let total = g.jacobian(&[y[0]], &[z[0]]).get(0, 0);
    let mut outs = vec![total];
    outs.extend(parts.iter().map(|c| c.expr));
    let mut inputs = z.clone();
    inputs.extend_from_slice(&w);
    let f = Function::compile("audit", &g, &inputs, &outs).unwrap();
    let x = [0.3, -0.2, 0.5, 0.3, 0.2];
    let mut out = vec![0.0; outs.len()];
    f.eval_full(&x, &mut out, &mut f.workspace()).unwrap();
    let sum: f64 = out[1..].iter().sum();
    assert!((sum - out[0]).abs() < 1e-14, "contributions {sum} vs derivative {}", out[0]);
    // each specialist's share is its weight times its own derivative
    for (k, c) in parts.iter().enumerate() {
        let i: usize = c.scope.trim_start_matches("specialist[").trim_end_matches(']').parse().unwrap();
        let zero_others: Vec<f64> = (0..n).map(|m| if m == i { x[2 + m] } else { 0.0 }).collect();
        let mut xi = x[..2].to_vec();
        xi.extend(zero_others);
        let mut oi = vec![0.0; outs.len()];
        f.eval_full(&xi, &mut oi, &mut f.workspace()).unwrap();
        assert!((out[1 + k] - oi[0]).abs() < 1e-14, "{}: {} vs {}", c.scope, out[1 + k], oi[0]);
    }
}

#[test]
fn exports_dot_stats_and_stable_hash() {
    let g = Graph::new();
    let (_, _, y) = ensemble(&g, 2);
    let dot = export::to_dot(&g, &y);
    assert!(dot.starts_with("digraph sx {"));
    assert!(dot.contains("label=\"specialist[1]\""));
    assert!(dot.contains("-> out1"));
    let st = export::stats(&g, &y);
    assert!(st.nodes > 20 && st.symbols == 4 && st.depth >= 5, "{st:?}");
    // the hash is a function of content only: the same graph built again hashes the same, and
    // hash values are fixed across runs and machines (this literal was recorded once)
    let g2 = Graph::new();
    let (_, _, y2) = ensemble(&g2, 2);
    assert_eq!(export::content_hash(&g, &y), export::content_hash(&g2, &y2));
    let g3 = Graph::new();
    let (_, _, y3) = ensemble(&g3, 3);
    assert_ne!(export::content_hash(&g, &y), export::content_hash(&g3, &y3));
    let h = Graph::new();
    let x = h.symbol("x");
    let e = (x * 2.0).sin() + 1.0;
    assert_eq!(format!("{:016x}", export::content_hash(&h, &[e])), STABLE_HASH);
}

/// Hash of `sin(x * 2) + 1`, recorded when the format was fixed (version 1).
const STABLE_HASH: &str = "c077e11e770ca97b";

#[test]
fn malformed_json_is_rejected_with_a_position() {
    let err = |t: &str| export::from_json(t).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err("{\"format\": \"sx-graph\", ").contains("line 1 column"), "{}", err("{"));
    assert!(err(r#"{"format":"other","version":1}"#).contains("format"));
    let e = export::from_json(r#"{"format":"sx-graph","version":7,"scopes":[""],"nodes":[],"outputs":[]}"#);
    assert!(matches!(e, Err(SxError::Version { found: 7, supported: 2 })));
    let base = |nodes: &str| {
        format!(r#"{{"format":"sx-graph","version":1,"scopes":[""],"nodes":[{nodes}],"outputs":[0]}}"#)
    };
    let e = err(&base(r#"{"op":"symbol","name":"x"},{"op":"add","args":[0,5]}"#));
    assert!(e.contains("nodes[1].args[1]") && e.contains("not defined before"), "{e}");
    let e = err(&base(r#"{"op":"frobnicate","args":[0]}"#));
    assert!(e.contains("nodes[0].op") && e.contains("frobnicate"), "{e}");
    let e = err(&base(r#"{"op":"symbol","name":"x"},{"op":"sin","args":[0,0]}"#));
    assert!(e.contains("nodes[1].args") && e.contains("takes 1"), "{e}");
    let e = err(&base(r#"{"op":"const","value":"abc"}"#));
    assert!(e.contains("nodes[0].value"), "{e}");
    let e = err(&base(r#"{"op":"symbol","name":"x","scope":3}"#));
    assert!(e.contains("nodes[0].scope"), "{e}");
    // linear combinations: version 2 only, one coefficient per argument, at least two terms
    let lin =
        r#"{"op":"symbol","name":"x"},{"op":"symbol","name":"y"},{"op":"lin","args":[0,1],"coefs":[2,3]}"#;
    let e = err(&base(lin));
    assert!(e.contains("nodes[2].op") && e.contains("version 2"), "{e}");
    let v2 = |nodes: &str| base(nodes).replace(r#""version":1"#, r#""version":2"#);
    assert!(export::from_json(&v2(lin)).is_ok());
    let e = err(&v2(
        r#"{"op":"symbol","name":"x"},{"op":"symbol","name":"y"},{"op":"lin","args":[0,1],"coefs":[2]}"#,
    ));
    assert!(e.contains("nodes[2].coefs") && e.contains("1 coefficients for 2"), "{e}");
    let e = err(&v2(r#"{"op":"symbol","name":"x"},{"op":"lin","args":[0],"coefs":[2]}"#));
    assert!(e.contains("nodes[1].args") && e.contains("at least 2"), "{e}");
    let e = err(&v2(r#"{"op":"symbol","name":"x"},{"op":"lin","args":[0,0],"coefs":[2,"x"]}"#));
    assert!(e.contains("nodes[1].coefs[1]"), "{e}");
    let e = err(&v2(r#"{"op":"symbol","name":"x"},{"op":"lin","args":[0,4],"coefs":[2,1]}"#));
    assert!(e.contains("nodes[1].args[1]") && e.contains("not defined before"), "{e}");
}

#[test]
fn linear_combinations_simplify_hash_cons_and_differentiate() {
    let g = Graph::new();
    let x = g.symbols("x", 3);
    let dot = Sx::dot(&x, &[2.0, -1.0, 0.5]);
    let n = g.len();
    assert_eq!(Sx::dot(&x, &[2.0, -1.0, 0.5]), dot, "the same terms are one node");
    assert_eq!(g.len(), n);
    assert_ne!(Sx::dot(&x, &[2.0, -1.0, 0.25]), dot, "another coefficient is another node");
    assert_ne!(Sx::dot(&[x[1], x[0], x[2]], &[-1.0, 2.0, 0.5]), dot, "terms keep their order");
    assert_eq!(
        g.operands(dot.node_id().unwrap()),
        x.iter().map(|v| v.node_id().unwrap()).collect::<Vec<_>>()
    );
    assert_eq!(g.lin_coefficients(dot.node_id().unwrap()), vec![2.0, -1.0, 0.5]);
    // simplification: zero terms dropped, one term left is that term (scaled), constants fold
    assert_eq!(Sx::dot(&x, &[0.0, 1.0, 0.0]), x[1]);
    assert_eq!(Sx::dot(&[x[0], Sx::ZERO], &[3.0, 4.0]), x[0] * 3.0);
    assert_eq!(Sx::dot(&x, &[0.0, 0.0, 0.0]).constant_value(), Some(0.0));
    assert_eq!(Sx::dot(&[Sx::from(2.0), Sx::from(3.0)], &[0.5, 2.0]).constant_value(), Some(7.0));
    assert_eq!(Sx::dot(&[g.constant(2.0), g.constant(3.0)], &[0.5, 2.0]).constant_value(), Some(7.0));
    // value, Jacobian and Hessian of a nonlinear function of linear combinations
    let u = Sx::dot(&x, &[0.3, -0.7, 1.1]);
    let v = Sx::dot(&[u, x[0], x[2]], &[1.5, 0.25, -2.0]);
    let f = u.tanh() * v + v.sin();
    let jac = g.jacobian(&[f], &x);
    let hes = g.hessian(f, &x);
    let mut outs = vec![f];
    outs.extend(&jac.entries);
    outs.extend(&hes.entries);
    let fun = Function::compile("lin", &g, &x, &outs).unwrap();
    let eval = |p: &[f64]| {
        let mut out = vec![0.0; outs.len()];
        fun.eval(p, &mut out, &mut fun.workspace()).unwrap();
        out
    };
    let p = [0.4, -0.3, 0.9];
    let r = eval(&p);
    let fv = |p: &[f64]| {
        let u = 0.3 * p[0] - 0.7 * p[1] + 1.1 * p[2];
        let v = 1.5 * u + 0.25 * p[0] - 2.0 * p[2];
        u.tanh() * v + v.sin()
    };
    assert!((r[0] - fv(&p)).abs() < 1e-14, "value {} vs {}", r[0], fv(&p));
    let h = 1e-5;
    for j in 0..3 {
        let (mut a, mut b) = (p, p);
        a[j] += h;
        b[j] -= h;
        let fd = (fv(&a) - fv(&b)) / (2.0 * h);
        assert!((r[1 + j] - fd).abs() < 1e-8, "df/dx{j}: {} vs {fd}", r[1 + j]);
        let (ga, gb) = (eval(&a), eval(&b));
        for i in 0..3 {
            let fd2 = (ga[1 + i] - gb[1 + i]) / (2.0 * h);
            assert!((r[4 + 3 * j + i] - fd2).abs() < 1e-7, "d2f/dx{j}dx{i}: {} vs {fd2}", r[4 + 3 * j + i]);
        }
    }
    // forward and reverse mode agree, and the JSON round trip keeps hash and values
    let jf = g.jacobian_with(&[f], &x, sx::Mode::Forward);
    let jr = g.jacobian_with(&[f], &x, sx::Mode::Reverse);
    let both = Function::compile("fr", &g, &x, &[jf.entries, jr.entries].concat()).unwrap();
    let mut o = [0.0; 6];
    both.eval(&p, &mut o, &mut both.workspace()).unwrap();
    for j in 0..3 {
        assert!((o[j] - o[3 + j]).abs() < 1e-14, "forward {} vs reverse {}", o[j], o[3 + j]);
    }
    let json = export::to_json(&g, &outs);
    assert!(json.contains(r#""op":"lin""#) && json.contains(r#""version":2"#));
    let back = export::from_json(&json).unwrap();
    assert_eq!(export::content_hash(&g, &outs), export::content_hash(&back.graph, &back.outputs));
    // a scoped linear combination imports into its scope and leaves the scope stack as it was:
    // what is built afterwards on the imported graph is in the root scope
    let h = Graph::new();
    let y = h.symbols("y", 2);
    let d = h.scope("layer", || Sx::dot(&y, &[0.5, -2.0]));
    let back = export::from_json(&export::to_json(&h, &[d])).unwrap();
    assert_eq!(back.graph.scope_of(back.outputs[0]), "layer");
    assert_eq!(back.graph.scope_of(back.outputs[0] * back.outputs[0]), "");
}

#[test]
fn compile_and_eval_errors() {
    let g = Graph::new();
    let x = g.symbol("x");
    let y = g.symbol("y");
    let e = Function::compile("f", &g, &[x], &[x * y]).unwrap_err();
    assert!(matches!(&e, SxError::FreeSymbol { name } if name == "y"), "{e}");
    let e = Function::compile("f", &g, &[x, x], &[x]).unwrap_err();
    assert!(matches!(e, SxError::DuplicateInput { index: 1, .. }));
    let e = Function::compile("f", &g, &[x * 2.0], &[x]).unwrap_err();
    assert!(matches!(e, SxError::NotASymbol { index: 0 }));
    let e = Function::compile_gated("f", &g, &[x], &[x * y], &[Gate { scope: "s".into(), weight: y }])
        .unwrap_err();
    assert!(matches!(e, SxError::GateNotAnInput { .. }));
    let f = Function::compile("f", &g, &[x, y], &[x * y, x + y]).unwrap();
    let mut ws = f.workspace();
    let mut out = [0.0; 2];
    let e = f.eval(&[1.0], &mut out, &mut ws).unwrap_err().to_string();
    assert!(e.contains("inputs has size 1, expected 2"), "{e}");
    let e = f.eval(&[1.0, 2.0], &mut out[..1], &mut ws).unwrap_err().to_string();
    assert!(e.contains("outputs has size 1, expected 2"), "{e}");
    let mut lws = f.lane_workspace();
    assert!(f.eval(&[1.0, 2.0], &mut out, &mut lws).is_err(), "a lane workspace is not a scalar one");
    assert!(f.eval_lanes(&[1.0; 2 * LANES], &mut [0.0; 2 * LANES], &mut ws).is_err());
    f.eval(&[3.0, 4.0], &mut out, &mut ws).unwrap();
    assert_eq!(out, [12.0, 7.0]);
    // constant outputs and outputs that are inputs
    let f = Function::compile("c", &g, &[x], &[Sx::from(2.5), x, g.constant(-1.0)]).unwrap();
    let mut out = [0.0; 3];
    f.eval(&[9.0], &mut out, &mut f.workspace()).unwrap();
    assert_eq!(out, [2.5, 9.0, -1.0]);
}

#[test]
fn lagrangian_hessian_matches_its_definition() {
    let g = Graph::new();
    let x = g.symbols("x", 2);
    let lam = g.symbols("lambda", 2);
    let sigma = g.symbol("sigma");
    let f = x[0] * x[0] * x[1] + x[1].sin();
    let c = [x[0] * x[1], (x[0] + x[1]).exp()];
    let h = g.lagrangian_hessian(f, sigma, &c, &lam, &x);
    let mut inputs = x.clone();
    inputs.extend_from_slice(&lam);
    inputs.push(sigma);
    let fun = Function::compile("h", &g, &inputs, &h.entries).unwrap();
    let (x0, x1, l0, l1, s) = (0.7, -0.3, 2.0, -0.5, 1.5);
    let mut out = [0.0; 4];
    fun.eval(&[x0, x1, l0, l1, s], &mut out, &mut fun.workspace()).unwrap();
    let e = (x0 + x1).exp();
    let expect = [
        s * 2.0 * x1 + l1 * e,
        s * 2.0 * x0 + l0 + l1 * e,
        s * 2.0 * x0 + l0 + l1 * e,
        -s * x1.sin() + l1 * e,
    ];
    for k in 0..4 {
        assert!((out[k] - expect[k]).abs() < 1e-13, "H[{k}] {} vs {}", out[k], expect[k]);
    }
    assert_eq!(h.sparsity.lower().nnz(), 3);
}

/// A reverse sweep through a dense layer builds one node per adjoint component (a `lin` of the
/// weights), not a chain of `2 n` products and sums each: the gradient of
/// `f = sum_i c_i tanh(W_i . x)` adds O(n) nodes for an `n x n` layer (it was ~`2 n^2`).
#[test]
fn reverse_sweeps_through_dense_layers_stay_linear_in_size() {
    for n in [8usize, 32, 64] {
        let g = Graph::new();
        let x = g.symbols("x", n);
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut coef = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let w: Vec<Vec<f64>> = (0..n).map(|_| (0..n).map(|_| coef()).collect()).collect();
        let c: Vec<f64> = (0..n).map(|_| coef()).collect();
        let h: Vec<Sx> = w.iter().map(|row| Sx::dot(&x, row).tanh()).collect();
        let f = Sx::dot(&h, &c);
        let before = g.len();
        let grad = g.gradient(f, &x);
        let added = g.len() - before;
        assert!(added <= 6 * n + 8, "n = {n}: the gradient added {added} nodes");
        // and it is the gradient: sum_i c_i (1 - h_i^2) W_ij
        let fun = Function::compile("grad", &g, &x, &grad).unwrap();
        let p: Vec<f64> = (0..n).map(|j| 0.1 * j as f64 - 0.2).collect();
        let mut out = vec![0.0; n];
        fun.eval(&p, &mut out, &mut fun.workspace()).unwrap();
        for (j, o) in out.iter().enumerate() {
            let exact: f64 = (0..n)
                .map(|i| {
                    let hi = w[i].iter().zip(&p).map(|(a, b)| a * b).sum::<f64>().tanh();
                    c[i] * (1.0 - hi * hi) * w[i][j]
                })
                .sum();
            assert!((o - exact).abs() < 1e-12 * (1.0 + exact.abs()), "n = {n}, df/dx{j}: {o} vs {exact}");
        }
    }
}

/// A linear combination of more than 255 terms (a wide layer's output: 300 tanh units, each with
/// a bias, in a gated scope as an ensemble's specialist) compiles and evaluates to its sum. The
/// gated scheduler walked a `DotK`'s operands with a `u8` index, which wrapped past 255 and never
/// finished (a user's 5 -> 300 -> 3 MLP hung the OCP's build).
#[test]
fn a_gated_dot_product_of_300_terms_compiles_and_evaluates() {
    let g = Graph::new();
    let x = g.symbols("x", 2);
    let w = g.symbols("w", 2);
    let n = 300;
    let wide = |s: f64| {
        let terms: Vec<Sx> =
            (0..n).map(|i| (x[0] * (0.01 * i as f64) + x[1] * s + 0.1 * i as f64).tanh()).collect();
        let coefs: Vec<f64> = (0..n).map(|i| 1.0 / (1 + i) as f64).collect();
        Sx::dot(&terms, &coefs) + 0.5
    };
    let a = g.scope("a", || wide(0.3));
    let b = g.scope("b", || wide(-0.4));
    let y = w[0] * a + w[1] * b;
    let gates = [Gate { scope: "a".into(), weight: w[0] }, Gate { scope: "b".into(), weight: w[1] }];
    let f = Function::compile_gated("wide", &g, &[x[0], x[1], w[0], w[1]], &[y], &gates).unwrap();
    let p = [0.7, -0.2, 0.25, 0.75];
    let mut out = [0.0];
    f.eval(&p, &mut out, &mut f.workspace()).unwrap();
    let direct = |s: f64| {
        (0..n)
            .map(|i| (p[0] * (0.01 * i as f64) + p[1] * s + 0.1 * i as f64).tanh() / (1 + i) as f64)
            .sum::<f64>()
            + 0.5
    };
    let want = p[2] * direct(0.3) + p[3] * direct(-0.4);
    assert!((out[0] - want).abs() <= 1e-12 * want.abs().max(1.0), "{} vs {want}", out[0]);
}
