use glassbox::ocp::{Ocp, OcpSettings, StageEval, StageHessEval};
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::vehicle::CarParams;
use std::time::Instant;
fn main() {
    let car = CarParams::orca();
    let set = load_tier(&car, Tier::Hybrid, std::path::Path::new("models/orca/hybrid")).unwrap();
    let ocp = Ocp::ensemble(car, &set.refs(), OcpSettings::default()).unwrap();
    println!("build {:.1} ms {:?}", ocp.build_ms, ocp.build);
    for f in [&ocp.stage, &ocp.stage_value, &ocp.stage_hessian] {
        println!("{} {:?}", f.name(), (f.stats().instructions, f.stats().registers));
    }
    let mut ev = StageEval::new(&ocp);
    let mut he = StageHessEval::new(&ocp);
    let x: Vec<f64> = (0..16).flat_map(|k| [0.1 * k as f64, 0.0, 0.1, 1.0, 0.05, 1.0]).collect();
    let u: Vec<f64> = (0..15).flat_map(|_| [0.3, 0.1]).collect();
    let w = vec![0.125; 8];
    ev.load(&x, &u, &w, 15);
    let lam = vec![0.1; 15 * 6];
    let t = |name: &str, f: &mut dyn FnMut()| {
        for _ in 0..20 {
            f()
        }
        let mut v: Vec<f64> = (0..200)
            .map(|_| {
                let s = Instant::now();
                f();
                s.elapsed().as_secs_f64() * 1e6
            })
            .collect();
        v.sort_by(f64::total_cmp);
        println!("{name}: median {:.1} us", v[100]);
    };
    t("stage F,A,B", &mut || ev.eval(&ocp));
    t("stage value", &mut || ev.eval_value(&ocp));
    t("hessian", &mut || he.eval(&ocp, (&x, &u, &w), &lam, 6, 1.0, 15));
}
