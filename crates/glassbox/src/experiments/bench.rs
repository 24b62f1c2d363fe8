//! Benchmark routines. They return numbers; the CLI prints them as JSON.
//!
//! Timings are wall-clock per call over many runs, reported as median, min and max: the machine is
//! shared and noisy, so compare medians and ratios to a baseline measured in the same process.

use crate::specialist::Mlp;
use serde::Serialize;
use std::time::Instant;
use sx::{Function, Gate, Graph, Sx, LANES};

/// Median, min and max of repeated timings, microseconds.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Timing {
    /// Median time per call, us.
    pub median_us: f64,
    /// Fastest call, us.
    pub min_us: f64,
    /// Slowest call, us.
    pub max_us: f64,
    /// Timed calls.
    pub runs: usize,
}

/// Times `f` over `runs` calls (after `runs / 10 + 1` warm-up calls).
pub fn time(runs: usize, mut f: impl FnMut()) -> Timing {
    for _ in 0..runs / 10 + 1 {
        f();
    }
    let t: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    Timing::of(&t)
}

impl Timing {
    /// Median, min and max of timings in microseconds (NaN for none).
    pub fn of(us: &[f64]) -> Self {
        let min_us = us.iter().copied().fold(f64::INFINITY, f64::min);
        let max_us = us.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Timing { median_us: crate::util::stats::median(us), min_us, max_us, runs: us.len() }
    }
}

/// Architecture of the benchmark ensemble: 5 -> 64 -> 64 -> 64 -> 3, tanh.
pub const MLP_SIZES: [usize; 5] = [5, 64, 64, 64, 3];
/// Specialists in the ensemble.
pub const N_SPECIALISTS: usize = 8;
/// Shooting stages evaluated per call.
pub const STAGES: usize = 15;

/// The ensemble `y = sum_i w_i Psi_i(z)` with its Jacobian `dy/dz`, compiled with one gate per
/// specialist.
pub struct EnsembleTape {
    /// The compiled tape.
    pub function: Function,
    /// The networks.
    pub mlps: Vec<Mlp>,
    /// Build time, ms.
    pub build_ms: f64,
    /// Where the build time went.
    pub breakdown: BuildBreakdown,
    /// Nodes of the graph.
    pub graph_nodes: usize,
}

/// Where the build time goes, milliseconds.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct BuildBreakdown {
    /// Building the blended graph from the MLPs.
    pub graph_ms: f64,
    /// The 3 x 5 Jacobian (reverse mode, graph -> graph).
    pub jacobian_ms: f64,
    /// Compilation to the tape (lowering, gate analysis, fusion, scheduling, registers).
    pub compile_ms: f64,
}

/// Builds the benchmark ensemble from fixed-seed random weights. Outputs: `y` (3) then `dy/dz`
/// (3 x 5, row-major); inputs: `z` (5) then `w` (8).
pub fn ensemble_tape(seed: u64) -> EnsembleTape {
    let mlps: Vec<Mlp> = (0..N_SPECIALISTS as u64).map(|i| Mlp::random(&MLP_SIZES, seed + i)).collect();
    let start = Instant::now();
    let g = Graph::with_capacity(1 << 20);
    let z = g.symbols("z", 5);
    let w = g.symbols("w", N_SPECIALISTS);
    let mut y = vec![Sx::ZERO; 3];
    for (i, m) in mlps.iter().enumerate() {
        let psi = g.scope(&format!("specialist[{i}]"), || m.forward_sx(&g, &z));
        for k in 0..3 {
            y[k] += w[i] * psi[k];
        }
    }
    let graph_ms = start.elapsed().as_secs_f64() * 1e3;
    let jac = g.jacobian(&y, &z);
    let jacobian_ms = start.elapsed().as_secs_f64() * 1e3 - graph_ms;
    let mut outputs = y.clone();
    outputs.extend_from_slice(&jac.entries);
    let mut inputs = z.clone();
    inputs.extend_from_slice(&w);
    let gates: Vec<Gate> =
        (0..N_SPECIALISTS).map(|i| Gate { scope: format!("specialist[{i}]"), weight: w[i] }).collect();
    let function = Function::compile_gated("ensemble_f_jac", &g, &inputs, &outputs, &gates)
        .expect("the ensemble graph is closed over its inputs");
    let build_ms = start.elapsed().as_secs_f64() * 1e3;
    let breakdown = BuildBreakdown { graph_ms, jacobian_ms, compile_ms: build_ms - graph_ms - jacobian_ms };
    EnsembleTape { function, mlps, build_ms, breakdown, graph_nodes: g.len() }
}

/// Hand-written dense forward-mode value + Jacobian of the blended ensemble at one point: the
/// ratio baseline for the tape. Writes `y` (3) and `J` (3 x 5) into `out` (18).
pub fn dense_ensemble(
    mlps: &[Mlp],
    z: &[f64; 5],
    w: &[f64],
    out: &mut [f64; 18],
    scratch: &mut DenseScratch,
) {
    #[cfg(target_arch = "x86_64")]
    if sx::function::uses_fma() {
        // SAFETY: AVX2 and FMA are available (checked at run time).
        unsafe { dense_ensemble_avx2(mlps, z, w, out, scratch) };
        return;
    }
    dense_ensemble_impl::<false>(mlps, z, w, out, scratch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dense_ensemble_avx2(
    mlps: &[Mlp],
    z: &[f64; 5],
    w: &[f64],
    out: &mut [f64; 18],
    s: &mut DenseScratch,
) {
    dense_ensemble_impl::<true>(mlps, z, w, out, s)
}

/// Buffers of [`dense_ensemble`]: per neuron, the value and its 5 tangents.
#[derive(Default)]
pub struct DenseScratch {
    h: Vec<[f64; 6]>,
    h2: Vec<[f64; 6]>,
}

#[inline(always)]
fn fma<const FUSED: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FUSED {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// Dense forward mode: every neuron carries `[value, d/dz_0, ..., d/dz_4]`, and a layer is a
/// matrix-vector product over these 6-vectors followed by `tanh` and its chain rule.
#[inline(always)]
fn dense_ensemble_impl<const FUSED: bool>(
    mlps: &[Mlp],
    z: &[f64; 5],
    w: &[f64],
    out: &mut [f64; 18],
    s: &mut DenseScratch,
) {
    out.fill(0.0);
    for (m, &wi) in mlps.iter().zip(w) {
        s.h.clear();
        for i in 0..5 {
            let mut v = [0.0; 6];
            v[0] = (z[i] - m.input.mean[i]) / m.input.std[i];
            v[1 + i] = 1.0 / m.input.std[i];
            s.h.push(v);
        }
        let nl = m.layers.len();
        for (k, l) in m.layers.iter().enumerate() {
            s.h2.clear();
            for j in 0..l.n_out {
                let row = &l.w[j * l.n_in..(j + 1) * l.n_in];
                let mut acc = [0.0; 6];
                for (wji, hi) in row.iter().zip(&s.h) {
                    for d in 0..6 {
                        acc[d] = fma::<FUSED>(*wji, hi[d], acc[d]);
                    }
                }
                acc[0] += l.b[j];
                if k + 1 < nl {
                    let y = sx::fastmath::tanh(acc[0]);
                    let dy = 1.0 - y * y;
                    acc[0] = y;
                    for d in 1..6 {
                        acc[d] *= dy;
                    }
                }
                s.h2.push(acc);
            }
            std::mem::swap(&mut s.h, &mut s.h2);
        }
        for o in 0..3 {
            let sd = m.output.std[o];
            out[o] += wi * (s.h[o][0] * sd + m.output.mean[o]);
            for d in 0..5 {
                out[3 + o * 5 + d] += wi * sd * s.h[o][1 + d];
            }
        }
    }
}

/// Results of `glassbox bench sx`.
#[derive(Clone, Debug, Serialize)]
pub struct SxBench {
    /// Build time of the ensemble tape, ms.
    pub build_ms: f64,
    /// Where the build time went.
    pub build_breakdown: BuildBreakdown,
    /// Nodes of the graph.
    pub graph_nodes: usize,
    /// Tape instructions.
    pub instructions: usize,
    /// Work registers after reuse.
    pub registers: usize,
    /// Gated segments (one per specialist).
    pub segments: usize,
    /// Whether the FMA/AVX2 kernel ran.
    pub fma: bool,
    /// Value + Jacobian at 15 stages in one lane-batched call.
    pub lanes: Timing,
    /// The same as 15 scalar calls.
    pub scalar: Timing,
    /// Lane-batched with 2 of 8 weights non-zero (6 gates skipped).
    pub sparse_2_of_8: Timing,
    /// Hand-written dense forward mode, 15 stages.
    pub dense_baseline: Timing,
    /// Lane-batched tape time over hand-written dense code.
    pub ratio_lanes_to_dense: f64,
    /// Scalar tape time over hand-written dense code.
    pub ratio_scalar_to_dense: f64,
    /// Gated (sparse) over dense lane time.
    pub ratio_sparse_to_lanes: f64,
    /// Largest difference between the tape and the dense baseline over all outputs and stages.
    pub max_abs_diff_vs_dense: f64,
}

/// The stage points of the benchmark: a spread of plausible `z = (vx, vy, omega, D, delta)`.
pub fn stage_points() -> Vec<[f64; 5]> {
    (0..STAGES)
        .map(|k| {
            let s = k as f64 / STAGES as f64;
            [
                1.0 + 0.5 * s,
                0.1 * (6.0 * s).sin(),
                2.0 * (4.0 * s).cos(),
                0.5 + 0.3 * s,
                0.3 * (5.0 * s).sin(),
            ]
        })
        .collect()
}

/// Runs the sx benchmark: `runs` timed calls of each variant.
pub fn sx_bench(runs: usize, seed: u64) -> SxBench {
    let tape = ensemble_tape(seed);
    let f = &tape.function;
    let pts = stage_points();
    let weights: Vec<f64> =
        (0..N_SPECIALISTS).map(|i| 0.05 + 0.2 * i as f64 / N_SPECIALISTS as f64).collect();
    let mut sparse_w = vec![0.0; N_SPECIALISTS];
    sparse_w[1] = 0.6;
    sparse_w[5] = 0.4;
    let n_in = f.n_inputs();
    let n_out = f.n_outputs();
    let lane_inputs = |w: &[f64]| {
        let mut x = vec![0.0; n_in * LANES];
        for l in 0..LANES {
            let p = pts[l.min(STAGES - 1)];
            for j in 0..5 {
                x[j * LANES + l] = p[j];
            }
            for (i, wi) in w.iter().enumerate() {
                x[(5 + i) * LANES + l] = *wi;
            }
        }
        x
    };
    let (xin, xsparse) = (lane_inputs(&weights), lane_inputs(&sparse_w));
    let mut lws = f.lane_workspace();
    let mut out = vec![0.0; n_out * LANES];
    let lanes = time(runs, || {
        f.eval_lanes(&xin, &mut out, &mut lws).expect("sizes match");
    });
    let mut sout = vec![0.0; n_out * LANES];
    let sparse_2_of_8 = time(runs, || {
        f.eval_lanes(&xsparse, &mut sout, &mut lws).expect("sizes match");
    });
    let mut ws = f.workspace();
    let scalar_inputs: Vec<Vec<f64>> = pts
        .iter()
        .map(|p| {
            let mut v = p.to_vec();
            v.extend_from_slice(&weights);
            v
        })
        .collect();
    let mut sc_out = vec![0.0; n_out * STAGES];
    let scalar = time(runs, || {
        for (k, x) in scalar_inputs.iter().enumerate() {
            f.eval(x, &mut sc_out[k * n_out..(k + 1) * n_out], &mut ws).expect("sizes match");
        }
    });
    let mut scratch = DenseScratch::default();
    let mut dense_out = vec![[0.0; 18]; STAGES];
    let dense_baseline = time(runs, || {
        for (k, p) in pts.iter().enumerate() {
            dense_ensemble(&tape.mlps, p, &weights, &mut dense_out[k], &mut scratch);
        }
    });
    let mut max_diff: f64 = 0.0;
    for k in 0..STAGES {
        for i in 0..n_out {
            max_diff = max_diff.max((out[i * LANES + k] - dense_out[k][i]).abs());
        }
    }
    let st = f.stats();
    SxBench {
        build_ms: tape.build_ms,
        build_breakdown: tape.breakdown,
        graph_nodes: tape.graph_nodes,
        instructions: st.instructions,
        registers: st.registers,
        segments: st.segments,
        fma: sx::function::uses_fma(),
        ratio_lanes_to_dense: lanes.median_us / dense_baseline.median_us,
        ratio_scalar_to_dense: scalar.median_us / dense_baseline.median_us,
        ratio_sparse_to_lanes: sparse_2_of_8.median_us / lanes.median_us,
        lanes,
        scalar,
        sparse_2_of_8,
        dense_baseline,
        max_abs_diff_vs_dense: max_diff,
    }
}

/// Results of `glassbox bench solve`.
#[derive(Clone, Debug, Serialize)]
pub struct SolveBench {
    /// The car.
    pub car: String,
    /// `physics` or `ensemble`.
    pub model: String,
    /// The solver.
    pub solver: String,
    /// The QP backend.
    pub qp: String,
    /// The track of the recorded states.
    pub track: String,
    /// OCP build time, ms.
    pub build_ms: f64,
    /// Where the build time went.
    pub build: crate::control::ocp::BuildTimes,
    /// Solves timed.
    pub solves: usize,
    /// Solve time, ms.
    pub solve_ms: crate::simulation::Percentiles,
    /// Fastest solve, ms.
    pub solve_min_ms: f64,
    /// SQP iterations.
    pub iterations: crate::simulation::Percentiles,
    /// Interior-point iterations.
    pub qp_iterations: crate::simulation::Percentiles,
    /// Mean time per solve, ms.
    pub breakdown_ms: crate::simulation::Breakdown,
    /// Solves by status.
    pub status: std::collections::BTreeMap<String, usize>,
    /// RTI only: how far each plan's objective lies above the converged optimum of the same
    /// instance (SQP to its tolerance, replayed alongside with its own warm start), relative,
    /// `|J_rti - J_sqp| / |J_sqp|` (RTI's plan satisfies only the linearised dynamics, so its
    /// objective may also lie below); the quality beside the speed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub objective_gap: Option<crate::simulation::Percentiles>,
    /// RTI only: the converged SQP's iterations on the same instances.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub converged_iterations: Option<crate::simulation::Percentiles>,
}

/// Replays a recorded closed-loop sequence of `(state, previous input)` through a fresh solver,
/// warm started and shifted as in closed loop, and times every solve.
pub fn solve_bench<S: crate::control::solver::NmpcSolver>(
    ocp: &crate::control::ocp::Ocp,
    solver: &mut S,
    track: &crate::track::Track,
    record: &[crate::simulation::Sample],
    v_ref: f64,
    model: &[f64],
) -> Vec<crate::control::solver::SolveInfo> {
    let models = crate::simulation::replay::Models::Fixed(model);
    solve_bench_models(ocp, solver, track, record, v_ref, models, |_, _, _| {})
}

/// [`solve_bench`] with per-sample model parameters (fixed ones, or e.g. a recorded adaptive run's
/// weights: its sparse blends skip the specialists whose weight is 0), and `on_instance(k,
/// parameters, outcome)` after every solve (to export the replayed OCP instances).
pub fn solve_bench_models<S: crate::control::solver::NmpcSolver>(
    ocp: &crate::control::ocp::Ocp,
    solver: &mut S,
    track: &crate::track::Track,
    record: &[crate::simulation::Sample],
    v_ref: f64,
    models: crate::simulation::replay::Models<'_>,
    mut on_instance: impl FnMut(usize, &crate::control::solver::Params<'_>, &crate::control::solver::SolveInfo),
) -> Vec<crate::control::solver::SolveInfo> {
    let mut infos = Vec::with_capacity(record.len());
    let shape = (v_ref, ocp.settings.ts, ocp.horizon());
    crate::simulation::replay::replay_models(track, record, shape, models, |k, p| {
        let info = solver.solve(ocp, p);
        on_instance(k, p, &info);
        solver.shift(ocp, p.model);
        solver.prepare(ocp, p.model);
        infos.push(info);
    });
    infos
}

/// Results of `glassbox bench estimator`.
#[derive(Clone, Debug, Serialize)]
pub struct EstimatorBench {
    /// Specialists in the ensemble OCP.
    pub specialists: usize,
    /// One step of the state EKF on the ensemble (predict and update).
    pub ekf_us: Timing,
    /// One step of the joint state and weight filter (Heun prediction of the state and the
    /// weights' covariance, update, simplex projection).
    pub joint_us: Timing,
    /// Its preparation alone (the prediction, between samples).
    pub joint_preparation_us: Timing,
    /// Its feedback alone (the update at the measurement: the critical path).
    pub joint_feedback_us: Timing,
    /// `joint_us.median_us / ekf_us.median_us`, timed alternately in this process.
    pub ratio: f64,
    /// `joint_feedback_us.median_us / ekf_us.median_us`.
    pub feedback_ratio: f64,
}

/// Times one step of the EKF and of the joint filter on `ocp` (an ensemble OCP), alternately,
/// on random measurements (velocities inside the orca operating box, vx 0.8-2 m/s, |vy| <= 0.2
/// m/s, |omega| <= 3 rad/s; the filters' noise model sigma 0.05), both at uniform
/// weights (every specialist evaluated).
pub fn estimator_bench(ocp: &crate::control::ocp::Ocp, runs: usize, seed: u64) -> EstimatorBench {
    use crate::estimation::{Ekf, EkfSettings, JointEkf, JointSettings};
    let n = ocp.np;
    let mut rng = crate::util::rng::Rng::new(seed);
    let mut ekf = Ekf::new(ocp, EkfSettings::with_measurement_sigma(0.05));
    let w = vec![1.0 / n as f64; n];
    let mut joint =
        JointEkf::new(ocp, JointSettings::with_measurement_sigma(0.05), &w).expect("an ensemble OCP");
    let samples: Vec<([f64; 6], [f64; 2])> = (0..1024)
        .map(|_| {
            let y = [
                rng.normal(),
                rng.normal(),
                rng.normal(),
                rng.range(0.8, 2.0),
                rng.range(-0.2, 0.2),
                rng.range(-3.0, 3.0),
            ];
            (y, [rng.range(0.1, 0.5), rng.range(-0.3, 0.3)])
        })
        .collect();
    let (mut te, mut tj) = (Vec::with_capacity(runs), Vec::with_capacity(runs));
    let (mut tp, mut tf) = (Vec::with_capacity(runs), Vec::with_capacity(runs));
    for k in 0..runs + runs / 10 + 1 {
        let (y, u) = &samples[k % samples.len()];
        // both evaluate every specialist (the projection would otherwise zero some weights and
        // the gated tapes skip them)
        joint.reseed_weights(&w);
        let t0 = Instant::now();
        ekf.step(ocp, u, &w, y);
        let t1 = Instant::now();
        joint.prepare(ocp, u);
        let t2 = Instant::now();
        joint.feedback(y);
        let t3 = Instant::now();
        if k > runs / 10 {
            let us = |d: std::time::Duration| d.as_secs_f64() * 1e6;
            te.push(us(t1 - t0));
            tj.push(us(t3 - t1));
            tp.push(us(t2 - t1));
            tf.push(us(t3 - t2));
        }
    }
    let (ekf_us, joint_us) = (Timing::of(&te), Timing::of(&tj));
    let (joint_preparation_us, joint_feedback_us) = (Timing::of(&tp), Timing::of(&tf));
    EstimatorBench {
        specialists: n,
        ratio: joint_us.median_us / ekf_us.median_us,
        feedback_ratio: joint_feedback_us.median_us / ekf_us.median_us,
        ekf_us,
        joint_us,
        joint_preparation_us,
        joint_feedback_us,
    }
}

/// Results of `glassbox bench surprise`: the cost of the Governor's surprise check on the
/// critical path.
#[derive(Clone, Debug, Serialize)]
pub struct SurpriseBench {
    /// Specialists in the library.
    pub specialists: usize,
    /// Specialists in the blend, per row of `check_us`.
    pub active: Vec<usize>,
    /// The check at the feedback (the blend's end point on the gated stage tape, the residual),
    /// with that many specialists in the blend.
    pub check_us: Vec<Timing>,
    /// The Governor's preparation in the same process (every specialist at the start point, the
    /// window's QP): the baseline.
    pub preparation_us: Timing,
    /// `check_us[i].median_us / preparation_us.median_us`.
    pub ratio: Vec<f64>,
}

/// Times the surprise check ([`crate::adaptation::Adaptation`]'s feedback on a prepared
/// transition) with 1, 2 and 3 specialists in the blend, and the preparation beside it, on random
/// in-box transitions of the ensemble `ocp`.
pub fn surprise_bench(ocp: &crate::control::ocp::Ocp, runs: usize, seed: u64) -> SurpriseBench {
    use crate::adaptation::Adaptation;
    let n = ocp.np;
    let mut rng = crate::util::rng::Rng::new(seed);
    let samples: Vec<([f64; 6], [f64; 6], [f64; 2])> = (0..1024)
        .map(|_| {
            let x = [0.0, 0.0, 0.0, rng.range(0.8, 2.0), rng.range(-0.2, 0.2), rng.range(-3.0, 3.0)];
            let mut y = x;
            for v in &mut y[3..] {
                *v += 0.01 * rng.normal();
            }
            (x, y, [rng.range(0.1, 0.5), rng.range(-0.3, 0.3)])
        })
        .collect();
    let active: Vec<usize> = (1..=3.min(n)).collect();
    let mut check_us = Vec::new();
    let mut prep = Vec::new();
    for &k in &active {
        let w: Vec<f64> = (0..n).map(|i| if i < k { 1.0 / k as f64 } else { 0.0 }).collect();
        let settings = crate::adaptation::governor::GovernorSettings {
            scales: crate::adaptation::output_scales(&ocp.car),
            ..Default::default()
        };
        let mut a = Adaptation::new(ocp, settings, &w).expect("an ensemble OCP");
        // frozen: the weights stay at `w` (the check does not depend on it)
        a.adapt = false;
        let mut t = Vec::with_capacity(runs);
        for i in 0..runs + runs / 10 + 1 {
            let (x, y, u) = &samples[i % samples.len()];
            let t0 = Instant::now();
            a.prepare(x, u);
            let t1 = Instant::now();
            std::hint::black_box(a.trapezoidal_residual(y));
            let t2 = Instant::now();
            if i > runs / 10 {
                t.push((t2 - t1).as_secs_f64() * 1e6);
                prep.push((t1 - t0).as_secs_f64() * 1e6);
            }
        }
        check_us.push(Timing::of(&t));
    }
    let preparation_us = Timing::of(&prep);
    let ratio = check_us.iter().map(|c| c.median_us / preparation_us.median_us).collect();
    SurpriseBench { specialists: n, active, check_us, preparation_us, ratio }
}

/// Results of `glassbox bench governor`.
#[derive(Clone, Debug, Serialize)]
pub struct GovernorBench {
    /// Specialists in the QP.
    pub specialists: usize,
    /// Transitions in the window.
    pub window: usize,
    /// One full update: window bookkeeping, normal equations, simplex QP, smoothing.
    pub update_us: Timing,
    /// The simplex QP alone on the same data.
    pub qp_us: Timing,
}

/// Times Governor updates with 8 specialists over a full window of random transitions.
pub fn governor_bench(runs: usize, seed: u64) -> GovernorBench {
    use crate::adaptation::governor::{Governor, GovernorSettings, SimplexQp};
    let n = N_SPECIALISTS;
    let mut rng = crate::util::rng::Rng::new(seed);
    let settings = GovernorSettings::default();
    let mut gov = Governor::new(settings.clone(), &vec![1.0 / n as f64; n]).expect("valid settings");
    let transitions: Vec<([f64; 3], Vec<[f64; 3]>)> = (0..settings.window + runs + runs / 10 + 1)
        .map(|_| {
            let psi: Vec<[f64; 3]> = (0..n)
                .map(|_| [rng.range(-3.0, 3.0), rng.range(-1.0, 1.0), rng.range(-30.0, 30.0)])
                .collect();
            let dv = [0.02 * psi[1][0], 0.02 * psi[1][1], 0.02 * psi[1][2]];
            (dv, psi)
        })
        .collect();
    for (dv, psi) in &transitions[..settings.window] {
        gov.update(dv, psi);
    }
    let mut k = settings.window;
    let update_us = time(runs, || {
        let (dv, psi) = &transitions[k];
        gov.update(dv, psi);
        k += 1;
    });
    // the QP alone: a fixed positive definite problem
    let mut g = vec![0.0; n * n];
    for (dv, psi) in &transitions[..settings.window] {
        let _ = dv;
        for d in 0..3 {
            for i in 0..n {
                for j in 0..n {
                    g[i * n + j] += psi[i][d] * psi[j][d];
                }
            }
        }
    }
    for i in 0..n {
        g[i * n + i] += 1e-6;
    }
    let c: Vec<f64> = (0..n).map(|i| g[i * n + 1]).collect();
    let mut qp = SimplexQp::new(n);
    let mut w = vec![0.0; n];
    let qp_us = time(runs, || {
        w.fill(1.0 / n as f64);
        qp.solve(&g, &c, &mut w);
    });
    GovernorBench { specialists: n, window: settings.window, update_us, qp_us }
}

/// A QP backend that keeps a copy of every QP it solves (with the inner backend): records the
/// NMPC's QPs for [`qp_bench`].
pub struct RecordingQp<Q> {
    /// The backend that solves.
    pub inner: Q,
    /// Every QP it was given.
    pub qps: Vec<crate::control::qp::OcpQp>,
}

impl<Q: crate::control::qp::QpSolver> crate::control::qp::QpSolver for RecordingQp<Q> {
    fn solve(
        &mut self,
        qp: &crate::control::qp::OcpQp,
        sol: &mut crate::control::qp::QpSolution,
    ) -> crate::control::qp::QpStatus {
        self.qps.push(qp.clone());
        self.inner.solve(qp, sol)
    }
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn accepts_indefinite_hessian(&self) -> bool {
        self.inner.accepts_indefinite_hessian()
    }
}

/// One QP backend over a set of QPs.
#[derive(Clone, Debug, Serialize)]
pub struct QpBackendBench {
    /// The backend.
    pub name: String,
    /// Time per QP solve, over all QPs and repetitions.
    pub time: Timing,
    /// Interior-point iterations.
    pub iterations: crate::simulation::Percentiles,
    /// Most iterations of one QP.
    pub max_iterations: usize,
    /// QPs not solved.
    pub failures: usize,
}

/// Results of `glassbox bench qp`.
#[derive(Clone, Debug, Serialize)]
pub struct QpBench {
    /// QPs replayed.
    pub qps: usize,
    /// `[stages, nx, nu, ng]`.
    pub dims: [usize; 4],
    /// Inequality sides with a finite bound, per QP.
    pub inequalities: usize,
    /// One entry per backend.
    pub backends: Vec<QpBackendBench>,
    /// Median time of each backend over the first one's.
    pub ratio_to_first: Vec<f64>,
    /// Largest difference of any primal variable between the first backend and each other one.
    pub max_primal_diff: Vec<f64>,
    /// Largest relative objective difference, likewise.
    pub max_objective_rel_diff: Vec<f64>,
}

/// Solves every QP in `qps` with each backend, `reps` times (one timing per solve).
pub fn qp_bench(
    qps: &[crate::control::qp::OcpQp],
    backends: &mut [&mut dyn crate::control::qp::QpSolver],
    reps: usize,
) -> QpBench {
    use crate::control::qp::{QpSolution, QpStatus};
    let dims = qps[0].dims;
    let inequalities = qps[0]
        .u_lb
        .iter()
        .chain(&qps[0].x_lb[dims.nx..])
        .chain(&qps[0].g_lb)
        .chain(&qps[0].u_ub)
        .chain(&qps[0].x_ub[dims.nx..])
        .chain(&qps[0].g_ub)
        .filter(|v| v.is_finite())
        .count();
    let mut sols: Vec<Vec<QpSolution>> = Vec::new();
    let mut out = Vec::new();
    for b in backends.iter_mut() {
        let mut times = Vec::with_capacity(qps.len() * reps);
        let mut iters = Vec::with_capacity(qps.len());
        let mut failures = 0;
        let mut last: Vec<QpSolution> = qps.iter().map(|q| QpSolution::new(q.dims)).collect();
        for rep in 0..reps + 1 {
            for (qp, sol) in qps.iter().zip(last.iter_mut()) {
                let t = Instant::now();
                let st = b.solve(qp, sol);
                let us = t.elapsed().as_secs_f64() * 1e6;
                // the first pass warms caches and builds the backends; it is not timed
                if rep > 0 {
                    times.push(us);
                }
                if rep == 1 {
                    iters.push(sol.iterations as f64);
                    failures += usize::from(st != QpStatus::Solved);
                }
            }
        }
        let time = Timing::of(&times);
        let max_iterations = iters.iter().copied().fold(0.0, f64::max) as usize;
        out.push(QpBackendBench {
            name: b.name().into(),
            time,
            iterations: crate::simulation::Percentiles::of(&iters),
            max_iterations,
            failures,
        });
        sols.push(last);
    }
    let ratio_to_first = out.iter().map(|b| b.time.median_us / out[0].time.median_us).collect();
    let mut max_primal_diff = Vec::new();
    let mut max_objective_rel_diff = Vec::new();
    for s in &sols {
        let mut d: f64 = 0.0;
        let mut o: f64 = 0.0;
        for (a, b) in sols[0].iter().zip(s) {
            for (x, y) in a.x.iter().chain(&a.u).zip(b.x.iter().chain(&b.u)) {
                d = d.max((x - y).abs());
            }
            o = o.max((a.objective - b.objective).abs() / b.objective.abs().max(1.0));
        }
        max_primal_diff.push(d);
        max_objective_rel_diff.push(o);
    }
    QpBench {
        qps: qps.len(),
        dims: [dims.n, dims.nx, dims.nu, dims.ng],
        inequalities,
        backends: out,
        ratio_to_first,
        max_primal_diff,
        max_objective_rel_diff,
    }
}

/// One state of [`parity`].
#[derive(Clone, Debug, Serialize)]
pub struct ParityState {
    /// Index of the state in the record.
    pub index: usize,
    /// Each solver's objective.
    pub objective: [f64; 2],
    /// `|J_a - J_b| / max(|J_b|, floor)`.
    pub objective_rel_diff: f64,
    /// Largest difference of any planned input.
    pub input_diff: f64,
    /// Each solver's status.
    pub status: [crate::control::solver::SolveStatus; 2],
    /// Each solver's iterations.
    pub iterations: [usize; 2],
    /// Both plans' inputs `u_0..u_{H-1}`.
    pub inputs: [Vec<f64>; 2],
}

/// Results of `glassbox bench parity`: two NMPC solvers on the same closed-loop states.
#[derive(Clone, Debug, Serialize)]
pub struct ParityBench {
    /// The two solvers compared.
    pub solvers: [String; 2],
    /// States compared.
    pub states: usize,
    /// Objective floor of the relative difference (objectives near zero are compared absolutely).
    pub objective_floor: f64,
    /// States where both solved and agree within `objective_rel_tol` and `input_tol`.
    pub agreeing: usize,
    /// Objective tolerance, relative.
    pub objective_rel_tol: f64,
    /// Input tolerance.
    pub input_tol: f64,
    /// Largest relative objective difference.
    pub max_objective_rel_diff: f64,
    /// States where both solved and the first solver's objective is within `objective_rel_tol`
    /// of the second's or below it (the first found an optimum at least as good).
    pub first_not_worse: usize,
    /// States where a solver did not end `solved`, per solver.
    pub unsolved: [usize; 2],
    /// Largest difference of the first input.
    pub max_input_diff: f64,
    /// Each state's comparison (with `--per-state`).
    pub per_state: Vec<ParityState>,
}

/// Replays a recorded closed-loop sequence through two solvers, each warm started from its own
/// shifted previous plan as in closed loop, and compares their optima state by state.
#[allow(clippy::too_many_arguments)]
pub fn parity(
    ocp: &crate::control::ocp::Ocp,
    solvers: [&mut dyn crate::control::solver::NmpcSolver; 2],
    track: &crate::track::Track,
    record: &[crate::simulation::Sample],
    v_ref: f64,
    model: &[f64],
    (objective_rel_tol, input_tol, objective_floor): (f64, f64, f64),
    mut on_state: impl FnMut(usize, usize),
) -> ParityBench {
    let [a, b] = solvers;
    let mut per_state = Vec::with_capacity(record.len());
    let shape = (v_ref, ocp.settings.ts, ocp.horizon());
    crate::simulation::replay::replay(track, record, shape, model, |index, p| {
        let ia = a.solve(ocp, p);
        let ib = b.solve(ocp, p);
        let input_diff = a.plan().1.iter().zip(b.plan().1).fold(0.0f64, |d, (x, y)| d.max((x - y).abs()));
        let rel = (ia.objective - ib.objective).abs() / ib.objective.abs().max(objective_floor);
        per_state.push(ParityState {
            index,
            objective: [ia.objective, ib.objective],
            objective_rel_diff: rel,
            input_diff,
            status: [ia.status, ib.status],
            iterations: [ia.iterations, ib.iterations],
            inputs: [a.plan().1.to_vec(), b.plan().1.to_vec()],
        });
        a.shift(ocp, model);
        b.shift(ocp, model);
        on_state(index + 1, record.len());
    });
    let ok = |s: &ParityState| {
        s.status.iter().all(|st| *st == crate::control::solver::SolveStatus::Solved)
            && s.objective_rel_diff <= objective_rel_tol
            && s.input_diff <= input_tol
    };
    ParityBench {
        solvers: [a.name(), b.name()],
        states: per_state.len(),
        objective_floor,
        agreeing: per_state.iter().filter(|s| ok(s)).count(),
        objective_rel_tol,
        input_tol,
        max_objective_rel_diff: per_state.iter().map(|s| s.objective_rel_diff).fold(0.0, f64::max),
        first_not_worse: per_state
            .iter()
            .filter(|s| {
                let solved = s.status.iter().all(|st| *st == crate::control::solver::SolveStatus::Solved);
                let excess = (s.objective[0] - s.objective[1]) / s.objective[1].abs().max(objective_floor);
                solved && excess <= objective_rel_tol
            })
            .count(),
        unsolved: [0, 1].map(|i| {
            per_state.iter().filter(|s| s.status[i] != crate::control::solver::SolveStatus::Solved).count()
        }),
        max_input_diff: per_state.iter().map(|s| s.input_diff).fold(0.0, f64::max),
        per_state,
    }
}

/// One compiled tape of an OCP: its size and the time of one 16-lane call.
#[derive(Clone, Debug, Serialize)]
pub struct TapeTiming {
    /// The tape's name.
    pub name: String,
    /// Instructions.
    pub instructions: usize,
    /// Work registers.
    pub registers: usize,
    /// Time of one 16-lane call.
    pub lane_call: Timing,
}

/// Times each stage tape of `ocp` (`F, A, B`; `F`; the stage Hessian if built) over 15 stages
/// at `x`, `u` (`(H + 1) NX` and `H NU` values) with model parameters `p`.
pub fn tape_timings(
    ocp: &crate::control::ocp::Ocp,
    x: &[f64],
    u: &[f64],
    p: &[f64],
    runs: usize,
) -> Vec<TapeTiming> {
    use crate::control::ocp::{StageEval, StageHessEval};
    let h = ocp.horizon();
    let mut ev = StageEval::new(ocp);
    ev.load(x, u, p, h);
    let stat = |f: &Function| (f.name().to_string(), f.stats().instructions, f.stats().registers);
    let mut out = Vec::new();
    let (name, instructions, registers) = stat(&ocp.stage);
    out.push(TapeTiming { name, instructions, registers, lane_call: time(runs, || ev.eval(ocp)) });
    let (name, instructions, registers) = stat(&ocp.stage_value);
    out.push(TapeTiming { name, instructions, registers, lane_call: time(runs, || ev.eval_value(ocp)) });
    if let (Some(f), Some(mut he)) = (&ocp.stage_hessian, StageHessEval::new(ocp)) {
        let lam = vec![0.1; h * crate::vehicle::NX];
        let (name, instructions, registers) = stat(f);
        let lane_call = time(runs, || he.eval(ocp, (x, u, p), &lam, crate::vehicle::NX, 1.0, h));
        out.push(TapeTiming { name, instructions, registers, lane_call });
    }
    out
}
