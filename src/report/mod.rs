//! The experiment report: one self-contained HTML page (inline SVG, no scripts, nothing
//! fetched at view time) and a Markdown summary for a CI comment, built from stage
//! outputs. Each source is recognised by what it holds: training curves (`curves.csv`),
//! an uncertainty set (`stats.json`), an evaluation (`tables.md`), a retargeting
//! (`clips.json`); anything else shows its `metrics.json`.

pub mod compare;
pub mod filmstrip;
pub mod headline;
mod html;
mod paper;
pub mod plots;
mod source;
mod tables;

pub use compare::Comparison;
pub use html::esc;
pub use source::Source;
use source::{flat_metrics, read_csv, read_json};

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use plots::Series;

/// What `build` made.
pub struct Built {
    pub html: String,
    pub markdown: String,
    /// SVG plots in the page (every one has data: empty ones are left out and listed).
    pub plots: usize,
    /// Plots that had no data, by title.
    pub empty: Vec<String>,
    /// The headline's filmstrip of the walking controller (SVG), where there is one.
    pub filmstrip: Option<String>,
}

/// Builds the page: the headline, the comparisons of run families, then each source. It
/// ends in a marker where `hwcpipe report` puts the run facts (stage keys, cache status,
/// run times) with `with_run_section`.
pub fn build(title: &str, sources: &[Source], comparisons: &[Comparison]) -> Result<Built> {
    let mut b = Builder::default();
    let mut filmstrip = None;
    if let Some(h) = headline::section(sources)? {
        b.sections.push(("Headline".into(), h.html));
        let _ = writeln!(b.markdown, "## Headline\n\n{}", h.markdown);
        if let Some(svg) = h.filmstrip {
            b.plots += 1;
            filmstrip = Some(svg);
        }
    }
    for c in comparisons {
        b.comparison(c)
            .with_context(|| format!("report comparison {}", c.title))?;
    }
    for s in sources {
        b.source(s)
            .with_context(|| format!("report source {} ({})", s.label, s.dir.display()))?;
    }
    let mut html = String::new();
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{t}</title>\n\
         <style>{STYLE}</style>\n</head>\n<body>\n<h1>{t}</h1>\n<nav>",
        t = esc(title)
    );
    for (i, (h, _)) in b.sections.iter().enumerate() {
        let _ = write!(html, "<a href=\"#s{i}\">{}</a> ", esc(h));
    }
    html.push_str("</nav>\n");
    for (i, (h, body)) in b.sections.iter().enumerate() {
        let _ = write!(
            html,
            "<section id=\"s{i}\">\n<h2>{}</h2>\n{body}</section>\n",
            esc(h)
        );
    }
    html.push_str("<!--run-->\n</body>\n</html>\n");
    let markdown = format!("# {title}\n\n{}", b.markdown);
    Ok(Built {
        html,
        markdown,
        plots: b.plots,
        empty: b.empty,
        filmstrip,
    })
}

/// Puts `section` (HTML) into a built page at its run marker, and `times` (HTML) at the
/// headline's.
pub fn with_run_section(page: &str, section: &str, times: &str) -> String {
    page.replacen("<!--run-->", section, 1)
        .replacen(headline::RUN_TIMES_MARKER, times, 1)
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px auto;max-width:1200px;color:#222}\
nav a{margin-right:10px}section{margin-top:28px}.plots{display:flex;flex-wrap:wrap;gap:8px}figure{margin:0}\
table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #bbb;padding:3px 8px;\
text-align:right;font-size:13px}th{background:#eee}td:first-child,th:first-child{text-align:left}\
.note{color:#666;font-size:13px}.strip{overflow-x:auto;margin:6px 0}\
tr.group td{background:#f6f6f6;font-style:italic;text-align:left}tr.ref td{color:#777}\
table.paper th{font-weight:normal}";

#[derive(Default)]
struct Builder {
    sections: Vec<(String, String)>,
    markdown: String,
    plots: usize,
    empty: Vec<String>,
}

impl Builder {
    fn plot(&mut self, out: &mut String, title: &str, svg: Option<String>) {
        match svg {
            Some(s) => {
                self.plots += 1;
                let _ = write!(out, "<figure class=\"plot\">{s}</figure>");
            }
            None => self.empty.push(title.to_string()),
        }
    }

    /// A filmstrip under its caption (one SVG, counted with the plots).
    fn strip(&mut self, out: &mut String, title: &str, svg: Option<String>) {
        match svg {
            Some(svg) => {
                self.plots += 1;
                let _ = write!(
                    out,
                    "<figure class=\"strip\"><figcaption class=\"note\">{} (every {} s: \
                     side view above top view, feet in contact in red)</figcaption>{svg}</figure>",
                    esc(title),
                    filmstrip::EVERY_S
                );
            }
            None => self.empty.push(title.to_string()),
        }
    }

    /// Closes a section: the source's metrics under its plots, and its Markdown rows.
    fn finish(&mut self, s: &Source, heading: &str, mut body: String, rows: usize) -> Result<()> {
        body.push_str(&metrics_table(&s.dir)?);
        let md = metrics_markdown(&s.dir, rows)?;
        let _ = writeln!(self.markdown, "## {}\n\n{md}\n", s.label);
        self.sections
            .push((format!("{}: {heading}", s.label), body));
        Ok(())
    }

    fn comparison(&mut self, cmp: &Comparison) -> Result<()> {
        let c = compare::section(cmp)?;
        let mut body = format!(
            "<p class=\"note\">{}</p><div class=\"plots\">",
            esc(&compare::note())
        );
        for (title, svg) in c.plots {
            self.plot(&mut body, &title, svg);
        }
        body.push_str("</div>");
        body.push_str(&markdown_tables_to_html(&c.table));
        let _ = writeln!(self.markdown, "## {}\n\n{}\n", cmp.title, c.table);
        self.sections
            .push((format!("{}: families compared", cmp.title), body));
        Ok(())
    }

    fn source(&mut self, s: &Source) -> Result<()> {
        let d = &s.dir;
        if d.join("curves.csv").is_file() {
            self.curves(s)?;
        } else if d.join("stats.json").is_file() {
            self.uncertainty(s)?;
        } else if d.join("tables.md").is_file() {
            self.evaluation(s)?;
        } else {
            self.metrics_only(s)?;
        }
        Ok(())
    }

    fn curves(&mut self, s: &Source) -> Result<()> {
        let table = read_csv(&s.dir.join("curves.csv"))?;
        let (x, wanted): (&str, &[(&str, &str)]) = if table.contains_key("iteration") {
            (
                "iteration",
                &[
                    ("task_reward", "task reward r_T (per step)"),
                    ("style_score", "discriminator style score"),
                    ("wasserstein", "Wasserstein estimate"),
                    ("episode_s", "episode length (s)"),
                    ("fall_rate", "fall rate"),
                    ("terrain_level", "terrain level"),
                    ("cost", "ZMP cost"),
                    ("multiplier", "Lagrange multiplier"),
                    ("reward", "total reward (per step)"),
                    ("kl", "policy KL"),
                    (
                        "estimator_mse",
                        "estimator MSE (base velocity, ZMP features)",
                    ),
                ],
            )
        } else {
            (
                "step",
                &[
                    ("task_reward", "task reward r_T"),
                    ("recovery_fraction", "recovery policy share"),
                    ("fall_rate", "fall rate"),
                    ("td_loss", "TD loss"),
                    ("epsilon", "exploration epsilon"),
                ],
            )
        };
        let xs = table.get(x).cloned().unwrap_or_default();
        let mut body = String::from("<div class=\"plots\">");
        for (col, title) in wanted {
            // A column this stage does not measure (all empty) is not a plot.
            let Some(ys) = table.get(*col).filter(|v| v.iter().any(|y| y.is_finite())) else {
                continue;
            };
            let pts = xs.iter().copied().zip(ys.iter().copied()).collect();
            let svg = plots::lines(
                title,
                x,
                &[Series {
                    name: col.to_string(),
                    points: pts,
                }],
            )?;
            self.plot(&mut body, title, svg);
        }
        body.push_str("</div>");
        self.finish(s, "training curves", body, 12)
    }

    fn uncertainty(&mut self, s: &Source) -> Result<()> {
        let stats: serde_json::Value = read_json(&s.dir.join("stats.json"))?;
        let mut body = String::from(
            "<p class=\"note\">States of the goal-tracking policy under the perturbation model: \
             extreme (before falls and near-falls) against normal (HWC-LoCo A.4, Figures 5 and 6).</p>\
             <div class=\"plots\">",
        );
        for col in stats["columns"].as_array().into_iter().flatten() {
            let name = col["name"].as_str().unwrap_or("?");
            let edges: Vec<f64> = floats(&col["bins"]);
            let ex: Vec<u64> = counts(&col["extreme"]["histogram"]);
            let no: Vec<u64> = counts(&col["normal"]["histogram"]);
            let svg = plots::histograms(name, &edges, &[("extreme", &ex), ("normal", &no)])?;
            self.plot(&mut body, name, svg);
        }
        body.push_str("</div>");
        self.finish(s, "uncertainty set", body, 8)
    }

    fn evaluation(&mut self, s: &Source) -> Result<()> {
        let md = std::fs::read_to_string(s.dir.join("tables.md"))?;
        // Table 2 and 3 are in the headline; every cell with its spread folds away here.
        let mut body = format!(
            "<details><summary>every scenario, with its spread over seeds</summary>{}</details>",
            markdown_tables_to_html(&md)
        );
        // Figure 2: the share of goal-tracking steps against the selector's alpha.
        let m: serde_json::Value = read_json(&s.dir.join("metrics.json"))?;
        let mut by_scenario: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        for (_, ctl) in m.as_object().into_iter().flatten() {
            let Some(alpha) = ctl["selector_alpha"].as_f64() else {
                continue;
            };
            for (sc, v) in ctl.as_object().into_iter().flatten() {
                if let Some(f) = v["recovery_fraction"].as_f64() {
                    by_scenario
                        .entry(sc.clone())
                        .or_default()
                        .push((alpha, 1.0 - f));
                }
            }
        }
        body.push_str("<div class=\"plots\">");
        if !by_scenario.is_empty() {
            let series: Vec<Series> = by_scenario
                .into_iter()
                .map(|(name, mut points)| {
                    points.sort_by(|a, b| a.0.total_cmp(&b.0));
                    Series { name, points }
                })
                .collect();
            let title = "goal-tracking share vs alpha (Figure 2)";
            let svg = plots::lines(title, "alpha", &series)?;
            self.plot(&mut body, title, svg);
        }
        // Figure 8: switch timelines of the recorded episodes of hierarchical controllers.
        let rec = s.dir.join("recordings");
        let mut files: Vec<PathBuf> = std::fs::read_dir(&rec)
            .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        files.sort();
        for f in files
            .iter()
            .filter(|f| f.extension().is_some_and(|e| e == "csv"))
        {
            let t = read_timeline(f)?;
            if !t.switching {
                continue;
            }
            let name = f.file_stem().and_then(|n| n.to_str()).unwrap_or("?");
            let title = format!("{name}: policy switch, roll and pitch (Figure 8)");
            let svg = plots::lines(
                &title,
                "time (s)",
                &[
                    Series {
                        name: "recovery active".into(),
                        points: t.active,
                    },
                    Series {
                        name: "roll (rad)".into(),
                        points: t.roll,
                    },
                    Series {
                        name: "pitch (rad)".into(),
                        points: t.pitch,
                    },
                ],
            )?;
            self.plot(&mut body, &title, svg);
        }
        body.push_str("</div>");
        // The first episode of every recorded controller and scenario, as a filmstrip.
        for f in files
            .iter()
            .filter(|f| f.extension().is_some_and(|e| e == "mcap"))
        {
            let name = f.file_stem().and_then(|n| n.to_str()).unwrap_or("?");
            let title = format!("{name}: filmstrip");
            let spec = filmstrip::StripSpec {
                scene_topic: "/robot/scene",
                contacts_topic: Some("/robot/contacts"),
                seconds: filmstrip::EPISODE_S,
            };
            let svg = filmstrip::from_recording(f, &spec)?;
            self.strip(&mut body, &title, svg);
        }
        let _ = writeln!(self.markdown, "## {}\n\n{md}\n", s.label);
        self.sections
            .push((format!("{}: evaluation", s.label), body));
        Ok(())
    }

    fn metrics_only(&mut self, s: &Source) -> Result<()> {
        if s.dir.join("clips.json").is_file() {
            return self.retargeting(s);
        }
        self.finish(s, "metrics", String::new(), 12)
    }

    /// Retargeting as a picture: the robot beside the scaled human, the error per
    /// keypoint, a few whole-set figures; every metric folds away below.
    fn retargeting(&mut self, s: &Source) -> Result<()> {
        let m = flat_metrics(&s.dir)?;
        let mut body = String::new();
        let preview = s.dir.join("preview.mcap");
        if preview.is_file() {
            let title = "first recorded clip: the robot (blue) and the scaled human (orange)";
            let spec = filmstrip::StripSpec {
                scene_topic: "/retarget/scene",
                contacts_topic: None,
                seconds: filmstrip::EPISODE_S,
            };
            let svg = filmstrip::from_recording(&preview, &spec)?;
            self.strip(&mut body, title, svg);
        }
        let per_keypoint: Vec<(String, f64)> = m
            .iter()
            .filter_map(|(k, v)| {
                let name = k.strip_prefix("overall.keypoint_errors_m.")?;
                Some((name.replace('_', " "), *v))
            })
            .collect();
        let title = "keypoint error over all frames (m)";
        body.push_str("<div class=\"plots\">");
        let svg = plots::bars(
            title,
            "mean distance to the scaled human (m)",
            &per_keypoint,
        )?;
        self.plot(&mut body, title, svg);
        body.push_str("</div><table><tr><th>whole set</th><th>value</th></tr>");
        for (key, what) in RETARGET_FIGURES {
            if let Some(v) = m.get(*key) {
                let _ = write!(body, "<tr><td>{what}</td><td>{}</td></tr>", fmt_num(*v));
            }
        }
        body.push_str("</table>");
        self.finish(s, "retargeting quality", body, 12)
    }
}

/// The retargeting figures the report shows in view (key, what it means).
const RETARGET_FIGURES: &[(&str, &str)] = &[
    ("clips", "clips"),
    ("frames", "frames"),
    ("overall.mean_keypoint_error_m", "mean keypoint error (m)"),
    (
        "overall.mean_fitted_keypoint_error_m",
        "mean error of the fitted keypoints (m)",
    ),
    (
        "overall.frames_at_joint_limit",
        "share of frames with a joint at its limit",
    ),
    ("overall.stance_skating_mps", "stance-foot skating (m/s)"),
    (
        "overall.max_penetration_m",
        "deepest ground penetration (m)",
    ),
];

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default()
}

fn counts(v: &serde_json::Value) -> Vec<u64> {
    v.as_array()
        .map(|a| a.iter().filter_map(|x| x.as_u64()).collect())
        .unwrap_or_default()
}

struct Timeline {
    active: Vec<(f64, f64)>,
    roll: Vec<(f64, f64)>,
    pitch: Vec<(f64, f64)>,
    /// The episode has a recovery policy to switch to.
    switching: bool,
}

fn read_timeline(p: &Path) -> Result<Timeline> {
    let mut r = csv::Reader::from_path(p).with_context(|| format!("reading {}", p.display()))?;
    let mut t = Timeline {
        active: Vec::new(),
        roll: Vec::new(),
        pitch: Vec::new(),
        switching: false,
    };
    for rec in r.records() {
        let rec = rec?;
        let f = |i: usize| rec.get(i).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN);
        let time = f(0);
        let active = rec.get(1).unwrap_or("");
        t.switching |= active == "goal_tracking" || active == "recovery";
        t.active
            .push((time, if active == "recovery" { 1.0 } else { 0.0 }));
        t.roll.push((time, f(2)));
        t.pitch.push((time, f(3)));
    }
    Ok(t)
}

fn fmt_num(v: f64) -> String {
    if v == v.trunc() && v.abs() < 1e9 {
        format!("{v:.0}")
    } else {
        format!("{v:.4}")
    }
}

/// The metrics as a table; long lists (per-clip figures) fold away under their count.
fn metrics_table(dir: &Path) -> Result<String> {
    let m = flat_metrics(dir)?;
    if m.is_empty() {
        return Ok(String::new());
    }
    let mut out = String::from("<table><tr><th>metric</th><th>value</th></tr>");
    for (k, v) in &m {
        let _ = write!(out, "<tr><td>{}</td><td>{}</td></tr>", esc(k), fmt_num(*v));
    }
    out.push_str("</table>");
    if m.len() > 30 {
        out = format!(
            "<details><summary>{} metrics</summary>{out}</details>",
            m.len()
        );
    }
    Ok(out)
}

/// The first `limit` whole-stage metrics as a Markdown table (per-clip rows are for the
/// page, not a CI comment).
fn metrics_markdown(dir: &Path, limit: usize) -> Result<String> {
    let mut m = flat_metrics(dir)?;
    m.retain(|k, _| !k.starts_with("per_clip."));
    let mut out = String::from("| metric | value |\n|---|---:|\n");
    for (k, v) in m.iter().take(limit) {
        let _ = writeln!(out, "| {k} | {} |", fmt_num(*v));
    }
    if m.len() > limit {
        let _ = writeln!(out, "\n({} more in metrics.json)", m.len() - limit);
    }
    Ok(out)
}

/// The pipe tables of a Markdown file as HTML tables; other lines become headings or
/// paragraphs.
pub fn markdown_tables_to_html(md: &str) -> String {
    let mut out = String::new();
    let mut in_table = false;
    let mut header = true;
    for line in md.lines() {
        let l = line.trim();
        if l.starts_with('|') {
            let cells: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
            if cells
                .iter()
                .all(|c| c.chars().all(|ch| ch == '-' || ch == ':'))
            {
                continue;
            }
            if !in_table {
                out.push_str("<table>");
                in_table = true;
                header = true;
            }
            let tag = if header { "th" } else { "td" };
            out.push_str("<tr>");
            for c in cells {
                let _ = write!(out, "<{tag}>{}</{tag}>", esc(c));
            }
            out.push_str("</tr>");
            header = false;
        } else {
            if in_table {
                out.push_str("</table>\n");
                in_table = false;
            }
            if let Some(h) = l.strip_prefix('#') {
                let _ = writeln!(out, "<h3>{}</h3>", esc(h.trim_start_matches('#').trim()));
            } else if !l.is_empty() {
                let _ = writeln!(out, "<p>{}</p>", esc(l));
            }
        }
    }
    if in_table {
        out.push_str("</table>\n");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_tables_become_html_tables() {
        let h = markdown_tables_to_html("## Table 2\n\n| a | b |\n|---|---:|\n| x<y | 1.5 |\n");
        assert!(h.contains("<h3>Table 2</h3>"), "{h}");
        assert!(
            h.contains("<tr><th>a</th><th>b</th></tr><tr><td>x&lt;y</td><td>1.5</td></tr>"),
            "{h}"
        );
    }

    #[test]
    fn plots_without_data_are_left_out() {
        let none = plots::lines(
            "t",
            "x",
            &[Series {
                name: "a".into(),
                points: vec![(0.0, f64::NAN)],
            }],
        )
        .unwrap();
        assert!(none.is_none());
        let some = plots::lines(
            "t",
            "x",
            &[Series {
                name: "a".into(),
                points: vec![(0.0, 1.0), (1.0, 2.0)],
            }],
        )
        .unwrap();
        let svg = some.unwrap();
        assert!(
            svg.starts_with("<svg") && svg.contains("<polyline"),
            "{svg}"
        );
    }
}
