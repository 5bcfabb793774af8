//! Cancellation: a long computation polls a shared flag (set on Ctrl-C or SIGTERM) and
//! stops with [`Interrupted`], leaving its checkpoint for the next run.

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
