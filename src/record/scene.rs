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
