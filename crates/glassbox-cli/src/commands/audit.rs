//! `glassbox audit`: which specialist made which entry of the Jacobian (docs/audit.md).

use crate::args::user_error;
use crate::{print_json, write_file, CmdResult};
use glassbox::audit::{check_weights, Auditor};
use glassbox::control::ocp::EnsembleGraph;
use glassbox::specialist::tier::{self, Tier};
use glassbox::vehicle::{CarParams, NU, NX, NZ};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Specialist library (with --z, or --graph; with --run it replaces the run's recorded one).
    #[arg(long)]
    library: Option<PathBuf>,
    /// Tier of the library's specialists: 1 (exact models at its regimes), 3a or 3b (its MLPs;
    /// default: by the library's protocol).
    #[arg(long)]
    tier: Option<String>,
    /// The car (default: the library's).
    #[arg(long)]
    car: Option<String>,
    /// The point `vx,vy,omega,D,delta`.
    #[arg(long, allow_hyphen_values = true)]
    z: Option<String>,
    /// Blend weights `w0,..,w7` (default: uniform); must lie on the simplex.
    #[arg(long)]
    weights: Option<String>,
    /// Divide weights that do not sum to 1 by their sum instead of refusing them.
    #[arg(long)]
    normalize: bool,
    /// A closed-loop run folder written by `glassbox simulate` (with --step).
    #[arg(long)]
    run: Option<PathBuf>,
    /// Sample index of the run (0-based).
    #[arg(long)]
    step: Option<usize>,
    /// Which run of the folder (`adaptive` or `frozen` in a demo folder; default: the only one).
    #[arg(long)]
    name: Option<String>,
    /// Per-scope statistics of the ensemble stage graph and its Jacobian's sparsity pattern.
    #[arg(long)]
    graph: bool,
    /// With --graph: write the stage graph as versioned JSON (`.json`) or Graphviz (`.dot`).
    #[arg(long)]
    export: Option<PathBuf>,
    /// Print JSON (the only output format).
    #[arg(long)]
    json: bool,
}

fn parse_floats(text: &str, what: &str) -> Result<Vec<f64>, String> {
    text.split(',')
        .enumerate()
        .map(|(i, s)| {
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{what}: entry {i} `{}` is not a finite number", s.trim()))
        })
        .collect()
}

/// The library's specialists for `tier` (default: by its protocol) and its car.
fn load(
    dir: &Path,
    tier: Option<&str>,
    car: Option<&str>,
) -> Result<(CarParams, tier::SpecialistSet), String> {
    let path = dir.join("library.json");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("--library: {}: {e}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format!("--library: {}: not valid JSON: {e}", path.display()))?;
    let car_name = car
        .map(str::to_string)
        .or_else(|| v["car"].as_str().map(str::to_string))
        .unwrap_or_else(|| "orca".into());
    let car = CarParams::by_name(&car_name).map_err(crate::args::user_error)?;
    let tier = match tier {
        Some(t) => Tier::parse(t).map_err(|e| format!("--tier: {}", user_error(e)))?,
        None if v["protocol"] == "adam" => Tier::Adam,
        None => Tier::Hybrid,
    };
    let set = tier::load_tier(&car, tier, dir).map_err(|e| format!("--library: {e}"))?;
    Ok((car, set))
}

/// Options that would do nothing in the combination given, refused by name.
fn check_combination(a: &Args) -> CmdResult {
    let idle = |flag: &str, why: &str| Err(format!("{flag}: {why}; leave it out"));
    if a.export.is_some() && !a.graph {
        return idle("--export", "writes the stage graph, only with --graph");
    }
    if a.graph && (a.z.is_some() || a.weights.is_some()) {
        let flag = if a.z.is_some() { "--z" } else { "--weights" };
        return idle(flag, "a point of the audit at a state, not of --graph (the whole stage graph)");
    }
    if let Some(t) = &a.tier {
        if !matches!(t.as_str(), "1" | "3a" | "3b") {
            return Err(format!(
                "--tier `{t}`: the audit evaluates tiers 1, 3a or 3b (tier 2 is tier 1 on noisy measurements: the same specialists)"
            ));
        }
    }
    if a.run.is_some() && (a.z.is_some() || a.weights.is_some() || a.graph || a.tier.is_some()) {
        return idle(
            "--z, --weights, --graph, --tier",
            "--run audits a recorded sample at its own point and weights",
        );
    }
    if a.normalize && a.weights.is_none() {
        return idle("--normalize", "only with --weights");
    }
    Ok(())
}

pub fn run(a: Args) -> CmdResult {
    check_combination(&a)?;
    if let Some(run) = &a.run {
        return audit_run(run, a.name.as_deref(), a.step, a.library.as_deref());
    }
    let dir = a
        .library
        .as_deref()
        .ok_or("audit needs --library DIR (with --z or --graph) or --run DIR --step K")?;
    let (car, set) = load(dir, a.tier.as_deref(), a.car.as_deref())?;
    let n = set.specialists.len();
    if a.graph {
        return audit_graph(car, &set, a.export.as_deref());
    }
    let z = a.z.as_deref().ok_or("audit --library needs --z vx,vy,omega,D,delta (or --graph)")?;
    let z = parse_floats(z, "--z")?;
    if z.len() != NZ {
        return Err(format!("--z: {} values, expected 5 (vx,vy,omega,D,delta)", z.len()));
    }
    let z: [f64; NZ] = std::array::from_fn(|i| z[i]);
    let (w, normalised) = match &a.weights {
        Some(t) => check_weights(&parse_floats(t, "--weights")?, n, a.normalize).map_err(user_error)?,
        None => (vec![1.0 / n as f64; n], false),
    };
    if normalised {
        eprintln!("note: --weights did not sum to 1 and were normalised");
    }
    // the specialists are trained on their operating box (the library's own: the tracking box,
    // or the racing envelope of a racing library): outside it the blend extrapolates
    let inside = set.operating_box.contains(&z, 0.0);
    if !inside {
        eprintln!(
            "warning: --z lies outside the specialists' operating box: their values there are extrapolations"
        );
    }
    let mut auditor = Auditor::new(car, &set.refs()).map_err(user_error)?;
    let audit = auditor.at(&z, &w);
    let mut out = serde_json::to_value(&audit).map_err(|e| e.to_string())?;
    out["weights_normalized"] = serde_json::json!(normalised);
    out["inside_operating_box"] = serde_json::json!(inside);
    out["library"] = serde_json::json!(set.library);
    out["regimes"] = serde_json::to_value(&set.regimes).map_err(|e| e.to_string())?;
    out["rows"] = serde_json::json!(["vx'", "vy'", "omega'"]);
    out["columns"] = serde_json::json!(["vx", "vy", "omega", "D", "delta"]);
    print_json(&out)
}

fn audit_run(dir: &Path, name: Option<&str>, step: Option<usize>, library: Option<&Path>) -> CmdResult {
    use glassbox::experiments::scenario::RunManifest;
    let step = step.ok_or("audit --run needs --step K")?;
    let manifest = RunManifest::load(dir)
        .map_err(|e| format!("--run: {} (written by glassbox simulate or demo)", user_error(e)))?;
    let entry = manifest.entry(name).map_err(|e| match e {
        e @ glassbox::Error::UnknownName { .. } => format!("--name: {e}"),
        e => user_error(e),
    })?;
    if !entry.spec.controller.uses_ensemble() {
        return Err(format!(
            "--run: run `{}` drove the {} controller: it has no specialist blend to audit",
            entry.name,
            entry.spec.controller.name()
        ));
    }
    let recorded = entry.spec.library.as_deref().ok_or("--run: run.json names no specialist library")?;
    // --library overrides the recorded one (e.g. a moved repository); say so when they differ
    let library = match library {
        Some(l) if l != recorded => {
            eprintln!("note: --library {} replaces the run's library {}", l.display(), recorded.display());
            l
        }
        _ => recorded,
    };
    let (car, set) = load(library, Some(entry.spec.tier.name()), Some(&entry.spec.car))?;
    let path = dir.join(&entry.samples);
    let (header, v, samples) = glassbox::simulation::record::read_row(&path, step).map_err(user_error)?;
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or(format!("--run: {} has no column `{name}`", path.display()))
    };

    let n = set.specialists.len();
    let mut w = Vec::with_capacity(n);
    for i in 0..n {
        w.push(v[col(&format!("w{i}"))?]);
    }
    let names = ["lin_x", "lin_y", "lin_psi", "lin_vx", "lin_vy", "lin_omega", "lin_D", "lin_delta"];
    let mut lin = [0.0; NX + NU];
    for (k, name) in names.iter().enumerate() {
        lin[k] = v[col(name)?];
    }
    if lin.iter().any(|x| !x.is_finite()) {
        return Err(format!("--step {step}: the solver recorded no linearisation point at this sample"));
    }
    let x: [f64; NX] = std::array::from_fn(|i| lin[i]);
    let u: [f64; NU] = [lin[NX], lin[NX + 1]];
    let mut auditor = Auditor::new(car, &set.refs()).map_err(user_error)?;
    let audit = auditor.at(&glassbox::vehicle::dynamic_input(&x, &u), &w);
    let stage = auditor.stage_jacobian(&x, &u, &w);
    // the largest contributions to the blend's Jacobian
    let mut top: Vec<(f64, usize, usize, usize)> = Vec::new();
    for (i, m) in audit.contributions.iter().enumerate() {
        for r in 0..3 {
            for c in 0..NZ {
                top.push((m[r][c].abs(), i, r, c));
            }
        }
    }
    top.sort_by(|a, b| b.0.total_cmp(&a.0));
    let rows = ["vx'", "vy'", "omega'"];
    let cols = ["vx", "vy", "omega", "D", "delta"];
    let largest: Vec<serde_json::Value> = top
        .iter()
        .take(10)
        .map(|&(_, i, r, c)| serde_json::json!({ "specialist": i, "entry": format!("d{}/d{}", rows[r], cols[c]), "contribution": audit.contributions[i][r][c], "of": audit.jacobian[r][c] }))
        .collect();
    let t = v[col("t")?];
    let mut out = serde_json::to_value(&audit).map_err(|e| e.to_string())?;
    out["run"] = serde_json::json!(dir.display().to_string());
    out["name"] = serde_json::json!(entry.name);
    out["step"] = serde_json::json!(step);
    out["samples"] = serde_json::json!(samples);
    out["t"] = serde_json::json!(t);
    out["stage_jacobian"] = serde_json::to_value(&stage).map_err(|e| e.to_string())?;
    // what the blend implies at this sample, against the plant (runs recorded before: absent)
    let value = |name: &str| col(name).ok().map(|c| v[c]);
    if let (Some(mu), Some(mass), Some(drag)) =
        (value("belief_mu"), value("belief_mass"), value("belief_drag"))
    {
        let (rmu, rmass, rdrag) = (value("true_mu"), value("true_mass"), value("true_drag"));
        out["implied_regime"] = serde_json::json!({
            "mu": mu, "mass": mass, "drag": drag, "grip_mu_over_mass": value("belief_grip"),
            "plant": { "mu": rmu, "mass": rmass, "drag": rdrag },
            "active_specialists": value("active"),
        });
    }
    out["largest_contributions"] = serde_json::json!(largest);
    // an extrapolated blend (the opt-in `--extrapolate`) leaves the specialists' hull: say so
    out["extrapolate"] = serde_json::json!(entry.spec.extrapolate);
    out["outside_hull"] = serde_json::json!(w.iter().any(|wi| *wi < 0.0));
    print_json(&out)
}

fn audit_graph(car: CarParams, set: &tier::SpecialistSet, export: Option<&Path>) -> CmdResult {
    let refs = set.refs();
    let n = refs.len();
    let g = sx::Graph::with_capacity(1 << 18);
    let eg = EnsembleGraph::build(&g, &refs, 0.02, 1);
    let stats = sx::export::stats(&g, &eg.next);
    let mut per_scope: std::collections::BTreeMap<String, usize> = Default::default();
    for (scope, k) in &stats.scopes {
        let top = scope.split('/').next().unwrap_or("").to_string();
        *per_scope.entry(if top.is_empty() { "(blend and kinematics)".into() } else { top }).or_default() +=
            k;
    }
    let mut xu = eg.x.clone();
    xu.extend_from_slice(&eg.u);
    let sparsity = g.jacobian_sparsity(&eg.next, &xu);
    let ocp =
        glassbox::control::ocp::Ocp::ensemble(car, &refs, glassbox::control::ocp::OcpSettings::default())
            .map_err(user_error)?;
    let st = ocp.stage.stats();
    // evaluation time share: the stage tape with every specialist, and with each one switched off
    let h = ocp.horizon();
    let xs: Vec<f64> = (0..=h).flat_map(|k| [0.05 * k as f64, 0.0, 0.1, 1.0, 0.05, 1.0]).collect();
    let us: Vec<f64> = (0..h).flat_map(|_| [0.3, 0.1]).collect();
    let mut ev = glassbox::control::ocp::StageEval::new(&ocp);
    let uniform = vec![1.0 / n as f64; n];
    ev.load(&xs, &us, &uniform, h);
    let all = glassbox::experiments::bench::time(200, || ev.eval(&ocp)).median_us;
    let mut shares = Vec::new();
    for i in 0..n {
        let mut w = uniform.clone();
        w[i] = 0.0;
        ev.load(&xs, &us, &w, h);
        let without = glassbox::experiments::bench::time(200, || ev.eval(&ocp)).median_us;
        shares.push(serde_json::json!({ "scope": format!("specialist[{i}]"), "nodes": per_scope.get(&format!("specialist[{i}]")), "tape_instructions_gated": st.gates.get(i).map(|g| g.1), "time_share": (all - without) / all }));
    }
    let mut exported = None;
    if let Some(path) = export {
        let text = match path.extension().and_then(|e| e.to_str()) {
            Some("json") => sx::export::to_json(&g, &eg.next),
            Some("dot") => sx::export::to_dot(&g, &eg.next),
            _ => return Err(format!("--export {}: the file must end in .json or .dot", path.display())),
        };
        write_file(path, &text)?;
        exported = Some(path.display().to_string());
    }
    let names: Vec<String> =
        eg.x.iter().chain(&eg.u).map(|s| g.symbol_name(*s).unwrap_or_default()).collect();
    print_json(&serde_json::json!({
        "library": set.library,
        "graph": { "nodes": stats.nodes, "depth": stats.depth, "symbols": stats.symbols, "constants": stats.constants, "ops": stats.ops },
        "content_hash": format!("{:016x}", sx::export::content_hash(&g, &eg.next)),
        "per_scope_nodes": per_scope,
        "stage_tape": { "instructions": st.instructions, "registers": st.registers, "lane_call_us": all },
        "specialists": shares,
        "stage_jacobian_sparsity": { "rows": sparsity.nrow, "columns": names, "nonzeros": sparsity.nnz(), "density": sparsity.density(), "pattern": sparsity.triplets() },
        "exported": exported,
    }))
}
