//! Seed derivation: every random stream in a run is seeded from the pipeline seed and a
//! name, so adding a stream never shifts another's numbers.

/// The seed named `stage` under `pipeline_seed` (a stage id, or a stream inside a stage).
pub fn derive_seed(pipeline_seed: u64, stage: &str) -> u64 {
    let mut h = blake3::Hasher::new();
    h.update(b"hwcpipe-seed-v1\0");
    h.update(&pipeline_seed.to_le_bytes());
    h.update(stage.as_bytes());
    let bytes = h.finalize();
    let mut first = [0u8; 8];
    first.copy_from_slice(&bytes.as_bytes()[..8]);
    u64::from_le_bytes(first)
}
