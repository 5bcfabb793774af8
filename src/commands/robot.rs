//! `hwcpipe robot ...`: robot descriptions, as the simulator and retargeting see them.

use std::path::Path;

use anyhow::Result;
use nalgebra::{Isometry3, Point3};
use serde_json::json;

use super::workspace::{Workspace, print_json};
use crate::robot::spec::Robot;

/// `hwcpipe robot export --mjcf FILE`.
pub fn robot_export(ws: &Workspace, arg: &str, mjcf: &Path, stand_gains: bool) -> Result<i32> {
    let robot = crate::robot::spec::load(&ws.root, arg)?;
    let text = crate::robot::mjcf::to_mjcf(&robot, stand_gains)?;
    crate::core::files::write(mjcf, text)?;
    println!(
        "wrote {} ({} DoF, {} actuators, {:.2} kg)",
        mjcf.display(),
        robot.model.dof_count(),
        robot.model.dof_count(),
        robot.model.total_mass()
    );
    Ok(0)
}

/// `hwcpipe robot show`: the loaded model as the simulator and retargeting will see it.
pub fn robot_show(ws: &Workspace, arg: &str, json: bool) -> Result<i32> {
    let robot = crate::robot::spec::load(&ws.root, arg)?;
    let pose = DefaultPose::of(&robot);
    let joints = joint_rows(&robot);
    if json {
        print_json(&robot_json(&robot, &pose, &joints))?;
        return Ok(0);
    }
    print_summary(&robot, &pose);
    print_joint_table(&joints);
    Ok(0)
}

/// The robot standing in its default pose, at the origin: what `show` reports of its
/// geometry.
struct DefaultPose {
    /// Every link's pose.
    links: Vec<Isometry3<f64>>,
    com: Point3<f64>,
    /// The root frame above the lowest sole corner (or link origin).
    standing: f64,
}

impl DefaultPose {
    fn of(robot: &Robot) -> DefaultPose {
        let m = &robot.model;
        let q0: Vec<f64> = robot
            .control
            .as_ref()
            .map_or_else(|| vec![0.0; m.dof_count()], |c| c.default_q.clone());
        let links = m.forward(&q0, &Isometry3::identity());
        let com = m.com(&links);
        // Standing height: root frame above the lowest sole corner (or link origin) in the default pose.
        let standing = robot
            .height_over_ground(&q0, &Isometry3::identity(), |_, _| 0.0, 0.0)
            .unwrap_or_else(|| {
                -links
                    .iter()
                    .map(|p| p.translation.z)
                    .fold(f64::INFINITY, f64::min)
            });
        DefaultPose {
            links,
            com,
            standing,
        }
    }
}

/// One JSON object per DoF: its joint's axis and limits, and with control settings its
/// gains and default angle. The text table reads the same rows.
fn joint_rows(robot: &Robot) -> Vec<serde_json::Value> {
    let m = &robot.model;
    let ctl = robot.control.as_ref();
    m.dofs
        .iter()
        .enumerate()
        .map(|(d, &j)| {
            let jt = &m.joints[j];
            let mut v = json!({
                "name": jt.name, "axis": [jt.axis.x, jt.axis.y, jt.axis.z],
                "lower": jt.lower, "upper": jt.upper, "effort": jt.effort, "velocity": jt.velocity,
            });
            if let Some(c) = ctl {
                v["stiffness"] = json!(c.pd.stiffness[d]);
                v["damping"] = json!(c.pd.damping[d]);
                v["torque_limit"] = json!(c.pd.torque_limit[d]);
                v["default"] = json!(c.default_q[d]);
            }
            v
        })
        .collect()
}

/// The names of links given by index.
fn link_names(robot: &Robot, ix: &[usize]) -> Vec<String> {
    ix.iter()
        .map(|&l| robot.model.links[l].name.clone())
        .collect()
}

/// `robot show --json`: the whole description in one object.
fn robot_json(
    robot: &Robot,
    pose: &DefaultPose,
    joints: &[serde_json::Value],
) -> serde_json::Value {
    let m = &robot.model;
    let ctl = robot.control.as_ref();
    let names = |ix: &[usize]| link_names(robot, ix);
    let (com, poses) = (&pose.com, &pose.links);
    json!({
        "name": robot.name, "description": robot.description, "urdf": robot.urdf,
        "dof": m.dof_count(), "links": m.links.len(), "total_mass_kg": m.total_mass(),
        "com_default_pose": [com.x, com.y, com.z], "standing_height_m": pose.standing,
        "sole_centres_default_pose": ctl.map(|c| c.feet.iter().map(|&f| {
            let p = poses[f] * c.sole_centre();
            [p.x, p.y, p.z]
        }).collect::<Vec<_>>()),
        "joints": joints,
        "control": ctl.map(|c| json!({
            "control_hz": c.control_hz, "physics_hz": c.physics_hz, "action_scale": c.action_scale,
            "nominal_base_height": c.nominal_base_height, "feet": names(&c.feet), "sole": c.sole,
            "keypoints": c.keypoints.iter().map(|k| json!({"name": k.name, "link": m.links[k.link].name, "offset": k.offset})).collect::<Vec<_>>(),
            "termination_contacts": names(&c.termination_contacts),
        })),
    })
}

/// The robot's header lines: name, model size, standing height, control settings.
fn print_summary(robot: &Robot, pose: &DefaultPose) {
    let m = &robot.model;
    println!(
        "robot     {} — {}",
        robot.name,
        robot.description.as_deref().unwrap_or("")
    );
    println!("urdf      {}", robot.urdf.display());
    println!(
        "dof       {}   links {}   total mass {:.3} kg",
        m.dof_count(),
        m.links.len(),
        m.total_mass()
    );
    println!(
        "standing  root {:.3} m above the soles in the default pose; CoM at z {:+.3} m",
        pose.standing, pose.com.z
    );
    if let Some(c) = &robot.control {
        println!(
            "control   {} Hz, physics {} Hz, action scale {}",
            c.control_hz, c.physics_hz, c.action_scale
        );
        println!("feet      {}", link_names(robot, &c.feet).join(", "));
        println!(
            "keypoints {}",
            c.keypoints
                .iter()
                .map(|k| k.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
        println!(
            "falls on  {}",
            link_names(robot, &c.termination_contacts).join(", ")
        );
    }
}

/// The joints, one line each, limits and gains to two decimals (`-` where unset).
fn print_joint_table(joints: &[serde_json::Value]) {
    println!(
        "{:<28} {:>8} {:>8} {:>7} {:>6} {:>6} {:>6} {:>7}",
        "joint", "lower", "upper", "effort", "kp", "kd", "tau", "default"
    );
    for j in joints {
        let f = |k: &str| j[k].as_f64().map_or("-".to_string(), |v| format!("{v:.2}"));
        println!(
            "{:<28} {:>8} {:>8} {:>7} {:>6} {:>6} {:>6} {:>7}",
            j["name"].as_str().unwrap_or(""),
            f("lower"),
            f("upper"),
            f("effort"),
            f("stiffness"),
            f("damping"),
            f("torque_limit"),
            f("default")
        );
    }
}
