//! Replay of a recorded run: the OCP instance each sample posed (the measured state, the previous
//! input, the reference from the car's projection), in order, so that solvers can be timed and
//! compared on the states a closed loop really visits. One loop for `bench solve`, `bench parity`
//! and the QP recording of `bench qp`.

use crate::control::solver::Params;
use crate::simulation::Sample;
use crate::track::Track;
use crate::vehicle::NU;

/// Calls `each(k, params)` for every sample `k` of `record`: the reference of `horizon` points at
/// `v_ref` and sample time `ts` from the car's projection onto `track` (warm-started), the
/// previous sample's input as `u_prev` (0 at the first), and `model` as the model parameters.
pub fn replay(
    track: &Track,
    record: &[Sample],
    (v_ref, ts, horizon): (f64, f64, usize),
    model: &[f64],
    mut each: impl FnMut(usize, &Params<'_>),
) {
    let mut reference = vec![[0.0; 2]; horizon];
    let mut s_guess = None;
    let mut u_prev = [0.0; NU];
    for (k, m) in record.iter().enumerate() {
        let pr = track.project([m.x[0], m.x[1]], s_guess);
        s_guess = Some(pr.s);
        track.reference_into(pr.s, v_ref, ts, &mut reference);
        each(k, &Params { x0: &m.x, u_prev: &u_prev, reference: &reference, model });
        u_prev = m.u;
    }
}
