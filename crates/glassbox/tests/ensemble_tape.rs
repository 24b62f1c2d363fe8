//! The benchmark ensemble: the compiled tape of 8 blended MLPs agrees with the MLPs evaluated in
//! f64 and with the hand-written dense forward-mode baseline.

use glassbox::experiments::bench::{
    dense_ensemble, ensemble_tape, stage_points, DenseScratch, N_SPECIALISTS, STAGES,
};
use sx::LANES;

#[test]
fn tape_matches_f64_mlps_and_dense_forward_mode() {
    let tape = ensemble_tape(3);
    let f = &tape.function;
    let w: Vec<f64> = (0..N_SPECIALISTS).map(|i| 0.02 + 0.03 * i as f64).collect();
    let pts = stage_points();
    let mut x = vec![0.0; f.n_inputs() * LANES];
    for l in 0..LANES {
        let p = pts[l.min(STAGES - 1)];
        for j in 0..5 {
            x[j * LANES + l] = p[j];
        }
        for i in 0..N_SPECIALISTS {
            x[(5 + i) * LANES + l] = w[i];
        }
    }
    let mut out = vec![0.0; f.n_outputs() * LANES];
    f.eval_lanes(&x, &mut out, &mut f.lane_workspace()).unwrap();
    let mut scratch = DenseScratch::default();
    for (k, p) in pts.iter().enumerate() {
        // values: the generic MLP code run on f64
        for o in 0..3 {
            let direct: f64 = tape.mlps.iter().zip(&w).map(|(m, wi)| wi * m.forward(&p[..])[o]).sum();
            let v = out[o * LANES + k];
            assert!((v - direct).abs() <= 1e-12 * (1.0 + direct.abs()), "stage {k} y{o}: {v} vs {direct}");
        }
        // value and Jacobian: dense forward mode
        let mut d = [0.0; 18];
        dense_ensemble(&tape.mlps, p, &w, &mut d, &mut scratch);
        for i in 0..18 {
            let v = out[i * LANES + k];
            assert!((v - d[i]).abs() <= 1e-12 * (1.0 + d[i].abs()), "stage {k} output {i}: {v} vs {}", d[i]);
        }
    }
    // and the Jacobian against central differences of the f64 MLPs
    let p = pts[4];
    for j in 0..5 {
        let h = 1e-6;
        let (mut zp, mut zm) = (p, p);
        zp[j] += h;
        zm[j] -= h;
        for o in 0..3 {
            let fd: f64 = tape
                .mlps
                .iter()
                .zip(&w)
                .map(|(m, wi)| wi * (m.forward(&zp[..])[o] - m.forward(&zm[..])[o]) / (2.0 * h))
                .sum();
            let v = out[(3 + o * 5 + j) * LANES + 4];
            assert!((v - fd).abs() < 1e-7, "J[{o}][{j}] {v} vs fd {fd}");
        }
    }
}
