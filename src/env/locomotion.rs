//! One locomotion env: a robot on its terrain tile following velocity commands.
//!
//! Actions are PD targets around the default pose (`q0 + action_scale * a`), applied after
//! the randomized action delay. Every reset rebuilds the physics world (either backend)
//! with freshly drawn dynamics (Table 8), so masses, friction and gravity change per
//! episode. All randomness comes from the env's own ChaCha stream, so an env's trajectory
//! depends only on the seed, its index and its actions.

use std::collections::VecDeque;
use std::sync::Arc;

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

use super::config::{CurriculumRule, DisturbedBodies, EnvConfig, Profile, ReferenceGait};
use super::reward::{FootState, RewardInput, RewardSet};
use super::start_states::{self, StartState, StateTable};
use crate::core::permutation::SignedPermutation;
use crate::learn::estimator::EstimatorTargets;
use crate::robot::model::KinematicModel;
use crate::robot::spec::PdGains;
use crate::robot::spec::{Control, Robot};
use crate::sim::terrain::Terrain;
use crate::sim::world::{Drive, Dynamics, RobotWorld, SimOptions};
use crate::sim::zmp::{Zmp, ZmpTracker};

/// What stays the same for every env of a batch.
pub struct EnvShared {
    pub robot: Robot,
    pub terrain: Terrain,
    pub cfg: EnvConfig,
    pub sim: SimOptions,
    pub rewards: RewardSet,
    pub drive: Drive,
    pub q_default: Vec<f64>,
    q_lower: Vec<f64>,
    q_upper: Vec<f64>,
    kp: Vec<f64>,
    kd: Vec<f64>,
    tau_max: Vec<f64>,
    action_scale: f64,
    control_dt: f64,
    episode_steps: u64,
    nominal_height: f64,
    /// URDF links whose ground contact ends the episode.
    termination_links: Vec<usize>,
    hip_dofs: Vec<usize>,
    /// Per foot: its leg's dofs that the reference gait moves.
    gait_dofs: Vec<GaitDofs>,
    /// Height of the foot link's origin above its sole (m).
    foot_link_height: f64,
    height_points: Vec<(f64, f64)>,
    pub proprio_dim: usize,
    pub actor_dim: usize,
    pub critic_dim: usize,
    /// Collected states extreme resets may start from (`init.from_dataset`).
    pub start_states: Option<StateTable>,
}

impl EnvShared {
    /// Checks the config against the robot and fixes the observation sizes.
    pub fn new(
        robot: Robot,
        terrain: Terrain,
        cfg: EnvConfig,
        mut sim: SimOptions,
        drive: Drive,
        gains: Option<PdGains>,
    ) -> Result<Arc<EnvShared>> {
        // One backend per batch: the caller's override, else the env config's key.
        sim.physics = Some(sim.physics.unwrap_or(cfg.physics));
        let mut robot = robot;
        let Some(ctl) = robot.control.as_mut() else {
            bail!(
                "robot {} has no control settings (robot.toml) for an env",
                robot.name
            );
        };
        set_control_rate(ctl, cfg.control_hz, &robot.name)?;
        let ctl = &*ctl;
        // Configs built in code get the same checks as files (which also name the line).
        if let Some((key, msg)) = cfg.problems().into_iter().next() {
            bail!("env.{}: {msg}", key.join("."));
        }
        let rewards = RewardSet::new(&cfg.rewards)?;
        let m = &robot.model;
        let (q_lower, q_upper) = soft_limits(m, cfg.rewards.soft_dof_limit);
        let names = m.dof_names();
        let PdGains {
            stiffness: kp,
            damping: kd,
            torque_limit: tau_max,
        } = walking_gains(gains, ctl, &cfg, &names);
        let gait_dofs = if cfg.reference_gait.enabled {
            gait_dofs(m, &ctl.feet, &names, &robot.name, &cfg.reference_gait)?
        } else {
            Vec::new()
        };
        let dims = ObsDims::new(&cfg, m.dof_count());
        let control_dt = 1.0 / ctl.control_hz;
        Ok(Arc::new(EnvShared {
            q_default: ctl.default_q.clone(),
            q_lower,
            q_upper,
            kp,
            kd,
            tau_max,
            action_scale: ctl.action_scale,
            control_dt,
            episode_steps: (cfg.episode_s / control_dt).round().max(1.0) as u64,
            nominal_height: ctl.nominal_base_height,
            termination_links: ctl.termination_contacts.clone(),
            hip_dofs: hip_dofs(&names),
            gait_dofs,
            foot_link_height: -ctl.sole.z_offset,
            height_points: dims.height_points,
            proprio_dim: dims.proprio,
            actor_dim: dims.proprio * cfg.history,
            critic_dim: dims.critic,
            robot,
            terrain,
            cfg,
            sim,
            rewards,
            drive,
            start_states: None,
        }))
    }

    /// The same env whose extreme resets may start from `states` (rows of
    /// `start_states::columns` for this robot).
    pub fn with_start_states(shared: Arc<EnvShared>, states: StateTable) -> Result<Arc<EnvShared>> {
        let want = start_states::row_len(shared.dofs());
        if states.width() != want {
            bail!(
                "start states have {} columns, the robot's rows have {want}",
                states.width()
            );
        }
        let mut s = Arc::try_unwrap(shared)
            .map_err(|_| anyhow::anyhow!("start states must be set before the env is shared"))?;
        s.start_states = Some(states);
        Ok(Arc::new(s))
    }

    pub fn dofs(&self) -> usize {
        self.q_default.len()
    }

    /// The explicit features e_t of HWC-LoCo 4.3 as critic columns: the base velocity
    /// and, where the critic has them, the ZMP features (phi and the ZMP's offset from the
    /// support centre), which reach the policy Fourier-encoded.
    pub fn estimator_targets(&self) -> EstimatorTargets {
        let p = self.proprio_dim;
        let (columns, encoded_from) = match self.cfg.profile {
            // [proprio, lin_vel(3), force(3), torque(3), phi, zmp_x, zmp_y, ...]
            Profile::Hwcloco => (vec![p, p + 1, p + 2, p + 9, p + 10, p + 11], 3),
            // [lin_vel(3), proprio]
            Profile::Urg => (vec![0, 1, 2], 3),
        };
        EstimatorTargets {
            columns,
            encoded_from,
            frame: p,
        }
    }

    /// The left-right mirror of the actor observation and of the action (rsl_rl's
    /// symmetry), from the robot's joint mirror (`robot::mirror`) and the frame layout:
    /// base-frame angular velocity and roll flip x and z, gravity and commands flip y
    /// (and w_z), the gait phase moves half a period (the legs swap).
    pub fn mirror(&self) -> Result<(SignedPermutation, SignedPermutation)> {
        let joints = crate::robot::mirror::joint_mirror(&self.robot.model)?;
        let mut frame = SignedPermutation::identity(0);
        let ang_vel = [-1.0, 1.0, -1.0];
        let gravity = [1.0, -1.0, 1.0];
        let command = [1.0, -1.0, -1.0];
        let clock = [-1.0, -1.0];
        match self.cfg.profile {
            Profile::Hwcloco => {
                frame.extend_signs(&ang_vel);
                frame.extend_signs(&[-1.0, 1.0]);
                for _ in 0..3 {
                    frame.extend(&joints);
                }
                frame.extend_signs(&gravity);
                frame.extend_signs(&command);
                if self.cfg.gait_clock {
                    frame.extend_signs(&clock);
                }
            }
            Profile::Urg => {
                frame.extend_signs(&ang_vel);
                frame.extend_signs(&gravity);
                frame.extend_signs(&command);
                for _ in 0..3 {
                    frame.extend(&joints);
                }
                frame.extend_signs(&clock);
            }
        }
        debug_assert_eq!(frame.len(), self.proprio_dim);
        let mut actor = SignedPermutation::identity(0);
        for _ in 0..self.cfg.history {
            actor.extend(&frame);
        }
        Ok((actor, joints))
    }

    /// The walking PD gains (stiffness, damping) per dof, after the env's rules.
    pub fn pd_gains(&self) -> (&[f64], &[f64]) {
        (&self.kp, &self.kd)
    }

    pub fn control_dt(&self) -> f64 {
        self.control_dt
    }
}

/// The env's control rate replaces the robot's, so every world built from this robot
/// takes physics_hz / control_hz steps per action; it must divide the physics rate.
fn set_control_rate(ctl: &mut Control, control_hz: Option<f64>, robot: &str) -> Result<()> {
    if let Some(hz) = control_hz {
        if let Err(why) = check_control_rate(hz, ctl.physics_hz, robot) {
            bail!("env.control_hz: {why}");
        }
        ctl.control_hz = hz;
    }
    Ok(())
}

/// Whether a control rate divides a robot's physics rate (also checked at `--dry-run`).
pub fn check_control_rate(hz: f64, physics_hz: f64, robot: &str) -> Result<(), String> {
    let ratio = physics_hz / hz;
    if hz > 0.0 && ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-9 {
        Ok(())
    } else {
        Err(format!(
            "{hz} Hz does not divide robot {robot}'s physics_hz ({physics_hz} Hz)"
        ))
    }
}

/// Per dof, the joint range shrunk about its middle to `soft` of itself (clamped to
/// [0, 1]): beyond it `dof_pos_limits` and `dof_pos_excess` count. Unbounded joints
/// have no limit.
fn soft_limits(m: &KinematicModel, soft: f64) -> (Vec<f64>, Vec<f64>) {
    let n = m.dof_count();
    let soft = soft.clamp(0.0, 1.0);
    let (mut q_lower, mut q_upper) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for &j in &m.dofs {
        let (lo, hi) = (m.joints[j].lower, m.joints[j].upper);
        if lo.is_finite() && hi.is_finite() {
            let (mid, half) = ((lo + hi) / 2.0, (hi - lo) / 2.0 * soft);
            q_lower.push(mid - half);
            q_upper.push(mid + half);
        } else {
            q_lower.push(f64::NEG_INFINITY);
            q_upper.push(f64::INFINITY);
        }
    }
    (q_lower, q_upper)
}

/// The hip roll and yaw dofs `hip_pos` penalizes.
fn hip_dofs(names: &[&str]) -> Vec<usize> {
    names
        .iter()
        .enumerate()
        .filter(|(_, n)| n.contains("hip_roll") || n.contains("hip_yaw"))
        .map(|(i, _)| i)
        .collect()
}

/// The PD gains the actions drive: the caller's, else the robot's walking gains with the
/// env's gain rules on top. The rules apply to the walking gains, not to a scripted
/// controller's.
fn walking_gains(
    gains: Option<PdGains>,
    ctl: &Control,
    cfg: &EnvConfig,
    names: &[&str],
) -> PdGains {
    let mut out = gains.clone().unwrap_or_else(|| ctl.pd.clone());
    if gains.is_none() {
        for (d, name) in names.iter().enumerate() {
            if let Some(r) = cfg.gains.iter().find(|r| name.contains(&r.pattern)) {
                out.stiffness[d] = r.stiffness;
                out.damping[d] = r.damping;
            }
        }
    }
    out
}

/// One leg's dofs that the reference gait moves: hip pitch, knee and ankle pitch for the
/// lift and the stride, hip roll for sideways steps and hip yaw for turning ones.
#[derive(Clone, Copy, Debug)]
struct GaitDofs {
    hip_pitch: usize,
    knee: usize,
    ankle: usize,
    hip_roll: Option<usize>,
    hip_yaw: Option<usize>,
}

/// Per foot: its leg's dofs for the reference gait; a sideways or turning reference needs
/// the hip roll or yaw it moves.
fn gait_dofs(
    m: &KinematicModel,
    feet: &[usize],
    names: &[&str],
    robot: &str,
    rg: &ReferenceGait,
) -> Result<Vec<GaitDofs>> {
    let mut gait_dofs = Vec::new();
    for &f in feet {
        let link = &m.links[f].name;
        let side = if link.contains("left") {
            "left"
        } else {
            "right"
        };
        let find = |parts: &[&str]| {
            names
                .iter()
                .position(|n| n.starts_with(side) && parts.iter().all(|p| n.contains(p)))
        };
        let hip = find(&["hip_pitch"]);
        let knee = find(&["knee"]);
        let ankle = find(&["ankle_pitch"]).or_else(|| find(&["ankle"]));
        let (Some(hip_pitch), Some(knee), Some(ankle)) = (hip, knee, ankle) else {
            bail!(
                "env.reference_gait: robot {} has no {side} hip pitch, knee and ankle dofs for foot {link}",
                robot
            );
        };
        let dofs = GaitDofs {
            hip_pitch,
            knee,
            ankle,
            hip_roll: find(&["hip_roll"]),
            hip_yaw: find(&["hip_yaw"]),
        };
        if rg.side_stride != 0.0 && dofs.hip_roll.is_none() {
            bail!("env.reference_gait.side_stride: robot {robot} has no {side} hip roll dof");
        }
        if rg.turn != 0.0 && dofs.hip_yaw.is_none() {
            bail!("env.reference_gait.turn: robot {robot} has no {side} hip yaw dof");
        }
        gait_dofs.push(dofs);
    }
    Ok(gait_dofs)
}

/// The observation sizes: one proprioceptive frame, and the critic's row with its
/// privileged terms and terrain heights.
struct ObsDims {
    proprio: usize,
    critic: usize,
    height_points: Vec<(f64, f64)>,
}

impl ObsDims {
    fn new(cfg: &EnvConfig, n: usize) -> ObsDims {
        let clock = cfg.gait_clock && cfg.profile == Profile::Hwcloco;
        let proprio = 11 + 3 * n + if clock { 2 } else { 0 };
        let height_points = cfg.height_samples.points();
        let critic = match cfg.profile {
            Profile::Hwcloco => proprio + 3 + 6 + 3 + 2 + height_points.len(),
            Profile::Urg => proprio + 3,
        };
        ObsDims {
            proprio,
            critic,
            height_points,
        }
    }
}

/// One step's outcome for one env.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepInfo {
    pub reward: f64,
    /// r_T of A.2, unscaled.
    pub task_reward: f64,
    /// The episode ended (termination, timeout or NaN); the env has been reset.
    pub done: bool,
    /// Ended by the time limit (a policy should bootstrap through it).
    pub timeout: bool,
    /// Ended by a fall (termination contact, tilt or height).
    pub fell: bool,
    /// The simulation produced a non-finite state; caught and reset.
    pub nan: bool,
    pub base_height: f64,
    pub speed: f64,
    /// Base-frame (v_x, v_y, w_z) minus the command this step followed.
    pub vel_error: [f64; 3],
    pub phi: f64,
    pub feet_in_contact: usize,
    /// Total vertical ground force on the feet over the robot's weight.
    pub foot_force_over_weight: f64,
}

/// Per-episode numbers, reported when an episode ends.
#[derive(Clone, Copy, Debug, Default)]
pub struct EpisodeStats {
    pub steps: u64,
    pub ret: f64,
    pub task_reward_sum: f64,
    /// Mean of (v . v_cmd) / |v_cmd|^2 over steps with a moving command.
    pub tracking_ratio: Option<f64>,
    pub level: usize,
}

pub struct LocoEnv {
    pub index: u64,
    rng: ChaCha8Rng,
    world: RobotWorld,
    pub level: usize,
    pub column: usize,
    pub command: [f64; 3],
    step_in_episode: u64,
    action: Vec<f64>,
    action_prev: Vec<f64>,
    delayed: VecDeque<Vec<f64>>,
    delay: usize,
    qd_prev: Vec<f64>,
    motor_strength: Vec<f64>,
    /// Per joint: the episode's factors on Kp and Kd.
    gain_scale: Vec<[f64; 2]>,
    dynamics: Dynamics,
    wrenches: Vec<(Vector3<f64>, Vector3<f64>)>,
    /// Extra base force and torque for the remaining control steps (impulse pushes).
    push: Option<(Vector3<f64>, Vector3<f64>, u64)>,
    history: VecDeque<Vec<f64>>,
    zmp: ZmpTracker,
    last_zmp: (f64, [f64; 2]),
    /// Gait phase time (s).
    phase_t: f64,
    /// Per foot: time since lift-off (s), and contact at the last step.
    air_time: Vec<f64>,
    last_contact: Vec<bool>,
    /// Per foot: the sole's height (world z) when it last stood.
    stood_z: Vec<Option<f64>>,
    /// Where the episode's base started (world x, y), for the distance curriculum.
    spawn_xy: [f64; 2],
    /// Heading-mode target (rad); w_z follows it unless a command was set from outside.
    heading: f64,
    /// Whether the current command is in heading mode (`commands.heading`, or drawn so
    /// with `commands.heading_share`).
    heading_mode: bool,
    /// The command curriculum's v_x, v_y, w_z ranges, set by the batch while training
    /// (None: the config's).
    pub command_ranges: Option<[[f64; 2]; 3]>,
    command_set: bool,
    /// Heading hold (evaluation): w_z steers to `heading` within +- this, in heading
    /// mode or not.
    hold_wz: Option<f64>,
    /// Running means of v_y and w_z (base frame), for `tracking_drift`.
    mean_lateral: [f64; 2],
    /// Whether malicious command resampling is on (set by the batch from the curriculum).
    pub malicious: bool,
    episode: EpisodeStats,
    track_n: u64,
    track_sum: f64,
    pub nan_resets: u64,
    pub last_episode: Option<EpisodeStats>,
    scratch_forces: Vec<Vector3<f64>>,
    scratch_terms: Vec<f64>,
}

fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

fn range(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    r[0] + (r[1] - r[0]) * uniform(rng)
}

fn sym(rng: &mut ChaCha8Rng, a: f64) -> f64 {
    a * (2.0 * uniform(rng) - 1.0)
}

impl LocoEnv {
    pub fn new(shared: &EnvShared, index: u64, seed: u64) -> Result<LocoEnv> {
        let mut rng = ChaCha8Rng::seed_from_u64(crate::core::seed::derive_seed(
            seed,
            &format!("env/{index}"),
        ));
        let terrain = &shared.terrain;
        // Without a curriculum, consecutive envs take consecutive levels, so even a small
        // batch covers every difficulty (evaluation relies on this).
        let column = (index as usize / terrain.levels.max(1)) % terrain.columns;
        let level = if shared.cfg.curriculum.enabled && terrain.levels > 1 {
            (rng.next_u64() as usize)
                % (shared.cfg.curriculum.max_init_level.min(terrain.levels - 1) + 1)
        } else {
            (index as usize) % terrain.levels
        };
        let n = shared.dofs();
        let base = Isometry3::translation(0.0, 0.0, 1.0);
        let world = RobotWorld::new(
            &shared.robot,
            &base,
            &shared.q_default,
            &shared.sim,
            &Terrain::flat(),
            &Dynamics::default(),
        )?;
        let mut env = LocoEnv {
            index,
            rng,
            world,
            level,
            column,
            command: [0.0; 3],
            step_in_episode: 0,
            action: vec![0.0; n],
            action_prev: vec![0.0; n],
            delayed: VecDeque::new(),
            delay: 0,
            qd_prev: vec![0.0; n],
            motor_strength: vec![1.0; n],
            gain_scale: vec![[1.0; 2]; n],
            dynamics: Dynamics::default(),
            wrenches: Vec::new(),
            push: None,
            history: VecDeque::new(),
            zmp: ZmpTracker::default(),
            last_zmp: (0.0, [0.0; 2]),
            phase_t: 0.0,
            air_time: Vec::new(),
            last_contact: Vec::new(),
            stood_z: Vec::new(),
            spawn_xy: [0.0; 2],
            heading: 0.0,
            heading_mode: false,
            command_ranges: None,
            command_set: false,
            hold_wz: None,
            mean_lateral: [0.0; 2],
            malicious: false,
            episode: EpisodeStats::default(),
            track_n: 0,
            track_sum: 0.0,
            nan_resets: 0,
            last_episode: None,
            scratch_forces: Vec::new(),
            scratch_terms: vec![0.0; shared.rewards.names.len()],
        };
        env.reset(shared)?;
        env.spread_episode_start(shared);
        Ok(env)
    }

    /// legged_gym's `init_at_random_ep_len`, when configured: the episode clock (and with
    /// it the gait phase and the time to the timeout) starts at a random step.
    fn spread_episode_start(&mut self, shared: &EnvShared) {
        if shared.cfg.init.random_episode_start {
            let k = self.rng.next_u64() % shared.episode_steps;
            self.step_in_episode = k;
            self.phase_t = k as f64 * shared.control_dt;
        }
    }

    pub fn world(&self) -> &RobotWorld {
        &self.world
    }

    /// A new random stream (from `seed` and `epoch`) and a fresh episode, on the same
    /// terrain level: training restarts every env this way at each checkpoint, so a
    /// resumed run needs only the levels to continue exactly.
    pub fn restart(&mut self, shared: &EnvShared, seed: u64, epoch: u64) -> Result<()> {
        self.rng = ChaCha8Rng::seed_from_u64(crate::core::seed::derive_seed(
            seed,
            &format!("env/{}/epoch/{epoch}", self.index),
        ));
        self.reset(shared)?;
        self.spread_episode_start(shared);
        Ok(())
    }

    /// This env's row of the discriminator input s^d (`motion::features`).
    pub fn motion_features(&self, shared: &EnvShared, out: &mut Vec<f32>) {
        let b = self.base_state();
        let (q, _) = self.world.joint_state();
        crate::motion::features::robot_row(
            &shared.robot,
            &b.pose.rotation,
            &q,
            &b.lin_vel,
            &b.ang_vel,
            out,
        );
    }

    /// A fresh episode: new dynamics, a new start state on the env's tile, a new command.
    pub fn reset(&mut self, shared: &EnvShared) -> Result<()> {
        self.randomize_dynamics(shared);
        let start = self.draw_start(shared);
        self.world = self.spawn_world(shared, &start)?;
        let p = self.world.base_pose().translation;
        self.spawn_xy = [p.x, p.y];
        self.clear_episode(shared, start.qd);
        self.resample_command(shared);
        Ok(())
    }

    /// Domain randomization (Table 8): the episode's friction, masses, centre of mass,
    /// gravity offset, motor strengths and action delay; the nominal ones when it is off.
    fn randomize_dynamics(&mut self, shared: &EnvShared) {
        let m = &shared.robot.model;
        let dr = &shared.cfg.randomization;
        self.dynamics = Dynamics::default();
        self.motor_strength.iter_mut().for_each(|s| *s = 1.0);
        self.gain_scale.iter_mut().for_each(|g| *g = [1.0; 2]);
        self.delay = 0;
        if !dr.enabled {
            return;
        }
        self.dynamics.friction = range(&mut self.rng, dr.friction);
        self.dynamics.base_added_mass = range(&mut self.rng, dr.base_mass);
        self.dynamics.base_com_offset = Vector3::new(
            sym(&mut self.rng, dr.base_com),
            sym(&mut self.rng, dr.base_com),
            sym(&mut self.rng, dr.base_com),
        );
        self.dynamics.link_mass_scale = (0..m.links.len())
            .map(|_| range(&mut self.rng, dr.link_mass))
            .collect();
        self.dynamics.gravity_offset = Vector3::new(
            sym(&mut self.rng, dr.gravity),
            sym(&mut self.rng, dr.gravity),
            sym(&mut self.rng, dr.gravity),
        );
        for s in &mut self.motor_strength {
            *s = range(&mut self.rng, dr.motor_strength);
        }
        // Drawn only when asked for, so that the random stream of a config without it
        // stays the same.
        if dr.kp != [1.0; 2] || dr.kd != [1.0; 2] {
            for g in &mut self.gain_scale {
                *g = [range(&mut self.rng, dr.kp), range(&mut self.rng, dr.kd)];
            }
        }
        let (lo, hi) = (
            dr.action_delay[0],
            dr.action_delay[1].max(dr.action_delay[0]),
        );
        self.delay = lo + (self.rng.next_u64() as usize) % (hi - lo + 1);
    }

    /// The start state: normal, or extreme (Table 9) with `init.extreme_probability`, and
    /// of the extreme ones `init.from_dataset` collected where states are loaded.
    fn draw_start(&mut self, shared: &EnvShared) -> StartPose {
        let init = &shared.cfg.init;
        let extreme =
            init.extreme_probability > 0.0 && uniform(&mut self.rng) < init.extreme_probability;
        let collected = match &shared.start_states {
            Some(t) if extreme && t.rows() > 0 && uniform(&mut self.rng) < init.from_dataset => {
                let i = (self.rng.next_u64() % t.rows() as u64) as usize;
                Some(StartState::from_row(t.row(i), shared.dofs()))
            }
            _ => None,
        };
        match collected {
            Some(st) => self.collected_start(shared, st),
            None if extreme => self.extreme_start(shared),
            None => self.normal_start(shared),
        }
    }

    /// A collected state: its posture and base-frame velocities, at a normal place and
    /// heading.
    fn collected_start(&mut self, shared: &EnvShared, st: StartState) -> StartPose {
        let init = &shared.cfg.init;
        let offset = [
            sym(&mut self.rng, init.position),
            sym(&mut self.rng, init.position),
        ];
        let rpy = [st.roll, st.pitch, sym(&mut self.rng, init.yaw)];
        let r = UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        let lin = r * Vector3::from(st.lin_vel);
        let ang = r * Vector3::from(st.ang_vel);
        StartPose {
            q: st.q,
            offset,
            rpy,
            lin,
            ang,
            qd: st.qd,
        }
    }

    /// An extreme state drawn from Table 9's ranges: a scaled posture, pitch, yaw and
    /// velocities of the base and the joints.
    fn extreme_start(&mut self, shared: &EnvShared) -> StartPose {
        let e = &shared.cfg.init.extreme;
        let q = shared
            .q_default
            .iter()
            .map(|d| d * range(&mut self.rng, e.dof_pos))
            .collect::<Vec<f64>>();
        let offset = [
            range(&mut self.rng, e.position),
            range(&mut self.rng, e.position),
        ];
        let rpy = [
            0.0,
            range(&mut self.rng, e.pitch),
            range(&mut self.rng, e.yaw),
        ];
        let lin = Vector3::new(
            range(&mut self.rng, e.lin_vel_x),
            range(&mut self.rng, e.lin_vel_y),
            range(&mut self.rng, e.lin_vel_z),
        );
        let ang = Vector3::new(
            range(&mut self.rng, e.ang_vel),
            range(&mut self.rng, e.ang_vel),
            range(&mut self.rng, e.ang_vel),
        );
        let qd = (0..shared.dofs())
            .map(|_| range(&mut self.rng, e.dof_vel))
            .collect::<Vec<f64>>();
        StartPose {
            q,
            offset,
            rpy,
            lin,
            ang,
            qd,
        }
    }

    /// A normal start: the default posture (scaled by `init.dof_pos_scale` when set),
    /// upright at a random place and heading, at rest or with a small base velocity.
    fn normal_start(&mut self, shared: &EnvShared) -> StartPose {
        let init = &shared.cfg.init;
        let [lo, hi] = init.dof_pos_scale;
        let q = if lo == 1.0 && hi == 1.0 {
            shared.q_default.clone()
        } else {
            let q0 = &shared.q_default;
            q0.iter()
                .map(|d| d * range(&mut self.rng, [lo, hi]))
                .collect()
        };
        let offset = [
            sym(&mut self.rng, init.position),
            sym(&mut self.rng, init.position),
        ];
        let rpy = [0.0, 0.0, sym(&mut self.rng, init.yaw)];
        let v = init.base_velocity;
        let (lin, ang);
        if v > 0.0 {
            let mut draw = || Vector3::new(0.0, 0.0, 0.0).map(|_: f64| sym(&mut self.rng, v));
            lin = draw();
            ang = draw();
        } else {
            lin = Vector3::zeros();
            ang = Vector3::zeros();
        }
        StartPose {
            q,
            offset,
            rpy,
            lin,
            ang,
            qd: vec![0.0; shared.dofs()],
        }
    }

    /// The episode's world: the start posture within the soft limits, on the env's tile
    /// with its lowest sole on the ground, with this episode's dynamics, the drive, the
    /// gains and the start velocities.
    fn spawn_world(&self, shared: &EnvShared, start: &StartPose) -> Result<RobotWorld> {
        let tile = shared.terrain.tile_origin(self.level, self.column);
        let q: Vec<f64> = start
            .q
            .iter()
            .zip(shared.q_lower.iter().zip(&shared.q_upper))
            .map(|(v, (lo, hi))| v.clamp(*lo, *hi))
            .collect();
        let rpy = start.rpy;
        let rot = UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        let (x, y) = (tile.x + start.offset[0], tile.y + start.offset[1]);
        let base = Isometry3::from_parts(Translation3::new(x, y, 0.0), rot);
        let z = spawn_height(shared, &q, &base);
        let base = Isometry3::from_parts(Translation3::new(x, y, z), rot);
        let mut world = RobotWorld::new(
            &shared.robot,
            &base,
            &q,
            &shared.sim,
            &shared.terrain,
            &self.dynamics,
        )?;
        world.set_drive(shared.drive);
        world.set_pd(&shared.q_default, &shared.kp, &shared.kd, &shared.tau_max);
        let (lin, ang, qd) = (start.lin, start.ang, &start.qd);
        if lin != Vector3::zeros() || ang != Vector3::zeros() || qd.iter().any(|v| *v != 0.0) {
            world.set_velocities(lin, ang, qd);
        }
        Ok(world)
    }

    /// Everything an episode accumulates starts over: actions, delays, pushes, history,
    /// the ZMP filter, the gait clock, air times and the episode's statistics.
    fn clear_episode(&mut self, shared: &EnvShared, qd: Vec<f64>) {
        self.step_in_episode = 0;
        self.action.iter_mut().for_each(|a| *a = 0.0);
        self.action_prev.iter_mut().for_each(|a| *a = 0.0);
        self.delayed.clear();
        self.qd_prev = qd;
        self.wrenches.clear();
        self.push = None;
        self.history.clear();
        self.zmp = ZmpTracker::default();
        self.last_zmp = (0.0, [0.0; 2]);
        self.phase_t = 0.0;
        let feet = shared.robot.control.as_ref().map_or(0, |c| c.feet.len());
        self.air_time = vec![0.0; feet];
        self.last_contact = vec![true; feet];
        self.stood_z = vec![None; feet];
        self.command_set = false;
        self.mean_lateral = [0.0; 2];
        self.episode = EpisodeStats {
            level: self.level,
            ..Default::default()
        };
        self.track_n = 0;
        self.track_sum = 0.0;
    }

    fn resample_command(&mut self, shared: &EnvShared) {
        let c = &shared.cfg.commands;
        let [vx, vy, wz] = self.command_ranges.unwrap_or([c.vx, c.vy, c.wz]);
        let mut cmd = [
            range(&mut self.rng, vx),
            range(&mut self.rng, vy),
            range(&mut self.rng, wz),
        ];
        if (cmd[0] * cmd[0] + cmd[1] * cmd[1]).sqrt() < c.min_speed {
            cmd[0] = 0.0;
            cmd[1] = 0.0;
        }
        // The shares draw only where set, so a config without them keeps its stream.
        let standing = c.standing_share > 0.0 && uniform(&mut self.rng) < c.standing_share;
        if standing {
            cmd = [0.0; 3];
        }
        let drawn_heading =
            !c.heading && c.heading_share > 0.0 && uniform(&mut self.rng) < c.heading_share;
        self.heading_mode = (c.heading || drawn_heading) && !standing;
        if self.heading_mode {
            self.heading = sym(&mut self.rng, std::f64::consts::PI);
        }
        self.command = cmd;
        self.follow_heading(shared);
    }

    /// Heading mode: w_z is half the heading error, within the `wz` range (or the heading
    /// hold's).
    fn follow_heading(&mut self, shared: &EnvShared) {
        let c = &shared.cfg.commands;
        let limits = match self.hold_wz {
            Some(m) => [-m, m],
            None if self.heading_mode => self.command_ranges.map_or(c.wz, |r| r[2]),
            None => return,
        };
        if !self.command_set {
            let (_, _, yaw) = self.world.base_pose().rotation.euler_angles();
            let err = (self.heading - yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            self.command[2] = (0.5 * err).clamp(limits[0], limits[1]);
        }
    }

    /// Holds the heading the robot faces now, as heading mode does (legged_gym's
    /// `heading_command`): from here on w_z is half the heading error, within
    /// +- `max_wz`, so a straight command stays straight.
    pub fn hold_heading(&mut self, max_wz: f64) {
        self.heading = self.world.base_pose().rotation.euler_angles().2;
        self.hold_wz = Some(max_wz);
        self.command_set = false;
    }

    /// Overrides the command (evaluation and scripted runs); heading mode leaves it alone
    /// until the next reset.
    pub fn set_command(&mut self, cmd: [f64; 3]) {
        self.command = cmd;
        self.command_set = true;
    }

    /// An impulse push: `force` and `torque` (world frame) on the base for `steps`
    /// control steps, on top of any disturbance.
    pub fn push(&mut self, force: Vector3<f64>, torque: Vector3<f64>, steps: u64) {
        self.push = Some((force, torque, steps));
    }

    /// One control step with `action` (one value per dof). Writes nothing; call
    /// `observe` for the next observation.
    pub fn step(&mut self, shared: &EnvShared, action: &[f32]) -> Result<StepInfo> {
        let n = shared.dofs();
        if action.len() != n || action.iter().any(|a| !a.is_finite()) {
            // A policy's NaN must not reach the motors or the next observation.
            tracing::warn!(
                "env {}: non-finite or missing action at step {} of the episode; resetting the env",
                self.index,
                self.step_in_episode
            );
            return self.nan_reset(shared);
        }
        let motors = self.drive_motors(shared, action);
        self.apply_disturbances(shared);
        self.kick(shared);
        self.world.step();
        self.step_in_episode += 1;
        self.phase_t += shared.control_dt;
        if self.world.has_diverged() {
            // Caught, reported and reset: a NaN (or a blow-up on its way to one) never
            // reaches an observation, a reward or a collected state.
            tracing::warn!(
                "env {}: non-finite or diverged state at step {} of the episode; resetting the env",
                self.index,
                self.step_in_episode
            );
            return self.nan_reset(shared);
        }
        let info = self.sense_and_reward(shared, &motors);
        if info.done {
            self.finish_episode(shared, false)?;
            return Ok(info);
        }
        // Commands: periodic resampling, or malicious at 5 Hz.
        let every = |s: f64| ((s / shared.control_dt).round().max(1.0)) as u64;
        let c = &shared.cfg.commands;
        if (self.malicious
            && c.malicious
            && self
                .step_in_episode
                .is_multiple_of(every(1.0 / c.malicious_hz)))
            || self.step_in_episode.is_multiple_of(every(c.resample_s))
        {
            self.resample_command(shared);
        } else {
            self.follow_heading(shared);
        }
        Ok(info)
    }

    /// legged_gym's `push_robots`: at every `kicks.interval_s` of the episode, a new
    /// horizontal base velocity, and with `max_ang_speed` a new angular one.
    fn kick(&mut self, shared: &EnvShared) {
        let k = &shared.cfg.kicks;
        if k.interval_s <= 0.0 {
            return;
        }
        let every = ((k.interval_s / shared.control_dt).round().max(1.0)) as u64;
        if self.step_in_episode == 0 || !self.step_in_episode.is_multiple_of(every) {
            return;
        }
        let (mut v, mut w) = self.world.base_velocity();
        v.x = sym(&mut self.rng, k.max_speed);
        v.y = sym(&mut self.rng, k.max_speed);
        if k.max_ang_speed > 0.0 {
            w = Vector3::from_fn(|_, _| sym(&mut self.rng, k.max_ang_speed));
        }
        let (_, qd) = self.world.joint_state();
        self.world.set_velocities(v, w, &qd);
    }

    /// Clips the action, delays it, and sets the PD targets, (noisy) gains and torque
    /// limits for this control step.
    fn drive_motors(&mut self, shared: &EnvShared, action: &[f32]) -> Motors {
        let cfg = &shared.cfg;
        let n = shared.dofs();
        let clip = cfg.action_clip;
        std::mem::swap(&mut self.action_prev, &mut self.action);
        for (a, v) in self.action.iter_mut().zip(action) {
            *a = (*v as f64).clamp(-clip, clip);
        }
        // Action delay: the action applied is the one from `delay` steps ago.
        self.delayed.push_back(self.action.clone());
        while self.delayed.len() > self.delay + 1 {
            self.delayed.pop_front();
        }
        let applied = self
            .delayed
            .front()
            .cloned()
            .unwrap_or_else(|| vec![0.0; n]);
        let mut m = Motors {
            targets: vec![0.0; n],
            kp: vec![0.0; n],
            kd: vec![0.0; n],
            tau: vec![0.0; n],
        };
        let gain_noise = if cfg.noise.enabled {
            cfg.noise.pd_gains * cfg.noise.scale
        } else {
            0.0
        };
        let reference = self.reference_offsets(shared);
        for (d, a) in applied.iter().enumerate() {
            m.targets[d] = shared.q_default[d] + reference[d] + shared.action_scale * a;
            let g = if gain_noise > 0.0 {
                1.0 + sym(&mut self.rng, gain_noise)
            } else {
                1.0
            };
            let s = self.motor_strength[d];
            let [gp, gd] = self.gain_scale[d];
            m.kp[d] = shared.kp[d] * s * g * gp;
            m.kd[d] = shared.kd[d] * s * g * gd;
            m.tau[d] = shared.tau_max[d] * s;
        }
        self.world.set_pd(&m.targets, &m.kp, &m.kd, &m.tau);
        m
    }

    /// The reference gait's offsets from the default pose at this step's phase (zeros when
    /// it is off).
    fn reference_offsets(&self, shared: &EnvShared) -> Vec<f64> {
        let mut out = vec![0.0; shared.dofs()];
        let rg = &shared.cfg.reference_gait;
        if !rg.enabled {
            return out;
        }
        let period = shared.cfg.rewards.gait_period;
        let phase = (self.phase_t % period) / period;
        // Hip pitch is negative forward on both robots, knee positive when bent; hip roll
        // (about +x) and yaw (about +z) are positive to the left.
        let theta = rg.stride * self.command[0];
        let phi = rg.side_stride * self.command[1];
        let psi = rg.turn * self.command[2];
        for (k, dofs) in shared.gait_dofs.iter().enumerate() {
            let p = (phase + 0.5 * k as f64) % 1.0;
            // The sweep of a stance leg, from +1 at touchdown to -1 at lift-off, and back
            // through the air; the body moves opposite to its feet.
            let sweep = if p < rg.stance {
                1.0 - 2.0 * p / rg.stance
            } else {
                let s = (p - rg.stance) / (1.0 - rg.stance);
                let lift = rg.amplitude * (std::f64::consts::PI * s).sin();
                out[dofs.hip_pitch] -= lift;
                out[dofs.knee] += 2.0 * lift;
                out[dofs.ankle] -= lift;
                -(std::f64::consts::PI * s).cos()
            };
            let sagittal = -theta * sweep;
            out[dofs.hip_pitch] += sagittal;
            out[dofs.ankle] -= sagittal;
            if let Some(roll) = dofs.hip_roll {
                out[roll] += phi * sweep;
            }
            if let Some(yaw) = dofs.hip_yaw {
                out[yaw] += psi * sweep;
            }
        }
        out
    }

    /// The A.4 disturbances (redrawn at their rate) and any impulse push, as wrenches.
    fn apply_disturbances(&mut self, shared: &EnvShared) {
        let dist = &shared.cfg.disturbances;
        let per = if dist.hz > 0.0 {
            ((1.0 / dist.hz) / shared.control_dt).round().max(1.0) as u64
        } else {
            u64::MAX
        };
        if dist.enabled && self.step_in_episode.is_multiple_of(per) {
            // On every body the limits are the whole robot's, shared by mass ("multi-scale"):
            // 200 N m held for a second on a 1 kg hand tears the solver apart.
            let shares: Vec<f64> = match dist.bodies {
                DisturbedBodies::All => {
                    let m = self.world.body_masses();
                    let total: f64 = m.iter().sum::<f64>().max(1e-9);
                    m.iter().map(|b| b / total).collect()
                }
                DisturbedBodies::Base => vec![1.0],
            };
            self.wrenches.clear();
            for k in shares {
                let f = Vector3::new(
                    sym(&mut self.rng, dist.force_n),
                    sym(&mut self.rng, dist.force_n),
                    sym(&mut self.rng, dist.force_n),
                );
                let t = Vector3::new(
                    sym(&mut self.rng, dist.torque_nm),
                    sym(&mut self.rng, dist.torque_nm),
                    sym(&mut self.rng, dist.torque_nm),
                );
                self.wrenches.push((f * k, t * k));
            }
        }
        // A draw shorter than its period stops acting after `duration_s`.
        let held = dist.duration_s.map_or(u64::MAX, |d| {
            (d / shared.control_dt).round().max(1.0) as u64
        });
        if dist.enabled && held < per && self.step_in_episode % per == held {
            self.wrenches.clear();
        }
        let mut wrenches = self.wrenches.clone();
        if let Some((f, t, left)) = &mut self.push {
            if wrenches.is_empty() {
                wrenches.push((Vector3::zeros(), Vector3::zeros()));
            }
            wrenches[0].0 += *f;
            wrenches[0].1 += *t;
            *left = left.saturating_sub(1);
            if *left == 0 {
                self.push = None;
            }
        }
        self.world.set_wrenches(&wrenches);
    }

    /// After the physics step: sensors, contacts, ZMP, terminations and the reward, and
    /// the episode's running statistics.
    fn sense_and_reward(&mut self, shared: &EnvShared, motors: &Motors) -> StepInfo {
        let cfg = &shared.cfg;
        // Sensors.
        let BaseState {
            pose: base,
            world_lin_vel: v_w,
            lin_vel,
            ang_vel,
            gravity,
        } = self.base_state();
        let (q, qd) = self.world.joint_state();
        let mut forces = std::mem::take(&mut self.scratch_forces);
        self.world.contact_forces(&mut forces);
        let foot_bodies = self.world.foot_bodies();
        let foot_states = self.world.foot_states();
        let mut feet = foot_contacts(shared, &forces, &foot_bodies, &foot_states);
        self.track_air_time(shared, &mut feet);
        self.track_lift(&foot_states, &mut feet);
        let collisions = count_collisions(&forces, &foot_bodies, cfg.rewards.collision_force);
        let terminal_contact = self.terminal_contact(shared, &forces);
        let torque = motors.pd_torque(shared.dofs(), &q, &qd);
        let foot_forces: Vec<Vector3<f64>> = foot_bodies.iter().map(|b| forces[*b]).collect();
        let z = self.update_zmp(shared, &foot_states, &foot_forces);
        let base_height = base.translation.z
            - shared
                .terrain
                .height_at(base.translation.x, base.translation.y);
        let fell = falls(shared, terminal_contact, &base.rotation, base_height);
        let sensed = Sensed {
            lin_vel,
            ang_vel,
            gravity,
            base_height,
            leg_phase: self.leg_phases(shared, feet.len()),
            q,
            qd,
            torque,
            collisions,
            feet,
            fell,
        };
        let a = (shared.control_dt / shared.cfg.rewards.drift_window_s).min(1.0);
        self.mean_lateral[0] += a * (sensed.lin_vel.y - self.mean_lateral[0]);
        self.mean_lateral[1] += a * (sensed.ang_vel.z - self.mean_lateral[1]);
        let (reward, task_reward) = self.evaluate_reward(shared, &sensed);
        self.qd_prev = sensed.qd;
        self.scratch_forces = forces;

        let timeout = !fell && self.step_in_episode >= shared.episode_steps;
        self.accumulate_episode(lin_vel, reward, task_reward);
        StepInfo {
            reward,
            task_reward,
            done: fell || timeout,
            timeout,
            fell,
            nan: false,
            base_height,
            speed: (v_w.x * v_w.x + v_w.y * v_w.y).sqrt(),
            vel_error: [
                lin_vel.x - self.command[0],
                lin_vel.y - self.command[1],
                ang_vel.z - self.command[2],
            ],
            phi: z.phi,
            feet_in_contact: z.feet_in_contact,
            foot_force_over_weight: foot_forces.iter().map(|f| f.z).sum::<f64>()
                / (shared.robot.model.total_mass() * crate::sim::zmp::GRAVITY),
        }
    }

    /// legged_gym's air time: a touchdown (contact now or at the last step, the filter
    /// against PhysX's contact flicker) pays the time the foot was in the air.
    fn track_air_time(&mut self, shared: &EnvShared, feet: &mut [FootState]) {
        for (k, f) in feet.iter_mut().enumerate() {
            if k >= self.air_time.len() {
                break;
            }
            let filtered = f.contact || self.last_contact[k];
            self.last_contact[k] = f.contact;
            f.contact_filtered = filtered;
            self.air_time[k] += shared.control_dt;
            if filtered {
                if self.air_time[k] > shared.control_dt {
                    f.touchdown_air_time = self.air_time[k];
                }
                self.air_time[k] = 0.0;
            }
        }
    }

    /// The official clearance measure: a foot's lift is its sole's height above where it
    /// last stood, so a step onto a stair counts as on flat ground.
    fn track_lift(&mut self, foot_states: &[(Vector3<f64>, Vector3<f64>)], feet: &mut [FootState]) {
        for ((f, (p, _)), stood) in feet.iter_mut().zip(foot_states).zip(&mut self.stood_z) {
            if f.contact || stood.is_none() {
                *stood = Some(p.z);
            }
            f.lift = stood.map_or(0.0, |z| p.z - z);
        }
    }

    /// Whether a termination link (`termination_contacts`) touches anything harder than
    /// `terminations.contact_force`.
    fn terminal_contact(&self, shared: &EnvShared, forces: &[Vector3<f64>]) -> bool {
        let mut terminal_contact = false;
        for &l in &shared.termination_links {
            if forces[self.world.body_of_link(l)].norm() > shared.cfg.terminations.contact_force {
                terminal_contact = true;
            }
        }
        terminal_contact
    }

    /// Feeds the ZMP tracker this step's centre of mass, soles and foot forces, and keeps
    /// phi and the ZMP's offset from the support centre for the critic and recordings.
    fn update_zmp(
        &mut self,
        shared: &EnvShared,
        foot_states: &[(Vector3<f64>, Vector3<f64>)],
        foot_forces: &[Vector3<f64>],
    ) -> Zmp {
        let (com, com_v) = self.world.com();
        let soles: Vec<Vector3<f64>> = foot_states.iter().map(|s| s.0).collect();
        let z = self
            .zmp
            .update(com, com_v, shared.control_dt, &soles, foot_forces);
        self.last_zmp = (
            z.phi,
            [
                z.point.x - z.support_centre.x,
                z.point.y - z.support_centre.y,
            ],
        );
        z
    }

    /// Per foot: the gait phase in [0, 1), the legs half a period apart.
    fn leg_phases(&self, shared: &EnvShared, feet: usize) -> Vec<f64> {
        let period = shared.cfg.rewards.gait_period.max(1e-3);
        let phase = (self.phase_t % period) / period;
        (0..feet).map(|k| (phase + 0.5 * k as f64) % 1.0).collect()
    }

    /// The configured reward terms on this step (into the reused term buffer): the step's
    /// reward and its task reward r_T.
    fn evaluate_reward(&mut self, shared: &EnvShared, s: &Sensed) -> (f64, f64) {
        let cfg = &shared.cfg;
        let input = RewardInput {
            command: self.command,
            lin_vel: s.lin_vel,
            ang_vel: s.ang_vel,
            projected_gravity: s.gravity,
            mean_lateral: self.mean_lateral,
            sigma_drift: cfg.rewards.sigma_drift,
            base_height: s.base_height,
            base_height_target: cfg
                .rewards
                .base_height_target
                .unwrap_or(shared.nominal_height),
            q: &s.q,
            q_default: &shared.q_default,
            qd: &s.qd,
            qd_prev: &self.qd_prev,
            q_lower: &shared.q_lower,
            q_upper: &shared.q_upper,
            dt: shared.control_dt,
            action: &self.action,
            action_prev: &self.action_prev,
            torque: &s.torque,
            collisions: s.collisions,
            feet: &s.feet,
            leg_phase: &s.leg_phase,
            stance: cfg.reference_gait.stance,
            clearance_target: cfg.rewards.clearance_target,
            hip_dofs: &shared.hip_dofs,
            sigma_lin: cfg.rewards.sigma_lin,
            sigma_ang: cfg.rewards.sigma_ang,
            swing_height: cfg.rewards.feet_swing_height,
            swing_height_of: cfg.rewards.swing_height_of,
            air_time_target: cfg.rewards.air_time_target,
            terminated: s.fell,
        };
        let scale = if cfg.rewards.scale_by_dt {
            shared.control_dt
        } else {
            1.0
        };
        let mut terms = std::mem::take(&mut self.scratch_terms);
        let out = shared
            .rewards
            .evaluate(&input, scale, cfg.rewards.only_positive, &mut terms);
        self.scratch_terms = terms;
        out
    }

    /// The episode's running sums: the tracking ratio (v . v_cmd) / |v_cmd|^2 on steps
    /// with a moving command, the return and the task reward.
    fn accumulate_episode(&mut self, lin_vel: Vector3<f64>, reward: f64, task_reward: f64) {
        let cmd_speed2 = self.command[0].powi(2) + self.command[1].powi(2);
        if cmd_speed2 > 0.0 {
            self.track_sum +=
                (lin_vel.x * self.command[0] + lin_vel.y * self.command[1]) / cmd_speed2;
            self.track_n += 1;
        }
        self.episode.steps += 1;
        self.episode.ret += reward;
        self.episode.task_reward_sum += task_reward;
    }

    fn nan_reset(&mut self, shared: &EnvShared) -> Result<StepInfo> {
        self.nan_resets += 1;
        self.finish_episode(shared, true)?;
        Ok(StepInfo {
            done: true,
            fell: true,
            nan: true,
            ..Default::default()
        })
    }

    /// Ends the episode: the curriculum moves the env's level, then it resets.
    fn finish_episode(&mut self, shared: &EnvShared, nan: bool) -> Result<()> {
        let mut stats = self.episode;
        stats.tracking_ratio = (self.track_n > 0).then(|| self.track_sum / self.track_n as f64);
        let cur = &shared.cfg.curriculum;
        let levels = shared.terrain.levels;
        if cur.enabled
            && levels > 1
            && !nan
            && let Some(r) = self.curriculum_score(shared, &stats)
        {
            if r >= cur.up {
                self.level += 1;
                if self.level >= levels {
                    self.level = (self.rng.next_u64() as usize) % levels;
                }
            } else if r < cur.down {
                self.level = self.level.saturating_sub(1);
            }
        }
        self.last_episode = Some(stats);
        self.reset(shared)
    }

    /// What the curriculum compares with `up` and `down`: the tracking ratio, or the
    /// distance walked from the spawn point over |v_cmd| times the full episode length
    /// (the command in force at the end, as legged_gym reads it); none for a standing
    /// command under the tracking rule, always a move up under the distance rule.
    fn curriculum_score(&self, shared: &EnvShared, stats: &EpisodeStats) -> Option<f64> {
        match shared.cfg.curriculum.rule {
            CurriculumRule::Tracking => stats.tracking_ratio,
            CurriculumRule::Distance => {
                let p = self.world.base_pose().translation;
                let walked = (p.x - self.spawn_xy[0]).hypot(p.y - self.spawn_xy[1]);
                let asked = self.command[0].hypot(self.command[1])
                    * shared.episode_steps as f64
                    * shared.control_dt;
                Some(if asked > 0.0 {
                    walked / asked
                } else {
                    f64::INFINITY
                })
            }
        }
    }

    /// Writes the actor observation (history, current frame first, noisy) and the critic
    /// observation (clean, privileged).
    pub fn observe(&mut self, shared: &EnvShared, actor: &mut [f32], critic: &mut [f32]) {
        let cfg = &shared.cfg;
        let s = &cfg.obs_scales;
        let BaseState {
            pose: base,
            lin_vel,
            ang_vel,
            gravity,
            ..
        } = self.base_state();
        let (roll, pitch, yaw) = base.rotation.euler_angles();
        let (q, qd) = self.world.joint_state();
        let period = cfg.rewards.gait_period.max(1e-3);
        let phase = std::f64::consts::TAU * (self.phase_t % period) / period;
        let cmd = [
            self.command[0] * s.command[0],
            self.command[1] * s.command[1],
            self.command[2] * s.command[2],
        ];
        let sensed = FrameInput {
            ang_vel,
            gravity,
            roll,
            pitch,
            q: &q,
            qd: &qd,
            action: &self.action,
            cmd,
            phase,
        };
        let clean = proprio_frame(shared, &sensed, None);
        let noisy = if cfg.noise.enabled {
            proprio_frame(shared, &sensed, Some(&mut self.rng))
        } else {
            clean.clone()
        };
        self.push_history(shared, noisy);
        let p = shared.proprio_dim;
        for (k, fr) in self.history.iter().enumerate() {
            for (o, v) in actor[k * p..(k + 1) * p].iter_mut().zip(fr) {
                *o = *v as f32;
            }
        }
        let c = self.critic_row(shared, &clean, &base, lin_vel, yaw);
        for (o, v) in critic.iter_mut().zip(&c) {
            *o = *v as f32;
        }
    }

    /// The newest frame goes first; a fresh episode's history is that frame repeated.
    fn push_history(&mut self, shared: &EnvShared, frame: Vec<f64>) {
        let len = shared.cfg.history;
        self.history.push_front(frame);
        while self.history.len() < len {
            let first = self.history[0].clone();
            self.history.push_back(first);
        }
        self.history.truncate(len);
    }

    /// The critic's row: the clean frame with the base velocity (URG puts it first), and
    /// on HWC-LoCo the privileged terms: the base wrench, the ZMP features, friction,
    /// added mass and the terrain heights around the base.
    fn critic_row(
        &self,
        shared: &EnvShared,
        clean: &[f64],
        base: &Isometry3<f64>,
        lin_vel: Vector3<f64>,
        yaw: f64,
    ) -> Vec<f64> {
        let s = &shared.cfg.obs_scales;
        let mut c: Vec<f64> = Vec::with_capacity(shared.critic_dim);
        match shared.cfg.profile {
            Profile::Urg => {
                c.extend((0..3).map(|i| lin_vel[i] * s.lin_vel));
                c.extend(clean);
            }
            Profile::Hwcloco => {
                c.extend(clean);
                c.extend((0..3).map(|i| lin_vel[i] * s.lin_vel));
                let (f, t) = self.wrenches.first().copied().unwrap_or_default();
                // External wrench on the base, in units of 100 N / N m.
                c.extend((0..3).map(|i| f[i] / 100.0));
                c.extend((0..3).map(|i| t[i] / 100.0));
                c.push(self.last_zmp.0);
                c.extend(self.last_zmp.1);
                c.push(self.dynamics.friction);
                c.push(self.dynamics.base_added_mass / 10.0);
                let (sy, cy) = yaw.sin_cos();
                let (bx, by, bz) = (base.translation.x, base.translation.y, base.translation.z);
                for (px, py) in &shared.height_points {
                    let (x, y) = (bx + cy * px - sy * py, by + sy * px + cy * py);
                    let h = bz - shared.terrain.height_at(x, y) - shared.nominal_height;
                    c.push(h.clamp(-1.0, 1.0));
                }
            }
        }
        c
    }

    /// The base pose and its velocities and gravity in the base frame.
    fn base_state(&self) -> BaseState {
        let pose = self.world.base_pose();
        let inv = pose.rotation.inverse();
        let (v, w) = self.world.base_velocity();
        BaseState {
            pose,
            world_lin_vel: v,
            lin_vel: inv * v,
            ang_vel: inv * w,
            gravity: inv * Vector3::new(0.0, 0.0, -1.0),
        }
    }

    /// The state as a row of the start-state table.
    pub fn start_state(&self, shared: &EnvShared) -> StartState {
        let b = self.base_state();
        let (roll, pitch, _) = b.pose.rotation.euler_angles();
        let (q, qd) = self.world.joint_state();
        StartState {
            height: b.pose.translation.z
                - shared
                    .terrain
                    .height_at(b.pose.translation.x, b.pose.translation.y),
            roll,
            pitch,
            lin_vel: b.lin_vel.into(),
            ang_vel: b.ang_vel.into(),
            q,
            qd,
        }
    }

    /// What a recording shows of this env now.
    pub fn frame(&self) -> EnvFrame {
        let force = self.wrenches.first().map(|w| w.0).unwrap_or_default()
            + self.push.map(|p| p.0).unwrap_or_default();
        let mut forces = Vec::new();
        self.world.contact_forces(&mut forces);
        let feet = self
            .world
            .foot_states()
            .iter()
            .zip(self.world.foot_bodies())
            .map(|((p, _), b)| (*p, forces[b]))
            .collect();
        EnvFrame {
            base: self.world.base_pose(),
            q: self.world.joint_state().0,
            base_force: force,
            command: self.command,
            feet,
            phi: self.last_zmp.0,
            zmp_offset: self.last_zmp.1,
        }
    }
}

/// Where and how an episode starts, before the posture is clipped to the soft limits and
/// the base is put on the tile.
struct StartPose {
    q: Vec<f64>,
    /// Base x, y from the tile's origin (m).
    offset: [f64; 2],
    rpy: [f64; 3],
    /// Base velocities (world frame).
    lin: Vector3<f64>,
    ang: Vector3<f64>,
    qd: Vec<f64>,
}

/// What one control step sensed, for the reward.
struct Sensed {
    /// Base velocities and gravity in the base frame.
    lin_vel: Vector3<f64>,
    ang_vel: Vector3<f64>,
    gravity: Vector3<f64>,
    /// Base height above the terrain under it (m).
    base_height: f64,
    leg_phase: Vec<f64>,
    q: Vec<f64>,
    qd: Vec<f64>,
    torque: Vec<f64>,
    collisions: usize,
    feet: Vec<FootState>,
    fell: bool,
}

/// Per foot: contact (above `rewards.foot_contact_force`), the sole's and the link
/// origin's height above the terrain, and its velocity; air time comes later.
fn foot_contacts(
    shared: &EnvShared,
    forces: &[Vector3<f64>],
    foot_bodies: &[usize],
    foot_states: &[(Vector3<f64>, Vector3<f64>)],
) -> Vec<FootState> {
    foot_states
        .iter()
        .zip(foot_bodies)
        .map(|((p, v), b)| {
            let height = p.z - shared.terrain.height_at(p.x, p.y);
            FootState {
                contact: forces[*b].z > shared.cfg.rewards.foot_contact_force,
                height,
                link_height: height + shared.foot_link_height,
                velocity: *v,
                touchdown_air_time: 0.0,
                force: forces[*b],
                contact_filtered: false,
                lift: 0.0,
            }
        })
        .collect()
}

/// Non-foot bodies in contact above `threshold` (N).
fn count_collisions(forces: &[Vector3<f64>], foot_bodies: &[usize], threshold: f64) -> usize {
    let mut collisions = 0;
    for (b, f) in forces.iter().enumerate() {
        if !foot_bodies.contains(&b) && f.norm() > threshold {
            collisions += 1;
        }
    }
    collisions
}

/// Terminations: a termination contact, too much roll or pitch, or the base too low.
fn falls(
    shared: &EnvShared,
    terminal_contact: bool,
    rot: &UnitQuaternion<f64>,
    base_height: f64,
) -> bool {
    let t = &shared.cfg.terminations;
    let (roll, pitch, _) = rot.euler_angles();
    terminal_contact
        || roll.abs() > t.max_roll
        || pitch.abs() > t.max_pitch
        || base_height < t.min_height_fraction * shared.nominal_height
}

/// What one proprioceptive frame is made of (before scales and noise).
struct FrameInput<'a> {
    /// Base-frame angular velocity and gravity.
    ang_vel: Vector3<f64>,
    gravity: Vector3<f64>,
    roll: f64,
    pitch: f64,
    q: &'a [f64],
    qd: &'a [f64],
    /// The previous action (the one just applied).
    action: &'a [f64],
    /// The command, scaled.
    cmd: [f64; 3],
    /// Gait phase angle (rad).
    phase: f64,
}

/// One proprioceptive frame in the profile's layout; with `noise`, each reading gets its
/// uniform noise drawn from it, in the frame's reading order.
fn proprio_frame(
    shared: &EnvShared,
    input: &FrameInput,
    noise: Option<&mut ChaCha8Rng>,
) -> Vec<f64> {
    let cfg = &shared.cfg;
    let s = &cfg.obs_scales;
    let FrameInput {
        ang_vel,
        gravity,
        roll,
        pitch,
        q,
        qd,
        action,
        cmd,
        phase,
    } = *input;
    let nz = &cfg.noise;
    let k = nz.scale;
    let mut rng = noise;
    let mut e = |a: f64| match rng.as_deref_mut() {
        Some(r) => sym(r, a * k),
        None => 0.0,
    };
    let mut f = Vec::with_capacity(shared.proprio_dim);
    let w: Vec<f64> = (0..3)
        .map(|i| (ang_vel[i] + e(nz.ang_vel)) * s.ang_vel)
        .collect();
    let g: Vec<f64> = (0..3).map(|i| gravity[i] + e(nz.gravity)).collect();
    let dq: Vec<f64> = q
        .iter()
        .zip(&shared.q_default)
        .map(|(q, d)| (q - d + e(nz.dof_pos)) * s.dof_pos)
        .collect();
    let v: Vec<f64> = qd.iter().map(|v| (v + e(nz.dof_vel)) * s.dof_vel).collect();
    match cfg.profile {
        Profile::Hwcloco => {
            f.extend(&w);
            f.push(roll + e(nz.imu));
            f.push(pitch + e(nz.imu));
            f.extend(&dq);
            f.extend(&v);
            f.extend(action);
            f.extend(&g);
            f.extend(cmd);
            if cfg.gait_clock {
                f.push(phase.sin());
                f.push(phase.cos());
            }
        }
        Profile::Urg => {
            f.extend(&w);
            f.extend(&g);
            f.extend(cmd);
            f.extend(&dq);
            f.extend(&v);
            f.extend(action);
            f.push(phase.sin());
            f.push(phase.cos());
        }
    }
    f
}

/// What the motors were told for one control step, per dof.
struct Motors {
    targets: Vec<f64>,
    kp: Vec<f64>,
    kd: Vec<f64>,
    tau: Vec<f64>,
}

impl Motors {
    /// The PD torque the motors apply (before the solver's own clamping).
    fn pd_torque(&self, n: usize, q: &[f64], qd: &[f64]) -> Vec<f64> {
        let Motors {
            targets,
            kp,
            kd,
            tau,
        } = self;
        (0..n)
            .map(|d| (kp[d] * (targets[d] - q[d]) - kd[d] * qd[d]).clamp(-tau[d], tau[d]))
            .collect()
    }
}

struct BaseState {
    pose: Isometry3<f64>,
    world_lin_vel: Vector3<f64>,
    lin_vel: Vector3<f64>,
    ang_vel: Vector3<f64>,
    gravity: Vector3<f64>,
}

/// One recorded instant of an env.
#[derive(Clone, Debug)]
pub struct EnvFrame {
    pub base: Isometry3<f64>,
    pub q: Vec<f64>,
    pub base_force: Vector3<f64>,
    pub command: [f64; 3],
    /// Per foot: sole centre and ground reaction force (world frame).
    pub feet: Vec<(Vector3<f64>, Vector3<f64>)>,
    pub phi: f64,
    /// ZMP minus the support-polygon centre (x, y).
    pub zmp_offset: [f64; 2],
}

/// Root height that puts the lowest sole corner on the terrain (plus 2 mm) for a base at
/// `base`'s x, y and rotation.
fn spawn_height(shared: &EnvShared, q: &[f64], base: &Isometry3<f64>) -> f64 {
    let terrain = &shared.terrain;
    shared
        .robot
        .height_over_ground(q, base, |x, y| terrain.height_at(x, y), 0.002)
        .unwrap_or_else(|| shared.robot.standing_height(q))
}
