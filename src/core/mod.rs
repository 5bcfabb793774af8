//! The bottom layer, used by every other and using none: located-TOML loading and its
//! diagnostics, seed derivation, cancellation.

pub mod cancel;
pub mod diag;
pub mod seed;
pub mod value;
