//! The dataset's `bind.glb`: its writer ([`write_bind_glb`]) and the reader of its exact data
//! (`parse_exact`, used by [`super::skinned`] when a file carries them).
//!
//! `bind.glb`: joint nodes `0..J` in skeleton order with their rest translation/rotation, a
//! skin over them with inverse bind matrices `W_j(0)^-1`, and the mesh node `J` at the scene
//! root (no transform) with `POSITION` (float32), `NORMAL`, the default material
//! ([`super::dress`]) and triangle indices; in a dataset, `TEXCOORD_1`, the lookup UV of its
//! `shapes.exr` (vertex animation texture; [`super::dress::vat_lookup_uv`]); with weights, also
//! `JOINTS_n`/`WEIGHTS_n` (`ceil(K / 4)` sets of 4, packed by [`super::weights`], the rule of
//! the exported rig: sorted, largest first, float weights summing to 1 in f32) and the node's
//! `skin`. Because glTF stores float32, the exact f64 data ride along in
//! the root `extras.helperbones` object: `{"schema": "helperbones.bind", "version": 1,
//! "positions": [x0, y0, z0, x1, ...] (I*3), "skeleton": Skeleton}` (the skeleton with its DOF
//! channels and limits in radians). [`super::read_skinned`] uses them when present and checks
//! that they agree with the float32 data, so a dataset's bind mesh and skeleton round-trip
//! bit-identically.
use super::container::{AccessorType, GlbBuilder, Target};
use super::weights::{gltf_weight_sets, sets_for};
use crate::error::FormatError;
use crate::mesh::Mesh;
use crate::model::SparseWeights;
use crate::skeleton::Skeleton;
use nalgebra::{Isometry3, Vector3};
use serde_json::{json, Value};
use std::path::Path;

/// Schema of the exact-data object in `extras.helperbones`.
pub const BIND_SCHEMA: &str = "helperbones.bind";

fn iso_to_f32_matrix(t: &Isometry3<f64>) -> [f32; 16] {
    let m = t.to_homogeneous();
    let mut out = [0.0f32; 16];
    for (o, v) in out.iter_mut().zip(m.as_slice()) {
        *o = *v as f32;
    }
    out
}

/// Writes `bind.glb` (see the module doc) atomically. `weights` bone indices must be joints of
/// `skeleton` (helpers are the export's job).
pub fn write_bind_glb(
    path: &Path,
    mesh: &Mesh,
    skeleton: &Skeleton,
    weights: Option<&SparseWeights>,
) -> Result<(), FormatError> {
    write_bind_glb_with(path, mesh, skeleton, weights, None)
}

/// [`write_bind_glb`], and with `vat_frames = Some(F)` the lookup UV of a vertex animation
/// texture of `F` frames in `TEXCOORD_1` ([`super::dress::vat_lookup_uv`]: the dataset's
/// `shapes.exr`).
pub fn write_bind_glb_with(
    path: &Path,
    mesh: &Mesh,
    skeleton: &Skeleton,
    weights: Option<&SparseWeights>,
    vat_frames: Option<usize>,
) -> Result<(), FormatError> {
    mesh.validate().map_err(|e| FormatError::model(path, e))?;
    skeleton.validate().map_err(|e| FormatError::model(path, e))?;
    if let Some(w) = weights {
        w.validate(mesh.vertex_count(), skeleton.joint_count(), 1e-6)
            .map_err(|e| FormatError::model(path, e))?;
    }
    let jn = skeleton.joint_count();
    let mut b = GlbBuilder::new();
    // Joint nodes first, in skeleton order.
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); jn];
    for (j, joint) in skeleton.joints.iter().enumerate() {
        if let Some(p) = joint.parent {
            children[p].push(j);
        }
    }
    for (j, joint) in skeleton.joints.iter().enumerate() {
        let t = joint.translation;
        let q = joint.orient.coords; // [i, j, k, w] = glTF's [x, y, z, w]
        let mut node = json!({
            "name": joint.name,
            "translation": [t.x as f32, t.y as f32, t.z as f32],
            "rotation": [q.x as f32, q.y as f32, q.z as f32, q.w as f32],
        });
        if !children[j].is_empty() {
            node["children"] = json!(children[j]);
        }
        b.push("nodes", node);
    }
    let pos: Vec<f32> =
        mesh.positions.iter().flat_map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect();
    let pos_acc = b.push_f32(&pos, AccessorType::Vec3, Some(Target::ArrayBuffer), true);
    let idx: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
    let idx_acc = if mesh.vertex_count() <= u16::MAX as usize {
        let v: Vec<u16> = idx.iter().map(|&x| x as u16).collect();
        b.push_u16(&v, AccessorType::Scalar, Some(Target::ElementArrayBuffer), false)
    } else {
        b.push_u32(&idx, AccessorType::Scalar, Some(Target::ElementArrayBuffer))
    };
    let mut attributes = json!({"POSITION": pos_acc});
    let material = if mesh.triangles.is_empty() {
        None
    } else {
        attributes["NORMAL"] = super::dress::push_normals(&mut b, mesh).into();
        Some(super::dress::push_default_material(&mut b))
    };
    if let Some(frames) = vat_frames {
        let uv = super::dress::vat_lookup_uv(mesh.vertex_count(), frames);
        attributes["TEXCOORD_1"] =
            b.push_f32(&uv, AccessorType::Vec2, Some(Target::ArrayBuffer), false).into();
    }
    if let Some(w) = weights {
        let sets = sets_for(w);
        let (joints, wts) = gltf_weight_sets(w, sets);
        let n = mesh.vertex_count();
        for s in 0..sets {
            let pick = |v: usize, c: usize| v * sets * 4 + s * 4 + c;
            let ws: Vec<f32> = (0..n)
                .flat_map(|v| (0..4).map(move |c| (v, c)))
                .map(|(v, c)| wts[pick(v, c)])
                .collect();
            let js: Vec<u32> = (0..n)
                .flat_map(|v| (0..4).map(move |c| (v, c)))
                .map(|(v, c)| joints[pick(v, c)])
                .collect();
            let j_acc = if jn <= 256 {
                let v: Vec<u8> = js.iter().map(|&x| x as u8).collect();
                b.push_u8(&v, AccessorType::Vec4, Some(Target::ArrayBuffer), false)
            } else {
                let v: Vec<u16> = js.iter().map(|&x| x as u16).collect();
                b.push_u16(&v, AccessorType::Vec4, Some(Target::ArrayBuffer), false)
            };
            let w_acc = b.push_f32(&ws, AccessorType::Vec4, Some(Target::ArrayBuffer), false);
            attributes[format!("JOINTS_{s}")] = j_acc.into();
            attributes[format!("WEIGHTS_{s}")] = w_acc.into();
        }
    }
    let mut prim = json!({"attributes": attributes, "indices": idx_acc, "mode": 4});
    if let Some(m) = material {
        prim["material"] = m.into();
    }
    let mesh_i = b.push("meshes", json!({"name": "bind", "primitives": [prim]}));
    let mut mesh_node = json!({"name": "bind_mesh", "mesh": mesh_i});
    let mut scene_nodes = Vec::new();
    if jn > 0 {
        let rest = skeleton.rest_world_transforms();
        let ibm: Vec<[f32; 16]> = rest.iter().map(|t| iso_to_f32_matrix(&t.inverse())).collect();
        let ibm_acc = b.push_mat4(&ibm);
        let roots: Vec<usize> = (0..jn).filter(|&j| skeleton.joints[j].parent.is_none()).collect();
        let mut skin = json!({"name": "skeleton", "joints": (0..jn).collect::<Vec<_>>(), "inverseBindMatrices": ibm_acc});
        if roots.len() == 1 {
            skin["skeleton"] = roots[0].into();
        }
        let skin_i = b.push("skins", skin);
        if weights.is_some() {
            mesh_node["skin"] = skin_i.into();
        }
        scene_nodes.extend(roots);
    }
    let mesh_node_i = b.push("nodes", mesh_node);
    scene_nodes.insert(0, mesh_node_i);
    b.push("scenes", json!({"name": "bind", "nodes": scene_nodes}));
    b.json_mut().insert("scene".into(), 0.into());
    let exact_pos: Vec<f64> = mesh.positions.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    let skel = serde_json::to_value(skeleton)
        .map_err(|e| FormatError::field(path, "extras.helperbones.skeleton", e.to_string()))?;
    b.json_mut().insert(
        "extras".into(),
        json!({"helperbones": {"schema": BIND_SCHEMA, "version": 1, "positions": exact_pos, "skeleton": skel}}),
    );
    b.write(path)
}

/// Checks `extras.helperbones` against the float32 data and returns the exact positions and
/// skeleton.
pub(crate) fn parse_exact(
    path: &Path,
    hb: &Value,
    mesh: &Mesh,
    skel32: &Skeleton,
) -> Result<(Vec<Vector3<f64>>, Skeleton), FormatError> {
    let err = |field: &str, msg: String| {
        FormatError::field(path, format!("extras.helperbones.{field}"), msg)
    };
    if hb.get("schema").and_then(Value::as_str) != Some(BIND_SCHEMA) {
        return Err(err("schema", format!("expected {BIND_SCHEMA:?}")));
    }
    if hb.get("version").and_then(Value::as_u64) != Some(1) {
        return Err(err("version", "expected 1".into()));
    }
    let arr = hb
        .get("positions")
        .and_then(Value::as_array)
        .ok_or_else(|| err("positions", "missing".into()))?;
    if arr.len() != mesh.vertex_count() * 3 {
        return Err(err(
            "positions",
            format!("{} values, the mesh has {} vertices x 3", arr.len(), mesh.vertex_count()),
        ));
    }
    let mut flat = Vec::with_capacity(arr.len());
    for (n, v) in arr.iter().enumerate() {
        let x = v
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| err("positions", format!("value {n} is not a finite number")))?;
        flat.push(x);
    }
    let pos: Vec<Vector3<f64>> =
        flat.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
    for (i, (a, b)) in pos.iter().zip(&mesh.positions).enumerate() {
        for c in 0..3 {
            if (a[c] as f32) as f64 != b[c] {
                return Err(err(
                    "positions",
                    format!(
                        "vertex {i} disagrees with the POSITION accessor ({} vs {})",
                        a[c], b[c]
                    ),
                ));
            }
        }
    }
    let skel: Skeleton = serde_json::from_value(hb.get("skeleton").cloned().unwrap_or(Value::Null))
        .map_err(|e| err("skeleton", e.to_string()))?;
    skel.validate().map_err(|e| FormatError::model(path, e))?;
    if skel.joint_count() != skel32.joint_count() {
        return Err(err(
            "skeleton",
            format!("{} joints, the skin has {}", skel.joint_count(), skel32.joint_count()),
        ));
    }
    for (j, (a, b)) in skel.joints.iter().zip(&skel32.joints).enumerate() {
        if a.name != b.name
            || a.parent != b.parent
            || (a.translation - b.translation).norm() > 1e-4 * (1.0 + a.translation.norm())
        {
            return Err(err(
                "skeleton",
                format!("joint {j} ({}) disagrees with the glTF nodes", a.name),
            ));
        }
    }
    Ok((pos, skel))
}
