//! Export of the dynamic helper controllers (issue #18, item 5): the sidecar and the GLB's
//! `skin.extras` carry them (schema v3) and read back equal; bad v3 documents are errors naming
//! the field; a baked motion's helper keys are `Rig::step`'s (and differ from the static rig's);
//! the MEL and Blender scripts warn; a clip of a dataset of motion clips is found and baked; and
//! (with node) the Khronos validator accepts the baked GLB and `web/helperbones.js`'s `step()`
//! equals `Rig::step` within 1e-9 over a 100-frame motion.
mod export_support;

use export_support::{check_gltf, have_node, motion, rig_with_dynamics};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rig::io::controller_json::{controller_doc, parse_doc, parse_sidecar_str, to_json_string};
use rig::io::gltf::animation::{read_animations, TrackPath};
use rig::io::gltf::container::parse_glb;
use rig::io::gltf::export::{
    baked_channels, export_glb, export_glb_with, parse_exported_glb, write_glb_with, BakedMotion,
    GltfExportConfig, CLIP_NAME,
};
use rig::runtime::{helper_local, RigWorkspace};
use rig::{DynamicState, Rig};
use serde_json::Value;
use std::path::Path;

const FRAMES: usize = 100;

fn walk(r: &Rig) -> BakedMotion {
    BakedMotion {
        name: "walk".into(),
        poses: motion(&r.skeleton, FRAMES),
        fps: 30.0,
        source: "test motion".into(),
    }
}

/// What [`step_all`] records per frame.
struct Stepped {
    /// The helpers' skinning transforms.
    transforms: Vec<Vec<Isometry3<f64>>>,
    /// The channel offsets.
    offsets: Vec<Vec<[f64; 6]>>,
    /// The models' outputs `y`.
    outputs: Vec<Vec<f64>>,
}

/// `Rig::step` over `poses` from rest: per frame the helpers' skinning transforms, the
/// channel offsets and the models' outputs.
fn step_all(r: &Rig, poses: &[f64]) -> Stepped {
    let d = r.skeleton.dof_count();
    let mut st = DynamicState::new(r);
    let mut ws = RigWorkspace::new(r);
    let mut out = vec![Isometry3::identity(); r.helpers.len()];
    let (mut s, mut o, mut y) = (Vec::new(), Vec::new(), Vec::new());
    for pose in poses.chunks(d) {
        r.step(pose, 1.0 / 30.0, &mut st, &mut ws, &mut out).unwrap();
        s.push(out.clone());
        o.push(st.channel_offsets().to_vec());
        y.push(st.outputs().to_vec());
    }
    Stepped { transforms: s, offsets: o, outputs: y }
}

#[test]
fn sidecar_and_glb_carry_the_dynamics_and_read_back_equal() {
    let r = rig_with_dynamics();
    let doc = controller_doc(&r);
    assert_eq!(doc.version, 3);
    assert_eq!(doc.channels.len(), 6, "a rigid rig's v3 document has the six channels");
    let text = to_json_string(&doc);
    assert!(text.contains("\"dynamics\": [") && text.contains("\"input\": \"velocity\""), "{text}");
    assert!(text.contains("\"channel\": \"wy\""));
    let (_, parsed) = parse_sidecar_str(&text, Path::new("c.json")).unwrap();
    assert_eq!(parsed.dynamics, r.dynamics);
    assert_eq!(parsed.controllers, r.controllers);
    // Written to a file and read back too.
    let dir = tempfile::tempdir().unwrap();
    let sp = dir.path().join("rig.controllers.json");
    rig::io::controller_json::write_sidecar(&sp, &r).unwrap();
    let (_, from_file) = rig::io::controller_json::read_sidecar(&sp).unwrap();
    let mut back = r.clone();
    back.controllers = from_file.controllers;
    back.dynamics = from_file.dynamics;
    assert_eq!(back, r);
    // The v3 document is the static one plus the two keys.
    let mut st = r.clone();
    st.dynamics.clear();
    let mut stripped = doc.clone();
    stripped.version = 1;
    stripped.dynamic_model = None;
    stripped.dynamics.clear();
    assert_eq!(stripped, controller_doc(&st));
    // The GLB's skin extras: the same document, read back equal.
    let glb = export_glb(&r, &GltfExportConfig::default(), Path::new("t.glb")).unwrap();
    let g = parse_exported_glb(Path::new("t.glb"), &glb).unwrap();
    assert_eq!(g.doc, doc);
    assert_eq!(g.controllers.dynamics, r.dynamics);
    assert!(
        g.summary().contains("dynamic controller 1: 2 states, input Velocity"),
        "{}",
        g.summary()
    );
    // A scaling rig with dynamics keeps its "ls" channel and log-scale terms in v3.
    let mut sc = r.clone();
    let n = sc.controllers[1].terms.len();
    sc.controllers[1].log_scale = (0..n).map(|t| 0.01 * t as f64).collect();
    let d3 = controller_doc(&sc);
    assert_eq!((d3.version, d3.channels.last().map(String::as_str)), (3, Some("ls")));
    let (_, p3) = parse_sidecar_str(&to_json_string(&d3), Path::new("c.json")).unwrap();
    assert_eq!(p3.controllers, sc.controllers);
    assert_eq!(p3.dynamics, sc.dynamics);
}

#[test]
fn bad_dynamic_documents_name_the_field() {
    let r = rig_with_dynamics();
    let p = Path::new("c.json");
    let err =
        |doc: &rig::io::controller_json::ControllerDoc| parse_doc(doc, p).unwrap_err().to_string();
    let mut doc = controller_doc(&r);
    let n = doc.dynamics[0].states;
    doc.dynamics[0].a = (0..n * n).map(|i| if i % (n + 1) == 0 { 1.01 } else { 0.0 }).collect();
    let e = err(&doc);
    assert!(e.contains("dynamics[0]") && e.contains("spectral radius"), "{e}");
    let mut doc = controller_doc(&r);
    doc.dynamics[1].outputs[0].channel = "wq".into();
    assert!(err(&doc).contains("dynamics[1].outputs[0].channel"), "{}", err(&doc));
    let mut doc = controller_doc(&r);
    doc.dynamics[1].outputs[1].helper = 2;
    assert!(err(&doc).contains("dynamics[1].outputs[1].helper"), "{}", err(&doc));
    let mut doc = controller_doc(&r);
    doc.dynamics[0].inputs = 3;
    assert!(err(&doc).contains("dynamics[0].inputs"), "{}", err(&doc));
    let mut doc = controller_doc(&r);
    doc.dynamics[0].b.pop();
    let e = err(&doc);
    assert!(e.contains("dynamics[0]") && e.contains("entries of B"), "{e}");
    let mut doc = controller_doc(&r);
    doc.dynamics[0].input_vector = "u = theta".into();
    assert!(err(&doc).contains("dynamics[0].input_vector"), "{}", err(&doc));
    let mut doc = controller_doc(&r);
    doc.dynamics[1].index = 0;
    assert!(err(&doc).contains("dynamics[1].index"), "{}", err(&doc));
    let mut doc = controller_doc(&r);
    doc.version = 2;
    doc.channels.push("ls".into());
    let e = err(&doc);
    assert!(e.contains("dynamics") && e.contains("version 3"), "{e}");
    let mut doc = controller_doc(&r);
    doc.dynamic_model = Some("x = A x".into());
    assert!(err(&doc).contains("dynamic_model"), "{}", err(&doc));
    // A v3 document without the "ls" channel cannot carry a log-scale coefficient.
    let mut doc = controller_doc(&r);
    doc.helpers[0].terms[0].log_scale = Some(0.5);
    assert!(err(&doc).contains("helpers[0].terms[0].log_scale"), "{}", err(&doc));
    // Unknown keys in a dynamics entry.
    let text =
        to_json_string(&controller_doc(&r)).replacen("\"states\":", "\"rank\": 4, \"states\":", 1);
    assert!(parse_sidecar_str(&text, p).is_err());
    // Version 4 is refused.
    let mut doc = controller_doc(&r);
    doc.version = 4;
    assert!(err(&doc).contains("version 4"), "{}", err(&doc));
}

/// Skinning transform of helper `h` from a GLB key: `W_p(theta) T(t) R(q) B_h^-1`.
fn key_transform(
    r: &Rig,
    world: &[Isometry3<f64>],
    h: usize,
    t: &[f64],
    q: &[f64],
) -> Isometry3<f64> {
    let l = Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2])),
    );
    world[r.helpers[h].parent] * l * r.helpers[h].rest.inverse()
}

fn iso_dev(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    ((a.translation.vector - b.translation.vector).norm(), a.rotation.angle_to(&b.rotation))
}

#[test]
fn baked_clip_keys_are_rig_step_and_differ_from_the_static_rig() {
    let r = rig_with_dynamics();
    let m = walk(&r);
    let glb =
        export_glb_with(&r, &GltfExportConfig::default(), Some(&m), Path::new("t.glb")).unwrap();
    let c = parse_glb(Path::new("t.glb"), &glb).unwrap();
    let anims = read_animations(&c).unwrap();
    assert_eq!(anims.len(), 2);
    assert_eq!(anims[0].name, CLIP_NAME);
    assert_eq!(anims[1].name, "walk");
    let back = parse_exported_glb(Path::new("t.glb"), &glb).unwrap();
    let baked = back.baked.as_ref().unwrap();
    assert!(baked.dynamic);
    assert_eq!(baked.poses, m.poses, "the poses are in the extras exactly");
    assert_eq!(baked.times.len(), FRAMES);
    assert_eq!(back.clip_times.len(), 121, "the range-of-motion clip is still there");
    let Stepped { transforms: steps, offsets, .. } = step_all(&r, &m.poses);
    let mut st = r.clone();
    st.dynamics.clear();
    let static_steps = step_all(&st, &m.poses).transforms;
    let j = r.skeleton.joint_count();
    let d = r.skeleton.dof_count();
    let h_height = r.bind.height();
    let mut world = vec![Isometry3::identity(); j];
    let (mut worst_t, mut worst_r, mut jiggle) = (0.0f64, 0.0f64, 0.0f64);
    let a = &anims[1];
    for h in 0..r.helpers.len() {
        let tr =
            a.tracks.iter().find(|t| t.node == j + h && t.path == TrackPath::Translation).unwrap();
        let ro =
            a.tracks.iter().find(|t| t.node == j + h && t.path == TrackPath::Rotation).unwrap();
        assert_eq!(tr.times.len(), FRAMES);
        for f in 0..FRAMES {
            assert!((tr.times[f] - f as f64 / 30.0).abs() < 1e-6);
            r.skeleton.world_transforms(&m.poses[f * d..(f + 1) * d], &mut world).unwrap();
            let k = key_transform(
                &r,
                &world,
                h,
                &tr.values[3 * f..3 * f + 3],
                &ro.values[4 * f..4 * f + 4],
            );
            let (dt, dr) = iso_dev(&k, &steps[f][h]);
            worst_t = worst_t.max(dt);
            worst_r = worst_r.max(dr);
            jiggle = jiggle.max(iso_dev(&steps[f][h], &static_steps[f][h]).0);
        }
    }
    eprintln!(
        "baked keys vs Rig::step over {FRAMES} frames: translation {:.2e} of the height, rotation \
         {worst_r:.2e} rad; the dynamics move helpers by up to {:.2e} of the height",
        worst_t / h_height,
        jiggle / h_height
    );
    // f32 keys: about 1e-7 relative.
    assert!(worst_t < 1e-6 * h_height, "translation keys deviate by {worst_t}");
    assert!(worst_r < 1e-5, "rotation keys deviate by {worst_r} rad");
    assert!(jiggle > 1e-3 * h_height, "the dynamic controllers must move the helpers ({jiggle})");
    // The offsets die out once the pose is held (the last quarter): the models are stable.
    let late: f64 = offsets[FRAMES - 1].iter().flatten().map(|x| x.abs()).fold(0.0, f64::max);
    let peak: f64 = offsets.iter().flatten().flatten().map(|x| x.abs()).fold(0.0, f64::max);
    assert!(late < 0.2 * peak, "offsets at rest {late} vs peak {peak}");
    // baked_channels is the static polynomial plus Rig::step's offsets.
    let ch = baked_channels(&r, &m.poses, 30.0).unwrap();
    for f in [0, 17, FRAMES - 1] {
        for h in 0..r.helpers.len() {
            let s = r.controllers[h].channels(&m.poses[f * d..(f + 1) * d]);
            for k in 0..6 {
                assert!((ch[f * r.helpers.len() + h][k] - s[k] - offsets[f][h][k]).abs() < 1e-15);
            }
        }
    }
    // The range-of-motion clip is the static rig's: the same keys as the static rig's GLB.
    let sglb = export_glb(&st, &GltfExportConfig::default(), Path::new("s.glb")).unwrap();
    let sa = read_animations(&parse_glb(Path::new("s.glb"), &sglb).unwrap()).unwrap();
    assert_eq!(sa[0].tracks, anims[0].tracks);
    // The static rig baked: its keys are the static channels (no dynamic part).
    let sb = export_glb_with(
        &st,
        &GltfExportConfig { clip_frames: 0, ..Default::default() },
        Some(&m),
        Path::new("s.glb"),
    )
    .unwrap();
    let sback = parse_exported_glb(Path::new("s.glb"), &sb).unwrap();
    assert!(sback.clip_times.is_empty());
    assert!(!sback.baked.as_ref().unwrap().dynamic);
}

#[test]
fn bad_bakes_are_errors_naming_the_field() {
    let r = rig_with_dynamics();
    let cfg = GltfExportConfig::default();
    let p = Path::new("b.glb");
    let e = export_glb_with(&r, &cfg, Some(&BakedMotion { fps: 24.0, ..walk(&r) }), p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("bake.fps") && e.contains("dynamic controller 0"), "{e}");
    let e = export_glb_with(&r, &cfg, Some(&BakedMotion { name: CLIP_NAME.into(), ..walk(&r) }), p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("bake.name"), "{e}");
    let mut m = walk(&r);
    m.poses.pop();
    let e = export_glb_with(&r, &cfg, Some(&m), p).unwrap_err().to_string();
    assert!(e.contains("bake.poses"), "{e}");
    let mut m = walk(&r);
    m.poses[7] = f64::NAN;
    let e = export_glb_with(&r, &cfg, Some(&m), p).unwrap_err().to_string();
    assert!(e.contains("bake.poses") && e.contains("frame 2"), "{e}");
    // A static rig bakes at any rate.
    let mut st = r.clone();
    st.dynamics.clear();
    export_glb_with(&st, &cfg, Some(&BakedMotion { fps: 24.0, ..walk(&r) }), p).unwrap();
}

#[test]
fn maya_and_blender_scripts_warn_about_the_dynamics() {
    let r = rig_with_dynamics();
    let w = rig::io::maya::dynamics_warning(&r, "x.mel").unwrap();
    assert!(w.contains("2 dynamic") && w.contains("--bake-clip"), "{w}");
    let mel = rig::io::maya::mel_script(&r, &Default::default()).unwrap();
    assert!(
        mel.contains("// WARNING: this script drives the helpers with the static controllers only")
    );
    assert!(
        mel.trim_end().ends_with("--bake-clip DATASET[:CLIP] or POSES.csv) and import its keys\";"),
        "{}",
        &mel[mel.len() - 300..]
    );
    let py = rig::io::blender::blender_script(&r, &Default::default()).unwrap();
    assert!(py.contains("# WARNING: this script drives the helpers"));
    assert!(py.contains("print(\"helperbones: warning: \" + \"this script drives"));
    let mut st = r.clone();
    st.dynamics.clear();
    assert!(rig::io::maya::dynamics_warning(&st, "x.mel").is_none());
    assert!(!rig::io::maya::mel_script(&st, &Default::default()).unwrap().contains("WARNING"));
    // Otherwise the scripts are the static rig's (the same expressions).
    let smel = rig::io::maya::mel_script(&st, &Default::default()).unwrap();
    let strip = |s: &str| {
        s.lines()
            .filter(|l| !l.contains("WARNING") && !l.starts_with("warning "))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(strip(&mel), strip(&smel));
}

#[test]
fn a_dataset_clip_is_found_and_baked() {
    use rig::io::clip_poses::{baked_motion, read_dataset_clip, write_baked_test_clip, BAKED_FILE};
    let r = rig_with_dynamics();
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("dataset");
    let want = export_support::clip_dataset(&r, &ds, FRAMES);
    let c = read_dataset_clip(&ds, None).unwrap();
    assert_eq!((c.clip, c.role, c.fps), (2, Some(rig::Role::Test), Some(30.0)));
    assert_eq!(c.poses, want);
    assert_eq!(read_dataset_clip(&ds, Some(3)).unwrap().frame_count(), 20);
    let e = read_dataset_clip(&ds, Some(9)).unwrap_err().to_string();
    assert!(e.contains("no clip 9"), "{e}");
    let m = baked_motion(&r, &format!("{}:1", ds.display()), 30.0).unwrap();
    assert_eq!((m.name.as_str(), m.poses.len()), ("clip_1", 10 * r.skeleton.dof_count()));
    assert!(m.source.contains("clip 1 (validation)"), "{}", m.source);
    let e = baked_motion(&r, &format!("{}:x", ds.display()), 30.0).unwrap_err().to_string();
    assert!(e.contains("not a clip number"), "{e}");
    // The pipeline's export stage: the first test clip, baked by Rig::step, no range of motion.
    let out = dir.path().join("export");
    std::fs::create_dir(&out).unwrap();
    assert_eq!(
        write_baked_test_clip(&r, &ds, &GltfExportConfig::default(), &out).unwrap(),
        Some(BAKED_FILE)
    );
    let g = rig::io::gltf::export::read_exported_glb(&out.join(BAKED_FILE)).unwrap();
    assert!(g.clip_times.is_empty());
    let b = g.baked.unwrap();
    assert_eq!((b.name.as_str(), b.dynamic, b.poses.clone()), ("clip_2", true, want.clone()));
    assert_eq!(b.source, "dataset clip 2 (test)");
    // The same dataset elsewhere bakes the same bytes (a run folder's outputs do not depend on
    // where it is: `helperbones verify` redoes a run in another folder).
    let moved = dir.path().join("elsewhere");
    std::fs::create_dir(&moved).unwrap();
    std::fs::rename(&ds, moved.join("dataset")).unwrap();
    let out3 = dir.path().join("export3");
    std::fs::create_dir(&out3).unwrap();
    write_baked_test_clip(&r, &moved.join("dataset"), &GltfExportConfig::default(), &out3).unwrap();
    assert_eq!(
        std::fs::read(out.join(BAKED_FILE)).unwrap(),
        std::fs::read(out3.join(BAKED_FILE)).unwrap()
    );
    std::fs::rename(moved.join("dataset"), &ds).unwrap();
    // A static rig: nothing written.
    let mut st = r.clone();
    st.dynamics.clear();
    let out2 = dir.path().join("export2");
    std::fs::create_dir(&out2).unwrap();
    assert_eq!(write_baked_test_clip(&st, &ds, &GltfExportConfig::default(), &out2).unwrap(), None);
    assert!(!out2.join(BAKED_FILE).exists());
    // A poses CSV at the models' rate.
    let csv = dir.path().join("jump.csv");
    let d = r.skeleton.dof_count();
    rig::io::poses_csv::write_poses_csv(&csv, &r.skeleton.dof_names(), 5, &want[..5 * d]).unwrap();
    let m = baked_motion(&r, csv.to_str().unwrap(), 24.0).unwrap();
    assert_eq!((m.name.as_str(), m.fps, m.poses.len()), ("jump", 30.0, 5 * d));
    // A CSV of other DOFs is refused, naming them.
    let names = r.skeleton.dof_names();
    let bad = dir.path().join("two.csv");
    rig::io::poses_csv::write_poses_csv(&bad, &names[..2], 1, &[0.0, 0.0]).unwrap();
    let e = baked_motion(&r, bad.to_str().unwrap(), 24.0).unwrap_err().to_string();
    assert!(e.contains("two.csv") && e.contains("dofs"), "{e}");
}

#[test]
fn khronos_validator_accepts_the_baked_glb_and_js_step_equals_rust_step() {
    if !have_node("khronos_validator_accepts_the_baked_glb_and_js_step_equals_rust_step") {
        return;
    }
    let r = rig_with_dynamics();
    let m = walk(&r);
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("rig.glb");
    write_glb_with(&glb, &r, &GltfExportConfig { clip_frames: 21, ..Default::default() }, Some(&m))
        .unwrap();
    let out = check_gltf(&["validate", glb.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "glTF-Validator reported errors or warnings");
    for line in text.lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        assert_eq!((v["errors"].as_u64(), v["warnings"].as_u64()), (Some(0), Some(0)), "{line}");
    }
    // helperbones.js step() under Node, on the same GLB.
    let d = r.skeleton.dof_count();
    let poses: Vec<Vec<f64>> = m.poses.chunks(d).map(|c| c.to_vec()).collect();
    let pj = dir.path().join("poses.json");
    std::fs::write(&pj, serde_json::json!({ "poses": poses }).to_string()).unwrap();
    let oj = dir.path().join("step.json");
    let o = std::process::Command::new("node")
        .arg(export_support::repo_root().join("scripts/js/step-check.mjs"))
        .args([&glb, &pj, &oj])
        .output()
        .unwrap();
    eprintln!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "step-check.mjs failed");
    let v: Value = serde_json::from_slice(&std::fs::read(&oj).unwrap()).unwrap();
    assert_eq!(v["same_arrays"], true, "step() replaced the state's arrays");
    assert_eq!(v["reset_repeats"], true, "resetState then step differs from the first step");
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), FRAMES);
    let Stepped { offsets, outputs: ys, .. } = step_all(&r, &m.poses);
    let ws = RigWorkspace::new(&r);
    let nums = |x: &Value| -> Vec<f64> {
        x.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
    };
    let (mut worst_y, mut worst_o, mut worst_t, mut worst_q, mut peak) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (f, fr) in frames.iter().enumerate() {
        let (jo, jy) = (nums(&fr["offsets"]), nums(&fr["y"]));
        assert_eq!(jy.len(), ys[f].len());
        for (a, b) in jy.iter().zip(&ys[f]) {
            worst_y = worst_y.max((a - b).abs());
            peak = peak.max(b.abs());
        }
        let (jp, jq) = (nums(&fr["positions"]), nums(&fr["quaternions"]));
        let pose = &m.poses[f * d..(f + 1) * d];
        for h in 0..r.helpers.len() {
            let mut c = r.controllers[h].channels(pose);
            for k in 0..6 {
                worst_o = worst_o.max((jo[6 * h + k] - offsets[f][h][k]).abs());
                c[k] += offsets[f][h][k];
            }
            let l = helper_local(&ws.helper_rest_local()[h], &c);
            let t = Vector3::new(jp[3 * h], jp[3 * h + 1], jp[3 * h + 2]);
            worst_t = worst_t.max((t - l.translation.vector).norm());
            let q = &jq[4 * h..4 * h + 4];
            let lq = l.rotation;
            let minus = ((q[0] - lq.i).powi(2)
                + (q[1] - lq.j).powi(2)
                + (q[2] - lq.k).powi(2)
                + (q[3] - lq.w).powi(2))
            .sqrt();
            let plus = ((q[0] + lq.i).powi(2)
                + (q[1] + lq.j).powi(2)
                + (q[2] + lq.k).powi(2)
                + (q[3] + lq.w).powi(2))
            .sqrt();
            worst_q = worst_q.max(minus.min(plus));
        }
    }
    eprintln!(
        "helperbones.js step() (three.js r{}) vs Rig::step over {FRAMES} frames: outputs y {worst_y:.2e} \
         (largest |y| {peak:.3}), channel offsets {worst_o:.2e}, helper translations {worst_t:.2e} m, \
         quaternions {worst_q:.2e} (limit 1e-9)",
        v["three"].as_str().unwrap_or("?")
    );
    assert!(peak > 1e-3, "the motion must excite the dynamics ({peak})");
    assert!(worst_y < 1e-9 && worst_o < 1e-9, "y {worst_y}, offsets {worst_o}");
    assert!(worst_t < 1e-9 && worst_q < 1e-9, "translations {worst_t}, quaternions {worst_q}");
}
