//! The shipped libraries (`models/{orca,f1tenth}/{adam,hybrid}`): each loads with its hashes
//! checked, holds the selected regimes, its reported validation RMSE is reproduced from freshly
//! generated data, the hybrid specialist beats the Adam-only one of the same regime, and the
//! graph evaluation of a network equals its `f64` evaluation.

use glassbox::specialist::store;
use glassbox::training::data::{self, OperatingBox};
use glassbox::training::train::Protocol;
use glassbox::vehicle::{CarParams, NV, NZ};
use std::path::PathBuf;

fn models() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models")
}

#[test]
fn shipped_libraries_reproduce_their_reports() {
    for car_name in ["orca", "f1tenth"] {
        let car = CarParams::by_name(car_name).unwrap();
        let (adam_dir, hybrid_dir) =
            (models().join(car_name).join("adam"), models().join(car_name).join("hybrid"));
        if !adam_dir.join("library.json").exists() || !hybrid_dir.join("library.json").exists() {
            println!("skipped {car_name}: no shipped library under {}", models().join(car_name).display());
            continue;
        }
        let (adam, adam_specialists) = store::load_library(&adam_dir).unwrap();
        let (hybrid, hybrid_specialists) = store::load_library(&hybrid_dir).unwrap();
        assert_eq!((adam.protocol, hybrid.protocol), (Protocol::Adam, Protocol::Hybrid));
        assert_eq!(adam_specialists.len(), 8, "{car_name}: a library of 8");
        assert_eq!(hybrid_specialists.len(), 8);
        for ((ma, _), (mh, _)) in adam_specialists.iter().zip(&hybrid_specialists) {
            assert_eq!(ma.regime, mh.regime);
            let (ra, rh) = (ma.report.as_ref().expect("trained"), mh.report.as_ref().expect("trained"));
            assert!(
                rh.val_rmse_normalized < ra.val_rmse_normalized,
                "{car_name} {:?}: hybrid {} not below adam {}",
                mh.regime,
                rh.val_rmse_normalized,
                ra.val_rmse_normalized
            );
        }
        // the first specialist of each: its validation RMSE from regenerated data
        for (m, mlp) in [&adam_specialists[0], &hybrid_specialists[0]] {
            let split = data::generate(
                &car,
                &m.regime,
                &OperatingBox::for_car(&car),
                m.data.as_ref().expect("trained"),
            )
            .unwrap();
            let mut se = 0.0;
            for (z, y) in split.validation.z.iter().zip(&split.validation.y) {
                let p = mlp.forward(z);
                for d in 0..NV {
                    se += ((p[d] - y[d]) / mlp.output.std[d]).powi(2);
                }
            }
            let rmse = (se / (split.validation.len() * NV) as f64).sqrt();
            let want = m.report.as_ref().expect("trained").val_rmse_normalized;
            assert!(
                (rmse - want).abs() <= 1e-6 * want,
                "{car_name} {:?}: RMSE {rmse} vs manifest {want}",
                m.training.as_ref().expect("trained").protocol
            );
            // graph and f64 agree
            let g = sx::Graph::new();
            let zs = g.symbols("z", NZ);
            let f = sx::Function::compile("mlp", &g, &zs, &mlp.forward_sx(&g, &zs)).unwrap();
            let z = split.validation.z[0];
            let mut out = [0.0; NV];
            f.eval(&z, &mut out, &mut f.workspace()).unwrap();
            let want = mlp.forward(&z);
            for d in 0..NV {
                assert!((out[d] - want[d]).abs() <= 1e-12 * (1.0 + want[d].abs()));
            }
        }
    }
}
