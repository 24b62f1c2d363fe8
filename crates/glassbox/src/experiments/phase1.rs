//! Phase I (DESIGN 2.8): the cost of the white box, the paper's top table in one process.
//!
//! Per car: a closed-loop run of the physics NMPC is recorded, and its states are replayed through
//! the physics and the ensemble OCP with every solver (build time, solve time with a bootstrap CI
//! of the median, slowdown ensemble / physics on the same solver and states, the NLP constraint
//! Jacobian's density, the time split); then the adaptation latency for mu 1.0 -> 1.25: the
//! Governor's feedback and injection (its preparation timed apart), the "JIT" rebuild of the
//! physics OCP with the new constant, and the parametric change.

use crate::adaptation::governor::{GovernorKind, GovernorSettings};
use crate::adaptation::Adaptation;
use crate::control::controller::{Controller, MpcSettings};
use crate::control::factory::SolverSpec;
use crate::control::ocp::{BuildTimes, Ocp, OcpSettings};
use crate::control::qp::riccati::RiccatiQp;
use crate::control::sqp::{Sqp, SqpSettings};
use crate::driver::Driver;
use crate::experiments::bench::{solve_bench, time, Timing};
use crate::simulation::{self, Percentiles, Sample, SimConfig};
use crate::specialist::tier::SpecialistSet;
use crate::track::Track;
use crate::util::stats::{bootstrap_ci_of, median};
use crate::vehicle::{self, CarParams, Integrator, Regime, NU, NX};
use serde::Serialize;
use std::collections::BTreeMap;

/// A row of the paper's top table as the paper reports it (CasADi SX + IPOPT).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PaperRow {
    /// The car.
    pub car: &'static str,
    /// `physics` or `ensemble`.
    pub model: &'static str,
    /// Build time, ms.
    pub build_ms: f64,
    /// Solve time, ms: median and its 95% CI.
    pub solve_ms: f64,
    /// 95% CI of the solve time.
    pub solve_ci95: [f64; 2],
    /// Ensemble over physics.
    pub slowdown: f64,
    /// Constraint-Jacobian density, %.
    pub density_pct: f64,
}

/// The paper's top table.
pub const PAPER: [PaperRow; 4] = [
    PaperRow {
        car: "f1tenth",
        model: "physics",
        build_ms: 265.0,
        solve_ms: 7.38,
        solve_ci95: [7.20, 7.56],
        slowdown: 1.0,
        density_pct: 3.54,
    },
    PaperRow {
        car: "f1tenth",
        model: "ensemble",
        build_ms: 10521.0,
        solve_ms: 535.0,
        solve_ci95: [518.0, 552.0],
        slowdown: 72.5,
        density_pct: 3.64,
    },
    PaperRow {
        car: "orca",
        model: "physics",
        build_ms: 285.0,
        solve_ms: 5.35,
        solve_ci95: [4.69, 5.82],
        slowdown: 1.0,
        density_pct: 3.54,
    },
    PaperRow {
        car: "orca",
        model: "ensemble",
        build_ms: 10850.0,
        solve_ms: 545.0,
        solve_ci95: [530.0, 572.0],
        slowdown: 101.8,
        density_pct: 3.64,
    },
];

/// Solve times of a row, ms.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SolveMs {
    /// Median.
    pub median: f64,
    /// 95% bootstrap CI of the median (1000 resamples, seed 1).
    pub ci95: [f64; 2],
    /// 95th percentile.
    pub p95: f64,
    /// Slowest solve.
    pub max: f64,
}

/// Where a row's solve time went, %.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Split {
    /// Function and derivative evaluation.
    pub eval: f64,
    /// QP / linear solves.
    pub linear_algebra: f64,
    /// Everything else.
    pub other: f64,
}

/// One row of our table: a car, a model and a solver on the recorded states.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// The car.
    pub car: String,
    /// `physics` or `ensemble`.
    pub model: String,
    /// `ipopt`, `sqp` or `rti`.
    pub solver: String,
    /// OCP and solver build time, ms.
    pub build_ms: f64,
    /// The OCP's build breakdown.
    pub build: BuildTimes,
    /// Solve times.
    pub solve_ms: SolveMs,
    /// States solved.
    pub solves: usize,
    /// Solves by status.
    pub status: BTreeMap<String, usize>,
    /// Median SQP iterations.
    pub iterations_median: f64,
    /// Density of the NLP constraint Jacobian as declared to IPOPT.
    pub jacobian_density: f64,
    /// Its density by the graph's structural sparsity.
    pub jacobian_density_structural: f64,
    /// Structural density of one stage's `[A B]`.
    pub stage_jacobian_density: f64,
    /// Time split.
    pub split: Split,
    /// Median solve time over the physics model's with the same solver.
    pub slowdown: f64,
}

/// Adaptation latency for mu 1.0 -> 1.25, ms (with the raw timings in us).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Latency {
    /// Governor feedback (the simplex QP) and the weights' injection, ms.
    pub ensemble: f64,
    /// Its timing, us.
    pub ensemble_timing_us: Timing,
    /// The preparation (the specialists at `z_{k-1}`, while the plant moves), us.
    pub ensemble_preparation_us: Timing,
    /// The physics OCP rebuilt with the new mu as a constant, and its solver, ms.
    pub jit: f64,
    /// Its timing, us.
    pub jit_timing_us: Timing,
    /// The physics OCP's regime parameter changed, ms.
    pub parametric: f64,
    /// JIT over ensemble.
    pub jit_over_ensemble: f64,
}

/// The Phase I results.
#[derive(Clone, Debug, Serialize)]
pub struct Phase1 {
    /// One row per car, model and solver.
    pub rows: Vec<Row>,
    /// Per car.
    pub adaptation_latency_ms: BTreeMap<String, Latency>,
    /// The track of the recorded runs.
    pub track: String,
    /// What the paper's numbers were measured with.
    pub paper: &'static str,
}

/// What Phase I runs.
#[derive(Clone, Debug)]
pub struct Phase1Settings {
    /// `ipopt`, `sqp`, `rti`.
    pub solvers: Vec<String>,
    /// The track of the recorded runs (scaled per car by [`CarParams::track_scale`]).
    pub track: String,
    /// Seconds of closed loop recorded per car.
    pub duration: f64,
}

impl Phase1Settings {
    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), crate::Error> {
        for s in &self.solvers {
            if !matches!(s.as_str(), "ipopt" | "sqp" | "rti") {
                return Err(crate::Error::unknown("phase 1 solver", s, "ipopt, sqp, rti"));
            }
            SolverSpec::parse(s, "riccati")?.validate()?;
        }
        if !(self.duration.is_finite() && (10.0..=600.0).contains(&self.duration)) {
            return Err(crate::Error::setting(
                "phase1.duration",
                self.duration,
                "in [10, 600] s (at least 500 states)",
            ));
        }
        Ok(())
    }
}

/// Records `duration` s of the physics NMPC (SQP) on `track` at `v_ref`.
fn record(car: &CarParams, track: &Track, v_ref: f64, duration: f64) -> Result<Vec<Sample>, crate::Error> {
    let ocp = Ocp::physics(car.clone(), OcpSettings::default())?;
    let sqp = Sqp::new(&ocp, SqpSettings::default(), RiccatiQp::default())?;
    let ctrl = Controller::new(ocp, sqp, MpcSettings { v_ref });
    let cfg = SimConfig::steady(car.clone(), Regime::NOMINAL, duration, v_ref);
    Ok(simulation::run(&cfg, track, &mut Driver::physics(ctrl, Regime::NOMINAL), |_| {}).samples)
}

/// Runs Phase I for each car with its hybrid library; `progress` hears what is being done.
pub fn phase1(
    settings: &Phase1Settings,
    cars: &[(CarParams, SpecialistSet)],
    mut progress: impl FnMut(&str),
) -> Result<Phase1, crate::Error> {
    settings.validate()?;
    let mut rows = Vec::new();
    let mut latency = BTreeMap::new();
    for (car, set) in cars {
        let v_ref = crate::experiments::scenario::default_v_ref(car);
        let tr = Track::load_for(&settings.track, car, None)?;
        progress(&format!(
            "{}: recording {} s of closed loop at {v_ref} m/s on {} ...",
            car.name,
            settings.duration,
            tr.name()
        ));
        let record = record(car, &tr, v_ref, settings.duration)?;
        let first = rows.len();
        let mut medians: BTreeMap<String, f64> = BTreeMap::new();
        for model in ["physics", "ensemble"] {
            for solver in &settings.solvers {
                let spec = SolverSpec::parse(solver, "riccati")?;
                let t0 = std::time::Instant::now();
                let ocp = if model == "physics" {
                    Ocp::physics(car.clone(), OcpSettings::default())?
                } else {
                    spec.ensemble_ocp(car.clone(), &set.refs())?
                };
                let mut s = spec.build(&ocp)?;
                let build_ms = t0.elapsed().as_secs_f64() * 1e3;
                let params =
                    if model == "physics" { vec![1.0, 1.0, 1.0] } else { vec![1.0 / ocp.np as f64; ocp.np] };
                progress(&format!("  {model} / {solver}: replaying {} states ...", record.len()));
                let infos = solve_bench(&ocp, &mut s, &tr, &record, v_ref, &params);
                let ms: Vec<f64> = infos.iter().map(|i| i.time.total_s * 1e3).collect();
                let med = median(&ms);
                medians.insert(format!("{model}/{solver}"), med);
                let (ev, la, tot) = infos.iter().fold((0.0, 0.0, 0.0), |acc, i| {
                    (acc.0 + i.time.eval_s, acc.1 + i.time.qp_s, acc.2 + i.time.total_s)
                });
                let h = ocp.horizon();
                let (n, m) = (h * (NX + NU), h * NX + h);
                let declared = h * NX + (h - 1) * NX * NX + h * NX * NU + h + (h - 1);
                // x_0 is fixed: stage 0 contributes B_0 only
                let [a_nnz, b_nnz] = ocp.stage_jacobian_nnz;
                let structural = h * NX + (h - 1) * a_nnz + h * b_nnz + h + (h - 1);
                let pct = Percentiles::of(&ms);
                let mut status = BTreeMap::<String, usize>::new();
                for i in &infos {
                    *status.entry(i.status.as_str().into()).or_default() += 1;
                }
                rows.push(Row {
                    car: car.name.clone(),
                    model: model.into(),
                    solver: solver.clone(),
                    build_ms,
                    build: ocp.build,
                    solve_ms: SolveMs {
                        median: med,
                        ci95: bootstrap_ci_of(&ms, 1000, 1, median),
                        p95: pct.p95,
                        max: pct.max,
                    },
                    solves: ms.len(),
                    status,
                    iterations_median: median(&infos.iter().map(|i| i.iterations as f64).collect::<Vec<_>>()),
                    jacobian_density: declared as f64 / (n * m) as f64,
                    jacobian_density_structural: structural as f64 / (n * m) as f64,
                    stage_jacobian_density: (a_nnz + b_nnz) as f64 / (NX * (NX + NU)) as f64,
                    split: Split {
                        eval: 100.0 * ev / tot,
                        linear_algebra: 100.0 * la / tot,
                        other: 100.0 * (tot - ev - la).max(0.0) / tot,
                    },
                    slowdown: f64::NAN,
                });
            }
        }
        for r in &mut rows[first..] {
            r.slowdown =
                medians[&format!("{}/{}", r.model, r.solver)] / medians[&format!("physics/{}", r.solver)];
        }
        latency.insert(car.name.clone(), adaptation_latency(car, set, &record)?);
    }
    Ok(Phase1 {
        rows,
        adaptation_latency_ms: latency,
        track: settings.track.clone(),
        paper: "CasADi SX + IPOPT, Table I (top)",
    })
}

/// Adaptation latency for mu 1.0 -> 1.25 on the transitions of `record` (the plant at mu 1.25
/// from the middle on).
pub fn adaptation_latency(
    car: &CarParams,
    set: &SpecialistSet,
    record: &[Sample],
) -> Result<Latency, crate::Error> {
    let ocp = Ocp::ensemble(car.clone(), &set.refs(), OcpSettings::default())?;
    // the paper's Governor at uniform weights: the paper's configuration (the consistent one
    // updates in its preparation and its feedback costs nothing)
    let settings = GovernorSettings::of(GovernorKind::Paper, crate::adaptation::output_scales(car));
    let mut gov = Adaptation::new(&ocp, settings, &vec![1.0 / ocp.np as f64; ocp.np])?;
    let grip = Regime::GRIP;
    let transitions: Vec<([f64; NX], [f64; NU], [f64; NX])> = record
        .windows(2)
        .enumerate()
        .map(|(k, w)| {
            let r = if k < record.len() / 2 { Regime::NOMINAL } else { grip };
            let u = w[0].u;
            let next =
                Integrator::Rkf45.step(|s: &[f64; NX]| vehicle::derivative(car, &r, s, &u), &w[0].x, 0.02);
            (w[0].x, u, next)
        })
        .collect();
    if transitions.len() < 41 {
        return Err(crate::Error::setting(
            "phase1.duration",
            record.len() as f64 * 0.02,
            "a record of at least 42 samples",
        ));
    }
    for t in &transitions[..20] {
        gov.observe(&t.0, &t.1, &t.2);
    }
    let mut params = vec![0.0; ocp.np];
    let runs = transitions.len().saturating_sub(40).clamp(1, 2000);
    // preparation (the specialists at z_{k-1}, while the plant moves), then the feedback at the
    // measurement: the Governor's QP and the injection, timed apart
    let (mut k, mut prep, mut feed) = (20, Vec::new(), Vec::new());
    for _ in 0..runs + runs / 10 + 1 {
        let t = &transitions[k % transitions.len()];
        let t0 = std::time::Instant::now();
        gov.prepare(&t.0, &t.1);
        let t1 = std::time::Instant::now();
        gov.feedback(&t.2);
        params.copy_from_slice(gov.weights());
        let t2 = std::time::Instant::now();
        prep.push((t1 - t0).as_secs_f64() * 1e6);
        feed.push((t2 - t1).as_secs_f64() * 1e6);
        k += 1;
    }
    let (ensemble, preparation) = (Timing::of(&feed[runs / 10 + 1..]), Timing::of(&prep[runs / 10 + 1..]));
    let jit = time(10, || {
        let ocp = Ocp::physics_fixed(car.clone(), grip, OcpSettings::default()).expect("valid settings");
        let _s = Sqp::new(&ocp, SqpSettings::default(), RiccatiQp::default()).expect("valid settings");
    });
    let mut regime = [1.0, 1.0, 1.0];
    let parametric = time(10000, || {
        regime = std::hint::black_box([grip.mu, grip.mass, grip.drag]);
    });
    let _ = regime;
    Ok(Latency {
        ensemble: ensemble.median_us * 1e-3,
        ensemble_timing_us: ensemble,
        ensemble_preparation_us: preparation,
        jit: jit.median_us * 1e-3,
        jit_timing_us: jit,
        parametric: parametric.median_us * 1e-3,
        jit_over_ensemble: jit.median_us / ensemble.median_us,
    })
}
