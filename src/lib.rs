//! hwcpipe: declarative, cached, resumable pipelines for training robust humanoid
//! locomotion controllers (HWC-LoCo, NFPO).
//!
//! The layout follows the data: [`pipeline`] (config, DAG, store, scheduler) runs
//! [`stages`], which call the science modules and write artifacts.

pub mod artifacts;
pub mod bench;
pub mod commands;
pub mod core;
pub mod env;
pub mod eval;
pub mod learn;
pub mod motion;
pub mod numerics;
pub mod pipeline;
pub mod record;
pub mod report;
pub mod robot;
pub mod sim;
pub mod stages;
pub mod train;
