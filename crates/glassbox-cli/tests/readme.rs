//! The README's command synopsis matches the tool: every subcommand it shows exists and every flag
//! it gives that subcommand is one its `--help` lists.

use std::process::Command;

fn help(words: &[&str]) -> Option<String> {
    let out = Command::new(env!("CARGO_BIN_EXE_glassbox")).args(words).arg("--help").output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn the_readme_synopsis_matches_help() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    let section =
        readme.split("## Commands").nth(1).expect("a Commands section").split("\n## ").next().unwrap();
    // join continuation lines (ending in `\`) to their command
    let mut commands: Vec<String> = Vec::new();
    for line in section.lines() {
        let t = line.trim();
        if let Some(rest) = t.strip_prefix("glassbox ") {
            commands.push(rest.to_string());
        } else if let Some(last) = commands.last_mut() {
            if last.trim_end().ends_with('\\') {
                last.push(' ');
                last.push_str(t);
            }
        }
    }
    assert!(commands.len() >= 20, "found {} commands in the README", commands.len());
    let mut checked = 0;
    for c in &commands {
        // `study report DIR | glassbox study merge ...`: the first command of the line
        let c = c.split(" | ").next().unwrap();
        let words: Vec<&str> =
            c.split_whitespace().take_while(|w| !w.starts_with('-') && !w.starts_with('[')).collect();
        let sub: Vec<&str> = words
            .iter()
            .copied()
            .take_while(|w| w.chars().all(|ch| ch.is_ascii_lowercase() || ch.is_ascii_digit()))
            .collect();
        let text = help(&sub).unwrap_or_else(|| panic!("`glassbox {}` is not a command", sub.join(" ")));
        for flag in
            c.split(|ch: char| !(ch.is_ascii_alphanumeric() || ch == '-')).filter(|w| w.starts_with("--"))
        {
            if flag == "--" {
                continue;
            }
            assert!(
                text.contains(&format!("{flag} "))
                    || text.contains(&format!("{flag}\n"))
                    || text.contains(&format!("{flag}=")),
                "README: `glassbox {}` shows {flag}, which its --help does not list",
                sub.join(" ")
            );
            checked += 1;
        }
    }
    assert!(checked > 50, "only {checked} flags checked");
}
