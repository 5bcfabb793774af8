//! The tree backend: one robot as a floating-base kinematic tree in generalized
//! coordinates, stepped by its own reduced-coordinate dynamics.
//!
//! Per physics step (dt = 1 / physics_hz):
//! 1. bias forces (gravity, Coriolis and centrifugal, external wrenches) by recursive
//!    Newton-Euler, and the joint-space mass matrix by the composite-rigid-body
//!    algorithm, both over the tree in body coordinates;
//! 2. PD motors with their stiffness and damping implicit (the mass matrix gains
//!    `dt (kd + dt kp)` on the diagonal, as MuJoCo's implicit integrators do for
//!    position actuators), capped at the torque limit (a saturated motor is an explicit
//!    constant torque), plus joint armature;
//! 3. the mass matrix factored as `Lᵀ D L` along the tree's parent array (Featherstone's
//!    LTDL: no fill-in outside each dof's ancestor chain) and the unconstrained velocity
//!    solved from it;
//! 4. ground contacts (Coulomb friction, soft) and joint limits as velocity constraints,
//!    by projected Gauss-Seidel (see [`contact::ContactParams`]);
//! 5. semi-implicit Euler: positions advance with the new velocities.
//!
//! Everything is f64, sized at construction (no allocation inside a step), and in fixed
//! orders, so a step's bits depend on nothing but the state.

pub mod contact;
pub mod model;
pub mod spatial;

use anyhow::{Result, anyhow, bail};
use nalgebra::{DMatrix, DVector, Isometry3, Translation3, UnitQuaternion, Vector3};

use contact::{ContactParams, Ground, tangents};
use model::TreeModel;
use spatial::{Force, Inertia, M3, Motion, V3, Xform};

use crate::robot::model::KinematicModel;
use crate::robot::spec::Robot;
use crate::sim::terrain::Terrain;
use crate::sim::types::{Drive, Dynamics, SimOptions};

/// Constraint rows the Delassus buffer is sized for up front (two soles on the ground
/// and a few limits); more grow it once.
const TYPICAL_ROWS: usize = 32;

/// A ground contact found this step.
#[derive(Clone, Copy, Debug)]
struct ActiveContact {
    point: usize,
    body: usize,
    /// The contact point on the collider's surface (world).
    at: V3,
    normal: V3,
    t1: V3,
    t2: V3,
    distance: f64,
}

/// A joint near one of its limits: `sign` +1 at the lower limit, -1 at the upper.
#[derive(Clone, Copy, Debug)]
struct ActiveLimit {
    body: usize,
    sign: f64,
    distance: f64,
}

pub struct TreeWorld {
    model: TreeModel,
    params: ContactParams,
    dt: f64,
    substeps: usize,
    gravity: V3,
    friction: f64,
    ground: Ground,
    /// Per dof (robot order): the body it moves.
    dof_body: Vec<usize>,
    /// Velocity-index parent (usize::MAX for none), for the LTDL factorization.
    lambda: Vec<usize>,
    feet: Vec<(usize, Isometry3<f64>)>,

    // The state.
    base_rot: UnitQuaternion<f64>,
    base_pos: V3,
    /// Joint angle per body (index 0 unused).
    q: Vec<f64>,
    /// Base twist in base coordinates (angular, linear), then one rate per body joint.
    v: Vec<f64>,

    // Kinematics of the current state.
    xf: Vec<Xform>,
    rot: Vec<M3>,
    pos: Vec<V3>,
    vel: Vec<Motion>,

    // Drive and loads.
    drive: Drive,
    targets: Vec<f64>,
    kp: Vec<f64>,
    kd: Vec<f64>,
    tau_max: Vec<f64>,
    /// External force and torque per body (world frame, at the body's centre of mass).
    wrench: Vec<(V3, V3)>,

    // Scratch, sized once.
    acc: Vec<Motion>,
    frc: Vec<Force>,
    ic: Vec<Inertia>,
    mass: Vec<f64>,
    bias: Vec<f64>,
    rhs: Vec<f64>,
    zero_qdd: Vec<f64>,
    contacts: Vec<ActiveContact>,
    limits: Vec<ActiveLimit>,
    /// Constraint rows: Jacobians (dense rows), L^-ᵀ Jᵀ, the Delassus matrix, each row's
    /// ancestor chain (start and length in `chain`), and its target and free velocity.
    jac: Vec<f64>,
    half: Vec<f64>,
    delassus: Vec<f64>,
    chain: Vec<usize>,
    row_chain: Vec<(usize, usize)>,
    free_velocity: Vec<f64>,
    /// 1 / D of the factor, and one row of L^-ᵀ Jᵀ scaled by it.
    inv_d: Vec<f64>,
    scaled: Vec<f64>,
    compliance: Vec<f64>,
    inv_den: Vec<f64>,
    row_velocity: Vec<f64>,
    target: Vec<f64>,
    impulse: Vec<f64>,
    /// Per contact point: last step's impulse (world), the warm start.
    warm: Vec<V3>,
    /// Per body: last step's limit impulse.
    warm_limit: Vec<f64>,
    /// Ground reaction per body over the last physics step (N, world).
    contact_force: Vec<V3>,
    pub steps: u64,
}

impl TreeWorld {
    /// The robot with its root at `base` and joints at `initial_q` (at rest), on `terrain`.
    pub fn new(
        robot: &Robot,
        base: &Isometry3<f64>,
        initial_q: &[f64],
        opts: &SimOptions,
        terrain: &Terrain,
        dynamics: &Dynamics,
    ) -> Result<TreeWorld> {
        let ctl = robot
            .control
            .as_ref()
            .ok_or_else(|| anyhow!("robot {} has no control settings", robot.name))?;
        let substeps = (ctl.physics_hz / ctl.control_hz).round().max(1.0) as usize;
        let mut w = TreeWorld::bare(
            &robot.model,
            base,
            1.0 / ctl.physics_hz,
            substeps,
            terrain,
            dynamics,
        )?;
        w.params.iterations = opts.tree_iterations.max(1);
        if initial_q.len() != w.dof_body.len() {
            bail!(
                "{} joint positions for {} DoF",
                initial_q.len(),
                w.dof_body.len()
            );
        }
        for (d, &b) in w.dof_body.iter().enumerate() {
            w.q[b] = initial_q[d];
        }
        let sole = Isometry3::from_parts(
            Translation3::from(ctl.sole_centre().coords),
            UnitQuaternion::identity(),
        );
        w.feet = ctl
            .feet
            .iter()
            .map(|&f| (w.model.link_body[f], w.model.link_in_body[f] * sole))
            .collect();
        w.set_armature(&ctl.armature);
        w.drive = Drive::Pd;
        w.targets = ctl.default_q.clone();
        w.kp = ctl.pd.stiffness.clone();
        w.kd = ctl.pd.damping.clone();
        w.tau_max = ctl.pd.torque_limit.clone();
        w.kinematics();
        Ok(w)
    }

    /// `m` alone, limp (no motors, no feet), its root at `base` and its joints at zero:
    /// for checking the dynamics on any URDF.
    pub fn bare(
        m: &KinematicModel,
        base: &Isometry3<f64>,
        dt: f64,
        substeps: usize,
        terrain: &Terrain,
        dynamics: &Dynamics,
    ) -> Result<TreeWorld> {
        let model = TreeModel::new(m, dynamics)?;
        let nb = model.bodies.len();
        let nv = model.nv();
        let n_dof = m.dof_count();
        let mut dof_body = vec![usize::MAX; n_dof];
        for (b, body) in model.bodies.iter().enumerate().skip(1) {
            dof_body[body.dof] = b;
        }
        if dof_body.contains(&usize::MAX) {
            bail!("a dof of {} has no body", m.name);
        }
        let lambda = (0..nv)
            .map(|k| model.dof_parent(k).unwrap_or(usize::MAX))
            .collect();
        let np = model.contact_points.len();
        let rows = 3 * np + nb;
        let g = dynamics.gravity_offset;
        let mut w = TreeWorld {
            params: ContactParams::default(),
            dt,
            substeps: substeps.max(1),
            gravity: V3::new(g.x, g.y, -9.81 + g.z),
            friction: dynamics.friction,
            ground: Ground::of(terrain),
            dof_body,
            lambda,
            feet: Vec::new(),
            base_rot: base.rotation,
            base_pos: base.translation.vector,
            q: vec![0.0; nb],
            v: vec![0.0; nv],
            xf: vec![
                Xform {
                    e: M3::identity(),
                    r: V3::zeros()
                };
                nb
            ],
            rot: vec![M3::identity(); nb],
            pos: vec![V3::zeros(); nb],
            vel: vec![Motion::ZERO; nb],
            drive: Drive::Limp,
            targets: vec![0.0; n_dof],
            kp: vec![0.0; n_dof],
            kd: vec![0.0; n_dof],
            tau_max: vec![0.0; n_dof],
            wrench: vec![(V3::zeros(), V3::zeros()); nb],
            acc: vec![Motion::ZERO; nb],
            frc: vec![Force::ZERO; nb],
            ic: vec![Inertia::ZERO; nb],
            mass: vec![0.0; nv * nv],
            bias: vec![0.0; nv],
            rhs: vec![0.0; nv],
            zero_qdd: vec![0.0; nv],
            contacts: Vec::with_capacity(np),
            limits: Vec::with_capacity(nb),
            jac: Vec::with_capacity(rows * nv),
            half: Vec::with_capacity(rows * nv),
            delassus: Vec::with_capacity(TYPICAL_ROWS * TYPICAL_ROWS),
            chain: Vec::with_capacity(rows * nv),
            row_chain: Vec::with_capacity(rows),
            free_velocity: Vec::with_capacity(rows),
            inv_d: vec![0.0; nv],
            compliance: Vec::with_capacity(rows),
            inv_den: Vec::with_capacity(rows),
            row_velocity: Vec::with_capacity(rows),
            scaled: vec![0.0; nv],
            target: Vec::with_capacity(rows),
            impulse: Vec::with_capacity(rows),
            warm: vec![V3::zeros(); np],
            warm_limit: vec![0.0; nb],
            contact_force: vec![V3::zeros(); nb],
            steps: 0,
            model,
        };
        w.kinematics();
        Ok(w)
    }

    pub fn model(&self) -> &TreeModel {
        &self.model
    }

    /// Rotor inertia (kg m^2) of each joint, robot dof order.
    pub fn set_armature(&mut self, armature: &[f64]) {
        for (d, &b) in self.dof_body.iter().enumerate() {
            self.model.armature[b] = armature.get(d).copied().unwrap_or(0.0);
        }
    }

    pub fn set_drive(&mut self, drive: Drive) {
        self.drive = drive;
    }

    /// PD targets, gains and torque limits (per dof) until changed.
    pub fn set_pd(&mut self, targets: &[f64], kp: &[f64], kd: &[f64], tau: &[f64]) {
        self.targets.copy_from_slice(targets);
        self.kp.copy_from_slice(kp);
        self.kd.copy_from_slice(kd);
        self.tau_max.copy_from_slice(tau);
    }

    /// External force and torque (world frame, at each body's centre of mass) on every
    /// body, held until changed; missing ones are zero.
    pub fn set_wrenches(&mut self, wrenches: &[(Vector3<f64>, Vector3<f64>)]) {
        for (k, w) in self.wrench.iter_mut().enumerate() {
            *w = wrenches
                .get(k)
                .copied()
                .unwrap_or((V3::zeros(), V3::zeros()));
        }
    }

    /// Sets the root's linear velocity (of its centre of mass, world frame, as rapier's
    /// bodies report it) and angular velocity (world frame), and the joint velocities.
    pub fn set_velocities(&mut self, lin: Vector3<f64>, ang: Vector3<f64>, qd: &[f64]) {
        let r0 = self.rot[0];
        let com = r0 * self.model.bodies[0].inertia.com();
        let origin_vel = lin - ang.cross(&com);
        let (w, v) = (r0.tr_mul(&ang), r0.tr_mul(&origin_vel));
        self.v[..3].copy_from_slice(w.as_slice());
        self.v[3..6].copy_from_slice(v.as_slice());
        for (d, &b) in self.dof_body.iter().enumerate() {
            self.v[TreeModel::dof_index(b)] = qd.get(d).copied().unwrap_or(0.0);
        }
        self.kinematics();
    }

    pub fn control_substeps(&self) -> usize {
        self.substeps
    }

    pub fn control_dt(&self) -> f64 {
        self.dt * self.substeps as f64
    }

    /// One control step: `substeps` physics steps.
    pub fn step(&mut self) {
        for _ in 0..self.substeps {
            self.physics_step();
        }
    }

    /// Poses and velocities of every body from the state.
    fn kinematics(&mut self) {
        self.rot[0] = self.base_rot.to_rotation_matrix().into_inner();
        self.pos[0] = self.base_pos;
        self.vel[0] = Motion {
            w: V3::new(self.v[0], self.v[1], self.v[2]),
            v: V3::new(self.v[3], self.v[4], self.v[5]),
        };
        for b in 1..self.model.bodies.len() {
            let body = &self.model.bodies[b];
            let p = body.parent.unwrap_or(0);
            let (x, r) = body.transform(self.q[b]);
            self.rot[b] = self.rot[p] * r;
            self.pos[b] = self.pos[p] + self.rot[p] * body.joint_pos;
            let qd = self.v[TreeModel::dof_index(b)];
            self.vel[b] = x.motion(&self.vel[p]).add(&Motion {
                w: body.axis * qd,
                v: V3::zeros(),
            });
            self.xf[b] = x;
        }
    }

    /// Recursive Newton-Euler: the generalized forces that give accelerations `qdd`
    /// at the current velocities, with gravity if `gravity`, less the external wrenches.
    /// Written into `self.bias`.
    fn rnea(&mut self, qdd: &[f64], gravity: bool) {
        let nb = self.model.bodies.len();
        let g = if gravity { self.gravity } else { V3::zeros() };
        // Gravity as an upward acceleration of the base (Featherstone's a_0 = -g).
        self.acc[0] = Motion {
            w: V3::new(qdd[0], qdd[1], qdd[2]),
            v: V3::new(qdd[3], qdd[4], qdd[5]) - self.rot[0].tr_mul(&g),
        };
        for b in 0..nb {
            let body = &self.model.bodies[b];
            if b > 0 {
                let p = body.parent.unwrap_or(0);
                let k = TreeModel::dof_index(b);
                let s_qd = Motion {
                    w: body.axis * self.v[k],
                    v: V3::zeros(),
                };
                self.acc[b] = self.xf[b]
                    .motion(&self.acc[p])
                    .add(&Motion {
                        w: body.axis * qdd[k],
                        v: V3::zeros(),
                    })
                    .add(&self.vel[b].cross_motion(&s_qd));
            }
            let inertia = &body.inertia;
            let momentum = inertia.apply(&self.vel[b]);
            let (f, t) = self.wrench[b];
            let (fb, tb) = (self.rot[b].tr_mul(&f), self.rot[b].tr_mul(&t));
            let ext = Force {
                n: tb + inertia.com().cross(&fb),
                f: fb,
            };
            self.frc[b] = inertia
                .apply(&self.acc[b])
                .add(&self.vel[b].cross_force(&momentum))
                .sub(&ext);
        }
        for b in (1..nb).rev() {
            let body = &self.model.bodies[b];
            self.bias[TreeModel::dof_index(b)] = body.axis.dot(&self.frc[b].n);
            let up = self.xf[b].force_to_parent(&self.frc[b]);
            let p = body.parent.unwrap_or(0);
            self.frc[p] = self.frc[p].add(&up);
        }
        self.bias[..3].copy_from_slice(self.frc[0].n.as_slice());
        self.bias[3..6].copy_from_slice(self.frc[0].f.as_slice());
    }

    /// Composite-rigid-body algorithm: the joint-space mass matrix into `self.mass`.
    fn crba(&mut self) {
        let nb = self.model.bodies.len();
        let nv = self.model.nv();
        for b in 0..nb {
            self.ic[b] = self.model.bodies[b].inertia;
        }
        for b in (1..nb).rev() {
            let p = self.model.bodies[b].parent.unwrap_or(0);
            let moved = self.ic[b].to_parent(&self.xf[b]);
            self.ic[p] = self.ic[p].add(&moved);
        }
        self.mass.iter_mut().for_each(|x| *x = 0.0);
        for b in 1..nb {
            let body = &self.model.bodies[b];
            let k = TreeModel::dof_index(b);
            let mut f = self.ic[b].apply(&Motion {
                w: body.axis,
                v: V3::zeros(),
            });
            self.mass[k * nv + k] = body.axis.dot(&f.n);
            let mut j = b;
            loop {
                let parent = self.model.bodies[j].parent.unwrap_or(0);
                f = self.xf[j].force_to_parent(&f);
                j = parent;
                if j == 0 {
                    break;
                }
                let kj = TreeModel::dof_index(j);
                let m = self.model.bodies[j].axis.dot(&f.n);
                self.mass[k * nv + kj] = m;
                self.mass[kj * nv + k] = m;
            }
            for r in 0..3 {
                self.mass[r * nv + k] = f.n[r];
                self.mass[k * nv + r] = f.n[r];
                self.mass[(3 + r) * nv + k] = f.f[r];
                self.mass[k * nv + 3 + r] = f.f[r];
            }
        }
        let root = &self.ic[0];
        let hx = root.h.cross_matrix();
        for r in 0..3 {
            for c in 0..3 {
                self.mass[r * nv + c] = root.i[(r, c)];
                self.mass[r * nv + 3 + c] = hx[(r, c)];
                self.mass[(3 + r) * nv + c] = -hx[(r, c)];
            }
            self.mass[(3 + r) * nv + 3 + r] = root.m;
        }
    }

    /// Featherstone's LTDL: `self.mass` becomes `L` (below the diagonal, unit diagonal
    /// implied) and `D` (on it), with `M = Lᵀ D L`, visiting only ancestor chains.
    fn factor(&mut self) {
        let nv = self.model.nv();
        let (m, lambda) = (&mut self.mass, &self.lambda);
        for k in (0..nv).rev() {
            let mut i = lambda[k];
            while i != usize::MAX {
                let a = m[k * nv + i] / m[k * nv + k];
                let mut j = i;
                while j != usize::MAX {
                    m[i * nv + j] -= a * m[k * nv + j];
                    j = lambda[j];
                }
                m[k * nv + i] = a;
                i = lambda[i];
            }
        }
        // Keep the upper triangle equal to the lower (L's transpose) for readability
        // of dumps: the solve reads only the lower part and the diagonal.
    }

    /// Solves `M x = b` in place with the factor.
    fn solve(mass: &[f64], lambda: &[usize], nv: usize, x: &mut [f64]) {
        for i in (0..nv).rev() {
            let mut j = lambda[i];
            while j != usize::MAX {
                x[j] -= mass[i * nv + j] * x[i];
                j = lambda[j];
            }
        }
        for i in 0..nv {
            x[i] /= mass[i * nv + i];
        }
        for i in 0..nv {
            let mut j = lambda[i];
            while j != usize::MAX {
                x[i] -= mass[i * nv + j] * x[j];
                j = lambda[j];
            }
        }
    }

    /// One physics step (see the module doc).
    fn physics_step(&mut self) {
        let nv = self.model.nv();
        let dt = self.dt;
        let qdd = std::mem::take(&mut self.zero_qdd);
        self.rnea(&qdd, true);
        self.zero_qdd = qdd;
        self.crba();
        for r in 0..6 {
            self.rhs[r] = -dt * self.bias[r];
        }
        for (d, &b) in self.dof_body.iter().enumerate() {
            let k = TreeModel::dof_index(b);
            let (q, qd) = (self.q[b], self.v[k]);
            self.mass[k * nv + k] += self.model.armature[b];
            let tau = match self.drive {
                Drive::Limp => 0.0,
                Drive::Pd => {
                    let (kp, kd, limit) = (self.kp[d], self.kd[d], self.tau_max[d]);
                    let t = kp * (self.targets[d] - q) - kd * qd;
                    if t.abs() <= limit {
                        self.mass[k * nv + k] += dt * (kd + dt * kp);
                        t - dt * kp * qd
                    } else {
                        limit.copysign(t)
                    }
                }
            };
            self.rhs[k] = dt * (tau - self.bias[k]);
        }
        self.factor();
        let mut rhs = std::mem::take(&mut self.rhs);
        Self::solve(&self.mass, &self.lambda, nv, &mut rhs);
        for (v, dv) in self.v.iter_mut().zip(&rhs) {
            *v += dv;
        }
        self.rhs = rhs;
        self.solve_constraints();
        for b in 1..self.model.bodies.len() {
            self.q[b] += dt * self.v[TreeModel::dof_index(b)];
        }
        let w = V3::new(self.v[0], self.v[1], self.v[2]);
        let lin = V3::new(self.v[3], self.v[4], self.v[5]);
        self.base_pos += self.rot[0] * lin * dt;
        self.base_rot = UnitQuaternion::new_normalize(
            (self.base_rot * UnitQuaternion::from_scaled_axis(w * dt)).into_inner(),
        );
        self.kinematics();
        self.steps += 1;
    }

    /// The Jacobian row of body `b`'s point `p` (world) along `u` (world): d(u . v_p)/dv.
    fn jacobian_row(&self, b: usize, p: &V3, u: &V3, out: &mut [f64]) {
        out.iter_mut().for_each(|x| *x = 0.0);
        let mut j = b;
        while j != 0 {
            let body = &self.model.bodies[j];
            let axis = self.rot[j] * body.axis;
            out[TreeModel::dof_index(j)] = axis.dot(&(p - self.pos[j]).cross(u));
            j = body.parent.unwrap_or(0);
        }
        let r0 = &self.rot[0];
        let ang = r0.tr_mul(&(p - self.pos[0]).cross(u));
        let lin = r0.tr_mul(u);
        out[..3].copy_from_slice(ang.as_slice());
        out[3..6].copy_from_slice(lin.as_slice());
    }

    /// Contacts and joint limits: finds them, builds their rows, and runs projected
    /// Gauss-Seidel on the velocities (warm-started), recording the contact forces.
    fn solve_constraints(&mut self) {
        let nv = self.model.nv();
        self.find_contacts();
        self.find_limits();
        self.contact_force.iter_mut().for_each(|f| *f = V3::zeros());
        let rows = 3 * self.contacts.len() + self.limits.len();
        if rows == 0 {
            return;
        }
        // The row buffers leave `self` for the solve, so each phase can borrow them beside
        // `self`; they come back at the end with their capacity (no allocation per step).
        let mut jac = std::mem::take(&mut self.jac);
        let mut half = std::mem::take(&mut self.half);
        let mut a = std::mem::take(&mut self.delassus);
        zeroed(&mut jac, rows * nv);
        zeroed(&mut half, rows * nv);
        zeroed(&mut a, rows * rows);
        self.build_constraints(&mut jac);
        self.delassus_operator(&jac, &mut half, &mut a, rows);
        self.free_velocities(&jac, rows);
        self.warm_row_velocities(&a, rows);
        self.row_compliance(&a, rows);
        self.projected_gauss_seidel(&a, rows);
        self.apply_impulses(&jac, rows);
        self.record_impulses();
        self.jac = jac;
        self.half = half;
        self.delassus = a;
    }

    /// The contact points that may touch the ground within this step (closer than the
    /// margin once their approach speed is counted); the others lose their warm start.
    fn find_contacts(&mut self) {
        let dt = self.dt;
        let p = self.params;
        self.contacts.clear();
        for (i, cp) in self.model.contact_points.iter().enumerate() {
            let x = self.pos[cp.body] + self.rot[cp.body] * cp.point;
            let (d, n) = self.ground.distance(&x);
            let distance = d - cp.radius;
            let approach = self.point_velocity(cp.body, &x).dot(&n).min(0.0) * dt;
            if distance + approach < p.margin {
                let (t1, t2) = tangents(&n);
                self.contacts.push(ActiveContact {
                    point: i,
                    body: cp.body,
                    at: x - n * cp.radius,
                    normal: n,
                    t1,
                    t2,
                    distance,
                });
            } else {
                self.warm[i] = V3::zeros();
            }
        }
    }

    /// The joints that may reach a limit within this step (the lower one checked first);
    /// the others lose their warm start.
    fn find_limits(&mut self) {
        let dt = self.dt;
        let p = self.params;
        self.limits.clear();
        for b in 1..self.model.bodies.len() {
            let body = &self.model.bodies[b];
            let (q, qd) = (self.q[b], self.v[TreeModel::dof_index(b)]);
            let near_lower =
                body.lower.is_finite() && q - body.lower + qd.min(0.0) * dt < p.limit_margin;
            let near_upper =
                body.upper.is_finite() && body.upper - q - qd.max(0.0) * dt < p.limit_margin;
            if near_lower {
                self.limits.push(ActiveLimit {
                    body: b,
                    sign: 1.0,
                    distance: q - body.lower,
                });
            } else if near_upper {
                self.limits.push(ActiveLimit {
                    body: b,
                    sign: -1.0,
                    distance: body.upper - q,
                });
            } else {
                self.warm_limit[b] = 0.0;
            }
        }
    }

    /// The constraint build: per contact a normal and two tangent rows, then one row per
    /// limit, each with its Jacobian, its warm-start impulse and its target velocity.
    /// Rows are stored compactly along their ancestor chain (stride nv): entry t of row r
    /// belongs to velocity index chain[start + t].
    fn build_constraints(&mut self, jac: &mut [f64]) {
        self.chain.clear();
        self.row_chain.clear();
        self.target.clear();
        self.impulse.clear();
        self.contact_rows(jac);
        self.limit_rows(jac);
    }

    /// The three rows of each contact (normal, then the tangents), warm-started from last
    /// step's impulse projected back into the friction cone.
    fn contact_rows(&mut self, jac: &mut [f64]) {
        let nv = self.model.nv();
        let (dt, p) = (self.dt, self.params);
        let mut dense = std::mem::take(&mut self.scaled);
        for (c, ct) in self.contacts.iter().enumerate() {
            let (start, len) = push_chain(
                &mut self.chain,
                &self.lambda,
                TreeModel::chain_start(ct.body),
            );
            for (r, u) in [ct.normal, ct.t1, ct.t2].iter().enumerate() {
                let row = 3 * c + r;
                self.jacobian_row(ct.body, &ct.at, u, &mut dense);
                for (t, &k) in self.chain[start..start + len].iter().enumerate() {
                    jac[row * nv + t] = dense[k];
                }
                self.row_chain.push((start, len));
            }
            let warm = self.warm[ct.point];
            let ln = warm.dot(&ct.normal).max(0.0);
            let (l1, l2) = into_cone(warm.dot(&ct.t1), warm.dot(&ct.t2), self.friction * ln);
            self.impulse.extend_from_slice(&[ln, l1, l2]);
            self.target
                .extend_from_slice(&[target_velocity(ct.distance, dt, &p), 0.0, 0.0]);
        }
        self.scaled = dense;
    }

    /// One row per joint near a limit, after the contact rows: the joint's own rate,
    /// signed so that a positive impulse pushes away from the limit.
    fn limit_rows(&mut self, jac: &mut [f64]) {
        let nv = self.model.nv();
        let (dt, p) = (self.dt, self.params);
        let base = 3 * self.contacts.len();
        for (l, lim) in self.limits.iter().enumerate() {
            let row = base + l;
            let k = TreeModel::dof_index(lim.body);
            let chain = push_chain(&mut self.chain, &self.lambda, k);
            jac[row * nv] = lim.sign;
            self.row_chain.push(chain);
            self.impulse.push(self.warm_limit[lim.body].max(0.0));
            self.target.push(target_velocity(lim.distance, dt, &p));
        }
    }

    /// The Delassus operator A = J M^-1 Jᵀ = (L^-ᵀ Jᵀ)ᵀ D^-1 (L^-ᵀ Jᵀ), with M = Lᵀ D L,
    /// into `a` (rows x rows), with L^-ᵀ Jᵀ into `half`.
    fn delassus_operator(&mut self, jac: &[f64], half: &mut [f64], a: &mut [f64], rows: usize) {
        half.copy_from_slice(jac);
        self.chain_back_substitution(half, rows);
        self.delassus_products(half, a, rows);
    }

    /// `half` becomes L^-ᵀ Jᵀ. It stays on each row's chain, and a chain is a dof's whole
    /// ancestor path, so the back-substitution is a dense triangle on it.
    fn chain_back_substitution(&self, half: &mut [f64], rows: usize) {
        let nv = self.model.nv();
        for r in 0..rows {
            let (start, len) = self.row_chain[r];
            let chain = &self.chain[start..start + len];
            let x = &mut half[r * nv..r * nv + len];
            for t in 0..len {
                let xt = x[t];
                if xt == 0.0 {
                    continue;
                }
                let li = &self.mass[chain[t] * nv..(chain[t] + 1) * nv];
                for u in t + 1..len {
                    x[u] -= li[chain[u]] * xt;
                }
            }
        }
    }

    /// The entries of A (both triangles), each a dot product of two rows of `half`, one
    /// scaled by D^-1, over the part of their chains they share.
    fn delassus_products(&mut self, half: &[f64], a: &mut [f64], rows: usize) {
        let nv = self.model.nv();
        for k in 0..nv {
            self.inv_d[k] = 1.0 / self.mass[k * nv + k];
        }
        // Two chains share their tails (the common ancestors, down to the base).
        for r in 0..rows {
            let (sr, lr) = self.row_chain[r];
            let cr = &self.chain[sr..sr + lr];
            for (t, &k) in cr.iter().enumerate() {
                self.scaled[t] = half[r * nv + t] * self.inv_d[k];
            }
            for s in r..rows {
                let (ss, ls) = self.row_chain[s];
                let shared = if ss == sr {
                    lr
                } else {
                    let cs = &self.chain[ss..ss + ls];
                    cr.iter()
                        .rev()
                        .zip(cs.iter().rev())
                        .take_while(|(x, y)| x == y)
                        .count()
                };
                let hr = &self.scaled[lr - shared..lr];
                let hs = &half[s * nv + ls - shared..s * nv + ls];
                let sum: f64 = hr.iter().zip(hs).map(|(x, y)| x * y).sum();
                a[r * rows + s] = sum;
                a[s * rows + r] = sum;
            }
        }
    }

    /// Each row's velocity before any impulse: J v_free.
    fn free_velocities(&mut self, jac: &[f64], rows: usize) {
        let nv = self.model.nv();
        self.free_velocity.clear();
        for r in 0..rows {
            let (start, len) = self.row_chain[r];
            let v: f64 = self.chain[start..start + len]
                .iter()
                .enumerate()
                .map(|(t, &k)| jac[r * nv + t] * self.v[k])
                .sum();
            self.free_velocity.push(v);
        }
    }

    /// Row velocities w = J v_free + A lambda at the warm start, kept current as impulses
    /// change (an update is one column of A, a dot product never).
    fn warm_row_velocities(&mut self, a: &[f64], rows: usize) {
        self.row_velocity.clear();
        self.row_velocity.extend_from_slice(&self.free_velocity);
        for r in 0..rows {
            let l = self.impulse[r];
            if l != 0.0 {
                add_column(&mut self.row_velocity, &a[r * rows..(r + 1) * rows], l);
            }
        }
    }

    /// Per row: its compliance (soft contact normals, near-rigid everything else) and the
    /// Gauss-Seidel step's denominator.
    fn row_compliance(&mut self, a: &[f64], rows: usize) {
        let p = self.params;
        let base = 3 * self.contacts.len();
        self.compliance.clear();
        self.inv_den.clear();
        for r in 0..rows {
            let diag = a[r * rows + r];
            let soft = r < base && r % 3 == 0;
            let reg = if soft {
                p.regularization
            } else {
                p.rigid_regularization
            } * diag;
            self.compliance.push(reg);
            self.inv_den.push(1.0 / (diag + reg));
        }
    }

    /// Projected Gauss-Seidel sweeps over the rows, until the largest impulse change of a
    /// sweep is within the tolerance or the iteration count is spent.
    fn projected_gauss_seidel(&mut self, a: &[f64], rows: usize) {
        let p = self.params;
        for _ in 0..p.iterations {
            if self.pgs_sweep(a, rows) <= p.tolerance {
                break;
            }
        }
    }

    /// One Gauss-Seidel sweep: every contact (normal, then friction in its cone), then
    /// every limit. Returns the largest impulse change.
    fn pgs_sweep(&mut self, a: &[f64], rows: usize) -> f64 {
        let base = 3 * self.contacts.len();
        let mut change = 0.0f64;
        for c in 0..self.contacts.len() {
            let (dn, d1, d2) = self.contact_step(a, rows, c);
            change = change.max(dn).max(d1).max(d2);
        }
        for l in 0..self.limits.len() {
            let r = base + l;
            let old = self.impulse[r];
            let new = self.unilateral(a, rows, r);
            change = change.max((new - old).abs());
        }
        change
    }

    /// One Gauss-Seidel step of contact `c`: its normal (a non-negative impulse), then its
    /// friction pair (inside the cone mu * normal). Returns the three impulse changes.
    #[inline]
    fn contact_step(&mut self, a: &[f64], rows: usize, c: usize) -> (f64, f64, f64) {
        let (rn, r1, r2) = (3 * c, 3 * c + 1, 3 * c + 2);
        // Normal: a non-negative impulse.
        let old = self.impulse[rn];
        let new = self.unilateral(a, rows, rn);
        // Friction: inside the cone mu * normal.
        let (o1, o2) = (self.impulse[r1], self.impulse[r2]);
        let n1 = o1 - (self.row_velocity[r1] + self.compliance[r1] * o1) * self.inv_den[r1];
        let n2 = o2 - (self.row_velocity[r2] + self.compliance[r2] * o2) * self.inv_den[r2];
        let (n1, n2) = into_cone(n1, n2, self.friction * new);
        add_column(
            &mut self.row_velocity,
            &a[r1 * rows..(r1 + 1) * rows],
            n1 - o1,
        );
        add_column(
            &mut self.row_velocity,
            &a[r2 * rows..(r2 + 1) * rows],
            n2 - o2,
        );
        self.impulse[r1] = n1;
        self.impulse[r2] = n2;
        ((new - old).abs(), (n1 - o1).abs(), (n2 - o2).abs())
    }

    /// The velocity change of the impulses: M^-1 Jᵀ lambda, one solve.
    fn apply_impulses(&mut self, jac: &[f64], rows: usize) {
        let nv = self.model.nv();
        self.rhs.iter_mut().for_each(|x| *x = 0.0);
        for r in 0..rows {
            let (start, len) = self.row_chain[r];
            for (t, &k) in self.chain[start..start + len].iter().enumerate() {
                self.rhs[k] += jac[r * nv + t] * self.impulse[r];
            }
        }
        Self::solve(&self.mass, &self.lambda, nv, &mut self.rhs);
        for (v, dv) in self.v.iter_mut().zip(&self.rhs) {
            *v += dv;
        }
    }

    /// The impulses kept as next step's warm start, and the contact forces they give.
    fn record_impulses(&mut self) {
        let dt = self.dt;
        let base = 3 * self.contacts.len();
        for (c, ct) in self.contacts.iter().enumerate() {
            let world = ct.normal * self.impulse[3 * c]
                + ct.t1 * self.impulse[3 * c + 1]
                + ct.t2 * self.impulse[3 * c + 2];
            self.warm[ct.point] = world;
            self.contact_force[ct.body] += world / dt;
        }
        for (l, lim) in self.limits.iter().enumerate() {
            self.warm_limit[lim.body] = self.impulse[base + l];
        }
    }

    /// One Gauss-Seidel step of unilateral row `r` (a contact normal or a joint limit):
    /// its soft target velocity, a non-negative impulse; returns the new impulse.
    #[inline]
    fn unilateral(&mut self, a: &[f64], rows: usize, r: usize) -> f64 {
        let old = self.impulse[r];
        let residual = self.row_velocity[r] + self.compliance[r] * old - self.target[r];
        let new = (old - residual * self.inv_den[r]).max(0.0);
        if new != old {
            add_column(
                &mut self.row_velocity,
                &a[r * rows..(r + 1) * rows],
                new - old,
            );
            self.impulse[r] = new;
        }
        new
    }

    // ---- Readout ----

    pub fn body_count(&self) -> usize {
        self.model.bodies.len()
    }

    /// Index of the body URDF link `link` belongs to.
    pub fn body_of_link(&self, link: usize) -> usize {
        self.model.link_body[link]
    }

    pub fn foot_bodies(&self) -> Vec<usize> {
        self.feet.iter().map(|(b, _)| *b).collect()
    }

    pub fn body_masses(&self) -> Vec<f64> {
        self.model.bodies.iter().map(|b| b.inertia.m).collect()
    }

    /// World velocity of body `b`'s point `p` (world).
    fn point_velocity(&self, b: usize, p: &V3) -> V3 {
        let (r, v) = (&self.rot[b], &self.vel[b]);
        r * v.v + (r * v.w).cross(&(p - self.pos[b]))
    }

    pub fn foot_states(&self) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        self.feet
            .iter()
            .map(|(b, rel)| {
                let p = self.pos[*b] + self.rot[*b] * rel.translation.vector;
                (p, self.point_velocity(*b, &p))
            })
            .collect()
    }

    pub fn sole_centres(&self) -> Vec<Vector3<f64>> {
        self.foot_states().into_iter().map(|(p, _)| p).collect()
    }

    pub fn contact_forces(&self, out: &mut Vec<Vector3<f64>>) {
        out.clear();
        out.extend_from_slice(&self.contact_force);
    }

    pub fn joint_state(&self) -> (Vec<f64>, Vec<f64>) {
        let q = self.dof_body.iter().map(|&b| self.q[b]).collect();
        let qd = self
            .dof_body
            .iter()
            .map(|&b| self.v[TreeModel::dof_index(b)])
            .collect();
        (q, qd)
    }

    fn body_com(&self, b: usize) -> V3 {
        self.pos[b] + self.rot[b] * self.model.bodies[b].inertia.com()
    }

    pub fn com(&self) -> (Vector3<f64>, Vector3<f64>) {
        let (mut p, mut v, mut total) = (V3::zeros(), V3::zeros(), 0.0);
        for (b, body) in self.model.bodies.iter().enumerate() {
            let m = body.inertia.m;
            let c = self.body_com(b);
            p += c * m;
            v += self.point_velocity(b, &c) * m;
            total += m;
        }
        if total > 0.0 {
            (p / total, v / total)
        } else {
            (p, v)
        }
    }

    pub fn base_pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.base_pos), self.base_rot)
    }

    /// The root's centre-of-mass velocity and angular velocity (world), as rapier reports
    /// a body's.
    pub fn base_velocity(&self) -> (Vector3<f64>, Vector3<f64>) {
        let c = self.body_com(0);
        (self.point_velocity(0, &c), self.rot[0] * self.vel[0].w)
    }

    /// Every body's pose and velocity (world), as bytes, in body order.
    pub fn state_bytes(&self, out: &mut Vec<u8>) {
        for b in 0..self.model.bodies.len() {
            let q = UnitQuaternion::from_matrix(&self.rot[b]);
            let c = self.body_com(b);
            let v = self.point_velocity(b, &c);
            let w = self.rot[b] * self.vel[b].w;
            let p = self.pos[b];
            for x in [
                p.x, p.y, p.z, q.i, q.j, q.k, q.w, v.x, v.y, v.z, w.x, w.y, w.z,
            ] {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
    }

    pub fn has_non_finite(&self) -> bool {
        !(self.v.iter().all(|x| x.is_finite())
            && self.q.iter().all(|x| x.is_finite())
            && self.base_pos.iter().all(|x| x.is_finite()))
    }

    /// Non-finite, or a body faster than any robot link can move (50 m/s, 300 rad/s).
    pub fn has_diverged(&self) -> bool {
        if self.has_non_finite() {
            return true;
        }
        (0..self.model.bodies.len()).any(|b| {
            let w = self.vel[b].w.norm();
            let v = self.point_velocity(b, &self.body_com(b)).norm();
            v > 50.0 || w > 300.0
        })
    }

    // ---- The dynamics, exposed for checking ----

    /// The joint-space mass matrix at the current configuration (armature included).
    pub fn mass_matrix(&mut self) -> DMatrix<f64> {
        self.crba();
        let nv = self.model.nv();
        let mut m = DMatrix::from_row_slice(nv, nv, &self.mass);
        for b in 1..self.model.bodies.len() {
            let k = TreeModel::dof_index(b);
            m[(k, k)] += self.model.armature[b];
        }
        m
    }

    /// Inverse dynamics at the current state: the generalized forces that produce `qdd`
    /// (base twist rate in base coordinates, then joint accelerations).
    pub fn inverse_dynamics(&mut self, qdd: &[f64], gravity: bool) -> DVector<f64> {
        self.rnea(qdd, gravity);
        let mut out = DVector::from_column_slice(&self.bias);
        // Armature acts on joint accelerations only.
        for b in 1..self.model.bodies.len() {
            let k = TreeModel::dof_index(b);
            out[k] += self.model.armature[b] * qdd[k];
        }
        out
    }

    /// Solves `M x = b` with the tree factorization of the current mass matrix.
    pub fn mass_solve(&mut self, b: &[f64]) -> Vec<f64> {
        self.crba();
        let nv = self.model.nv();
        for bd in 1..self.model.bodies.len() {
            let k = TreeModel::dof_index(bd);
            self.mass[k * nv + k] += self.model.armature[bd];
        }
        self.factor();
        let mut x = b.to_vec();
        Self::solve(&self.mass, &self.lambda, nv, &mut x);
        x
    }

    /// Unconstrained, undriven accelerations at the current state (gravity and the
    /// external wrenches only).
    fn free_accelerations(&mut self) -> Vec<f64> {
        let qdd = vec![0.0; self.model.nv()];
        self.rnea(&qdd, true);
        let minus: Vec<f64> = self.bias.iter().map(|b| -b).collect();
        self.mass_solve(&minus)
    }

    /// One classical Runge-Kutta step of the unconstrained, undriven dynamics (no
    /// contacts, limits or motors): the reference integrator for conservation checks.
    pub fn rk4_free_step(&mut self, h: f64) {
        let nb = self.model.bodies.len();
        let (p0, r0, q0, v0) = (self.base_pos, self.base_rot, self.q.clone(), self.v.clone());
        // A state derivative: base position rate (world), base rotation rate (body
        // angular velocity), joint rates and accelerations.
        let deriv = |w: &mut TreeWorld| -> (V3, V3, Vec<f64>, Vec<f64>) {
            let lin = V3::new(w.v[3], w.v[4], w.v[5]);
            let ang = V3::new(w.v[0], w.v[1], w.v[2]);
            let qd: Vec<f64> = (0..nb)
                .map(|b| {
                    if b == 0 {
                        0.0
                    } else {
                        w.v[TreeModel::dof_index(b)]
                    }
                })
                .collect();
            let a = w.free_accelerations();
            (w.rot[0] * lin, ang, qd, a)
        };
        let set = |w: &mut TreeWorld, s: f64, k: &(V3, V3, Vec<f64>, Vec<f64>)| {
            w.base_pos = p0 + k.0 * s;
            w.base_rot = r0 * UnitQuaternion::from_scaled_axis(k.1 * s);
            for ((q, q0), qd) in w.q.iter_mut().zip(&q0).zip(&k.2).skip(1) {
                *q = q0 + qd * s;
            }
            for ((v, v0), a) in w.v.iter_mut().zip(&v0).zip(&k.3) {
                *v = v0 + a * s;
            }
            w.kinematics();
        };
        let k1 = deriv(self);
        set(self, h / 2.0, &k1);
        let k2 = deriv(self);
        set(self, h / 2.0, &k2);
        let k3 = deriv(self);
        set(self, h, &k3);
        let k4 = deriv(self);
        let mix = |a: &V3, b: &V3, c: &V3, d: &V3| (a + b * 2.0 + c * 2.0 + d) / 6.0;
        let mixv = |a: &[f64], b: &[f64], c: &[f64], d: &[f64]| -> Vec<f64> {
            (0..a.len())
                .map(|i| (a[i] + 2.0 * b[i] + 2.0 * c[i] + d[i]) / 6.0)
                .collect()
        };
        let k = (
            mix(&k1.0, &k2.0, &k3.0, &k4.0),
            mix(&k1.1, &k2.1, &k3.1, &k4.1),
            mixv(&k1.2, &k2.2, &k3.2, &k4.2),
            mixv(&k1.3, &k2.3, &k3.3, &k4.3),
        );
        set(self, h, &k);
    }

    /// Kinetic energy `½ vᵀ M v` (J), from the bodies' momenta.
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.model.bodies.len())
            .map(|b| {
                let i = &self.model.bodies[b].inertia;
                0.5 * self.vel[b].dot(&i.apply(&self.vel[b]))
            })
            .sum()
    }

    /// Linear momentum and angular momentum about the world origin (world frame).
    pub fn momentum(&self) -> (Vector3<f64>, Vector3<f64>) {
        let (mut lin, mut ang) = (V3::zeros(), V3::zeros());
        for b in 0..self.model.bodies.len() {
            let h = self.model.bodies[b].inertia.apply(&self.vel[b]);
            // Body momentum about the body origin, in world axes, moved to the origin.
            let (n, f) = (self.rot[b] * h.n, self.rot[b] * h.f);
            lin += f;
            ang += n + self.pos[b].cross(&f);
        }
        (lin, ang)
    }
}

/// Appends the velocity indices from `k` up its ancestor chain (descending) to `chain`;
/// returns where they start and how many.
fn push_chain(chain: &mut Vec<usize>, lambda: &[usize], k: usize) -> (usize, usize) {
    let start = chain.len();
    let mut i = k;
    while i != usize::MAX {
        chain.push(i);
        i = lambda[i];
    }
    (start, chain.len() - start)
}

/// `w += column * d` (elementwise, so it vectorizes without reordering any sum).
#[inline]
fn add_column(w: &mut [f64], column: &[f64], d: f64) {
    for (wi, ai) in w.iter_mut().zip(column) {
        *wi += ai * d;
    }
}

/// Friction impulses `(l1, l2)` projected onto the disc of radius `cap` (mu times the
/// normal impulse): the Coulomb cone.
#[inline]
fn into_cone(l1: f64, l2: f64, cap: f64) -> (f64, f64) {
    let norm = (l1 * l1 + l2 * l2).sqrt();
    if norm > cap {
        let s = if norm > 0.0 { cap / norm } else { 0.0 };
        (l1 * s, l2 * s)
    } else {
        (l1, l2)
    }
}

/// The velocity a unilateral row aims for: close a gap `distance` in one step, or push
/// out the part of an overlap deeper than `slop`, `erp` of it per step.
#[inline]
fn target_velocity(distance: f64, dt: f64, p: &ContactParams) -> f64 {
    if distance >= 0.0 {
        -distance / dt
    } else {
        p.erp * (-distance - p.slop).max(0.0) / dt
    }
}

/// Empties `buf` and fills it with `n` zeros (within its capacity once it has grown).
fn zeroed(buf: &mut Vec<f64>, n: usize) {
    buf.clear();
    buf.resize(n, 0.0);
}
