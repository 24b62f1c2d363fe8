//! One table model for the reports: header and rows of text, rendered as Markdown or as HTML, so
//! that `table.md` and `report.html` cannot disagree.

/// A table of text cells.
pub struct TextTable {
    /// Column titles.
    pub header: Vec<String>,
    /// Rows, each as many cells as the header.
    pub rows: Vec<Vec<String>>,
}

impl TextTable {
    /// A GitHub-flavoured Markdown table (with its trailing newline).
    pub fn markdown(&self) -> String {
        let mut s = format!("| {} |\n|{}\n", self.header.join(" | "), "---|".repeat(self.header.len()));
        for r in &self.rows {
            s.push_str(&format!("| {} |\n", r.join(" | ")));
        }
        s
    }

    /// An HTML `<table>` (cells escaped).
    pub fn html(&self) -> String {
        let row = |cells: &[String], tag: &str| {
            let inner: String =
                cells.iter().map(|c| format!("<{tag}>{}</{tag}>", super::report::esc(c))).collect();
            format!("<tr>{inner}</tr>\n")
        };
        let mut s = String::from("<table>\n");
        s.push_str(&row(&self.header, "th"));
        for r in &self.rows {
            s.push_str(&row(r, "td"));
        }
        s.push_str("</table>\n");
        s
    }
}

/// The study's main table: per scenario, tier and metric, Post B / Post A / mitigation / p.
pub fn study_table(t: &glassbox::experiments::study::Table) -> TextTable {
    let header = ["scenario", "tier", "metric", "Post B", "Post A", "Mitigation %", "p (Wilcoxon)"];
    TextTable {
        header: header.iter().map(|h| h.to_string()).collect(),
        rows: t
            .rows
            .iter()
            .map(|r| {
                vec![
                    r.scenario.name().to_string(),
                    r.tier.name().to_string(),
                    r.metric.clone(),
                    super::report::cell(&r.post_frozen, r.noshift_frozen.as_ref()),
                    super::report::cell(&r.post_adaptive, r.noshift_adaptive.as_ref()),
                    format!("{:+.1}", r.mitigation_pct),
                    r.p_value.map_or("deterministic".into(), |p| format!("{p:.2e}")),
                ]
            })
            .collect(),
    }
}

/// The study's reference runs (physics and oracle): post-shift RMSE and off-track steps.
pub fn references_table(t: &glassbox::experiments::study::Table) -> TextTable {
    let header = ["scenario", "controller", "vx", "vy", "position", "off-track steps"];
    TextTable {
        header: header.iter().map(|h| h.to_string()).collect(),
        rows: t
            .references
            .iter()
            .map(|r| {
                vec![
                    r.scenario.name().to_string(),
                    r.controller.name().to_string(),
                    format!("{:.4}", r.post[0]),
                    format!("{:.4}", r.post[1]),
                    format!("{:.4}", r.post[2]),
                    r.off_track_steps.to_string(),
                ]
            })
            .collect(),
    }
}

/// A racing study's table: per scenario, tier and controller, the margin kept, the laps before
/// and after the shift, off-track samples, the deepest excursion and the slack share.
pub fn race_table(t: &glassbox::experiments::study::Table) -> TextTable {
    let header = [
        "scenario",
        "tier",
        "controller",
        "margin, m",
        "lap before, s",
        "lap after, s",
        "laps after",
        "off-track steps",
        "deepest, m",
        "slack",
        "left the track",
    ];
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    TextTable {
        header: header.iter().map(|h| h.to_string()).collect(),
        rows: t
            .race
            .iter()
            .map(|r| {
                vec![
                    r.scenario.name().to_string(),
                    r.tier.map_or("-".to_string(), |t| t.name().to_string()),
                    r.controller.name().to_string(),
                    r.margin_m.map_or("-".to_string(), |m| format!("{m:.3}")),
                    f(r.lap_pre_s),
                    f(r.lap_post_s),
                    format!("{:.1}", r.laps_post),
                    format!("{:.1}", r.off_track_steps),
                    format!("{:.3}", r.boundary_violation_max_m),
                    format!("{:.0} %", 100.0 * r.slack_share),
                    format!("{} of {}", r.incidents, r.runs),
                ]
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_and_html_hold_the_same_cells() {
        let t =
            TextTable { header: vec!["a".into(), "b".into()], rows: vec![vec!["1".into(), "<2>".into()]] };
        assert_eq!(t.markdown(), "| a | b |\n|---|---|\n| 1 | <2> |\n");
        assert_eq!(
            t.html(),
            "<table>\n<tr><th>a</th><th>b</th></tr>\n<tr><td>1</td><td>&lt;2&gt;</td></tr>\n</table>\n"
        );
    }
}
