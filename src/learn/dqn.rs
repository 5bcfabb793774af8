//! Double DQN for the high-level selector (HWC-LoCo Algorithm 1, Table 4 defaults, the
//! Table 5 network): epsilon-greedy acting, a replay buffer, the online network choosing
//! a' and the target network valuing it, MSE loss, grad-norm clipping, periodic target
//! sync, and the switch penalty hook.

use anyhow::{Context, Result};
use burn::module::Module;
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::nn::{linear, matrix, train_device, uniform, values, vector};

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DqnConfig {
    pub batch_size: usize,
    pub learning_rate: f64,
    pub gamma: f64,
    pub max_grad_norm: f64,
    pub replay_capacity: usize,
    /// Subtracted from the reward when the action differs from the previous one.
    pub switch_penalty: f64,
    /// Gradient updates between target-network syncs.
    pub target_update: u64,
    pub epsilon: f64,
    pub epsilon_min: f64,
    /// Applied once per episode.
    pub epsilon_decay: f64,
    pub actions: usize,
}

impl DqnConfig {
    /// Settings out of range, as (key, message); the stage locates them in the file.
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        if self.batch_size == 0 || self.replay_capacity == 0 || self.target_update == 0 {
            for (key, zero) in [
                ("batch_size", self.batch_size == 0),
                ("replay_capacity", self.replay_capacity == 0),
                ("target_update", self.target_update == 0),
            ] {
                if zero {
                    out.push((key, "must be at least 1".to_string()));
                }
            }
        }
        if self.actions < 2 {
            out.push(("actions", "a selector chooses among at least 2".to_string()));
        }
        for (key, ok, msg) in [
            (
                "learning_rate",
                positive(self.learning_rate),
                "must be a positive number",
            ),
            (
                "max_grad_norm",
                positive(self.max_grad_norm),
                "must be a positive number",
            ),
            ("gamma", unit(self.gamma), "a discount lies in [0, 1]"),
            (
                "epsilon",
                unit(self.epsilon),
                "a probability lies in [0, 1]",
            ),
            (
                "epsilon_min",
                unit(self.epsilon_min),
                "a probability lies in [0, 1]",
            ),
            (
                "epsilon_decay",
                unit(self.epsilon_decay),
                "a decay factor lies in [0, 1]",
            ),
            (
                "switch_penalty",
                self.switch_penalty.is_finite() && self.switch_penalty >= 0.0,
                "must be a number >= 0",
            ),
        ] {
            if !ok {
                out.push((key, msg.to_string()));
            }
        }
        out
    }
}

impl Default for DqnConfig {
    /// HWC-LoCo Table 4.
    fn default() -> Self {
        DqnConfig {
            batch_size: 128,
            learning_rate: 1e-4,
            gamma: 0.99,
            max_grad_norm: 1.0,
            replay_capacity: 2_000_000,
            switch_penalty: 0.001,
            target_update: 50,
            epsilon: 0.1,
            epsilon_min: 0.001,
            epsilon_decay: 0.999,
            actions: 2,
        }
    }
}

/// Table 5: [in, 256], ReLU, (dropout), [256, 128], [128, 64], ReLU, [64, out].
/// Dropout's rate is not given; it is left out (rate 0) so Q-values are deterministic.
#[derive(Module, Debug)]
pub struct QNet {
    pub l1: Linear,
    pub l2: Linear,
    pub l3: Linear,
    pub l4: Linear,
}

impl QNet {
    pub fn new(input: usize, output: usize, rng: &mut ChaCha8Rng, device: &Device) -> QNet {
        QNet {
            l1: linear(rng, input, 256, 1.0, device),
            l2: linear(rng, 256, 128, 1.0, device),
            l3: linear(rng, 128, 64, 1.0, device),
            l4: linear(rng, 64, output, 1.0, device),
        }
    }

    /// ReLU after each hidden layer, as the official SelectorNetwork.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let x = relu(self.l1.forward(x));
        let x = relu(self.l2.forward(x));
        let x = relu(self.l3.forward(x));
        self.l4.forward(x)
    }

    /// The layers in order (for the ONNX export).
    pub fn layers(&self) -> [&Linear; 4] {
        [&self.l1, &self.l2, &self.l3, &self.l4]
    }
}

struct Transition {
    s: Vec<f32>,
    a: usize,
    r: f32,
    s2: Vec<f32>,
    done: bool,
}

pub struct Dqn {
    pub cfg: DqnConfig,
    pub online: QNet,
    target: QNet,
    optim: ModuleOptimizer,
    device: Device,
    replay: Vec<Transition>,
    next_slot: usize,
    pub rng: ChaCha8Rng,
    pub epsilon: f64,
    pub updates: u64,
    obs_dim: usize,
}

impl Dqn {
    pub fn new(cfg: DqnConfig, obs_dim: usize, seed: u64) -> Dqn {
        let device = train_device();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let online =
            QNet::new(obs_dim, cfg.actions, &mut rng, &device).map(&mut super::nn::RenumberIds(0));
        Dqn {
            target: online.clone(),
            online,
            optim: AdamConfig::new().with_epsilon(1e-8).init(),
            device,
            replay: Vec::new(),
            next_slot: 0,
            rng,
            epsilon: cfg.epsilon,
            updates: 0,
            obs_dim,
            cfg,
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Writes the online network and the settings (what acting needs) into `dir`.
    pub fn save(&self, dir: &std::path::Path) -> Result<()> {
        std::fs::create_dir_all(dir)?;
        super::checkpoint::save_params(&self.online, &dir.join("weights.safetensors"))?;
        let state = serde_json::json!({
            "format": 1, "config": self.cfg, "obs_dim": self.obs_dim,
            "updates": self.updates, "epsilon": self.epsilon,
        });
        crate::core::files::write(
            dir.join("state.json"),
            serde_json::to_string_pretty(&state)?,
        )?;
        Ok(())
    }

    /// A selector written by `save`, for acting (its replay is not kept).
    pub fn load(dir: &std::path::Path) -> Result<Dqn> {
        #[derive(Deserialize)]
        struct State {
            format: u32,
            config: DqnConfig,
            obs_dim: usize,
        }
        let path = dir.join("state.json");
        let text = std::fs::read_to_string(&path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let st: State = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: not a selector state: {e}", path.display()))?;
        anyhow::ensure!(st.format == 1, "{}: unknown format", path.display());
        let mut d = Dqn::new(st.config, st.obs_dim, 0);
        d.online =
            super::checkpoint::load_params(d.online.clone(), &dir.join("weights.safetensors"))?;
        d.target = d.online.clone();
        Ok(d)
    }

    /// The whole training state (both networks, Adam's moments, the replay buffer, the
    /// RNG, epsilon, the update count) for an exact resume.
    pub fn save_training(&self, dir: &std::path::Path) -> Result<()> {
        self.save(dir)?;
        super::checkpoint::save_params(&self.target, &dir.join("target.safetensors"))?;
        self.optim
            .save(dir.join("optimizer.bpk"))
            .map_err(|e| anyhow::anyhow!("cannot write the selector's optimizer: {e:?}"))?;
        let n = self.replay.len();
        let d = self.obs_dim;
        let mut cols: [Vec<f32>; 5] = Default::default();
        for t in &self.replay {
            cols[0].extend_from_slice(&t.s);
            cols[1].extend_from_slice(&t.s2);
            cols[2].push(t.a as f32);
            cols[3].push(t.r);
            cols[4].push(if t.done { 1.0 } else { 0.0 });
        }
        let bytes: Vec<Vec<u8>> = cols
            .iter()
            .map(|c| c.iter().flat_map(|x| x.to_le_bytes()).collect())
            .collect();
        let shapes = [vec![n, d], vec![n, d], vec![n], vec![n], vec![n]];
        let names = ["s", "s2", "a", "r", "done"];
        let views = names
            .iter()
            .zip(&shapes)
            .zip(&bytes)
            .map(|((name, shape), b)| {
                Ok((
                    name.to_string(),
                    safetensors::tensor::TensorView::new(
                        safetensors::Dtype::F32,
                        shape.clone(),
                        b,
                    )?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let replay = dir.join("replay.safetensors");
        safetensors::serialize_to_file(views, None, &replay)
            .with_context(|| format!("cannot write {}", replay.display()))?;
        let state = serde_json::json!({
            "next_slot": self.next_slot,
            "rng_seed": self.rng.get_seed(),
            "rng_stream": self.rng.get_stream(),
            "rng_word_pos": self.rng.get_word_pos(),
        });
        crate::core::files::write(dir.join("training.json"), serde_json::to_string(&state)?)?;
        Ok(())
    }

    /// Restores what `save_training` wrote.
    pub fn load_training(dir: &std::path::Path) -> Result<Dqn> {
        #[derive(Deserialize)]
        struct State {
            updates: u64,
            epsilon: f64,
        }
        #[derive(Deserialize)]
        struct Training {
            next_slot: usize,
            rng_seed: [u8; 32],
            rng_stream: u64,
            rng_word_pos: u128,
        }
        let read = |name: &str| -> Result<String> {
            let p = dir.join(name);
            std::fs::read_to_string(&p)
                .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", p.display()))
        };
        let mut d = Dqn::load(dir)?;
        let st: State = serde_json::from_str(&read("state.json")?)?;
        let tr: Training = serde_json::from_str(&read("training.json")?)?;
        d.updates = st.updates;
        d.epsilon = st.epsilon;
        d.target =
            super::checkpoint::load_params(d.target.clone(), &dir.join("target.safetensors"))?;
        d.optim = AdamConfig::new()
            .with_epsilon(1e-8)
            .init()
            .load(dir.join("optimizer.bpk"))
            .map_err(|e| anyhow::anyhow!("cannot read the selector's optimizer: {e:?}"))?;
        let path = dir.join("replay.safetensors");
        let raw = std::fs::read(&path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let tensors = safetensors::SafeTensors::deserialize(&raw)
            .map_err(|e| anyhow::anyhow!("{}: not safetensors: {e}", path.display()))?;
        let col = |name: &str| -> Result<Vec<f32>> {
            Ok(tensors
                .tensor(name)?
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect())
        };
        let (s, s2, a, r, done) = (col("s")?, col("s2")?, col("a")?, col("r")?, col("done")?);
        let dim = d.obs_dim;
        anyhow::ensure!(
            s.len() == a.len() * dim
                && s2.len() == s.len()
                && r.len() == a.len()
                && done.len() == a.len(),
            "{}: replay columns of mismatched sizes",
            path.display()
        );
        anyhow::ensure!(
            a.iter().all(|&x| x >= 0.0 && (x as usize) < d.cfg.actions),
            "{}: an action outside the selector's {} options",
            path.display(),
            d.cfg.actions
        );
        d.replay = (0..a.len())
            .map(|i| Transition {
                s: s[i * dim..(i + 1) * dim].to_vec(),
                a: a[i] as usize,
                r: r[i],
                s2: s2[i * dim..(i + 1) * dim].to_vec(),
                done: done[i] != 0.0,
            })
            .collect();
        // `push` overwrites replay[next_slot] once the buffer is full.
        anyhow::ensure!(
            tr.next_slot < d.replay.len().max(1),
            "{}: next replay slot {} outside a buffer of {}",
            dir.join("training.json").display(),
            tr.next_slot,
            d.replay.len()
        );
        d.next_slot = tr.next_slot;
        d.rng = super::nn::rng_at(tr.rng_seed, tr.rng_stream, tr.rng_word_pos);
        Ok(d)
    }

    /// Q-values for a batch of observations (`[n x obs_dim]` -> `[n x actions]`).
    pub fn q_values(&self, obs: &[f32]) -> Vec<f32> {
        let n = obs.len() / self.obs_dim.max(1);
        values(
            self.online
                .valid()
                .forward(matrix(obs.to_vec(), n, self.obs_dim, &self.device)),
        )
    }

    fn argmax(q: &[f32]) -> usize {
        let mut best = 0;
        for (i, v) in q.iter().enumerate() {
            if *v > q[best] {
                best = i;
            }
        }
        best
    }

    /// Epsilon-greedy actions (greedy when `explore` is false).
    pub fn select(&mut self, obs: &[f32], explore: bool) -> Vec<usize> {
        let q = self.q_values(obs);
        let k = self.cfg.actions;
        q.chunks(k)
            .map(|row| {
                if explore && uniform(&mut self.rng) < self.epsilon {
                    (self.rng.next_u64() % k as u64) as usize
                } else {
                    Self::argmax(row)
                }
            })
            .collect()
    }

    /// Stores a transition; `previous` is the action before `a` (the switch penalty).
    pub fn push(
        &mut self,
        s: &[f32],
        a: usize,
        r: f64,
        previous: Option<usize>,
        s2: &[f32],
        done: bool,
    ) {
        let penalty = if previous.is_some_and(|p| p != a) {
            self.cfg.switch_penalty
        } else {
            0.0
        };
        let t = Transition {
            s: s.to_vec(),
            a,
            r: (r - penalty) as f32,
            s2: s2.to_vec(),
            done,
        };
        if self.replay.len() < self.cfg.replay_capacity.max(1) {
            self.replay.push(t);
        } else {
            self.replay[self.next_slot] = t;
            self.next_slot = (self.next_slot + 1) % self.replay.len();
        }
    }

    pub fn end_episode(&mut self) {
        self.epsilon = (self.epsilon * self.cfg.epsilon_decay).max(self.cfg.epsilon_min);
    }

    /// One gradient step on a sampled batch; None until the buffer holds a batch.
    pub fn learn(&mut self) -> Result<Option<f64>> {
        let b = self.cfg.batch_size;
        if self.replay.len() < b {
            return Ok(None);
        }
        let (d, k) = (self.obs_dim, self.cfg.actions);
        let idx: Vec<usize> = (0..b)
            .map(|_| (self.rng.next_u64() % self.replay.len() as u64) as usize)
            .collect();
        let mut s = Vec::with_capacity(b * d);
        let mut s2 = Vec::with_capacity(b * d);
        for &i in &idx {
            s.extend_from_slice(&self.replay[i].s);
            s2.extend_from_slice(&self.replay[i].s2);
        }
        // Double DQN: the online network picks a', the target network values it.
        let q_next_online = self.q_values(&s2);
        let q_next_target = values(self.target.valid().forward(matrix(s2, b, d, &self.device)));
        let mut y = Vec::with_capacity(b);
        let mut onehot = vec![0.0f32; b * k];
        for (j, &i) in idx.iter().enumerate() {
            let t = &self.replay[i];
            let a2 = Self::argmax(&q_next_online[j * k..(j + 1) * k]);
            let next = if t.done {
                0.0
            } else {
                q_next_target[j * k + a2] as f64
            };
            y.push((t.r as f64 + self.cfg.gamma * next) as f32);
            onehot[j * k + t.a] = 1.0;
        }
        let q = self.online.forward(matrix(s, b, d, &self.device));
        let q_sa = (q * matrix(onehot, b, k, &self.device))
            .sum_dim(1)
            .squeeze_dim::<1>(1);
        let loss = (q_sa - vector(y, &self.device)).square().mean();
        let loss_v = values(loss.clone().without_autodiff())[0] as f64;
        if !loss_v.is_finite() {
            anyhow::bail!(
                "the selector's loss is not finite at update {}",
                self.updates
            );
        }
        let mut grads = GradientsParams::from_grads(loss.backward(), &self.online);
        super::nn::clip_grad_norm(&self.online, &mut grads, self.cfg.max_grad_norm);
        let online = self.online.clone();
        self.online = self.optim.step(self.cfg.learning_rate, online, grads);
        self.updates += 1;
        if self.updates.is_multiple_of(self.cfg.target_update.max(1)) {
            self.target = self.online.clone();
        }
        Ok(Some(loss_v))
    }
}
