//! Stage outputs as typed artifacts: one reader and one writer per kind, so the stage that
//! writes an output and every place that reads it agree on its layout.
//!
//! | artifact         | written by       | layout                                                      |
//! |------------------|------------------|-------------------------------------------------------------|
//! | trained policy   | `train_policy`   | `policy/`, `actor.onnx`, `env.toml`, `discriminator/`, `curves.csv` |
//! | controller       | `train_selector` | `controller.json`, `selector/`, `goal_tracking/`, `recovery/` |
//! | uncertainty set  | `uncertainty_set`| `states.safetensors`, `perturbation.toml`, `stats.json`     |
//! | expert clips     | `retarget`       | `clips.json`, `clips.safetensors`                           |
//!
//! [`controller::load`] is the one loader of anything that acts: `rollout --controller`,
//! `evaluate`'s controllers and `uncertainty_set`'s policy all go through it.

pub mod controller;
pub mod expert_clips;
pub mod policy;
pub mod uncertainty_set;
