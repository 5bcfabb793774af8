//! Which CPUs compute the same bits, and how this one compares.
//!
//! burn-flex's matrix products (gemm) and reductions (macerator) choose their SIMD kernels
//! when they run. The vendored copies fix the order of every sum (`vendor/*/PATCHES.md`):
//! gemm's AVX-512 and AVX2 kernels each compute an output element as one fused
//! multiply-add chain in fixed-size depth blocks, and reductions stop at AVX2's 8 lanes.
//! So every x86-64 CPU with AVX2 and FMA (x86-64-v3, with or without AVX-512) gives the
//! same artifacts (`tests/determinism.rs`).

/// The CPU features the portable bits are defined on, and whether this CPU has them.
pub fn cpu_features() -> Vec<(&'static str, bool)> {
    #[cfg(target_arch = "x86_64")]
    {
        vec![
            ("avx2", std::arch::is_x86_feature_detected!("avx2")),
            ("fma", std::arch::is_x86_feature_detected!("fma")),
            ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
        ]
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Vec::new()
    }
}

/// Why this CPU will not reproduce locks written on x86-64-v3/v4 machines, if it will not.
/// Without FMA, gemm falls back to its scalar kernels (a multiply and an add, rounded
/// twice) and glibc's libm to its non-FMA variants: the run is still deterministic on this
/// machine, but not the same bits.
pub fn portability_warning() -> Option<String> {
    if !cfg!(target_arch = "x86_64") {
        return Some(format!(
            "this is not an x86-64 CPU ({}): artifacts are deterministic here but will not \
             match locks written on x86-64",
            std::env::consts::ARCH
        ));
    }
    let missing: Vec<&str> = cpu_features()
        .into_iter()
        .filter(|(name, have)| !have && *name != "avx512f")
        .map(|(name, _)| name)
        .collect();
    (!missing.is_empty()).then(|| {
        format!(
            "this CPU lacks {}: artifacts are deterministic here but will not match locks \
             written on x86-64 CPUs with AVX2 and FMA",
            missing.join(" and ")
        )
    })
}

/// One line for logs and benchmarks: the CPU's relevant features.
pub fn describe() -> String {
    let feats: Vec<String> = cpu_features()
        .into_iter()
        .map(|(name, have)| format!("{}{name}", if have { "+" } else { "-" }))
        .collect();
    format!("CPU {}", feats.join(" "))
}
