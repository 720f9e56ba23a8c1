//! Tells the matrix kernel how wide the compiler's vectors are.
//!
//! LLVM tunes most AVX-512 CPUs to *prefer* 256-bit vectors, so a host build
//! with `target-cpu=native` uses ymm registers even where zmm exist; building
//! with `-C target-feature=-prefer-256-bit` lifts that (docs/benchmarks.md), and
//! the repository's `.cargo/config.toml` does so for x86_64 Linux hosts.
//! The register tile must match the width the code is generated for (64 outputs
//! fit zmm accumulators, but spill as ymm), and `cfg` cannot see tuning flags,
//! so this script sets `sfcomp_zmm` when that flag is among the rustflags.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(sfcomp_zmm)");
    println!("cargo::rerun-if-env-changed=CARGO_ENCODED_RUSTFLAGS");
    let flags = std::env::var("CARGO_ENCODED_RUSTFLAGS").unwrap_or_default();
    let wide = flags
        .split('\u{1f}')
        .flat_map(|f| f.split(','))
        .any(|f| f.trim() == "-prefer-256-bit" || f.ends_with("=-prefer-256-bit"));
    if wide {
        println!("cargo::rustc-cfg=sfcomp_zmm");
    }
}
