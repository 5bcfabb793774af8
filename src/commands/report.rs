//! `hwcpipe report`: the pipeline's report page with a section on this run of it.

use std::path::Path;

use anyhow::{Context, Result, bail};

use super::workspace::Workspace;
use crate::pipeline::config::display_path;
use crate::pipeline::hash::short;
use crate::pipeline::lock::{self, LockFile};
use crate::pipeline::plan::{Planner, StageStatus, statuses};
use crate::pipeline::store::Store;

/// Writes `<store>/reports/<pipeline>.html` (and `.md`) from the pipeline's last `report`
/// stage, with a section on this run of the pipeline, and prints the page's path.
pub fn report(ws: &Workspace, pipeline: Option<&Path>, sets: &[String], open: bool) -> Result<i32> {
    let (p, dag) = ws.load(pipeline, sets)?;
    let store = Store::existing(ws.store_dir.clone());
    let lock = LockFile::read_if_exists(&lock::lock_path(&p.file))?;
    let planner = Planner::new(&p);
    let all = statuses(&planner, &dag, &store, lock.as_ref(), false);
    let Some(id) = dag
        .order
        .iter()
        .rev()
        .find(|id| p.stages[*id].kind == "report")
    else {
        bail!(
            "{}: no stage of kind `report` in this pipeline",
            display_path(&ws.root, &p.file)
        );
    };
    let Some((_, StageStatus::UpToDate { entry, .. })) = all.iter().find(|(s, _)| s == id) else {
        bail!(
            "stage {id} is not up to date: run `hwcpipe run {}` first",
            display_path(&ws.root, &p.file)
        );
    };
    let dir = store.object_dir(&entry.output);
    let page = std::fs::read_to_string(dir.join("report.html"))
        .with_context(|| format!("stage {id}: reading its report.html"))?;
    let summary = std::fs::read_to_string(dir.join("summary.md")).unwrap_or_default();
    let mut html = String::from(
        "<section id=\"run\"><h2>Pipeline</h2><table><tr><th>stage</th><th>kind</th>\
         <th>needs</th><th>key</th><th>status</th><th>run time (s)</th></tr>",
    );
    let mut md = String::from(
        "\n## Pipeline\n\n| stage | kind | key | status | run time (s) |\n|---|---|---|---|---:|\n",
    );
    for (sid, st) in &all {
        let (key, status, secs) = match st {
            StageStatus::UpToDate { key, entry } => (
                short(key).to_string(),
                "up to date (cached)",
                entry.seconds.map_or("-".to_string(), |s| format!("{s:.1}")),
            ),
            StageStatus::NeverRun => ("-".into(), "never run", "-".into()),
            StageStatus::Stale { key, .. } => (
                key.as_deref().map_or("-".into(), |k| short(k).to_string()),
                "stale",
                "-".into(),
            ),
        };
        let kind = &p.stages[sid].kind;
        let needs = dag.parents(sid).join(", ");
        let e = crate::report::esc;
        html.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td><code>{key}</code></td><td>{status}</td>\
             <td>{secs}</td></tr>",
            e(sid),
            e(kind),
            e(&needs)
        ));
        md.push_str(&format!(
            "| {sid} | {kind} | `{key}` | {status} | {secs} |\n"
        ));
    }
    html.push_str("</table></section>\n");
    // The headline's line: the run time of every stage that ran, and their sum.
    let ran: Vec<(String, f64)> = all
        .iter()
        .filter_map(|(sid, st)| match st {
            StageStatus::UpToDate { entry, .. } => entry.seconds.map(|s| (sid.clone(), s)),
            _ => None,
        })
        .collect();
    let times = if ran.is_empty() {
        String::new()
    } else {
        let list: Vec<String> = ran
            .iter()
            .map(|(sid, s)| format!("{} {s:.0} s", crate::report::esc(sid)))
            .collect();
        format!(
            "<p>Stage run times (when each last ran; stages that ran together overlap): {}; \
             sum {:.0} s.</p>",
            list.join(", "),
            ran.iter().map(|(_, s)| s).sum::<f64>()
        )
    };
    let out_dir = store.dir.join("reports");
    std::fs::create_dir_all(&out_dir)?;
    let out = out_dir.join(format!("{}.html", p.name));
    crate::pipeline::store::write_atomic(
        &out,
        crate::report::with_run_section(&page, &html, &times).as_bytes(),
    )?;
    crate::pipeline::store::write_atomic(
        &out_dir.join(format!("{}.md", p.name)),
        format!("{summary}{md}").as_bytes(),
    )?;
    println!("{}", out.display());
    if open {
        let _ = std::process::Command::new("xdg-open").arg(&out).status();
    }
    Ok(0)
}
