//! The robot as MJCF, so a policy can be replayed in MuJoCo (the sim2sim check) and the
//! simulator benchmarked beside MuJoCo on the same model: one body per link with its
//! inertial, the collision primitives, hinge joints with their limits, a free root, position
//! actuators with the walking PD gains and torque limits (ordered as our dofs), a flat
//! floor, and a `stand` keyframe at the default pose.
//!
//! Robot geoms collide with the floor only (contype 1, conaffinity 0; the floor 0 and 1), as
//! in our simulator.

use std::fmt::Write;

use anyhow::{Result, bail};
use nalgebra::{Isometry3, UnitQuaternion};

use super::model::{JointKind, Shape};
use super::spec::Robot;

/// A URDF name as XML attribute text (names may hold `&`, `<` or quotes).
fn esc(name: &str) -> String {
    name.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn vec3(v: &nalgebra::Vector3<f64>) -> String {
    format!("{} {} {}", v.x, v.y, v.z)
}

/// MuJoCo's quaternion order: w x y z.
fn quat(q: &UnitQuaternion<f64>) -> String {
    let q = q.quaternion();
    format!("{} {} {} {}", q.w, q.i, q.j, q.k)
}

fn pose_attrs(p: &Isometry3<f64>) -> String {
    format!(
        "pos=\"{}\" quat=\"{}\"",
        vec3(&p.translation.vector),
        quat(&p.rotation)
    )
}

/// The MJCF text of `robot` (which needs its robot.toml control settings), its position
/// actuators with the walking gains, or with the stand controller's when `stand_gains`.
pub fn to_mjcf(robot: &Robot, stand_gains: bool) -> Result<String> {
    let m = &robot.model;
    let Some(ctl) = &robot.control else {
        bail!(
            "robot {} has no control settings (robot.toml) to export gains from",
            robot.name
        );
    };
    let gains = match (&ctl.stand_gains, stand_gains) {
        (Some(g), true) => g,
        _ => &ctl.pd,
    };
    let mut x = String::new();
    let dt = 1.0 / ctl.physics_hz;
    writeln!(x, "<mujoco model=\"{}\">", esc(&robot.name))?;
    writeln!(
        x,
        "  <!-- exported by hwcpipe robot export from {} -->",
        robot.urdf.display().to_string().replace("--", "- -")
    )?;
    writeln!(
        x,
        "  <compiler angle=\"radian\" inertiafromgeom=\"false\"/>"
    )?;
    writeln!(
        x,
        "  <option timestep=\"{dt}\" integrator=\"implicitfast\"/>"
    )?;
    writeln!(x, "  <worldbody>")?;
    writeln!(
        x,
        "    <geom name=\"floor\" type=\"plane\" size=\"0 0 1\" contype=\"0\" conaffinity=\"1\"/>"
    )?;
    let height = robot.standing_height(&ctl.default_q) + 0.002;
    // Joints in the order MuJoCo numbers them (depth first, as written), for the keyframe.
    let mut joint_order = Vec::new();
    write_body(robot, m.root, None, height, 2, &mut x, &mut joint_order)?;
    writeln!(x, "  </worldbody>")?;
    writeln!(x, "  <actuator>")?;
    for (d, &j) in m.dofs.iter().enumerate() {
        let joint = &m.joints[j];
        let tau = gains.torque_limit[d];
        writeln!(
            x,
            "    <position name=\"{0}\" joint=\"{0}\" kp=\"{1}\" kv=\"{2}\" forcelimited=\"true\" \
             forcerange=\"{3} {4}\"/>",
            esc(&joint.name),
            gains.stiffness[d],
            gains.damping[d],
            -tau,
            tau
        )?;
    }
    writeln!(x, "  </actuator>")?;
    let qpos: Vec<String> = joint_order
        .iter()
        .map(|&d: &usize| ctl.default_q[d].to_string())
        .collect();
    let ctrl: Vec<String> = ctl.default_q.iter().map(f64::to_string).collect();
    writeln!(x, "  <keyframe>")?;
    writeln!(
        x,
        "    <key name=\"stand\" qpos=\"0 0 {height} 1 0 0 0 {}\" ctrl=\"{}\"/>",
        qpos.join(" "),
        ctrl.join(" ")
    )?;
    writeln!(x, "  </keyframe>")?;
    writeln!(x, "</mujoco>")?;
    Ok(x)
}

/// Link `l` and its subtree as nested bodies; `joint` is the joint from its parent.
fn write_body(
    robot: &Robot,
    l: usize,
    joint: Option<usize>,
    root_height: f64,
    depth: usize,
    x: &mut String,
    joint_order: &mut Vec<usize>,
) -> Result<()> {
    let m = &robot.model;
    let link = &m.links[l];
    let pad = "  ".repeat(depth);
    let placement = match joint {
        Some(j) => pose_attrs(&m.joints[j].origin),
        None => format!("pos=\"0 0 {root_height}\""),
    };
    writeln!(x, "{pad}<body name=\"{}\" {placement}>", esc(&link.name))?;
    match joint {
        None => writeln!(x, "{pad}  <freejoint name=\"root\"/>")?,
        Some(j) => {
            let jt = &m.joints[j];
            match jt.kind {
                JointKind::Fixed => {}
                JointKind::Prismatic => {
                    bail!("joint {}: prismatic joints are not exported", jt.name)
                }
                _ => {
                    let range = if jt.lower.is_finite() && jt.upper.is_finite() {
                        format!(" limited=\"true\" range=\"{} {}\"", jt.lower, jt.upper)
                    } else {
                        String::new()
                    };
                    let armature = jt
                        .dof
                        .and_then(|d| robot.control.as_ref()?.armature.get(d).copied())
                        .filter(|a| *a > 0.0)
                        .map_or(String::new(), |a| format!(" armature=\"{a}\""));
                    writeln!(
                        x,
                        "{pad}  <joint name=\"{}\" type=\"hinge\" axis=\"{}\"{range}{armature}/>",
                        esc(&jt.name),
                        vec3(&jt.axis.into_inner())
                    )?;
                    if let Some(d) = jt.dof {
                        joint_order.push(d);
                    }
                }
            }
        }
    }
    if link.mass > 0.0 {
        let i = link.inertia;
        writeln!(
            x,
            "{pad}  <inertial pos=\"{}\" mass=\"{}\" fullinertia=\"{} {} {} {} {} {}\"/>",
            vec3(&link.com),
            link.mass,
            i[(0, 0)],
            i[(1, 1)],
            i[(2, 2)],
            i[(0, 1)],
            i[(0, 2)],
            i[(1, 2)]
        )?;
    }
    for (k, c) in link.collisions.iter().enumerate() {
        let (kind, size) = match &c.shape {
            Shape::Box { size } => ("box", vec3(&(size / 2.0))),
            Shape::Capsule { radius, length } => ("capsule", format!("{radius} {}", length / 2.0)),
            Shape::Cylinder { radius, length } => {
                ("cylinder", format!("{radius} {}", length / 2.0))
            }
            Shape::Sphere { radius } => ("sphere", radius.to_string()),
            Shape::Mesh { .. } => continue,
        };
        writeln!(
            x,
            "{pad}  <geom name=\"{}_{k}\" type=\"{kind}\" size=\"{size}\" {} contype=\"1\" \
             conaffinity=\"0\"/>",
            esc(&link.name),
            pose_attrs(&c.origin)
        )?;
    }
    for (j, jt) in m.joints.iter().enumerate() {
        if jt.parent == l {
            write_body(
                robot,
                jt.child,
                Some(j),
                root_height,
                depth + 1,
                x,
                joint_order,
            )?;
        }
    }
    writeln!(x, "{pad}</body>")?;
    Ok(())
}
