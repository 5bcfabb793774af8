//! ONNX export: the exported actors give the Rust actions in tract (a Rust ONNX runtime,
//! so this always runs) and in onnxruntime (Python), which a plain `cargo test` skips with a
//! message where it is not installed and CI requires (`HWCPIPE_REQUIRE_ONNXRUNTIME=1`).

mod common;

use hwcpipe::learn::estimator::{EstimatorConfig, EstimatorTargets};
use hwcpipe::learn::policy::{PolicySpec, ScaleBound};
use hwcpipe::learn::ppo::{HistorySpec, Ppo, PpoConfig};
use tract_onnx::prelude::*;

fn tract_actions(model: &std::path::Path, obs: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    tract_run(model, &[(obs, rows, cols)])
}

/// The model's first output, flattened, for its inputs in order (each [rows, cols]).
fn tract_run(model: &std::path::Path, inputs: &[(&[f32], usize, usize)]) -> Vec<f32> {
    let run = || -> TractResult<Vec<f32>> {
        let mut m = tract_onnx::onnx().model_for_path(model)?;
        for (i, (_, rows, cols)) in inputs.iter().enumerate() {
            m = m.with_input_fact(i, f32::fact([*rows, *cols]).into())?;
        }
        let plan = m.into_optimized()?.into_runnable()?;
        let mut values = tvec!();
        for (data, rows, cols) in inputs {
            let t: Tensor =
                tract_ndarray::Array2::from_shape_vec((*rows, *cols), data.to_vec())?.into();
            values.push(t.into());
        }
        let out = plan.run(values)?;
        Ok(out[0]
            .to_plain_array_view::<f32>()?
            .iter()
            .copied()
            .collect())
    };
    run().unwrap_or_else(|e| panic!("tract cannot run {}: {e:?}", model.display()))
}

/// None where onnxruntime is not installed (and not required).
fn onnxruntime_actions(
    model: &std::path::Path,
    obs: &[f32],
    rows: usize,
    cols: usize,
) -> Option<Vec<f32>> {
    let script = r#"
import json, sys
import numpy as np
import onnxruntime as ort
obs = np.array(json.loads(sys.argv[2]), dtype=np.float32).reshape(int(sys.argv[3]), int(sys.argv[4]))
s = ort.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"])
print(json.dumps(s.run(["action"], {"obs": obs})[0].reshape(-1).tolist()))
"#;
    if !common::python_has("onnxruntime", "HWCPIPE_REQUIRE_ONNXRUNTIME") {
        return None;
    }
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(model)
        .arg(serde_json::to_string(obs).expect("json"))
        .arg(rows.to_string())
        .arg(cols.to_string())
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "onnxruntime failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).expect("actions"))
}

fn assert_close(name: &str, runtime: &str, rust: &[f32], other: &[f32]) {
    assert_eq!(rust.len(), other.len(), "{name} in {runtime}");
    for (a, b) in rust.iter().zip(other) {
        assert!(
            (a - b).abs() < 1e-4 * (1.0 + a.abs()),
            "{name} in {runtime}: {rust:?} vs {other:?}"
        );
    }
}

#[test]
fn exported_actors_give_the_rust_actions_in_tract_and_onnxruntime() {
    let dir = tempfile::tempdir().expect("tmp");
    let specs = [
        (
            "gaussian",
            PolicySpec::Gaussian {
                hidden: vec![32, 16],
                init_std: 1.0,
            },
        ),
        (
            "flow",
            PolicySpec::Flow {
                layers: 4,
                hidden: vec![16],
                scale_limit: 0.5,
                scale_bound: ScaleBound::Tanh,
            },
        ),
        (
            "flow_clip",
            PolicySpec::Flow {
                layers: 2,
                hidden: vec![8],
                scale_limit: 0.5,
                scale_bound: ScaleBound::Clip,
            },
        ),
    ];
    // (name, policy, A.5 history encoder, 4.3 estimator)
    let cases = specs
        .iter()
        .cloned()
        .map(|(n, s)| (n.to_string(), s, false, false))
        .chain([
            (
                "gaussian_history".to_string(),
                specs[0].1.clone(),
                true,
                false,
            ),
            ("flow_history".to_string(), specs[1].1.clone(), true, false),
            (
                "gaussian_estimator".to_string(),
                specs[0].1.clone(),
                false,
                true,
            ),
            (
                "flow_history_estimator".to_string(),
                specs[1].1.clone(),
                true,
                true,
            ),
        ])
        .collect::<Vec<_>>();
    for (name, spec, history, estimator) in cases {
        // 7 values per frame; with the A.5 encoder or the estimator the input is 3 frames.
        let frames = if history || estimator { 3 } else { 1 };
        let (od, ad, rows) = (7 * frames, 3, 5);
        let mut ppo = Ppo::with_targets(
            PpoConfig {
                policy: spec,
                critic_hidden: vec![8],
                history: history.then(|| HistorySpec {
                    frames: 3,
                    encoder: vec![16, 8],
                    merger: vec![12],
                }),
                estimator: estimator.then(|| EstimatorConfig {
                    hidden: vec![16],
                    latent: 4,
                    fourier_bands: 3,
                    ..EstimatorConfig::default()
                }),
                ..PpoConfig::default()
            },
            od,
            od,
            ad,
            estimator.then(|| EstimatorTargets {
                columns: vec![0, 1, 2, 4, 5],
                encoded_from: 3,
                frame: 7,
            }),
            1,
        )
        .expect("ppo");
        // Non-trivial normalizer statistics and weights away from their initial values.
        let obs: Vec<f32> = (0..rows * od)
            .map(|i| ((i * 7919 % 97) as f32 - 48.0) / 10.0)
            .collect();
        ppo.obs_norm.update(&obs);
        let path = dir.path().join(format!("{name}.onnx"));
        hwcpipe::learn::onnx::export_actor(&ppo, &path).expect("export");
        let rust = ppo.act_deterministic(&obs);
        assert_close(&name, "tract", &rust, &tract_actions(&path, &obs, rows, od));
        match onnxruntime_actions(&path, &obs, rows, od) {
            Some(ort) => assert_close(&name, "onnxruntime", &rust, &ort),
            None => eprintln!("{name}: onnxruntime check skipped (pip install onnxruntime)"),
        }
    }
}

#[test]
fn the_exported_selector_gives_the_rust_q_values() {
    use hwcpipe::learn::dqn::{Dqn, DqnConfig};
    use hwcpipe::train::selector::{selector_dim, selector_obs};
    let (od, rows) = (7, 4);
    let mut goal = Ppo::new(
        PpoConfig {
            critic_hidden: vec![8],
            ..PpoConfig::default()
        },
        od,
        od,
        3,
        1,
    )
    .expect("ppo");
    let obs: Vec<f32> = (0..rows * od)
        .map(|i| ((i * 7919 % 97) as f32 - 48.0) / 10.0)
        .collect();
    goal.obs_norm.update(&obs);
    let dqn = Dqn::new(
        DqnConfig {
            actions: 2,
            ..DqnConfig::default()
        },
        selector_dim(od),
        3,
    );
    let previous = [None, Some(0), Some(1), Some(1)];
    let rust = dqn.q_values(&selector_obs(&goal, &obs, &previous));
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("selector.onnx");
    hwcpipe::learn::onnx::export_selector(&dqn, &goal, &path).expect("export");
    let prev: Vec<f32> = previous
        .iter()
        .map(|p| p.map_or(-1.0, |c| c as f32))
        .collect();
    // The raw observation and the previous choice in, the normalizer folded in.
    let q = tract_run(&path, &[(&obs, rows, od), (&prev, rows, 1)]);
    assert_close("selector", "tract", &rust, &q);
}
