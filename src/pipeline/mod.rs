//! The pipeline engine: config -> DAG -> keys -> scheduler -> store and lock files.

pub mod config;
pub mod expand;
pub mod fragments;
pub mod graph;
pub mod hash;
pub mod lock;
pub mod plan;
pub mod resources;
pub mod run;
pub mod schema;
pub mod slurm;
pub mod stage;
pub mod store;
pub mod validate;
