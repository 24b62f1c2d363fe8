//! Evaluation allocates nothing: a counting global allocator sees no allocation on this thread
//! during scalar, lane-batched and gated evaluation.

use sx::{Function, Gate, Graph, Scalar, Sx, LANES};

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{allocations, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn evaluation_does_not_allocate() {
    let g = Graph::new();
    let z = g.symbols("z", 3);
    let w = g.symbols("w", 2);
    let f0 = g.scope("a", || (z[0] * z[1]).tanh() + z[2].sin());
    let f1 = g.scope("b", || (z[0] - z[2]).atan2(z[1] * z[1] + 1.0));
    let y = w[0] * f0 + w[1] * f1;
    let j = g.jacobian(&[y], &z);
    let mut outs = vec![y];
    outs.extend_from_slice(&j.entries);
    let mut inputs = z.clone();
    inputs.extend_from_slice(&w);
    let gates = [Gate { scope: "a".into(), weight: w[0] }, Gate { scope: "b".into(), weight: w[1] }];
    let f = Function::compile_gated("f", &g, &inputs, &outs, &gates).unwrap();
    let mut ws = f.workspace();
    let mut lws = f.lane_workspace();
    let x = [0.1, 0.2, 0.3, 0.5, 0.0];
    let xl = vec![0.25; inputs.len() * LANES];
    let mut out = vec![0.0; outs.len()];
    let mut outl = vec![0.0; outs.len() * LANES];
    let before = allocations();
    for _ in 0..100 {
        f.eval(&x, &mut out, &mut ws).unwrap();
        f.eval_full(&x, &mut out, &mut ws).unwrap();
        f.eval_lanes(&xl, &mut outl, &mut lws).unwrap();
        f.eval_lanes_full(&xl, &mut outl, &mut lws).unwrap();
    }
    assert_eq!(allocations() - before, 0, "evaluation allocated");
    // the counter works: building an expression allocates
    let before = allocations();
    let _ = Sx::from(1.0) + g.symbol("late");
    assert!(allocations() > before);
}
