//! glTF export: structure, weights, clip, controllers in extras, read-back, and (when node is
//! installed) the Khronos validator and three.js's skinning against `Rig::deform`.
mod export_support;

use export_support::{have_node, rig, rig_with};
use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3};
use rig::io::controller_json;
use rig::io::gltf::container::parse_glb;
use rig::io::gltf::export::{
    export_glb, parse_exported_glb, range_of_motion, write_glb, GltfExportConfig,
};
use rig::model::{Rig, SparseWeights};
use rig::runtime::{skin, BoneMatrix, RigWorkspace};
use serde_json::Value;
use std::path::Path;

fn export(rig: &Rig, frames: usize) -> Vec<u8> {
    export_glb(
        rig,
        &GltfExportConfig { clip_frames: frames, ..Default::default() },
        Path::new("t.glb"),
    )
    .unwrap()
}

fn arr(v: &Value, n: usize, default: &[f64]) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().map(|x| x.as_f64().unwrap()).collect())
        .unwrap_or_else(|| default.to_vec())
        .into_iter()
        .take(n)
        .collect()
}

/// Skinned positions computed from the GLB's own content (node TRS, the clip's keys at `frame`,
/// inverse bind matrices, JOINTS_0/WEIGHTS_0) with the crate's LBS kernel.
fn glb_positions(bytes: &[u8], frame: Option<usize>) -> Vec<Vector3<f64>> {
    let g = parse_glb(Path::new("t.glb"), bytes).unwrap();
    let nodes = g.json["nodes"].as_array().unwrap();
    let n = nodes.len();
    let mut trs: Vec<(Vector3<f64>, UnitQuaternion<f64>)> = nodes
        .iter()
        .map(|nd| {
            let t = arr(&nd["translation"], 3, &[0.0; 3]);
            let r = arr(&nd["rotation"], 4, &[0.0, 0.0, 0.0, 1.0]);
            assert!(nd.get("scale").is_none() && nd.get("matrix").is_none());
            (
                Vector3::new(t[0], t[1], t[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(r[3], r[0], r[1], r[2])),
            )
        })
        .collect();
    if let Some(f) = frame {
        let anim = &g.json["animations"][0];
        for ch in anim["channels"].as_array().unwrap() {
            let s = &anim["samplers"][ch["sampler"].as_u64().unwrap() as usize];
            assert_eq!(s["interpolation"], "LINEAR");
            let out = g.accessor_f32(s["output"].as_u64().unwrap() as usize).unwrap().1;
            let node = ch["target"]["node"].as_u64().unwrap() as usize;
            match ch["target"]["path"].as_str().unwrap() {
                "translation" => {
                    trs[node].0 = Vector3::new(
                        out[3 * f] as f64,
                        out[3 * f + 1] as f64,
                        out[3 * f + 2] as f64,
                    )
                }
                "rotation" => {
                    let q = &out[4 * f..4 * f + 4];
                    trs[node].1 = UnitQuaternion::from_quaternion(Quaternion::new(
                        q[3] as f64,
                        q[0] as f64,
                        q[1] as f64,
                        q[2] as f64,
                    ));
                }
                other => panic!("unexpected path {other}"),
            }
        }
    }
    let mut parent = vec![None; n];
    for (p, nd) in nodes.iter().enumerate() {
        for c in nd["children"].as_array().into_iter().flatten() {
            parent[c.as_u64().unwrap() as usize] = Some(p);
        }
    }
    fn world(
        i: usize,
        parent: &[Option<usize>],
        trs: &[(Vector3<f64>, UnitQuaternion<f64>)],
    ) -> Matrix4<f64> {
        let local = nalgebra::Isometry3::from_parts(trs[i].0.into(), trs[i].1).to_homogeneous();
        match parent[i] {
            Some(p) => world(p, parent, trs) * local,
            None => local,
        }
    }
    let skin_j = &g.json["skins"][0];
    let ibm = g.accessor_f32(skin_j["inverseBindMatrices"].as_u64().unwrap() as usize).unwrap().1;
    let bones: Vec<BoneMatrix> = skin_j["joints"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
        .map(|(a, j)| {
            let m = Matrix4::from_column_slice(
                &ibm[16 * a..16 * a + 16].iter().map(|&x| x as f64).collect::<Vec<_>>(),
            );
            let s = world(j.as_u64().unwrap() as usize, &parent, &trs) * m;
            BoneMatrix {
                rotation: Matrix3::from(s.fixed_view::<3, 3>(0, 0)),
                translation: s.fixed_view::<3, 1>(0, 3).into(),
            }
        })
        .collect();
    let attrs = &g.json["meshes"][0]["primitives"][0]["attributes"];
    let pos = g.accessor_f32(attrs["POSITION"].as_u64().unwrap() as usize).unwrap().1;
    let bind: Vec<Vector3<f64>> =
        pos.chunks(3).map(|c| Vector3::new(c[0] as f64, c[1] as f64, c[2] as f64)).collect();
    let j4 = g.accessor_u32(attrs["JOINTS_0"].as_u64().unwrap() as usize).unwrap().1;
    let w4 = g.accessor_f32(attrs["WEIGHTS_0"].as_u64().unwrap() as usize).unwrap().1;
    let w =
        SparseWeights { influences: 4, bones: j4, weights: w4.iter().map(|&x| x as f64).collect() };
    let mut out = vec![Vector3::zeros(); bind.len()];
    skin(&bind, &w, &bones, &mut out);
    out
}

fn deform(rig: &Rig, pose: &[f64]) -> Vec<Vector3<f64>> {
    let mut ws = RigWorkspace::new(rig);
    let mut out = vec![Vector3::zeros(); rig.bind.vertex_count()];
    rig.deform(pose, &mut ws, &mut out).unwrap();
    out
}

fn max_dev(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max)
}

#[test]
fn layout_follows_the_rules() {
    let r = rig();
    let bytes = export(&r, 61);
    let g = parse_glb(Path::new("t.glb"), &bytes).unwrap();
    let j = &g.json;
    let (jc, hc) = (r.skeleton.joint_count(), r.helpers.len());
    // skin.joints = primaries then helpers; helper nodes are children of their parent joints.
    let joints: Vec<u64> =
        j["skins"][0]["joints"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    assert_eq!(joints, (0..(jc + hc) as u64).collect::<Vec<_>>());
    for (h, hb) in r.helpers.iter().enumerate() {
        let node = &j["nodes"][jc + h];
        assert_eq!(node["name"], hb.name.as_str());
        assert_eq!(node["extras"]["helperbones"]["role"], "helper");
        assert_eq!(node["extras"]["helperbones"]["index"], h);
        let kids = j["nodes"][hb.parent]["children"].as_array().unwrap();
        assert!(
            kids.contains(&Value::from(jc + h)),
            "helper {h} is not a child of joint {}",
            hb.parent
        );
    }
    // The skinned mesh node is a scene root without a transform.
    let mesh_node = jc + hc;
    let mn = &j["nodes"][mesh_node];
    assert_eq!(mn["skin"], 0);
    for k in ["translation", "rotation", "scale", "matrix"] {
        assert!(mn.get(k).is_none(), "mesh node has {k}");
    }
    assert!(j["scenes"][0]["nodes"].as_array().unwrap().contains(&Value::from(mesh_node)));
    // Inverse bind matrices invert the rest world transforms.
    let ibm =
        g.accessor_f32(j["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize).unwrap().1;
    let rest = r.skeleton.rest_world_transforms();
    let mut worlds: Vec<_> = rest.iter().map(|t| t.to_homogeneous()).collect();
    worlds.extend(r.helpers.iter().map(|h| h.rest.to_homogeneous()));
    for (a, w) in worlds.iter().enumerate() {
        let m = Matrix4::from_column_slice(
            &ibm[16 * a..16 * a + 16].iter().map(|&x| x as f64).collect::<Vec<_>>(),
        );
        assert!((m * w - Matrix4::identity()).abs().max() < 1e-6, "bone {a}");
    }
    // Weights: sorted, f32 sums exactly 1, zero slots use joint 0.
    let attrs = &j["meshes"][0]["primitives"][0]["attributes"];
    let w4 = g.accessor_f32(attrs["WEIGHTS_0"].as_u64().unwrap() as usize).unwrap().1;
    let j4 = g.accessor_u32(attrs["JOINTS_0"].as_u64().unwrap() as usize).unwrap().1;
    for (i, (w, jj)) in w4.chunks(4).zip(j4.chunks(4)).enumerate() {
        let s: f32 = w.iter().sum();
        // Exactly 1 in f32 where moving the largest weight can reach it, else one f32 ulp off.
        assert!((s - 1.0).abs() <= f32::EPSILON, "vertex {i}: {w:?}");
        assert!(
            (w.iter().map(|&x| x as f64).sum::<f64>() - 1.0).abs() <= 2e-7,
            "vertex {i}: {w:?}"
        );
        assert!(w.windows(2).all(|p| p[0] >= p[1]), "vertex {i} not sorted: {w:?}");
        for s in 0..4 {
            if w[s] == 0.0 {
                assert_eq!(jj[s], 0, "vertex {i} slot {s}");
            }
        }
    }
    // The clip: LINEAR, quaternion tracks in one hemisphere, helpers animated.
    let anim = &j["animations"][0];
    let mut helper_tracks = 0;
    for ch in anim["channels"].as_array().unwrap() {
        let s = &anim["samplers"][ch["sampler"].as_u64().unwrap() as usize];
        assert_eq!(s["interpolation"], "LINEAR");
        let node = ch["target"]["node"].as_u64().unwrap() as usize;
        helper_tracks += (node >= jc) as usize;
        if ch["target"]["path"] == "rotation" {
            let q = g.accessor_f32(s["output"].as_u64().unwrap() as usize).unwrap().1;
            for f in 1..q.len() / 4 {
                let dot: f32 = (0..4).map(|c| q[4 * f + c] * q[4 * (f - 1) + c]).sum();
                assert!(dot >= 0.0, "node {node} frame {f}: dot {dot}");
            }
        }
    }
    assert_eq!(helper_tracks, 2 * hc);
    // gltf (the crate) reads it too.
    let doc = gltf::Gltf::from_slice(&bytes).unwrap();
    assert_eq!(doc.skins().next().unwrap().joints().count(), jc + hc);
}

#[test]
fn weights_and_controllers_round_trip() {
    let r = rig();
    let bytes = export(&r, 31);
    let back = parse_exported_glb(Path::new("t.glb"), &bytes).unwrap();
    assert_eq!(back.controllers.controllers, r.controllers, "coefficients must round-trip exactly");
    assert_eq!(back.primary_count, 3);
    assert_eq!(back.bone_names, vec!["hip", "knee", "ankle", "helper1", "helper2"]);
    assert_eq!(back.weights.vertex_count(), r.bind.vertex_count());
    for i in 0..r.bind.vertex_count() {
        let mut got: Vec<(u32, f64)> = back.weights.vertex(i).filter(|s| s.1 > 0.0).collect();
        let mut want: Vec<(u32, f64)> = r.weights.vertex(i).filter(|s| s.1 > 0.0).collect();
        got.sort_by_key(|s| s.0);
        want.sort_by_key(|s| s.0);
        assert_eq!(got.len(), want.len(), "vertex {i}");
        for (g, w) in got.iter().zip(&want) {
            assert_eq!(g.0, w.0);
            assert!((g.1 - w.1).abs() < 1e-7, "vertex {i}: {} vs {}", g.1, w.1);
        }
    }
    let summary = back.summary();
    assert!(
        summary.contains("3 primary joints, 2 helpers") && summary.contains("knee.rotateX^2"),
        "{summary}"
    );
    // The clip's poses are the range-of-motion path.
    assert_eq!(back.clip_poses, range_of_motion(&r.skeleton, 31));
    assert_eq!(back.clip_times.len(), 31);
    // skin.extras is the sidecar document.
    let sidecar = controller_json::controller_doc(&r);
    assert_eq!(back.doc, sidecar);
    // Through a file, and the sidecar through its file.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.glb");
    write_glb(&p, &r, &GltfExportConfig::default()).unwrap();
    let back = rig::io::gltf::export::read_exported_glb(&p).unwrap();
    assert_eq!(back.controllers.controllers, r.controllers);
    let sp = dir.path().join("r.json");
    controller_json::write_sidecar(&sp, &r).unwrap();
    let (_, parsed) = controller_json::read_sidecar(&sp).unwrap();
    assert_eq!(parsed.controllers, r.controllers);
    controller_json::check_against(&parsed, &r.skeleton, &sp).unwrap();
}

#[test]
fn glb_content_skins_like_rig_deform() {
    let r = rig();
    let frames = 41;
    let bytes = export(&r, frames);
    let poses = range_of_motion(&r.skeleton, frames);
    let d = r.skeleton.dof_count();
    let h = r.bind.height();
    // The bind pose without the clip.
    assert!(max_dev(&glb_positions(&bytes, None), &r.bind.positions) < 1e-6 * h);
    let mut worst: f64 = 0.0;
    let mut moved: f64 = 0.0;
    for f in 0..frames {
        let ours = deform(&r, &poses[f * d..(f + 1) * d]);
        let theirs = glb_positions(&bytes, Some(f));
        worst = worst.max(max_dev(&ours, &theirs));
        moved = moved.max(max_dev(&ours, &r.bind.positions));
    }
    eprintln!(
        "glb content vs Rig::deform over {frames} frames: max deviation / height = {:.3e}",
        worst / h
    );
    assert!(worst < 1e-5 * h, "max deviation {worst} vs height {h}");
    assert!(moved > 0.2 * h, "the clip must bend the rig ({moved})");
}

#[test]
fn several_roots_get_a_common_root() {
    let mut r = rig_with(5, 6);
    r.skeleton.joints[2].parent = None;
    r.skeleton.joints[2].translation = Vector3::new(0.0, 0.0, 0.0);
    r.validate().unwrap();
    let bytes = export(&r, 11);
    let g = parse_glb(Path::new("t.glb"), &bytes).unwrap();
    let joints = g.json["skins"][0]["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 6);
    let extra = joints[5].as_u64().unwrap() as usize;
    assert_eq!(g.json["nodes"][extra]["name"], "helperbones_root");
    let back = parse_exported_glb(Path::new("t.glb"), &bytes).unwrap();
    assert_eq!(back.bone_names.len(), 5);
    let poses = range_of_motion(&r.skeleton, 11);
    let ours = deform(&r, &poses[5 * 3..6 * 3]);
    assert!(max_dev(&ours, &glb_positions(&bytes, Some(5))) < 1e-5 * r.bind.height());
}

#[test]
fn more_than_256_bones_use_u16_joints() {
    use rig::skeleton::{Channel, Dof, Joint, Skeleton};
    let n: usize = 300;
    let joints = (0..n)
        .map(|j| Joint {
            name: format!("j{j}"),
            parent: j.checked_sub(1),
            translation: Vector3::new(0.0, if j == 0 { 0.0 } else { 0.01 }, 0.0),
            orient: UnitQuaternion::identity(),
        })
        .collect();
    let dofs = (0..n)
        .step_by(50)
        .map(|j| Dof { joint: j, channel: Channel::RotateZ, lower: -0.3, upper: 0.3 })
        .collect();
    let skeleton = Skeleton { joints, dofs };
    let positions: Vec<Vector3<f64>> =
        (0..n).map(|j| Vector3::new(0.05, 0.01 * j as f64, 0.0)).collect();
    let bones: Vec<u32> = (0..n as u32).flat_map(|j| [j, j.saturating_sub(1), 0, 0]).collect();
    let weights: Vec<f64> = (0..n)
        .flat_map(|j| if j == 0 { [1.0, 0.0, 0.0, 0.0] } else { [0.7, 0.3, 0.0, 0.0] })
        .collect();
    let r = Rig {
        skeleton,
        bind: rig::Mesh { positions, triangles: vec![] },
        helpers: vec![],
        weights: SparseWeights { influences: 4, bones, weights },
        controllers: vec![],
        dynamics: Vec::new(),
    };
    r.validate().unwrap();
    let bytes = export(&r, 9);
    let g = parse_glb(Path::new("t.glb"), &bytes).unwrap();
    let ja =
        g.json["meshes"][0]["primitives"][0]["attributes"]["JOINTS_0"].as_u64().unwrap() as usize;
    assert_eq!(g.json["accessors"][ja]["componentType"], 5123);
    let poses = range_of_motion(&r.skeleton, 9);
    let d = r.skeleton.dof_count();
    let ours = deform(&r, &poses[2 * d..3 * d]);
    assert!(max_dev(&ours, &glb_positions(&bytes, Some(2))) < 1e-5 * r.bind.height());
    assert!(max_dev(&ours, &r.bind.positions) > 0.05 * r.bind.height());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let mut r = rig();
    r.weights.bones[0] = 99;
    let e =
        export_glb(&r, &GltfExportConfig::default(), Path::new("bad.glb")).unwrap_err().to_string();
    assert!(e.contains("bad.glb") && e.contains("bone 99"), "{e}");
    let r = rig();
    let e =
        export_glb(&r, &GltfExportConfig { fps: 0.0, ..Default::default() }, Path::new("bad.glb"))
            .unwrap_err()
            .to_string();
    assert!(e.contains("fps"), "{e}");
    let mut r = rig();
    r.controllers[1].coefficients[0][2] = f64::NAN;
    assert!(export_glb(&r, &GltfExportConfig::default(), Path::new("bad.glb")).is_err());
    // Reading back a GLB that is not ours names what is missing.
    let bytes = export(&rig(), 5);
    let g = parse_glb(Path::new("t.glb"), &bytes).unwrap();
    let mut j2 = g.json.clone();
    j2["skins"][0].as_object_mut().unwrap().remove("extras");
    let mut text = serde_json::to_vec(&j2).unwrap();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let mut out = Vec::new();
    let total = 12 + 8 + text.len() + 8 + g.bin.len();
    out.extend_from_slice(&0x4654_6C67u32.to_le_bytes());
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(&0x4E4F_534Au32.to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&(g.bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&0x004E_4942u32.to_le_bytes());
    out.extend_from_slice(&g.bin);
    let e = parse_exported_glb(Path::new("foreign.glb"), &out).unwrap_err().to_string();
    assert!(e.contains("foreign.glb") && e.contains("skins[0].extras"), "{e}");
}

use export_support::check_gltf;

#[test]
fn khronos_validator_and_three_js_agree() {
    if !have_node("khronos_validator_and_three_js_agree") {
        return;
    }
    let r = rig();
    let dir = tempfile::tempdir().unwrap();
    let frames = 41;
    let glb = dir.path().join("rig.glb");
    write_glb(&glb, &r, &GltfExportConfig { clip_frames: frames, ..Default::default() }).unwrap();
    // A multi-root rig too (the extra common root).
    let mut r2 = rig_with(5, 6);
    r2.skeleton.joints[2].parent = None;
    let glb2 = dir.path().join("roots.glb");
    write_glb(&glb2, &r2, &GltfExportConfig { clip_frames: 11, ..Default::default() }).unwrap();
    let out = check_gltf(&["validate", glb.to_str().unwrap(), glb2.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "glTF-Validator reported errors or warnings");
    for line in text.lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        assert_eq!((v["errors"].as_u64(), v["warnings"].as_u64()), (Some(0), Some(0)), "{line}");
    }
    // three.js poses the clip at several key frames.
    let json = dir.path().join("three.json");
    let fr = ["0", "7", "13", "20", "29", "40"];
    let mut args = vec!["pose", glb.to_str().unwrap(), json.to_str().unwrap()];
    args.extend(fr);
    let out = check_gltf(&args);
    eprintln!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "three.js script failed");
    let v: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let poses = range_of_motion(&r.skeleton, frames);
    let d = r.skeleton.dof_count();
    let h = r.bind.height();
    let mut worst: f64 = 0.0;
    let mut moved: f64 = 0.0;
    for fr in v["frames"].as_array().unwrap() {
        let f = fr["frame"].as_u64().unwrap() as usize;
        let p: Vec<f64> =
            fr["positions"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let theirs: Vec<Vector3<f64>> =
            p.chunks(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
        let ours = deform(&r, &poses[f * d..(f + 1) * d]);
        worst = worst.max(max_dev(&ours, &theirs));
        moved = moved.max(max_dev(&ours, &r.bind.positions));
    }
    assert_eq!(v["frames"].as_array().unwrap().len(), fr.len());
    eprintln!(
        "three.js {} vs Rig::deform at {} frames: max deviation / height = {:.3e} (moved {:.3})",
        v["three"],
        fr.len(),
        worst / h,
        moved / h
    );
    assert!(worst < 1e-5 * h, "three.js deviates by {worst} (height {h})");
    assert!(moved > 0.2 * h);
}
