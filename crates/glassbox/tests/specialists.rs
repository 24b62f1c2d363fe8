//! Tier-1 specialists of a greedily selected library and the Governor: from 20 noise-free
//! transitions at each scenario regime the Governor's blend reproduces the regime's accelerations.

use glassbox::adaptation::governor::{Governor, GovernorSettings};
use glassbox::specialist::{OdeSpecialist, Specialist};
use glassbox::training::data::{self, DataSettings, OperatingBox};
use glassbox::training::selection;
use glassbox::vehicle::{self, CarParams, Regime, NV};

#[test]
fn governor_fits_the_scenarios_with_the_selected_ode_library() {
    for car in [CarParams::orca(), CarParams::f1tenth()] {
        let bx = OperatingBox::for_car(&car);
        let probe = selection::probe_states(&bx, 1000, 1);
        let scales = selection::output_scales(&car, &probe);
        let sel = selection::select(&car, &selection::candidate_grid(), &probe, &scales, 8);
        let specialists: Vec<OdeSpecialist> =
            sel.regimes.iter().map(|r| OdeSpecialist { car: car.clone(), regime: *r }).collect();
        for scenario in [Regime::WET, Regime::FLEET, Regime::GRIP] {
            // 20 consecutive states of a chirp trajectory at the scenario's regime
            let s =
                DataSettings { uniform: 0, chirps: 1, chirp_seconds: 1.0, seed: 5, ..DataSettings::quick() };
            let split =
                data::generate(&car, &scenario, &bx, &DataSettings { validation_fraction: 0.01, ..s })
                    .unwrap();
            let zs: Vec<_> = split.train.z.iter().take(20).copied().collect();
            assert_eq!(zs.len(), 20);
            // the library's convex hull: the dense fit (no support limit)
            let settings = GovernorSettings { alpha: 1.0, scales, ..GovernorSettings::paper() };
            let n = specialists.len();
            let mut gov = Governor::new(settings.clone(), &vec![1.0 / n as f64; n]).unwrap();
            for z in &zs {
                let a = vehicle::accelerations(&car, &scenario, z);
                let dv = [settings.ts * a[0], settings.ts * a[1], settings.ts * a[2]];
                let psi: Vec<[f64; NV]> = specialists.iter().map(|s| s.eval(z)).collect();
                gov.update(&dv, &psi);
            }
            let w = gov.weights().to_vec();
            let (mut res, mut norm) = (0.0, 0.0);
            for z in &zs {
                let a = vehicle::accelerations(&car, &scenario, z);
                for d in 0..NV {
                    let blend: f64 = specialists.iter().zip(&w).map(|(s, wi)| wi * s.eval(z)[d]).sum();
                    res += ((a[d] - blend) / scales[d]).powi(2);
                    norm += (a[d] / scales[d]).powi(2);
                }
            }
            let rel = (res / norm).sqrt();
            eprintln!("{} {scenario:?}: relative residual {rel:.2e}, weights {w:.3?}", car.name);
            assert!(rel <= 1e-3, "{} {scenario:?}: relative residual {rel}", car.name);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-9 && w.iter().all(|x| *x >= 0.0));
        }
    }
}
