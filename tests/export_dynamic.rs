//! `helperbones export` of a rig with dynamic controllers: `--bake-clip` (a dataset of motion
//! clips, `DATASET:CLIP`, a poses CSV) adds the baked clip to the GLB, the sidecar is schema v3,
//! and the MEL and Blender exports warn on stderr that they carry the static controllers only.
mod common;
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;

#[test]
fn export_bakes_a_test_clip_and_warns_for_the_scripts() {
    let r = export_support::rig_with_dynamics();
    let dir = tempfile::tempdir().unwrap();
    let rig_path = dir.path().join("rig.json");
    rig::io::rig_file::write_rig(&rig_path, &r).unwrap();
    let ds = dir.path().join("dataset");
    let clip = export_support::clip_dataset(&r, &ds, 60);
    let (glb, mel, py, json) = (
        dir.path().join("rig.glb"),
        dir.path().join("rig.mel"),
        dir.path().join("rig.py"),
        dir.path().join("rig.controllers.json"),
    );
    let o = common::bin()
        .arg("export")
        .arg(&rig_path)
        .arg("--gltf")
        .arg(&glb)
        .arg("--maya")
        .arg(&mel)
        .arg("--blender")
        .arg(&py)
        .arg("--sidecar")
        .arg(&json)
        .arg("--bake-clip")
        .arg(&ds)
        .output()
        .unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    eprintln!("{out}{err}");
    assert!(o.status.success());
    assert!(out.contains("baked clip \"clip_2\"") && out.contains("60 frames at 30 fps"), "{out}");
    assert!(out.contains("from Rig::step"), "{out}");
    assert!(
        out.contains("schema helperbones.controllers v3") && out.contains("2 dynamic controllers"),
        "{out}"
    );
    assert_eq!(err.matches("warning: ").count(), 2, "{err}");
    assert!(err.contains("rig.mel drives the helpers with the static controllers only"), "{err}");
    assert!(err.contains("rig.py drives the helpers"), "{err}");
    let g = rig::io::gltf::export::read_exported_glb(&glb).unwrap();
    assert_eq!(g.baked.as_ref().unwrap().poses, clip);
    assert_eq!(g.controllers.dynamics, r.dynamics);
    let (_, parsed) = rig::io::controller_json::read_sidecar(&json).unwrap();
    assert_eq!(parsed.dynamics, r.dynamics);

    // DATASET:CLIP, and errors: a clip the dataset does not have, --bake-clip without --gltf.
    let o = common::bin()
        .arg("export")
        .arg(&rig_path)
        .arg("--gltf")
        .arg(&glb)
        .arg("--bake-clip")
        .arg(format!("{}:0", ds.display()))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && out.contains("clip_0") && out.contains("(train)"), "{out}");
    let o = common::bin()
        .arg("export")
        .arg(&rig_path)
        .arg("--gltf")
        .arg(dir.path().join("x.glb"))
        .arg("--bake-clip")
        .arg(format!("{}:7", ds.display()))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no clip 7"), "{err}");
    assert!(!dir.path().join("x.glb").exists());
    let o = common::bin()
        .arg("export")
        .arg(&rig_path)
        .arg("--sidecar")
        .arg(&json)
        .arg("--bake-clip")
        .arg(&ds)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));

    // A static rig: no warning.
    let mut st = r.clone();
    st.dynamics.clear();
    rig::io::rig_file::write_rig(&rig_path, &st).unwrap();
    let o = common::bin().arg("export").arg(&rig_path).arg("--maya").arg(&mel).output().unwrap();
    assert!(o.status.success());
    assert!(!String::from_utf8_lossy(&o.stderr).contains("warning"));
}
