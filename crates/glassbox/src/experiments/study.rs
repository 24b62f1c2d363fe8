//! Phase II: the closed-loop plasticity study (DESIGN 2.7, the paper's bottom table).
//!
//! Every (tier, scenario, seed) is driven by the adaptive and the frozen controller on the same
//! seed (paired); the physics and oracle controllers run once per scenario as references. Seeds
//! drive the randomness only: Tier 2's measurement noise, and optionally measurement noise on
//! every tier and a jitter of the shift time. A configuration with no randomness is run once and
//! reported as deterministic (a zero-width interval).
//!
//! Metrics per run: the post-shift RMSE of `vx - v_ref`, `vy` and the cross-track position. With
//! `pre_base` the Tier 1 frozen controller's pre-shift value of the same scenario (the paper's
//! standardisation), the degradation of a controller is `delta = 100 (post - pre_base) / |pre_base|`
//! and the mitigation `100 (delta_frozen - delta_adaptive) / |delta_frozen|`. Means carry 95%
//! percentile-bootstrap intervals (1000 resamples, seeded); adaptive and frozen are compared by a
//! Wilcoxon signed-rank test on the paired differences, with the matched-pairs rank-biserial
//! correlation as effect size.
//!
//! This module plans and runs single experiments and analyses their results; the CLI owns the
//! files (one atomic JSON per run, resumable), the threads and the report.

use crate::control::factory::{QpKind, SolverKind, SolverSpec};
use crate::control::mpcc::Objective;
use crate::driver::EstimatorChoice;
use crate::experiments::scenario::{ControllerKind, Experiment, Scenario, ScenarioSettings};
use crate::simulation::{Run, Sample, Summary};
use crate::specialist::tier::Tier;
use crate::specialist::{NoiseSpec, NoiseTarget};
use crate::track::Track;
use crate::util::rng::Rng;
use crate::util::stats::{bootstrap_ci, mean, wilcoxon_signed_rank};
use serde::{Deserialize, Serialize};

/// Version of the run records and of the study configuration.
pub const STUDY_VERSION: u32 = 1;

/// The configuration of a study: what every run of it shares.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudySettings {
    /// [`STUDY_VERSION`].
    pub version: u32,
    /// The car.
    pub car: String,
    /// The track as given (`builtin` or a path) and a hash of its centre line.
    pub track: String,
    /// Content hash of the track.
    pub track_hash: String,
    /// The tiers.
    pub tiers: Vec<Tier>,
    /// The scenarios.
    pub scenarios: Vec<Scenario>,
    /// Seeds `1..=seeds` for the configurations with randomness.
    pub seeds: u64,
    /// The solver.
    pub solver: SolverKind,
    /// The QP backend.
    pub qp: QpKind,
    /// Measurement noise on every tier (Tier 2 has 0.05 by default).
    pub measurement_noise: Option<f64>,
    /// Which Governor (studies written before it existed: the paper's).
    #[serde(default = "paper_governor")]
    pub governor: crate::adaptation::governor::GovernorKind,
    /// The shift time is jittered uniformly by +- this, s, per seed.
    pub shift_jitter: f64,
    /// The library folder of each tier, as given (hashes of their `library.json` in
    /// `library_hashes`).
    pub libraries: Vec<(Tier, String)>,
    /// Content hash of each tier's library.
    pub library_hashes: Vec<(Tier, String)>,
    /// The shared scenario settings (v_ref, shift time, duration, warm-up).
    pub v_ref: f64,
    /// Shift time, s.
    pub shift_at: f64,
    /// Simulated time, s.
    pub duration: f64,
    /// The state estimator of every run: `auto` (the default: `joint` for the noisy tiers with
    /// the consistent Governor, else `none`), `none` (the paper's Tier 2), `ekf` or `joint` (left
    /// out of the configuration when `none`, so that earlier studies keep their hashes).
    #[serde(default = "no_estimator", skip_serializing_if = "is_no_estimator")]
    pub estimator: EstimatorChoice,
    /// What the controllers optimise: `track` (the paper's protocol; left out of the
    /// configuration, so that earlier studies keep their hashes) or `race` (every run races
    /// with the settings [`race`](Self::race) at [`RACE_HORIZON`] stages, the shift after the first
    /// lap; the table adds lap times, [`Table::race`]).
    ///
    /// [`RACE_HORIZON`]: crate::control::mpcc::RACE_HORIZON
    #[serde(default, skip_serializing_if = "is_track")]
    pub objective: Objective,
    /// The racing OCP's settings of every run (the race objective only: the car's defaults
    /// unless given). Recorded, so that a study folder made before a default changed is not
    /// resumed with the new one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub race: Option<crate::control::mpcc::MpccSettings>,
    /// The Governor's model-error floor
    /// ([`GovernorSettings::error_move`](crate::adaptation::governor::GovernorSettings::error_move);
    /// left out when off, as for the paper's Governor and the studies made before it, so that a
    /// folder made before it came is refused on resume instead of mixing runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_move: Option<f64>,
    /// The surprise that cuts the Governor's window
    /// ([`GovernorSettings::surprise`](crate::adaptation::governor::GovernorSettings::surprise);
    /// left out when off, as `error_move`; on noisy measurements the runs turn it off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surprise: Option<f64>,
    /// The tracking controllers' speed ([`crate::driver::speed`]): `fixed` (the paper's
    /// protocol, the default; left out of the configuration, so that earlier studies keep their
    /// hashes), `grip` (the reference speed as a ceiling under the grip each controller
    /// believes), or `auto` (`grip` with the consistent Governor).
    #[serde(default = "fixed_speed", skip_serializing_if = "is_fixed_speed")]
    pub speed: crate::driver::SpeedChoice,
    /// Euler steps per shooting stage of every run's NMPC
    /// ([`OcpSettings::substeps`](crate::control::ocp::OcpSettings::substeps)); left out at 1,
    /// the paper's, so that earlier studies keep their hashes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub substeps: Option<usize>,
}

fn fixed_speed() -> crate::driver::SpeedChoice {
    crate::driver::SpeedChoice::Fixed
}

fn is_fixed_speed(s: &crate::driver::SpeedChoice) -> bool {
    *s == crate::driver::SpeedChoice::Fixed
}

fn is_track(o: &Objective) -> bool {
    *o == Objective::Track
}

fn no_estimator() -> EstimatorChoice {
    EstimatorChoice::None
}

fn is_no_estimator(e: &EstimatorChoice) -> bool {
    *e == EstimatorChoice::None
}

fn paper_governor() -> crate::adaptation::governor::GovernorKind {
    crate::adaptation::governor::GovernorKind::Paper
}

impl StudySettings {
    /// Checks the values; the error names the setting.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let v =
            |field: &str, value: String, expected: String| Err(crate::Error::setting(field, value, expected));
        if self.tiers.is_empty() {
            return v("study.tiers", "none".into(), "at least one tier".into());
        }
        if self.scenarios.is_empty() {
            return v("study.scenarios", "none".into(), "at least one scenario".into());
        }
        if self.seeds == 0 || self.seeds > 100_000 {
            return v("study.seeds", self.seeds.to_string(), "in 1..=100000".into());
        }
        if !(self.shift_jitter.is_finite() && self.shift_jitter >= 0.0 && self.shift_jitter < self.shift_at) {
            return v(
                "study.shift_jitter",
                self.shift_jitter.to_string(),
                format!("in [0, {}) s", self.shift_at),
            );
        }
        if let Some(s) = self.measurement_noise {
            if !(s.is_finite() && (0.0..=10.0).contains(&s)) {
                return v("study.measurement_noise", s.to_string(), "in [0, 10]".into());
            }
        }
        Ok(())
    }

    /// Whether runs of `tier` differ between seeds.
    pub fn random(&self, tier: Option<Tier>) -> bool {
        let noisy = match tier {
            Some(t) => t.noisy() || self.measurement_noise.is_some_and(|s| s > 0.0),
            None => false,
        };
        noisy || self.shift_jitter > 0.0
    }

    /// The seeds a configuration runs with.
    pub fn seeds_of(&self, tier: Option<Tier>) -> Vec<u64> {
        if self.random(tier) {
            (1..=self.seeds).collect()
        } else {
            vec![1]
        }
    }

    /// Every run of the study, in a fixed order: per scenario the physics and oracle references,
    /// then per tier and seed the adaptive and the frozen controller.
    pub fn plan(&self) -> Vec<RunKey> {
        let mut out = Vec::new();
        for &scenario in &self.scenarios {
            for controller in [ControllerKind::Physics, ControllerKind::Oracle] {
                out.push(RunKey { tier: None, scenario, controller, seed: 1 });
            }
            for &tier in &self.tiers {
                for seed in self.seeds_of(Some(tier)) {
                    for controller in [ControllerKind::Adaptive, ControllerKind::Frozen] {
                        out.push(RunKey { tier: Some(tier), scenario, controller, seed });
                    }
                }
            }
        }
        out
    }

    /// The first difference between two configurations, named (`None` if equal).
    pub fn difference(&self, other: &StudySettings) -> Option<String> {
        Self::difference_from_recorded(&serde_json::to_value(self).ok()?, other)
    }

    /// The first difference between a configuration as a `study.json` records it and `other`,
    /// named by its path (`race.shift_margin: missing vs 0.01`; `None` if equal). The recorded
    /// text is compared, not what it parses to: a setting the record lacks, at any depth, is a
    /// difference (parsed, it would take today's default silently).
    pub fn difference_from_recorded(recorded: &serde_json::Value, other: &StudySettings) -> Option<String> {
        json_difference(recorded, &serde_json::to_value(other).ok()?, "")
    }
}

/// The first field, at any depth, where `a` and `b` differ, over both sides' fields (a field only
/// one side has differs too): `path: a vs b`.
fn json_difference(a: &serde_json::Value, b: &serde_json::Value, path: &str) -> Option<String> {
    use serde_json::Value;
    let show = |v: Option<&Value>| v.map_or("missing".into(), |v| v.to_string());
    match (a, b) {
        (Value::Object(a), Value::Object(b)) => {
            a.keys().chain(b.keys().filter(|k| !a.contains_key(*k))).find_map(|k| {
                let at = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => json_difference(x, y, &at),
                    (x, y) => Some(format!("{at}: {} vs {}", show(x), show(y))),
                }
            })
        }
        _ if a == b => None,
        _ => Some(format!("{path}: {a} vs {b}")),
    }
}

/// One run of a study.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct RunKey {
    /// `None` for the physics and oracle references.
    pub tier: Option<Tier>,
    /// The scenario.
    pub scenario: Scenario,
    /// The controller.
    pub controller: ControllerKind,
    /// The noise seed.
    pub seed: u64,
}

impl RunKey {
    /// A stable name: `wet-3b-adaptive-s1`, `wet-ref-oracle-s1`.
    pub fn name(&self) -> String {
        format!(
            "{}-{}-{}-s{}",
            self.scenario.name(),
            self.tier.map_or("ref", Tier::name),
            self.controller.name(),
            self.seed
        )
    }

    /// FNV-1a hash of the study configuration and this key (the run file's name).
    pub fn hash(&self, settings: &StudySettings) -> String {
        let text = serde_json::to_string(&(settings, self)).expect("serialisable");
        crate::specialist::store::fnv_hex(text.as_bytes())
    }
}

/// The samples a figure needs (kept for the first seed only, every second sample).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Trace {
    /// One sample per control step.
    pub samples: Vec<Sample>,
    /// Blend weights per sample.
    pub weights: Vec<f64>,
    /// Weights per sample.
    pub n_weights: usize,
    /// The specialists' regimes, in weight order (records written before: empty).
    #[serde(default)]
    pub regimes: Vec<crate::vehicle::Regime>,
}

/// The stored result of one run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunRecord {
    /// [`STUDY_VERSION`].
    pub version: u32,
    /// Which run.
    pub key: RunKey,
    /// [`RunKey::hash`] of the study configuration and the key.
    pub hash: String,
    /// Its metrics.
    pub summary: Summary,
    /// Its samples (kept for the figures of seed 1).
    pub trace: Option<Trace>,
}

impl RunRecord {
    /// The run as [`Run`] (for figures), if it kept its trace.
    pub fn as_run(&self) -> Option<Run> {
        let t = self.trace.as_ref()?;
        Some(Run {
            samples: t.samples.clone(),
            weights: t.weights.clone(),
            n_weights: t.n_weights,
            summary: self.summary.clone(),
            regimes: t.regimes.clone(),
        })
    }
}

/// The scenario settings of a run.
pub fn scenario_settings(
    settings: &StudySettings,
    key: &RunKey,
    car: &crate::vehicle::CarParams,
    track: &Track,
) -> ScenarioSettings {
    let mut s = ScenarioSettings::defaults(car, track);
    s.scenario = key.scenario;
    s.controller = key.controller;
    s.tier = key.tier.unwrap_or(Tier::Ode);
    s.seed = key.seed;
    s.v_ref = settings.v_ref;
    s.shift_at = settings.shift_at;
    s.duration = settings.duration;
    if settings.shift_jitter > 0.0 {
        let mut rng = Rng::new(key.seed ^ 0x5b1f_7e11_0c3a_9d27);
        s.shift_at += settings.shift_jitter * (2.0 * rng.uniform() - 1.0);
    }
    s.noise = match (key.tier, settings.measurement_noise) {
        (None, _) => Some(NoiseSpec { sigma: 0.0, target: NoiseTarget::GovernorAndController }),
        (Some(_), Some(sigma)) => Some(NoiseSpec { sigma, target: NoiseTarget::GovernorAndController }),
        (Some(t), None) if t.noisy() => {
            Some(NoiseSpec { target: NoiseTarget::GovernorAndController, ..NoiseSpec::default() })
        }
        _ => None,
    };
    s.set_estimator(settings.estimator, settings.governor)
        .expect("the name and the noise checked by StudySettings::validate, the filters' defaults valid");
    use crate::driver::SpeedChoice;
    let grip = match settings.speed {
        SpeedChoice::Grip => true,
        SpeedChoice::Auto => settings.governor == crate::adaptation::governor::GovernorKind::Consistent,
        SpeedChoice::Fixed => false,
    };
    s.grip_speed = (grip && settings.objective == Objective::Track).then(crate::driver::GripSpeed::default);
    s
}

/// Runs one experiment of the study with the experiment of its tier (`experiment.set` the tier's
/// specialists; the references use any plant). Keeps the trace when `keep_trace`.
pub fn execute(
    settings: &StudySettings,
    experiment: &Experiment,
    track: &Track,
    key: &RunKey,
    keep_trace: bool,
) -> Result<RunRecord, crate::Error> {
    let s = scenario_settings(settings, key, &experiment.car, track);
    let initial =
        if key.controller.uses_ensemble() { Some(experiment.nominal_weights(&s, track)?) } else { None };
    let run = experiment.run(&s, track, initial.as_deref(), |_| {})?;
    // every second sample is enough for the figures (and halves the report)
    let trace = keep_trace.then(|| {
        let nw = run.n_weights;
        let keep = |k: &usize| k.is_multiple_of(2);
        Trace {
            samples: run
                .samples
                .iter()
                .enumerate()
                .filter(|(k, _)| keep(k))
                .map(|(_, s)| s.clone())
                .collect(),
            weights: (0..run.samples.len())
                .filter(keep)
                .flat_map(|k| run.weights[k * nw..(k + 1) * nw].to_vec())
                .collect(),
            regimes: run.regimes.clone(),
            n_weights: nw,
        }
    });
    Ok(RunRecord { version: STUDY_VERSION, key: *key, hash: key.hash(settings), summary: run.summary, trace })
}

/// The solver of a study.
pub fn solver_spec(settings: &StudySettings) -> SolverSpec {
    let race = match crate::vehicle::CarParams::by_name(&settings.car) {
        Ok(car) if settings.objective == Objective::Race => {
            Some(settings.race.clone().unwrap_or_else(|| crate::control::mpcc::MpccSettings::for_car(&car)))
        }
        _ => None,
    };
    SolverSpec { race, ..SolverSpec::new(settings.solver, settings.qp) }
}

/// The OCP settings of a study: the paper's, or the racing horizon.
pub fn ocp_settings(settings: &StudySettings) -> crate::control::ocp::OcpSettings {
    let mut ocp = crate::control::ocp::OcpSettings::default();
    if settings.objective == Objective::Race {
        ocp.horizon = crate::control::mpcc::RACE_HORIZON;
    }
    ocp.substeps = settings.substeps.unwrap_or(1);
    ocp
}

// ---- the table ---------------------------------------------------------------------------------

/// A mean with its 95% interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Mean.
    pub mean: f64,
    /// 95% bootstrap interval of the mean.
    pub ci95: [f64; 2],
    /// Values.
    pub n: usize,
}

impl Estimate {
    /// Mean and 95% bootstrap interval of `v` (1000 resamples, seeded).
    pub fn of(v: &[f64], seed: u64) -> Self {
        Estimate { mean: mean(v), ci95: bootstrap_ci(v, 1000, seed), n: v.len() }
    }
}

/// One row of the table: a scenario, a tier, a metric.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The scenario.
    pub scenario: Scenario,
    /// The tier.
    pub tier: Tier,
    /// `vx`, `vy` or `position`.
    pub metric: String,
    /// Tier 1 frozen pre-shift value of the metric, the degradation's base.
    pub pre_base: f64,
    /// Frozen post-shift value.
    pub post_frozen: Estimate,
    /// Adaptive post-shift value.
    pub post_adaptive: Estimate,
    /// The nominal scenario's post-shift-window values (no shift), when it is in the study.
    pub noshift_frozen: Option<Estimate>,
    /// Adaptive post-shift value in the no-shift scenario, if run.
    pub noshift_adaptive: Option<Estimate>,
    /// Degradation of the frozen controller, %.
    pub delta_frozen_pct: f64,
    /// Degradation of the adaptive controller, %.
    pub delta_adaptive_pct: f64,
    /// Mitigation: how much of the frozen degradation adaptation removes, %.
    pub mitigation_pct: f64,
    /// Wilcoxon signed-rank p-value of adaptive vs frozen (`null` when deterministic).
    pub p_value: Option<f64>,
    /// Matched-pairs rank-biserial correlation of adaptive - frozen (negative: adaptive lower).
    pub effect_size: Option<f64>,
}

/// A reference controller's post-shift RMSE in one scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// The scenario.
    pub scenario: Scenario,
    /// The controller.
    pub controller: ControllerKind,
    /// Post-shift RMSE of `vx - v_ref`, `vy` and position.
    pub post: [f64; 3],
    /// Steps off the track.
    pub off_track_steps: usize,
}

/// The analysed study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// [`STUDY_VERSION`].
    pub version: u32,
    /// The study's settings.
    pub settings: StudySettings,
    /// Runs analysed.
    pub runs: usize,
    /// One row per tier, scenario and metric.
    pub rows: Vec<Row>,
    /// The physics and oracle reference runs.
    pub references: Vec<Reference>,
    /// Per configuration, how many of its runs left the track or diverged.
    pub incidents: Vec<String>,
    /// Racing (`objective: race`): lap times and limits per scenario, tier and controller
    /// (empty, and left out, for the tracking objective).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub race: Vec<RaceRow>,
}

/// One configuration of a racing study, over its seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RaceRow {
    /// The scenario.
    pub scenario: Scenario,
    /// The tier (`None`: the physics and oracle references).
    pub tier: Option<Tier>,
    /// The controller.
    pub controller: ControllerKind,
    /// The distance from each border the racer kept, m (the oracle's is smaller by
    /// `shift_margin`; `null` in records made before it was kept).
    #[serde(default)]
    pub margin_m: Option<f64>,
    /// Mean time of the laps before the shift (the first from the standing start), s.
    pub lap_pre_s: Option<f64>,
    /// Mean time of the laps after the shift, s (`null`: none completed).
    pub lap_post_s: Option<f64>,
    /// Mean number of laps completed after the shift.
    pub laps_post: f64,
    /// Mean samples beyond the track's half-width.
    pub off_track_steps: f64,
    /// The deepest excursion beyond the half-width over the seeds, m.
    pub boundary_violation_max_m: f64,
    /// Mean share of the solves that used a slack.
    pub slack_share: f64,
    /// Runs that left the track or diverged, of `runs`.
    pub incidents: usize,
    /// Runs of the configuration.
    pub runs: usize,
}

/// The metrics of the table, in the order of [`super::study::Row`].
pub const METRICS: [&str; 3] = ["vx", "vy", "position"];

fn metric(s: &Summary, m: usize, post: bool) -> f64 {
    let w = if post { &s.post_shift } else { &s.pre_shift };
    [w.rmse.vx, w.rmse.vy, w.rmse.position][m]
}

/// Analyses the records of a study (any order; every planned run must be there).
pub fn analyse(settings: &StudySettings, records: &[RunRecord]) -> Result<Table, crate::Error> {
    let find = |k: &RunKey| records.iter().find(|r| r.key == *k);
    let mut missing = Vec::new();
    for k in settings.plan() {
        if find(&k).is_none() {
            missing.push(k.name());
        }
    }
    if !missing.is_empty() {
        return Err(crate::Error::Failed(format!(
            "{} of {} runs are missing (first: {}); run the study (or merge its shards) first",
            missing.len(),
            settings.plan().len(),
            missing[0]
        )));
    }
    let series = |tier: Tier, sc: Scenario, c: ControllerKind, m: usize, post: bool| -> Vec<f64> {
        settings
            .seeds_of(Some(tier))
            .iter()
            .filter_map(|&seed| find(&RunKey { tier: Some(tier), scenario: sc, controller: c, seed }))
            .map(|r| metric(&r.summary, m, post))
            .collect()
    };
    let mut rows = Vec::new();
    let shifted: Vec<Scenario> =
        settings.scenarios.iter().copied().filter(|s| *s != Scenario::Nominal).collect();
    let row_scenarios = if shifted.is_empty() { settings.scenarios.clone() } else { shifted };
    let has_nominal = settings.scenarios.contains(&Scenario::Nominal);
    let mut seed = 0u64;
    for &sc in &row_scenarios {
        for &tier in &settings.tiers {
            for (m, name) in METRICS.iter().enumerate() {
                seed += 1;
                let base_tier = if settings.tiers.contains(&Tier::Ode) { Tier::Ode } else { tier };
                let pre_base = mean(&series(base_tier, sc, ControllerKind::Frozen, m, false));
                let pf = series(tier, sc, ControllerKind::Frozen, m, true);
                let pa = series(tier, sc, ControllerKind::Adaptive, m, true);
                let (post_frozen, post_adaptive) =
                    (Estimate::of(&pf, 1000 + seed), Estimate::of(&pa, 2000 + seed));
                let delta = |post: f64| 100.0 * (post - pre_base) / pre_base.abs();
                let (df, da) = (delta(post_frozen.mean), delta(post_adaptive.mean));
                let noshift = |c| {
                    has_nominal
                        .then(|| Estimate::of(&series(tier, Scenario::Nominal, c, m, true), 3000 + seed))
                };
                let test = if settings.random(Some(tier)) {
                    let d: Vec<f64> = pa.iter().zip(&pf).map(|(a, f)| a - f).collect();
                    wilcoxon_signed_rank(&d)
                } else {
                    None
                };
                rows.push(Row {
                    scenario: sc,
                    tier,
                    metric: (*name).into(),
                    pre_base,
                    post_frozen,
                    post_adaptive,
                    noshift_frozen: noshift(ControllerKind::Frozen),
                    noshift_adaptive: noshift(ControllerKind::Adaptive),
                    delta_frozen_pct: df,
                    delta_adaptive_pct: da,
                    mitigation_pct: 100.0 * (df - da) / df.abs(),
                    p_value: test.map(|t| t.0),
                    effect_size: test.map(|t| t.1),
                });
            }
        }
    }
    let mut references = Vec::new();
    for &sc in &settings.scenarios {
        for c in [ControllerKind::Physics, ControllerKind::Oracle] {
            if let Some(r) = find(&RunKey { tier: None, scenario: sc, controller: c, seed: 1 }) {
                references.push(Reference {
                    scenario: sc,
                    controller: c,
                    post: [0, 1, 2].map(|m| metric(&r.summary, m, true)),
                    off_track_steps: r.summary.off_track_steps,
                });
            }
        }
    }
    // runs that did not complete, counted per configuration
    type Config = (Scenario, Option<Tier>, ControllerKind);
    let mut bad: std::collections::BTreeMap<Config, (usize, usize)> = Default::default();
    for r in settings.plan().iter().filter_map(&find) {
        let e = bad.entry((r.key.scenario, r.key.tier, r.key.controller)).or_default();
        e.1 += 1;
        if r.summary.verdict != crate::simulation::Verdict::Completed {
            e.0 += 1;
        }
    }
    let incidents = bad
        .iter()
        .filter(|(_, (n, _))| *n > 0)
        .map(|((sc, t, c), (n, of))| {
            let tier = t.map_or("reference".to_string(), |t| format!("tier {}", t.name()));
            format!("{} {tier} {}: {n} of {of} run(s) left the track or diverged", sc.name(), c.name())
        })
        .collect();
    let race = if settings.objective == Objective::Race { race_rows(settings, records) } else { Vec::new() };
    Ok(Table {
        version: STUDY_VERSION,
        settings: settings.clone(),
        runs: settings.plan().len(),
        rows,
        references,
        incidents,
        race,
    })
}

/// The racing rows of a study, one per configuration in the plan's order.
fn race_rows(settings: &StudySettings, records: &[RunRecord]) -> Vec<RaceRow> {
    let mut configs: Vec<(Scenario, Option<Tier>, ControllerKind)> = Vec::new();
    for k in settings.plan() {
        if !configs.contains(&(k.scenario, k.tier, k.controller)) {
            configs.push((k.scenario, k.tier, k.controller));
        }
    }
    let mean_of = |v: &[f64]| (!v.is_empty()).then(|| mean(v));
    configs
        .into_iter()
        .map(|(scenario, tier, controller)| {
            let runs: Vec<&Summary> = records
                .iter()
                .filter(|r| (r.key.scenario, r.key.tier, r.key.controller) == (scenario, tier, controller))
                .map(|r| &r.summary)
                .collect();
            let n = runs.len().max(1) as f64;
            let race = |s: &Summary| s.race.clone();
            let pre: Vec<f64> =
                runs.iter().filter_map(|s| race(s)).flat_map(|r| r.laps_pre_shift_s).collect();
            let post: Vec<f64> =
                runs.iter().filter_map(|s| race(s)).flat_map(|r| r.laps_post_shift_s).collect();
            RaceRow {
                scenario,
                tier,
                controller,
                margin_m: runs.iter().find_map(|s| race(s).and_then(|r| r.margin_m)),
                lap_pre_s: mean_of(&pre),
                lap_post_s: mean_of(&post),
                laps_post: post.len() as f64 / n,
                off_track_steps: runs.iter().map(|s| s.off_track_steps as f64).sum::<f64>() / n,
                boundary_violation_max_m: runs
                    .iter()
                    .filter_map(|s| s.boundary_violation_max_m)
                    .fold(0.0, f64::max),
                slack_share: runs
                    .iter()
                    .filter_map(|s| race(s).map(|r| r.slack_solves as f64 / s.steps.max(1) as f64))
                    .sum::<f64>()
                    / n,
                incidents: runs.iter().filter(|s| s.verdict != crate::simulation::Verdict::Completed).count(),
                runs: runs.len(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::stats::normal_sf;

    /// A setting recorded by one configuration and not the other is a difference, whichever side
    /// records it (a study folder made before a setting existed is refused on resume).
    #[test]
    fn a_setting_only_one_side_records_is_a_difference() {
        let old = StudySettings {
            version: STUDY_VERSION,
            car: "orca".into(),
            track: "builtin".into(),
            track_hash: "0".into(),
            tiers: vec![Tier::Hybrid],
            scenarios: vec![Scenario::Wet],
            seeds: 1,
            solver: SolverKind::Rti,
            qp: QpKind::Riccati,
            measurement_noise: None,
            governor: crate::adaptation::governor::GovernorKind::Consistent,
            shift_jitter: 0.0,
            libraries: vec![],
            library_hashes: vec![],
            v_ref: 1.0,
            shift_at: 10.0,
            duration: 20.0,
            estimator: EstimatorChoice::None,
            objective: Objective::Track,
            race: None,
            speed: crate::driver::SpeedChoice::Fixed,
            error_move: None,
            surprise: None,
            substeps: None,
        };
        let new = StudySettings { error_move: Some(0.1), ..old.clone() };
        let d = old.difference(&StudySettings { surprise: Some(0.1), ..old.clone() }).expect("a difference");
        assert!(d.starts_with("surprise: missing vs 0.1"), "{d}");
        assert_eq!(old.difference(&old.clone()), None);
        let d = old.difference(&new).expect("a difference");
        assert!(d.starts_with("error_move: missing vs 0.1"), "{d}");
        let d = new.difference(&old).expect("a difference");
        assert!(d.starts_with("error_move: 0.1 vs missing"), "{d}");
        // a nested setting a recorded study.json lacks differs too, though it parses to today's
        // default (`sqp_tol`, which came after the racing settings)
        let race = StudySettings {
            objective: Objective::Race,
            race: Some(crate::control::mpcc::MpccSettings::default()),
            ..old.clone()
        };
        let mut recorded = serde_json::to_value(&race).unwrap();
        recorded["race"].as_object_mut().unwrap().remove("sqp_tol");
        let parsed: StudySettings = serde_json::from_value(recorded.clone()).unwrap();
        assert_eq!(parsed.difference(&race), None, "parsed, the default fills it in");
        let d = StudySettings::difference_from_recorded(&recorded, &race).expect("a difference");
        assert_eq!(d, "race.sqp_tol: missing vs 0.01");
        recorded["race"].as_object_mut().unwrap().remove("shift_margin");
        let d = StudySettings::difference_from_recorded(&recorded, &race).expect("a difference");
        assert_eq!(d, "race.shift_margin: missing vs 0.01");
        let d = race.difference(&StudySettings {
            race: Some(crate::control::mpcc::MpccSettings { margin: 0.04, ..Default::default() }),
            ..race.clone()
        });
        assert_eq!(d.as_deref(), Some("race.margin: 0.05 vs 0.04"));
        assert_eq!(
            StudySettings::difference_from_recorded(&serde_json::to_value(&race).unwrap(), &race),
            None
        );
    }

    #[test]
    fn bootstrap_interval_matches_a_direct_computation() {
        let v = [1.0, 2.0, 4.0, 8.0, 16.0];
        let ci = bootstrap_ci(&v, 1000, 42);
        // the same resamples drawn directly
        let mut rng = Rng::new(42);
        let mut means: Vec<f64> = (0..1000)
            .map(|_| {
                let mut s = 0.0;
                for _ in 0..5 {
                    s += v[((rng.uniform() * 5.0) as usize).min(4)];
                }
                s / 5.0
            })
            .collect();
        means.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let h = 999.0 * p;
            let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
            means[lo] + (h - lo as f64) * (means[hi] - means[lo])
        };
        assert_eq!(ci, [q(0.025), q(0.975)]);
        // and it brackets the mean, inside the sample's range
        assert!(ci[0] < 6.2 && 6.2 < ci[1] && ci[0] >= 1.0 && ci[1] <= 16.0, "{ci:?}");
        assert_eq!(bootstrap_ci(&[3.0], 1000, 1), [3.0, 3.0]);
    }

    #[test]
    fn wilcoxon_matches_known_values() {
        // all 10 differences positive, distinct: W+ = 55, z = (55 - 27.5 - 0.5) / sqrt(96.25)
        let d: Vec<f64> = (1..=10).map(f64::from).collect();
        let (p, r) = wilcoxon_signed_rank(&d).unwrap();
        let z: f64 = 27.0 / 96.25f64.sqrt();
        assert!((p - 2.0 * normal_sf(z)).abs() < 1e-15);
        assert!((p - 0.005922).abs() < 2e-5, "p = {p}"); // scipy: wilcoxon(..., method='approx', correction=True)
        assert_eq!(r, 1.0);
        // symmetric differences: no evidence
        let (p, r) = wilcoxon_signed_rank(&[-3.0, -2.0, -1.0, 1.0, 2.0, 3.0]).unwrap();
        assert!(p > 0.9 && r == 0.0, "{p} {r}");
        assert!(wilcoxon_signed_rank(&[0.0, 0.0]).is_none());
        // the normal tail against known values
        assert!((normal_sf(1.959964) - 0.025).abs() < 1e-7);
        assert!((normal_sf(0.0) - 0.5).abs() < 1e-7);
    }
}
