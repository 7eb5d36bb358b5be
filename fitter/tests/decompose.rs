//! Plain decomposition: several disconnected shells, a point cloud without triangles, bad input.
use fitter::{decompose, DecomposeConfig, FitData, FitError, IterationReport};
use nalgebra::{Isometry3, Point3, Vector3};
use rig::Mesh;

/// `shells` rigid boxes of 8 corners + centre, far apart, each moving by its own rigid motion;
/// no triangles. Returns the rest mesh and absolute positions (F, I, 3).
fn shells(shells: usize, frames: usize) -> (Mesh, Vec<f64>) {
    let mut positions = Vec::new();
    for s in 0..shells {
        let c = Vector3::new(3.0 * s as f64, 0.5 * s as f64, 0.0);
        for corner in 0..9 {
            let p = if corner == 8 {
                Vector3::zeros()
            } else {
                Vector3::new(
                    (corner & 1) as f64,
                    ((corner >> 1) & 1) as f64 * 0.7,
                    ((corner >> 2) & 1) as f64 * 0.4,
                )
            };
            positions.push(c + p);
        }
    }
    let mesh = Mesh { positions, triangles: Vec::new() };
    let mut out = Vec::new();
    for f in 0..frames {
        for s in 0..shells {
            let a = f as f64 * 0.1 + s as f64;
            let m = Isometry3::new(
                Vector3::new(a.sin(), 0.3 * a.cos() * s as f64, 0.1 * f as f64),
                Vector3::new(0.3 * a.sin(), 0.5 * (s as f64 + 1.0) * a.cos(), 0.2 * a),
            );
            for corner in 0..9 {
                let p = m * Point3::from(mesh.positions[s * 9 + corner]);
                out.extend_from_slice(&[p.x, p.y, p.z]);
            }
        }
    }
    (mesh, out)
}

#[test]
fn disconnected_shells_without_triangles_get_one_bone_each() {
    let (mesh, frames) = shells(4, 30);
    let data = FitData::from_positions(&mesh, &frames).unwrap();
    let cfg = DecomposeConfig { bones: 4, ..DecomposeConfig::default() };
    let mut hist = Vec::new();
    let dec = decompose(&data, &cfg, &mut |r: &IterationReport| hist.push(r.rmse)).unwrap();
    assert!(dec.report.rmse < 1e-9, "rmse {}", dec.report.rmse);
    // every bone carries a shell: no collapse
    let mut used = [false; 4];
    for i in 0..mesh.vertex_count() {
        for (b, w) in dec.weights.vertex(i) {
            if w > 0.5 {
                used[b as usize] = true;
            }
        }
    }
    assert!(used.iter().all(|&u| u), "bones used: {used:?}");
    for w in hist.windows(2) {
        assert!(w[1] <= w[0], "rmse rose {} -> {}", w[0], w[1]);
    }
    dec.weights.validate(mesh.vertex_count(), 4, 1e-12).unwrap();
    assert_eq!(dec.transforms.len(), 30 * 4);
    assert_eq!(dec.rest_bones.len(), 4);
}

#[test]
fn more_bones_than_shells_still_fit_and_stay_valid() {
    let (mesh, frames) = shells(2, 20);
    let data = FitData::from_positions(&mesh, &frames).unwrap();
    for k in [1, 2, 4] {
        let mut cfg = DecomposeConfig { bones: 5, ..DecomposeConfig::default() };
        cfg.weights.influences = k;
        let dec = decompose(&data, &cfg, &mut |_: &IterationReport| {}).unwrap();
        assert!(dec.report.rmse < 1e-9, "K={k}: rmse {}", dec.report.rmse);
        for i in 0..mesh.vertex_count() {
            let nnz = dec.weights.vertex(i).filter(|(_, w)| *w != 0.0).count();
            assert!(nnz <= k);
            let sum: f64 = dec.weights.vertex(i).map(|(_, w)| w).sum();
            assert!((sum - 1.0).abs() < 1e-12);
            assert!(dec.weights.vertex(i).all(|(_, w)| w >= 0.0));
        }
    }
}

#[test]
fn bad_decomposition_input_is_a_clear_error() {
    let (mesh, frames) = shells(1, 3);
    let data = FitData::from_positions(&mesh, &frames).unwrap();
    let cfg = DecomposeConfig { bones: 0, ..DecomposeConfig::default() };
    assert_eq!(
        decompose(&data, &cfg, &mut |_: &IterationReport| {}).unwrap_err(),
        FitError::ZeroBones
    );
    let cfg = DecomposeConfig { bones: 10, ..DecomposeConfig::default() };
    assert!(matches!(
        decompose(&data, &cfg, &mut |_: &IterationReport| {}),
        Err(FitError::TooManyBones { bones: 10, vertices: 9 })
    ));
    let one = &frames[..27];
    let data1 = FitData::from_positions(&mesh, one).unwrap();
    let cfg = DecomposeConfig { bones: 1, ..DecomposeConfig::default() };
    assert!(matches!(
        decompose(&data1, &cfg, &mut |_: &IterationReport| {}),
        Err(FitError::TooFewExamples { found: 1, .. })
    ));
    let mut nan = frames.clone();
    nan[2 * 27 + 5] = f64::NAN;
    assert_eq!(
        FitData::from_positions(&mesh, &nan).unwrap_err(),
        FitError::NonFinite { example: 2, vertex: 1 }
    );
    let mut cfg = DecomposeConfig { bones: 1, ..DecomposeConfig::default() };
    cfg.weights.influences = 0;
    assert_eq!(
        decompose(&data, &cfg, &mut |_: &IterationReport| {}).unwrap_err(),
        FitError::ZeroInfluences(0)
    );
}

/// On the real Dem Bones sample (committed under data/, BSD-3-Clause): 10 bones reach
/// Dem Bones' published RMSE 1.61e-2 or better (ours is about 5.5e-3).
#[test]
fn dembones_bone_sample_beats_dem_bones_rmse() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/dembones-bone");
    let seq = rig::io::sequence::read_sequence(&dir).unwrap();
    let data = FitData::from_sequence(&seq).unwrap();
    let cfg = DecomposeConfig { bones: 10, iterations: 10, ..DecomposeConfig::default() };
    let dec = decompose(&data, &cfg, &mut |_: &IterationReport| {}).unwrap();
    assert!(dec.report.rmse <= 1.61e-2, "rmse {}", dec.report.rmse);
}
