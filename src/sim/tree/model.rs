//! The robot as a floating-base kinematic tree in generalized coordinates: one body per
//! group of links joined by fixed joints (as the rapier backend merges them), each body
//! below the root on one revolute joint, with its merged spatial inertia and the points
//! its colliders can touch the ground with.

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Point3};

use super::spatial::{Inertia, M3, V3, Xform};
use crate::robot::model::{JointKind, KinematicModel, Shape};
use crate::sim::types::Dynamics;

/// One rigid body of the tree.
#[derive(Clone, Debug)]
pub struct Body {
    /// Parent body (none for the root, body 0).
    pub parent: Option<usize>,
    /// The joint frame in the parent body's frame at q = 0: axes (columns) and origin.
    pub joint_rot: M3,
    pub joint_pos: V3,
    /// Unit joint axis in this body's frame.
    pub axis: V3,
    /// The robot's dof index of this body's joint (0 for the root, which has none).
    pub dof: usize,
    pub lower: f64,
    pub upper: f64,
    /// Spatial inertia about the body origin, body coordinates.
    pub inertia: Inertia,
}

impl Body {
    /// Parent-to-body transform at joint angle `q`, and the body's axes in parent
    /// coordinates.
    pub fn transform(&self, q: f64) -> (Xform, M3) {
        let rot = self.joint_rot * super::spatial::axis_angle(&self.axis, q);
        (
            Xform {
                e: rot.transpose(),
                r: self.joint_pos,
            },
            rot,
        )
    }
}

/// A point of a collider that may touch the ground: a sphere of `radius` (0 for a box
/// corner) at `point` in the body frame.
#[derive(Clone, Copy, Debug)]
pub struct ContactPoint {
    pub body: usize,
    pub point: V3,
    pub radius: f64,
}

#[derive(Clone, Debug)]
pub struct TreeModel {
    /// Parents before children; body 0 is the root.
    pub bodies: Vec<Body>,
    pub contact_points: Vec<ContactPoint>,
    /// Per URDF link: the body it belongs to.
    pub link_body: Vec<usize>,
    /// Per URDF link: its pose in its body's frame.
    pub link_in_body: Vec<Isometry3<f64>>,
    /// Per body joint (body index, 0 unused): rotor inertia added to the mass matrix
    /// diagonal (kg m^2).
    pub armature: Vec<f64>,
}

impl TreeModel {
    /// The tree of `m` with the randomized masses of `dynamics`.
    pub fn new(m: &KinematicModel, dynamics: &Dynamics) -> Result<TreeModel> {
        let owner = m.body_owners();
        let zero = vec![0.0; m.dof_count()];
        let world = m.forward(&zero, &Isometry3::identity());
        // Body order: the root, then the other owners in tree order.
        let mut body_of = vec![usize::MAX; m.links.len()];
        let mut owners = vec![m.root];
        body_of[m.root] = 0;
        for &l in &m.order {
            if l != m.root && owner[l] == l {
                body_of[l] = owners.len();
                owners.push(l);
            }
        }
        let link_body: Vec<usize> = (0..m.links.len()).map(|k| body_of[owner[k]]).collect();
        let link_in_body: Vec<Isometry3<f64>> = (0..m.links.len())
            .map(|k| world[owner[k]].inverse() * world[k])
            .collect();

        let mut bodies = Vec::with_capacity(owners.len());
        for (b, &l) in owners.iter().enumerate() {
            let inertia = merged_inertia(m, &link_body, &link_in_body, b, dynamics);
            let body = match m.links[l].parent_joint {
                None => Body {
                    parent: None,
                    joint_rot: M3::identity(),
                    joint_pos: V3::zeros(),
                    axis: V3::z(),
                    dof: 0,
                    lower: f64::NEG_INFINITY,
                    upper: f64::INFINITY,
                    inertia,
                },
                Some(j) => {
                    let joint = &m.joints[j];
                    if !matches!(joint.kind, JointKind::Revolute | JointKind::Continuous) {
                        bail!(
                            "joint {}: only revolute joints are simulated by the tree backend",
                            joint.name
                        );
                    }
                    let parent_link = owner[joint.parent];
                    let frame = world[parent_link].inverse() * world[joint.parent] * joint.origin;
                    let Some(dof) = joint.dof else {
                        bail!("joint {} has no dof", joint.name);
                    };
                    Body {
                        parent: Some(body_of[parent_link]),
                        joint_rot: frame.rotation.to_rotation_matrix().into_inner(),
                        joint_pos: frame.translation.vector,
                        axis: joint.axis.into_inner(),
                        dof,
                        lower: joint.lower,
                        upper: joint.upper,
                        inertia,
                    }
                }
            };
            bodies.push(body);
        }
        let contact_points = contact_points(m, &link_body, &link_in_body);
        let armature = vec![0.0; bodies.len()];
        Ok(TreeModel {
            bodies,
            contact_points,
            link_body,
            link_in_body,
            armature,
        })
    }

    /// Generalized velocity size: 6 for the floating base plus one per joint.
    pub fn nv(&self) -> usize {
        5 + self.bodies.len()
    }

    /// Velocity index of body `b`'s joint (b >= 1).
    pub fn dof_index(b: usize) -> usize {
        5 + b
    }

    /// The velocity index whose ancestor chain holds every coordinate that moves body
    /// `b`: its own joint, or for the root its last base coordinate.
    pub fn chain_start(b: usize) -> usize {
        if b == 0 { 5 } else { Self::dof_index(b) }
    }

    /// The parent of velocity index `k` in the tree's dof chain (none for the first
    /// base coordinate): the base's six coordinates form a chain, each joint hangs on its
    /// parent body's joint, or on the last base coordinate.
    pub fn dof_parent(&self, k: usize) -> Option<usize> {
        match k {
            0 => None,
            1..=5 => Some(k - 1),
            _ => match self.bodies[k - 5].parent {
                Some(0) | None => Some(5),
                Some(p) => Some(5 + p),
            },
        }
    }
}

/// Every link of body `b` merged into one inertia about the body origin, with the
/// link-mass scales, the root's CoM shift and the added base mass of `dynamics` (the same
/// quantities, and the same clamp, as the rapier backend's).
fn merged_inertia(
    m: &KinematicModel,
    link_body: &[usize],
    link_in_body: &[Isometry3<f64>],
    b: usize,
    dynamics: &Dynamics,
) -> Inertia {
    let mut total = Inertia::ZERO;
    for (k, link) in m.links.iter().enumerate() {
        if link_body[k] != b || link.mass <= 0.0 {
            continue;
        }
        let scale = dynamics.link_mass_scale.get(k).copied().unwrap_or(1.0);
        let mut c = link.com;
        if k == m.root {
            c += dynamics.base_com_offset;
        }
        let rel = &link_in_body[k];
        let x = Xform {
            e: rel.rotation.to_rotation_matrix().into_inner().transpose(),
            r: rel.translation.vector,
        };
        let local = Inertia::from_com(link.mass * scale, &c, &(link.inertia * scale));
        total = total.add(&local.to_parent(&x));
        if k == m.root && dynamics.base_added_mass != 0.0 {
            let added = dynamics.base_added_mass.max(-0.9 * link.mass * scale);
            let point = Inertia::from_com(added, &c, &M3::zeros());
            total = total.add(&point.to_parent(&x));
        }
    }
    total
}

/// The ground-contact points of every collider: a box's eight corners, a capsule's two
/// end spheres, a sphere's centre, a cylinder's two rims (eight points each). Against a
/// plane these are exact for boxes, capsules and spheres (a convex shape's deepest point
/// is one of them); meshes are not simulated, as in the rapier backend.
fn contact_points(
    m: &KinematicModel,
    link_body: &[usize],
    link_in_body: &[Isometry3<f64>],
) -> Vec<ContactPoint> {
    let mut out = Vec::new();
    for (k, link) in m.links.iter().enumerate() {
        for c in &link.collisions {
            let pose = link_in_body[k] * c.origin;
            let mut push = |x: f64, y: f64, z: f64, radius: f64| {
                out.push(ContactPoint {
                    body: link_body[k],
                    point: (pose * Point3::new(x, y, z)).coords,
                    radius,
                })
            };
            match &c.shape {
                Shape::Box { size } => {
                    let h = size / 2.0;
                    for sx in [-1.0, 1.0] {
                        for sy in [-1.0, 1.0] {
                            for sz in [-1.0, 1.0] {
                                push(sx * h.x, sy * h.y, sz * h.z, 0.0);
                            }
                        }
                    }
                }
                Shape::Capsule { radius, length } => {
                    push(0.0, 0.0, -length / 2.0, *radius);
                    push(0.0, 0.0, length / 2.0, *radius);
                }
                Shape::Sphere { radius } => push(0.0, 0.0, 0.0, *radius),
                Shape::Cylinder { radius, length } => {
                    for z in [-length / 2.0, length / 2.0] {
                        for i in 0..8 {
                            let a = i as f64 * std::f64::consts::FRAC_PI_4;
                            push(radius * a.cos(), radius * a.sin(), z, 0.0);
                        }
                    }
                }
                Shape::Mesh { .. } => {}
            }
        }
    }
    out
}
