//! End-to-end tests of `helperbones inspect`.
mod common;
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;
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
        dynamics: Vec::new(),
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
fn exported_glb_shows_joints_dofs_helpers_controllers_and_clip() {
    // `helperbones inspect rig.glb` once said "10 joints, 0 dofs" for an export.
    let tmp = tempfile::tempdir().unwrap();
    let r = export_support::rig();
    let glb = tmp.path().join("rig.glb");
    let cfg = rig::io::gltf::export::GltfExportConfig { clip_frames: 61, fps: 24.0, dress: None };
    rig::io::gltf::export::write_glb(&glb, &r, &cfg).unwrap();
    let out = stdout(&inspect(&[glb.as_os_str()]));
    let n = r.bind.vertex_count();
    assert!(
        out.contains(&format!("{n} vertices"))
            && out.contains("3 primary joints, 2 helpers, 3 dofs, 61 clip frames"),
        "{out}"
    );
    assert!(out.contains("primary joints:") && out.contains("hip, knee, ankle"), "{out}");
    assert!(out.contains("hip.rotateX [-68.7549, 34.3775] degrees"), "{out}");
    assert!(out.contains("knee.rotateX [0, 114.5916] degrees"), "{out}");
    // helper1's controller: non-zero coefficients per channel counted from the rig itself.
    let nz = r.controllers[0].nonzeros();
    let total: usize = nz.iter().sum();
    let want = format!(
        "helper1 (parent knee): {total} non-zero terms of {} (dtx {}, dty {}, dtz {}, wx {}, wy {}, wz {})",
        6 * r.controllers[0].terms.len(),
        nz[0],
        nz[1],
        nz[2],
        nz[3],
        nz[4],
        nz[5]
    );
    assert!(out.contains(&want), "{want}\n{out}");
    assert!(out.contains("helper2 (parent hip)"), "{out}");
    assert!(out.contains("range_of_motion: 61 frames at 24 fps, 2.5 s"), "{out}");
    let j: serde_json::Value =
        serde_json::from_str(&stdout(&inspect(&[glb.as_os_str(), "--json".as_ref()]))).unwrap();
    assert_eq!(j["kind"], "helperbones_export");
    assert_eq!(
        (j["joints"].as_u64(), j["helpers"].as_u64(), j["dofs"].as_u64()),
        (Some(3), Some(2), Some(3))
    );
    assert_eq!(j["helper_list"][1]["parent"], "hip");
    assert_eq!(j["clip"]["frames"], 61);
    assert!((j["clip"]["duration_seconds"].as_f64().unwrap() - 2.5).abs() < 1e-6);
    // A damaged export is one error line naming the file.
    let bytes = std::fs::read(&glb).unwrap();
    std::fs::write(&glb, &bytes[..bytes.len() / 2]).unwrap();
    let e = one_error_line(&inspect(&[glb.as_os_str()]));
    assert!(e.contains("rig.glb"), "{e}");
}

#[test]
fn help_explains_the_flags() {
    let o = common::bin().args(["inspect", "--help"]).output().unwrap();
    let h = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    assert!(h.contains("--json") && h.contains("dataset") && h.contains("rig.json"), "{h}");
}

#[test]
fn point_caches_print_frames_points_times_and_bounds() {
    // Written by Blender 3.4's exporters (data/pointcache/README.md).
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/pointcache");
    let out = stdout(&inspect(&[dir.join("cube-world-half.pc2").as_os_str()]));
    assert!(out.starts_with("point cache: "), "{out}");
    assert!(out.contains("8 points, 5 frames"), "{out}");
    assert!(out.contains("PC2 (little-endian)"), "{out}");
    assert!(out.contains("frames 1 to 3, every 0.5 frames"), "{out}");
    assert!(out.contains("bounds:") && out.contains("cube-world-half.pc2  512 bytes"), "{out}");
    let out = stdout(&inspect(&[dir.join("cube.mdd").as_os_str(), "--json".as_ref()]));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["kind"], "point_cache");
    assert_eq!(v["format"], "mdd");
    assert_eq!((v["points"].as_u64(), v["frames"].as_u64()), (Some(8), Some(3)));
    assert_eq!(v["times"]["first"].as_f64(), Some(0.0));
    assert!((v["times"]["last"].as_f64().unwrap() - 2.0 / 24.0).abs() < 1e-6, "{v}");
    // The MDD and the world-space PC2 hold the same frames: the same box.
    let pc2 = stdout(&inspect(&[dir.join("cube-world-half.pc2").as_os_str(), "--json".as_ref()]));
    let w: serde_json::Value = serde_json::from_str(&pc2).unwrap();
    assert_eq!(v["bounds"], w["bounds"]);
    // A truncated cache: one error line naming the file and the sizes.
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("short.mdd");
    std::fs::write(&bad, &std::fs::read(dir.join("cube.mdd")).unwrap()[..300]).unwrap();
    let e = one_error_line(&inspect(&[bad.as_os_str()]));
    assert!(
        e.contains("short.mdd: size: 3 frames × 8 points need 308 bytes, the file has 300"),
        "{e}"
    );
}
