//! `hwcpipe robot ...`: robot descriptions, as the simulator and retargeting see them.

use std::path::Path;

use anyhow::Result;
use serde_json::json;

use super::{Workspace, print_json};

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
    use nalgebra::Isometry3;
    let robot = crate::robot::spec::load(&ws.root, arg)?;
    let m = &robot.model;
    let ctl = robot.control.as_ref();
    let q0: Vec<f64> = ctl.map_or_else(|| vec![0.0; m.dof_count()], |c| c.default_q.clone());
    let poses = m.forward(&q0, &Isometry3::identity());
    let com = m.com(&poses);
    // Standing height: root frame above the lowest sole corner (or link origin) in the default pose.
    let standing = robot
        .height_over_ground(&q0, &Isometry3::identity(), |_, _| 0.0, 0.0)
        .unwrap_or_else(|| {
            -poses
                .iter()
                .map(|p| p.translation.z)
                .fold(f64::INFINITY, f64::min)
        });
    let joints: Vec<serde_json::Value> = m
        .dofs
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
        .collect();
    let names = |ix: &[usize]| {
        ix.iter()
            .map(|&l| m.links[l].name.clone())
            .collect::<Vec<_>>()
    };
    let info = json!({
        "name": robot.name, "description": robot.description, "urdf": robot.urdf,
        "dof": m.dof_count(), "links": m.links.len(), "total_mass_kg": m.total_mass(),
        "com_default_pose": [com.x, com.y, com.z], "standing_height_m": standing,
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
    });
    if json {
        print_json(&info)?;
        return Ok(0);
    }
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
        standing, com.z
    );
    if let Some(c) = ctl {
        println!(
            "control   {} Hz, physics {} Hz, action scale {}",
            c.control_hz, c.physics_hz, c.action_scale
        );
        println!("feet      {}", names(&c.feet).join(", "));
        println!(
            "keypoints {}",
            c.keypoints
                .iter()
                .map(|k| k.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
        println!("falls on  {}", names(&c.termination_contacts).join(", "));
    }
    println!(
        "{:<28} {:>8} {:>8} {:>7} {:>6} {:>6} {:>6} {:>7}",
        "joint", "lower", "upper", "effort", "kp", "kd", "tau", "default"
    );
    for j in &joints {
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
    Ok(0)
}
