//! Builders for `foxglove.SceneUpdate` messages (JSON encoding): skeletons as line lists
//! and spheres in the `world` frame.

use nalgebra::{Isometry3, Point3};
use serde_json::{Value, json};

use crate::robot::model::KinematicModel;

/// A line segment from one point to another.
pub type Segment = ([f64; 3], [f64; 3]);

/// A robot drawn as a skeleton: one segment from each joint's parent link to its child.
pub fn link_segments(model: &KinematicModel, poses: &[Isometry3<f64>]) -> Vec<Segment> {
    let p3 = |p: Point3<f64>| [p.x, p.y, p.z];
    model
        .joints
        .iter()
        .map(|j| {
            (
                p3(poses[j.parent] * Point3::origin()),
                p3(poses[j.child] * Point3::origin()),
            )
        })
        .collect()
}

pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";

/// The JSON schema registered with the scene channel (Foxglove keys on the name).
pub fn scene_schema() -> Value {
    json!({"title": SCENE_UPDATE, "type": "object", "properties": {
        "deletions": {"type": "array"}, "entities": {"type": "array"}}})
}

pub fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

pub fn color(r: f64, g: f64, b: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": 1.0})
}

fn point(p: &[f64; 3]) -> Value {
    json!({"x": p[0], "y": p[1], "z": p[2]})
}

fn identity_pose() -> Value {
    json!({"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

/// One entity: segments drawn as a line list and joints as spheres.
pub fn skeleton(
    id: &str,
    time_ns: u64,
    segments: &[([f64; 3], [f64; 3])],
    joints: &[[f64; 3]],
    rgb: (f64, f64, f64),
) -> Value {
    let c = color(rgb.0, rgb.1, rgb.2);
    let points: Vec<Value> = segments
        .iter()
        .flat_map(|(a, b)| [point(a), point(b)])
        .collect();
    let spheres: Vec<Value> = joints
        .iter()
        .map(|p| {
            json!({"pose": {"position": point(p), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                   "size": {"x": 0.05, "y": 0.05, "z": 0.05}, "color": c})
        })
        .collect();
    json!({
        "timestamp": time(time_ns), "frame_id": "world", "id": id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [],
        "lines": [{"type": 2, "pose": identity_pose(), "thickness": 0.02, "scale_invariant": false,
                   "points": points, "color": c, "colors": [], "indices": []}],
        "triangles": [], "texts": [], "models": [],
    })
}

pub fn update(entities: Vec<Value>) -> Value {
    json!({"deletions": [], "entities": entities})
}

/// A patch of terrain as a triangle list, `half` metres around `centre` (x, y), sampled
/// every `step` metres from `height`.
pub fn terrain_patch(
    id: &str,
    centre: (f64, f64),
    half: f64,
    step: f64,
    height: impl Fn(f64, f64) -> f64,
) -> Value {
    let n = (2.0 * half / step).round().max(1.0) as usize;
    let at = |i: usize, j: usize| {
        let (x, y) = (
            centre.0 - half + i as f64 * step,
            centre.1 - half + j as f64 * step,
        );
        point(&[x, y, height(x, y)])
    };
    let mut points = Vec::with_capacity(n * n * 6);
    for j in 0..n {
        for i in 0..n {
            points.extend([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            points.extend([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    json!({
        "timestamp": time(0), "frame_id": "world", "id": id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [{"pose": identity_pose(), "points": points,
                       "color": {"r": 0.55, "g": 0.55, "b": 0.5, "a": 1.0}, "colors": [], "indices": []}],
        "texts": [], "models": [],
    })
}

pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";

pub fn frame_transforms_schema() -> Value {
    json!({"title": FRAME_TRANSFORMS, "type": "object", "properties": {"transforms": {"type": "array"}}})
}

/// `world -> child` as a `foxglove.FrameTransforms` message.
pub fn transform(time_ns: u64, child: &str, pose: &Isometry3<f64>) -> Value {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    json!({"transforms": [{
        "timestamp": time(time_ns), "parent_frame_id": "world", "child_frame_id": child,
        "translation": {"x": t.x, "y": t.y, "z": t.z},
        "rotation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
    }]})
}
