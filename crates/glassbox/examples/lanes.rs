fn main() {
    let tape = glassbox::bench::ensemble_tape(1);
    let f = &tape.function;
    let n_in = f.n_inputs();
    let mut x = vec![0.3; n_in * sx::LANES];
    for (i, v) in x.iter_mut().enumerate() { *v = 0.1 + 0.001 * i as f64; }
    let mut ws = f.lane_workspace();
    let mut out = vec![0.0; f.n_outputs() * sx::LANES];
    let t = std::time::Instant::now();
    for _ in 0..500 { f.eval_lanes(&x, &mut out, &mut ws).unwrap(); }
    eprintln!("per call {:?} {:?}", t.elapsed() / 500, f.stats());
}
