//! `hwcpipe rollout`: a controller on many envs.

use anyhow::Result;

use super::{Workspace, print_json};

/// `hwcpipe rollout`: a controller on many envs.
pub fn rollout(
    ws: &Workspace,
    robot: &str,
    controller: &str,
    opts: &crate::eval::rollout::RolloutOptions,
    json: bool,
) -> Result<i32> {
    let robot = crate::robot::spec::load(&ws.root, robot)?;
    let agent = crate::artifacts::controller::load(controller, None)?;
    let t = std::time::Instant::now();
    let r = crate::eval::rollout::rollout(&robot, agent, opts)?;
    let secs = t.elapsed().as_secs_f64();
    if json {
        print_json(&r)?;
        return Ok(0);
    }
    println!(
        "robot {} on {} · {} envs · {} control steps ({} physics steps) in {secs:.1} s",
        robot.name, r.terrain, r.envs, r.control_steps, r.physics_steps
    );
    println!("fell        {:.1} % of envs", 100.0 * r.fell_fraction);
    println!(
        "base height min {:.3}  mean {:.3}  max {:.3} m",
        r.base_height_min, r.base_height_mean, r.base_height_max
    );
    println!("mean speed  {:.3} m/s", r.mean_speed_mps);
    println!(
        "ZMP phi     mean {:.3}  max {:.3} m (while standing)",
        r.zmp_phi_mean, r.zmp_phi_max
    );
    println!(
        "foot force  {:.2} x body weight (mean)",
        r.foot_force_over_weight
    );
    if r.nan_resets > 0 {
        println!("NaN resets  {}", r.nan_resets);
    }
    println!("state hash  {}", r.state_hash);
    Ok(0)
}
