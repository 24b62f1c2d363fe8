use glassbox::{mpc::*, ocp::*, qp::clarabel::ClarabelQp, sim::*, sqp::*, track::Track, vehicle::*};
fn main() {
    let track = Track::load(&std::env::args().nth(1).unwrap_or("builtin".into())).unwrap();
    let mode = std::env::args().nth(2).unwrap_or("sqp".into());
    let car = CarParams::orca();
    let ocp = Ocp::physics(car.clone(), OcpSettings::default()).unwrap();
    println!("build {:.2} ms nodes {} instr {}", ocp.build_ms, ocp.graph_nodes, ocp.stage.stats().instructions);
    let settings = if mode == "rti" { SqpSettings::rti() } else { SqpSettings::default() };
    let sqp = Sqp::new(&ocp, settings, ClarabelQp::default()).unwrap();
    let mut ctrl = Controller::new(ocp, sqp, MpcSettings::default());
    let cfg = SimConfig { car, regime: Regime::NOMINAL, integrator: Integrator::Rkf45, duration: 14.0, v0: 0.5 };
    let run = run(&cfg, &track, &mut ctrl, |_| vec![1.0, 1.0, 1.0], |_, _| {});
    println!("{}", serde_json::to_string_pretty(&run.summary).unwrap());
}
