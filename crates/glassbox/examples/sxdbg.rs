use sx::{Graph, Sx, Function, Gate};
fn main() {
    let mlps: Vec<glassbox::specialist::Mlp> = (0..8u64).map(|i| glassbox::specialist::Mlp::random(&[5,64,64,64,3], 1 + i)).collect();
    let t = std::time::Instant::now();
    let g = Graph::with_capacity(1 << 20);
    let z = g.symbols("z", 5);
    let w = g.symbols("w", 8);
    let mut y = vec![Sx::ZERO; 3];
    for (i, m) in mlps.iter().enumerate() {
        let psi = g.scope(&format!("specialist[{i}]"), || m.forward_sx(&g, &z));
        for k in 0..3 { y[k] = y[k] + w[i] * psi[k]; }
    }
    println!("graph {:?} nodes {}", t.elapsed(), g.len());
    let t = std::time::Instant::now();
    let jac = g.jacobian(&y, &z);
    println!("jac {:?} nodes {}", t.elapsed(), g.len());
    let t = std::time::Instant::now();
    let mut outputs = y.clone(); outputs.extend_from_slice(&jac.entries);
    let mut inputs = z.clone(); inputs.extend_from_slice(&w);
    let gates: Vec<Gate> = (0..8).map(|i| Gate { scope: format!("specialist[{i}]"), weight: w[i] }).collect();
    let f = Function::compile_gated("f", &g, &inputs, &outputs, &gates).unwrap();
    println!("compile {:?}", t.elapsed());
    let st = f.stats();
    println!("{} {:?}", st.instructions, st.gates);
}
