//! Env 0 of a batch as an MCAP recording that Foxglove opens.

use anyhow::Result;

use crate::env::locomotion::EnvFrame;
use crate::robot::spec::Robot;
use crate::sim::terrain::Terrain;

/// Env 0 as MCAP that Foxglove opens: the robot as a skeleton and the terrain around it
/// (`foxglove.SceneUpdate`), the base frame (`foxglove.FrameTransforms`), and joint states,
/// commands, foot contacts and the ZMP on JSON channels; with `active`, the name of the
/// policy acting at each frame on `/controller/active_policy`.
pub fn record(
    path: &std::path::Path,
    robot: &Robot,
    terrain: &Terrain,
    hz: f64,
    frames: &[EnvFrame],
    active: Option<&[String]>,
) -> Result<()> {
    use crate::record::{Recorder, scene};
    use serde_json::json;
    let m = &robot.model;
    let mut rec = Recorder::create(path)?;
    let scene_ch = rec.channel("/robot/scene", scene::SCENE_UPDATE, &scene::scene_schema())?;
    let terrain_ch = rec.channel(
        "/terrain/scene",
        scene::SCENE_UPDATE,
        &scene::scene_schema(),
    )?;
    let tf_ch = rec.channel(
        "/tf",
        scene::FRAME_TRANSFORMS,
        &scene::frame_transforms_schema(),
    )?;
    let array = json!({"type": "array", "items": {"type": "number"}});
    let state_ch = rec.channel(
        "/robot/joint_states",
        "hwcpipe.JointStates",
        &json!({"type": "object", "properties": {
            "names": {"type": "array", "items": {"type": "string"}}, "position": array}}),
    )?;
    let cmd_ch = rec.channel(
        "/robot/command",
        "hwcpipe.Command",
        &json!({"type": "object", "properties": {
            "vx": {"type": "number"}, "vy": {"type": "number"}, "wz": {"type": "number"}}}),
    )?;
    let contact_ch = rec.channel(
        "/robot/contacts",
        "hwcpipe.Contacts",
        &json!({"type": "object", "properties": {
            "feet": {"type": "array"}, "base_force": array}}),
    )?;
    let zmp_ch = rec.channel(
        "/robot/zmp",
        "hwcpipe.Zmp",
        &json!({"type": "object", "properties": {
            "phi": {"type": "number"}, "offset_x": {"type": "number"}, "offset_y": {"type": "number"}}}),
    )?;
    let active_ch = match active {
        Some(_) => Some(rec.channel(
            "/controller/active_policy",
            "hwcpipe.ActivePolicy",
            &json!({"type": "object", "properties": {"policy": {"type": "string"}}}),
        )?),
        None => None,
    };
    if let Some(first) = frames.first() {
        let c = first.base.translation.vector;
        if terrain.grid.is_some() {
            rec.write(
                terrain_ch,
                0,
                &scene::update(vec![scene::terrain_patch(
                    "terrain",
                    (c.x, c.y),
                    3.0,
                    0.1,
                    |x, y| terrain.height_at(x, y),
                )]),
            )?;
        }
    }
    let names = m.dof_names();
    let foot_names: Vec<String> = robot
        .control
        .iter()
        .flat_map(|c| c.feet.iter().map(|&f| m.links[f].name.clone()))
        .collect();
    for (k, f) in frames.iter().enumerate() {
        let t = (k as f64 / hz * 1e9) as u64;
        let lp = m.forward(&f.q, &f.base);
        let segments = scene::link_segments(m, &lp);
        let soles: Vec<[f64; 3]> = f.feet.iter().map(|(p, _)| [p.x, p.y, p.z]).collect();
        rec.write(
            scene_ch,
            t,
            &scene::update(vec![scene::skeleton(
                "robot",
                t,
                &segments,
                &soles,
                (0.2, 0.5, 1.0),
            )]),
        )?;
        rec.write(tf_ch, t, &scene::transform(t, "base", &f.base))?;
        rec.write(state_ch, t, &json!({"names": names, "position": f.q}))?;
        rec.write(
            cmd_ch,
            t,
            &json!({"vx": f.command[0], "vy": f.command[1], "wz": f.command[2]}),
        )?;
        let feet: Vec<serde_json::Value> = f
            .feet
            .iter()
            .zip(&foot_names)
            .map(|((p, force), name)| {
                json!({"link": name, "position": [p.x, p.y, p.z], "force": [force.x, force.y, force.z],
                       "in_contact": force.z > crate::sim::zmp::CONTACT_FORCE_N})
            })
            .collect();
        let bf = f.base_force;
        rec.write(
            contact_ch,
            t,
            &json!({"feet": feet, "base_force": [bf.x, bf.y, bf.z]}),
        )?;
        rec.write(
            zmp_ch,
            t,
            &json!({"phi": f.phi, "offset_x": f.zmp_offset[0], "offset_y": f.zmp_offset[1]}),
        )?;
        if let (Some(ch), Some(names)) = (active_ch, active)
            && let Some(name) = names.get(k)
        {
            rec.write(ch, t, &json!({ "policy": name }))?;
        }
    }
    rec.finish()
}
