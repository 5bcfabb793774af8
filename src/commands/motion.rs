//! `hwcpipe motion ...`: human motion files.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde_json::json;

use super::workspace::print_json;

/// `hwcpipe motion inspect`: what a clip holds, from the real parse and forward kinematics.
pub fn motion_inspect(
    amc_path: &Path,
    asf_path: Option<&Path>,
    rate: f64,
    record: Option<&Path>,
    json: bool,
) -> Result<i32> {
    use crate::motion::{amc, asf, skeleton};
    if !(rate > 0.0 && rate.is_finite()) {
        bail!("--rate must be a positive frame rate");
    }
    let asf_path = match asf_path {
        Some(p) => p.to_path_buf(),
        None => {
            let stem = amc_path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let subject = stem.split('_').next().unwrap_or(stem);
            amc_path.with_file_name(format!("{subject}.asf"))
        }
    };
    let read = |p: &Path| {
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))
    };
    let skel_file = asf::parse(&asf_path.display().to_string(), &read(&asf_path)?)?;
    let motion = amc::parse(
        &amc_path.display().to_string(),
        &read(amc_path)?,
        &skel_file,
    )?;
    let sk = skeleton::Skeleton::new(&skel_file);
    let poses = sk.poses(&motion);
    let speed = skeleton::mean_root_speed(&poses, rate);
    let heights: Vec<f64> = poses
        .iter()
        .map(|p| {
            let zs = p.bone_end.iter().map(|e| e.z);
            zs.clone().fold(f64::MIN, f64::max) - zs.fold(f64::MAX, f64::min)
        })
        .collect();
    let mean_extent = heights.iter().sum::<f64>() / heights.len().max(1) as f64;
    let bones: Vec<serde_json::Value> = skel_file
        .bones
        .iter()
        .map(|b| {
            json!({
                "name": b.name,
                "parent": b.parent.map(|p| skel_file.bones[p].name.clone()).unwrap_or_else(|| "root".into()),
                "length_m": b.length * skel_file.length_to_m(),
                "dof": b.dofs.len(),
            })
        })
        .collect();
    let frames = motion.frames();
    let duration = frames as f64 / rate;
    if let Some(out) = record {
        use crate::record::{Recorder, scene};
        let mut rec = Recorder::create(out)?;
        let ch = rec.channel("/human/scene", scene::SCENE_UPDATE, &scene::scene_schema())?;
        for (f, p) in poses.iter().enumerate() {
            let t = (f as f64 / rate * 1e9) as u64;
            let arr = |q: &nalgebra::Point3<f64>| [q.x, q.y, q.z];
            let segs: Vec<([f64; 3], [f64; 3])> = p
                .bone_start
                .iter()
                .zip(&p.bone_end)
                .map(|(a, b)| (arr(a), arr(b)))
                .collect();
            let joints: Vec<[f64; 3]> = p.bone_end.iter().map(arr).collect();
            rec.write(
                ch,
                t,
                &scene::update(vec![scene::skeleton(
                    "human",
                    t,
                    &segs,
                    &joints,
                    (1.0, 0.5, 0.2),
                )]),
            )?;
        }
        rec.finish()?;
    }
    if json {
        print_json(&json!({
            "amc": amc_path, "asf": asf_path, "frames": frames, "rate_hz": rate,
            "duration_s": duration, "bones": bones, "mean_root_speed_mps": speed,
            "mean_vertical_extent_m": mean_extent,
        }))?;
    } else {
        println!("clip      {}", amc_path.display());
        println!("skeleton  {} ({} bones)", asf_path.display(), bones.len());
        println!("frames    {frames} at {rate} Hz = {duration:.2} s");
        println!("root      mean horizontal speed {speed:.2} m/s");
        println!("body      mean vertical extent {mean_extent:.2} m");
    }
    Ok(0)
}
