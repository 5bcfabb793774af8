//! Filmstrips: a recorded episode as stick figures every half second, a side view (x-z)
//! above a top view (x-y), drawn as inline SVG from the recording's `foxglove.SceneUpdate`
//! skeletons and its foot contacts, so a reader sees a walk or a fall without Foxglove.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};

/// One stick figure: an entity of the scene (`robot`, `human`) as line segments.
struct Figure {
    id: String,
    segments: Vec<([f64; 3], [f64; 3])>,
}

/// The scene at one instant, and the feet in contact then.
struct Frame {
    t: f64,
    figures: Vec<Figure>,
    contacts: Vec<[f64; 3]>,
}

/// Seconds between the panels of a strip.
pub const EVERY_S: f64 = 0.5;
/// The longest stretch a full strip shows (s): an evaluation episode.
pub const EPISODE_S: f64 = 12.0;
/// A gap this long between scene messages ends the first episode (the retargeting
/// preview puts its clips 1 s apart).
const GAP_S: f64 = 0.5;

/// What a strip is drawn from: a recording's scene and contact topics, and how much of
/// its first episode to show.
pub struct StripSpec<'a> {
    pub scene_topic: &'a str,
    /// Carries `{"feet": [{"position", "in_contact"}]}`.
    pub contacts_topic: Option<&'a str>,
    /// The strip ends after this many seconds.
    pub seconds: f64,
}

/// The strip of `path`'s first episode, or None when the recording has no such scene.
pub fn from_recording(path: &Path, spec: &StripSpec<'_>) -> Result<Option<String>> {
    let frames = read(path, spec)?;
    Ok(draw(&frames))
}

fn read(path: &Path, spec: &StripSpec<'_>) -> Result<Vec<Frame>> {
    let (scene_topic, contacts_topic) = (spec.scene_topic, spec.contacts_topic);
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut frames: Vec<Frame> = Vec::new();
    let mut contacts: Vec<(u64, Vec<[f64; 3]>)> = Vec::new();
    let mut next_s = 0.0;
    let mut last_s: Option<f64> = None;
    let stream = mcap::MessageStream::new(&bytes).with_context(|| format!("{}", path.display()))?;
    for msg in stream {
        let msg = msg.with_context(|| format!("{}", path.display()))?;
        let topic = msg.channel.topic.as_str();
        let t = msg.log_time as f64 * 1e-9;
        if Some(topic) == contacts_topic {
            let v = message_json(path, topic, &msg.data)?;
            let feet = v["feet"].as_array().into_iter().flatten();
            let down = feet
                .filter(|f| f["in_contact"].as_bool() == Some(true))
                .filter_map(|f| point3(&f["position"]))
                .collect();
            contacts.push((msg.log_time, down));
            continue;
        }
        if topic != scene_topic {
            continue;
        }
        if last_s.is_some_and(|l| t - l > GAP_S) || t > spec.seconds + 1e-9 {
            break;
        }
        last_s = Some(t);
        if t + 1e-9 < next_s {
            continue;
        }
        next_s += EVERY_S;
        let v = message_json(path, topic, &msg.data)?;
        let figures = v["entities"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|e| Figure {
                id: e["id"].as_str().unwrap_or("").to_string(),
                segments: segments(&e["lines"]),
            })
            .collect();
        frames.push(Frame {
            t,
            figures,
            contacts: Vec::new(),
        });
    }
    // Contacts are written after the scene of the same instant: match them by time.
    for f in &mut frames {
        let ns = (f.t * 1e9).round() as u64;
        if let Some((_, c)) = contacts.iter().find(|(t, _)| t.abs_diff(ns) < 1_000) {
            f.contacts = c.clone();
        }
    }
    Ok(frames)
}

fn message_json(path: &Path, topic: &str, data: &[u8]) -> Result<serde_json::Value> {
    serde_json::from_slice(data)
        .with_context(|| format!("{}: a message on {topic} is not JSON", path.display()))
}

fn point3(v: &serde_json::Value) -> Option<[f64; 3]> {
    match v {
        serde_json::Value::Array(a) if a.len() == 3 => {
            Some([a[0].as_f64()?, a[1].as_f64()?, a[2].as_f64()?])
        }
        serde_json::Value::Object(_) => {
            Some([v["x"].as_f64()?, v["y"].as_f64()?, v["z"].as_f64()?])
        }
        _ => None,
    }
}

/// The segments of an entity's line lists (type 2: consecutive point pairs).
fn segments(lines: &serde_json::Value) -> Vec<([f64; 3], [f64; 3])> {
    let mut out = Vec::new();
    for l in lines.as_array().into_iter().flatten() {
        let pts: Vec<[f64; 3]> = l["points"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(point3)
            .collect();
        out.extend(pts.chunks_exact(2).map(|p| (p[0], p[1])));
    }
    out
}

/// Pixels per metre, panel width and the heights of the two views.
const SCALE: f64 = 55.0;
const PANEL_W: f64 = 80.0;
const SIDE_H: f64 = 120.0;
const TOP_H: f64 = 80.0;
const LABEL_H: f64 = 26.0;

fn colour(id: &str) -> &'static str {
    match id {
        "human" => "#e8833a",
        _ => "#3366cc",
    }
}

fn draw(frames: &[Frame]) -> Option<String> {
    let first = frames.first()?;
    let centre = |f: &Frame| -> [f64; 2] {
        let pts: Vec<&[f64; 3]> = f
            .figures
            .iter()
            .filter(|g| g.id != "human")
            .flat_map(|g| g.segments.iter().flat_map(|(a, b)| [a, b]))
            .collect();
        let n = pts.len().max(1) as f64;
        [
            pts.iter().map(|p| p[0]).sum::<f64>() / n,
            pts.iter().map(|p| p[1]).sum::<f64>() / n,
        ]
    };
    let origin = centre(first);
    let w = PANEL_W * frames.len() as f64;
    let h = SIDE_H + TOP_H + LABEL_H;
    let mut s = String::new();
    let _ = write!(
        s,
        "<svg class=\"filmstrip\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" \
         height=\"{h:.0}\" viewBox=\"0 0 {w:.0} {h:.0}\" font-family=\"sans-serif\" \
         font-size=\"10\"><rect width=\"{w:.0}\" height=\"{h:.0}\" fill=\"#fff\"/>"
    );
    let ground = SIDE_H - 8.0;
    for (k, f) in frames.iter().enumerate() {
        let x0 = PANEL_W * k as f64;
        let [cx, cy] = centre(f);
        // Side view: x along the panel (about the figure's own centre), z up from the ground.
        let side = |p: &[f64; 3]| {
            (
                x0 + PANEL_W / 2.0 + SCALE * (p[0] - cx),
                ground - SCALE * p[2],
            )
        };
        // Top view: x to the right, y up, about the figure's centre.
        let top = |p: &[f64; 3]| {
            (
                x0 + PANEL_W / 2.0 + SCALE * (p[0] - cx),
                SIDE_H + TOP_H / 2.0 - SCALE * (p[1] - cy),
            )
        };
        let _ = write!(
            s,
            "<line x1=\"{x0:.0}\" y1=\"{ground:.0}\" x2=\"{:.0}\" y2=\"{ground:.0}\" stroke=\"#999\"/>\
             <line x1=\"{x0:.0}\" y1=\"0\" x2=\"{x0:.0}\" y2=\"{h:.0}\" stroke=\"#eee\"/>",
            x0 + PANEL_W
        );
        for g in &f.figures {
            for view in [&side as &dyn Fn(&[f64; 3]) -> (f64, f64), &top] {
                let mut d = String::new();
                for (a, b) in &g.segments {
                    let (ax, ay) = view(a);
                    let (bx, by) = view(b);
                    let _ = write!(d, "M{ax:.1} {ay:.1}L{bx:.1} {by:.1}");
                }
                let _ = write!(
                    s,
                    "<path d=\"{d}\" stroke=\"{}\" stroke-width=\"2\" fill=\"none\" \
                     stroke-linecap=\"round\"/>",
                    colour(&g.id)
                );
            }
        }
        for c in &f.contacts {
            for (px, py) in [side(c), top(c)] {
                let _ = write!(
                    s,
                    "<circle cx=\"{px:.1}\" cy=\"{py:.1}\" r=\"3\" fill=\"#d22\"/>"
                );
            }
        }
        let _ = write!(
            s,
            "<text x=\"{:.0}\" y=\"{:.0}\" text-anchor=\"middle\">{:.1} s</text>\
             <text x=\"{:.0}\" y=\"{:.0}\" text-anchor=\"middle\" fill=\"#666\">x {:+.1} m</text>",
            x0 + PANEL_W / 2.0,
            SIDE_H + TOP_H + 10.0,
            f.t,
            x0 + PANEL_W / 2.0,
            SIDE_H + TOP_H + 22.0,
            cx - origin[0]
        );
    }
    s.push_str("</svg>");
    Some(s)
}
