//! Comma-separated `key=value` lists as options spell them (`mu=0.5,mass=1.2`,
//! `nan=3@2.0,drop=0.05,delay`): one reader, so that every such option refuses the same
//! degenerate input, an empty entry (`a=1,,b=2`, a trailing comma) and a key given twice (which
//! would otherwise let the last one win silently).

/// The entries of `text`, in order: `(key, value)` (`None` for a bare key such as `delay`), each
/// key at most once. `field` names the option in the errors. An empty or all-blank `text` is an
/// empty list.
pub fn key_values<'a>(text: &'a str, field: &str) -> Result<Vec<(&'a str, Option<&'a str>)>, crate::Error> {
    if text.trim().is_empty() {
        return Ok(Vec::new());
    }
    let mut out: Vec<(&str, Option<&str>)> = Vec::new();
    for (i, part) in text.split(',').enumerate() {
        let part = part.trim();
        if part.is_empty() {
            return Err(crate::Error::setting(
                field,
                text,
                format!("no empty entry (entry {} is empty)", i + 1),
            ));
        }
        let (key, value) = match part.split_once('=') {
            Some((k, v)) => (k.trim(), Some(v.trim())),
            None => (part, None),
        };
        if key.is_empty() {
            return Err(crate::Error::setting(field, part, "key=value (the key is empty)"));
        }
        if out.iter().any(|(k, _)| *k == key) {
            return Err(crate::Error::setting(field, text, format!("each key once: `{key}` is given twice")));
        }
        out.push((key, value));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_keys_and_bare_keys() {
        let kv = key_values(" mu=0.5 , delay,drop=0.1", "x").unwrap();
        assert_eq!(kv, vec![("mu", Some("0.5")), ("delay", None), ("drop", Some("0.1"))]);
        assert!(key_values("", "x").unwrap().is_empty());
        assert!(key_values("  ", "x").unwrap().is_empty());
    }

    #[test]
    fn empty_entries_and_repeated_keys_are_refused_by_name() {
        for (text, want) in [
            ("mu=0.5,,mass=1", "entry 2 is empty"),
            ("mu=0.5,", "entry 2 is empty"),
            (",mu=0.5", "entry 1 is empty"),
            ("mu=0.5,mu=0.7", "`mu` is given twice"),
            ("delay,delay", "`delay` is given twice"),
            ("=3", "the key is empty"),
        ] {
            let e = key_values(text, "faults").unwrap_err().to_string();
            assert!(e.starts_with("faults = ") && e.contains(want), "{text}: {e}");
        }
    }
}
