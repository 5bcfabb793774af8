//! The whole PPO training state on disk: weights as safetensors (names `p000`, `p001`, ...
//! in module order, f32, loadable from Python), the Adam moments as burn's record, and
//! everything else (iteration, learning rate, normalizers, the RNG position, NaN-guard
//! counters) as JSON. Restoring continues bit-identically.

use std::path::Path;

use anyhow::{Context, Result, bail};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::nn::values;
use super::normalizer::Normalizer;
use super::ppo::{Ppo, PpoConfig};

#[derive(Serialize, Deserialize)]
struct State {
    format: u32,
    config: PpoConfig,
    dims: [usize; 3],
    iteration: u64,
    learning_rate: f64,
    nan_trips_total: u64,
    obs_norm: Normalizer,
    critic_norm: Normalizer,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: u128,
    #[serde(default)]
    estimator_targets: Option<super::estimator::EstimatorTargets>,
}

struct Collect(Vec<(Vec<usize>, Vec<f32>)>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let shape = t.dims().to_vec();
        self.0.push((shape, values(t)));
    }
}

struct Restore {
    tensors: Vec<(Vec<usize>, Vec<f32>)>,
    next: usize,
    error: Option<String>,
}

impl ModuleMapper for Restore {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let k = self.next;
        self.next += 1;
        let Some((shape, data)) = self.tensors.get(k).cloned() else {
            self.error
                .get_or_insert_with(|| format!("the checkpoint has no tensor p{k:03}"));
            return param;
        };
        let error = &mut self.error;
        param.map(|old| {
            if old.dims().to_vec() != shape {
                error.get_or_insert_with(|| {
                    format!(
                        "tensor p{k:03} has shape {shape:?}, the model wants {:?}",
                        old.dims()
                    )
                });
                return old;
            }
            let grad = old.is_require_grad();
            let t = Tensor::<D>::from_data(TensorData::new(data, shape.clone()), &old.device());
            if grad { t.require_grad() } else { t }
        })
    }
}

/// Writes a module's float parameters as safetensors, named `p000`, `p001`, ... in
/// module order.
pub fn save_params<M: Module>(module: &M, path: &Path) -> Result<()> {
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> =
        c.0.iter()
            .enumerate()
            .map(|(i, (shape, v))| {
                (
                    format!("p{i:03}"),
                    shape.clone(),
                    v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                )
            })
            .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
        .iter()
        .map(|(n, s, b)| {
            Ok((
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)?,
            ))
        })
        .collect::<Result<_>>()?;
    safetensors::serialize_to_file(views, None, path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Loads parameters written by [`save_params`] into a module of the same architecture.
pub fn load_params<M: Module>(module: M, path: &Path) -> Result<M> {
    let raw = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let st = safetensors::SafeTensors::deserialize(&raw)
        .with_context(|| format!("{}: not safetensors", path.display()))?;
    let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    names.sort();
    let mut tensors = Vec::with_capacity(names.len());
    for n in &names {
        let t = st.tensor(n)?;
        let data: Vec<f32> = t
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        tensors.push((t.shape().to_vec(), data));
    }
    let mut r = Restore {
        tensors,
        next: 0,
        error: None,
    };
    let module = module.map(&mut r);
    if let Some(e) = r.error {
        bail!("{}: {e}", path.display());
    }
    if r.next != r.tensors.len() {
        bail!(
            "{}: {} tensors for a model of {}",
            path.display(),
            r.tensors.len(),
            r.next
        );
    }
    Ok(module)
}

/// Writes the training state into `dir` (created if needed).
pub fn save(ppo: &Ppo, dir: &Path) -> Result<()> {
    save_inner(ppo, dir, true)
}

/// The state without Adam's moments: everything acting and evaluating need, byte-stable
/// (burn's optimizer record orders its entries differently from process to process), so
/// it is what artifacts hold. Loading it gives a fresh optimizer.
pub fn save_policy(ppo: &Ppo, dir: &Path) -> Result<()> {
    save_inner(ppo, dir, false)
}

fn save_inner(ppo: &Ppo, dir: &Path, optimizer: bool) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    save_params(&ppo.model, &dir.join("weights.safetensors"))?;
    if optimizer {
        ppo.optim_save(&dir.join("optimizer.bpk"))?;
    }
    let state = State {
        format: 1,
        config: ppo.cfg.clone(),
        dims: [ppo.obs_norm.dim(), ppo.critic_norm.dim(), ppo.act_dim],
        iteration: ppo.iteration,
        learning_rate: ppo.lr,
        nan_trips_total: ppo.nan_trips_total,
        obs_norm: ppo.obs_norm.clone(),
        critic_norm: ppo.critic_norm.clone(),
        rng_seed: ppo.rng.get_seed(),
        rng_stream: ppo.rng.get_stream(),
        rng_word_pos: ppo.rng.get_word_pos(),
        estimator_targets: ppo.estimator_targets.clone(),
    };
    crate::core::files::write(
        dir.join("state.json"),
        serde_json::to_string_pretty(&state)?,
    )?;
    Ok(())
}

/// Restores a state written by `save` (or `save_policy`, with a fresh optimizer).
pub fn load(dir: &Path) -> Result<Ppo> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let state: State = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a training state", path.display()))?;
    if state.format != 1 {
        bail!(
            "{}: unknown checkpoint format {}",
            path.display(),
            state.format
        );
    }
    let [obs, cobs, act] = state.dims;
    let mut ppo = Ppo::with_targets(state.config, obs, cobs, act, state.estimator_targets, 0)?;
    ppo.model = load_params(ppo.model.clone(), &dir.join("weights.safetensors"))?;
    let opt = dir.join("optimizer.bpk");
    if opt.is_file() {
        ppo.optim_load(&opt)?;
    }
    ppo.iteration = state.iteration;
    ppo.lr = state.learning_rate;
    ppo.nan_trips_total = state.nan_trips_total;
    ppo.obs_norm = state.obs_norm;
    ppo.critic_norm = state.critic_norm;
    ppo.rng = super::nn::rng_at(state.rng_seed, state.rng_stream, state.rng_word_pos);
    Ok(ppo)
}
