//! The adaptive ensemble NMPC: the whole control law of one sample in one type.
//!
//! Per sample `k`, with the measurement `x_k`:
//! 1. **feedback** of the Governor: the transition `(x_{k-1}, u_{k-1}) -> x_k`, prepared at the
//!    end of the last sample, enters the window and the simplex QP re-estimates the weights `w_k`;
//! 2. **solve**: the weights are injected into the ensemble OCP as parameters (nothing is rebuilt)
//!    and the controller solves warm started from its shifted plan, falling back to the last good
//!    plan when the solve fails;
//! 3. **quarantine**: if the solve ended non-finite, every specialist that is NaN somewhere on the
//!    plan leaves the blend (its weight pinned at exactly 0, so the gated tapes skip it);
//! 4. **preparation** of the next feedback: the specialists are evaluated at
//!    `z_k = (vx, vy, omega, D, delta)_k` as soon as `u_k` is applied, while the plant moves (the
//!    consistent Governor also closes the transition that ended at `x_k` here, with the end-point
//!    values `Psi_i(x_k, u_{k-1})`, and updates the weights: its feedback costs nothing).
//!
//! The simulator, the tests, the soak and the benches all drive the car through
//! [`AdaptiveMpc::step`]; nothing allocates in it after construction.

use crate::adaptation::{Adaptation, GovernorStatus};
use crate::control::controller::{Controller, StepReport};
use crate::control::solver::{NmpcSolver, SolveStatus};
use crate::track::Track;
use crate::vehicle::{self, NU, NV, NX};

/// What one adaptive step did.
#[derive(Clone, Copy, Debug)]
pub struct AdaptiveStep {
    /// The controller's step: the input applied, the solve's status and info, the reference.
    pub report: StepReport,
    /// What the Governor did with the transition that ended at this measurement.
    pub governor: GovernorStatus,
    /// The blend's accelerations `sum_i w_i Psi_i(z_{k-1})` with the weights that were in force
    /// over that transition (before this sample's update): the model's one-step prediction, to
    /// compare with the plant's. `None` at the first sample and for a rejected transition.
    pub predicted: Option<[f64; NV]>,
    /// Specialists taken out of the blend at this sample (NaN on the plan of a non-finite solve).
    pub quarantined: usize,
}

/// The adaptive ensemble NMPC: a controller on the ensemble OCP and the Governor that sets its
/// weights.
pub struct AdaptiveMpc<S: NmpcSolver> {
    /// The NMPC controller (its OCP is an ensemble OCP).
    pub controller: Controller<S>,
    /// The Governor in the loop, with the specialists' value tape of the same OCP.
    pub adaptation: Adaptation,
    /// The weights of the last solve, and the specialists' regimes (from the OCP).
    solved_with: Vec<f64>,
    regimes: Vec<crate::vehicle::Regime>,
}

/// The regime a blend implies ([`Regime::implied`](crate::vehicle::Regime::implied)): `sum_i w_i
/// theta_i` of the specialists' regimes `(mu, mass, drag)`, and the effective grip `sum_i w_i
/// mu_i / mass_i`.
pub fn implied_regime(w: &[f64], regimes: &[crate::vehicle::Regime]) -> ([f64; 3], f64) {
    crate::vehicle::Regime::implied(w, regimes)
}

impl<S: NmpcSolver> AdaptiveMpc<S> {
    /// Joins a controller on an ensemble OCP and a Governor for the same specialists.
    pub fn new(controller: Controller<S>, adaptation: Adaptation) -> Result<Self, crate::Error> {
        let (np, nw) = (controller.ocp.np, adaptation.weights().len());
        if np != nw {
            return Err(crate::Error::Mismatch {
                what: "adaptive MPC: the Governor's weights and the OCP's model parameters".into(),
                expected: np,
                found: nw,
            });
        }
        let regimes = match &controller.ocp.model {
            crate::control::ocp::ModelKind::Ensemble { specialists } => {
                specialists.iter().map(|s| s.1).collect()
            }
            crate::control::ocp::ModelKind::Physics => Vec::new(),
        };
        let solved_with = adaptation.weights().to_vec();
        Ok(AdaptiveMpc { controller, adaptation, solved_with, regimes })
    }

    /// The blend weights of the last solve (the consistent Governor updates its estimate in the
    /// preparation after the solve: [`Adaptation::weights`] is already the next one's).
    pub fn weights(&self) -> &[f64] {
        &self.solved_with
    }

    /// The specialists' regimes, in weight order.
    pub fn regimes(&self) -> &[crate::vehicle::Regime] {
        &self.regimes
    }

    /// The regime the last solve's blend implies ([`implied_regime`]).
    pub fn implied_regime(&self) -> ([f64; 3], f64) {
        implied_regime(&self.solved_with, &self.regimes)
    }

    /// One sample with the measurement `x` (the Governor and the controller see the same one).
    pub fn step(&mut self, track: &Track, x: &[f64; NX]) -> AdaptiveStep {
        self.step_with(track, x, x)
    }

    /// One sample where the controller sees `x_ctrl` and the Governor `x_gov` (e.g. a noise-free
    /// state for the controller and a noisy one for the Governor, Tier 2's `governor` target).
    pub fn step_with(&mut self, track: &Track, x_ctrl: &[f64; NX], x_gov: &[f64; NX]) -> AdaptiveStep {
        let (governor, predicted) = self.feedback(x_gov);
        let (report, quarantined) = self.solve(track, x_ctrl);
        self.prepare(x_gov, &report.u);
        AdaptiveStep { report, governor, predicted, quarantined }
    }

    /// Step 1 alone: the Governor's feedback on the measurement `x_gov`, and the blend's one-step
    /// prediction of the transition that ended there (see [`AdaptiveStep::predicted`]). With a
    /// latency the Governor runs every sample and the solver only when it is free
    /// ([`crate::simulation::Latency`]).
    pub fn feedback(&mut self, x_gov: &[f64; NX]) -> (GovernorStatus, Option<[f64; NV]>) {
        let a = &mut self.adaptation;
        let governor = a.feedback(x_gov);
        let predicted =
            matches!(governor, GovernorStatus::Updated | GovernorStatus::Surprised | GovernorStatus::Frozen)
                .then(|| a.blend(a.weights_before()));
        (governor, predicted)
    }

    /// Steps 2 and 3: the solve from `x_ctrl` with the Governor's current weights, and the
    /// quarantine of a non-finite plan's specialists; returns the report and how many left.
    pub fn solve(&mut self, track: &Track, x_ctrl: &[f64; NX]) -> (StepReport, usize) {
        self.solved_with.copy_from_slice(self.adaptation.weights());
        self.solve_with_solved(track, x_ctrl)
    }

    /// Steps 2 and 3 with the weights `w` instead of the Governor's (a joint state and weight
    /// filter's).
    pub fn solve_with_weights(
        &mut self,
        track: &Track,
        x_ctrl: &[f64; NX],
        w: &[f64],
    ) -> (StepReport, usize) {
        self.solved_with.copy_from_slice(w);
        self.solve_with_solved(track, x_ctrl)
    }

    /// The solve with the weights in `solved_with`, then the quarantine.
    fn solve_with_solved(&mut self, track: &Track, x_ctrl: &[f64; NX]) -> (StepReport, usize) {
        let report = self.controller.step(track, x_ctrl, &self.solved_with);
        // quarantine first: it evaluates the specialists on the plan, and the preparation's values
        // must be the last ones evaluated
        let quarantined = if report.status == SolveStatus::NonFinite { self.quarantine_plan() } else { 0 };
        (report, quarantined)
    }

    /// Step 4: the Governor's preparation of the transition that starts at `x_gov` under the
    /// input `u` (the one applied over the coming sample).
    /// Then the solver's preparation with the weights of the next solve (the consistent
    /// Governor's are known now; the paper's change at the feedback, and that solve linearises
    /// again).
    pub fn prepare(&mut self, x_gov: &[f64; NX], u: &[f64; NU]) {
        self.adaptation.prepare(x_gov, u);
        self.controller.prepare(self.adaptation.weights());
    }

    /// Step 4 with the specialists evaluated at `x_reg` (a state estimate) and the velocity
    /// changes from the measurement `x_gov` ([`Adaptation::prepare_with`]).
    pub fn prepare_with(&mut self, x_gov: &[f64; NX], x_reg: &[f64; NX], u: &[f64; NU]) {
        self.adaptation.prepare_with(x_gov, x_reg, u);
        self.controller.prepare(self.adaptation.weights());
    }

    /// Takes out of the blend every specialist that is not finite somewhere on the controller's
    /// current plan; returns how many.
    fn quarantine_plan(&mut self) -> usize {
        let (px, pu) = self.controller.sqp.plan();
        let mut n = 0;
        for k in 0..pu.len() / NU {
            let x: &[f64; NX] = px[k * NX..(k + 1) * NX].try_into().expect("NX states per stage");
            let u: &[f64; NU] = pu[k * NU..(k + 1) * NU].try_into().expect("NU inputs per stage");
            n += self.adaptation.quarantine_at(&vehicle::dynamic_input(x, u));
        }
        n
    }
}
