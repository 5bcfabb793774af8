//! The bottom layer, used by every other and using none: located-TOML loading and its
//! diagnostics, seed derivation, cancellation, file writes that name their path, signed
//! permutations.

pub mod cancel;
pub mod diag;
pub mod files;
pub mod permutation;
pub mod preset;
pub mod seed;
pub mod value;
