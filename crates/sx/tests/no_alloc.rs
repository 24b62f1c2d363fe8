//! Evaluation allocates nothing: a counting global allocator sees no allocation on this thread
//! during scalar, lane-batched and gated evaluation.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use sx::{Function, Gate, Graph, Scalar, Sx, LANES};

struct Counting;

thread_local! {
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    COUNT.with(Cell::get)
}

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
