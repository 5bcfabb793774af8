//! The report's first section: whether each controller walks (the acceptance checks on
//! flat ground, forward and at low speed), a filmstrip of the best walker, HWC-LoCo's
//! Table 2 and Table 3 from the evaluation beside the paper's rows, and the sample
//! budget of every training stage; `hwcpipe report` adds the stage run times at its
//! marker.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use serde_json::{Map, Value};

use super::filmstrip::StripSpec;
use super::html::esc;
use super::source::{Source, read_json};
use super::tables;
use crate::eval::Perturbation;

/// One acceptance check on flat ground: at least `WALK_SUCCESS` of the robots up for the
/// whole episode, with each velocity error within its bound.
pub struct WalkCheck {
    /// The evaluation scenario it reads.
    pub scenario: &'static str,
    /// Its name in the table.
    pub name: &'static str,
    /// The commands, in words.
    pub commands: &'static str,
    /// Bounds on the v_x, v_y and w_z errors (m/s, m/s, rad/s); None: not checked.
    pub max_errors: [Option<f64>; 3],
}

/// The share of robots that must stay up.
pub const WALK_SUCCESS: f64 = 0.9;

/// The checks, in the order the table shows them: forward at 0.5-1.0 m/s, and HWC-LoCo's
/// low-speed range (Table 2 (a)) with bounds on the lateral and turning errors as well
/// (loose ones: standing still scores about 0.15 m/s and 0.25 rad/s there, which the
/// stand controller's row shows beside them).
pub const WALK_CHECKS: [WalkCheck; 2] = [
    WalkCheck {
        scenario: "flat_forward",
        name: "forward",
        commands: "0.5-1.0 m/s forward",
        max_errors: [Some(0.25), None, None],
    },
    WalkCheck {
        scenario: "flat_low",
        name: "low speed",
        commands: "low speed (v_x 0-1 m/s, v_y ±0.3 m/s, w_z ±0.5 rad/s)",
        max_errors: [Some(0.25), Some(0.25), Some(0.3)],
    },
];

/// The scenario the filmstrip shows.
const STRIP_SCENARIO: &str = "flat_forward";

/// The metric of each velocity error, in the order of `WalkCheck::max_errors`.
const ERROR_METRICS: [&str; 3] = ["vx_abs_error", "vy_abs_error", "wz_abs_error"];

/// Where `hwcpipe report` puts the stage run times.
pub const RUN_TIMES_MARKER: &str = "<!--run-times-->";

/// What the headline holds: its HTML and Markdown, and the filmstrip of the walking
/// controller (also written beside the page, for the README).
pub struct Headline {
    pub html: String,
    pub markdown: String,
    pub filmstrip: Option<String>,
}

/// How long the headline's filmstrip runs (s): it fits the page's width.
const STRIP_S: f64 = 6.0;

/// The headline, or None when no source is an evaluation or a training stage.
pub fn section(sources: &[Source]) -> Result<Option<Headline>> {
    let mut html = String::new();
    let mut md = String::new();
    let mut filmstrip = None;
    for s in sources.iter().filter(|s| s.dir.join("tables.md").is_file()) {
        let m = read_json(&s.dir.join("metrics.json"))?;
        let Some(ctls) = m.as_object() else { continue };
        verdicts(&s.label, ctls, &mut html, &mut md);
        transfer(&s.label, ctls, &mut html, &mut md);
        if filmstrip.is_none()
            && let Some((name, svg)) = walking_strip(&s.dir, ctls)?
        {
            let _ = write!(
                html,
                "<figure class=\"strip\"><figcaption class=\"note\">{} on flat ground at \
                 0.5-1.0 m/s forward, the first {STRIP_S} s (every {} s: side view above top \
                 view, feet in contact in red)</figcaption>{svg}</figure>",
                esc(&name),
                super::filmstrip::EVERY_S
            );
            filmstrip = Some(svg);
        }
        paper_tables(&s.label, &m, &mut html, &mut md);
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
    Ok(Some(Headline {
        html,
        markdown: md,
        filmstrip,
    }))
}

impl WalkCheck {
    /// Whether `ctl` passes; None when it was not evaluated in this scenario.
    fn passes(&self, ctl: &Value) -> Option<bool> {
        let v = &ctl[self.scenario];
        let mut ok = v["success_rate"].as_f64()? >= WALK_SUCCESS;
        for (metric, bound) in ERROR_METRICS.iter().zip(self.max_errors) {
            if let Some(bound) = bound {
                ok &= v[metric].as_f64()? <= bound;
            }
        }
        Some(ok)
    }

    /// The check in words.
    fn describe(&self) -> String {
        let names = ["v_x", "v_y", "w_z"];
        let units = ["m/s", "m/s", "rad/s"];
        let bounds: Vec<String> = self
            .max_errors
            .iter()
            .enumerate()
            .filter_map(|(k, b)| b.map(|b| format!("{} error at most {b} {}", names[k], units[k])))
            .collect();
        format!("{}: {}", self.commands, bounds.join(", "))
    }
}

/// "yes", "no" or "not checked".
fn verdict(passed: Option<bool>) -> &'static str {
    match passed {
        Some(true) => "yes",
        Some(false) => "no",
        None => "not checked",
    }
}

/// The acceptance table: per controller and check, the verdict and its figures.
fn verdicts(label: &str, ctls: &Map<String, Value>, html: &mut String, md: &mut String) {
    let checks: Vec<&WalkCheck> = WALK_CHECKS
        .iter()
        .filter(|c| ctls.values().any(|ctl| ctl.get(c.scenario).is_some()))
        .collect();
    if checks.is_empty() {
        return;
    }
    let rules: Vec<String> = checks.iter().map(|c| esc(&c.describe())).collect();
    let _ = write!(
        html,
        "<h3>{}: does it walk?</h3><p class=\"note\">On flat ground, at least {:.0} % of the \
         robots up for the whole episode, and {}. Compare the lateral and turning errors \
         with the stand controller's, which does not move.</p><table><tr><th>controller</th>\
         <th>commands</th><th>walks</th><th>success (%)</th><th>v_x error (m/s)</th>\
         <th>v_y error (m/s)</th><th>w_z error (rad/s)</th><th>recovery share</th>\
         <th>drift (m per 10 m)</th></tr>",
        esc(label),
        WALK_SUCCESS * 100.0,
        rules.join("; ")
    );
    let _ = write!(
        md,
        "### {label}: does it walk?\n\n| controller | commands | walks | success (%) | \
         v_x error (m/s) | v_y error (m/s) | w_z error (rad/s) | recovery share | \
         drift (m per 10 m) |\n|---|---|---|---:|---:|---:|---:|---:|---:|\n"
    );
    for (name, ctl) in ctls {
        for check in &checks {
            let v = &ctl[check.scenario];
            let f = |k: &str, scale: f64, digits: usize| {
                v[k].as_f64()
                    .map_or("—".to_string(), |x| format!("{:.digits$}", x * scale))
            };
            let cells = [
                f("success_rate", 100.0, 1),
                f("vx_abs_error", 1.0, 2),
                f("vy_abs_error", 1.0, 2),
                f("wz_abs_error", 1.0, 2),
                f("recovery_fraction", 1.0, 2),
                f("lateral_drift_per_10m", 1.0, 2),
            ];
            let verdict = verdict(check.passes(ctl));
            let commands = check.name;
            let _ = write!(
                html,
                "<tr><td>{}</td><td>{}</td><td><b>{verdict}</b></td>",
                esc(name),
                esc(commands)
            );
            for c in &cells {
                let _ = write!(html, "<td>{c}</td>");
            }
            html.push_str("</tr>");
            let _ = writeln!(
                md,
                "| {name} | {commands} | **{verdict}** | {} |",
                cells.join(" | ")
            );
        }
    }
    html.push_str("</table>");
    md.push('\n');
}

/// The forward walk on a robot changed from the one trained on (`perturbations` of the
/// evaluation): per controller and change, success, v_x error and lateral drift, beside
/// the unchanged walk.
fn transfer(label: &str, ctls: &Map<String, Value>, html: &mut String, md: &mut String) {
    // The perturbations in their own order, each where some controller has it.
    let mut rows: Vec<(&str, String)> = Vec::new();
    for p in Perturbation::ALL {
        let suffix = format!("_forward_{}", p.name());
        let found = ctls
            .values()
            .flat_map(|ctl| ctl.as_object().into_iter().flat_map(|m| m.keys()))
            .find(|sc| sc.ends_with(&suffix));
        if let Some(sc) = found {
            rows.push((p.describe(), sc.clone()));
        }
    }
    if rows.is_empty() {
        return;
    }
    rows.insert(0, ("unchanged", STRIP_SCENARIO.to_string()));
    let _ = write!(
        html,
        "<h3>{}: transfer</h3><p class=\"note\">The forward walk (0.5-1.0 m/s, flat) on a \
         robot that differs from the one trained on. Success (%) / v_x error (m/s) / lateral \
         drift (m per 10 m).</p><table><tr><th>controller</th>",
        esc(label)
    );
    let _ = write!(
        md,
        "### {label}: transfer (success % / v_x error / drift per 10 m)\n\n| controller |"
    );
    for (what, _) in &rows {
        let _ = write!(html, "<th>{}</th>", esc(what));
        let _ = write!(md, " {what} |");
    }
    html.push_str("</tr>");
    let _ = writeln!(md, "\n|---|{}", "---|".repeat(rows.len()));
    for (name, ctl) in ctls {
        let _ = write!(html, "<tr><td>{}</td>", esc(name));
        let _ = write!(md, "| {name} |");
        for (_, sc) in &rows {
            let v = &ctl[sc.as_str()];
            let f = |k: &str, scale: f64, digits: usize| {
                v[k].as_f64()
                    .map_or("—".to_string(), |x| format!("{:.digits$}", x * scale))
            };
            let cell = format!(
                "{} / {} / {}",
                f("success_rate", 100.0, 0),
                f("vx_abs_error", 1.0, 2),
                f("lateral_drift_per_10m", 1.0, 2)
            );
            let _ = write!(html, "<td>{cell}</td>");
            let _ = write!(md, " {cell} |");
        }
        html.push_str("</tr>");
        md.push('\n');
    }
    html.push_str("</table>");
    md.push('\n');
}

/// The filmstrip of the best walker's recorded acceptance episode: (controller, SVG).
fn walking_strip(dir: &Path, ctls: &Map<String, Value>) -> Result<Option<(String, String)>> {
    let forward = &WALK_CHECKS[0];
    let mut ranked: Vec<(&String, (bool, f64, f64))> = ctls
        .iter()
        .filter_map(|(n, c)| {
            let v = &c[STRIP_SCENARIO];
            let cell = (v["success_rate"].as_f64()?, v["vx_abs_error"].as_f64()?);
            Some((n, (forward.passes(c) == Some(true), cell.0, cell.1)))
        })
        .collect();
    // A controller that passes the check first, then most robots up, then the smallest
    // velocity error (a scripted stand stays up but does not walk).
    ranked.sort_by(|a, b| {
        b.1.0
            .cmp(&a.1.0)
            .then(b.1.1.total_cmp(&a.1.1))
            .then(a.1.2.total_cmp(&b.1.2))
    });
    for (name, _) in ranked {
        let rec = dir.join(format!("recordings/{name}_{STRIP_SCENARIO}.mcap"));
        if !rec.is_file() {
            continue;
        }
        let spec = StripSpec {
            scene_topic: "/robot/scene",
            contacts_topic: Some("/robot/contacts"),
            seconds: STRIP_S,
        };
        if let Some(svg) = super::filmstrip::from_recording(&rec, &spec)? {
            return Ok(Some((name.clone(), svg)));
        }
    }
    Ok(None)
}

/// HWC-LoCo's Table 2 and Table 3 from the evaluation, beside the paper's rows.
fn paper_tables(label: &str, eval: &Value, html: &mut String, md: &mut String) {
    if let Some(t2) = tables::table2_html(eval) {
        let _ = write!(
            html,
            "<h3>{}: Table 2, terrains x speeds</h3><p class=\"note\">Success: share of \
             episodes without a fall (%, ± one std over evaluation seeds where there are \
             several); goal tracking: task reward r_T per step; v_x error in m/s; human-like: \
             mean squared distance of the robot's motion features to the nearest retargeted \
             human frame (the paper's MSE is over features it does not list, so compare that \
             column within this table). Rows marked (paper) are HWC-LoCo's Table 2 for the \
             same cell, on the full H1 (3 seeds x 1000 envs x 12 s).</p>{t2}",
            esc(label)
        );
    }
    if let Some(t2) = tables::table2_markdown(eval) {
        let _ = write!(md, "### {label}: Table 2\n\n{t2}");
    }
    if let Some((t3, t3md)) = tables::table3(eval) {
        let _ = write!(
            html,
            "<h3>{}: Table 3, pushes while standing</h3><p class=\"note\">Stability \
             retention (%): share of standing robots still up after the impulse.</p>{t3}",
            esc(label)
        );
        let _ = write!(md, "### {label}: Table 3 (retention %)\n\n{t3md}\n");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transfer_table_lists_each_perturbed_walk_beside_the_unchanged_one() {
        let eval = serde_json::json!({
            "walker": {
                "flat_forward": {"success_rate": 1.0, "vx_abs_error": 0.2, "lateral_drift_per_10m": 0.4},
                "flat_forward_weak_motors": {"success_rate": 0.5, "vx_abs_error": 0.3},
                "flat_forward_latency": {"success_rate": 0.9, "vx_abs_error": 0.25},
            }
        });
        let (mut html, mut md) = (String::new(), String::new());
        transfer(
            "eval",
            eval.as_object().expect("object"),
            &mut html,
            &mut md,
        );
        // Columns in the perturbations' own order, whatever the metrics' key order.
        let header = md
            .lines()
            .find(|l| l.starts_with("| controller"))
            .expect("header");
        assert_eq!(
            header,
            "| controller | unchanged | one control step more latency than trained | PD torque x 0.8 |"
        );
        assert!(
            md.contains("| walker | 100 / 0.20 / 0.40 | 90 / 0.25 / — | 50 / 0.30 / — |"),
            "{md}"
        );
        assert!(html.contains("<th>PD torque x 0.8</th>"));
        let (mut none, mut none_md) = (String::new(), String::new());
        let plain = serde_json::json!({"walker": {"flat_forward": {"success_rate": 1.0}}});
        transfer(
            "eval",
            plain.as_object().expect("object"),
            &mut none,
            &mut none_md,
        );
        assert!(none.is_empty() && none_md.is_empty());
    }
}
