//! The architecture as a test: the library's top-level modules form layers, and a module may
//! import only from the layers below it (no import cycle). Reads the sources; a `crate::m` path
//! outside comments and `#[cfg(test)]` code counts as an import of `m`.

use std::collections::BTreeMap;
use std::path::Path;

/// Bottom up. A module may use any module of a lower layer, none of its own or a higher one.
const LAYERS: &[&[&str]] = &[
    &["error", "util"],
    &["vehicle"],
    &["track"],
    &["specialist"],
    &["control"],
    &["adaptation", "estimation"],
    &["driver"],
    &["training", "simulation"],
    &["audit", "experiments"],
    &["fuzzing"],
];

fn layer_of(m: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&m))
}

/// `crate::<module>` references in the non-test, non-comment code of `text`.
fn imports(text: &str) -> Vec<String> {
    let code = text.split("#[cfg(test)]").next().unwrap_or("");
    let mut out = Vec::new();
    for line in code.lines() {
        let line = line.split("//").next().unwrap_or("");
        let mut rest = line;
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + "crate::".len()..];
            let name: String = rest.chars().take_while(|c| c.is_ascii_lowercase() || *c == '_').collect();
            if !name.is_empty() {
                out.push(name);
            }
        }
    }
    out
}

fn walk(dir: &Path, files: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            walk(&p, files);
        } else if p.extension().is_some_and(|x| x == "rs") {
            files.push(p);
        }
    }
}

#[test]
fn modules_import_only_from_lower_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    walk(&src, &mut files);
    let mut edges: BTreeMap<(String, String), String> = BTreeMap::new();
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if top == "lib" || top.ends_with("tests") {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap();
        for m in imports(&text) {
            if m != top {
                edges.entry((top.clone(), m)).or_insert_with(|| rel.display().to_string());
            }
        }
    }
    assert!(edges.len() > 10, "the scan found only {} imports: is it reading the sources?", edges.len());
    let mut bad = Vec::new();
    for ((from, to), file) in &edges {
        let (Some(a), Some(b)) = (layer_of(from), layer_of(to)) else {
            bad.push(format!("{file}: module `{from}` or `{to}` is in no layer"));
            continue;
        };
        if b >= a {
            bad.push(format!("{file}: `{from}` (layer {a}) imports `{to}` (layer {b})"));
        }
    }
    assert!(bad.is_empty(), "imports against the layering:\n{}", bad.join("\n"));
}

#[test]
fn the_scan_sees_an_upward_import() {
    // the checker itself: a higher-layer path in code is found, one in a comment is not
    let found = imports("use crate::simulation::Run; // crate::experiments\n#[cfg(test)]\nuse crate::audit;");
    assert_eq!(found, vec!["simulation".to_string()]);
}
