//! The report's first section: whether each controller walks (the acceptance check on
//! flat ground at 0.5-1.0 m/s forward), its success and v_x error in every evaluated
//! scenario, and the sample budget of every training stage; `hwcpipe report` adds the
//! stage run times at its marker.

use std::fmt::Write as _;

use anyhow::Result;

use super::html::esc;
use super::source::{Source, read_json};

/// The acceptance check: at least this share of the robots up for the whole episode ...
pub const WALK_SUCCESS: f64 = 0.9;
/// ... with at most this v_x error (m/s), on flat ground at 0.5-1.0 m/s forward.
pub const WALK_VX_ERROR: f64 = 0.25;
/// The scenario the check reads.
pub const WALK_SCENARIO: &str = "flat_forward";

/// Where `hwcpipe report` puts the stage run times.
pub const RUN_TIMES_MARKER: &str = "<!--run-times-->";

/// (HTML, Markdown) of the headline, or None when no source is an evaluation or a
/// training stage.
pub fn section(sources: &[Source]) -> Result<Option<(String, String)>> {
    let mut html = String::new();
    let mut md = String::new();
    for s in sources.iter().filter(|s| s.dir.join("tables.md").is_file()) {
        let m = read_json(&s.dir.join("metrics.json"))?;
        let Some(ctls) = m.as_object() else { continue };
        let mut scenarios: Vec<String> = Vec::new();
        for ctl in ctls.values() {
            for (k, v) in ctl.as_object().into_iter().flatten() {
                if v.get("success_rate").is_some() && !scenarios.contains(k) {
                    scenarios.push(k.clone());
                }
            }
        }
        // The acceptance scenario first, then the rest in their order.
        scenarios.sort_by_key(|k| (k != WALK_SCENARIO, k.clone()));
        let _ = write!(
            html,
            "<h3>{}: does it walk?</h3><p class=\"note\">The check: on flat ground at \
             0.5-1.0 m/s forward, at least {:.0} % of the robots up for the whole episode \
             with a v_x error of at most {WALK_VX_ERROR} m/s. Cells: success (share of \
             episodes without a fall) and v_x error (m/s).</p><table><tr><th>controller</th>\
             <th>walks</th>",
            esc(&s.label),
            WALK_SUCCESS * 100.0
        );
        let _ = write!(
            md,
            "### {}: does it walk?\n\n| controller | walks |",
            s.label
        );
        for sc in &scenarios {
            let _ = write!(html, "<th>{}</th>", esc(sc));
            let _ = write!(md, " {sc} |");
        }
        html.push_str("</tr>");
        let _ = write!(md, "\n|---|---|{}\n", "---:|".repeat(scenarios.len()));
        for (name, ctl) in ctls {
            let cell = |sc: &str| -> Option<(f64, f64)> {
                let v = &ctl[sc];
                Some((v["success_rate"].as_f64()?, v["vx_abs_error"].as_f64()?))
            };
            let verdict = match cell(WALK_SCENARIO) {
                Some((ok, err)) if ok >= WALK_SUCCESS && err <= WALK_VX_ERROR => "yes",
                Some(_) => "no",
                None => "not checked",
            };
            let _ = write!(html, "<tr><td>{}</td><td><b>{verdict}</b></td>", esc(name));
            let _ = write!(md, "| {name} | **{verdict}** |");
            for sc in &scenarios {
                let text = cell(sc).map_or("-".to_string(), |(ok, err)| {
                    format!("{:.0} % · {err:.2}", ok * 100.0)
                });
                let _ = write!(html, "<td>{text}</td>");
                let _ = write!(md, " {text} |");
            }
            html.push_str("</tr>");
            md.push('\n');
        }
        html.push_str("</table>");
        md.push('\n');
    }
    let mut budget = String::new();
    let mut total = 0u64;
    for s in sources
        .iter()
        .filter(|s| s.dir.join("curves.csv").is_file())
    {
        let m = read_json(&s.dir.join("metrics.json"))?;
        let (samples, what) = match (m["samples"].as_u64(), m["steps"].as_u64()) {
            (Some(n), _) => (n, "samples"),
            (None, Some(steps)) => (steps * m["envs"].as_u64().unwrap_or(1), "env steps"),
            (None, None) => continue,
        };
        total += samples;
        let _ = write!(
            budget,
            "<tr><td>{}</td><td>{:.2} M {what}</td><td>{}</td></tr>",
            esc(&s.label),
            samples as f64 / 1e6,
            m["envs"].as_u64().map_or("-".into(), |e| e.to_string())
        );
        let _ = writeln!(md, "- {}: {:.2} M {what}", s.label, samples as f64 / 1e6);
    }
    if !budget.is_empty() {
        let _ = write!(
            html,
            "<h3>Budget</h3><table><tr><th>stage</th><th>samples</th><th>envs</th></tr>\
             {budget}<tr><td>all</td><td>{:.2} M</td><td></td></tr></table>",
            total as f64 / 1e6
        );
        md.push('\n');
    }
    if html.is_empty() {
        return Ok(None);
    }
    html.push_str(RUN_TIMES_MARKER);
    Ok(Some((html, md)))
}
