//! glTF: bind.glb round trip and reading the shared sample models.
mod common;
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
