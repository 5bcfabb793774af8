//! The evaluation's numbers as metrics.json, Markdown tables (HWC-LoCo Table 2 and
//! Table 3 layouts) and long-format CSV. All three are written from the same summary, so
//! the tables hold exactly the numbers in metrics.json.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use serde_json::{Map, Value, json};

use super::{ScenarioResult, mean_std};

/// One scenario's results over the evaluation seeds.
pub struct Cell {
    pub controller: String,
    /// `flat_low`, `push_front`, ...
    pub scenario: String,
    pub is_push: bool,
    pub seeds: Vec<ScenarioResult>,
}

/// Metric name, mean and std over seeds (None where a metric is undefined).
fn summarize(seeds: &[ScenarioResult]) -> Vec<(&'static str, f64, f64)> {
    let mut out = Vec::new();
    let mut add = |name: &'static str, f: &dyn Fn(&ScenarioResult) -> Option<f64>| {
        let v: Vec<f64> = seeds.iter().filter_map(f).collect();
        if !v.is_empty() {
            let (m, s) = mean_std(&v);
            out.push((name, m, s));
        }
    };
    add("success_rate", &|r| Some(r.success_rate));
    add("task_reward", &|r| Some(r.task_reward));
    add("vx_abs_error", &|r| Some(r.vx_abs_error));
    add("vy_abs_error", &|r| Some(r.vy_abs_error));
    add("wz_abs_error", &|r| Some(r.wz_abs_error));
    add("human_likeness_mse", &|r| r.human_likeness_mse);
    add("zmp_phi", &|r| Some(r.zmp_phi));
    add("recovery_fraction", &|r| r.recovery_fraction);
    add("recovery_fraction_after_push", &|r| {
        r.recovery_fraction_after_push
    });
    add("lateral_drift_per_10m", &|r| r.lateral_drift_per_10m);
    add("nan_resets", &|r| Some(r.nan_resets as f64));
    out
}

/// `{controller: {scenario: {metric: mean, metric_std: std}}}`.
pub fn metrics(cells: &[Cell]) -> Value {
    let mut root = Map::new();
    for c in cells {
        let ctl = root
            .entry(c.controller.clone())
            .or_insert_with(|| Value::Object(Map::new()));
        let mut m = Map::new();
        for (name, mean, std) in summarize(&c.seeds) {
            m.insert(name.into(), json!(mean));
            m.insert(format!("{name}_std"), json!(std));
        }
        if let Value::Object(o) = ctl {
            o.insert(c.scenario.clone(), Value::Object(m));
        }
    }
    Value::Object(root)
}

fn pm(mean: f64, std: f64, percent: bool) -> String {
    if percent {
        format!("{:.2} ± {:.2}", 100.0 * mean, 100.0 * std)
    } else {
        format!("{mean:.3} ± {std:.3}")
    }
}

/// Table 2 (one row per controller and terrain/speed scenario) and Table 3 (stability
/// retention per push direction), as Markdown.
pub fn markdown(cells: &[Cell]) -> String {
    let mut s = String::new();
    s.push_str("## Locomotion (success rate %, goal tracking r_T per step, velocity error, human-likeness MSE, lateral drift at a straight command)\n\n");
    s.push_str("| controller | scenario | success rate (%) | goal tracking | v_x error (m/s) | human-like (MSE) | drift (m per 10 m) |\n");
    s.push_str("|---|---|---|---|---|---|---|\n");
    for c in cells.iter().filter(|c| !c.is_push) {
        let m: BTreeMap<&str, (f64, f64)> = summarize(&c.seeds)
            .into_iter()
            .map(|(n, a, b)| (n, (a, b)))
            .collect();
        let get = |k: &str, pct: bool| m.get(k).map_or("—".to_string(), |(a, b)| pm(*a, *b, pct));
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            c.controller,
            c.scenario,
            get("success_rate", true),
            get("task_reward", false),
            get("vx_abs_error", false),
            get("human_likeness_mse", false),
            get("lateral_drift_per_10m", false)
        ));
    }
    let pushes: Vec<&Cell> = cells.iter().filter(|c| c.is_push).collect();
    if !pushes.is_empty() {
        let success = |c: &Cell| Some(c.seeds.iter().map(|r| r.success_rate).collect());
        s.push_str("\n## Stability retention under impulse pushes while standing (%)\n\n");
        push_table(&mut s, &pushes, &success);
        let after = |c: &Cell| {
            c.seeds
                .iter()
                .map(|r| r.recovery_fraction_after_push)
                .collect::<Option<Vec<f64>>>()
        };
        if pushes.iter().any(|c| after(c).is_some()) {
            s.push_str("\n## Recovery policy share in the second after each push (%)\n\n");
            push_table(&mut s, &pushes, &after);
        }
    }
    s
}

/// One row per controller that has `value` (per seed), one column per push direction.
fn push_table(s: &mut String, pushes: &[&Cell], value: &dyn Fn(&Cell) -> Option<Vec<f64>>) {
    let mut dirs: Vec<&str> = Vec::new();
    let mut ctls: Vec<&str> = Vec::new();
    for c in pushes {
        if !dirs.contains(&c.scenario.as_str()) {
            dirs.push(&c.scenario);
        }
        if !ctls.contains(&c.controller.as_str()) && value(c).is_some() {
            ctls.push(&c.controller);
        }
    }
    s.push_str("| controller |");
    for d in &dirs {
        s.push_str(&format!(" {} |", d.trim_start_matches("push_")));
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(dirs.len()));
    s.push('\n');
    for ctl in ctls {
        s.push_str(&format!("| {ctl} |"));
        for d in &dirs {
            let v = pushes
                .iter()
                .find(|c| c.controller == ctl && c.scenario == *d)
                .and_then(|c| value(c))
                .map_or("—".to_string(), |v| {
                    let (m, sd) = mean_std(&v);
                    pm(m, sd, true)
                });
            s.push_str(&format!(" {v} |"));
        }
        s.push('\n');
    }
}

/// Long format: controller, scenario, metric, mean, std.
pub fn write_csv(path: &Path, cells: &[Cell]) -> Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(["controller", "scenario", "metric", "mean", "std"])?;
    for c in cells {
        for (name, mean, std) in summarize(&c.seeds) {
            w.write_record([
                c.controller.as_str(),
                c.scenario.as_str(),
                name,
                &format!("{mean}"),
                &format!("{std}"),
            ])?;
        }
    }
    w.flush()?;
    Ok(())
}
