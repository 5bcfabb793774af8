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
