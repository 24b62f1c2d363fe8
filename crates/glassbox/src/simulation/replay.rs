//! Replay of a recorded run: the OCP instance each sample posed (the measured state, the previous
//! input, the reference from the car's projection), in order, so that solvers can be timed and
//! compared on the states a closed loop really visits. One loop for `bench solve`, `bench parity`
//! and the QP recording of `bench qp`.

use crate::control::solver::Params;
use crate::simulation::Sample;
use crate::track::Track;
use crate::vehicle::NU;

/// The model parameters of each replayed instance.
#[derive(Clone, Copy, Debug)]
pub enum Models<'a> {
    /// The same parameters for every sample.
    Fixed(&'a [f64]),
    /// Sample `k`'s parameters are `values[k n..(k + 1) n]` (e.g. a recorded run's blend weights).
    PerSample {
        /// The parameters, sample-major.
        values: &'a [f64],
        /// Parameters per sample.
        n: usize,
    },
}

impl<'a> Models<'a> {
    /// The parameters of sample `k`.
    pub fn of(&self, k: usize) -> &'a [f64] {
        match *self {
            Models::Fixed(m) => m,
            Models::PerSample { values, n } => &values[k * n..(k + 1) * n],
        }
    }
}

/// Calls `each(k, params)` for every sample `k` of `record`: the reference of `horizon` points at
/// `v_ref` and sample time `ts` from the car's projection onto `track` (warm-started), the
/// previous sample's input as `u_prev` (0 at the first), and `model` as the model parameters.
pub fn replay(
    track: &Track,
    record: &[Sample],
    shape: (f64, f64, usize),
    model: &[f64],
    each: impl FnMut(usize, &Params<'_>),
) {
    replay_models(track, record, shape, Models::Fixed(model), each)
}

/// [`replay`] with per-sample model parameters.
pub fn replay_models(
    track: &Track,
    record: &[Sample],
    (v_ref, ts, horizon): (f64, f64, usize),
    models: Models<'_>,
    mut each: impl FnMut(usize, &Params<'_>),
) {
    let mut reference = vec![[0.0; 2]; horizon];
    let mut s_guess = None;
    let mut u_prev = [0.0; NU];
    for (k, m) in record.iter().enumerate() {
        let pr = track.project([m.x[0], m.x[1]], s_guess);
        s_guess = Some(pr.s);
        track.reference_into(pr.s, v_ref, ts, &mut reference);
        each(k, &Params { x0: &m.x, u_prev: &u_prev, reference: &reference, model: models.of(k) });
        u_prev = m.u;
    }
}
