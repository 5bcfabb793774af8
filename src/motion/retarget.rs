//! Retargeting human motion to a robot (HWC-LoCo A.1).
//!
//! Per frame: the robot pelvis takes the human root's orientation and its scaled position
//! (scale = robot leg length / human leg length). Joint groups from robot.toml are then
//! solved in order, each as one unit: a 3-joint hip or shoulder acts as a spherical joint
//! whose angles, in the robot's own axis order, point the limb segments where the human's
//! point; 1-DoF joints (knee, elbow, torso) take the projection of the human rotation on
//! their axis. Angles stay inside the joint limits. Then the feet are put on the ground,
//! the motion is resampled to the control rate and velocities are smoothed.

use nalgebra::{DMatrix, DVector, Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::amc::Amc;
use super::asf::Asf;
use super::skeleton::{HumanPose, Skeleton};
use crate::record::scene::Segment;
use crate::robot::spec::{Control, HumanPoint, RetargetSpec, Robot, TargetMode};

/// A retargeted clip at the control rate, plus its quality figures.
#[derive(Clone, Debug)]
pub struct RobotClip {
    pub rate_hz: f64,
    pub root_pos: Vec<[f64; 3]>,
    /// (x, y, z, w), as Isaac/rsl_rl and most Python tooling expect.
    pub root_quat_xyzw: Vec<[f64; 4]>,
    pub dof_pos: Vec<Vec<f64>>,
    pub dof_vel: Vec<Vec<f64>>,
    /// The 12 keypoints in the base frame (HWC-LoCo A.6's k).
    pub keypoints_base: Vec<Vec<[f64; 3]>>,
    pub base_lin_vel: Vec<[f64; 3]>,
    pub base_ang_vel: Vec<[f64; 3]>,
    pub roll: Vec<f64>,
    pub pitch: Vec<f64>,
    pub quality: Quality,
    /// The scaled, aligned human as bone segments at the output rate, when a preview was
    /// asked for (for recordings).
    pub human_preview: Option<Vec<Vec<Segment>>>,
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Quality {
    pub scale: f64,
    pub mean_keypoint_error_m: f64,
    pub max_keypoint_error_m: f64,
    /// The same error against a shape-fitted human (PHC-style): the human's segment
    /// directions with the robot's segment lengths, chained from the aligned hip centre.
    /// It leaves out what no pose can fix (H1's hips are 0.41 m apart, a scaled human's
    /// about 0.15 m) and keeps what the retargeting gets wrong in direction.
    pub mean_fitted_keypoint_error_m: f64,
    /// Mean error per keypoint (robot.toml order), against the scaled human.
    pub keypoint_errors_m: Vec<(String, f64)>,
    pub frames_at_joint_limit: f64,
    pub stance_skating_mps: f64,
    pub max_penetration_m: f64,
    /// Fraction of frames where some joint moves faster than its URDF velocity limit.
    pub velocity_spike_frames: f64,
    pub frames: usize,
}

/// Everything about the human skeleton the mapping needs, resolved once per subject.
struct HumanIndex {
    points: Vec<[(usize, bool); 2]>,
    rot_bone: Vec<usize>,
    keypoints: Vec<(usize, bool)>,
    hips: Vec<(usize, bool)>,
    leg_length_m: f64,
}

fn find_point(asf: &Asf, p: &HumanPoint) -> Result<(usize, bool), String> {
    asf.by_name
        .get(&p.bone)
        .map(|&i| (i, p.end))
        .ok_or_else(|| {
            format!(
                "the skeleton has no bone `{}` (robot.toml [retarget])",
                p.bone
            )
        })
}

fn human_index(asf: &Asf, spec: &RetargetSpec) -> Result<HumanIndex, String> {
    let mut points = Vec::new();
    let mut rot_bone = Vec::new();
    for g in &spec.groups {
        for t in &g.targets {
            points.push([find_point(asf, &t.human[0])?, find_point(asf, &t.human[1])?]);
            rot_bone.push(
                *asf.by_name
                    .get(&t.human_bone)
                    .ok_or_else(|| format!("the skeleton has no bone `{}`", t.human_bone))?,
            );
        }
    }
    let keypoints = spec
        .keypoints
        .iter()
        .map(|k| find_point(asf, k))
        .collect::<Result<_, _>>()?;
    let hips = spec
        .human_hips
        .iter()
        .map(|k| find_point(asf, k))
        .collect::<Result<_, _>>()?;
    let mut leg = 0.0;
    for b in &spec.human_leg {
        leg += asf
            .bone(b)
            .ok_or_else(|| format!("the skeleton has no bone `{b}`"))?
            .length;
    }
    Ok(HumanIndex {
        points,
        rot_bone,
        keypoints,
        hips,
        leg_length_m: leg * asf.length_to_m(),
    })
}

fn point_of(pose: &HumanPose, (bone, end): (usize, bool)) -> Point3<f64> {
    if end {
        pose.bone_end[bone]
    } else {
        pose.bone_start[bone]
    }
}

fn unit(v: Vector3<f64>) -> Vector3<f64> {
    let n = v.norm();
    if n > 1e-12 { v / n } else { v }
}

/// The world position of a target's robot point (`to` link origin + offset, or the `from` link).
fn robot_point(poses: &[Isometry3<f64>], link: usize, offset: &[f64; 3]) -> Point3<f64> {
    poses[link] * Point3::from(*offset)
}

pub struct Retargeter<'a> {
    robot: &'a Robot,
    spec: &'a RetargetSpec,
    control: &'a Control,
    /// Robot rest direction of each target, in the zero pose (for `rotation` targets).
    rest_dirs: Vec<Vector3<f64>>,
    robot_leg_m: f64,
    /// The robot's hip centre in the pelvis frame.
    hip_center: Vector3<f64>,
    /// Each keypoint's parent in the keypoint chain (None: the hip centre), and an order
    /// with parents first.
    kp_parent: Vec<Option<usize>>,
    kp_order: Vec<usize>,
}

impl<'a> Retargeter<'a> {
    pub fn new(robot: &'a Robot) -> Result<Retargeter<'a>, String> {
        let spec = robot.retarget.as_ref().ok_or_else(|| {
            format!(
                "robot {} has no [retarget] table in its robot.toml",
                robot.name
            )
        })?;
        let control = robot
            .control
            .as_ref()
            .ok_or_else(|| format!("robot {} has no control settings", robot.name))?;
        let m = &robot.model;
        let zero = m.forward(&vec![0.0; m.dof_count()], &Isometry3::identity());
        let rest_dirs = spec
            .groups
            .iter()
            .flat_map(|g| &g.targets)
            .map(|t| {
                unit(
                    robot_point(&zero, t.robot[1], &t.robot_offset)
                        - zero[t.robot[0]] * Point3::origin(),
                )
            })
            .collect();
        let robot_leg_m = spec
            .robot_leg
            .windows(2)
            .map(|w| (zero[w[1]].translation.vector - zero[w[0]].translation.vector).norm())
            .sum();
        let hip_center = spec
            .robot_hips
            .iter()
            .map(|&l| zero[l].translation.vector)
            .sum::<Vector3<f64>>()
            / spec.robot_hips.len().max(1) as f64;
        let (kp_parent, kp_order) = keypoint_chain(m, &control.keypoints);
        Ok(Retargeter {
            robot,
            spec,
            control,
            rest_dirs,
            robot_leg_m,
            hip_center,
            kp_parent,
            kp_order,
        })
    }

    /// Retargets frames `[first, end)` of a clip captured at `rate_hz`; `preview` also
    /// returns the aligned human for recordings.
    pub fn retarget(
        &self,
        asf: &Asf,
        amc: &Amc,
        range: [usize; 2],
        rate_hz: f64,
        preview: bool,
    ) -> Result<RobotClip, String> {
        let hx = human_index(asf, self.spec)?;
        let skel = Skeleton::new(asf);
        let [first, end] = range;
        if end > amc.frames() || first >= end {
            return Err(format!(
                "frame range [{first}, {end}) outside the clip's {} frames",
                amc.frames()
            ));
        }
        let poses: Vec<HumanPose> = (first..end)
            .map(|f| skel.pose(&amc.root[f], &amc.values[f]))
            .collect();
        let human = ScaledHuman {
            scale: self.robot_leg_m / hx.leg_length_m,
            origin_xy: hip_centre(&hx, &poses[0]).xy(),
            hx: &hx,
            poses: &poses,
        };
        let mut frames = self.solve_frames(&human);
        let fit = self.keypoint_fit(&human, &frames);
        let placed = self.ground_and_lock_feet(&mut frames, &fit.lowest, rate_hz);
        let motion = self.resample(&frames, rate_hz);
        let velocities = Velocities::of(&motion, 1.0 / self.control.control_hz);
        let mut out = self.clip(&motion, &velocities, &frames, &fit, human.scale);
        if preview {
            out.human_preview =
                Some(human.preview(&placed, motion.count(), self.control.control_hz, rate_hz));
        }
        Ok(out)
    }

    /// Phase 1: joint angles frame by frame, warm-started from the previous frame, with the
    /// root aligned to the scaled human's hip centre.
    fn solve_frames(&self, human: &ScaledHuman<'_>) -> Frames {
        let (hx, poses, scale, origin_xy) = (human.hx, human.poses, human.scale, human.origin_xy);
        let m = &self.robot.model;
        let mut q = self.control.default_q.clone();
        let mut qs = Vec::with_capacity(poses.len());
        let mut roots = Vec::with_capacity(poses.len());
        let mut at_limit = 0usize;
        for pose in poses {
            // Align the hip centres: the scaled human's and the robot's.
            let hc = hip_centre(hx, pose);
            let hc = Vector3::new(
                scale * (hc.x - origin_xy.x),
                scale * (hc.y - origin_xy.y),
                scale * hc.z,
            );
            let root = Isometry3::from_parts(
                Translation3::from(hc - pose.root_rotation * self.hip_center),
                pose.root_rotation,
            );
            let mut t_index = 0;
            for g in &self.spec.groups {
                let targets: Vec<(usize, Vector3<f64>)> = g
                    .targets
                    .iter()
                    .enumerate()
                    .map(|(k, t)| {
                        let i = t_index + k;
                        let dir = match t.mode {
                            TargetMode::Direction => unit(
                                point_of(pose, hx.points[i][1]) - point_of(pose, hx.points[i][0]),
                            ),
                            TargetMode::Rotation => {
                                pose.bone_rotation[hx.rot_bone[i]] * self.rest_dirs[i]
                            }
                            // Only the vertical component is penalised (see solve_group).
                            TargetMode::Level => Vector3::zeros(),
                        };
                        (k, dir)
                    })
                    .collect();
                solve_group(m, g, &targets, &root, &mut q);
                t_index += g.targets.len();
            }
            if q.iter().zip(&m.dofs).any(|(v, &j)| {
                let jt = &m.joints[j];
                *v <= jt.lower + 1e-6 || *v >= jt.upper - 1e-6
            }) {
                at_limit += 1;
            }
            qs.push(q.clone());
            roots.push(root);
        }

        Frames {
            qs,
            roots,
            at_limit,
        }
    }

    /// Phase 2: keypoint error against the scaled human (before grounding: it moves both), and
    /// the lowest sole point of each frame for grounding (same FK, so taken here).
    fn keypoint_fit(&self, human: &ScaledHuman<'_>, frames: &Frames) -> KeypointFit {
        let (hx, poses, scale, origin_xy) = (human.hx, human.poses, human.scale, human.origin_xy);
        let (qs, roots) = (&frames.qs, &frames.roots);
        let m = &self.robot.model;
        let mut err_sum = 0.0;
        let mut err_max: f64 = 0.0;
        let mut err_n = 0usize;
        let mut fit_sum = 0.0;
        let keypoints = &self.control.keypoints;
        let mut per_kp = vec![0.0f64; keypoints.len()];
        let mut lowest = Vec::with_capacity(poses.len());
        for ((pose, qf), root) in poses.iter().zip(qs).zip(roots) {
            let lp = m.forward(qf, root);
            lowest.push(self.lowest_sole(&lp));
            let scaled = |h: Vector3<f64>| {
                Vector3::new(
                    scale * (h.x - origin_xy.x),
                    scale * (h.y - origin_xy.y),
                    scale * h.z,
                )
            };
            let rs: Vec<Vector3<f64>> = keypoints
                .iter()
                .map(|kp| robot_point(&lp, kp.link, &kp.offset).coords)
                .collect();
            let hs: Vec<Vector3<f64>> = hx
                .keypoints
                .iter()
                .map(|&hp| scaled(point_of(pose, hp).coords))
                .collect();
            for (k, (r, h)) in rs.iter().zip(&hs).enumerate() {
                let e = (r - h).norm();
                per_kp[k] += e;
                err_sum += e;
                err_max = err_max.max(e);
                err_n += 1;
            }
            // The shape-fitted human: robot segment lengths along the human's directions.
            let centre = (root * Point3::from(self.hip_center)).coords;
            let h_centre = scaled(hip_centre(hx, pose));
            let mut fitted = vec![Vector3::zeros(); keypoints.len()];
            for &k in &self.kp_order {
                let (rp, hp, fp) = match self.kp_parent[k] {
                    Some(j) => (rs[j], hs[j], fitted[j]),
                    None => (centre, h_centre, centre),
                };
                fitted[k] = fp + unit(hs[k] - hp) * (rs[k] - rp).norm();
                fit_sum += (fitted[k] - rs[k]).norm();
            }
        }

        KeypointFit {
            err_sum,
            err_max,
            err_n,
            fit_sum,
            per_kp,
            lowest,
        }
    }

    /// Phase 3: feet on the ground, then foot locking; returns per frame the floor taken off the
    /// root height and the horizontal shift foot locking added (for the human preview).
    fn ground_and_lock_feet(&self, frames: &mut Frames, lowest: &[f64], rate_hz: f64) -> Placement {
        let m = &self.robot.model;
        let (qs, roots) = (&frames.qs, &mut frames.roots);
        // Follow the lowest sole point over a window longer than a
        // flight phase and shorter than a stride, so stance is grounded and flight kept.
        let half = (0.35 * rate_hz).round() as usize;
        let floor: Vec<f64> = (0..lowest.len())
            .map(|i| {
                let a = i.saturating_sub(half);
                let b = (i + half + 1).min(lowest.len());
                lowest[a..b].iter().copied().fold(f64::INFINITY, f64::min)
            })
            .collect();
        let floor = smooth(&smooth(&floor));
        for (root, f) in roots.iter_mut().zip(&floor) {
            root.translation.vector.z -= f;
        }

        // Foot locking: the robot's stride differs from the scaled human's, so the root's
        // horizontal motion is taken from the stance feet (a stance foot does not slide);
        // with no foot in stance (flight) it follows the scaled human root.
        // In double support the foot that has stood longer is the one locked (the other
        // is landing).
        let nf = self.control.feet.len();
        let mut prev_feet: Option<Vec<Point3<f64>>> = None;
        let mut stood = vec![0usize; nf];
        let mut shift = Vector3::zeros();
        let mut shifts: Vec<Vector3<f64>> = Vec::with_capacity(roots.len());
        for i in 0..roots.len() {
            roots[i].translation.vector += shift;
            let lp = m.forward(&qs[i], &roots[i]);
            let feet = self.sole_centres(&lp);
            let stance: Vec<bool> = feet.iter().map(|f| f.z < STANCE_HEIGHT).collect();
            if let Some(pf) = &prev_feet {
                let locked = (0..nf)
                    .filter(|&k| stance[k] && stood[k] > 0)
                    .max_by_key(|&k| (stood[k], std::cmp::Reverse(k)));
                if let Some(k) = locked {
                    let d = feet[k] - pf[k];
                    let slide = Vector3::new(d.x, d.y, 0.0);
                    roots[i].translation.vector -= slide;
                    shift -= slide;
                }
            }
            for k in 0..nf {
                stood[k] = if stance[k] { stood[k] + 1 } else { 0 };
            }
            let lp = m.forward(&qs[i], &roots[i]);
            prev_feet = Some(self.sole_centres(&lp));
            shifts.push(shift);
        }

        Placement { floor, shifts }
    }

    /// Phase 4: resample to the control rate.
    fn resample(&self, frames: &Frames, rate_hz: f64) -> Resampled {
        let (qs, roots) = (&frames.qs, &frames.roots);
        let n = self.robot.model.dof_count();
        let out_rate = self.control.control_hz;
        let duration = (qs.len() - 1) as f64 / rate_hz;
        let count = (duration * out_rate).floor() as usize + 1;
        let mut root_pos = Vec::with_capacity(count);
        let mut root_rot = Vec::with_capacity(count);
        let mut dof_pos = Vec::with_capacity(count);
        for k in 0..count {
            let x = k as f64 / out_rate * rate_hz;
            let i = (x.floor() as usize).min(qs.len() - 1);
            let j = (i + 1).min(qs.len() - 1);
            let a = x - i as f64;
            let (ri, rj) = (&roots[i], &roots[j]);
            root_pos.push(ri.translation.vector.lerp(&rj.translation.vector, a));
            root_rot.push(ri.rotation.slerp(&rj.rotation, a));
            dof_pos.push(
                (0..n)
                    .map(|d| qs[i][d] * (1.0 - a) + qs[j][d] * a)
                    .collect::<Vec<f64>>(),
            );
        }

        Resampled {
            root_pos,
            root_rot,
            dof_pos,
        }
    }

    /// The clip at the control rate: base-frame keypoints and velocities, roll and pitch,
    /// and the quality figures.
    fn clip(
        &self,
        motion: &Resampled,
        velocities: &Velocities,
        frames: &Frames,
        fit: &KeypointFit,
        scale: f64,
    ) -> RobotClip {
        let m = &self.robot.model;
        let dt = 1.0 / self.control.control_hz;
        let (root_pos, root_rot, dof_pos) = (&motion.root_pos, &motion.root_rot, &motion.dof_pos);
        let mut out = RobotClip::with_joints(self.control.control_hz, motion, velocities);
        let mut contacts = ContactStats::default();
        for k in 0..motion.count() {
            let base = Isometry3::from_parts(Translation3::from(root_pos[k]), root_rot[k]);
            let lp = m.forward(&dof_pos[k], &base);
            out.keypoints_base.push(self.keypoints_in_base(&lp, &base));
            out.push_base_state(
                &root_pos[k],
                &root_rot[k],
                &velocities.world_lin[k],
                &velocities.world_ang[k],
            );
            self.track_contacts(&mut contacts, &lp, &velocities.dof_vel[k], dt);
        }
        out.quality = self.quality(fit, frames, &contacts, scale, motion.count());
        out
    }

    /// The keypoints of one frame in the base frame (HWC-LoCo A.6's k).
    fn keypoints_in_base(&self, lp: &[Isometry3<f64>], base: &Isometry3<f64>) -> Vec<[f64; 3]> {
        let inv = base.inverse();
        self.control
            .keypoints
            .iter()
            .map(|kp| {
                let p = inv * robot_point(lp, kp.link, &kp.offset);
                [p.x, p.y, p.z]
            })
            .collect()
    }

    /// One output frame's contact figures. A foot is in stance when its sole centre is
    /// within STANCE_HEIGHT of the ground (flat on it, not just touching with the heel or
    /// toe); its skating is the horizontal speed of the sole centre.
    fn track_contacts(
        &self,
        stats: &mut ContactStats,
        lp: &[Isometry3<f64>],
        dof_vel: &[f64],
        dt: f64,
    ) {
        let m = &self.robot.model;
        let feet = self.sole_centres(lp);
        let lows: Vec<f64> = self
            .control
            .feet
            .iter()
            .map(|&f| self.sole_low(lp, f))
            .collect();
        let low = lows.iter().copied().fold(f64::INFINITY, f64::min);
        stats.penetration = stats.penetration.max(-low);
        if let Some(prev) = &stats.prev_feet {
            for (f, pf) in feet.iter().zip(prev) {
                if f.z < STANCE_HEIGHT {
                    stats.skate_sum += ((f.x - pf.x).powi(2) + (f.y - pf.y).powi(2)).sqrt() / dt;
                    stats.skate_n += 1;
                }
            }
        }
        stats.prev_feet = Some(feet);
        if dof_vel
            .iter()
            .zip(&m.dofs)
            .any(|(v, &j)| v.abs() > m.joints[j].velocity)
        {
            stats.spikes += 1;
        }
    }

    /// The quality figures: keypoint fit over the mocap frames, contacts over the output
    /// frames (`count`).
    fn quality(
        &self,
        fit: &KeypointFit,
        frames: &Frames,
        contacts: &ContactStats,
        scale: f64,
        count: usize,
    ) -> Quality {
        let frames_in = frames.qs.len();
        Quality {
            scale,
            mean_keypoint_error_m: fit.err_sum / fit.err_n.max(1) as f64,
            max_keypoint_error_m: fit.err_max,
            mean_fitted_keypoint_error_m: fit.fit_sum / fit.err_n.max(1) as f64,
            keypoint_errors_m: self
                .control
                .keypoints
                .iter()
                .zip(&fit.per_kp)
                .map(|(kp, e)| (kp.name.clone(), e / frames_in.max(1) as f64))
                .collect(),
            frames_at_joint_limit: frames.at_limit as f64 / frames_in as f64,
            stance_skating_mps: if contacts.skate_n > 0 {
                contacts.skate_sum / contacts.skate_n as f64
            } else {
                0.0
            },
            max_penetration_m: contacts.penetration.max(0.0),
            velocity_spike_frames: contacts.spikes as f64 / count as f64,
            frames: count,
        }
    }

    /// Height of the lowest sole corner of any foot.
    fn lowest_sole(&self, poses: &[Isometry3<f64>]) -> f64 {
        self.control
            .feet
            .iter()
            .map(|&f| self.sole_low(poses, f))
            .fold(f64::INFINITY, f64::min)
    }

    /// Each foot's sole centre in the world.
    fn sole_centres(&self, poses: &[Isometry3<f64>]) -> Vec<Point3<f64>> {
        let c = self.control.sole_centre();
        self.control.feet.iter().map(|&f| poses[f] * c).collect()
    }

    /// Height of the lowest corner of one foot's sole.
    fn sole_low(&self, poses: &[Isometry3<f64>], foot: usize) -> f64 {
        self.control
            .sole_corners()
            .iter()
            .map(|c| (poses[foot] * c).z)
            .fold(f64::INFINITY, f64::min)
    }
}

/// Each keypoint's parent in the chain, the keypoint on the nearest link above it in the
/// kinematic tree (or on its own link with no offset, for an offset point such as a hand
/// on the elbow link); None for the first keypoints below the root (hips, shoulders). And
/// an order with parents first.
fn keypoint_chain(
    m: &crate::robot::model::KinematicModel,
    keypoints: &[crate::robot::spec::Keypoint],
) -> (Vec<Option<usize>>, Vec<usize>) {
    let is_zero = |o: &[f64; 3]| o.iter().all(|v| *v == 0.0);
    let parent_link = |l: usize| m.links[l].parent_joint.map(|j| m.joints[j].parent);
    let parents: Vec<Option<usize>> = keypoints
        .iter()
        .enumerate()
        .map(|(k, kp)| {
            let on_link = |l: usize, own: bool| {
                keypoints.iter().enumerate().position(|(j, o)| {
                    j != k && o.link == l && (!own || (is_zero(&o.offset) && !is_zero(&kp.offset)))
                })
            };
            if let Some(j) = on_link(kp.link, true) {
                return Some(j);
            }
            let mut l = parent_link(kp.link);
            while let Some(link) = l {
                if let Some(j) = on_link(link, false) {
                    return Some(j);
                }
                l = parent_link(link);
            }
            None
        })
        .collect();
    let depth = |mut k: usize| {
        let mut d = 0;
        while let Some(p) = parents[k] {
            k = p;
            d += 1;
            if d > keypoints.len() {
                break;
            }
        }
        d
    };
    let mut order: Vec<usize> = (0..keypoints.len()).collect();
    order.sort_by_key(|&k| (depth(k), k));
    (parents, order)
}

/// Height of a sole centre below which the foot counts as standing on the ground.
const STANCE_HEIGHT: f64 = 0.025;

/// The clip's human poses, scaled to the robot's leg length and placed at the origin.
struct ScaledHuman<'a> {
    hx: &'a HumanIndex,
    poses: &'a [HumanPose],
    scale: f64,
    origin_xy: nalgebra::Vector2<f64>,
}

impl ScaledHuman<'_> {
    /// The human as the robot was fitted to it: scaled, aligned, grounded and shifted with
    /// the foot-locking correction, beside the robot (+1 m in y), at the output rate.
    fn preview(
        &self,
        placed: &Placement,
        count: usize,
        out_rate: f64,
        rate_hz: f64,
    ) -> Vec<Vec<Segment>> {
        let (poses, scale, origin_xy) = (self.poses, self.scale, self.origin_xy);
        let (floor, shifts) = (&placed.floor, &placed.shifts);
        (0..count)
            .map(|k| {
                let i = ((k as f64 / out_rate * rate_hz).round() as usize).min(poses.len() - 1);
                let place = |p: &Point3<f64>| {
                    [
                        scale * (p.x - origin_xy.x) + shifts[i].x,
                        scale * (p.y - origin_xy.y) + shifts[i].y + 1.0,
                        scale * p.z - floor[i],
                    ]
                };
                poses[i]
                    .bone_start
                    .iter()
                    .zip(&poses[i].bone_end)
                    .map(|(a, b)| (place(a), place(b)))
                    .collect()
            })
            .collect()
    }
}

/// The centre of the human's hips in a pose.
fn hip_centre(hx: &HumanIndex, pose: &HumanPose) -> Vector3<f64> {
    hx.hips
        .iter()
        .map(|&h| point_of(pose, h).coords)
        .sum::<Vector3<f64>>()
        / hx.hips.len().max(1) as f64
}

impl RobotClip {
    /// A clip holding the joint positions and velocities, its per-frame base outputs
    /// still to be pushed.
    fn with_joints(rate_hz: f64, motion: &Resampled, velocities: &Velocities) -> RobotClip {
        let count = motion.count();
        RobotClip {
            rate_hz,
            root_pos: Vec::with_capacity(count),
            root_quat_xyzw: Vec::with_capacity(count),
            dof_pos: motion.dof_pos.clone(),
            dof_vel: velocities.dof_vel.clone(),
            keypoints_base: Vec::with_capacity(count),
            base_lin_vel: Vec::with_capacity(count),
            base_ang_vel: Vec::with_capacity(count),
            roll: Vec::with_capacity(count),
            pitch: Vec::with_capacity(count),
            quality: Quality::default(),
            human_preview: None,
        }
    }

    /// One frame's root pose, base-frame velocities (from world-frame ones), roll and
    /// pitch.
    fn push_base_state(
        &mut self,
        pos: &Vector3<f64>,
        rot: &UnitQuaternion<f64>,
        world_lin: &Vector3<f64>,
        world_ang: &Vector3<f64>,
    ) {
        let q = rot.quaternion();
        self.root_pos.push([pos.x, pos.y, pos.z]);
        self.root_quat_xyzw.push([q.i, q.j, q.k, q.w]);
        let bl = rot.inverse() * world_lin;
        let ba = rot.inverse() * world_ang;
        self.base_lin_vel.push([bl.x, bl.y, bl.z]);
        self.base_ang_vel.push([ba.x, ba.y, ba.z]);
        let (r, p, _) = rot.euler_angles();
        self.roll.push(r);
        self.pitch.push(p);
    }
}

/// Contact figures summed over the output frames, with the previous frame's feet.
#[derive(Default)]
struct ContactStats {
    skate_sum: f64,
    skate_n: usize,
    penetration: f64,
    prev_feet: Option<Vec<Point3<f64>>>,
    spikes: usize,
}

/// Joint angles and root poses at the mocap rate.
struct Frames {
    qs: Vec<Vec<f64>>,
    roots: Vec<Isometry3<f64>>,
    /// Frames with a joint at its limit.
    at_limit: usize,
}

/// Keypoint errors summed over the frames, and each frame's lowest sole point.
struct KeypointFit {
    err_sum: f64,
    err_max: f64,
    err_n: usize,
    fit_sum: f64,
    per_kp: Vec<f64>,
    lowest: Vec<f64>,
}

/// Per mocap frame: the floor taken off the root height, and foot locking's shift.
struct Placement {
    floor: Vec<f64>,
    shifts: Vec<Vector3<f64>>,
}

/// The motion at the control rate.
struct Resampled {
    root_pos: Vec<Vector3<f64>>,
    root_rot: Vec<UnitQuaternion<f64>>,
    dof_pos: Vec<Vec<f64>>,
}

impl Resampled {
    fn count(&self) -> usize {
        self.dof_pos.len()
    }
}

/// Phase 5: velocities by central differences, smoothed (world frame for the base).
struct Velocities {
    dof_vel: Vec<Vec<f64>>,
    world_lin: Vec<Vector3<f64>>,
    world_ang: Vec<Vector3<f64>>,
}

impl Velocities {
    fn of(motion: &Resampled, dt: f64) -> Velocities {
        let (root_pos, root_rot, dof_pos) = (&motion.root_pos, &motion.root_rot, &motion.dof_pos);
        let count = motion.count();
        let n = dof_pos.first().map_or(0, Vec::len);
        let diff = |i: usize| -> (usize, usize, f64) {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(count - 1));
            (a, b, (b - a).max(1) as f64 * dt)
        };
        let mut dof_vel: Vec<Vec<f64>> = (0..count)
            .map(|i| {
                let (a, b, h) = diff(i);
                (0..n)
                    .map(|d| (dof_pos[b][d] - dof_pos[a][d]) / h)
                    .collect()
            })
            .collect();
        for d in 0..n {
            let col: Vec<f64> = dof_vel.iter().map(|v| v[d]).collect();
            for (v, s) in dof_vel.iter_mut().zip(smooth(&smooth(&col))) {
                v[d] = s;
            }
        }
        let world_lin: Vec<Vector3<f64>> = (0..count)
            .map(|i| {
                let (a, b, h) = diff(i);
                (root_pos[b] - root_pos[a]) / h
            })
            .collect();
        let world_ang: Vec<Vector3<f64>> = (0..count)
            .map(|i| {
                let (a, b, h) = diff(i);
                (root_rot[b] * root_rot[a].inverse()).scaled_axis() / h
            })
            .collect();
        let smooth3 = |v: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
            let cols: Vec<Vec<f64>> = (0..3)
                .map(|c| smooth(&smooth(&v.iter().map(|x| x[c]).collect::<Vec<_>>())))
                .collect();
            (0..v.len())
                .map(|i| Vector3::new(cols[0][i], cols[1][i], cols[2][i]))
                .collect()
        };
        let (world_lin, world_ang) = (smooth3(&world_lin), smooth3(&world_ang));

        Velocities {
            dof_vel,
            world_lin,
            world_ang,
        }
    }
}

/// Three-tap [1/4, 1/2, 1/4] smoothing with clamped ends.
fn smooth(v: &[f64]) -> Vec<f64> {
    (0..v.len())
        .map(|i| {
            let a = v[i.saturating_sub(1)];
            let b = v[(i + 1).min(v.len() - 1)];
            0.25 * a + 0.5 * v[i] + 0.25 * b
        })
        .collect()
}

/// Damped least squares on one joint group: the group's robot segments should point along
/// the target directions; angles stay within limits; a light pull to the previous frame's
/// angles resolves what the directions leave free (e.g. the twist of a straight limb).
fn solve_group(
    m: &crate::robot::model::KinematicModel,
    g: &crate::robot::spec::RetargetGroup,
    targets: &[(usize, Vector3<f64>)],
    root: &Isometry3<f64>,
    q: &mut [f64],
) {
    const REG: f64 = 0.05;
    let nd = g.dofs.len();
    if nd == 0 {
        return;
    }
    let prev: Vec<f64> = g.dofs.iter().map(|&d| q[d]).collect();
    let residual = |q: &[f64]| -> DVector<f64> {
        let lp = m.forward(q, root);
        let mut r = DVector::zeros(3 * targets.len() + nd);
        for (row, (k, dir)) in targets.iter().enumerate() {
            let t = &g.targets[*k];
            let from = lp[t.robot[0]] * Point3::origin();
            let to = robot_point(&lp, t.robot[1], &t.robot_offset);
            let d = unit(to - from);
            let e = match t.mode {
                TargetMode::Level => Vector3::new(0.0, 0.0, d.z),
                _ => d - dir,
            } * t.weight.sqrt();
            r.fixed_rows_mut::<3>(3 * row).copy_from(&e);
        }
        for (i, &d) in g.dofs.iter().enumerate() {
            r[3 * targets.len() + i] = REG * (q[d] - prev[i]);
        }
        r
    };
    let clamp = |q: &mut [f64]| {
        for &d in &g.dofs {
            let j = &m.joints[m.dofs[d]];
            q[d] = q[d].clamp(j.lower, j.upper);
        }
    };
    let mut mu = 1e-3;
    let mut r = residual(q);
    let mut cost = r.norm_squared();
    for _ in 0..30 {
        let mut jac = DMatrix::zeros(r.len(), nd);
        let h = 1e-6;
        for (c, &d) in g.dofs.iter().enumerate() {
            let keep = q[d];
            q[d] = keep + h;
            let rp = residual(q);
            q[d] = keep;
            jac.set_column(c, &((rp - &r) / h));
        }
        let jt = jac.transpose();
        let lhs = &jt * &jac + DMatrix::identity(nd, nd) * mu;
        let Some(step) = lhs.lu().solve(&(-(&jt * &r))) else {
            break;
        };
        let mut trial = q.to_vec();
        for (c, &d) in g.dofs.iter().enumerate() {
            trial[d] += step[c];
        }
        clamp(&mut trial);
        let rt = residual(&trial);
        let ct = rt.norm_squared();
        if ct < cost {
            q.copy_from_slice(&trial);
            let done = cost - ct < 1e-12;
            r = rt;
            cost = ct;
            mu = (mu * 0.3).max(1e-9);
            if done {
                break;
            }
        } else {
            mu *= 10.0;
            if mu > 1e6 {
                break;
            }
        }
    }
}
