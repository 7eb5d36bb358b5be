//! glTF: bind.glb round trip and reading the shared sample models.
mod common;
#[path = "export_support/mod.rs"]
mod export_support;
use common::*;
use rig::io::gltf::{read_skinned, write_bind_glb};
use rig::SparseWeights;

#[test]
fn test_mesh_is_closed_and_outward() {
    let m = cylinder(5, 8);
    m.check_closed_manifold().unwrap();
    assert!(m.volume() > 0.0, "volume {}", m.volume());
}

#[test]
fn bind_glb_round_trips_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bind.glb");
    let ds = small_dataset(1);
    let n = ds.bind.vertex_count();
    // Weights: bottom half on the hip, top half blended.
    let mut bones = Vec::new();
    let mut weights = Vec::new();
    for i in 0..n {
        let y = ds.bind.positions[i].y / 2.0;
        let w = y.clamp(0.0, 1.0);
        let (a, b) = if w > 0.5 { ((1, w), (0, 1.0 - w)) } else { ((0, 1.0 - w), (1, w)) };
        bones.extend([a.0, b.0]);
        weights.extend([a.1, b.1]);
    }
    let sw = SparseWeights { influences: 2, bones, weights };
    for w in [None, Some(&sw)] {
        write_bind_glb(&p, &ds.bind, &ds.skeleton, w).unwrap();
        let s = read_skinned(&p).unwrap();
        assert!(s.exact);
        assert_eq!(s.mesh.triangles, ds.bind.triangles);
        for (a, b) in s.mesh.positions.iter().zip(&ds.bind.positions) {
            assert!(a.iter().zip(b.iter()).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
        assert_eq!(s.skeleton, ds.skeleton);
        assert_eq!(s.joint_nodes, vec![0, 1]);
        match w {
            None => assert!(s.weights.is_none()),
            Some(w) => {
                let r = s.weights.unwrap();
                assert_eq!(r.influences, 4);
                r.validate(n, 2, 1e-12).unwrap();
                for i in 0..n {
                    for (slot, (b, x)) in w.vertex(i).enumerate() {
                        if x > 0.0 {
                            assert_eq!(r.bones[i * 4 + slot], b);
                            assert!((r.weights[i * 4 + slot] - x).abs() < 1e-6);
                        }
                    }
                }
            }
        }
        // The gltf crate validates the file.
        gltf::Gltf::open(&p).unwrap();
    }
}

#[test]
fn reads_rigged_simple_and_cesium_man() {
    let Some(data) = shared_data() else { return };
    let s = read_skinned(&data.join("gltf/RiggedSimple.glb")).unwrap();
    assert_eq!(s.mesh.vertex_count(), 160);
    assert_eq!(s.mesh.triangle_count(), 188);
    assert_eq!(s.skeleton.joint_count(), 2);
    assert!(!s.exact);
    let w = s.weights.as_ref().unwrap();
    w.validate(160, 2, 1e-9).unwrap();
    // The bind pose maps the mesh onto itself: joint world at rest = inverse of the IBMs, so
    // the skeleton's root sits where the file's Bone node is, in world space.
    s.skeleton.validate().unwrap();
    let c = read_skinned(&data.join("gltf/CesiumMan.glb")).unwrap();
    assert_eq!(c.mesh.vertex_count(), 3273);
    assert_eq!(c.mesh.triangle_count(), 4672);
    assert_eq!(c.skeleton.joint_count(), 19);
    c.weights.as_ref().unwrap().validate(3273, 19, 1e-9).unwrap();
    assert!(c.mesh.check_closed_manifold().is_err());
    for (j, joint) in c.skeleton.joints.iter().enumerate() {
        assert!(joint.parent.is_none_or(|p| p < j));
    }
    // Both are placed Y-up in the scene's frame, with the joints inside the mesh's bounds.
    assert!((c.mesh.height() - 1.5065).abs() < 1e-3, "CesiumMan height {}", c.mesh.height());
    assert!((s.mesh.height() - 9.1502).abs() < 1e-3, "RiggedSimple height {}", s.mesh.height());
    for m in [&s, &c] {
        let (lo, hi) = m.mesh.bounds();
        let pad = (hi - lo) * 0.1;
        for (j, w) in m.skeleton.rest_world_transforms().iter().enumerate() {
            let p = w.translation.vector;
            assert!(
                (0..3).all(|a| p[a] >= lo[a] - pad[a] && p[a] <= hi[a] + pad[a]),
                "joint {j} at {p:?} outside {lo:?}..{hi:?}"
            );
        }
    }
}

#[test]
fn broken_glb_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bind.glb");
    let ds = small_dataset(1);
    write_bind_glb(&p, &ds.bind, &ds.skeleton, None).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() - 10]).unwrap();
    let e = read_skinned(&p).unwrap_err().to_string();
    assert!(e.contains("bind.glb"), "{e}");
    assert!(read_skinned(&dir.path().join("none.glb")).is_err());
}

/// Re-packs a GLB with an edited JSON chunk.
fn repack(json: &serde_json::Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(json).unwrap();
    while j.len() % 4 != 0 {
        j.push(b' ');
    }
    let total = 12 + 8 + j.len() + 8 + bin.len();
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(bin);
    out
}

#[test]
fn out_of_range_accessors_and_views_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bind.glb");
    let ds = small_dataset(1);
    write_bind_glb(&p, &ds.bind, &ds.skeleton, None).unwrap();
    let g = rig::io::gltf::container::read_glb(&p).unwrap();
    let mut j = g.json.clone();
    j["accessors"][0]["count"] = 100000.into();
    std::fs::write(&p, repack(&j, &g.bin)).unwrap();
    let e = read_skinned(&p).unwrap_err().to_string();
    assert!(e.contains("accessors[0].count"), "{e}");
    let mut j = g.json.clone();
    j["bufferViews"][1]["byteOffset"] = 1_000_000.into();
    std::fs::write(&p, repack(&j, &g.bin)).unwrap();
    let e = read_skinned(&p).unwrap_err().to_string();
    assert!(e.contains("bufferViews[1]"), "{e}");
    let mut j = g.json.clone();
    j["extras"]["helperbones"]["positions"][4] = 7.5.into();
    std::fs::write(&p, repack(&j, &g.bin)).unwrap();
    let e = read_skinned(&p).unwrap_err().to_string();
    assert!(e.contains("extras.helperbones.positions") && e.contains("vertex 1"), "{e}");
}

/// A chain of 6 joints up a cylinder and weights over up to 6 of them per vertex (two sets of
/// `JOINTS_n`/`WEIGHTS_n`), the falloff uneven so that f32 rounding matters.
fn six_joint_bind() -> (rig::Mesh, rig::skeleton::Skeleton, SparseWeights) {
    use nalgebra::{UnitQuaternion, Vector3};
    use rig::skeleton::{Joint, Skeleton};
    let mesh = cylinder(9, 12);
    let joints = (0..6usize)
        .map(|k| Joint {
            name: format!("j{k}"),
            parent: k.checked_sub(1),
            translation: Vector3::new(0.0, if k == 0 { 0.0 } else { 0.4 }, 0.0),
            orient: UnitQuaternion::from_euler_angles(0.0, 0.1 * k as f64, 0.0),
        })
        .collect();
    let skeleton = Skeleton { joints, dofs: Vec::new() };
    let n = mesh.vertex_count();
    let (mut bones, mut weights) = (Vec::new(), Vec::new());
    for i in 0..n {
        let y = mesh.positions[i].y;
        let raw: Vec<f64> = (0..6)
            .map(|k| 1.0 / (0.05 + (y - 0.4 * k as f64).powi(2)) * (1.0 + 0.1 * k as f64))
            .collect();
        let sum: f64 = raw.iter().sum();
        bones.extend(0..6u32);
        weights.extend(raw.iter().map(|w| w / sum));
    }
    (mesh, skeleton, SparseWeights { influences: 6, bones, weights })
}

#[test]
fn bind_glb_keeps_every_influence_in_several_sets() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bind.glb");
    let (mesh, skeleton, w) = six_joint_bind();
    write_bind_glb(&p, &mesh, &skeleton, Some(&w)).unwrap();
    let s = read_skinned(&p).unwrap();
    assert!(s.exact);
    let r = s.weights.unwrap();
    assert_eq!(r.influences, 8);
    r.validate(mesh.vertex_count(), 6, 1e-12).unwrap();
    for i in 0..mesh.vertex_count() {
        let mut ours: Vec<(u32, f64)> = w.vertex(i).collect();
        ours.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let theirs: Vec<(u32, f64)> = r.vertex(i).filter(|x| x.1 > 0.0).collect();
        assert_eq!(theirs.len(), 6, "vertex {i}");
        for ((a, x), (b, y)) in ours.iter().zip(&theirs) {
            assert_eq!(a, b, "vertex {i}");
            assert!((x - y).abs() < 1e-6, "vertex {i}: {x} vs {y}");
        }
    }
}

#[test]
fn bind_glb_with_weights_passes_the_khronos_validator() {
    if !export_support::have_node("bind_glb_with_weights_passes_the_khronos_validator") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (mesh, skeleton, w) = six_joint_bind();
    let six = dir.path().join("six.glb");
    write_bind_glb(&six, &mesh, &skeleton, Some(&w)).unwrap();
    // Two influences of a two-joint skeleton (one set), and none.
    let ds = small_dataset(1);
    let n = ds.bind.vertex_count();
    let mut bones = Vec::new();
    let mut weights = Vec::new();
    for i in 0..n {
        let t = (ds.bind.positions[i].y / 2.0).clamp(0.0, 1.0) * 0.9 + 0.05;
        bones.extend([0, 1]);
        weights.extend([1.0 - t, t]);
    }
    let two = dir.path().join("two.glb");
    let sw = SparseWeights { influences: 2, bones, weights };
    write_bind_glb(&two, &ds.bind, &ds.skeleton, Some(&sw)).unwrap();
    let none = dir.path().join("none.glb");
    write_bind_glb(&none, &ds.bind, &ds.skeleton, None).unwrap();
    let out = export_support::check_gltf(&[
        "validate",
        six.to_str().unwrap(),
        two.to_str().unwrap(),
        none.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "glTF-Validator reported errors or warnings");
    let mut files = 0;
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!((v["errors"].as_u64(), v["warnings"].as_u64()), (Some(0), Some(0)), "{line}");
        files += 1;
    }
    assert_eq!(files, 3);
}
