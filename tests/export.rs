//! End to end: `helperbones export` on rig.json files, then the Khronos glTF-Validator (0 errors,
//! 0 warnings) and three.js under Node (skinned positions against `Rig::deform` within 1e-5 of
//! the mesh height at several clip frames), through `scripts/check-gltf.sh`. The rigs: a
//! hand-built one; the default DragonLeg rig made by `helperbones run` on `pipeline.toml` with
//! fewer (Latin-hypercube) poses; a rig fitted by `helperbones generate --mesh` + `fit` on
//! `data/gltf/RiggedSimple.glb`; rigs on the shared glTF samples when ../shared/data is present.
//!
//! The glTF checks need node and npm (scripts/setup.sh installs them; scripts/test.sh runs it
//! first): without them these tests FAIL, unless `HELPERBONES_SKIP_GLTF_CHECKS=1` is set, which
//! skips only the node checks (for a local machine without Node.js; CI never sets it).
mod common;
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rig::io::gltf::export::{range_of_motion, read_exported_glb};
use rig::model::{Controller, HelperBone, PolyTerm, Rig, SparseWeights};
use rig::runtime::RigWorkspace;
use rig::skeleton::{Channel, Dof};
use serde_json::Value;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A line in the test output even when libtest captures the test's output (it captures only
/// the `print!` family): what a test checked.
fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

use export_support::have_node as gltf_tools;

fn export(rig_arg: &Path, out: &Path, frames: usize) -> (PathBuf, PathBuf, PathBuf) {
    let (glb, mel, json) = (out.join("rig.glb"), out.join("rig.mel"), out.join("controllers.json"));
    let o = common::bin()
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

use export_support::check_gltf;

/// Validator (0 errors, 0 warnings) and three.js vs `Rig::deform` at several key frames; returns
/// the max deviation / mesh height (None without node).
fn node_checks(rig: &Rig, glb: &Path, frames: usize, what: &str) -> Option<f64> {
    if !gltf_tools(what) {
        return None;
    }
    let o = check_gltf(&["validate", glb.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    eprintln!("{text}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{what}: glTF-Validator reported errors or warnings");
    let v: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!((v["errors"].as_u64(), v["warnings"].as_u64()), (Some(0), Some(0)));
    let validator = v["validator"].as_str().unwrap_or("?").to_string();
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
    assert!(worst < 1e-5 * h, "{what}: three.js deviates by {worst} (height {h})");
    assert!(moved > 0.05 * h, "{what}: the clip must move the mesh");
    say(&format!(
        "checked {what}: glTF-Validator {}: 0 errors, 0 warnings; three.js r{} vs Rig::deform at \
         clip frames {} of {frames}: max deviation {:.2e} of the mesh height (limit 1e-5), \
         largest displacement {:.3} of the height",
        validator,
        v["three"].as_str().unwrap_or("?"),
        keys.join(","),
        worst / h,
        moved / h
    ));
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
    let o = common::bin()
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
    let o = common::bin().arg("export").arg(&rig_dir).arg("--preview").arg(&png).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    // HELPERBONES_EXPORT_PREVIEW=file.png keeps a copy (for the README).
    if let Some(keep) = std::env::var_os("HELPERBONES_EXPORT_PREVIEW") {
        std::fs::copy(&png, keep).unwrap();
    }
}

/// A scaling helper (log-scale channel): the baked clip animates the helper joint's `scale`
/// (`[s, s, s]`), the validator reports 0 errors and 0 warnings, three.js deforms as
/// `Rig::deform`; the sidecar is version 2 and the MEL sets `scaleX/Y/Z`.
#[test]
fn export_scaling_rig_end_to_end() {
    let mut r = export_support::rig();
    r.controllers[0].log_scale = r.controllers[0]
        .terms
        .iter()
        .map(|t| if *t == (PolyTerm::Linear { d: 2 }) { 0.2 } else { 0.0 })
        .collect();
    r.validate().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rig.json");
    rig::io::rig_file::write_rig(&p, &r).unwrap();
    let (glb, mel, json) = export(&p, dir.path(), 49);
    round_trip(&r, &glb, &mel, &json);
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(doc["version"], 2);
    let text = std::fs::read_to_string(&mel).unwrap();
    assert!(text.contains("helper1.scaleX = $sc;") && !text.contains("helper2.scaleX"));
    let bytes = std::fs::read(&glb).unwrap();
    let gltf = rig::io::gltf::container::parse_glb(&glb, &bytes).unwrap();
    let channels = gltf.json.pointer("/animations/0/channels").unwrap().as_array().unwrap();
    let helper1 = r.skeleton.joint_count();
    let scale_tracks: Vec<&Value> =
        channels.iter().filter(|c| c["target"]["path"] == "scale").collect();
    assert_eq!(scale_tracks.len(), 1, "one scale track, for the scaling helper");
    assert_eq!(scale_tracks[0]["target"]["node"], helper1);
    node_checks(&r, &glb, 49, "hand-built scaling rig");
}

#[test]
fn export_errors_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let o = common::bin()
        .arg("export")
        .arg(dir.path())
        .arg("--gltf")
        .arg(dir.path().join("x.glb"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("rig.json"), "{e}");
    let o = common::bin().arg("export").arg(dir.path()).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nothing to export"));
    // A rig whose helper name is not a Maya name: the MEL export refuses, naming it.
    let mut r = export_support::rig();
    r.helpers[0].name = "helper-1".into();
    let p = dir.path().join("rig.json");
    rig::io::rig_file::write_rig(&p, &r).unwrap();
    let mel = dir.path().join("x.mel");
    let o = common::bin().arg("export").arg(&p).arg("--maya").arg(&mel).output().unwrap();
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
        log_scale: Vec::new(),
    }];
    let rig = Rig {
        skeleton,
        bind,
        helpers: vec![helper],
        weights: SparseWeights { influences: 4, bones, weights },
        controllers,
        dynamics: Vec::new(),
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

use common::ok;

/// `helperbones run MANIFEST --print-config` as a TOML table without `[generator.sampling]`.
fn config_but_sampling(manifest: &Path) -> toml::Table {
    let text = ok(
        common::bin().arg("run").arg(manifest).arg("--print-config"),
        "helperbones run --print-config",
    );
    let mut t: toml::Table = text.parse().unwrap();
    t["generator"].as_table_mut().unwrap().remove("sampling").expect("a [generator.sampling]");
    t
}

/// The default rig: `pipeline.toml` (its DragonLeg asset, skeleton, muscles, fitter, controller
/// and export settings, checked equal below) with the 6,750-pose grid replaced by 40
/// Latin-hypercube training poses (+ 8 validation, 8 test), run by `helperbones run` (generate,
/// fit 4 helpers, controllers, eval, export); its `export/rig.glb` goes through the validator
/// and three.js. About 10 s of generation in the dev profile on 2 cores.
#[test]
fn export_default_dragonleg_rig_checked_by_validator_and_three() {
    let pipeline = export_support::repo_root().join("pipeline.toml");
    let dir = tempfile::tempdir().unwrap();
    let manifest = common::dragonleg_lhs40_manifest(dir.path());
    // Only the sampling differs from the default run.
    let full = config_but_sampling(&pipeline);
    assert_eq!(config_but_sampling(&manifest), full, "the reduced manifest must be pipeline.toml");
    let run = dir.path().join("run");
    ok(common::bin().arg("run").arg(&manifest).arg("--out").arg(&run), "helperbones run");

    let rig = rig::io::rig_file::read_rig(&run.join("rig/rig.json")).unwrap();
    let helpers = full["fitter"]["helpers"].as_integer().unwrap() as usize;
    assert_eq!(rig.helpers.len(), helpers);
    assert_eq!(rig.skeleton.dof_count(), 5, "the DragonLeg's 5 DOFs");
    let nonzero: usize = rig.controllers.iter().map(|c| c.nonzeros().iter().sum::<usize>()).sum();
    assert!(nonzero > 0, "the controllers must have terms");
    // An exact bind pose ([controller] exact_bind, the default): at theta = 0 every helper is at
    // its rest transform and the rig is the bind mesh.
    let zero = vec![0.0; rig.skeleton.dof_count()];
    let mut ws = RigWorkspace::new(&rig);
    let mut hs = vec![Isometry3::identity(); rig.helpers.len()];
    rig.evaluate(&zero, &mut ws, &mut hs).unwrap();
    for (h, s) in hs.iter().enumerate() {
        // The skinning transform S_h = W_h(0) B_h^-1 is the identity when the helper rests.
        let (off, ang) = (s.translation.vector.norm(), s.rotation.angle());
        assert!(off < 1e-12 && ang < 1e-12, "helper {h} at theta = 0: {off} m, {ang} rad off rest");
    }
    let mut pos = vec![Vector3::zeros(); rig.bind.vertex_count()];
    rig.deform(&zero, &mut ws, &mut pos).unwrap();
    let moved =
        pos.iter().zip(&rig.bind.positions).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
    assert!(moved < 1e-9, "the bind pose moves the mesh by {moved} m");
    let export = run.join("export");
    let glb = export.join("rig.glb");
    let frames = read_exported_glb(&glb).unwrap().clip_times.len();
    assert_eq!(frames as i64, full["export"]["glb"]["clip_frames"].as_integer().unwrap());
    round_trip(&rig, &glb, &export.join("rig.mel"), &export.join("rig.controllers.json"));
    say(&format!(
        "default rig (pipeline.toml with 40 LHS training poses): {} vertices, {} DOFs, {} helpers, \
         {nonzero} controller terms; GLB, MEL and sidecar round-trip",
        rig.bind.vertex_count(),
        rig.skeleton.dof_count(),
        rig.helpers.len()
    ));
    node_checks(&rig, &glb, frames, "default DragonLeg rig (helperbones run, export/rig.glb)");

    // `helperbones render` on the run's dataset: the README's bulge picture, small.
    let png = dir.path().join("bulge.png");
    let out = ok(
        common::bin()
            .arg("render")
            .arg(run.join("dataset"))
            .arg("--out")
            .arg(&png)
            .args(["--height", "160"]),
        "helperbones render",
    );
    assert_eq!(out.lines().filter(|l| l.trim_start().starts_with("example ")).count(), 4, "{out}");
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    assert!(out.contains("side view, from +X"), "{out}");
    // From the other side (`--from -x`, a humanoid's right arm): the mirror view, not the same
    // picture; an unknown side is refused, naming the flag.
    let back = dir.path().join("bulge-x.png");
    let out = ok(
        common::bin()
            .arg("render")
            .arg(run.join("dataset"))
            .args(["--height", "160", "--from", "-x", "--out"])
            .arg(&back),
        "helperbones render --from -x",
    );
    assert!(out.contains("side view, from -X"), "{out}");
    assert_ne!(std::fs::read(&back).unwrap(), std::fs::read(&png).unwrap());
    // Refused with exit 2 and nothing written; returns the error text.
    let refused = |args: &[&str]| {
        let o = common::bin()
            .arg("render")
            .arg(run.join("dataset"))
            .args(args)
            .arg("--out")
            .arg(dir.path().join("no.png"))
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "render {args:?}");
        assert!(!dir.path().join("no.png").exists());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = refused(&["--from", "y"]);
    assert!(e.contains("--from"), "{e}");
    let e = refused(&["--dof", "elbow.rotateX"]);
    assert!(e.contains("elbow.rotateX") && e.contains("knee.rotateX"), "{e}");
}

/// A rig fitted from examples on a user's glTF: `generate --mesh data/gltf/RiggedSimple.glb`
/// (Bone_001 rotateX within +-60 degrees, 16 Latin-hypercube training poses + 4 validation +
/// 4 test, no muscles), `fit --helpers 2`, controllers (the controller stage's library call: the
/// CLI has no controller subcommand outside `run`), `export`, then the validator and three.js.
#[test]
fn export_riggedsimple_rig_fitted_from_examples_checked_by_validator_and_three() {
    let mesh = export_support::repo_root().join("data/gltf/RiggedSimple.glb");
    let dir = tempfile::tempdir().unwrap();
    // generate --mesh, fit and the controllers through the binary, as a user runs them on a
    // mesh of their own.
    let (ds_dir, _, rig_dir) = common::rig_of_user_mesh(dir.path(), &mesh, "Bone_001");
    let ds = rig::io::dataset_dir::read_dataset(&ds_dir).unwrap();
    assert_eq!(ds.role_counts(), (16, 4, 4));
    let rig = rig::io::rig_file::read_rig(&rig_dir.join("rig.json")).unwrap();
    assert_eq!(rig.helpers.len(), 2);
    assert_eq!(rig.controllers.len(), 2, "one controller per helper");
    let nonzero: usize = rig.controllers.iter().map(|c| c.nonzeros().iter().sum::<usize>()).sum();
    assert!(nonzero > 0, "the controllers must have terms");
    let report: Value =
        serde_json::from_slice(&std::fs::read(rig_dir.join("controller.json")).unwrap()).unwrap();
    assert_eq!(report["helpers"].as_array().map(|h| h.len()), Some(2), "{report}");
    let (glb, mel, json) = export(&rig_dir, dir.path(), 61);
    round_trip(&rig, &glb, &mel, &json);
    say(&format!(
        "RiggedSimple rig (generate --mesh, 16 LHS poses; fit; controller): {} vertices, {} helpers, \
         {nonzero} controller terms; GLB, MEL and sidecar round-trip",
        rig.bind.vertex_count(),
        rig.helpers.len()
    ));
    node_checks(&rig, &glb, 61, "RiggedSimple rig (generate --mesh, fit, controllers, export)");
}
