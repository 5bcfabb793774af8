//! The report's first section: whether each controller walks (the acceptance check on
//! flat ground at 0.5-1.0 m/s forward), a filmstrip of the best walker, HWC-LoCo's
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

/// The acceptance check: at least this share of the robots up for the whole episode ...
pub const WALK_SUCCESS: f64 = 0.9;
/// ... with at most this v_x error (m/s), on flat ground at 0.5-1.0 m/s forward.
pub const WALK_VX_ERROR: f64 = 0.25;
/// The scenario the check reads.
pub const WALK_SCENARIO: &str = "flat_forward";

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

/// One cell of the acceptance scenario: success and v_x error.
fn walk_cell(ctl: &Value) -> Option<(f64, f64)> {
    let v = &ctl[WALK_SCENARIO];
    Some((v["success_rate"].as_f64()?, v["vx_abs_error"].as_f64()?))
}

/// "yes", "no" or "not checked": does the controller pass the acceptance check?
fn verdict(ctl: &Value) -> &'static str {
    match walk_cell(ctl) {
        Some(cell) if passes(cell) => "yes",
        Some(_) => "no",
        None => "not checked",
    }
}

/// The acceptance check on one (success, v_x error) cell.
fn passes((ok, err): (f64, f64)) -> bool {
    ok >= WALK_SUCCESS && err <= WALK_VX_ERROR
}

/// The acceptance table: per controller, the verdict and its flat-ground figures.
fn verdicts(label: &str, ctls: &Map<String, Value>, html: &mut String, md: &mut String) {
    let _ = write!(
        html,
        "<h3>{}: does it walk?</h3><p class=\"note\">The check: on flat ground at \
         0.5-1.0 m/s forward, at least {:.0} % of the robots up for the whole episode \
         with a v_x error of at most {WALK_VX_ERROR} m/s.</p><table><tr><th>controller</th>\
         <th>walks</th><th>success (%)</th><th>v_x error (m/s)</th><th>v_y error (m/s)</th>\
         <th>w_z error (rad/s)</th><th>recovery share</th></tr>",
        esc(label),
        WALK_SUCCESS * 100.0
    );
    let _ = write!(
        md,
        "### {label}: does it walk?\n\n| controller | walks | success (%) | v_x error (m/s) | \
         recovery share |\n|---|---|---:|---:|---:|\n"
    );
    for (name, ctl) in ctls {
        let v = &ctl[WALK_SCENARIO];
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
        ];
        let verdict = verdict(ctl);
        let _ = write!(html, "<tr><td>{}</td><td><b>{verdict}</b></td>", esc(name));
        for c in &cells {
            let _ = write!(html, "<td>{c}</td>");
        }
        html.push_str("</tr>");
        let _ = writeln!(
            md,
            "| {name} | **{verdict}** | {} | {} | {} |",
            cells[0], cells[1], cells[4]
        );
    }
    html.push_str("</table>");
    md.push('\n');
}

/// The filmstrip of the best walker's recorded acceptance episode: (controller, SVG).
fn walking_strip(dir: &Path, ctls: &Map<String, Value>) -> Result<Option<(String, String)>> {
    let mut ranked: Vec<(&String, (f64, f64))> = ctls
        .iter()
        .filter_map(|(n, c)| walk_cell(c).map(|cell| (n, cell)))
        .collect();
    // A controller that passes the check first, then most robots up, then the smallest
    // velocity error (a scripted stand stays up but does not walk).
    ranked.sort_by(|a, b| {
        passes(b.1)
            .cmp(&passes(a.1))
            .then(b.1.0.total_cmp(&a.1.0))
            .then(a.1.1.total_cmp(&b.1.1))
    });
    for (name, _) in ranked {
        let rec = dir.join(format!("recordings/{name}_{WALK_SCENARIO}.mcap"));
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
