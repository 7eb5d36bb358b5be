//! End to end: `helperbones export --dress-from INPUT.glb` on a rig fitted from examples
//! generated on INPUT.glb (`generate --mesh`, `fit`, `controller`), INPUT.glb being a closed
//! skinned capped cylinder around a 3-joint chain, written by the test, with a UV seam (a column
//! of side vertices doubled, u = 0 on one side and u = 1 on the other) and separate cap rings
//! (other UVs, other normals), plus normals and tangents. The dressed `rig.glb` must have the
//! input's vertices, triangles, UVs, normals and tangents bit for bit, one set of weights for
//! the copies of a vertex, 0 errors and 0 warnings from the Khronos glTF-Validator, and three.js
//! skinning that agrees with `Rig::deform` (through the vertex map) within 1e-5 of the height.
//! A mesh whose vertices are not the rig's is refused, naming the vertex.
//!
//! Like tests/export.rs, the node checks FAIL without node/npm unless
//! `HELPERBONES_SKIP_GLTF_CHECKS=1` (then only they are skipped).
mod common;
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;

use nalgebra::Vector3;
use rig::io::gltf::container::{read_glb, AccessorType, GlbBuilder, Target};
use rig::io::gltf::export::{gltf_weights, range_of_motion};
use rig::runtime::RigWorkspace;
use serde_json::{json, Value};
use std::io::Write;
use std::path::Path;

fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// Rings of side vertices, vertices per ring, radius, height.
const RINGS: usize = 9;
const SEGMENTS: usize = 12;
const RADIUS: f64 = 1.0;
const HEIGHT: f64 = 8.0;

/// The input mesh, as f32 arrays: positions, UVs, normals, tangents, joints, weights, and
/// triangles.
struct Source {
    positions: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    normals: Vec<[f32; 3]>,
    tangents: Vec<[f32; 4]>,
    joints: Vec<[u8; 4]>,
    weights: Vec<[f32; 4]>,
    triangles: Vec<[u32; 3]>,
    /// Pairs of source vertices at one position (the seam and the cap rings' copies).
    copies: Vec<(usize, usize)>,
}

/// Weights of the chain root (y = 8) -> mid (y = 4) -> tip (y = 0) by height: a blend of root
/// and mid above y = 4, mid and tip below.
fn chain_weights(y: f32) -> ([u8; 4], [f32; 4]) {
    let t = (y / 4.0).clamp(0.0, 2.0);
    if t >= 1.0 {
        let w = t - 1.0; // root's share
        ([0, 1, 0, 0], [w, 1.0 - w, 0.0, 0.0])
    } else {
        ([1, 2, 0, 0], [t, 1.0 - t, 0.0, 0.0])
    }
}

/// The capped cylinder along +Y with its UV seam at angle 0 (see the module doc): side vertices
/// `(r, s)` for `s = 0..=SEGMENTS` (column `SEGMENTS` a copy of column 0 with u = 1), then the
/// bottom cap's ring and centre, then the top cap's; counter-clockwise from outside.
fn source() -> Source {
    let mut s = Source {
        positions: Vec::new(),
        uvs: Vec::new(),
        normals: Vec::new(),
        tangents: Vec::new(),
        joints: Vec::new(),
        weights: Vec::new(),
        triangles: Vec::new(),
        copies: Vec::new(),
    };
    let ring_xz: Vec<[f32; 2]> = (0..SEGMENTS)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / SEGMENTS as f64;
            [(RADIUS * a.cos()) as f32, (RADIUS * a.sin()) as f32]
        })
        .collect();
    let push = |s: &mut Source, p: [f32; 3], uv: [f32; 2], n: [f32; 3], t: [f32; 4]| {
        let (j, w) = chain_weights(p[1]);
        s.positions.push(p);
        s.uvs.push(uv);
        s.normals.push(n);
        s.tangents.push(t);
        s.joints.push(j);
        s.weights.push(w);
        (s.positions.len() - 1) as u32
    };
    let side = |r: usize, k: usize| (r * (SEGMENTS + 1) + k) as u32;
    for r in 0..RINGS {
        let y = (HEIGHT * r as f64 / (RINGS - 1) as f64) as f32;
        for k in 0..=SEGMENTS {
            let [x, z] = ring_xz[k % SEGMENTS];
            let a = std::f64::consts::TAU * (k % SEGMENTS) as f64 / SEGMENTS as f64;
            let n = [a.cos() as f32, 0.0, a.sin() as f32];
            let t = [-a.sin() as f32, 0.0, a.cos() as f32, 1.0];
            let uv = [k as f32 / SEGMENTS as f32, 0.5 * (1.0 - y / HEIGHT as f32)];
            let i = push(&mut s, [x, y, z], uv, n, t);
            assert_eq!(i, side(r, k));
        }
        s.copies.push((side(r, 0) as usize, side(r, SEGMENTS) as usize));
    }
    for r in 0..RINGS - 1 {
        for k in 0..SEGMENTS {
            let (a, b, c, d) = (side(r, k), side(r, k + 1), side(r + 1, k), side(r + 1, k + 1));
            s.triangles.push([a, c, b]);
            s.triangles.push([b, c, d]);
        }
    }
    // Caps: their own ring of copies (UVs on a disc, normals along the axis) and a centre.
    for (ring, y, ny, cu) in [(0, 0.0f32, -1.0f32, 0.25f32), (RINGS - 1, HEIGHT as f32, 1.0, 0.75)]
    {
        let first = s.positions.len() as u32;
        for k in 0..SEGMENTS {
            let [x, z] = ring_xz[k];
            let uv = [cu + 0.2 * x, 0.75 + 0.2 * z];
            let i = push(&mut s, [x, y, z], uv, [0.0, ny, 0.0], [1.0, 0.0, 0.0, ny]);
            s.copies.push((side(ring, k) as usize, i as usize));
        }
        let centre = push(&mut s, [0.0, y, 0.0], [cu, 0.75], [0.0, ny, 0.0], [1.0, 0.0, 0.0, ny]);
        for k in 0..SEGMENTS {
            let (a, b) = (first + k as u32, first + ((k + 1) % SEGMENTS) as u32);
            s.triangles.push(if ny < 0.0 { [centre, a, b] } else { [centre, b, a] });
        }
    }
    s
}

/// The skinned GLB of `s`: joints root (y = 8) -> mid (y = 4) -> tip (y = 0), inverse bind
/// matrices the inverse rest transforms.
fn source_glb(s: &Source) -> Vec<u8> {
    let mut b = GlbBuilder::new();
    let arr = Some(Target::ArrayBuffer);
    let flat3: Vec<f32> = s.positions.iter().flatten().copied().collect();
    let pos = b.push_f32(&flat3, AccessorType::Vec3, arr, true);
    let uv = b.push_f32(
        &s.uvs.iter().flatten().copied().collect::<Vec<_>>(),
        AccessorType::Vec2,
        arr,
        false,
    );
    let nrm = b.push_f32(
        &s.normals.iter().flatten().copied().collect::<Vec<_>>(),
        AccessorType::Vec3,
        arr,
        false,
    );
    let tan = b.push_f32(
        &s.tangents.iter().flatten().copied().collect::<Vec<_>>(),
        AccessorType::Vec4,
        arr,
        false,
    );
    let joints = b.push_u8(
        &s.joints.iter().flatten().copied().collect::<Vec<_>>(),
        AccessorType::Vec4,
        arr,
        false,
    );
    let weights = b.push_f32(
        &s.weights.iter().flatten().copied().collect::<Vec<_>>(),
        AccessorType::Vec4,
        arr,
        false,
    );
    let idx = b.push_u16(
        &s.triangles.iter().flatten().map(|&x| x as u16).collect::<Vec<_>>(),
        AccessorType::Scalar,
        Some(Target::ElementArrayBuffer),
        false,
    );
    let ibm =
        |y: f32| [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -y, 0.0, 1.0];
    let ibm = b.push_mat4(&[ibm(8.0), ibm(4.0), ibm(0.0)]);
    let mesh = b.push(
        "meshes",
        json!({"name": "limb", "primitives": [{"attributes": {"POSITION": pos, "TEXCOORD_0": uv,
            "NORMAL": nrm, "TANGENT": tan, "JOINTS_0": joints, "WEIGHTS_0": weights},
            "indices": idx}]}),
    );
    b.push("nodes", json!({"name": "root", "translation": [0.0, 8.0, 0.0], "children": [1]}));
    b.push("nodes", json!({"name": "mid", "translation": [0.0, -4.0, 0.0], "children": [2]}));
    b.push("nodes", json!({"name": "tip", "translation": [0.0, -4.0, 0.0]}));
    let skin = b.push("skins", json!({"joints": [0, 1, 2], "inverseBindMatrices": ibm}));
    b.push("nodes", json!({"name": "limb", "mesh": mesh, "skin": skin}));
    b.push("scenes", json!({"nodes": [0, 3]}));
    b.json_mut().insert("scene".into(), 0.into());
    b.to_bytes(Path::new("source.glb")).unwrap()
}

use common::ok;

use export_support::have_node as gltf_tools;

use export_support::check_gltf;

/// Accessor `name` of the first primitive of the GLB's first mesh, as f32 (or the integers
/// converted).
fn attribute(c: &rig::io::gltf::container::Container, name: &str) -> Option<Vec<f32>> {
    let i = c.json.pointer(&format!("/meshes/0/primitives/0/attributes/{name}"))?.as_u64()?;
    Some(c.accessor(i as usize).unwrap().floats(false))
}

#[test]
fn dress_from_the_input_gltf_keeps_its_seam_uvs_normals_and_tangents() {
    let dir = tempfile::tempdir().unwrap();
    let src = source();
    let input = dir.path().join("limb.glb");
    std::fs::write(&input, source_glb(&src)).unwrap();
    let input_bytes = std::fs::read(&input).unwrap();
    let (v_count, welded) = (src.positions.len(), RINGS * SEGMENTS + 2);
    assert_eq!(v_count, RINGS * (SEGMENTS + 1) + 2 * (SEGMENTS + 1));

    // generate --mesh (mid rotateX within +-60 degrees, 16 LHS poses), fit, controller.
    let (_, _, rig_dir) = common::rig_of_user_mesh(dir.path(), &input, "mid");
    let rig = rig::io::rig_file::read_rig(&rig_dir.join("rig.json")).unwrap();
    assert_eq!(rig.bind.vertex_count(), welded, "the generator welds the seam and cap copies");
    assert_eq!(rig.helpers.len(), 2);

    // export --dress-from.
    let frames = 31;
    let glb = dir.path().join("rig.glb");
    let out = ok(
        common::bin()
            .arg("export")
            .arg(&rig_dir)
            .arg("--gltf")
            .arg(&glb)
            .arg("--dress-from")
            .arg(&input)
            .args(["--clip-frames", &frames.to_string()]),
        "helperbones export --dress-from",
    );
    assert!(out.contains(&format!("{v_count} vertices (dressed from")), "{out}");
    assert!(out.contains("TEXCOORD_0, NORMAL, TANGENT"), "{out}");
    assert_eq!(std::fs::read(&input).unwrap(), input_bytes, "the input is only read");

    // The vertex map, found here by search: the bind vertex at each source position.
    let map: Vec<usize> = src
        .positions
        .iter()
        .map(|p| {
            let q = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            rig.bind.positions.iter().position(|b| *b == q).expect("a bind vertex at it")
        })
        .collect();

    // rig.glb: the source's vertices, triangles and attributes, the bind vertex's weights.
    let c = read_glb(&glb).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    // Equal bit for bit, or the first element (of `k` values) that differs.
    let same = |ours: &[f32], theirs: &[f32], k: usize, what: &str| {
        assert_eq!(ours.len(), theirs.len(), "{what}: lengths");
        if let Some(i) = (0..ours.len()).find(|&i| ours[i].to_bits() != theirs[i].to_bits()) {
            let e = i / k;
            panic!(
                "{what}: vertex {e}: {:?} in rig.glb, {:?} in the input",
                &ours[k * e..k * e + k],
                &theirs[k * e..k * e + k]
            );
        }
    };
    let flat = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    let pos = attribute(&c, "POSITION").unwrap();
    assert_eq!(pos.len(), 3 * v_count, "vertex count = the source's");
    same(&pos, &flat(&src.positions), 3, "POSITION");
    let uv = attribute(&c, "TEXCOORD_0").expect("TEXCOORD_0");
    same(&uv, &src.uvs.iter().flatten().copied().collect::<Vec<_>>(), 2, "TEXCOORD_0");
    let tan = attribute(&c, "TANGENT").expect("TANGENT");
    same(&tan, &src.tangents.iter().flatten().copied().collect::<Vec<_>>(), 4, "TANGENT");
    let nrm = attribute(&c, "NORMAL").expect("NORMAL");
    same(&nrm, &flat(&src.normals), 3, "NORMAL");
    let idx_acc = c.json.pointer("/meshes/0/primitives/0/indices").unwrap().as_u64().unwrap();
    let idx = c.accessor(idx_acc as usize).unwrap().unsigned().unwrap();
    let tris: Vec<u32> = src.triangles.iter().flatten().copied().collect();
    assert_eq!(idx.len(), tris.len(), "the source's triangle count");
    if let Some(t) = (0..tris.len() / 3).find(|&t| idx[3 * t..3 * t + 3] != tris[3 * t..3 * t + 3])
    {
        panic!(
            "triangle {t}: {:?} in rig.glb, {:?} in the input",
            &idx[3 * t..3 * t + 3],
            &tris[3 * t..3 * t + 3]
        );
    }
    let joints = attribute(&c, "JOINTS_0").unwrap();
    let weights = attribute(&c, "WEIGHTS_0").unwrap();
    let (rj, rw) = gltf_weights(&rig.weights);
    for (v, &b) in map.iter().enumerate() {
        let want_j: Vec<f32> = rj[4 * b..4 * b + 4].iter().map(|&j| j as f32).collect();
        assert_eq!(&joints[4 * v..4 * v + 4], &want_j[..], "vertex {v}: the bind vertex's joints");
        assert_eq!(bits(&weights[4 * v..4 * v + 4]), bits(&rw[4 * b..4 * b + 4]), "vertex {v}");
    }
    for &(a, b) in &src.copies {
        assert_eq!(map[a], map[b]);
        assert_ne!(uv[2 * a..2 * a + 2], uv[2 * b..2 * b + 2], "copies {a}, {b} differ in UV");
        assert_eq!(joints[4 * a..4 * a + 4], joints[4 * b..4 * b + 4], "copies {a}, {b}");
        assert_eq!(bits(&weights[4 * a..4 * a + 4]), bits(&weights[4 * b..4 * b + 4]));
    }
    let helper_share = (0..v_count)
        .filter(|&v| (0..4).any(|k| joints[4 * v + k] >= 3.0 && weights[4 * v + k] > 0.0))
        .count();
    say(&format!(
        "dressed rig.glb: {v_count} vertices (the input's; {welded} welded in the rig), {} \
         triangles, TEXCOORD_0/NORMAL/TANGENT bit for bit, {} copy pairs with one weight set \
         ({helper_share} vertices weighted to helpers)",
        src.triangles.len(),
        src.copies.len()
    ));

    // A mesh that is not the rig's: one vertex moved by one f32 ulp. Refused, naming it.
    let mut other = source();
    let moved = 40;
    other.positions[moved][0] = f32::from_bits(other.positions[moved][0].to_bits() + 1);
    let bad = dir.path().join("other.glb");
    std::fs::write(&bad, source_glb(&other)).unwrap();
    let bad_out = dir.path().join("bad.glb");
    let o = common::bin()
        .arg("export")
        .arg(&rig_dir)
        .arg("--gltf")
        .arg(&bad_out)
        .arg("--dress-from")
        .arg(&bad)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("other.glb") && e.contains(&format!("source vertex {moved} at")), "{e}");
    assert!(!bad_out.exists());

    // The validator and three.js.
    if !gltf_tools("dressed rig.glb") {
        return;
    }
    let o = check_gltf(&["validate", glb.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    eprintln!("{text}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "glTF-Validator reported errors or warnings");
    let v: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!((v["errors"].as_u64(), v["warnings"].as_u64()), (Some(0), Some(0)));
    let json_out = dir.path().join("three.json");
    let keys = ["0", "7", "15", "22", "30"];
    let mut args = vec!["pose", glb.to_str().unwrap(), json_out.to_str().unwrap()];
    args.extend(keys);
    let o = check_gltf(&args);
    eprintln!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "three.js script failed");
    let t: Value = serde_json::from_slice(&std::fs::read(&json_out).unwrap()).unwrap();
    assert_eq!(t["vertex_count"].as_u64(), Some(v_count as u64));
    let poses = range_of_motion(&rig.skeleton, frames);
    let d = rig.skeleton.dof_count();
    let h = rig.bind.height();
    let mut ws = RigWorkspace::new(&rig);
    let mut ours = vec![Vector3::zeros(); rig.bind.vertex_count()];
    let (mut worst, mut moved_most) = (0.0f64, 0.0f64);
    for fr in t["frames"].as_array().unwrap() {
        let f = fr["frame"].as_u64().unwrap() as usize;
        rig.deform(&poses[f * d..(f + 1) * d], &mut ws, &mut ours).unwrap();
        let p = fr["positions"].as_array().unwrap();
        assert_eq!(p.len(), 3 * v_count);
        for (v, &b) in map.iter().enumerate() {
            let q = Vector3::new(
                p[3 * v].as_f64().unwrap(),
                p[3 * v + 1].as_f64().unwrap(),
                p[3 * v + 2].as_f64().unwrap(),
            );
            worst = worst.max((q - ours[b]).norm());
            moved_most = moved_most.max((ours[b] - rig.bind.positions[b]).norm());
        }
    }
    assert!(worst < 1e-5 * h, "three.js deviates by {worst} (height {h})");
    assert!(moved_most > 0.05 * h, "the clip must move the mesh");
    say(&format!(
        "checked dressed rig.glb: glTF-Validator {}: 0 errors, 0 warnings ({} infos); three.js r{} \
         vs Rig::deform through the vertex map at clip frames {} of {frames}: max deviation \
         {:.2e} of the height (limit 1e-5), largest displacement {:.3} of the height",
        v["validator"].as_str().unwrap_or("?"),
        v["infos"],
        t["three"].as_str().unwrap_or("?"),
        keys.join(","),
        worst / h,
        moved_most / h
    ));
}
