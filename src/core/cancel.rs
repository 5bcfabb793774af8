//! Cancellation: a long computation polls a shared flag (set on Ctrl-C or SIGTERM) and
//! stops with [`Interrupted`], leaving its checkpoint for the next run.

use std::sync::atomic::{AtomicBool, Ordering};

/// The process's cancellation flag: the first Ctrl-C or SIGTERM of `hwcpipe run` sets it.
/// Stages get it through their context; work outside a stage that can take long (hashing
/// a large input) polls it here.
pub static CANCEL: AtomicBool = AtomicBool::new(false);

/// Whether this process has been asked to stop.
pub fn requested() -> bool {
    CANCEL.load(Ordering::SeqCst)
}

/// Returned by a stage that stopped early because the run was interrupted; its checkpoint
/// directory is kept for the next run.
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted")
    }
}

impl std::error::Error for Interrupted {}
