use glassbox::mpc::{Controller, MpcSettings};
use glassbox::ocp::{Ocp, OcpSettings};
use glassbox::qp::riccati::RiccatiQp;
use glassbox::sim::{self, ModelSource, Percentiles, SimConfig};
use glassbox::specialist::tier::{load_tier, Tier};
use glassbox::sqp::{HessianKind, Sqp, SqpSettings};
use glassbox::track::Track;
use glassbox::vehicle::{CarParams, Regime};
fn main() {
    let car = CarParams::orca();
    let track = Track::builtin();
    let args: Vec<String> = std::env::args().collect();
    let tol: f64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(1e-6);
    let set = load_tier(&car, Tier::Hybrid, std::path::Path::new("models/orca/hybrid")).unwrap();
    for (name, ocp, model) in [
        (
            "physics",
            Ocp::physics(car.clone(), OcpSettings::default()).unwrap(),
            ModelSource::Physics(Regime::NOMINAL),
        ),
        (
            "ensemble",
            Ocp::ensemble(car.clone(), &set.refs(), OcpSettings::default()).unwrap(),
            ModelSource::Physics(Regime::NOMINAL),
        ),
    ] {
        for hk in [HessianKind::Exact, HessianKind::GaussNewton] {
            let s = SqpSettings { hessian: hk, tol, ..SqpSettings::default() };
            let sqp = Sqp::new(&ocp, s, RiccatiQp::default()).unwrap();
            let mut ctrl = Controller::new(ocp.clone(), sqp, MpcSettings { v_ref: 1.0 });
            let cfg = SimConfig::steady(car.clone(), Regime::NOMINAL, 10.0, 1.0);
            let mut src = match &model {
                _ if name == "ensemble" => {
                    let gs = glassbox::governor::GovernorSettings {
                        scales: glassbox::adaptation::output_scales(&car),
                        ..Default::default()
                    };
                    let mut a = glassbox::adaptation::Adaptation::new(&ocp, gs, &vec![0.125; 8]).unwrap();
                    a.adapt = false;
                    ModelSource::Ensemble(Box::new(a))
                }
                _ => ModelSource::Physics(Regime::NOMINAL),
            };
            let run = sim::run(&cfg, &track, &mut ctrl, &mut src, |_, _| {});
            let it: Vec<f64> = run.samples.iter().map(|s| s.iterations as f64).collect();
            println!(
                "{name} {hk:?}: iterations {:?} solve {:?} failures {} pos {:.4}",
                Percentiles::of(&it),
                run.summary.solve_ms,
                run.summary.failures,
                run.summary.rmse.position
            );
        }
    }
}
