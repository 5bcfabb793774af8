//! An evaluation's cells laid out as HWC-LoCo prints them: Table 2 as speeds x terrains
//! (success, goal tracking, v_x error, human-likeness per terrain, terrains two by two,
//! one row group per speed) and Table 3 as push directions, each measured row beside the
//! paper's row for the same cell.

use std::fmt::Write as _;

use serde_json::Value;

use super::html::esc;
use super::paper;
use crate::eval::Speed;

/// The paper's terrain order; others follow in the order the evaluation has them.
const PAPER_TERRAINS: [&str; 4] = ["flat", "obstacles", "slopes", "stairs"];
/// Terrains side by side in one block, as the paper prints them.
const PER_BLOCK: usize = 2;
const SPEEDS: [Speed; 4] = [Speed::Low, Speed::High, Speed::Forward, Speed::Stand];

/// The terrain and speed of a Table 2 scenario name (`<terrain>_<speed>`).
fn terrain_speed(scenario: &str) -> Option<(&str, Speed)> {
    let (terrain, speed) = scenario.rsplit_once('_')?;
    if terrain == "push" {
        return None;
    }
    SPEEDS
        .into_iter()
        .find(|s| s.name() == speed)
        .map(|s| (terrain, s))
}

/// The evaluated terrains (paper order first) and speeds (low, high, forward, stand).
fn grid(eval: &Value) -> (Vec<String>, Vec<Speed>) {
    let mut terrains: Vec<String> = Vec::new();
    let mut speeds: Vec<Speed> = Vec::new();
    for ctl in eval.as_object().into_iter().flat_map(|m| m.values()) {
        for sc in ctl.as_object().into_iter().flat_map(|m| m.keys()) {
            if let Some((t, s)) = terrain_speed(sc) {
                if !terrains.iter().any(|x| x == t) {
                    terrains.push(t.to_string());
                }
                if !speeds.contains(&s) {
                    speeds.push(s);
                }
            }
        }
    }
    let rank = |t: &String| PAPER_TERRAINS.iter().position(|p| p == t).unwrap_or(9);
    terrains.sort_by_key(|t| rank(t));
    speeds.sort();
    (terrains, speeds)
}

/// "(a) low speed: v_x 0 to 1, v_y -0.3 to 0.3, w_z -0.5 to 0.5".
fn speed_caption(i: usize, s: Speed) -> String {
    let [vx, vy, wz] = s.ranges();
    let r = |n: &str, [a, b]: [f64; 2]| format!("{n} {a} to {b}");
    let letter = (b'a' + i as u8) as char;
    format!(
        "({letter}) {} speed: {} m/s, {} m/s, {} rad/s",
        s.name(),
        r("v_x", vx),
        r("v_y", vy),
        r("w_z", wz)
    )
}

/// A measured value with its spread over seeds (left out where there is none).
fn with_std(m: &Value, key: &str, scale: f64, digits: usize) -> String {
    let Some(v) = m[key].as_f64() else {
        return "—".into();
    };
    match m[format!("{key}_std")].as_f64() {
        Some(sd) if sd > 0.0 => format!("{:.digits$} ± {:.digits$}", v * scale, sd * scale),
        _ => format!("{:.digits$}", v * scale),
    }
}

/// The four cells of one terrain for one measured controller.
fn measured_cells(m: &Value) -> [String; 4] {
    [
        with_std(m, "success_rate", 100.0, 1),
        with_std(m, "task_reward", 1.0, 2),
        with_std(m, "vx_abs_error", 1.0, 2),
        with_std(m, "human_likeness_mse", 1.0, 2),
    ]
}

/// The paper's cells for one terrain (it gives no velocity error).
fn paper_cells(p: Option<[f64; 3]>) -> [String; 4] {
    match p {
        Some([s, gt, hl]) => [
            format!("{s:.2}"),
            format!("{gt:.2}"),
            "—".into(),
            format!("{hl:.2}"),
        ],
        None => std::array::from_fn(|_| "—".to_string()),
    }
}

/// Table 2 as HTML (None when the evaluation has no terrain scenario).
pub fn table2_html(eval: &Value) -> Option<String> {
    let (terrains, speeds) = grid(eval);
    if terrains.is_empty() {
        return None;
    }
    let ctls = eval.as_object()?;
    let mut out = String::new();
    for block in terrains.chunks(PER_BLOCK) {
        out.push_str("<table class=\"paper\"><tr><th rowspan=\"2\">method</th>");
        for t in block {
            let _ = write!(out, "<th colspan=\"4\">{}</th>", esc(t));
        }
        out.push_str("</tr><tr>");
        for _ in block {
            out.push_str(
                "<th>success (%) ↑</th><th>goal tracking ↑</th><th>v_x error ↓</th>\
                 <th>human-like ↓</th>",
            );
        }
        out.push_str("</tr>");
        for (i, s) in speeds.iter().enumerate() {
            let _ = write!(
                out,
                "<tr class=\"group\"><td colspan=\"{}\">{}</td></tr>",
                1 + 4 * block.len(),
                esc(&speed_caption(i, *s))
            );
            for (name, ctl) in ctls {
                let row = block
                    .iter()
                    .map(|t| measured_cells(&ctl[format!("{t}_{}", s.name())]));
                push_row(&mut out, &esc(name), "", row);
            }
            for method in paper::table2_methods(s.name()) {
                let row = block
                    .iter()
                    .map(|t| paper_cells(paper::table2(method, s.name(), t)));
                push_row(
                    &mut out,
                    &format!("{method} (paper)"),
                    " class=\"ref\"",
                    row,
                );
            }
        }
        out.push_str("</table>");
    }
    Some(out)
}

fn push_row(out: &mut String, label: &str, class: &str, cells: impl Iterator<Item = [String; 4]>) {
    let _ = write!(out, "<tr{class}><td>{label}</td>");
    for c in cells.flatten() {
        let _ = write!(out, "<td>{c}</td>");
    }
    out.push_str("</tr>");
}

/// Table 2 as Markdown: one table per speed, a terrain per column, success · v_x error.
pub fn table2_markdown(eval: &Value) -> Option<String> {
    let (terrains, speeds) = grid(eval);
    if terrains.is_empty() {
        return None;
    }
    let ctls = eval.as_object()?;
    let mut out = String::new();
    for (i, s) in speeds.iter().enumerate() {
        let _ = write!(
            out,
            "{} (success % · v_x error m/s)\n\n| method |",
            speed_caption(i, *s)
        );
        for t in &terrains {
            let _ = write!(out, " {t} |");
        }
        let _ = write!(out, "\n|---|{}\n", "---:|".repeat(terrains.len()));
        for (name, ctl) in ctls {
            let _ = write!(out, "| {name} |");
            for t in &terrains {
                let m = &ctl[format!("{t}_{}", s.name())];
                let cell = match (m["success_rate"].as_f64(), m["vx_abs_error"].as_f64()) {
                    (Some(ok), Some(e)) => format!("{:.1} · {e:.2}", ok * 100.0),
                    _ => "—".into(),
                };
                let _ = write!(out, " {cell} |");
            }
            out.push('\n');
        }
        for method in paper::table2_methods(s.name()) {
            let _ = write!(out, "| {method} (paper) |");
            for t in &terrains {
                let cell = paper::table2(method, s.name(), t)
                    .map_or("—".to_string(), |[ok, _, _]| format!("{ok:.2}"));
                let _ = write!(out, " {cell} |");
            }
            out.push('\n');
        }
        out.push('\n');
    }
    Some(out)
}

/// The push directions evaluated (`push_<direction>`), in Table 3's order.
fn directions(eval: &Value) -> Vec<String> {
    let mut dirs: Vec<String> = Vec::new();
    for ctl in eval.as_object().into_iter().flat_map(|m| m.values()) {
        for sc in ctl.as_object().into_iter().flat_map(|m| m.keys()) {
            if let Some(d) = sc.strip_prefix("push_")
                && !dirs.iter().any(|x| x == d)
            {
                dirs.push(d.to_string());
            }
        }
    }
    let order = ["front", "back", "side", "spin"];
    dirs.sort_by_key(|d| order.iter().position(|o| o == d).unwrap_or(9));
    dirs
}

/// Table 3 as (HTML, Markdown): retention (%) per push direction, or None without pushes.
pub fn table3(eval: &Value) -> Option<(String, String)> {
    let dirs = directions(eval);
    if dirs.is_empty() {
        return None;
    }
    let ctls = eval.as_object()?;
    let mut html = String::from("<table class=\"paper\"><tr><th>method</th>");
    let mut md = String::from("| method |");
    for d in &dirs {
        let _ = write!(html, "<th>{} ↑</th>", esc(d));
        let _ = write!(md, " {d} |");
    }
    html.push_str("</tr>");
    let _ = write!(md, "\n|---|{}\n", "---:|".repeat(dirs.len()));
    for (name, ctl) in ctls {
        let _ = write!(html, "<tr><td>{}</td>", esc(name));
        let _ = write!(md, "| {name} |");
        for d in &dirs {
            let cell = with_std(&ctl[format!("push_{d}")], "success_rate", 100.0, 1);
            let _ = write!(html, "<td>{cell}</td>");
            let _ = write!(md, " {cell} |");
        }
        html.push_str("</tr>");
        md.push('\n');
    }
    for (method, _) in paper::TABLE3 {
        let _ = write!(html, "<tr class=\"ref\"><td>{method} (paper)</td>");
        let _ = write!(md, "| {method} (paper) |");
        for d in &dirs {
            let cell = paper::table3(method, d).map_or("—".to_string(), |v| format!("{v:.2}"));
            let _ = write!(html, "<td>{cell}</td>");
            let _ = write!(md, " {cell} |");
        }
        html.push_str("</tr>");
        md.push('\n');
    }
    html.push_str("</table>");
    Some((html, md))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn eval() -> Value {
        json!({
            "walker": {
                "stairs_low": {"success_rate": 0.5, "task_reward": 0.9, "vx_abs_error": 0.3},
                "flat_low": {"success_rate": 0.9, "success_rate_std": 0.01,
                             "task_reward": 1.1, "vx_abs_error": 0.2,
                             "human_likeness_mse": 1.5},
                "flat_high": {"success_rate": 0.8, "task_reward": 1.0, "vx_abs_error": 0.4},
                "push_spin": {"success_rate": 0.25},
                "push_front": {"success_rate": 0.75}
            }
        })
    }

    #[test]
    fn scenario_names_split_at_the_speed() {
        assert_eq!(terrain_speed("flat_low"), Some(("flat", Speed::Low)));
        assert_eq!(
            terrain_speed("stairs_up_high"),
            Some(("stairs_up", Speed::High))
        );
        assert_eq!(terrain_speed("push_front"), None);
        assert_eq!(terrain_speed("flat_fast"), None);
    }

    #[test]
    fn table2_puts_terrains_in_the_papers_order_beside_its_rows() {
        let h = table2_html(&eval()).unwrap();
        let (flat, stairs) = (h.find(">flat<").unwrap(), h.find(">stairs<").unwrap());
        assert!(flat < stairs, "{h}");
        assert!(
            h.contains("(a) low speed") && h.contains("(b) high speed"),
            "{h}"
        );
        assert!(
            h.contains("<td>walker</td><td>90.0 ± 1.0</td><td>1.10</td><td>0.20</td><td>1.50</td>"),
            "{h}"
        );
        // The paper's HWC-LoCo, low speed, flat and stairs.
        assert!(
            h.contains("<td>HWC-LoCo (paper)</td><td>100.00</td>"),
            "{h}"
        );
        assert!(h.contains("<td>99.98</td>"), "{h}");
        let md = table2_markdown(&eval()).unwrap();
        assert!(
            md.contains("| walker | 90.0 · 0.20 | 50.0 · 0.30 |"),
            "{md}"
        );
    }

    #[test]
    fn table3_orders_the_directions_as_the_paper() {
        let (h, md) = table3(&eval()).unwrap();
        assert!(h.find(">front ↑<").unwrap() < h.find(">spin ↑<").unwrap());
        assert!(md.contains("| walker | 75.0 | 25.0 |"), "{md}");
        assert!(md.contains("| HWC-LoCo (paper) | 99.13 | 96.64 |"), "{md}");
    }
}
