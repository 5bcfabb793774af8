//! Stage kinds. Each file translates a kind's parameters into calls of the science
//! modules (or, for `command`, of the user's own program) and writes the outputs.

pub mod command;
pub mod evaluate;
pub mod fetch_motions;
pub mod report;
pub mod retarget;
pub mod train_policy;
pub mod train_selector;
pub mod uncertainty_set;

use std::path::{Path, PathBuf};

use crate::pipeline::stage::{InputKind, NamedInput, Registered, Registry, StageKind};

// STAGE_CODE: per kind file, the fingerprint of the code it reaches; SOURCE_IMPORTS: the
// import graph of every source file (build.rs).
include!(concat!(env!("OUT_DIR"), "/stage_code.rs"));

/// Every stage kind this build knows; adding a kind is its file (`<kind>.rs`, named as the
/// kind) and one line here.
pub fn registry() -> Registry {
    let kinds: Vec<Box<dyn StageKind>> = vec![
        Box::new(command::CommandKind),
        Box::new(fetch_motions::FetchMotionsKind),
        Box::new(retarget::RetargetKind),
        Box::new(train_policy::TrainPolicyKind),
        Box::new(train_selector::TrainSelectorKind),
        Box::new(uncertainty_set::UncertaintySetKind),
        Box::new(report::ReportKind),
        Box::new(evaluate::EvaluateKind),
    ];
    Registry(
        kinds
            .into_iter()
            .map(|kind| {
                let (code, files) = STAGE_CODE
                    .iter()
                    .find(|(name, _, _)| *name == kind.name())
                    .map_or(("", &[][..]), |(_, code, files)| (*code, *files));
                Registered { kind, code, files }
            })
            .collect(),
    )
}

fn no_companions(_: &Path) -> Vec<PathBuf> {
    Vec::new()
}

/// A robot: `robots/<name>/` (the whole directory, and its URDF when kept elsewhere).
pub const ROBOT: InputKind = InputKind::Named(&NamedInput {
    what: "robot",
    folder: "robots",
    suffix: "",
    companions: crate::robot::spec::urdf_companions,
});

/// A terrain: `terrains/<name>.toml`.
pub const TERRAIN: InputKind = InputKind::Named(&NamedInput {
    what: "terrain",
    folder: "terrains",
    suffix: ".toml",
    companions: no_companions,
});

/// A motion set: `motions/<name>.toml`.
pub const MOTION_SET: InputKind = InputKind::Named(&NamedInput {
    what: "motion set",
    folder: "motions",
    suffix: ".toml",
    companions: no_companions,
});

/// The `robot` and `terrain` inputs of a simulating stage, the terrain built from the
/// stage's seed.
pub fn robot_and_terrain(
    ctx: &crate::pipeline::stage::StageCtx<'_>,
) -> anyhow::Result<(crate::robot::spec::Robot, crate::sim::terrain::Terrain)> {
    let robot = crate::robot::spec::load_robot_input(ctx.input("robot")?)?;
    let file = crate::sim::terrain::load_file(ctx.input("terrain")?)?;
    let seed = crate::core::seed::derive_seed(ctx.seed, "terrain");
    Ok((robot, crate::sim::terrain::Terrain::build(&file, seed)?))
}
