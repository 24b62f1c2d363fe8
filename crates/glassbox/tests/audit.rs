//! The audit: contributions sum to the Jacobian, the audit of a closed-loop sample reproduces the
//! solver's `A_0`, `B_0` bit for bit, and the exported stage graph re-evaluates to the same values
//! (through sx's importer and through an independent interpreter of the JSON written here).

use glassbox::audit::{check_weights, Auditor};
use glassbox::control::controller::{Controller, MpcSettings};
use glassbox::control::ocp::{EnsembleGraph, OcpSettings};
use glassbox::control::qp::riccati::RiccatiQp;
use glassbox::control::sqp::{Sqp, SqpSettings};
use glassbox::simulation::start_state;
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::track::Track;
use glassbox::util::rng::Rng;
use glassbox::vehicle::{self, CarParams, Integrator, Regime, NX};
use serde_json::Value;
use std::path::PathBuf;

fn library(kind: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/orca").join(kind)
}

fn random_weights(rng: &mut Rng, n: usize) -> Vec<f64> {
    let w: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
    let s: f64 = w.iter().sum();
    w.iter().map(|v| v / s).collect()
}

#[test]
fn contributions_sum_to_the_jacobian() {
    let car = CarParams::orca();
    let mut rng = Rng::new(11);
    for tier in [Tier::Ode, Tier::Hybrid] {
        let set = load_tier(&car, tier, &library("hybrid")).unwrap();
        let mut a = Auditor::new(car.clone(), &set.refs()).unwrap();
        let mut worst: f64 = 0.0;
        for _ in 0..50 {
            let z = [
                rng.range(0.6, 2.0),
                rng.range(-0.3, 0.3),
                rng.range(-5.0, 5.0),
                rng.range(-0.1, 1.0),
                rng.range(-0.35, 0.35),
            ];
            let w = random_weights(&mut rng, a.len());
            let r = a.at(&z, &w);
            worst = worst.max(r.max_rel_sum_error);
            // the value is the weighted sum of the specialists' values, and each one matches f64
            for d in 0..3 {
                let direct: f64 = set.specialists.iter().zip(&w).map(|(s, wi)| wi * s.eval(&z)[d]).sum();
                assert!((r.value[d] - direct).abs() <= 1e-12 * (1.0 + direct.abs()));
            }
            // and the Jacobian against central differences of the f64 blend
            let blend = |z: &[f64; 5]| -> [f64; 3] {
                let mut acc = [0.0; 3];
                for (s, wi) in set.specialists.iter().zip(&w) {
                    let v = s.eval(z);
                    for d in 0..3 {
                        acc[d] += wi * v[d];
                    }
                }
                acc
            };
            for c in 0..5 {
                let h = 1e-6 * (1.0 + z[c].abs());
                let (mut zp, mut zm) = (z, z);
                zp[c] += h;
                zm[c] -= h;
                let (fp, fm) = (blend(&zp), blend(&zm));
                for d in 0..3 {
                    let fd = (fp[d] - fm[d]) / (2.0 * h);
                    assert!(
                        (r.jacobian[d][c] - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                        "{tier:?} J[{d}][{c}] {} vs {fd}",
                        r.jacobian[d][c]
                    );
                }
            }
        }
        eprintln!("{tier:?}: largest relative error of the contributions' sum {worst:.2e}");
        assert!(worst <= 1e-12, "{tier:?}: {worst:e}");
    }
}

/// In a closed loop (adaptive weights, hybrid MLPs, RTI and SQP), the stage tape re-evaluated at
/// the recorded linearisation point and weights gives the `A_0`, `B_0` of the solver's last QP,
/// bit for bit.
#[test]
fn the_audit_of_a_sample_reproduces_the_solvers_jacobian() {
    let car = CarParams::orca();
    let set = load_tier(&car, Tier::Hybrid, &library("hybrid")).unwrap();
    let mut auditor = Auditor::new(car.clone(), &set.refs()).unwrap();
    let track = Track::builtin();
    for settings in [SqpSettings::rti(), SqpSettings::default()] {
        let ocp =
            glassbox::control::ocp::Ocp::ensemble(car.clone(), &set.refs(), OcpSettings::default()).unwrap();
        let sqp = Sqp::new(&ocp, settings, RiccatiQp::default()).unwrap();
        let mut ctrl = Controller::new(ocp, sqp, MpcSettings { v_ref: 1.0 });
        let mut x = start_state(&track, 1.0);
        let mut rng = Rng::new(3);
        for k in 0..40 {
            let w = random_weights(&mut rng, set.specialists.len());
            let rep = ctrl.step(&track, &x, &w);
            let (lx, lu) = rep.linearization;
            let sj = auditor.stage_jacobian(&lx, &lu, &w);
            let qp = ctrl.sqp.qp();
            let nxa = qp.dims.nx;
            for i in 0..NX {
                for j in 0..NX {
                    assert_eq!(sj.a[i][j].to_bits(), qp.a[i * nxa + j].to_bits(), "sample {k} A[{i}][{j}]");
                }
                for j in 0..2 {
                    assert_eq!(sj.b[i][j].to_bits(), qp.b[i * 2 + j].to_bits(), "sample {k} B[{i}][{j}]");
                }
            }
            x = Integrator::Rkf45.step(
                |s: &[f64; NX]| vehicle::derivative(&car, &Regime::NOMINAL, s, &rep.u),
                &x,
                0.02,
            );
        }
    }
}

/// A plain interpreter of the sx-graph JSON format (docs/audit.md), independent of sx.
fn interpret(doc: &Value, inputs: &std::collections::HashMap<String, f64>) -> Vec<f64> {
    assert_eq!(doc["format"], "sx-graph");
    let nodes = doc["nodes"].as_array().unwrap();
    let num = |v: &Value| v.as_f64().unwrap_or_else(|| v.as_str().unwrap().parse().unwrap());
    let mut val: Vec<f64> = Vec::with_capacity(nodes.len());
    for n in nodes {
        let arg = |k: usize| val[n["args"][k].as_u64().unwrap() as usize];
        let v = match n["op"].as_str().unwrap() {
            "const" => num(&n["value"]),
            "symbol" => inputs[n["name"].as_str().unwrap()],
            "add" => arg(0) + arg(1),
            "sub" => arg(0) - arg(1),
            "mul" => arg(0) * arg(1),
            "div" => arg(0) / arg(1),
            "neg" => -arg(0),
            "sin" => arg(0).sin(),
            "cos" => arg(0).cos(),
            "tan" => arg(0).tan(),
            "atan" => arg(0).atan(),
            "atan2" => arg(0).atan2(arg(1)),
            "tanh" => arg(0).tanh(),
            "exp" => arg(0).exp(),
            "ln" => arg(0).ln(),
            "sqrt" => arg(0).sqrt(),
            "abs" => arg(0).abs(),
            "sign" => arg(0).signum() * f64::from(arg(0) != 0.0),
            "powi" => arg(0).powi(arg(1) as i32),
            "lin" => {
                let args = n["args"].as_array().unwrap();
                let coefs = n["coefs"].as_array().unwrap();
                args.iter().zip(coefs).map(|(a, c)| val[a.as_u64().unwrap() as usize] * num(c)).sum()
            }
            other => panic!("unknown op {other}"),
        };
        val.push(v);
    }
    doc["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| match o.as_u64() {
            Some(i) => val[i as usize],
            None => num(&o["const"]),
        })
        .collect()
}

#[test]
fn the_exported_stage_graph_re_evaluates_to_the_same_values() {
    let car = CarParams::orca();
    let set = load_tier(&car, Tier::Hybrid, &library("hybrid")).unwrap();
    let refs = set.refs();
    let g = sx::Graph::new();
    let eg = EnsembleGraph::build(&g, &refs, 0.02, 1);
    let json = sx::export::to_json(&g, &eg.next);
    let hash = sx::export::content_hash(&g, &eg.next);
    let mut inputs: Vec<sx::Sx> = eg.x.clone();
    inputs.extend_from_slice(&eg.u);
    inputs.extend_from_slice(&eg.w);
    let f = sx::Function::compile("stage", &g, &inputs, &eg.next).unwrap();
    // re-import: the same hash and the same values
    let imp = sx::export::from_json(&json).unwrap();
    assert_eq!(sx::export::content_hash(&imp.graph, &imp.outputs), hash);
    let by_name: std::collections::HashMap<String, sx::Sx> =
        imp.symbols.iter().map(|s| (imp.graph.symbol_name(*s).unwrap(), *s)).collect();
    let names: Vec<String> = inputs.iter().map(|s| g.symbol_name(*s).unwrap()).collect();
    let imp_inputs: Vec<sx::Sx> = names.iter().map(|n| by_name[n]).collect();
    let fi = sx::Function::compile("imported", &imp.graph, &imp_inputs, &imp.outputs).unwrap();
    let doc: Value = serde_json::from_str(&json).unwrap();
    let mut rng = Rng::new(5);
    for _ in 0..20 {
        let w = random_weights(&mut rng, refs.len());
        let mut p = vec![
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-3.0, 3.0),
            rng.range(0.6, 2.0),
            rng.range(-0.3, 0.3),
            rng.range(-5.0, 5.0),
            rng.range(-0.1, 1.0),
            rng.range(-0.35, 0.35),
        ];
        p.extend_from_slice(&w);
        let (mut a, mut b) = (vec![0.0; 6], vec![0.0; 6]);
        f.eval(&p, &mut a, &mut f.workspace()).unwrap();
        fi.eval(&p, &mut b, &mut fi.workspace()).unwrap();
        let named: std::collections::HashMap<String, f64> =
            names.iter().cloned().zip(p.iter().copied()).collect();
        let c = interpret(&doc, &named);
        for i in 0..6 {
            assert_eq!(a[i].to_bits(), b[i].to_bits(), "re-imported output {i}");
            assert!(
                (a[i] - c[i]).abs() <= 1e-12 * (1.0 + a[i].abs()),
                "interpreted output {i}: {} vs {}",
                c[i],
                a[i]
            );
        }
    }
}

#[test]
fn weights_off_the_simplex_are_refused_or_normalised() {
    assert!(check_weights(&[0.5, 0.5], 2, false).unwrap() == (vec![0.5, 0.5], false));
    let e = check_weights(&[0.5, 0.6], 2, false).unwrap_err();
    assert!(
        matches!(&e, glassbox::Error::Setting { field, value, .. } if field == "audit.weights" && value.contains("1.1")),
        "{e}"
    );
    assert_eq!(check_weights(&[1.0, 3.0], 2, true).unwrap(), (vec![0.25, 0.75], true));
    let e = check_weights(&[-0.5, 1.5], 2, true).unwrap_err();
    assert!(
        matches!(&e, glassbox::Error::Setting { field, value, .. } if field == "audit.weights[0]" && value == "-0.5"),
        "{e}"
    );
    let e = check_weights(&[1.0], 2, true).unwrap_err();
    assert!(matches!(e, glassbox::Error::Mismatch { expected: 2, found: 1, .. }), "{e}");
}
