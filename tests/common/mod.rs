//! Helpers shared by the end-to-end tests.
#![allow(dead_code)]
use generator::config::GeneratorConfig;

/// The rig crate's test fixtures (a small dataset, a cylinder, a two-joint skeleton).
#[path = "../../rig/tests/common/mod.rs"]
pub mod rigcommon;

/// The `helperbones` binary under test.
pub fn bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_helperbones"))
}

/// `out` of `helperbones args`, asserted to have succeeded (the panic shows both streams).
pub fn succeeded(out: std::process::Output, args: &[&str]) -> std::process::Output {
    assert!(
        out.status.success(),
        "helperbones {args:?} failed ({:?}):\n{}\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A run folder's `run.json`.
pub fn run_record(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap()
}

/// The reduced DragonLeg of the generator tests: a coarse surface (19 rings of 12 vertices),
/// sparse bone points, and a 3 x 2 x 1 x 4 x 1 grid (24 training poses, 10 % validation and
/// 10 % test: 28 poses), in chunks of `chunk` poses.
pub fn reduced_dragonleg(chunk: usize) -> GeneratorConfig {
    let mut cfg = GeneratorConfig::default();
    cfg.surface.rings = 19;
    cfg.surface.ring_vertices = 12;
    cfg.meshing.bone_point_spacing = 0.08;
    for (d, n) in cfg.dofs.iter_mut().zip([3, 2, 1, 4, 1]) {
        d.samples = n;
    }
    cfg.sampling.validation_fraction = 0.1;
    cfg.sampling.test_fraction = 0.1;
    cfg.sampling.chunk = chunk;
    cfg
}

/// The reduced manifest of the pipeline tests: a coarse surface, 24 Latin-hypercube poses (+ 6
/// validation, 6 test), 2 helpers, few iterations, a small study.
pub const REDUCED_MANIFEST: &str = r#"
# A reduced DragonLeg: a coarse surface, 24 Latin-hypercube poses (+ 6 validation, 6 test).
[generator.surface]
rings = 17
ring_vertices = 10
[generator.sampling]
mode = "lhs"
poses = 24
validation_fraction = 0.25
test_fraction = 0.25
chunk = 6
[generator.solver]
tolerance = 1e-4
[fitter]
helpers = 2
iterations = 4
[controller]
path_length = 10
[export.glb]
clip_frames = 5
[study]
enabled = true
examples = [8, 24]
helpers = [0, 1]
"#;
