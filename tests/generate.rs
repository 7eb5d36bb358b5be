//! End-to-end tests of `helperbones generate` on a reduced configuration (a coarse DragonLeg,
//! tens of poses): the dataset is written and reads back, is bit-identical for 1 and 2 threads,
//! and bad inputs are clear errors.
mod common;

use generator::config::{DofDesc, GeneratorConfig};
use std::path::{Path, PathBuf};

fn reduced() -> GeneratorConfig {
    common::reduced_dragonleg(8)
}

fn write_config(dir: &Path, cfg: &GeneratorConfig) -> PathBuf {
    let p = dir.join("config.toml");
    std::fs::write(&p, toml::to_string(cfg).unwrap()).unwrap();
    p
}

fn generate(args: &[&str]) -> std::process::Output {
    common::bin().arg("generate").arg("--quiet").args(args).output().unwrap()
}

#[test]
fn reduced_run_writes_a_dataset_identical_for_one_and_two_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(tmp.path(), &reduced());
    let mut dirs = Vec::new();
    for threads in ["1", "2"] {
        let out = tmp.path().join(format!("ds{threads}"));
        let o = generate(&[
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            threads,
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        dirs.push(out);
    }
    // Every file bit for bit, and every decoded value (offsets, poses, statuses) exactly.
    for name in ["dataset.json", "bind.glb", "poses.csv", "shapes.exr"] {
        let a = std::fs::read(dirs[0].join(name)).unwrap();
        let b = std::fs::read(dirs[1].join(name)).unwrap();
        assert!(a == b, "{name} differs between --threads 1 and 2");
    }
    let d1 = rig::io::dataset_dir::read_dataset(&dirs[0]).unwrap();
    let d2 = rig::io::dataset_dir::read_dataset(&dirs[1]).unwrap();
    assert!(
        d1.offsets.iter().zip(&d2.offsets).all(|(x, y)| x.to_bits() == y.to_bits()),
        "offsets differ between --threads 1 and 2"
    );
    assert_eq!(d1.status, d2.status);
    assert_eq!(d1, d2);
    let ds = rig::io::dataset_dir::read_dataset(&dirs[0]).unwrap();
    assert_eq!(ds.role_counts(), (24, 2, 2));
    assert!(ds.status.iter().all(|s| s.converged && s.residual <= 1e-5), "{:?}", ds.status);
    assert_eq!(ds.provenance.tool_version, rig::TOOL_VERSION);
    // Held-out poses are off the grid; training poses are on it.
    let grid: Vec<Vec<f64>> = ds
        .skeleton
        .dofs
        .iter()
        .zip([3, 2, 1, 4, 1])
        .map(|(d, n)| generator::sampling::grid_values(d.lower, d.upper, n))
        .collect();
    for k in 0..ds.example_count() {
        let on = ds.pose(k).iter().zip(&grid).all(|(v, g)| g.iter().any(|x| (x - v).abs() < 1e-12));
        assert_eq!(on, ds.roles[k] == rig::Role::Train, "example {k}");
    }
    // Some pose actually deforms the limb.
    let max = ds.offsets.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(max > 0.1, "{max}");
}

#[test]
fn lhs_run_and_bad_inputs() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(tmp.path(), &reduced());
    let out = tmp.path().join("lhs");
    let o = generate(&[
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--poses",
        "10",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ds = rig::io::dataset_dir::read_dataset(&out).unwrap();
    assert_eq!(ds.role_counts(), (10, 1, 1));
    // Unknown config field: a clear error naming it.
    let bad = tmp.path().join("bad.toml");
    std::fs::write(
        &bad,
        toml::to_string(&reduced()).unwrap().replacen("[surface]", "[surface]\nwobble = 1", 1),
    )
    .unwrap();
    let o = generate(&[
        "--config",
        bad.to_str().unwrap(),
        "--out",
        tmp.path().join("x").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("wobble"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // Bad TetGen switches.
    let mut c = reduced();
    c.meshing.switches = "pYqr".into();
    let badsw = tmp.path().join("badsw");
    std::fs::create_dir(&badsw).unwrap();
    let p = write_config(&badsw, &c);
    let o = generate(&[
        "--config",
        p.to_str().unwrap(),
        "--out",
        tmp.path().join("y").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("switch `r`"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// RiggedSimple is committed under data/gltf/ (CC-BY 4.0) and CesiumMan's geometry under
/// tests/bad/ (the bad-input corpus); both always exist in a clone.
fn shared_gltf(name: &str) -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = match name {
        "RiggedSimple.glb" => root.join("data/gltf/RiggedSimple.glb"),
        "CesiumMan.glb" => root.join("tests/bad/cesiumman-geometry.glb"),
        _ => root.join("../shared/data/gltf").join(name),
    };
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} not found (shared data absent)", p.display());
        None
    }
}

#[test]
fn user_meshes_riggedsimple_works_and_cesiumman_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = reduced();
    cfg.dofs = vec![DofDesc {
        joint: "Bone_001".into(),
        channel: "rotateX".into(),
        lower: -60.0,
        upper: 60.0,
        samples: 5,
    }];
    cfg.muscles.clear();
    let p = write_config(tmp.path(), &cfg);
    if let Some(simple) = shared_gltf("RiggedSimple.glb") {
        let out = tmp.path().join("simple");
        let o = generate(&[
            "--config",
            p.to_str().unwrap(),
            "--mesh",
            simple.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let ds = rig::io::dataset_dir::read_dataset(&out).unwrap();
        assert_eq!(ds.example_count(), 5 + 1 + 1);
        assert!(ds.status.iter().all(|s| s.converged), "{:?}", ds.status);
        let max = ds.offsets.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(max > 0.1, "bending Bone_001 must move the mesh: {max}");
    }
    if let Some(cesium) = shared_gltf("CesiumMan.glb") {
        let mut c = cfg.clone();
        c.dofs[0].joint = "leg_joint_L_2".into();
        let cdir = tmp.path().join("cesium-config");
        std::fs::create_dir(&cdir).unwrap();
        let p = write_config(&cdir, &c);
        let out = tmp.path().join("cesium");
        let o = generate(&[
            "--config",
            p.to_str().unwrap(),
            "--mesh",
            cesium.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        // CesiumMan closes once its coincident vertices are merged, but its skeleton does not
        // sit inside its surface: refused before any meshing, naming the bone.
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("leaves the surface") || err.contains("not watertight"), "{err}");
        assert!(!out.exists());
    }
}
