//! The task presets as data: `presets/<task>.toml` at the repository root, embedded in the
//! binary (so a run never depends on the working directory) and decoded over the struct
//! defaults with the merge and decode the stage tables use (`core::value`). build.rs
//! hashes the embedded files into the code fingerprint of every stage that reaches the
//! file embedding them, so editing a preset changes those stages' keys.
//!
//! The Rust keeps the types and the range checks; the files keep the numbers, each with
//! its source beside it.

pub use crate::core::preset::Preset;

/// NFPO's URG task as unitree_rl_gym runs it (`EnvConfig::urg`, `Rewards::urg`,
/// `Noise::unitree_rl_gym`; `PpoConfig::urg` embeds the same file for its `[ppo]`).
pub const URG: Preset = Preset {
    file: "presets/urg.toml",
    text: include_str!("../../presets/urg.toml"),
};

/// HWC-LoCo's reward weights and Table 7 noise (`Rewards::hwcloco`, `Noise::table7`).
pub const HWCLOCO: Preset = Preset {
    file: "presets/hwcloco.toml",
    text: include_str!("../../presets/hwcloco.toml"),
};

/// The `[robots.<name>]` overlay of the URG preset for `robot`: H1's for robots whose name
/// starts with `h1`, G1's for every other (unitree_rl_gym has configs for both).
pub fn urg_robot(robot: &str) -> &'static str {
    if robot.starts_with("h1") {
        "robots.h1"
    } else {
        "robots.g1"
    }
}
