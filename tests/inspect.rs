//! End-to-end tests of `helperbones inspect`.
mod common;
use common::rigcommon;
use std::path::{Path, PathBuf};
use std::process::Output;

fn inspect(args: &[&std::ffi::OsStr]) -> Output {
    common::bin().arg("inspect").args(args).output().expect("run helperbones")
}

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("note: {} is absent; skipping", p.display());
        None
    }
}

fn stdout(o: &Output) -> String {
    assert!(
        o.status.success(),
        "status {:?}, stderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Exit status 2 and exactly one line on stderr, starting with `error:`.
fn one_error_line(o: &Output) -> String {
    assert_eq!(o.status.code(), Some(2), "stdout: {}", String::from_utf8_lossy(&o.stdout));
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].starts_with("error: "), "{err}");
    err
}

#[test]
fn dembones_bone_prints_754_1504_400() {
    // The sample is committed under data/ (BSD-3-Clause, data/dembones-bone/LICENSE.md).
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/dembones-bone");
    for p in [dir.clone(), dir.join("rest.obj")] {
        let out = stdout(&inspect(&[p.as_os_str()]));
        assert!(out.contains("754 vertices, 1,504 triangles, 400 frames"), "{out}");
        assert!(out.contains("vertices:") && out.contains("frames:"), "{out}");
        assert!(out.contains("closed manifold: yes"), "{out}");
        assert!(
            out.contains("rest.obj") && out.contains("frames.npy") && out.contains("sha256"),
            "{out}"
        );
    }
    let out = stdout(&inspect(&[dir.as_os_str(), "--json".as_ref()]));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        (v["vertices"].as_u64(), v["triangles"].as_u64(), v["frames"].as_u64()),
        (Some(754), Some(1504), Some(400))
    );
    assert_eq!(v["kind"], "mesh_sequence");
    let size_x = v["bounds"]["max"][0].as_f64().unwrap() - v["bounds"]["min"][0].as_f64().unwrap();
    assert!((size_x - 3.74).abs() < 0.01, "{size_x}");
}

#[test]
fn bad_path_exits_2_with_one_error_line() {
    let e = one_error_line(&inspect(&["/definitely/not/here".as_ref()]));
    assert!(e.contains("/definitely/not/here"), "{e}");
    let tmp = tempfile::tempdir().unwrap();
    let txt = tmp.path().join("notes.txt");
    std::fs::write(&txt, "x").unwrap();
    one_error_line(&inspect(&[txt.as_os_str()]));
    // An empty directory is not a mesh sequence.
    let e = one_error_line(&inspect(&[tmp.path().as_os_str()]));
    assert!(e.contains(".obj"), "{e}");
}

#[test]
fn dataset_summary_and_damage() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    let ds = rigcommon::small_dataset(6);
    rig::io::dataset_dir::write_dataset(&dir, &ds).unwrap();
    let out = stdout(&inspect(&[dir.as_os_str()]));
    let head = format!(
        "{} vertices, {} triangles, 6 examples, 3 dofs, 2 joints",
        ds.vertex_count(),
        ds.bind.triangle_count()
    );
    assert!(out.contains(&head), "{out}");
    assert!(out.contains("knee.rotateX [0, 150] degrees"), "{out}");
    assert!(out.contains("train 4, validation 1, test 1"), "{out}");
    assert!(out.contains("not converged:   1 of 6") || out.contains("1 of 6"), "{out}");
    for f in ["dataset.json", "bind.glb", "poses.csv", "shapes.exr"] {
        assert!(out.contains(f), "{f}: {out}");
    }
    let j: serde_json::Value = serde_json::from_str(&stdout(&inspect(&[
        dir.join("dataset.json").as_os_str(),
        "--json".as_ref(),
    ])))
    .unwrap();
    assert_eq!(j["examples"], 6);
    assert_eq!(j["not_converged"], 1);
    assert_eq!(j["dof_list"][0]["name"], "hip.rotateX");
    // Damage: a truncated shapes.exr is one error line naming the file.
    let p = dir.join("shapes.exr");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let e = one_error_line(&inspect(&[dir.as_os_str()]));
    assert!(e.contains("shapes.exr"), "{e}");
}

#[test]
fn rig_and_gltf_summaries() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = rigcommon::small_dataset(1);
    let n = ds.vertex_count();
    let r = rig::Rig {
        skeleton: ds.skeleton.clone(),
        bind: ds.bind.clone(),
        helpers: vec![rig::HelperBone {
            name: "helper1".into(),
            parent: 1,
            rest: nalgebra::Isometry3::identity(),
        }],
        weights: rig::SparseWeights { influences: 1, bones: vec![0; n], weights: vec![1.0; n] },
        controllers: vec![],
    };
    let rp = tmp.path().join("rig.json");
    rig::io::rig_file::write_rig(&rp, &r).unwrap();
    for p in [rp.clone(), tmp.path().to_path_buf()] {
        let out = stdout(&inspect(&[p.as_os_str()]));
        assert!(
            out.contains(&format!("{n} vertices"))
                && out.contains("1 helper,")
                && out.contains("helper1 (parent knee)"),
            "{out}"
        );
    }
    let gp = tmp.path().join("bind.glb");
    rig::io::gltf::write_bind_glb(&gp, &ds.bind, &ds.skeleton, None).unwrap();
    let out = stdout(&inspect(&[gp.as_os_str()]));
    assert!(
        out.contains(&format!("{n} vertices"))
            && out.contains("2 joints, 3 dofs")
            && out.contains("extras.helperbones"),
        "{out}"
    );
    let Some(data) = shared() else { return };
    let out = stdout(&inspect(&[data.join("gltf/CesiumMan.glb").as_os_str()]));
    assert!(out.contains("3,273 vertices, 4,672 triangles, 19 joints"), "{out}");
    assert!(out.contains("closed manifold: no"), "{out}");
}

#[test]
fn help_explains_the_flags() {
    let o = common::bin().args(["inspect", "--help"]).output().unwrap();
    let h = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    assert!(h.contains("--json") && h.contains("dataset") && h.contains("rig.json"), "{h}");
}
