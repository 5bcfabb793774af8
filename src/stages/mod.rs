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
