//! The kinematic tree of a robot, built from a URDF: links with mass properties and
//! collision primitives, joints with origins, axes and limits, forward kinematics and
//! the whole-body centre of mass.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Continuous,
    Prismatic,
    Fixed,
}

#[derive(Clone, Debug)]
pub enum Shape {
    Box {
        size: Vector3<f64>,
    },
    Cylinder {
        radius: f64,
        length: f64,
    },
    Capsule {
        radius: f64,
        length: f64,
    },
    Sphere {
        radius: f64,
    },
    /// Meshes are kept by name only: the simulator uses primitives.
    Mesh {
        filename: String,
    },
}

#[derive(Clone, Debug)]
pub struct Collision {
    pub origin: Isometry3<f64>,
    pub shape: Shape,
}

#[derive(Clone, Debug)]
pub struct Link {
    pub name: String,
    pub mass: f64,
    /// Centre of mass in the link frame.
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass, in the inertial frame rotated into the link frame.
    pub inertia: Matrix3<f64>,
    pub collisions: Vec<Collision>,
    /// The joint that connects this link to its parent (none for the root).
    pub parent_joint: Option<usize>,
}

#[derive(Clone, Debug)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: usize,
    pub child: usize,
    pub origin: Isometry3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub lower: f64,
    pub upper: f64,
    pub effort: f64,
    pub velocity: f64,
    /// Index into the generalized coordinates, for movable joints.
    pub dof: Option<usize>,
}

#[derive(Clone, Debug)]
pub struct KinematicModel {
    pub name: String,
    pub links: Vec<Link>,
    pub joints: Vec<Joint>,
    pub root: usize,
    /// Movable joints in URDF order: `dofs[i]` is the joint of coordinate i.
    pub dofs: Vec<usize>,
    /// Links with parents before children.
    pub order: Vec<usize>,
    link_index: BTreeMap<String, usize>,
    joint_index: BTreeMap<String, usize>,
}

/// An `<origin>` of numbers (urdf-rs reads `nan` and `inf` as such).
fn finite_pose(p: &urdf_rs::Pose, what: &str) -> Result<Isometry3<f64>> {
    if !p.xyz.0.iter().chain(p.rpy.0.iter()).all(|v| v.is_finite()) {
        bail!("{what}: origin xyz and rpy must be numbers");
    }
    Ok(pose(p))
}

fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, ya),
    )
}

/// The joints of a URDF as read: in URDF order, by name, and the movable ones in
/// coordinate order.
struct JointTable {
    joints: Vec<Joint>,
    joint_index: BTreeMap<String, usize>,
    dofs: Vec<usize>,
}

/// Every link in URDF order, and its index by name (a name may appear once).
fn read_links(robot: &urdf_rs::Robot) -> Result<(Vec<Link>, BTreeMap<String, usize>)> {
    let mut link_index = BTreeMap::new();
    let mut links = Vec::new();
    for l in &robot.links {
        if link_index.insert(l.name.clone(), links.len()).is_some() {
            bail!("link `{}` is defined twice", l.name);
        }
        links.push(read_link(l)?);
    }
    Ok((links, link_index))
}

/// One link: its mass properties (the inertia rotated from the inertial frame into the
/// link frame) and collision shapes; its parent joint comes with the joints.
fn read_link(l: &urdf_rs::Link) -> Result<Link> {
    let i = &l.inertial;
    let name = &l.name;
    let rot = finite_pose(&i.origin, &format!("link `{name}` inertial"))?
        .rotation
        .to_rotation_matrix();
    let t = &i.inertia;
    let local = Matrix3::new(
        t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz,
    );
    check_inertia(name, &local)?;
    let collisions = l
        .collision
        .iter()
        .map(|c| {
            Ok(Collision {
                origin: finite_pose(&c.origin, &format!("link `{name}` collision"))?,
                shape: shape_of(&c.geometry),
            })
        })
        .collect::<Result<_>>()?;
    if !(i.mass.value >= 0.0 && i.mass.value.is_finite()) {
        bail!("link `{name}`: mass must be a non-negative number");
    }
    Ok(Link {
        name: l.name.clone(),
        mass: i.mass.value,
        com: Vector3::from(i.origin.xyz.0),
        inertia: rot.matrix() * local * rot.matrix().transpose(),
        collisions,
        parent_joint: None,
    })
}

/// A rotational inertia the dynamics can use: numbers, symmetric by construction, and
/// positive semi-definite (a negative moment makes the mass matrix indefinite).
fn check_inertia(link: &str, inertia: &Matrix3<f64>) -> Result<()> {
    if !inertia.iter().all(|v| v.is_finite()) {
        bail!("link `{link}`: inertia entries must be numbers");
    }
    let scale = inertia.abs().max().max(1e-12);
    let min = inertia.symmetric_eigenvalues().min();
    if min < -1e-9 * scale {
        bail!("link `{link}`: inertia is not positive semi-definite (eigenvalue {min:.3e})");
    }
    Ok(())
}

fn shape_of(geometry: &urdf_rs::Geometry) -> Shape {
    match geometry {
        urdf_rs::Geometry::Box { size } => Shape::Box {
            size: Vector3::from(size.0),
        },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius: *radius },
        urdf_rs::Geometry::Mesh { filename, .. } => Shape::Mesh {
            filename: filename.clone(),
        },
    }
}

/// Every joint to lock must exist: a misspelt name would silently lock nothing.
fn check_locks(robot: &urdf_rs::Robot, lock: &[String]) -> Result<()> {
    for name in lock {
        if !robot.joints.iter().any(|j| &j.name == name) {
            bail!("joint `{name}` to lock is not in the URDF");
        }
    }
    Ok(())
}

/// Every joint in URDF order, linking each child link to it; a movable one gets the
/// next coordinate.
fn read_joints(
    robot: &urdf_rs::Robot,
    lock: &[String],
    link_index: &BTreeMap<String, usize>,
    links: &mut [Link],
) -> Result<JointTable> {
    let mut joints = Vec::new();
    let mut joint_index = BTreeMap::new();
    let mut dofs = Vec::new();
    for j in &robot.joints {
        if joint_index.contains_key(&j.name) {
            bail!("joint `{}` is defined twice", j.name);
        }
        let (parent, child) = joint_links(j, link_index)?;
        let kind = joint_kind(j, lock)?;
        let axis = joint_axis(j, kind)?;
        if links[child].parent_joint.is_some() {
            bail!("link `{}` has two parent joints", j.child.link);
        }
        let index = joints.len();
        links[child].parent_joint = Some(index);
        let dof = (kind != JointKind::Fixed).then(|| {
            dofs.push(index);
            dofs.len() - 1
        });
        let (lower, upper) = joint_limits(j, kind)?;
        joint_index.insert(j.name.clone(), index);
        joints.push(Joint {
            name: j.name.clone(),
            kind,
            parent,
            child,
            origin: finite_pose(&j.origin, &format!("joint `{}`", j.name))?,
            axis,
            lower,
            upper,
            effort: j.limit.effort,
            velocity: j.limit.velocity,
            dof,
        });
    }
    Ok(JointTable {
        joints,
        joint_index,
        dofs,
    })
}

/// The parent and child link indices of joint `j`.
fn joint_links(j: &urdf_rs::Joint, link_index: &BTreeMap<String, usize>) -> Result<(usize, usize)> {
    let parent = *link_index.get(&j.parent.link).with_context(|| {
        format!(
            "joint `{}`: unknown parent link `{}`",
            j.name, j.parent.link
        )
    })?;
    let child = *link_index
        .get(&j.child.link)
        .with_context(|| format!("joint `{}`: unknown child link `{}`", j.name, j.child.link))?;
    Ok((parent, child))
}

/// The joint's kind: fixed if locked, else its URDF type where supported.
fn joint_kind(j: &urdf_rs::Joint, lock: &[String]) -> Result<JointKind> {
    Ok(match j.joint_type {
        _ if lock.contains(&j.name) => JointKind::Fixed,
        urdf_rs::JointType::Revolute => JointKind::Revolute,
        urdf_rs::JointType::Continuous => JointKind::Continuous,
        urdf_rs::JointType::Prismatic => JointKind::Prismatic,
        urdf_rs::JointType::Fixed => JointKind::Fixed,
        ref other => bail!("joint `{}`: type {other:?} is not supported", j.name),
    })
}

/// The unit axis; a movable joint needs a non-zero one (a fixed joint's is unused).
fn joint_axis(j: &urdf_rs::Joint, kind: JointKind) -> Result<Unit<Vector3<f64>>> {
    let axis_v = Vector3::from(j.axis.xyz.0);
    if kind != JointKind::Fixed && axis_v.norm() < 1e-9 {
        bail!("joint `{}`: zero axis", j.name);
    }
    Ok(Unit::try_new(axis_v, 1e-12).unwrap_or(Vector3::x_axis()))
}

/// The position limits (unbounded for a continuous joint), checked with the effort and
/// velocity limits of a movable joint.
fn joint_limits(j: &urdf_rs::Joint, kind: JointKind) -> Result<(f64, f64)> {
    let (lower, upper) = match kind {
        JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
        _ => (j.limit.lower, j.limit.upper),
    };
    if matches!(kind, JointKind::Revolute | JointKind::Prismatic)
        && !(lower.is_finite() && upper.is_finite() && lower <= upper)
    {
        bail!(
            "joint `{}`: limit lower {lower} and upper {upper} must be numbers with \
             lower <= upper",
            j.name
        );
    }
    for (what, v) in [("effort", j.limit.effort), ("velocity", j.limit.velocity)] {
        if kind != JointKind::Fixed && !(v.is_finite() && v >= 0.0) {
            bail!("joint `{}`: limit {what} {v} must be a number >= 0", j.name);
        }
    }
    Ok((lower, upper))
}

/// The one link no joint has as its child.
fn single_root(links: &[Link]) -> Result<usize> {
    let roots: Vec<usize> = (0..links.len())
        .filter(|&i| links[i].parent_joint.is_none())
        .collect();
    let [root] = roots[..] else {
        let names: Vec<&str> = roots.iter().map(|&i| links[i].name.as_str()).collect();
        bail!(
            "a URDF tree needs exactly one root link, found {}: {}",
            names.len(),
            names.join(", ")
        );
    };
    Ok(root)
}

/// The links depth-first from the root (parents before children, children in URDF
/// order); fails unless the joints form one tree over every link.
fn tree_order(links: &[Link], joints: &[Joint], root: usize) -> Result<Vec<usize>> {
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
    for j in joints {
        children[j.parent].push(j.child);
    }
    let mut order = Vec::with_capacity(links.len());
    let mut stack = vec![root];
    while let Some(l) = stack.pop() {
        if order.len() > links.len() {
            bail!("the joint graph has a cycle");
        }
        order.push(l);
        stack.extend(children[l].iter().rev());
    }
    if order.len() != links.len() {
        bail!("the joint graph is not a tree");
    }
    Ok(order)
}

impl KinematicModel {
    pub fn from_urdf_file(path: &Path) -> Result<KinematicModel> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        Self::from_urdf_str(&text).with_context(|| format!("{}: invalid URDF", path.display()))
    }

    pub fn from_urdf_str(text: &str) -> Result<KinematicModel> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| anyhow::anyhow!("{e}"))?;
        Self::from_urdf(&robot, &[])
    }

    /// Builds the tree; joints named in `lock` become fixed (e.g. the upper body of
    /// `h1_lower`), at their zero position.
    pub fn from_urdf(robot: &urdf_rs::Robot, lock: &[String]) -> Result<KinematicModel> {
        let (mut links, link_index) = read_links(robot)?;
        check_locks(robot, lock)?;
        let JointTable {
            joints,
            joint_index,
            dofs,
        } = read_joints(robot, lock, &link_index, &mut links)?;
        // Masses are checked finite and >= 0 per link.
        if links.iter().all(|l| l.mass == 0.0) {
            bail!("every link's mass is 0: a robot needs mass to be simulated");
        }
        let root = single_root(&links)?;
        let order = tree_order(&links, &joints, root)?;
        Ok(KinematicModel {
            name: robot.name.clone(),
            links,
            joints,
            root,
            dofs,
            order,
            link_index,
            joint_index,
        })
    }

    pub fn dof_count(&self) -> usize {
        self.dofs.len()
    }

    pub fn link(&self, name: &str) -> Option<usize> {
        self.link_index.get(name).copied()
    }

    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joint_index.get(name).copied()
    }

    /// Name of each generalized coordinate, in order.
    pub fn dof_names(&self) -> Vec<&str> {
        self.dofs
            .iter()
            .map(|&j| self.joints[j].name.as_str())
            .collect()
    }

    /// Per link, the link whose rigid body it belongs to: the nearest ancestor across a
    /// movable joint (fixed joints merge links into one body in both physics backends).
    pub fn body_owners(&self) -> Vec<usize> {
        let mut owner = vec![usize::MAX; self.links.len()];
        for &l in &self.order {
            owner[l] = match self.links[l].parent_joint {
                Some(j) if self.joints[j].kind == JointKind::Fixed => owner[self.joints[j].parent],
                _ => l,
            };
        }
        owner
    }

    pub fn total_mass(&self) -> f64 {
        self.links.iter().map(|l| l.mass).sum()
    }

    /// World pose of every link for joint positions `q` (one per dof) and the root pose.
    pub fn forward(&self, q: &[f64], base: &Isometry3<f64>) -> Vec<Isometry3<f64>> {
        let mut out = vec![Isometry3::identity(); self.links.len()];
        for &l in &self.order {
            out[l] = match self.links[l].parent_joint {
                None => *base,
                Some(j) => {
                    let joint = &self.joints[j];
                    let qj = joint.dof.and_then(|d| q.get(d)).copied().unwrap_or(0.0);
                    let motion = match joint.kind {
                        JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
                            Translation3::identity(),
                            UnitQuaternion::from_axis_angle(&joint.axis, qj),
                        ),
                        JointKind::Prismatic => Isometry3::from_parts(
                            Translation3::from(joint.axis.into_inner() * qj),
                            UnitQuaternion::identity(),
                        ),
                        JointKind::Fixed => Isometry3::identity(),
                    };
                    out[joint.parent] * joint.origin * motion
                }
            };
        }
        out
    }

    /// Whole-body centre of mass for link poses from [`forward`](Self::forward).
    pub fn com(&self, poses: &[Isometry3<f64>]) -> Point3<f64> {
        let mut acc = Vector3::zeros();
        let mut m = 0.0;
        for (l, p) in self.links.iter().zip(poses) {
            acc += (p * Point3::from(l.com)).coords * l.mass;
            m += l.mass;
        }
        Point3::from(if m > 0.0 { acc / m } else { acc })
    }
}
