//! `helperbones dataset`: a dataset from the user's own examples (`src/assemble.rs`), through
//! the binary: a skinned glTF, `poses.csv` and a PC2 / MDD / NPY cache of the shapes.
mod common;
use common::rigcommon::small_dataset;
use rig::io::pointcache::{write_mdd, write_pc2, Pc2Timing, PointCache};
use rig::{Dataset, Role};
use std::path::Path;

/// The example positions of `ds` as f32, shape (K, I, 3); `turn` maps a Y-up position to the
/// cache's axes.
fn positions(ds: &Dataset, turn: impl Fn([f64; 3]) -> [f64; 3]) -> Vec<f32> {
    let mut out = Vec::new();
    for k in 0..ds.example_count() {
        for i in 0..ds.vertex_count() {
            let p = ds.position(k, i);
            out.extend(turn([p.x, p.y, p.z]).map(|c| c as f32));
        }
    }
    out
}

/// Writes the inputs of `ds` into `dir`: `bind.glb`, `poses.csv`, `shapes.pc2`, `shapes.mdd`
/// (Z up) and `shapes.npy`.
fn inputs(ds: &Dataset, dir: &Path) {
    rig::io::gltf::bind::write_bind_glb(&dir.join("bind.glb"), &ds.bind, &ds.skeleton, None)
        .unwrap();
    let names = ds.skeleton.dof_names();
    rig::io::poses_csv::write_poses_csv(
        &dir.join("poses.csv"),
        &names,
        ds.example_count(),
        &ds.poses,
    )
    .unwrap();
    let (k, i) = (ds.example_count(), ds.vertex_count());
    let cache = |positions| PointCache {
        frames: k,
        points: i,
        positions,
        times: (0..k).map(|f| f as f32).collect(),
        pc2: Some(Pc2Timing { start_frame: 0.0, sample_rate: 1.0 }),
    };
    write_pc2(&dir.join("shapes.pc2"), &cache(positions(ds, |p| p))).unwrap();
    // Z up: glTF's (x, y, z) is Blender's (x, -z, y).
    write_mdd(&dir.join("shapes.mdd"), &cache(positions(ds, |p| [p[0], -p[2], p[1]]))).unwrap();
    rig::io::npy::write_npy_f32(&dir.join("shapes.npy"), &[k, i, 3], &positions(ds, |p| p))
        .unwrap();
}

fn dataset_cmd(dir: &Path, shapes: &str, extra: &[&str], out: &str) -> std::process::Output {
    common::bin()
        .arg("dataset")
        .arg("--bind")
        .arg(dir.join("bind.glb"))
        .arg("--poses")
        .arg(dir.join("poses.csv"))
        .arg("--shapes")
        .arg(dir.join(shapes))
        .args(extra)
        .arg("--out")
        .arg(dir.join(out))
        .output()
        .unwrap()
}

#[test]
fn a_dataset_from_a_glb_poses_and_each_cache_format() {
    let dir = tempfile::tempdir().unwrap();
    let src = small_dataset(20);
    inputs(&src, dir.path());
    for (shapes, extra, out) in [
        ("shapes.pc2", &[][..], "from-pc2"),
        ("shapes.mdd", &["--up", "z"][..], "from-mdd"),
        ("shapes.npy", &[][..], "from-npy"),
    ] {
        let o = dataset_cmd(dir.path(), shapes, extra, out);
        common::succeeded(o, &["dataset", shapes]);
        let ds = rig::io::dataset_dir::read_dataset(&dir.path().join(out)).unwrap();
        assert_eq!(ds.skeleton.dof_names(), src.skeleton.dof_names(), "{shapes}");
        assert_eq!(ds.poses, src.poses, "{shapes}: the poses bit for bit");
        assert_eq!(ds.bind.positions, src.bind.positions, "{shapes}");
        let worst =
            ds.offsets.iter().zip(&src.offsets).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-6, "{shapes}: offsets off by {worst}");
        assert_eq!(ds.role_counts(), (16, 2, 2), "{shapes}: 10 % validation, 10 % test");
        assert!(ds.status.iter().all(|s| s.converged));
        // Each DOF's limits are its column's range.
        for (d, dof) in ds.skeleton.dofs.iter().enumerate() {
            let col: Vec<f64> = (0..20).map(|k| src.poses[k * ds.dof_count() + d]).collect();
            assert_eq!(dof.lower, col.iter().copied().fold(f64::INFINITY, f64::min));
            assert_eq!(dof.upper, col.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        }
    }
    // The split is the seed's: the same twice, another with another seed.
    let roles =
        |out: &str| rig::io::dataset_dir::read_dataset(&dir.path().join(out)).unwrap().roles;
    assert_eq!(roles("from-pc2"), roles("from-npy"));
    common::succeeded(
        dataset_cmd(dir.path(), "shapes.pc2", &["--seed", "7"], "seed7"),
        &["seed 7"],
    );
    assert_ne!(roles("from-pc2"), roles("seed7"));
    assert!(roles("seed7").iter().filter(|r| **r == Role::Test).count() == 2);
}

#[test]
fn mismatched_inputs_are_one_clear_error_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let src = small_dataset(12);
    inputs(&src, dir.path());
    let fails = |shapes: &str, out: &str, expect: &[&str]| {
        let o = dataset_cmd(dir.path(), shapes, &[], out);
        assert_eq!(o.status.code(), Some(2), "{shapes}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.lines().count(), 1, "{err}");
        for e in expect {
            assert!(err.contains(e), "{err} lacks {e}");
        }
        assert!(!dir.path().join(out).exists(), "{out} left behind");
    };
    // A cache of other frames or other vertices.
    let fewer = small_dataset(11);
    let c = PointCache {
        frames: 11,
        points: fewer.vertex_count(),
        positions: positions(&fewer, |p| p),
        times: vec![0.0; 11],
        pc2: Some(Pc2Timing { start_frame: 0.0, sample_rate: 1.0 }),
    };
    write_pc2(&dir.path().join("eleven.pc2"), &c).unwrap();
    fails("eleven.pc2", "a", &["eleven.pc2", "shapes: 11 frames, the poses have 12 rows"]);
    let i = src.vertex_count();
    let short: Vec<f32> =
        positions(&src, |p| p).chunks(3 * i).flat_map(|f| f[..3 * (i - 1)].to_vec()).collect();
    rig::io::npy::write_npy_f32(&dir.path().join("short.npy"), &[12, i - 1, 3], &short).unwrap();
    let want = format!("{} points per frame, the bind mesh has {i} vertices", i - 1);
    fails("short.npy", "b", &["short.npy", &want]);
    // A column naming no joint of the skin.
    let text = std::fs::read_to_string(dir.path().join("poses.csv")).unwrap();
    let first = src.skeleton.dof_names()[0].clone();
    let renamed = text.replacen(&first, "elbow.rotateX", 1);
    std::fs::write(dir.path().join("poses.csv"), renamed).unwrap();
    fails(
        "shapes.pc2",
        "c",
        &["poses: column 0 \"elbow.rotateX\": no joint \"elbow\" in the skin"],
    );
}
