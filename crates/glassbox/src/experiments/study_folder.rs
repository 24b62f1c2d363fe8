//! A study as a folder on disk: resumable, parallel execution of a [`StudySettings`] plan, the
//! part of `glassbox study` that the CLI and the Python package share.
//!
//! Files of a study folder (docs/study.md):
//! * `study.json`: the configuration; opening a folder with another configuration is refused,
//!   naming the difference;
//! * `runs/<name>-<hash>.json`: one finished run each, written atomically, keyed by the hash of
//!   the configuration and the run; a rerun skips them, and a file that does not parse or does
//!   not match is reported ([`Pending::corrupted`]) and rerun;
//! * `table.json`: the analysis ([`StudyFolder::analyse`]); no wall-clock value in it, so it is
//!   the same bytes whatever the number of jobs;
//! * `timing.json`: wall time, runs run and skipped, jobs;
//! * `runs/<name>-<hash>.lock`: while a run is under way, its claim (an advisory lock the kernel
//!   drops when its process ends), so that two processes on one folder never run it twice.
//!
//! The CLI adds `table.md` and `report.html` (its renderers).

use crate::control::factory::{QpKind, SolverKind};
use crate::driver::EstimatorChoice;
use crate::experiments::scenario::{run_times, Experiment, Scenario, ScenarioSettings};
use crate::experiments::study::{self, RunKey, RunRecord, StudySettings, Table, STUDY_VERSION};
use crate::specialist::tier::{self, Tier};
use crate::track::Track;
use crate::util::fs::write_atomic;
use crate::vehicle::CarParams;
use crate::Error;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// A study as a user describes it, by the names and defaults of `glassbox study`'s flags
/// (`--tiers 1,3b` is `tiers: ["1", "3b"]`). [`StudySpec::settings`] resolves it into the
/// [`StudySettings`] every run shares.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StudySpec {
    /// `orca` or `f1tenth`.
    pub car: String,
    /// `builtin`, or a track folder or file.
    pub track: String,
    /// The tiers.
    pub tiers: Vec<Tier>,
    /// The scenarios.
    pub scenarios: Vec<Scenario>,
    /// Seeds `1..=seeds` of the configurations with randomness.
    pub seeds: u64,
    /// `rti` or `sqp`.
    pub solver: SolverKind,
    /// `riccati`, `condensed`, `active-set` or `clarabel`.
    pub qp: QpKind,
    /// Measurement noise on every tier (off by default; Tier 2 has its own).
    pub measurement_noise: Option<f64>,
    /// The Governor: `consistent` or `paper`.
    pub governor: crate::adaptation::governor::GovernorKind,
    /// `auto`, `none`, `ekf` or `joint`.
    pub estimator: EstimatorChoice,
    /// The tracking controllers' speed: `fixed` (the default, the paper's protocol), `grip` or
    /// `auto` ([`StudySettings::speed`]).
    pub speed: crate::driver::SpeedChoice,
    /// Jitter of the shift time, +- s, per seed.
    pub shift_jitter: f64,
    /// Hybrid library (tiers 1, 2 take its regimes; 3b its MLPs); `None`:
    /// [`tier::default_library_dir_for`] (the racing library with the race objective, where shipped).
    pub library_hybrid: Option<PathBuf>,
    /// Adam library of tier 3a; `None`: [`tier::default_library_dir_for`].
    pub library_adam: Option<PathBuf>,
    /// Time of the shift, s; `None`: one lap at v_ref.
    pub shift_at: Option<f64>,
    /// Simulated time per run, s; `None`: two laps at v_ref.
    pub duration: Option<f64>,
    /// `track` (the paper's protocol) or `race` ([`StudySettings::objective`]).
    pub objective: crate::control::mpcc::Objective,
    /// The racing OCP's settings (the race objective only); `None`: the car's defaults
    /// ([`MpccSettings::for_car`](crate::control::mpcc::MpccSettings::for_car)).
    pub race: Option<crate::control::mpcc::MpccSettings>,
    /// Euler steps per shooting stage ([`StudySettings::substeps`]); `None`: 1.
    pub substeps: Option<usize>,
}

impl Default for StudySpec {
    fn default() -> Self {
        StudySpec {
            car: "orca".into(),
            track: "builtin".into(),
            tiers: tier::TIERS.to_vec(),
            scenarios: vec![Scenario::Wet, Scenario::Fleet, Scenario::Nominal],
            seeds: 100,
            solver: SolverKind::Rti,
            qp: QpKind::Riccati,
            measurement_noise: None,
            governor: Default::default(),
            estimator: EstimatorChoice::Auto,
            speed: crate::driver::SpeedChoice::Fixed,
            shift_jitter: 0.0,
            library_hybrid: None,
            library_adam: None,
            shift_at: None,
            duration: None,
            objective: Default::default(),
            race: None,
            substeps: None,
        }
    }
}

/// The track of a study: loaded, and scaled by the car's [`CarParams::track_scale`].
pub fn load_track(car: &CarParams, source: &str) -> Result<Track, Error> {
    Track::load_for(source, car, None)
}

/// Content hash of a track's centre line (the configuration records it).
pub fn track_hash(t: &Track) -> String {
    let text: String = t.points().iter().map(|p| format!("{:.17e},{:.17e};", p[0], p[1])).collect();
    crate::specialist::store::fnv_hex(text.as_bytes())
}

fn hash_file(path: &Path) -> Result<String, Error> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    Ok(crate::specialist::store::fnv_hex(&bytes))
}

impl StudySpec {
    /// Checks everything before any work and resolves the configuration: the track loaded and
    /// hashed, each tier's library folder and the hash of its `library.json`, the shift time and
    /// duration. Errors name the field.
    pub fn settings(&self) -> Result<(StudySettings, Track), Error> {
        let car = CarParams::by_name(&self.car)?;
        if !self.solver.native() {
            return Err(Error::setting("study.solver", self.solver.name(), "sqp or rti"));
        }
        let track = load_track(&car, &self.track)?;
        let racing = self.objective == crate::control::mpcc::Objective::Race;
        let race = match (&self.race, racing) {
            (Some(_), false) => {
                return Err(Error::setting(
                    "study.race",
                    "settings",
                    "none with the track objective (study.objective: race)",
                ))
            }
            (given, true) => {
                let race = given.clone().unwrap_or_else(|| crate::control::mpcc::MpccSettings::for_car(&car));
                race.validate(&track)?;
                Some(race)
            }
            (None, false) => None,
        };
        if racing && self.speed == crate::driver::SpeedChoice::Grip {
            return Err(crate::Error::setting(
                "study.speed",
                "grip",
                "fixed or auto when racing (the MPCC's friction limit sets its speed)",
            ));
        }
        let defaults = ScenarioSettings::defaults(&car, &track);
        let mut libraries = Vec::new();
        let mut library_hashes = Vec::new();
        for &t in &self.tiers {
            let given = if t == Tier::Adam { &self.library_adam } else { &self.library_hybrid };
            let dir = given.clone().unwrap_or_else(|| tier::default_library_dir_for(&car.name, t, racing));
            library_hashes.push((t, hash_file(&dir.join("library.json"))?));
            libraries.push((t, dir.display().to_string()));
        }
        let (shift_at, duration) =
            run_times(&track, defaults.v_ref, defaults.settle_s, self.shift_at, self.duration);
        // the Governor's settings the study records (its defaults for the kind)
        let governor = crate::adaptation::governor::GovernorSettings::of(self.governor, [1.0; 3]);
        let settings = StudySettings {
            version: STUDY_VERSION,
            car: car.name.clone(),
            track: self.track.clone(),
            track_hash: track_hash(&track),
            tiers: self.tiers.clone(),
            scenarios: self.scenarios.clone(),
            seeds: self.seeds,
            solver: self.solver,
            qp: self.qp,
            measurement_noise: self.measurement_noise,
            governor: self.governor,
            shift_jitter: self.shift_jitter,
            libraries,
            library_hashes,
            v_ref: defaults.v_ref,
            shift_at,
            duration,
            estimator: self.estimator,
            speed: self.speed,
            objective: self.objective,
            race,
            error_move: Some(governor.error_move).filter(|d| *d > 0.0),
            surprise: Some(governor.surprise).filter(|t| *t > 0.0),
            substeps: self.substeps.filter(|m| *m != 1),
        };
        settings.validate()?;
        study::ocp_settings(&settings).validate()?;
        // the scenario settings' own checks (duration, shift inside the run)
        let mut probe = defaults;
        probe.shift_at = settings.shift_at;
        probe.duration = settings.duration;
        probe.validate()?;
        for sc in &settings.scenarios {
            sc.condition().check_on(track.length())?;
        }
        Ok((settings, track))
    }
}

/// What is left to run of a folder's plan.
#[derive(Clone, Debug)]
pub struct Pending {
    /// Runs in the whole plan.
    pub planned: usize,
    /// Runs of this shard (all of them without one).
    pub mine: usize,
    /// The runs to run, in plan order.
    pub todo: Vec<RunKey>,
    /// Run files that are there but invalid (path and why); they are in `todo`.
    pub corrupted: Vec<(PathBuf, String)>,
}

impl Pending {
    /// Runs already done.
    pub fn skipped(&self) -> usize {
        self.mine - self.todo.len()
    }
}

/// A study folder: its configuration and its runs.
#[derive(Clone, Debug)]
pub struct StudyFolder {
    dir: PathBuf,
    settings: StudySettings,
}

impl StudyFolder {
    /// Opens `dir` for `settings`: writes `study.json`, or checks that the one there is the same
    /// configuration (the error names the first difference).
    pub fn create(dir: &Path, settings: &StudySettings) -> Result<Self, Error> {
        crate::util::fs::writable_dir(dir)?;
        std::fs::create_dir_all(dir.join("runs")).map_err(|e| Error::io(dir.join("runs"), e))?;
        let path = dir.join("study.json");
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let (_, recorded) = Self::parse_settings(&path, &text)?;
                if let Some(d) = StudySettings::difference_from_recorded(&recorded, settings) {
                    return Err(Error::invalid(
                        &path,
                        format!("holds a study of another configuration ({d}); use another folder"),
                    ));
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let text = serde_json::to_string_pretty(settings).expect("serialisable");
                write_atomic(&path, text.as_bytes())?;
            }
            Err(e) => return Err(Error::io(&path, e)),
        }
        Ok(StudyFolder { dir: dir.to_path_buf(), settings: settings.clone() })
    }

    /// Opens an existing study folder (its `study.json`).
    pub fn open(dir: &Path) -> Result<Self, Error> {
        let path = dir.join("study.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        Ok(StudyFolder { dir: dir.to_path_buf(), settings: Self::parse_settings(&path, &text)?.0 })
    }

    /// A `study.json`'s configuration, and its text as recorded (to compare at any depth,
    /// [`StudySettings::difference_from_recorded`]).
    fn parse_settings(path: &Path, text: &str) -> Result<(StudySettings, serde_json::Value), Error> {
        let bad = |e: serde_json::Error| Error::invalid(path, format!("not a study configuration: {e}"));
        // the text twice (a small file): the configuration's errors keep their line and column
        Ok((serde_json::from_str(text).map_err(bad)?, serde_json::from_str(text).map_err(bad)?))
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The configuration.
    pub fn settings(&self) -> &StudySettings {
        &self.settings
    }

    /// The file of one run.
    pub fn run_path(&self, key: &RunKey) -> PathBuf {
        self.dir.join("runs").join(format!("{}-{}.json", key.name(), key.hash(&self.settings)))
    }

    /// A stored run, if it is there and valid: `Ok(None)` missing, `Err(why)` corrupted.
    pub fn read_run(&self, key: &RunKey) -> Result<Option<RunRecord>, String> {
        let text = match std::fs::read_to_string(self.run_path(key)) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e.to_string()),
        };
        let r: RunRecord = serde_json::from_str(&text).map_err(|e| format!("not a run record: {e}"))?;
        if r.version != STUDY_VERSION || r.key != *key || r.hash != key.hash(&self.settings) {
            return Err("its key, hash or version does not match this study".into());
        }
        Ok(Some(r))
    }

    /// Writes one run's record (atomically).
    pub fn write_run(&self, record: &RunRecord) -> Result<(), Error> {
        let text = serde_json::to_string(record).expect("serialisable");
        write_atomic(&self.run_path(&record.key), text.as_bytes())
    }

    /// What is left to run: of the plan, the runs of `shard` (`(i, n)`: every n-th run from the
    /// i-th, 1-based; `None`: all) whose file is missing or invalid.
    pub fn pending(&self, shard: Option<(usize, usize)>) -> Result<Pending, Error> {
        if let Some((i, n)) = shard {
            if n == 0 || i == 0 || i > n {
                return Err(Error::setting("study.shard", format!("{i}/{n}"), "I/N with 1 <= I <= N"));
            }
        }
        let plan = self.settings.plan();
        let mine: Vec<RunKey> = plan
            .iter()
            .enumerate()
            .filter(|(i, _)| shard.is_none_or(|(k, n)| i % n == k - 1))
            .map(|(_, k)| *k)
            .collect();
        let mut todo = Vec::new();
        let mut corrupted = Vec::new();
        for key in &mine {
            match self.read_run(key) {
                Ok(Some(_)) => {}
                Ok(None) => todo.push(*key),
                Err(why) => {
                    corrupted.push((self.run_path(key), why));
                    todo.push(*key);
                }
            }
        }
        Ok(Pending { planned: plan.len(), mine: mine.len(), todo, corrupted })
    }

    /// The claim file of one run ([`StudyFolder::run`]).
    fn claim_path(&self, key: &RunKey) -> PathBuf {
        self.dir.join("runs").join(format!("{}-{}.lock", key.name(), key.hash(&self.settings)))
    }

    /// The open claim file of one run, created if missing.
    fn claim_file(&self, key: &RunKey) -> Result<(PathBuf, std::fs::File), Error> {
        let path = self.claim_path(key);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        Ok((path, file))
    }

    /// Claims one run for this process without waiting: an exclusive advisory lock on its claim
    /// file; `Ok(None)` while another process holds it. The kernel releases the lock when its
    /// holder exits, killed or not, so a cancelled run leaves no claim that blocks the next.
    fn try_claim(&self, key: &RunKey) -> Result<Option<std::fs::File>, Error> {
        let (path, file) = self.claim_file(key)?;
        match file.try_lock() {
            Ok(()) => Ok(Some(file)),
            Err(std::fs::TryLockError::WouldBlock) => Ok(None),
            Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&path, e)),
        }
    }

    /// Claims one run, waiting while another process holds it ([`StudyFolder::try_claim`]).
    fn claim(&self, key: &RunKey) -> Result<std::fs::File, Error> {
        let (path, file) = self.claim_file(key)?;
        file.lock().map_err(|e| Error::io(&path, e))?;
        Ok(file)
    }

    /// Runs `todo` on `jobs` threads (results do not depend on it), writing each record as it
    /// finishes; `on_done` is called after each run (from the worker threads). Every run is
    /// attempted; the error lists how many failed and the first, named.
    ///
    /// Several processes may run the same folder at once (two identical studies, or shards that
    /// overlap): each run is claimed first (an advisory lock on its `.lock` file, which the
    /// kernel drops when its process ends) and its record looked for again under the claim, so
    /// every run is done once. Runs another process holds are left to it while there are others
    /// to do, then waited for (and done here if it died before writing them). Returns how many runs this process ran; the rest were another's.
    pub fn run(
        &self,
        todo: &[RunKey],
        jobs: usize,
        on_done: impl Fn(&RunKey) + Sync,
    ) -> Result<usize, Error> {
        if jobs == 0 || jobs > 1024 {
            return Err(Error::setting("study.jobs", jobs, "in 1..=1024"));
        }
        let experiments = Experiments::build(&self.settings)?;
        let track = load_track(&experiments.car, &self.settings.track)?;
        let next = AtomicUsize::new(0);
        let ran = AtomicUsize::new(0);
        let errors: Mutex<Vec<String>> = Mutex::new(Vec::new());
        let held: Mutex<Vec<RunKey>> = Mutex::new(Vec::new());
        let first_seed = 1;
        // one run under its claim: skipped when another process wrote it meanwhile
        let attempt = |key: &RunKey, claim: std::fs::File| -> Result<(), Error> {
            let result = match self.read_run(key) {
                Ok(Some(_)) => Ok(()),
                _ => {
                    let experiment = match key.tier {
                        Some(t) => &experiments.tiers[&t],
                        None => &experiments.reference,
                    };
                    ran.fetch_add(1, Ordering::Relaxed);
                    study::execute(&self.settings, experiment, &track, key, key.seed == first_seed)
                        .and_then(|r| self.write_run(&r))
                }
            };
            if result.is_ok() {
                // the record is there: the claim file goes (a process that opened it before
                // finds the record under it and skips)
                let _ = std::fs::remove_file(self.claim_path(key));
            }
            drop(claim);
            result
        };
        let finish = |key: &RunKey, result: Result<(), Error>| {
            if let Err(e) = result {
                errors.lock().expect("no panics while holding it").push(format!("{}: {e}", key.name()));
            }
            on_done(key);
        };
        std::thread::scope(|scope| {
            for _ in 0..jobs.min(todo.len().max(1)) {
                scope.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(key) = todo.get(i) else { break };
                        match self.try_claim(key) {
                            Ok(Some(claim)) => finish(key, attempt(key, claim)),
                            Ok(None) => held.lock().expect("no panics while holding it").push(*key),
                            Err(e) => finish(key, Err(e)),
                        }
                    }
                    // what other processes hold: wait for each, then run it if they did not
                    loop {
                        let Some(key) = held.lock().expect("no panics while holding it").pop() else { break };
                        finish(&key, self.claim(&key).and_then(|claim| attempt(&key, claim)));
                    }
                });
            }
        });
        let errors = errors.into_inner().expect("threads joined");
        match errors.first() {
            None => Ok(ran.into_inner()),
            Some(first) => Err(Error::Failed(format!("{} runs failed; first: {first}", errors.len()))),
        }
    }

    /// Every stored run of the plan (missing ones left out); a corrupted one is an error naming
    /// its file.
    pub fn records(&self) -> Result<Vec<RunRecord>, Error> {
        let mut records = Vec::new();
        for key in self.settings.plan() {
            match self.read_run(&key) {
                Ok(Some(r)) => records.push(r),
                Ok(None) => {}
                Err(why) => {
                    return Err(Error::invalid(
                        self.run_path(&key),
                        format!("{why}; rerun the study to redo it"),
                    ))
                }
            }
        }
        Ok(records)
    }

    /// Analyses the stored runs ([`study::analyse`]) and writes `table.json`; returns the table
    /// and the records it was made from.
    pub fn analyse(&self) -> Result<(Table, Vec<RunRecord>), Error> {
        let records = self.records()?;
        let table = study::analyse(&self.settings, &records)?;
        let text = serde_json::to_string_pretty(&table).expect("serialisable");
        write_atomic(&self.dir.join("table.json"), text.as_bytes())?;
        Ok((table, records))
    }

    /// Writes `timing.json`: the wall time, runs run and skipped, jobs and shard.
    pub fn write_timing(
        &self,
        wall_s: f64,
        pending: &Pending,
        jobs: usize,
        shard: Option<&str>,
    ) -> Result<(), Error> {
        let timing = serde_json::json!({
            "wall_s": wall_s,
            "runs_run": pending.todo.len(),
            "runs_skipped": pending.skipped(),
            "jobs": jobs,
            "shard": shard,
        });
        write_atomic(
            &self.dir.join("timing.json"),
            serde_json::to_string_pretty(&timing).expect("json").as_bytes(),
        )
    }
}

/// The experiments of a study: one per tier (its specialists), and one for the references.
struct Experiments {
    car: CarParams,
    tiers: BTreeMap<Tier, Experiment>,
    reference: Experiment,
}

impl Experiments {
    fn build(settings: &StudySettings) -> Result<Self, Error> {
        let car = CarParams::by_name(&settings.car)?;
        let spec = study::solver_spec(settings);
        let mut tiers = BTreeMap::new();
        for (t, dir) in &settings.libraries {
            let set = tier::load_tier(&car, *t, Path::new(dir))?;
            let mut e =
                Experiment::with_ocp(car.clone(), Some(set), spec.clone(), study::ocp_settings(settings))?;
            e.governor =
                crate::adaptation::governor::GovernorSettings::of(settings.governor, e.governor.scales);
            e.governor.error_move = settings.error_move.unwrap_or(0.0);
            e.governor.surprise = settings.surprise.unwrap_or(0.0);
            tiers.insert(*t, e);
        }
        let reference = Experiment::with_ocp(car.clone(), None, spec, study::ocp_settings(settings))?;
        Ok(Experiments { car, tiers, reference })
    }
}
