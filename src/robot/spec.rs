//! `robots/<name>/robot.toml`: the URDF plus what control needs — PD gains and torque
//! limits, standing pose, rates, feet and sole geometry, keypoints, termination contacts.
//!
//! A robot argument is a name (`h1` -> `robots/h1/robot.toml`), a path to a robot.toml,
//! or a bare URDF (kinematics only, no control settings).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use serde::Deserialize;

use super::model::KinematicModel;
use crate::core::diag::{Diagnostic, Diagnostics, Sources};
use crate::core::value::{SVal, Seg, parse_document, path_string};

#[derive(Deserialize)]
struct RawSpec {
    robot: RawHeader,
    #[serde(default)]
    default_angles: BTreeMap<String, f64>,
    #[serde(default)]
    pd: Vec<RawPd>,
    feet: RawFeet,
    #[serde(default)]
    keypoints: Vec<RawKeypoint>,
    #[serde(default)]
    termination: RawTermination,
    #[serde(default)]
    retarget: Option<RawRetarget>,
    /// Gains of the scripted `stand` controller, which holds the default pose by PD
    /// alone and needs stiffer joints than a policy does.
    #[serde(default)]
    stand: Option<RawStand>,
}

#[derive(Deserialize)]
struct RawStand {
    pd: Vec<RawPd>,
}

/// How human motion maps onto this robot (used by the `retarget` stage).
#[derive(Deserialize)]
struct RawRetarget {
    human_leg: Vec<String>,
    robot_leg: Vec<String>,
    /// The robot's and the human's hip centres are made to coincide (root alignment).
    robot_hips: [String; 2],
    human_hips: [String; 2],
    /// Human point of each `[[keypoints]]` entry, in order: `bone:start` or `bone:end`.
    keypoints: Vec<String>,
    groups: Vec<RawGroup>,
}

#[derive(Deserialize)]
struct RawGroup {
    joints: Vec<String>,
    targets: Vec<RawTarget>,
}

#[derive(Deserialize)]
struct RawTarget {
    /// A bone (its start to its end) or two points `[bone:start|end, bone:start|end]`.
    human: HumanRef,
    /// Two links; the direction between their origins (the second shifted by `robot_offset`).
    robot: [String; 2],
    #[serde(default)]
    robot_offset: [f64; 3],
    #[serde(default)]
    mode: TargetMode,
    #[serde(default = "one")]
    weight: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Deserialize)]
#[serde(untagged)]
enum HumanRef {
    Bone(String),
    Points([String; 2]),
}

/// `direction`: the robot segment points where the human's does. `rotation`: the human
/// bone's rotation from its rest pose is applied to the robot segment's own rest direction
/// (for segments whose rest poses differ, like a foot whose bone points at the toes).
/// `level`: the robot segment is kept horizontal (a sole level from side to side); the
/// human reference is not used.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetMode {
    #[default]
    Direction,
    Rotation,
    Level,
}

/// A point on the human skeleton: the start or the end of a bone.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HumanPoint {
    pub bone: String,
    pub end: bool,
}

#[derive(Clone, Debug)]
pub struct RetargetTarget {
    pub human: [HumanPoint; 2],
    /// The bone whose rest-relative rotation drives a `rotation` target.
    pub human_bone: String,
    pub robot: [usize; 2],
    pub robot_offset: [f64; 3],
    pub mode: TargetMode,
    pub weight: f64,
}

#[derive(Clone, Debug)]
pub struct RetargetGroup {
    /// Indices into the generalized coordinates, solved together.
    pub dofs: Vec<usize>,
    pub targets: Vec<RetargetTarget>,
}

#[derive(Clone, Debug)]
pub struct RetargetSpec {
    pub human_leg: Vec<String>,
    pub robot_leg: Vec<usize>,
    pub robot_hips: Vec<usize>,
    pub human_hips: Vec<HumanPoint>,
    pub keypoints: Vec<HumanPoint>,
    pub groups: Vec<RetargetGroup>,
}

fn human_point(s: &str) -> Option<HumanPoint> {
    let (bone, which) = s.split_once(':')?;
    let end = match which {
        "start" => false,
        "end" => true,
        _ => return None,
    };
    (!bone.is_empty()).then(|| HumanPoint {
        bone: bone.to_string(),
        end,
    })
}

#[derive(Deserialize, Default)]
struct RawTermination {
    #[serde(default)]
    contacts: Vec<String>,
}

#[derive(Deserialize)]
struct RawHeader {
    name: String,
    urdf: String,
    #[serde(default)]
    description: Option<String>,
    nominal_base_height: f64,
    control_hz: f64,
    physics_hz: f64,
    action_scale: f64,
    /// Joints held fixed at zero (e.g. the upper body of a lower-body-only task).
    #[serde(default)]
    lock_joints: Vec<String>,
}

#[derive(Deserialize)]
struct RawPd {
    /// Substring of the joint name; the first rule that matches wins (as in legged_gym).
    #[serde(rename = "match")]
    pattern: String,
    stiffness: f64,
    damping: f64,
    torque_limit: Option<f64>,
    /// Rotor inertia reflected to the joint (kg m^2; MJCF's `armature`), walking rules
    /// only: it is the motor's, not the gains'.
    #[serde(default)]
    armature: Option<f64>,
}

#[derive(Deserialize)]
struct RawFeet {
    links: Vec<String>,
    sole: Sole,
}

/// The sole as a rectangle in the foot link frame: centre (x, y) offset, depth below
/// the link origin, length along x, width along y.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct Sole {
    pub length: f64,
    pub width: f64,
    #[serde(default)]
    pub x_offset: f64,
    pub z_offset: f64,
}

#[derive(Deserialize)]
struct RawKeypoint {
    name: String,
    link: String,
    #[serde(default)]
    offset: [f64; 3],
}

#[derive(Clone, Debug)]
pub struct Keypoint {
    pub name: String,
    pub link: usize,
    pub offset: [f64; 3],
}

/// Joint-space PD gains and torque limits, one entry per dof.
#[derive(Clone, Debug, PartialEq)]
pub struct PdGains {
    pub stiffness: Vec<f64>,
    pub damping: Vec<f64>,
    pub torque_limit: Vec<f64>,
}

#[derive(Clone, Debug)]
pub struct Control {
    pub default_q: Vec<f64>,
    /// Per dof: rotor inertia (kg m^2) from the `[[pd]]` rules' `armature` (default 0).
    /// The tree backend and the MJCF export use it; rapier's multibody has none.
    pub armature: Vec<f64>,
    /// The walking gains (robot.toml `[[pd]]`): what a policy's actions drive.
    pub pd: PdGains,
    /// The scripted stand controller's gains (`[[stand.pd]]`), when given.
    pub stand_gains: Option<PdGains>,
    pub action_scale: f64,
    pub control_hz: f64,
    pub physics_hz: f64,
    pub nominal_base_height: f64,
    pub feet: Vec<usize>,
    pub sole: Sole,
    pub keypoints: Vec<Keypoint>,
    pub termination_contacts: Vec<usize>,
}

impl Control {
    /// The sole's centre in the foot link frame.
    pub fn sole_centre(&self) -> nalgebra::Point3<f64> {
        nalgebra::Point3::new(self.sole.x_offset, 0.0, self.sole.z_offset)
    }

    /// The sole's four corners in the foot link frame.
    pub fn sole_corners(&self) -> [nalgebra::Point3<f64>; 4] {
        let s = &self.sole;
        let c = |dx: f64, dy: f64| {
            nalgebra::Point3::new(s.x_offset + dx * s.length, dy * s.width, s.z_offset)
        };
        [c(-0.5, -0.5), c(-0.5, 0.5), c(0.5, -0.5), c(0.5, 0.5)]
    }
}

#[derive(Clone, Debug)]
pub struct Robot {
    pub name: String,
    pub description: Option<String>,
    pub urdf: PathBuf,
    pub model: KinematicModel,
    /// None for a bare URDF.
    pub control: Option<Control>,
    pub retarget: Option<RetargetSpec>,
}

impl Robot {
    /// The base height that puts the lowest sole corner `clearance` above the ground in
    /// pose `q`, for a base at `base`'s x, y and rotation (its z is ignored) on the ground
    /// `ground_z(x, y)`; None for a robot without feet (a bare URDF).
    pub fn height_over_ground(
        &self,
        q: &[f64],
        base: &nalgebra::Isometry3<f64>,
        ground_z: impl Fn(f64, f64) -> f64,
        clearance: f64,
    ) -> Option<f64> {
        let ctl = self.control.as_ref()?;
        let mut at_origin = *base;
        at_origin.translation.vector.z = 0.0;
        let poses = self.model.forward(q, &at_origin);
        let mut need = f64::NEG_INFINITY;
        for &f in &ctl.feet {
            for c in ctl.sole_corners() {
                let p = poses[f] * c;
                need = need.max(ground_z(p.x, p.y) - p.z);
            }
        }
        need.is_finite().then_some(need + clearance)
    }

    /// The base height that stands pose `q` on flat ground at z = 0 (1 m without feet).
    pub fn standing_height(&self, q: &[f64]) -> f64 {
        self.height_over_ground(q, &nalgebra::Isometry3::identity(), |_, _| 0.0, 0.0)
            .unwrap_or(1.0)
    }
}

/// Where a robot argument points: `(robot.toml or None, urdf)`.
pub fn resolve(root: &Path, arg: &str) -> Result<PathBuf> {
    let is_name = !arg.contains('/') && !arg.contains('.');
    let p = if is_name {
        root.join("robots").join(arg).join("robot.toml")
    } else {
        let p = PathBuf::from(arg);
        if p.is_absolute() || p.exists() {
            p
        } else {
            root.join(arg)
        }
    };
    let p = if p.is_dir() { p.join("robot.toml") } else { p };
    if !p.exists() {
        let known = list(root).join(", ");
        return Err(anyhow!(
            "robot `{arg}` not found ({}); robots under {}: {}",
            p.display(),
            root.join("robots").display(),
            if known.is_empty() {
                "none".into()
            } else {
                known
            }
        ));
    }
    Ok(p)
}

/// A robot's `[robot] physics_hz`, read without building the robot (for checks at load
/// time); `None` when the file does not give one (loading it reports why).
pub fn physics_hz(root: &Path, arg: &str) -> Option<f64> {
    let path = resolve(root, arg).ok()?;
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("urdf"))
    {
        return None;
    }
    let doc: toml::Table = std::fs::read_to_string(path).ok()?.parse().ok()?;
    let hz = doc.get("robot")?.get("physics_hz")?;
    hz.as_float().or_else(|| hz.as_integer().map(|i| i as f64))
}

/// Robot names under `<root>/robots/`.
pub fn list(root: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(root.join("robots"))
        .map(|d| {
            d.flatten()
                .filter(|e| e.path().join("robot.toml").is_file())
                .filter_map(|e| e.file_name().to_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

pub fn load(root: &Path, arg: &str) -> Result<Robot> {
    let path = resolve(root, arg)?;
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("urdf"))
    {
        let model = KinematicModel::from_urdf_file(&path)?;
        return Ok(Robot {
            name: model.name.clone(),
            description: None,
            urdf: path,
            model,
            control: None,
            retarget: None,
        });
    }
    load_spec(&path)
}

/// A robot as a stage input: a robot directory (its `robot.toml`) or a robot.toml.
pub fn load_robot_input(path: &Path) -> Result<Robot> {
    if path.is_dir() {
        load_spec(&path.join("robot.toml"))
    } else {
        load_spec(path)
    }
}

pub fn load_spec(path: &Path) -> Result<Robot> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut sources = Sources::default();
    let id = sources.add(path.display().to_string(), text.clone());
    let doc = parse_document(&sources, id, &text).map_err(Diagnostics::from)?;
    let raw: RawSpec = doc.decode(&sources, &[]).map_err(Diagnostics)?;
    Ok(build(path, &doc, &sources, raw).map_err(Diagnostics)?)
}

fn build(
    path: &Path,
    doc: &SVal,
    sources: &Sources,
    raw: RawSpec,
) -> Result<Robot, Vec<Diagnostic>> {
    let (urdf, model) = read_model(path, doc, sources, &raw.robot)?;
    let mut c = SpecCheck {
        doc,
        sources,
        model: &model,
        urdf: &urdf,
        errors: Vec::new(),
    };
    let h = &raw.robot;
    c.check_rates(h);
    let default_q = c.default_angles(&raw.default_angles);
    let pd = c.gains(&raw.pd, "pd");
    let armature = c.armature(&raw.pd);
    let stand_gains = raw.stand.as_ref().map(|s| c.gains(&s.pd, "stand.pd"));
    if let Some(stand) = &raw.stand {
        c.no_stand_armature(stand);
    }
    let feet = c.feet(&raw.feet);
    let keypoints = c.keypoints(&raw.keypoints);
    let termination_contacts = c.links(
        &key(&["termination", "contacts"]),
        &raw.termination.contacts,
    );
    let retarget = raw
        .retarget
        .as_ref()
        .map(|r| c.retarget(r, keypoints.len()));
    if !c.errors.is_empty() {
        return Err(c.errors);
    }
    Ok(Robot {
        retarget,
        name: raw.robot.name.clone(),
        description: raw.robot.description.clone(),
        urdf,
        model,
        control: Some(Control {
            default_q,
            armature,
            pd,
            stand_gains,
            action_scale: h.action_scale,
            control_hz: h.control_hz,
            physics_hz: h.physics_hz,
            nominal_base_height: h.nominal_base_height,
            feet,
            sole: raw.feet.sole,
            keypoints,
            termination_contacts,
        }),
    })
}

/// The URDF that `header` names (relative to the robot.toml at `path`), read and built
/// with its locked joints; a failure is located at the `[robot]` keys.
fn read_model(
    path: &Path,
    doc: &SVal,
    sources: &Sources,
    header: &RawHeader,
) -> Result<(PathBuf, KinematicModel), Vec<Diagnostic>> {
    let located = |p: &[Seg], msg: String| {
        Diagnostic::at(sources, doc.origin_of(p, false), &path_string(p), msg)
    };
    let urdf = path.parent().unwrap_or(Path::new(".")).join(&header.urdf);
    let urdf_text = std::fs::read_to_string(&urdf).map_err(|e| {
        vec![located(
            &key(&["robot", "urdf"]),
            format!("cannot read {}: {e}", urdf.display()),
        )]
    })?;
    let parsed = urdf_rs::read_from_string(&urdf_text).map_err(|e| {
        vec![located(
            &key(&["robot", "urdf"]),
            format!("{}: invalid URDF: {e}", urdf.display()),
        )]
    })?;
    let model = KinematicModel::from_urdf(&parsed, &header.lock_joints).map_err(|e| {
        vec![located(
            &key(&["robot"]),
            format!("{}: {e:#}", urdf.display()),
        )]
    })?;
    Ok((urdf, model))
}

/// A key path from its parts.
fn key(parts: &[&str]) -> Vec<Seg> {
    parts.iter().map(|s| Seg::Key(s.to_string())).collect()
}

/// robot.toml checked against its URDF: every problem is collected, located in the file.
struct SpecCheck<'a> {
    doc: &'a SVal,
    sources: &'a Sources,
    model: &'a KinematicModel,
    urdf: &'a Path,
    errors: Vec<Diagnostic>,
}

impl SpecCheck<'_> {
    fn error(&mut self, p: &[Seg], msg: String) {
        self.errors.push(Diagnostic::at(
            self.sources,
            self.doc.origin_of(p, false),
            &path_string(p),
            msg,
        ));
    }

    /// Armature belongs to the motor, so the stand gains may not set it.
    fn no_stand_armature(&mut self, stand: &RawStand) {
        for (i, r) in stand.pd.iter().enumerate() {
            if r.armature.is_some() {
                self.error(
                    &[
                        Seg::Key("stand".into()),
                        Seg::Key("pd".into()),
                        Seg::Index(i),
                        Seg::Key("armature".into()),
                    ],
                    "armature is the motor's: set it in the walking [[pd]] rules".into(),
                );
            }
        }
    }

    /// The foot links: at least one, each a link of the URDF.
    fn feet(&mut self, feet: &RawFeet) -> Vec<usize> {
        if feet.links.is_empty() {
            self.error(
                &key(&["feet", "links"]),
                "list at least one foot link".into(),
            );
        }
        let sole = &feet.sole;
        for (name, v, positive) in [
            ("length", sole.length, true),
            ("width", sole.width, true),
            ("x_offset", sole.x_offset, false),
            ("z_offset", sole.z_offset, false),
        ] {
            // A sole is a foot's size, not a leg's: within a metre of the link.
            let ok = v.is_finite() && v.abs() <= 1.0 && (!positive || v > 0.0);
            if !ok {
                let what = if positive { "in (0, 1]" } else { "within +-1" };
                self.error(
                    &key(&["feet", "sole", name]),
                    format!("must be a length {what} m"),
                );
            }
        }
        self.links(&key(&["feet", "links"]), &feet.links)
    }

    /// The keypoints whose link is in the URDF (the others are reported).
    fn keypoints(&mut self, raw: &[RawKeypoint]) -> Vec<Keypoint> {
        raw.iter()
            .enumerate()
            .filter_map(|(i, k)| {
                if !k.offset.iter().all(|v| v.is_finite() && v.abs() <= 2.0) {
                    self.error(
                        &[
                            Seg::Key("keypoints".into()),
                            Seg::Index(i),
                            Seg::Key("offset".into()),
                        ],
                        "an offset within +-2 m of its link".into(),
                    );
                }
                let l = self.link(
                    vec![
                        Seg::Key("keypoints".into()),
                        Seg::Index(i),
                        Seg::Key("link".into()),
                    ],
                    &k.link,
                )?;
                Some(Keypoint {
                    name: k.name.clone(),
                    link: l,
                    offset: k.offset,
                })
            })
            .collect()
    }

    fn check_rates(&mut self, h: &RawHeader) {
        for (name, v) in [
            ("control_hz", h.control_hz),
            ("physics_hz", h.physics_hz),
            ("action_scale", h.action_scale),
            ("nominal_base_height", h.nominal_base_height),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                self.error(&key(&["robot", name]), "must be a positive number".into());
            }
        }
        if h.physics_hz > 0.0
            && h.control_hz > 0.0
            && (h.physics_hz / h.control_hz).fract().abs() > 1e-9
        {
            self.error(
                &key(&["robot", "physics_hz"]),
                format!("must be a whole multiple of control_hz ({})", h.control_hz),
            );
        }
    }

    /// The default pose per dof (0 where not given).
    fn default_angles(&mut self, angles: &BTreeMap<String, f64>) -> Vec<f64> {
        let model = self.model;
        let mut default_q = vec![0.0; model.dof_count()];
        for (joint, v) in angles {
            let found = model
                .joint(joint)
                .and_then(|j| Some((j, model.joints[j].dof?)));
            match found {
                Some((j, d)) => {
                    default_q[d] = *v;
                    let (lo, hi) = (model.joints[j].lower, model.joints[j].upper);
                    let limited = lo < hi;
                    // Resets clamp the pose to the limits: a default outside them is a
                    // pose the robot never takes.
                    if !v.is_finite() || (limited && !(lo - 1e-9..=hi + 1e-9).contains(v)) {
                        self.error(
                            &key(&["default_angles", joint]),
                            format!("must lie within the joint's URDF limits [{lo}, {hi}] rad"),
                        );
                    }
                }
                None => self.error(
                    &key(&["default_angles", joint]),
                    format!(
                        "`{joint}` is not a movable joint of {}",
                        self.urdf.display()
                    ),
                ),
            }
        }
        default_q
    }

    /// Per dof: the `armature` of the first walking rule that matches (0 if unset).
    fn armature(&mut self, rules: &[RawPd]) -> Vec<f64> {
        for (i, r) in rules.iter().enumerate() {
            if r.armature.is_some_and(|v| !(v.is_finite() && v >= 0.0)) {
                self.error(
                    &[
                        Seg::Key("pd".into()),
                        Seg::Index(i),
                        Seg::Key("armature".into()),
                    ],
                    "must be a number >= 0".into(),
                );
            }
        }
        let m = self.model;
        m.dofs
            .iter()
            .map(|&j| {
                rules
                    .iter()
                    .find(|r| m.joints[j].name.contains(&r.pattern))
                    .and_then(|r| r.armature)
                    .unwrap_or(0.0)
            })
            .collect()
    }

    /// PD rules: the first whose `match` is a substring of the joint name wins.
    fn gains(&mut self, rules: &[RawPd], table: &str) -> PdGains {
        let model = self.model;
        let n = model.dof_count();
        for (i, r) in rules.iter().enumerate() {
            for (name, v) in [
                ("stiffness", Some(r.stiffness)),
                ("damping", Some(r.damping)),
                ("torque_limit", r.torque_limit),
            ] {
                if v.is_some_and(|v| !(v.is_finite() && v >= 0.0)) {
                    let mut path: Vec<Seg> = table.split('.').map(|k| Seg::Key(k.into())).collect();
                    path.extend([Seg::Index(i), Seg::Key(name.into())]);
                    self.error(&path, "must be a number >= 0".into());
                }
            }
        }
        let (mut kp, mut kd, mut tau) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for (d, &j) in model.dofs.iter().enumerate() {
            let joint = &model.joints[j];
            match rules.iter().find(|r| joint.name.contains(&r.pattern)) {
                Some(r) => {
                    kp[d] = r.stiffness;
                    kd[d] = r.damping;
                    tau[d] = r.torque_limit.unwrap_or(joint.effort);
                }
                None => {
                    let path: Vec<Seg> = table.split('.').map(|k| Seg::Key(k.into())).collect();
                    self.error(
                        &path,
                        format!("no [[{table}]] rule matches joint `{}`", joint.name),
                    )
                }
            }
        }
        PdGains {
            stiffness: kp,
            damping: kd,
            torque_limit: tau,
        }
    }

    fn link(&mut self, p: Vec<Seg>, name: &str) -> Option<usize> {
        let l = self.model.link(name);
        if l.is_none() {
            let msg = format!("`{name}` is not a link of {}", self.urdf.display());
            self.error(&p, msg);
        }
        l
    }

    /// A list of link names at `path` (e.g. feet.links), each checked against the URDF.
    fn links(&mut self, path: &[Seg], names: &[String]) -> Vec<usize> {
        names
            .iter()
            .enumerate()
            .filter_map(|(i, n)| {
                let mut p = path.to_vec();
                p.push(Seg::Index(i));
                self.link(p, n)
            })
            .collect()
    }

    fn point(&mut self, p: Vec<Seg>, s: &str) -> HumanPoint {
        human_point(s).unwrap_or_else(|| {
            self.error(&p, format!("`{s}`: expected `bone:start` or `bone:end`"));
            HumanPoint {
                bone: String::new(),
                end: false,
            }
        })
    }

    /// The `[retarget]` table: links, human points and the IK groups, checked.
    fn retarget(&mut self, r: &RawRetarget, robot_keypoints: usize) -> RetargetSpec {
        let model = self.model;
        let seg = |parts: &[Seg]| {
            let mut p = vec![Seg::Key("retarget".into())];
            p.extend_from_slice(parts);
            p
        };
        let robot_leg = self.links(&seg(&[Seg::Key("robot_leg".into())]), &r.robot_leg);
        let robot_hips = self.links(&seg(&[Seg::Key("robot_hips".into())]), &r.robot_hips);
        let human_hips = r
            .human_hips
            .iter()
            .enumerate()
            .map(|(i, k)| self.point(seg(&[Seg::Key("human_hips".into()), Seg::Index(i)]), k))
            .collect();
        let kps: Vec<HumanPoint> = r
            .keypoints
            .iter()
            .enumerate()
            .map(|(i, k)| self.point(seg(&[Seg::Key("keypoints".into()), Seg::Index(i)]), k))
            .collect();
        if kps.len() != robot_keypoints {
            self.error(
                &seg(&[Seg::Key("keypoints".into())]),
                format!(
                    "{} human points for {robot_keypoints} [[keypoints]]",
                    kps.len()
                ),
            );
        }
        let mut groups = Vec::new();
        for (gi, g) in r.groups.iter().enumerate() {
            let gp = |rest: &[Seg]| {
                let mut p = seg(&[Seg::Key("groups".into()), Seg::Index(gi)]);
                p.extend_from_slice(rest);
                p
            };
            let mut dofs = Vec::new();
            for (ji, j) in g.joints.iter().enumerate() {
                match model.joint(j).and_then(|x| model.joints[x].dof) {
                    Some(d) => dofs.push(d),
                    None => self.error(
                        &gp(&[Seg::Key("joints".into()), Seg::Index(ji)]),
                        format!("`{j}` is not a movable joint of {}", self.urdf.display()),
                    ),
                }
            }
            let mut targets = Vec::new();
            for (ti, t) in g.targets.iter().enumerate() {
                let tp = |k: &str| {
                    gp(&[
                        Seg::Key("targets".into()),
                        Seg::Index(ti),
                        Seg::Key(k.into()),
                    ])
                };
                let (human, human_bone) = match &t.human {
                    HumanRef::Bone(b) => (
                        [
                            HumanPoint {
                                bone: b.clone(),
                                end: false,
                            },
                            HumanPoint {
                                bone: b.clone(),
                                end: true,
                            },
                        ],
                        b.clone(),
                    ),
                    HumanRef::Points([a, b]) => {
                        let pa = self.point(tp("human"), a);
                        let pb = self.point(tp("human"), b);
                        let bone = pb.bone.clone();
                        ([pa, pb], bone)
                    }
                };
                let from = self.link(tp("robot"), &t.robot[0]);
                let to = self.link(tp("robot"), &t.robot[1]);
                if let (Some(from), Some(to)) = (from, to) {
                    targets.push(RetargetTarget {
                        human,
                        human_bone,
                        robot: [from, to],
                        robot_offset: t.robot_offset,
                        mode: t.mode,
                        weight: t.weight,
                    });
                }
            }
            groups.push(RetargetGroup { dofs, targets });
        }
        RetargetSpec {
            human_leg: r.human_leg.clone(),
            robot_leg,
            robot_hips,
            human_hips,
            keypoints: kps,
            groups,
        }
    }
}

/// The URDF a robot directory's robot.toml names, when it lies outside that directory
/// (e.g. `h1_lower` reusing `../h1/h1.urdf`): editing it must invalidate the robot too.
pub fn urdf_companions(robot: &Path) -> Vec<PathBuf> {
    let canonical = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let (dir, toml_path) = if robot.is_dir() {
        (robot.to_path_buf(), robot.join("robot.toml"))
    } else {
        (
            robot.parent().unwrap_or(Path::new(".")).to_path_buf(),
            robot.to_path_buf(),
        )
    };
    let urdf = std::fs::read_to_string(&toml_path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .and_then(|t| t.get("robot")?.get("urdf")?.as_str().map(|u| dir.join(u)));
    match urdf {
        Some(u)
            if u.exists() && !(robot.is_dir() && canonical(&u).starts_with(canonical(&dir))) =>
        {
            vec![u]
        }
        _ => Vec::new(),
    }
}
