//! Env 0 of a batch as an MCAP recording that Foxglove opens.

use anyhow::Result;
use serde_json::json;

use crate::env::locomotion::EnvFrame;
use crate::record::{Recorder, scene};
use crate::robot::model::KinematicModel;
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
    let m = &robot.model;
    let mut rec = Recorder::create(path)?;
    let ch = Channels::open(&mut rec, active.is_some())?;
    if let Some(first) = frames.first()
        && terrain.grid.is_some()
    {
        write_terrain(&mut rec, ch.terrain, terrain, first)?;
    }
    let names = m.dof_names();
    let foot_names: Vec<String> = robot
        .control
        .iter()
        .flat_map(|c| c.feet.iter().map(|&f| m.links[f].name.clone()))
        .collect();
    for (k, f) in frames.iter().enumerate() {
        let t = (k as f64 / hz * 1e9) as u64;
        write_pose(&mut rec, &ch, m, t, f)?;
        write_readings(&mut rec, &ch, &names, &foot_names, t, f)?;
        if let (Some(ch), Some(names)) = (ch.active, active)
            && let Some(name) = names.get(k)
        {
            rec.write(ch, t, &json!({ "policy": name }))?;
        }
    }
    rec.finish()
}

/// The recording's channels, registered in this order (the MCAP's channel ids).
struct Channels {
    scene: u16,
    terrain: u16,
    tf: u16,
    state: u16,
    cmd: u16,
    contact: u16,
    zmp: u16,
    active: Option<u16>,
}

impl Channels {
    fn open(rec: &mut Recorder, with_active: bool) -> Result<Channels> {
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
        let active_ch = if with_active {
            Some(rec.channel(
                "/controller/active_policy",
                "hwcpipe.ActivePolicy",
                &json!({"type": "object", "properties": {"policy": {"type": "string"}}}),
            )?)
        } else {
            None
        };
        Ok(Channels {
            scene: scene_ch,
            terrain: terrain_ch,
            tf: tf_ch,
            state: state_ch,
            cmd: cmd_ch,
            contact: contact_ch,
            zmp: zmp_ch,
            active: active_ch,
        })
    }
}

/// The terrain around the first frame's base, once (a 3 m patch at 0.1 m).
fn write_terrain(rec: &mut Recorder, ch: u16, terrain: &Terrain, first: &EnvFrame) -> Result<()> {
    let c = first.base.translation.vector;
    rec.write(
        ch,
        0,
        &scene::update(vec![scene::terrain_patch(
            "terrain",
            (c.x, c.y),
            3.0,
            0.1,
            |x, y| terrain.height_at(x, y),
        )]),
    )
}

/// The robot at time `t` (ns): its skeleton with the soles, and the base frame.
fn write_pose(
    rec: &mut Recorder,
    ch: &Channels,
    m: &KinematicModel,
    t: u64,
    f: &EnvFrame,
) -> Result<()> {
    let lp = m.forward(&f.q, &f.base);
    let segments = scene::link_segments(m, &lp);
    let soles: Vec<[f64; 3]> = f.feet.iter().map(|(p, _)| [p.x, p.y, p.z]).collect();
    rec.write(
        ch.scene,
        t,
        &scene::update(vec![scene::skeleton(
            "robot",
            t,
            &segments,
            &soles,
            (0.2, 0.5, 1.0),
        )]),
    )?;
    rec.write(ch.tf, t, &scene::transform(t, "base", &f.base))
}

/// The frame's joint states, command, foot contacts and base force, and ZMP at time `t`
/// (ns).
fn write_readings(
    rec: &mut Recorder,
    ch: &Channels,
    names: &[&str],
    foot_names: &[String],
    t: u64,
    f: &EnvFrame,
) -> Result<()> {
    rec.write(ch.state, t, &json!({"names": names, "position": f.q}))?;
    rec.write(
        ch.cmd,
        t,
        &json!({"vx": f.command[0], "vy": f.command[1], "wz": f.command[2]}),
    )?;
    let feet: Vec<serde_json::Value> = f
        .feet
        .iter()
        .zip(foot_names)
        .map(|((p, force), name)| {
            json!({"link": name, "position": [p.x, p.y, p.z], "force": [force.x, force.y, force.z],
                   "in_contact": force.z > crate::sim::zmp::CONTACT_FORCE_N})
        })
        .collect();
    let bf = f.base_force;
    rec.write(
        ch.contact,
        t,
        &json!({"feet": feet, "base_force": [bf.x, bf.y, bf.z]}),
    )?;
    rec.write(
        ch.zmp,
        t,
        &json!({"phi": f.phi, "offset_x": f.zmp_offset[0], "offset_y": f.zmp_offset[1]}),
    )
}
