//! Which build and which CPU code paths make this process's outputs ([`BuildInfo`]).
//!
//! - **Build identity** ([`build_id`]): the sha256 that `build.rs` computes over the sources of
//!   the library and the binary (every crate's `src/`, the build scripts, the manifests,
//!   `Cargo.lock`, the TetGen shim, the data files compiled in), the compiler's `rustc -vV` and
//!   the target. The same tree gives the same identity on every build; any change to the code
//!   gives another. The pipeline keys every stage on it (a rebuilt binary reruns the stages) and
//!   a work folder's header records it (chunks of two builds are never mixed).
//!   The environment variable [`BUILD_SALT_ENV`] (`HELPERBONES_BUILD_SALT`), when set and not
//!   empty, is hashed into the identity: the tests use it to stand for a rebuilt binary without
//!   rebuilding. It never changes what is computed, only which cached outputs are reused.
//! - **SIMD level** ([`simd_level`]): faer (the FEM's sparse Cholesky) picks its kernels at run
//!   time, per call, from the CPU's features, through three dispatchers: pulp (`Scalar` or `V3` =
//!   x86-64-v3: AVX2, FMA, BMI1/2, ...), and for dense blocks private-gemm-x86 / nano-gemm
//!   (AVX-512F, else AVX2 + FMA, else portable code). None of them can be overridden, so chunks
//!   solved under two levels may differ in their last bits: the level is recorded with every
//!   work folder and `merge` refuses shards of different levels (naming both).
//! - **CPU features** ([`cpu_features`]): the vector features detected, for the record.
use rig::io::chunks::BuildInfo;
use std::sync::OnceLock;

/// The environment variable whose value, when set and not empty, is hashed into the build
/// identity (for the tests: what a rebuilt binary would be).
pub const BUILD_SALT_ENV: &str = "HELPERBONES_BUILD_SALT";

/// The identity of the sources this binary was built from (see the module doc).
pub const SOURCE_ID: &str = env!("HELPERBONES_SOURCE_ID");

/// The build identity of this process: [`SOURCE_ID`], or the sha256 of it and the value of
/// [`BUILD_SALT_ENV`] when that is set.
pub fn build_id() -> String {
    static ID: OnceLock<String> = OnceLock::new();
    ID.get_or_init(|| match std::env::var(BUILD_SALT_ENV) {
        Ok(salt) if !salt.is_empty() => {
            rig::io::atomic::sha256_hex(format!("{SOURCE_ID}\nsalt {salt}\n").as_bytes())
        }
        _ => SOURCE_ID.to_string(),
    })
    .clone()
}

/// The SIMD code paths faer's dispatchers take on this CPU, e.g. `x86_64: pulp v3, gemm avx512`.
pub fn simd_level() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        let pulp = match pulp::Arch::new() {
            pulp::Arch::Scalar => "scalar",
            _ => "v3",
        };
        let gemm = if std::arch::is_x86_feature_detected!("avx512f") {
            "avx512"
        } else if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            "avx2-fma"
        } else {
            "portable"
        };
        format!("x86_64: pulp {pulp}, gemm {gemm}")
    }
    #[cfg(target_arch = "aarch64")]
    {
        let fcma = std::arch::is_aarch64_feature_detected!("fcma");
        format!("aarch64: neon{}", if fcma { "+fcma" } else { "" })
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        format!("{}: portable", std::env::consts::ARCH)
    }
}

/// The vector features detected on this CPU, in a fixed order.
pub fn cpu_features() -> Vec<String> {
    let mut out = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        macro_rules! probe {
            ($($f:tt),*) => {
                $(if std::arch::is_x86_feature_detected!($f) {
                    out.push($f.to_string());
                })*
            };
        }
        probe!(
            "sse2", "sse3", "ssse3", "sse4.1", "sse4.2", "popcnt", "avx", "avx2", "fma", "bmi1",
            "bmi2", "lzcnt", "f16c", "movbe", "avx512f", "avx512dq", "avx512cd", "avx512bw",
            "avx512vl"
        );
    }
    #[cfg(target_arch = "aarch64")]
    {
        macro_rules! probe {
            ($($f:tt),*) => {
                $(if std::arch::is_aarch64_feature_detected!($f) {
                    out.push($f.to_string());
                })*
            };
        }
        probe!("neon", "fcma", "fp16", "sve", "sve2");
    }
    out
}

/// This process's build, SIMD level and CPU features.
pub fn current() -> BuildInfo {
    BuildInfo { build: build_id(), simd: simd_level(), cpu_features: cpu_features() }
}

/// `build b1c2... (simd x86_64: pulp v3, gemm avx512; features sse2 ...)`: one line for messages.
pub fn describe(b: &BuildInfo) -> String {
    format!("build {} (simd {}; cpu features {})", b.build, b.simd, b.cpu_features.join(" "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_is_the_sources_and_the_level_names_the_arch() {
        // A sha256 in hex, and (without the salt) the one build.rs computed.
        assert_eq!(SOURCE_ID.len(), 64);
        assert!(SOURCE_ID.bytes().all(|b| b.is_ascii_hexdigit()));
        if std::env::var(BUILD_SALT_ENV).map_or(true, |s| s.is_empty()) {
            assert_eq!(build_id(), SOURCE_ID);
        }
        assert!(simd_level().starts_with(std::env::consts::ARCH), "{}", simd_level());
        #[cfg(target_arch = "x86_64")]
        assert!(cpu_features().contains(&"sse2".to_string()));
    }
}
