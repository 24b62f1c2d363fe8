//! What the command line shares between subcommands: the table that maps the library's setting
//! names to this tool's flags, and the conversion of library errors into messages that name the
//! flag the user typed.

/// The library's name of a setting (`glassbox::Error::Setting::field`) and the flag that sets it.
/// A field not in the table is shown as the library names it.
pub const FLAGS: &[(&str, &str)] = &[
    ("experiment.integrator", "--integrator"),
    ("experiment.solver", "--solver"),
    ("experiment.race", "--race-config"),
    ("experiment.track", "--track"),
    ("experiment.track_scale", "--track-scale"),
    ("experiment.track_width", "--track-width"),
    ("track.width", "--track-width"),
    ("experiment.latency", "--latency"),
    ("experiment.delay_compensation", "--delay-compensation"),
    ("experiment.deadline_ms", "--deadline-ms"),
    ("experiment.advanced_step", "--advanced-step"),
    ("experiment.estimator", "--estimator"),
    ("experiment.governor_input", "--governor-input"),
    ("audit.step", "--step"),
    ("audit.run_name", "--name"),
    ("scenario.duration", "--duration"),
    ("scenario.shift_at", "--shift-at"),
    ("scenario.v_ref", "--v-ref"),
    ("scenario.noise.sigma", "--noise-sigma"),
    ("faults", "--faults"),
    ("faults.specialist_nan", "--faults specialist-nan"),
    ("governor.rho", "--rho"),
    ("governor.support", "--support"),
    ("governor.threshold", "--threshold"),
    ("governor.span", "--governor-span"),
    ("governor.window", "--governor-window"),
    ("governor.regime_prior", "--regime-prior"),
    ("governor.error_move", "--error-move"),
    ("governor.surprise", "--surprise"),
    ("ocp.horizon", "--horizon"),
    ("ocp.substeps", "--substeps"),
    ("race.margin", "--race-margin"),
    ("line.points", "--points"),
    ("line.knots", "--knots"),
    ("line.smoothing", "--smoothing"),
    ("line.margin", "--margin"),
    ("line.friction_use", "--friction-use"),
    ("line.tyre_braking", "--tyre-braking"),
    ("line.length_weight", "--length-weight"),
    ("line.max_iterations", "--max-iterations"),
    ("line.regime", "--regime"),
    ("audit.weights", "--weights"),
    ("audit.normalize", "--normalize"),
    ("study.race", "--race-config"),
    ("train.hidden", "--hidden"),
    ("train.hidden (widest layer)", "--hidden"),
    ("study.tiers", "--tiers"),
    ("study.scenarios", "--scenarios"),
    ("study.seeds", "--seeds"),
    ("study.estimator", "--estimator"),
    ("study.shift_jitter", "--shift-jitter"),
    ("study.measurement_noise", "--measurement-noise"),
    ("data.uniform", "--uniform"),
    ("data.chirps", "--chirps"),
    ("data.uniform, data.chirps", "--uniform, --chirps"),
    ("data.chirp_margin", "--chirp-margin"),
    ("train.max_epochs", "--max-epochs"),
    ("train.lbfgs_memory", "--lbfgs-memory"),
    ("train.lbfgs_iterations", "--lbfgs-iterations"),
    ("train.lbfgs_patience", "--lbfgs-patience"),
    ("train.lbfgs_ridge", "--lbfgs-ridge"),
];

/// The flag of a library setting, if the command line has one.
pub fn flag_of(field: &str) -> Option<&'static str> {
    if let Some((_, f)) = FLAGS.iter().find(|(k, _)| *k == field) {
        return Some(f);
    }
    // indexed fields: `audit.weights[3]` is set by `--weights`
    let base = field.split('[').next()?;
    FLAGS.iter().find(|(k, _)| *k == base).map(|(_, f)| *f)
}

/// A library error as the user should read it: a setting named by its flag.
pub fn user_error(e: glassbox::Error) -> String {
    use glassbox::Error;
    match &e {
        Error::Setting { field, value, expected } => match flag_of(field) {
            Some(flag) => format!("{flag} = {value}: expected {expected}"),
            // the racing settings of a --race-config file, named inside it
            None if field.starts_with("race.") => {
                format!("--race-config: {field} = {value}: expected {expected}")
            }
            None => e.to_string(),
        },
        Error::Mismatch { what, expected, found } => match what.split(' ').next().and_then(flag_of) {
            Some(flag) => format!("{flag}: {found} values, expected {expected}"),
            None => e.to_string(),
        },
        _ => e.to_string(),
    }
}

/// A comma-separated list of `flag`: every entry parsed, none empty, none twice (a repeated
/// entry would silently double rows of a table).
pub fn parse_list<T: PartialEq>(
    text: &str,
    flag: &str,
    parse: impl Fn(&str) -> Result<T, String>,
) -> Result<Vec<T>, String> {
    let mut items: Vec<T> = Vec::new();
    for (i, entry) in text.split(',').enumerate() {
        let entry = entry.trim();
        if entry.is_empty() {
            return Err(format!("{flag} `{text}`: entry {} is empty", i + 1));
        }
        let item = parse(entry).map_err(|e| format!("{flag}: {e}"))?;
        if items.contains(&item) {
            return Err(format!("{flag} `{text}`: `{entry}` is given twice"));
        }
        items.push(item);
    }
    Ok(items)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_are_shown_by_their_flag() {
        let e = glassbox::Error::setting("scenario.duration", -1.0, "in (0, 3600] s");
        assert_eq!(user_error(e), "--duration = -1: expected in (0, 3600] s");
        let e = glassbox::Error::setting("audit.weights[2]", f64::NAN, "a finite non-negative number");
        assert!(user_error(e).starts_with("--weights = NaN"));
        let e = glassbox::Error::setting("sqp.tol", 0.0, "finite and positive");
        assert_eq!(user_error(e), "sqp.tol = 0: expected finite and positive");
        let e = glassbox::Error::unknown("solver", "foo", "sqp, rti");
        assert_eq!(user_error(e), "unknown solver `foo` (valid: sqp, rti)");
    }

    #[test]
    fn lists_refuse_empty_and_repeated_entries() {
        let p = |s: &str| s.parse::<u32>().map_err(|e| e.to_string());
        assert_eq!(parse_list("1, 2,3", "--n", p).unwrap(), vec![1, 2, 3]);
        assert!(parse_list("1,,1", "--n", p).unwrap_err().contains("entry 2 is empty"));
        assert!(parse_list("1,2,1", "--n", p).unwrap_err().contains("`1` is given twice"));
        assert!(parse_list("", "--n", p).unwrap_err().contains("entry 1 is empty"));
        assert!(parse_list("1,x", "--n", p).unwrap_err().starts_with("--n: "));
    }

    #[test]
    fn every_flag_in_the_table_is_a_flag() {
        for (field, flag) in FLAGS {
            assert!(flag.starts_with("--"), "{field} -> {flag}");
        }
    }
}
