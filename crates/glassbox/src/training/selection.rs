//! Library selection by greedy worst-case coverage (DESIGN 2.3).
//!
//! Candidates are a grid of regimes over `(mu, mass, drag)` that contains the scenarios (nominal,
//! wet `mu = 0.5`, grip `mu = 1.25`, fleet `(0.5, 1.2, 1.4)`). Starting from the nominal regime,
//! repeatedly add the candidate whose vector field the current library fits worst, where the fit
//! of a candidate `c` is the best simplex-weighted blend of the library on probe states:
//!
//! ```text
//! r(c) = min_{w in simplex} sqrt( sum_z |S (Psi_c(z) - sum_i w_i Psi_i(z))|^2 / sum_z |S Psi_c(z)|^2 )
//! ```
//!
//! with `S` the inverse output scales (the Governor's scaling). The coverage curve is the worst
//! `r` over all candidates after each pick.

use crate::adaptation::governor::{add_observation, SimplexQp};
pub use crate::specialist::operating_box::{output_scales, probe_states};
use crate::vehicle::{self, CarParams, Regime, NV, NZ};
use serde::Serialize;

/// The default candidate grid: `mu` in {0.5, 0.75, 1.0, 1.25}, `mass` in {0.8, 1.0, 1.2}, `drag`
/// in {0.7, 1.0, 1.4} (36 regimes).
pub fn candidate_grid() -> Vec<Regime> {
    let mut out = Vec::new();
    for mu in [0.5, 0.75, 1.0, 1.25] {
        for mass in [0.8, 1.0, 1.2] {
            for drag in [0.7, 1.0, 1.4] {
                out.push(Regime { mu, mass, drag });
            }
        }
    }
    out
}

/// The best simplex blend of `library` (vector fields on the probe states, scaled) for `target`:
/// the weights and the relative residual.
pub fn fit(library: &[Vec<[f64; NV]>], target: &[[f64; NV]], scales: &[f64; NV]) -> (Vec<f64>, f64) {
    let n = library.len();
    let mut g = vec![0.0; n * n];
    let mut c = vec![0.0; n];
    let mut norm = 0.0;
    for (p, t) in target.iter().enumerate() {
        for d in 0..NV {
            let s2 = 1.0 / (scales[d] * scales[d]);
            norm += s2 * t[d] * t[d];
            add_observation((&mut g, &mut c), |i| library[i][p][d], t[d], s2);
        }
    }
    // a tiny ridge keeps G positive definite when specialists coincide on the probes
    let mean_diag = (0..n).map(|i| g[i * n + i]).sum::<f64>() / n as f64;
    for i in 0..n {
        g[i * n + i] += 1e-12 * mean_diag.max(1e-300);
    }
    let mut w = vec![1.0 / n as f64; n];
    SimplexQp::new(n).solve(&g, &c, &mut w);
    let mut res = 0.0;
    for (p, t) in target.iter().enumerate() {
        for d in 0..NV {
            let blend: f64 = (0..n).map(|i| w[i] * library[i][p][d]).sum();
            res += ((t[d] - blend) / scales[d]).powi(2);
        }
    }
    (w, (res / norm.max(1e-300)).sqrt())
}

/// Result of [`select`].
#[derive(Clone, Debug, Serialize)]
pub struct Selection {
    /// The chosen regimes, in the order picked (nominal first).
    pub regimes: Vec<Regime>,
    /// Worst relative residual over the candidates after each pick (`coverage[k]`: with the
    /// first `k + 1` regimes).
    pub coverage: Vec<f64>,
    /// The candidate fitted worst after each pick.
    pub worst: Vec<Regime>,
}

/// Greedy worst-case selection of `size` regimes from `candidates` (module docs).
pub fn select(
    car: &CarParams,
    candidates: &[Regime],
    probe: &[[f64; NZ]],
    scales: &[f64; NV],
    size: usize,
) -> Selection {
    let field =
        |r: &Regime| -> Vec<[f64; NV]> { probe.iter().map(|z| vehicle::accelerations(car, r, z)).collect() };
    let fields: Vec<Vec<[f64; NV]>> = candidates.iter().map(field).collect();
    let mut chosen: Vec<usize> = Vec::new();
    let mut regimes = vec![Regime::NOMINAL];
    let mut library = vec![field(&Regime::NOMINAL)];
    if let Some(i) = candidates.iter().position(|c| *c == Regime::NOMINAL) {
        chosen.push(i);
    }
    let (mut coverage, mut worst) = (Vec::new(), Vec::new());
    loop {
        let (mut wi, mut wr) = (usize::MAX, -1.0);
        for (i, f) in fields.iter().enumerate() {
            if chosen.contains(&i) {
                continue;
            }
            let (_, r) = fit(&library, f, scales);
            if r > wr {
                (wi, wr) = (i, r);
            }
        }
        coverage.push(wr.max(0.0));
        if wi == usize::MAX {
            break;
        }
        worst.push(candidates[wi]);
        if regimes.len() >= size {
            break;
        }
        chosen.push(wi);
        regimes.push(candidates[wi]);
        library.push(fields[wi].clone());
    }
    Selection { regimes, coverage, worst }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::specialist::OperatingBox;

    #[test]
    fn fit_recovers_a_blend_and_greedy_coverage_decreases() {
        let car = CarParams::orca();
        let bx = OperatingBox::for_car(&car);
        let probe = probe_states(&bx, 200, 3);
        let scales = output_scales(&car, &probe);
        let f = |r: &Regime| -> Vec<[f64; NV]> {
            probe.iter().map(|z| vehicle::accelerations(&car, r, z)).collect()
        };
        // a target that is itself a library member is fitted exactly
        let lib = vec![f(&Regime::NOMINAL), f(&Regime::WET), f(&Regime::FLEET)];
        let (w, r) = fit(&lib, &lib[1], &scales);
        assert!(r < 1e-6, "residual {r}");
        assert!((w[1] - 1.0).abs() < 1e-6, "{w:?}");
        let sel = select(&car, &candidate_grid(), &probe, &scales, 8);
        assert_eq!(sel.regimes.len(), 8);
        assert_eq!(sel.regimes[0], Regime::NOMINAL);
        // the worst-case residual never grows as the library grows
        for pair in sel.coverage.windows(2) {
            assert!(pair[1] <= pair[0] + 1e-12, "{:?}", sel.coverage);
        }
        assert!(sel.coverage.last().unwrap() < &sel.coverage[0]);
    }
}
