//! The rapier backend: one robot on the ground in its own rapier world.
//!
//! Links joined by fixed (or locked) joints are merged into one rigid body (mass and
//! colliders included), so the multibody only has the movable joints. Joint-space PD runs
//! inside the solver as rapier's force-based position motors (kp in N·m/rad, kd in
//! N·m·s/rad), capped at the torque limit, at every physics step. Only the robot's
//! colliders and the ground meet (no self-collision).

use anyhow::{Result, anyhow, bail};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;

use super::terrain::Terrain;
use super::types::{Drive, Dynamics, SimOptions};
use crate::robot::model::{JointKind, KinematicModel, Shape};
use crate::robot::spec::{Control, Robot};

fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

fn from_pose(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r.w as f64, r.x as f64, r.y as f64, r.z as f64,
        )),
    )
}

pub struct RapierWorld {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    ccd: CCDSolver,
    params: IntegrationParameters,
    gravity: Vector,
    root: RigidBodyHandle,
    ground: ColliderHandle,
    /// Every dynamic body of the robot, the root first (the order of `body_*` indices).
    link_bodies: Vec<RigidBodyHandle>,
    /// Per URDF link: the index in `link_bodies` of the body it was merged into.
    link_owner: Vec<usize>,
    /// Per foot: the body index carrying the foot link, and the sole centre in that
    /// body's frame.
    feet: Vec<(usize, Isometry3<f64>)>,
    /// Per dof: the multibody joint that moves it.
    dof_joints: Vec<MultibodyJointHandle>,
    kp: Vec<f32>,
    kd: Vec<f32>,
    tau: Vec<f32>,
    substeps: usize,
    drive: Drive,
    pub steps: u64,
}

impl RapierWorld {
    /// The robot with its root at `base` and joints at `initial_q` (at rest), on `terrain`.
    pub fn new(
        robot: &Robot,
        base: &Isometry3<f64>,
        initial_q: &[f64],
        opts: &SimOptions,
        terrain: &Terrain,
        dynamics: &Dynamics,
    ) -> Result<RapierWorld> {
        let m = &robot.model;
        let ctl = robot
            .control
            .as_ref()
            .ok_or_else(|| anyhow!("robot {} has no control settings", robot.name))?;
        if initial_q.len() != m.dof_count() {
            bail!(
                "{} joint positions for {} DoF",
                initial_q.len(),
                m.dof_count()
            );
        }
        let params = integration_parameters(ctl, opts);
        let substeps = (ctl.physics_hz / ctl.control_hz).round().max(1.0) as usize;

        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let robot_groups =
            InteractionGroups::new(Group::GROUP_1, Group::GROUP_2, InteractionTestMode::And);
        let ground_groups =
            InteractionGroups::new(Group::GROUP_2, Group::GROUP_1, InteractionTestMode::And);
        let friction = dynamics.friction as f32;
        let ground = add_ground(
            terrain,
            friction,
            ground_groups,
            &mut bodies,
            &mut colliders,
        );

        let owner = m.body_owners();
        let zero = vec![0.0; m.dof_count()];
        let world = m.forward(&zero, base);
        let layout = Layout {
            m,
            owner: &owner,
            world: &world,
        };
        let handles = layout.add_bodies(
            dynamics,
            (friction, robot_groups),
            &mut bodies,
            &mut colliders,
        );
        let root = handles[m.root].ok_or_else(|| anyhow!("the root link has no body"))?;
        let (link_bodies, link_owner) = body_order(m, &owner, &handles, root);
        let feet = layout.sole_frames(ctl, &link_owner);
        let (multibody_joints, dof_joints) = add_joints(m, ctl, &owner, &handles, &world)?;

        let mut world_ = RapierWorld {
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints,
            soft_bodies: SoftBodySet::new(),
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            ccd: CCDSolver::new(),
            params,
            gravity: Vector::new(
                dynamics.gravity_offset.x as f32,
                dynamics.gravity_offset.y as f32,
                (-9.81 + dynamics.gravity_offset.z) as f32,
            ),
            root,
            ground,
            link_bodies,
            link_owner,
            feet,
            dof_joints,
            kp: ctl.pd.stiffness.iter().map(|v| *v as f32).collect(),
            kd: ctl.pd.damping.iter().map(|v| *v as f32).collect(),
            tau: ctl.pd.torque_limit.iter().map(|v| *v as f32).collect(),
            substeps,
            drive: Drive::Pd,
            steps: 0,
        };
        world_.set_joint_positions(initial_q)?;
        Ok(world_)
    }

    /// Per dof: its index in the multibody's generalized coordinates.
    fn dof_assembly_ids(&self) -> Vec<usize> {
        self.dof_joints
            .iter()
            .filter_map(|&h| {
                self.multibody_joints
                    .get(h)
                    .and_then(|(mb, l)| mb.link(l).map(|k| k.assembly_id()))
            })
            .collect()
    }

    /// Moves the joints to `q` (at rest), keeping the root where it is.
    fn set_joint_positions(&mut self, q: &[f64]) -> Result<()> {
        let ids = self.dof_assembly_ids();
        let first = *self
            .dof_joints
            .first()
            .ok_or_else(|| anyhow!("the robot has no joints"))?;
        let (mb, _) = self
            .multibody_joints
            .get_mut(first)
            .ok_or_else(|| anyhow!("no multibody"))?;
        let mut disp = vec![0.0f32; mb.ndofs()];
        for (d, id) in ids.iter().enumerate() {
            disp[*id] = q[d] as f32;
        }
        mb.apply_displacements(&disp);
        mb.forward_kinematics(&self.bodies, true);
        mb.update_rigid_bodies(&mut self.bodies, true);
        Ok(())
    }

    pub fn set_drive(&mut self, drive: Drive) {
        self.drive = drive;
    }

    /// PD targets for the next control step.
    pub fn set_targets(&mut self, targets: &[f64]) {
        let limp = self.drive == Drive::Limp;
        for (d, &h) in self.dof_joints.iter().enumerate() {
            if let Some((mb, link)) = self.multibody_joints.get_mut(h)
                && let Some(l) = mb.link_mut(link)
            {
                let (kp, kd) = if limp {
                    (0.0, 0.0)
                } else {
                    (self.kp[d], self.kd[d])
                };
                l.joint
                    .data
                    .set_motor_position(JointAxis::AngX, targets[d] as f32, kp, kd);
                l.joint
                    .data
                    .set_motor_max_force(JointAxis::AngX, if limp { 0.0 } else { self.tau[d] });
            }
        }
    }

    /// PD targets, gains and torque limits (per dof) for the next control step, without
    /// allocating (the env calls this at every step with randomized gains).
    pub fn set_pd(&mut self, targets: &[f64], kp: &[f64], kd: &[f64], tau: &[f64]) {
        let limp = self.drive == Drive::Limp;
        for (d, &h) in self.dof_joints.iter().enumerate() {
            if let Some((mb, link)) = self.multibody_joints.get_mut(h)
                && let Some(l) = mb.link_mut(link)
            {
                let (p, v, t) = if limp {
                    (0.0, 0.0, 0.0)
                } else {
                    (kp[d] as f32, kd[d] as f32, tau[d] as f32)
                };
                l.joint
                    .data
                    .set_motor_position(JointAxis::AngX, targets[d] as f32, p, v);
                l.joint.data.set_motor_max_force(JointAxis::AngX, t);
            }
        }
    }

    /// Position and velocity (world frame) of each foot's sole centre.
    pub fn foot_states(&self) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        self.feet
            .iter()
            .map(|(b, rel)| {
                let body = &self.bodies[self.link_bodies[*b]];
                let p = (from_pose(body.position()) * rel).translation.vector;
                let c = body.center_of_mass();
                let (v, w) = (body.linvel(), body.angvel());
                let v = Vector3::new(v.x as f64, v.y as f64, v.z as f64);
                let w = Vector3::new(w.x as f64, w.y as f64, w.z as f64);
                let r = p - Vector3::new(c.x as f64, c.y as f64, c.z as f64);
                (p, v + w.cross(&r))
            })
            .collect()
    }

    /// Physics steps per control step.
    pub fn control_substeps(&self) -> usize {
        self.substeps
    }

    /// Length of one control step (s).
    pub fn control_dt(&self) -> f64 {
        self.params.dt as f64 * self.substeps as f64
    }

    /// One control step: `physics_hz / control_hz` physics steps.
    pub fn step(&mut self) {
        for _ in 0..self.substeps {
            self.pipeline.step(
                self.gravity,
                &self.params,
                &mut self.islands,
                &mut self.broad_phase,
                &mut self.narrow_phase,
                &mut self.bodies,
                &mut self.colliders,
                &mut self.impulse_joints,
                &mut self.multibody_joints,
                &mut self.soft_bodies,
                &mut self.ccd,
                &(),
                &(),
            );
            self.steps += 1;
        }
    }

    /// Joint positions and velocities, one per dof (the revolute axis is the joint's
    /// angular x coordinate).
    pub fn joint_state(&self) -> (Vec<f64>, Vec<f64>) {
        let mut q = Vec::with_capacity(self.dof_joints.len());
        let mut qd = Vec::with_capacity(self.dof_joints.len());
        for &h in &self.dof_joints {
            let (pos, vel) = self
                .multibody_joints
                .get(h)
                .and_then(|(mb, l)| {
                    let link = mb.link(l)?;
                    let v = mb.joint_velocity(link);
                    Some((
                        link.joint().coords()[3] as f64,
                        v.get(0).copied().unwrap_or(0.0) as f64,
                    ))
                })
                .unwrap_or((f64::NAN, f64::NAN));
            q.push(pos);
            qd.push(vel);
        }
        (q, qd)
    }

    /// Whole-body centre of mass and its velocity (world frame).
    pub fn com(&self) -> (Vector3<f64>, Vector3<f64>) {
        let (mut p, mut v, mut total) = (Vector3::zeros(), Vector3::zeros(), 0.0);
        for (_, b) in self.bodies.iter() {
            if !b.is_dynamic() {
                continue;
            }
            let m = b.mass() as f64;
            let c = b.center_of_mass();
            let lv = b.linvel();
            p += Vector3::new(c.x as f64, c.y as f64, c.z as f64) * m;
            v += Vector3::new(lv.x as f64, lv.y as f64, lv.z as f64) * m;
            total += m;
        }
        if total > 0.0 {
            (p / total, v / total)
        } else {
            (p, v)
        }
    }

    /// Ground reaction force on every body (N, world frame, `link_bodies` order) over the
    /// last physics step, from the contact impulses between the body and the ground.
    pub fn contact_forces(&self, out: &mut Vec<Vector3<f64>>) {
        let dt = self.params.dt as f64;
        out.clear();
        out.resize(self.link_bodies.len(), Vector3::zeros());
        for pair in self.narrow_phase.contact_pairs_with(self.ground) {
            if !pair.has_any_active_contact() {
                continue;
            }
            let (other, sign) = if pair.collider1 == self.ground {
                (pair.collider2, 1.0)
            } else {
                (pair.collider1, -1.0)
            };
            let Some(body) = self.colliders.get(other).and_then(|c| c.parent()) else {
                continue;
            };
            if let Some(k) = self.link_bodies.iter().position(|b| *b == body) {
                let i = pair.total_impulse();
                out[k] += Vector3::new(i.x as f64, i.y as f64, i.z as f64) * (sign / dt);
            }
        }
    }

    /// Index of the body (as in `contact_forces`) that URDF link `link` was merged into.
    pub fn body_of_link(&self, link: usize) -> usize {
        self.link_owner[link]
    }

    /// Body index of each foot.
    pub fn foot_bodies(&self) -> Vec<usize> {
        self.feet.iter().map(|(b, _)| *b).collect()
    }

    pub fn body_count(&self) -> usize {
        self.link_bodies.len()
    }

    /// Mass of each body (kg), `link_bodies` order.
    pub fn body_masses(&self) -> Vec<f64> {
        self.link_bodies
            .iter()
            .map(|h| self.bodies[*h].mass() as f64)
            .collect()
    }

    /// External force and torque (world frame, at each body's centre of mass) on every
    /// body, held until changed; `wrenches[k]` for body k, missing ones are zero.
    pub fn set_wrenches(&mut self, wrenches: &[(Vector3<f64>, Vector3<f64>)]) {
        for (k, h) in self.link_bodies.iter().enumerate() {
            let b = &mut self.bodies[*h];
            b.reset_forces(false);
            b.reset_torques(false);
            if let Some((f, t)) = wrenches.get(k) {
                b.add_force(Vector::new(f.x as f32, f.y as f32, f.z as f32), true);
                b.add_torque(Vector::new(t.x as f32, t.y as f32, t.z as f32), true);
            }
        }
    }

    /// Sets the root's linear and angular velocity (world frame) and the joint velocities,
    /// e.g. for extreme initial states (HWC-LoCo Table 9).
    pub fn set_velocities(&mut self, lin: Vector3<f64>, ang: Vector3<f64>, qd: &[f64]) {
        let ids = self.dof_assembly_ids();
        let Some(&first) = self.dof_joints.first() else {
            return;
        };
        let Some((mb, _)) = self.multibody_joints.get_mut(first) else {
            return;
        };
        {
            let mut v = mb.generalized_velocity_mut();
            for i in 0..3 {
                v[i] = lin[i] as f32;
                v[3 + i] = ang[i] as f32;
            }
            for (d, id) in ids.iter().enumerate() {
                v[*id] = qd.get(d).copied().unwrap_or(0.0) as f32;
            }
        }
        mb.forward_kinematics(&self.bodies, true);
        mb.update_rigid_bodies(&mut self.bodies, true);
    }

    /// World position of each foot's sole centre.
    pub fn sole_centres(&self) -> Vec<Vector3<f64>> {
        self.feet
            .iter()
            .map(|(b, rel)| {
                (from_pose(self.bodies[self.link_bodies[*b]].position()) * rel)
                    .translation
                    .vector
            })
            .collect()
    }

    pub fn base_pose(&self) -> Isometry3<f64> {
        from_pose(self.bodies[self.root].position())
    }

    pub fn base_velocity(&self) -> (Vector3<f64>, Vector3<f64>) {
        let b = &self.bodies[self.root];
        let (v, w) = (b.linvel(), b.angvel());
        (
            Vector3::new(v.x as f64, v.y as f64, v.z as f64),
            Vector3::new(w.x as f64, w.y as f64, w.z as f64),
        )
    }

    /// Every body's pose and velocity, as bytes, in a fixed order (for state hashes).
    pub fn state_bytes(&self, out: &mut Vec<u8>) {
        for (_, b) in self.bodies.iter() {
            let p = b.position();
            let (v, w) = (b.linvel(), b.angvel());
            for x in [
                p.translation.x,
                p.translation.y,
                p.translation.z,
                p.rotation.x,
                p.rotation.y,
                p.rotation.z,
                p.rotation.w,
                v.x,
                v.y,
                v.z,
                w.x,
                w.y,
                w.z,
            ] {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
    }

    /// True when any value of the state is NaN or infinite.
    pub fn has_non_finite(&self) -> bool {
        self.bodies.iter().any(|(_, b)| !body_finite(b))
    }

    /// Non-finite, or moving faster than any robot link can (a solver blow-up that has
    /// not reached NaN yet: 50 m/s, 300 rad/s). One pass: it runs every control step.
    pub fn has_diverged(&self) -> bool {
        self.bodies.iter().any(|(_, b)| {
            !body_finite(b) || b.linvel().length() > 50.0 || b.angvel().length() > 300.0
        })
    }
}

/// The terrain as one fixed collider: its heightfield, or a large box under flat ground.
fn add_ground(
    terrain: &Terrain,
    friction: f32,
    groups: InteractionGroups,
    bodies: &mut RigidBodySet,
    colliders: &mut ColliderSet,
) -> ColliderHandle {
    let ground_body = bodies.insert(RigidBodyBuilder::fixed().build());
    let ground_collider = match (&terrain.shape, &terrain.grid) {
        (Some(shape), Some(grid)) => {
            ColliderBuilder::new(shape.clone()).position(super::terrain::heightfield_pose(grid))
        }
        _ => ColliderBuilder::cuboid(500.0, 500.0, 1.0)
            .position(Pose::from_translation(Vector::new(0.0, 0.0, -1.0))),
    };
    colliders.insert_with_parent(
        ground_collider
            .friction(friction)
            .collision_groups(groups)
            .build(),
        ground_body,
        bodies,
    )
}

/// The solver settings: the physics rate and the iteration counts of `opts`.
fn integration_parameters(ctl: &Control, opts: &SimOptions) -> IntegrationParameters {
    IntegrationParameters {
        dt: (1.0 / ctl.physics_hz) as f32,
        num_solver_iterations: opts.solver_iterations.max(1),
        num_internal_pgs_iterations: opts.pgs_iterations.max(1),
        // Clustering merges heightfield manifolds for the solver but leaves their
        // impulses double-counted in the pair readout (1.33x body weight on a flat
        // heightfield); contact forces feed rewards, ZMP and terminations.
        contact_clustering: false,
        ..Default::default()
    }
}

/// Body indices: the root first, then the other bodies in tree order. Returns the
/// handles in that order and, per URDF link, the index of the body it was merged into.
fn body_order(
    m: &KinematicModel,
    owner: &[usize],
    handles: &[Option<RigidBodyHandle>],
    root: RigidBodyHandle,
) -> (Vec<RigidBodyHandle>, Vec<usize>) {
    let mut link_bodies = vec![root];
    let mut body_index = vec![usize::MAX; m.links.len()];
    body_index[m.root] = 0;
    for &l in &m.order {
        if l != m.root
            && let Some(h) = handles[l]
        {
            body_index[l] = link_bodies.len();
            link_bodies.push(h);
        }
    }
    let link_owner: Vec<usize> = (0..m.links.len()).map(|k| body_index[owner[k]]).collect();
    (link_bodies, link_owner)
}

/// Mass of every link merged into body `l`, in that body's frame, with the randomized
/// link-mass scales, base CoM offset and added base mass of `dynamics`.
fn merged_mass(
    m: &KinematicModel,
    owner: &[usize],
    l: usize,
    world: &[Isometry3<f64>],
    dynamics: &Dynamics,
) -> MassProperties {
    let mut mp = MassProperties::default();
    for (k, link) in m.links.iter().enumerate() {
        if owner[k] != l || link.mass <= 0.0 {
            continue;
        }
        let scale = dynamics.link_mass_scale.get(k).copied().unwrap_or(1.0);
        let rel = to_pose(&(world[l].inverse() * world[k]));
        let i = link.inertia;
        let inertia = rapier3d::math::Matrix::from_cols_array(&[
            i[(0, 0)] as f32,
            i[(1, 0)] as f32,
            i[(2, 0)] as f32,
            i[(0, 1)] as f32,
            i[(1, 1)] as f32,
            i[(2, 1)] as f32,
            i[(0, 2)] as f32,
            i[(1, 2)] as f32,
            i[(2, 2)] as f32,
        ]) * scale as f32;
        let mut c = link.com;
        if k == m.root {
            c += dynamics.base_com_offset;
        }
        let local = MassProperties::with_inertia_matrix(
            Vector::new(c.x as f32, c.y as f32, c.z as f32),
            (link.mass * scale) as f32,
            inertia,
        );
        mp += local.transform_by(&rel);
        if k == m.root && dynamics.base_added_mass != 0.0 {
            // A point mass at the (shifted) root CoM; a negative one is clamped so
            // the root keeps a positive mass.
            let added = dynamics.base_added_mass.max(-0.9 * link.mass * scale);
            let point = MassProperties::new(
                Vector::new(c.x as f32, c.y as f32, c.z as f32),
                added as f32,
                Vector::ZERO,
            );
            mp += point.transform_by(&rel);
        }
    }
    mp
}

/// The links in their initial world poses, grouped into bodies (`owner`, see
/// [`KinematicModel::body_owners`]).
struct Layout<'a> {
    m: &'a KinematicModel,
    owner: &'a [usize],
    world: &'a [Isometry3<f64>],
}

impl Layout<'_> {
    /// One dynamic body per body-owning link, in tree order, with the merged mass of its
    /// links and their colliders; per link, the handle of the body it owns (None for a
    /// link merged into another's).
    fn add_bodies(
        &self,
        dynamics: &Dynamics,
        collision: (f32, InteractionGroups),
        bodies: &mut RigidBodySet,
        colliders: &mut ColliderSet,
    ) -> Vec<Option<RigidBodyHandle>> {
        let (m, owner, world) = (self.m, self.owner, self.world);
        let mut handles = vec![None; m.links.len()];
        for &l in &m.order {
            if owner[l] != l {
                continue;
            }
            let body = RigidBodyBuilder::dynamic()
                .pose(to_pose(&world[l]))
                .additional_mass_properties(merged_mass(m, owner, l, world, dynamics))
                .can_sleep(false)
                .build();
            let h = bodies.insert(body);
            handles[l] = Some(h);
            self.attach_colliders(l, h, collision, colliders, bodies);
        }
        handles
    }

    /// Per foot: the index of the body carrying it (`link_owner`) and the sole centre in
    /// that body's frame.
    fn sole_frames(&self, ctl: &Control, link_owner: &[usize]) -> Vec<(usize, Isometry3<f64>)> {
        let (owner, world) = (self.owner, self.world);
        let mut feet = Vec::with_capacity(ctl.feet.len());
        for &f in &ctl.feet {
            let sole = Isometry3::from_parts(
                Translation3::from(ctl.sole_centre().coords),
                UnitQuaternion::identity(),
            );
            feet.push((link_owner[f], world[owner[f]].inverse() * world[f] * sole));
        }
        feet
    }

    /// The collision shapes of every link merged into body `l` (handle `h`), massless.
    fn attach_colliders(
        &self,
        l: usize,
        h: RigidBodyHandle,
        (friction, groups): (f32, InteractionGroups),
        colliders: &mut ColliderSet,
        bodies: &mut RigidBodySet,
    ) {
        let (m, owner, world) = (self.m, self.owner, self.world);
        for (k, link) in m.links.iter().enumerate() {
            if owner[k] != l {
                continue;
            }
            let rel = world[l].inverse() * world[k];
            for c in &link.collisions {
                let shape = match &c.shape {
                    Shape::Box { size } => ColliderBuilder::cuboid(
                        (size.x / 2.0) as f32,
                        (size.y / 2.0) as f32,
                        (size.z / 2.0) as f32,
                    ),
                    Shape::Capsule { radius, length } => {
                        ColliderBuilder::capsule_z((length / 2.0) as f32, *radius as f32)
                    }
                    Shape::Cylinder { radius, length } => {
                        // rapier's cylinder is along y; URDF's along z.
                        ColliderBuilder::cylinder((length / 2.0) as f32, *radius as f32)
                    }
                    Shape::Sphere { radius } => ColliderBuilder::ball(*radius as f32),
                    Shape::Mesh { .. } => continue,
                };
                let mut pose = rel * c.origin;
                if matches!(c.shape, Shape::Cylinder { .. }) {
                    pose *= UnitQuaternion::from_axis_angle(
                        &Vector3::x_axis(),
                        std::f64::consts::FRAC_PI_2,
                    );
                }
                colliders.insert_with_parent(
                    shape
                        .density(0.0)
                        .position(to_pose(&pose))
                        .friction(friction)
                        .collision_groups(groups)
                        .build(),
                    h,
                    bodies,
                );
            }
        }
    }
}

/// One revolute multibody joint per movable URDF joint, its free axis (x) turned onto the
/// URDF axis on both sides, with the walking PD motor and the joint limits.
fn add_joints(
    m: &KinematicModel,
    ctl: &Control,
    owner: &[usize],
    handles: &[Option<RigidBodyHandle>],
    world: &[Isometry3<f64>],
) -> Result<(MultibodyJointSet, Vec<MultibodyJointHandle>)> {
    let mut multibody_joints = MultibodyJointSet::new();
    let mut dof_joints = Vec::with_capacity(m.dof_count());
    for &j in &m.dofs {
        let joint = &m.joints[j];
        if joint.kind == JointKind::Prismatic {
            bail!("joint {}: prismatic joints are not simulated", joint.name);
        }
        let parent_body = owner[joint.parent];
        let (p, c) = (
            handles[parent_body]
                .ok_or_else(|| anyhow!("no body for {}", m.links[parent_body].name))?,
            handles[joint.child]
                .ok_or_else(|| anyhow!("no body for {}", m.links[joint.child].name))?,
        );
        let align = UnitQuaternion::rotation_between(&Vector3::x(), &joint.axis.into_inner())
            .unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
            });
        let frame_in_parent = world[parent_body].inverse() * world[joint.parent] * joint.origin;
        let f1 = frame_in_parent * Isometry3::from_parts(Translation3::identity(), align);
        let f2 = Isometry3::from_parts(Translation3::identity(), align);
        let d = joint
            .dof
            .ok_or_else(|| anyhow!("joint {} has no dof", joint.name))?;
        let mut builder = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
            .local_frame1(to_pose(&f1))
            .local_frame2(to_pose(&f2))
            .motor_model(JointAxis::AngX, MotorModel::ForceBased)
            .motor_position(
                JointAxis::AngX,
                ctl.default_q[d] as f32,
                ctl.pd.stiffness[d] as f32,
                ctl.pd.damping[d] as f32,
            )
            .motor_max_force(JointAxis::AngX, ctl.pd.torque_limit[d] as f32);
        if joint.lower.is_finite() && joint.upper.is_finite() {
            builder = builder.limits(JointAxis::AngX, [joint.lower as f32, joint.upper as f32]);
        }
        let h = multibody_joints
            .insert(p, c, builder.build(), true)
            .ok_or_else(|| anyhow!("joint {} would close a kinematic loop", joint.name))?;
        dof_joints.push(h);
    }
    Ok((multibody_joints, dof_joints))
}

fn body_finite(b: &RigidBody) -> bool {
    let p = b.position();
    p.translation.is_finite()
        && p.rotation.is_finite()
        && b.linvel().is_finite()
        && b.angvel().is_finite()
}

#[cfg(test)]
mod tests {
    //! The vendored rapier's sparse mass-matrix assembly and its Cholesky inverse
    //! (vendor/rapier3d/PATCHES.md), checked against the textbook dense sum over links.
    use super::*;
    use nalgebra::{DMatrix, Matrix6};

    #[test]
    fn patched_multibody_mass_matrix_matches_the_dense_sum_over_links() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        for name in ["h1", "g1"] {
            let robot = crate::robot::spec::load(root, name).expect("robot");
            let ctl = robot.control.as_ref().expect("control");
            let base = Isometry3::translation(0.0, 0.0, ctl.nominal_base_height + 0.2);
            let mut w = RapierWorld::new(
                &robot,
                &base,
                &ctl.default_q,
                &SimOptions::default(),
                &Terrain::flat(),
                &Dynamics::default(),
            )
            .expect("world");
            // A moving, tilted, bent state: every link off its zero-pose axes.
            let n = ctl.default_q.len();
            let qd: Vec<f64> = (0..n).map(|d| ((d as f64) * 1.7).sin() * 2.0).collect();
            w.set_velocities(
                Vector3::new(0.4, -0.2, 0.1),
                Vector3::new(0.8, -0.5, 1.1),
                &qd,
            );
            let targets: Vec<f64> = (0..n).map(|d| ((d as f64) * 0.9).cos() * 0.4).collect();
            w.set_targets(&targets);
            for _ in 0..10 {
                w.step();
            }
            let (mb, _) = w
                .multibody_joints
                .get_mut(w.dof_joints[0])
                .expect("multibody");
            // Runs forward kinematics, the sparse assembly and the factorization (at dt = 0:
            // no damping, spring or gyroscopic terms, as the reference below).
            let inv_diag = mb.dof_inverse_inertia(&w.bodies);

            let nd = mb.ndofs();
            let mut m = DMatrix::<f64>::zeros(nd, nd);
            for (i, link) in mb.links().enumerate() {
                let mp = w.bodies[link.rigid_body_handle()].mass_properties();
                let (mass, inertia) = (mp.effective_mass(), mp.effective_angular_inertia());
                let mut rb = Matrix6::<f64>::zeros();
                for (r, v) in [mass.x, mass.y, mass.z].iter().enumerate() {
                    rb[(r, r)] = *v as f64;
                }
                let ii = [
                    [inertia.m11, inertia.m12, inertia.m13],
                    [inertia.m12, inertia.m22, inertia.m23],
                    [inertia.m13, inertia.m23, inertia.m33],
                ];
                for (r, row) in ii.iter().enumerate() {
                    for (c, v) in row.iter().enumerate() {
                        rb[(3 + r, 3 + c)] = *v as f64;
                    }
                }
                let j = mb.body_jacobian(i).map(|v| v as f64);
                m += j.transpose() * rb * &j;
            }
            for d in 0..nd {
                m[(d, d)] += mb.armature()[d] as f64;
            }
            let inv = m.try_inverse().expect("the mass matrix is invertible");
            for d in 0..nd {
                let (got, want) = (inv_diag[d] as f64, inv[(d, d)]);
                assert!(
                    (got - want).abs() <= 1e-4 * want.abs(),
                    "{name}: (M^-1)[{d},{d}] = {got} vs dense {want}"
                );
            }
        }
    }
}
