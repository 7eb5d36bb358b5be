//! Helpers shared by the end-to-end tests.
#![allow(dead_code)]
use generator::config::GeneratorConfig;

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
