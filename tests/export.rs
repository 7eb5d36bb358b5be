//! End to end: `helperbones export` on rig.json files (a hand-built rig, and rigs made from the
//! shared glTF samples when ../shared/data is present), then the Khronos validator and three.js
//! (when node is installed) against `Rig::deform`.
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rig::io::gltf_export::{range_of_motion, read_exported_glb};
use rig::model::{Controller, HelperBone, PolyTerm, Rig, SparseWeights};
use rig::runtime::RigWorkspace;
use rig::skeleton::{Channel, Dof};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_helperbones"))
}

fn export(rig_arg: &Path, out: &Path, frames: usize) -> (PathBuf, PathBuf, PathBuf) {
    let (glb, mel, json) = (out.join("rig.glb"), out.join("rig.mel"), out.join("controllers.json"));
    let o = bin()
        .arg("export")
        .arg(rig_arg)
        .arg("--gltf")
        .arg(&glb)
        .arg("--maya")
        .arg(&mel)
        .arg("--sidecar")
        .arg(&json)
        .arg("--clip-frames")
        .arg(frames.to_string())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    eprintln!("{stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "export failed");
    assert!(stdout.contains("rig.glb") && stdout.contains("rig.mel"));
    (glb, mel, json)
}

fn check_gltf(args: &[&str]) -> std::process::Output {
    Command::new("bash")
        .arg(export_support::repo_root().join("scripts/check-gltf.sh"))
        .args(args)
        .output()
        .unwrap()
}

/// Validator (0 errors, 0 warnings) and three.js vs `Rig::deform` at several key frames; returns
/// the max deviation / mesh height (None without node).
fn node_checks(rig: &Rig, glb: &Path, frames: usize, what: &str) -> Option<f64> {
    if !export_support::have_node(what) {
        return None;
    }
    let o = check_gltf(&["validate", glb.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    eprintln!("{text}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{what}: glTF-Validator reported errors or warnings");
    let v: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!((v["errors"].as_u64(), v["warnings"].as_u64()), (Some(0), Some(0)));
    let json = glb.with_extension("three.json");
    let last = frames - 1;
    let keys: Vec<String> = [0, last / 5, (2 * last) / 5, last / 2, (3 * last) / 4, last]
        .iter()
        .map(|k| k.to_string())
        .collect();
    let mut args = vec!["pose", glb.to_str().unwrap(), json.to_str().unwrap()];
    args.extend(keys.iter().map(String::as_str));
    let o = check_gltf(&args);
    eprintln!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{what}: three.js script failed");
    let v: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let poses = range_of_motion(&rig.skeleton, frames);
    let d = rig.skeleton.dof_count();
    let h = rig.bind.height();
    let mut ws = RigWorkspace::new(rig);
    let mut ours = vec![Vector3::zeros(); rig.bind.vertex_count()];
    let (mut worst, mut moved) = (0.0f64, 0.0f64);
    for fr in v["frames"].as_array().unwrap() {
        let f = fr["frame"].as_u64().unwrap() as usize;
        rig.deform(&poses[f * d..(f + 1) * d], &mut ws, &mut ours).unwrap();
        let p = fr["positions"].as_array().unwrap();
        assert_eq!(p.len(), 3 * ours.len());
        for (i, o) in ours.iter().enumerate() {
            let t = Vector3::new(
                p[3 * i].as_f64().unwrap(),
                p[3 * i + 1].as_f64().unwrap(),
                p[3 * i + 2].as_f64().unwrap(),
            );
            worst = worst.max((t - o).norm());
            moved = moved.max((o - rig.bind.positions[i]).norm());
        }
    }
    eprintln!("{what}: three.js {} vs Rig::deform at {} frames: max deviation / height = {:.3e} (max displacement / height {:.3})", v["three"], keys.len(), worst / h, moved / h);
    assert!(worst < 1e-5 * h, "{what}: three.js deviates by {worst} (height {h})");
    assert!(moved > 0.05 * h, "{what}: the clip must move the mesh");
    Some(worst / h)
}

fn round_trip(rig: &Rig, glb: &Path, mel: &Path, json: &Path) {
    let back = read_exported_glb(glb).unwrap();
    assert_eq!(back.controllers.controllers, rig.controllers);
    assert_eq!(back.weights.vertex_count(), rig.bind.vertex_count());
    let (_, parsed) = rig::io::controller_json::read_sidecar(json).unwrap();
    assert_eq!(parsed.controllers, rig.controllers);
    let want = rig::io::maya::mel_script(rig, &Default::default()).unwrap();
    assert_eq!(std::fs::read_to_string(mel).unwrap(), want);
}

#[test]
fn export_hand_built_rig_end_to_end() {
    let r = export_support::rig();
    let dir = tempfile::tempdir().unwrap();
    let rig_dir = dir.path().join("fit");
    std::fs::create_dir(&rig_dir).unwrap();
    rig::io::rig_file::write_rig(&rig_dir.join("rig.json"), &r).unwrap();
    // RIG as a directory.
    let (glb, mel, json) = export(&rig_dir, dir.path(), 49);
    round_trip(&r, &glb, &mel, &json);
    node_checks(&r, &glb, 49, "hand-built rig");
    // RIG as a file, GLB only, without a clip.
    let o = bin()
        .arg("export")
        .arg(rig_dir.join("rig.json"))
        .arg("--gltf")
        .arg(dir.path().join("still.glb"))
        .arg("--clip-frames")
        .arg("0")
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(read_exported_glb(&dir.path().join("still.glb")).unwrap().clip_times.is_empty());
    // The preview picture.
    let png = dir.path().join("preview.png");
    let o = bin().arg("export").arg(&rig_dir).arg("--preview").arg(&png).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    // HELPERBONES_EXPORT_PREVIEW=file.png keeps a copy (for the README).
    if let Some(keep) = std::env::var_os("HELPERBONES_EXPORT_PREVIEW") {
        std::fs::copy(&png, keep).unwrap();
    }
}

#[test]
fn export_errors_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let o = bin()
        .arg("export")
        .arg(dir.path())
        .arg("--gltf")
        .arg(dir.path().join("x.glb"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("rig.json"), "{e}");
    let o = bin().arg("export").arg(dir.path()).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nothing to export"));
    // A rig whose helper name is not a Maya name: the MEL export refuses, naming it.
    let mut r = export_support::rig();
    r.helpers[0].name = "helper-1".into();
    let p = dir.path().join("rig.json");
    rig::io::rig_file::write_rig(&p, &r).unwrap();
    let mel = dir.path().join("x.mel");
    let o = bin().arg("export").arg(&p).arg("--maya").arg(&mel).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("helper-1"));
    assert!(!mel.exists());
}

/// A rig on a shared glTF sample's skeleton, mesh and weights: two DOFs per non-root joint,
/// a helper at the joint nearest the mesh centre taking 30 % of the weight of the vertices
/// near it, with a hand-written controller.
fn sample_rig(path: &Path) -> Rig {
    let s = rig::io::gltf::read_skinned(path).unwrap();
    let mut skeleton = s.skeleton;
    skeleton.dofs.clear();
    for j in 0..skeleton.joint_count() {
        if skeleton.joints[j].parent.is_some() || skeleton.joint_count() == 1 {
            skeleton.dofs.push(Dof {
                joint: j,
                channel: Channel::RotateX,
                lower: -0.8,
                upper: 0.8,
            });
            skeleton.dofs.push(Dof {
                joint: j,
                channel: Channel::RotateZ,
                lower: -0.4,
                upper: 0.5,
            });
        }
    }
    let bind = s.mesh;
    let rest = skeleton.rest_world_transforms();
    let (lo, hi) = bind.bounds();
    let centre = (lo + hi) / 2.0;
    let parent = (0..rest.len())
        .min_by(|&a, &b| {
            (rest[a].translation.vector - centre)
                .norm()
                .total_cmp(&(rest[b].translation.vector - centre).norm())
        })
        .unwrap();
    let at = rest[parent].translation.vector;
    let radius = 0.25 * (hi - lo).norm();
    let helper = HelperBone {
        name: "helper1".into(),
        parent,
        rest: Isometry3::from_parts(at.into(), UnitQuaternion::from_euler_angles(0.2, 0.1, -0.3)),
    };
    let w = s.weights.expect("the sample is skinned");
    let j_count = skeleton.joint_count() as u32;
    let mut bones = Vec::new();
    let mut weights = Vec::new();
    for i in 0..bind.vertex_count() {
        let mut slots: Vec<(u32, f64)> = w.vertex(i).filter(|x| x.1 > 0.0).collect();
        slots.sort_by(|a, b| b.1.total_cmp(&a.1));
        slots.truncate(3);
        let sum: f64 = slots.iter().map(|x| x.1).sum();
        let near = (bind.positions[i] - at).norm() < radius;
        let share = if near { 0.3 } else { 0.0 };
        for x in &mut slots {
            x.1 *= (1.0 - share) / sum;
        }
        if near {
            slots.push((j_count, share));
        }
        slots.sort_by(|a, b| b.1.total_cmp(&a.1));
        for k in 0..4 {
            let (b, x) = slots.get(k).copied().unwrap_or((0, 0.0));
            bones.push(b);
            weights.push(x);
        }
    }
    let scale = (hi - lo).norm();
    let controllers = vec![Controller {
        terms: vec![
            PolyTerm::Linear { d: 0 },
            PolyTerm::Square { d: 0 },
            PolyTerm::Cross { a: 0, b: 1 },
        ],
        coefficients: vec![
            [0.02 * scale, 0.0, -0.01 * scale, 0.3, 0.0, 0.1],
            [0.0, 0.01 * scale, 0.0, 0.0, -0.2, 0.0],
            [0.0, 0.0, 0.005 * scale, 0.1, 0.0, 0.0],
        ],
    }];
    let rig = Rig {
        skeleton,
        bind,
        helpers: vec![helper],
        weights: SparseWeights { influences: 4, bones, weights },
        controllers,
    };
    rig.validate().unwrap();
    rig
}

#[test]
fn export_rigs_on_shared_gltf_samples() {
    let data = export_support::repo_root().join("../shared/data/gltf");
    if !data.is_dir() {
        eprintln!("note: export_rigs_on_shared_gltf_samples skipped: {} is absent", data.display());
        return;
    }
    for name in ["RiggedSimple.glb", "CesiumMan.glb"] {
        let r = sample_rig(&data.join(name));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rig.json");
        rig::io::rig_file::write_rig(&p, &r).unwrap();
        let (glb, mel, json) = export(&p, dir.path(), 41);
        round_trip(&r, &glb, &mel, &json);
        node_checks(&r, &glb, 41, name);
    }
}

/// Rigs made by the pipeline (the default DragonLeg rig, a rig fitted from RiggedSimple):
/// `HELPERBONES_EXPORT_RIGS=path/rig.json:other/dir` checks each; skipped when unset.
#[test]
fn export_pipeline_rigs_from_env() {
    let Some(list) = std::env::var_os("HELPERBONES_EXPORT_RIGS") else {
        eprintln!("note: export_pipeline_rigs_from_env skipped: HELPERBONES_EXPORT_RIGS is unset");
        return;
    };
    for p in std::env::split_paths(&list) {
        let file = if p.is_dir() { p.join("rig.json") } else { p.clone() };
        let r = rig::io::rig_file::read_rig(&file).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let (glb, mel, json) = export(&p, dir.path(), 61);
        round_trip(&r, &glb, &mel, &json);
        node_checks(&r, &glb, 61, &file.display().to_string());
    }
}
