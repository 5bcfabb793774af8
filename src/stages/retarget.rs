//! `kind = "retarget"`: the clips of a fetched motion set, retargeted to a robot, as the
//! expert data of the motion prior (HWC-LoCo A.1, A.6).
//!
//! Outputs: `clips.safetensors` (per clip `<name>.<field>`, f32: root_pos [T,3],
//! root_quat_xyzw [T,4], dof_pos [T,n], dof_vel [T,n], keypoints_base [T,12,3],
//! base_lin_vel [T,3], base_ang_vel [T,3], roll [T], pitch [T]), `clips.json` (names,
//! labels, rates, frame counts, joint and keypoint names) and `metrics.json` (quality per
//! clip and overall).

use std::collections::BTreeMap;

use anyhow::{Context, Result, anyhow};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::Deserialize;
use serde_json::json;

use crate::artifacts::expert_clips::{self, ClipSource};
use crate::core::cancel::Interrupted;
use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::motion::retarget::{Quality, Retargeter, RobotClip};
use crate::motion::{amc, asf};
use crate::pipeline::stage::{InputDecl, InputKind, Params, Stage, StageCtx, StageKind};
use crate::robot::spec;

pub struct RetargetKind;

#[derive(Deserialize, JsonSchema)]
struct RetargetParams {
    robot: String,
    motions: String,
    /// Only clips with these labels (default: all).
    #[serde(default)]
    labels: Vec<String>,
    /// How many clips (from the first) `preview.mcap` shows, human beside robot.
    #[serde(default = "default_record")]
    record: usize,
}

fn default_record() -> usize {
    3
}

struct RetargetStage {
    robot: String,
    motions: String,
    labels: Vec<String>,
    record: usize,
}

impl StageKind for RetargetKind {
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        generator.subschema_for::<RetargetParams>()
    }

    fn name(&self) -> &'static str {
        "retarget"
    }

    fn summary(&self) -> &'static str {
        "retargets a fetched motion set to a robot: joint trajectories, keypoints, quality metrics"
    }

    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>> {
        let p: RetargetParams = params.decode()?;
        const KNOWN: [&str; 5] = ["walk", "jog", "run", "stand", "turn"];
        let bad: Vec<Diagnostic> = p
            .labels
            .iter()
            .enumerate()
            .filter(|(_, l)| !KNOWN.contains(&l.as_str()))
            .map(|(i, l)| {
                params.error(
                    &[Seg::Key("labels".into()), Seg::Index(i)],
                    format!("unknown label `{l}` (labels: {})", KNOWN.join(", ")),
                )
            })
            .collect();
        if !bad.is_empty() {
            return Err(bad);
        }
        Ok(Box::new(RetargetStage {
            robot: p.robot,
            motions: p.motions,
            labels: p.labels,
            record: p.record,
        }))
    }
}

#[derive(Deserialize)]
struct MotionsJson {
    frame_rate_hz: f64,
    clips: Vec<ClipJson>,
}

#[derive(Deserialize)]
struct ClipJson {
    name: String,
    subject: String,
    label: String,
    asf: String,
    amc: String,
    frames: [usize; 2],
}

impl Stage for RetargetStage {
    fn inputs(&self) -> Vec<InputDecl> {
        vec![
            InputDecl::param("robot", &self.robot, super::ROBOT),
            InputDecl::param("motions", &self.motions, InputKind::Path).from(&["fetch_motions"]),
        ]
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let robot = spec::load_robot_input(ctx.input("robot")?)?;
        let rt = Retargeter::new(&robot).map_err(|e| anyhow!("{e}"))?;
        let dir = ctx.input("motions")?;
        let listing: MotionsJson = serde_json::from_str(
            &std::fs::read_to_string(dir.join("motions.json")).with_context(|| {
                format!(
                    "{} has no motions.json (is it a fetch_motions output?)",
                    dir.display()
                )
            })?,
        )
        .context("motions.json")?;
        let clips: Vec<&ClipJson> = listing
            .clips
            .iter()
            .filter(|c| self.labels.is_empty() || self.labels.contains(&c.label))
            .collect();
        if clips.is_empty() {
            return Err(anyhow!(
                "no clip of the motion set has one of the labels {:?}",
                self.labels
            ));
        }
        let mut skeletons = BTreeMap::new();
        for c in &clips {
            if !skeletons.contains_key(&c.subject) {
                let text =
                    std::fs::read_to_string(dir.join(&c.asf)).with_context(|| c.asf.clone())?;
                skeletons.insert(c.subject.clone(), asf::parse(&c.asf, &text)?);
            }
        }
        // Clips are independent: retarget them in parallel, collect in manifest order.
        let done = std::sync::atomic::AtomicU64::new(0);
        let total = clips.len() as u64;
        let results: Vec<Result<RobotClip>> = ctx.pool()?.install(|| {
            clips
                .par_iter()
                .enumerate()
                .map(|(i, c)| {
                    if ctx.cancelled() {
                        return Err(Interrupted.into());
                    }
                    let skel = &skeletons[&c.subject];
                    let text =
                        std::fs::read_to_string(dir.join(&c.amc)).with_context(|| c.amc.clone())?;
                    let motion = amc::parse(&c.amc, &text, skel)?;
                    let out = rt
                        .retarget(
                            skel,
                            &motion,
                            c.frames,
                            listing.frame_rate_hz,
                            i < self.record,
                        )
                        .map_err(|e| anyhow!("{}: {e}", c.name))?;
                    let n = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
                    ctx.set_progress(n, total, &c.name);
                    Ok(out)
                })
                .collect()
        });
        let results: Vec<RobotClip> = results.into_iter().collect::<Result<_>>()?;

        let sources: Vec<ClipSource<'_>> = clips
            .iter()
            .map(|c| ClipSource {
                name: &c.name,
                label: &c.label,
                source_frames: c.frames,
            })
            .collect();
        expert_clips::write(&ctx.out_dir, &robot, &sources, &results)?;
        if self.record > 0 {
            record_preview(&ctx.out_dir.join("preview.mcap"), &robot, &clips, &results)?;
        }
        crate::core::files::write(
            ctx.out_dir.join("metrics.json"),
            serde_json::to_string_pretty(&metrics(&clips, &results))?,
        )?;
        Ok(())
    }
}

/// Quality per clip, the mean over all clips, and the mean over walking clips (the
/// figures the targets are stated for).
fn metrics(clips: &[&ClipJson], results: &[RobotClip]) -> serde_json::Value {
    let per_clip: serde_json::Map<String, serde_json::Value> = clips
        .iter()
        .zip(results)
        .map(|(c, r)| {
            (
                c.name.clone(),
                serde_json::to_value(&r.quality).unwrap_or_default(),
            )
        })
        .collect();
    // Means of every figure (maxima for the worst-case ones) over a subset of the clips.
    let summary = |keep: &dyn Fn(&ClipJson) -> bool| -> serde_json::Value {
        let chosen: Vec<&Quality> = clips
            .iter()
            .zip(results)
            .filter(|(c, _)| keep(c))
            .map(|(_, r)| &r.quality)
            .collect();
        if chosen.is_empty() {
            return json!({});
        }
        let n = chosen.len() as f64;
        let mean = |f: fn(&Quality) -> f64| chosen.iter().map(|q| f(q)).sum::<f64>() / n;
        let max = |f: fn(&Quality) -> f64| chosen.iter().map(|q| f(q)).fold(0.0, f64::max);
        let mut per_keypoint = serde_json::Map::new();
        if let Some(first) = chosen.first() {
            for (k, (name, _)) in first.keypoint_errors_m.iter().enumerate() {
                let e = chosen
                    .iter()
                    .filter_map(|q| q.keypoint_errors_m.get(k).map(|p| p.1))
                    .sum::<f64>()
                    / n;
                per_keypoint.insert(name.clone(), json!(e));
            }
        }
        json!({
            "mean_keypoint_error_m": mean(|q| q.mean_keypoint_error_m),
            "max_keypoint_error_m": max(|q| q.max_keypoint_error_m),
            "mean_fitted_keypoint_error_m": mean(|q| q.mean_fitted_keypoint_error_m),
            "keypoint_errors_m": per_keypoint,
            "frames_at_joint_limit": mean(|q| q.frames_at_joint_limit),
            "stance_skating_mps": mean(|q| q.stance_skating_mps),
            "max_penetration_m": max(|q| q.max_penetration_m),
            "velocity_spike_frames": mean(|q| q.velocity_spike_frames),
        })
    };
    json!({
        "clips": results.len(),
        "frames": results.iter().map(|r| r.dof_pos.len()).sum::<usize>(),
        "overall": summary(&|_| true),
        "walk": summary(&|c| c.label == "walk"),
        "per_clip": per_clip,
    })
}

/// `preview.mcap`: the recorded clips one after another (1 s apart), the robot's links as
/// a skeleton and its keypoints as spheres, the scaled human beside it, and the clip name.
fn record_preview(
    path: &std::path::Path,
    robot: &spec::Robot,
    clips: &[&ClipJson],
    results: &[RobotClip],
) -> Result<()> {
    use crate::record::{Recorder, scene};
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
    let m = &robot.model;
    let mut rec = Recorder::create(path)?;
    let scene_ch = rec.channel(
        "/retarget/scene",
        scene::SCENE_UPDATE,
        &scene::scene_schema(),
    )?;
    let clip_ch = rec.channel(
        "/retarget/clip",
        "hwcpipe.Clip",
        &json!({"type": "object", "properties": {"name": {"type": "string"}, "label": {"type": "string"}, "frame": {"type": "integer"}}}),
    )?;
    let mut t0 = 0u64;
    for (c, r) in clips.iter().zip(results) {
        let Some(human) = &r.human_preview else {
            continue;
        };
        let step_ns = (1e9 / r.rate_hz) as u64;
        for (k, (q, hum)) in r.dof_pos.iter().zip(human).enumerate() {
            let t = t0 + k as u64 * step_ns;
            let [x, y, z] = r.root_pos[k];
            let [qx, qy, qz, qw] = r.root_quat_xyzw[k];
            let base = Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz)),
            );
            let lp = m.forward(q, &base);
            let p3 = |p: Point3<f64>| [p.x, p.y, p.z];
            let segments = scene::link_segments(m, &lp);
            let kps: Vec<[f64; 3]> = robot
                .control
                .iter()
                .flat_map(|ctl| &ctl.keypoints)
                .map(|kp| p3(lp[kp.link] * Point3::from(kp.offset)))
                .collect();
            let ents = vec![
                scene::skeleton("robot", t, &segments, &kps, (0.2, 0.5, 1.0)),
                scene::skeleton("human", t, hum, &[], (1.0, 0.5, 0.2)),
            ];
            rec.write(scene_ch, t, &scene::update(ents))?;
            rec.write(
                clip_ch,
                t,
                &json!({"name": c.name, "label": c.label, "frame": k}),
            )?;
        }
        t0 += r.dof_pos.len() as u64 * step_ns + 1_000_000_000;
    }
    rec.finish()
}
