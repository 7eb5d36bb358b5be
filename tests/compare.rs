//! `helperbones compare A B`: the distance between two datasets' shapes of the same poses
//! (`src/compare.rs`), through the library and the binary.
mod common;
use common::rigcommon::small_dataset;
use helperbones::compare::{compare, CompareError};
use rig::{Dataset, Role};

fn dataset() -> Dataset {
    small_dataset(10)
}

#[test]
fn a_dataset_against_itself_is_zero_and_a_shift_is_measured() {
    let a = dataset();
    let c = compare(&a, &a).unwrap();
    assert_eq!((c.all.rmse, c.all.argmax), (0.0, None));
    // The fixture's example 1 did not converge: left out.
    assert_eq!((c.all.examples, c.not_converged), (a.example_count() - 1, 1));
    // Move one vertex of one test example by 3 mm along x.
    let mut b = a.clone();
    let k = a.with_role(Role::Test)[0];
    let i = 1;
    b.offsets[(k * a.vertex_count() + i) * 3] += 0.003;
    let c = compare(&a, &b).unwrap();
    assert!((c.all.max - 0.003).abs() < 1e-6, "{:?}", c.all);
    assert_eq!(c.all.argmax, Some((k, i)));
    assert_eq!(c.test.argmax, Some((k, i)));
    assert_eq!(c.train.max, 0.0);
    let count = ((a.example_count() - 1) * a.vertex_count()) as f64;
    assert!((c.all.rmse - 0.003 / count.sqrt()).abs() < 1e-9, "{}", c.all.rmse);
    let tests = a.with_role(Role::Test).len() as f64 * a.vertex_count() as f64;
    assert!((c.test.rmse - 0.003 / tests.sqrt()).abs() < 1e-9);
}

#[test]
fn other_poses_meshes_or_roles_are_refused_by_name() {
    let a = dataset();
    let mut b = a.clone();
    let j = 2 * a.dof_count();
    b.poses[j] += 1e-12;
    let (x, y) = (a.poses[j], b.poses[j]);
    assert_eq!(compare(&a, &b).unwrap_err(), CompareError::Pose { example: 2, dof: 0, a: x, b: y });
    let mut b = a.clone();
    b.bind.positions[2].x += 1e-3;
    assert!(matches!(compare(&a, &b), Err(CompareError::Bind { vertex: 2, .. })));
    let mut b = a.clone();
    b.roles[0] = if a.roles[0] == Role::Test { Role::Train } else { Role::Test };
    assert!(matches!(compare(&a, &b), Err(CompareError::Role { example: 0, .. })));
    let b = small_dataset(9);
    assert!(matches!(compare(&a, &b), Err(CompareError::Count { a: 10, b: 9, .. })));
}

#[test]
fn the_command_prints_the_table_writes_json_and_names_a_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let a = dataset();
    let mut b = a.clone();
    let k = a.with_role(Role::Train)[2];
    b.offsets[(k * a.vertex_count() + 4) * 3 + 1] -= 0.002;
    let (pa, pb) = (dir.path().join("a"), dir.path().join("b"));
    rig::io::dataset_dir::write_dataset(&pa, &a).unwrap();
    rig::io::dataset_dir::write_dataset(&pb, &b).unwrap();
    let json = dir.path().join("cmp.json");
    let o = common::succeeded(
        common::bin().arg("compare").arg(&pa).arg(&pb).arg("--out").arg(&json).output().unwrap(),
        &["compare", "a", "b"],
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("max 2.00 mm") && out.contains(&format!("(example {k}, vertex 4)")),
        "{out}"
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!((v["train"]["max"].as_f64().unwrap() - 0.002).abs() < 1e-6, "{v}");
    assert_eq!(v["test"]["max"].as_f64(), Some(0.0));
    // Another dataset's poses: one error line naming the example and the DOF, exit 2.
    let c = small_dataset(12);
    let pc = dir.path().join("c");
    rig::io::dataset_dir::write_dataset(&pc, &c).unwrap();
    let o = common::bin().arg("compare").arg(&pa).arg(&pc).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("error: ") && err.contains("example counts differ: 10 against 12"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}
