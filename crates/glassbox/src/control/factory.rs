//! The solver choice by name and its factory: above every backend, so that no backend knows
//! another (CasADi's plugins behind a factory).

use crate::control::mpcc::{Mpcc, MpccSettings, Objective};
use crate::control::ocp::Ocp;
use crate::control::solver::NmpcSolver;
use crate::control::sqp::Sqp;
use crate::track::Track;
use serde::Serialize;

/// The NMPC solver backends.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub enum SolverKind {
    /// The native SQP to convergence.
    #[default]
    #[serde(rename = "sqp")]
    Sqp,
    /// The native real-time iteration (one QP per sample).
    #[serde(rename = "rti")]
    Rti,
    /// IPOPT with the exact Hessian (feature `ipopt`).
    #[serde(rename = "ipopt")]
    Ipopt,
    /// IPOPT with L-BFGS (feature `ipopt`).
    #[serde(rename = "ipopt-lbfgs")]
    IpoptLbfgs,
}

impl SolverKind {
    /// Every solver, in the order help texts list them.
    pub const ALL: [SolverKind; 4] =
        [SolverKind::Sqp, SolverKind::Rti, SolverKind::Ipopt, SolverKind::IpoptLbfgs];

    /// `sqp`, `rti`, `ipopt` or `ipopt-lbfgs`.
    pub fn name(self) -> &'static str {
        match self {
            SolverKind::Sqp => "sqp",
            SolverKind::Rti => "rti",
            SolverKind::Ipopt => "ipopt",
            SolverKind::IpoptLbfgs => "ipopt-lbfgs",
        }
    }

    /// The solver called `name`; the error lists the valid names.
    pub fn parse(name: &str) -> Result<Self, crate::Error> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == name.trim())
            .ok_or_else(|| crate::Error::unknown("solver", name, "sqp, rti, ipopt, ipopt-lbfgs"))
    }

    /// The solver when none is named: the converged SQP for tracking, RTI for racing (the
    /// solver the racing results are measured with).
    pub fn default_for(objective: Objective) -> Self {
        match objective {
            Objective::Track => SolverKind::Sqp,
            Objective::Race => SolverKind::Rti,
        }
    }

    /// The native SQP or RTI (not IPOPT).
    pub fn native(self) -> bool {
        matches!(self, SolverKind::Sqp | SolverKind::Rti)
    }
}

impl std::fmt::Display for SolverKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The QP backends of the native solvers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QpKind {
    /// The Riccati interior point (ours, allocation-free).
    #[default]
    Riccati,
    /// Clarabel on the condensed-free sparse QP.
    Clarabel,
    /// The same interior point on the QP condensed to the inputs (ours, allocation-free; short
    /// horizons, few inputs: the tracking NMPC).
    Condensed,
    /// Goldfarb and Idnani's dual active-set method on the condensed QP (ours, allocation-free;
    /// the interior point as its fallback).
    #[serde(rename = "active-set")]
    ActiveSet,
}

impl QpKind {
    /// `riccati`, `clarabel`, `condensed` or `active-set`.
    pub fn name(self) -> &'static str {
        match self {
            QpKind::Riccati => "riccati",
            QpKind::Clarabel => "clarabel",
            QpKind::Condensed => "condensed",
            QpKind::ActiveSet => "active-set",
        }
    }

    /// The QP backend called `name`; the error lists the valid names.
    pub fn parse(name: &str) -> Result<Self, crate::Error> {
        [QpKind::Riccati, QpKind::Clarabel, QpKind::Condensed, QpKind::ActiveSet]
            .into_iter()
            .find(|k| k.name() == name.trim())
            .ok_or_else(|| {
                crate::Error::unknown("QP backend", name, "riccati, clarabel, condensed, active-set")
            })
    }
}

impl std::fmt::Display for QpKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A solver chosen at run time. `Send`, so that a controller can move to the thread that
/// drives the car (and behind a lock into Python).
pub type BoxedSolver = Box<dyn NmpcSolver + Send>;

/// An NMPC solver by name: `sqp` (converged), `rti` (one QP per sample), both with the QP backend
/// `riccati`, `condensed`, `active-set` or `clarabel`; `ipopt` (exact Hessian) or `ipopt-lbfgs` with the feature `ipopt`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SolverSpec {
    /// The solver.
    pub solver: SolverKind,
    /// QP backend of `sqp`/`rti`.
    pub qp: QpKind,
    /// IPOPT's tolerance (`None`: its default).
    pub ipopt_tol: Option<f64>,
    /// Wall-time budget of a native solve, s ([`SqpSettings::deadline_s`]; `None`: none).
    ///
    /// [`SqpSettings::deadline_s`]: crate::control::sqp::SqpSettings::deadline_s
    pub deadline_s: Option<f64>,
    /// The racing objective's settings ([`crate::control::mpcc`]); `None`: the tracking OCP (the
    /// paper's). A racing solver needs the track: [`SolverSpec::build_on`].
    pub race: Option<MpccSettings>,
    /// RTI's advanced step ([`SqpSettings::advanced_step`]; the tracking `rti` only).
    ///
    /// [`SqpSettings::advanced_step`]: crate::control::sqp::SqpSettings::advanced_step
    pub advanced_step: bool,
}

impl SolverSpec {
    /// A solver, IPOPT at its default tolerance.
    pub fn new(solver: SolverKind, qp: QpKind) -> Self {
        SolverSpec { solver, qp, ipopt_tol: None, deadline_s: None, race: None, advanced_step: false }
    }

    /// A solver by names (at an edge that reads text); the error lists the valid names.
    pub fn parse(solver: &str, qp: &str) -> Result<Self, crate::Error> {
        Ok(Self::new(SolverKind::parse(solver)?, QpKind::parse(qp)?))
    }

    /// Whether the solver wants the ensemble OCP's full stage Lagrangian Hessian: IPOPT's exact
    /// Hessian, and the converged SQP, which takes it after
    /// [`SqpSettings::full_hessian_after`](crate::control::sqp::SqpSettings::full_hessian_after)
    /// iterations with the kinematic one (RTI does one iteration: it never would; the racers
    /// are Gauss-Newton).
    pub fn needs_hessian(&self) -> bool {
        self.solver == SolverKind::Ipopt || self.solver == SolverKind::Sqp && self.race.is_none()
    }

    /// The ensemble OCP of `specialists` as this solver needs it (with the Hessian tape or not).
    pub fn ensemble_ocp(
        &self,
        car: crate::vehicle::CarParams,
        specialists: &[&dyn crate::specialist::Specialist],
    ) -> Result<Ocp, crate::Error> {
        self.ensemble_ocp_with(car, specialists, crate::control::ocp::OcpSettings::default())
    }

    /// [`SolverSpec::ensemble_ocp`] with OCP settings `settings`.
    pub fn ensemble_ocp_with(
        &self,
        car: crate::vehicle::CarParams,
        specialists: &[&dyn crate::specialist::Specialist],
        settings: crate::control::ocp::OcpSettings,
    ) -> Result<Ocp, crate::Error> {
        if self.needs_hessian() {
            Ocp::ensemble_with_hessian(car, specialists, settings)
        } else {
            Ocp::ensemble(car, specialists, settings)
        }
    }

    /// Checks that this build has the solver, without building anything.
    pub fn validate(&self) -> Result<(), crate::Error> {
        if !self.solver.native() && !cfg!(feature = "ipopt") {
            return Err(crate::Error::Unsupported(
                "the IPOPT solver needs the cargo feature `ipopt` (and Debian's coinor-libipopt-dev): cargo run --release -p glassbox-cli --features ipopt -- ..."
                    .into(),
            ));
        }
        if self.advanced_step && (self.solver != SolverKind::Rti || self.race.is_some()) {
            return Err(crate::Error::setting(
                "experiment.advanced_step",
                true,
                "the tracking rti only (the racer prepares its own linearisation, SQP and IPOPT converge)",
            ));
        }
        Ok(())
    }

    /// The objective this solver optimises.
    pub fn objective(&self) -> Objective {
        if self.race.is_some() {
            Objective::Race
        } else {
            Objective::Track
        }
    }

    /// Builds the solver for `ocp` driving on `track`: the racing MPCC when [`SolverSpec::race`]
    /// is set (`rti`, or `sqp`: [`Mpcc::converged`]), else the tracking solver ([`SolverSpec::build`]).
    pub fn build_on(&self, ocp: &Ocp, track: &Track) -> Result<BoxedSolver, crate::Error> {
        use crate::control::qp::clarabel::ClarabelQp;
        use crate::control::qp::condensed::CondensedQp;
        use crate::control::qp::riccati::RiccatiQp;
        let Some(race) = &self.race else { return self.build(ocp) };
        self.validate()?;
        let converged =
            match self.solver {
                SolverKind::Rti => false,
                SolverKind::Sqp => true,
                _ => return Err(crate::Error::setting(
                    "experiment.solver",
                    self.solver.name(),
                    "rti or sqp with the race objective (IPOPT solves the tracking OCP only, docs/racing.md)",
                )),
            };
        fn racer<Q: crate::control::qp::QpSolver + Send + 'static>(
            m: Mpcc<Q>,
            converged: bool,
            deadline_s: Option<f64>,
        ) -> Result<BoxedSolver, crate::Error> {
            Ok(if converged { Box::new(m.converged(deadline_s)?) } else { Box::new(m) })
        }
        match self.qp {
            QpKind::Riccati => {
                let qp = RiccatiQp::new(crate::control::mpcc::race_qp_settings())?;
                racer(Mpcc::new(ocp, track, race.clone(), qp)?, converged, self.deadline_s)
            }
            QpKind::Clarabel => {
                racer(Mpcc::new(ocp, track, race.clone(), ClarabelQp::default())?, converged, self.deadline_s)
            }
            QpKind::Condensed | QpKind::ActiveSet => {
                let mut qp = CondensedQp::new(crate::control::mpcc::race_qp_settings())?;
                if self.qp == QpKind::ActiveSet {
                    qp.method = crate::control::qp::condensed::CondensedMethod::DualActiveSet;
                }
                racer(Mpcc::new(ocp, track, race.clone(), qp)?, converged, self.deadline_s)
            }
        }
    }

    /// Builds the tracking solver for `ocp` (a racing spec is refused: it needs the track,
    /// [`SolverSpec::build_on`]).
    pub fn build(&self, ocp: &Ocp) -> Result<BoxedSolver, crate::Error> {
        if self.solver.native() {
            return Ok(self.build_native(ocp)?);
        }
        self.check_tracking()?;
        #[cfg(feature = "ipopt")]
        {
            let defaults = crate::control::ipopt::IpoptSettings::default();
            let settings = crate::control::ipopt::IpoptSettings {
                exact_hessian: self.solver == SolverKind::Ipopt,
                tol: self.ipopt_tol.unwrap_or(defaults.tol),
                ..defaults
            };
            Ok(Box::new(crate::control::ipopt::Ipopt::new(ocp, settings)?))
        }
        #[cfg(not(feature = "ipopt"))]
        unreachable!("validated")
    }

    /// [`SolverSpec::validate`], and a racing spec refused (its solver needs the track).
    fn check_tracking(&self) -> Result<(), crate::Error> {
        self.validate()?;
        if self.race.is_some() {
            return Err(crate::Error::Unsupported(
                "the race objective's solver needs the track: SolverSpec::build_on".into(),
            ));
        }
        Ok(())
    }

    /// The native tracking solver (`sqp` or `rti`, with its QP backend), shareable across
    /// threads (`Sync`: the Python binding holds it behind a lock); [`SolverSpec::build`] for
    /// any solver.
    pub fn build_native(&self, ocp: &Ocp) -> Result<Box<dyn NmpcSolver + Send + Sync>, crate::Error> {
        use crate::control::qp::clarabel::ClarabelQp;
        use crate::control::qp::condensed::CondensedQp;
        use crate::control::qp::riccati::RiccatiQp;
        use crate::control::sqp::SqpSettings;
        self.check_tracking()?;
        if !self.solver.native() {
            return Err(crate::Error::setting("experiment.solver", self.solver.name(), "sqp or rti"));
        }
        let mut settings =
            if self.solver == SolverKind::Rti { SqpSettings::rti() } else { SqpSettings::default() };
        settings.deadline_s = self.deadline_s;
        settings.advanced_step = self.advanced_step;
        Ok(match self.qp {
            QpKind::Riccati => Box::new(Sqp::new(ocp, settings, RiccatiQp::default())?),
            QpKind::Clarabel => Box::new(Sqp::new(ocp, settings, ClarabelQp::default())?),
            QpKind::Condensed => Box::new(Sqp::new(ocp, settings, CondensedQp::default())?),
            QpKind::ActiveSet => Box::new(Sqp::new(ocp, settings, CondensedQp::active_set())?),
        })
    }
}
