//! Skinned meshes in glTF 2.0: the dataset's `bind.glb` writer and a general reader.
//!
//! `bind.glb` (written by [`write_bind_glb`]): joint nodes `0..J` in skeleton order with their
//! rest translation/rotation, a skin over them with inverse bind matrices `W_j(0)^-1`, and the
//! mesh node `J` at the scene root (no transform) with `POSITION` (float32) and triangle
//! indices; with weights, also `JOINTS_n`/`WEIGHTS_n` (sets of 4; float weights summing to 1
//! in f32, the remainder on the largest) and the node's `skin`. Because glTF stores float32,
//! the exact f64 data ride along in the root `extras.helperbones` object:
//! `{"schema": "helperbones.bind", "version": 1, "positions": [x0, y0, z0, x1, ...] (I*3),
//! "skeleton": Skeleton}` (the skeleton with its DOF channels and limits in radians).
//! [`read_skinned`] uses them when present and checks that they agree with the float32 data,
//! so a dataset's bind mesh and skeleton round-trip bit-identically.
//!
//! [`read_skinned`] reads any skinned glTF/GLB (RiggedSimple, CesiumMan, a user's asset)
//! with the `gltf` crate: the first node with a mesh and a skin (else the first node with a
//! mesh), all its triangle primitives concatenated, joints topologically sorted from the skin.
use crate::error::FormatError;
use crate::io::glb::{parse_glb, AccessorType, GlbBuilder, Target};
use crate::mesh::Mesh;
use crate::model::SparseWeights;
use crate::skeleton::{Joint, Skeleton};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};
use std::path::Path;

/// Schema of the exact-data object in `extras.helperbones`.
pub const BIND_SCHEMA: &str = "helperbones.bind";

/// A skinned mesh read from glTF.
#[derive(Clone, Debug, PartialEq)]
pub struct SkinnedMesh {
    /// Bind mesh: in the scene's world frame when the file's node pose is rigidly related to
    /// the bind pose (`W_root * IBM_root` applied), else in the skin's bind space.
    pub mesh: Mesh,
    /// Joints of the skin, parents first, with rest local transforms from the bind pose (the
    /// inverse of the inverse bind matrices; node transforms when there are none). DOFs empty,
    /// unless the file carries helperbones' exact skeleton (`bind.glb`).
    pub skeleton: Skeleton,
    /// Weights over the skeleton's joints (indices remapped to skeleton order), if the mesh has
    /// `JOINTS_0`/`WEIGHTS_0`; `4 * sets` influences, renormalised to sum to 1 in f64.
    pub weights: Option<SparseWeights>,
    /// glTF node index of each skeleton joint, shape `(J,)`.
    pub joint_nodes: Vec<usize>,
    /// glTF node that holds the mesh.
    pub mesh_node: usize,
    /// glTF skin used, if any.
    pub skin: Option<usize>,
    /// The exact f64 positions and skeleton came from `extras.helperbones` (a helperbones file).
    pub exact: bool,
}

fn iso_to_f32_matrix(t: &Isometry3<f64>) -> [f32; 16] {
    let m = t.to_homogeneous();
    let mut out = [0.0f32; 16];
    for (o, v) in out.iter_mut().zip(m.as_slice()) {
        *o = *v as f32;
    }
    out
}

/// Per-vertex weights split into sets of 4 as float32 that sum to 1 in f32 (the remainder on
/// the largest), and joint indices; unused slots have joint 0, weight 0. Returns `(sets,
/// joints (I, 4*sets), weights (I, 4*sets))`.
pub fn gltf_weight_sets(w: &SparseWeights) -> (usize, Vec<u32>, Vec<f32>) {
    let k = w.influences;
    let sets = k.div_ceil(4).max(1);
    let slots = sets * 4;
    let n = w.vertex_count();
    let mut joints = vec![0u32; n * slots];
    let mut weights = vec![0.0f32; n * slots];
    for i in 0..n {
        let mut largest = (0usize, -1.0f64);
        for (s, (b, x)) in w.vertex(i).enumerate() {
            if x > 0.0 {
                joints[i * slots + s] = b;
                weights[i * slots + s] = x as f32;
                if x > largest.1 {
                    largest = (s, x);
                }
            }
        }
        if largest.1 > 0.0 {
            let others: f32 =
                (0..slots).filter(|&s| s != largest.0).map(|s| weights[i * slots + s]).sum();
            weights[i * slots + largest.0] = 1.0 - others;
        }
    }
    (sets, joints, weights)
}

/// Writes `bind.glb` (see the module doc) atomically. `weights` bone indices must be joints of
/// `skeleton` (helpers are the export's job).
pub fn write_bind_glb(
    path: &Path,
    mesh: &Mesh,
    skeleton: &Skeleton,
    weights: Option<&SparseWeights>,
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
    if let Some(w) = weights {
        let (sets, joints, wts) = gltf_weight_sets(w);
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
    let mesh_i = b.push("meshes", json!({"name": "bind", "primitives": [{"attributes": attributes, "indices": idx_acc, "mode": 4}]}));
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

fn matrix_of(m: [[f32; 4]; 4]) -> Matrix4<f64> {
    // glTF column-major: m[c][r].
    Matrix4::from_fn(|r, c| m[c][r] as f64)
}

/// Splits a 4x4 matrix into an isometry; the error says how far it is from rigid.
fn rigid(m: &Matrix4<f64>) -> Result<Isometry3<f64>, String> {
    // NaN passes none of the tests below, and `Rotation3::from_matrix` never returns on it.
    if !m.iter().all(|x| x.is_finite()) {
        return Err("not finite".into());
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let bottom =
        (m[(3, 0)].abs() + m[(3, 1)].abs() + m[(3, 2)].abs() + (m[(3, 3)] - 1.0).abs()) > 1e-6;
    if bottom {
        return Err("projective bottom row".into());
    }
    let dev = (r.transpose() * r - Matrix3::identity()).abs().max();
    if dev > 1e-3 || r.determinant() <= 0.0 {
        return Err(format!(
            "not a rotation (scale or shear: |R^T R - I| = {dev:.2e}, det = {:.4})",
            r.determinant()
        ));
    }
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    Ok(Isometry3::from_parts(Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), rot))
}

fn sanitize(name: Option<&str>, fallback: String) -> String {
    let raw = name.filter(|s| !s.is_empty()).map(str::to_string).unwrap_or(fallback);
    let mut s: String =
        raw.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    if s.chars().next().is_some_and(|c| c.is_ascii_digit()) {
        s.insert(0, '_');
    }
    s
}

/// Reads a skinned mesh from a `.glb` or `.gltf` file (see the module doc).
pub fn read_skinned(path: &Path) -> Result<SkinnedMesh, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    parse_skinned(path, &bytes)
}

/// Parses the bytes of a `.glb`/`.gltf` file (see [`read_skinned`]); `path` names the file in
/// errors, and external buffers (`uri`) are read relative to its folder.
pub fn parse_skinned(path: &Path, bytes: &[u8]) -> Result<SkinnedMesh, FormatError> {
    let err = |field: String, msg: String| FormatError::field(path, field, msg);
    // The gltf crate subtracts the 12-byte header from a GLB's declared length unchecked.
    if bytes.len() >= 12 && bytes.starts_with(b"glTF") {
        let length = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if length < 12 {
            return Err(err(
                "header.length".into(),
                format!("{length} bytes, less than the 12-byte GLB header"),
            ));
        }
    }
    // Third-party code fed untrusted bytes: a panic in it becomes an error.
    let gltf = match std::panic::catch_unwind(|| gltf::Gltf::from_slice(bytes)) {
        Ok(r) => r.map_err(|e| err("gltf".into(), e.to_string()))?,
        Err(_) => {
            return Err(err("gltf".into(), "the glTF reader failed on malformed data".into()))
        }
    };
    let doc = &gltf.document;
    let base = path.parent().unwrap_or(Path::new("."));
    let mut buffers: Vec<Vec<u8>> = Vec::new();
    for buf in doc.buffers() {
        let data = match buf.source() {
            gltf::buffer::Source::Bin => gltf.blob.clone().ok_or_else(|| {
                err(format!("buffers[{}]", buf.index()), "refers to a missing BIN chunk".into())
            })?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                return Err(err(
                    format!("buffers[{}].uri", buf.index()),
                    "data URIs are not supported; use a .glb".into(),
                ))
            }
            gltf::buffer::Source::Uri(uri) => {
                let p = base.join(uri);
                std::fs::read(&p).map_err(|e| FormatError::io(p, e))?
            }
        };
        if data.len() < buf.length() {
            return Err(err(
                format!("buffers[{}].byteLength", buf.index()),
                format!("{} bytes, the data has {}", buf.length(), data.len()),
            ));
        }
        buffers.push(data);
    }
    // Byte ranges are checked here, so that the gltf crate's readers never slice out of range.
    for view in doc.views() {
        let have = buffers.get(view.buffer().index()).map_or(0, |b| b.len());
        if view.offset().checked_add(view.length()).is_none_or(|e| e > have) {
            return Err(err(
                format!("bufferViews[{}]", view.index()),
                format!(
                    "[{}, +{}) runs past its buffer ({have} bytes)",
                    view.offset(),
                    view.length()
                ),
            ));
        }
    }
    for acc in doc.accessors() {
        if acc.sparse().is_some() {
            return Err(err(
                format!("accessors[{}].sparse", acc.index()),
                "sparse accessors are not supported".into(),
            ));
        }
        if let Some(view) = acc.view() {
            let elem = acc.size();
            let stride = view.stride().unwrap_or(elem).max(elem);
            // Checked: offset, stride and count are unchecked input.
            let need = if acc.count() == 0 {
                0
            } else {
                stride
                    .checked_mul(acc.count() - 1)
                    .and_then(|n| n.checked_add(acc.offset()))
                    .and_then(|n| n.checked_add(elem))
                    .unwrap_or(usize::MAX)
            };
            if need > view.length() {
                return Err(err(
                    format!("accessors[{}].count", acc.index()),
                    format!(
                        "{} elements need {need} bytes, bufferViews[{}] has {}",
                        acc.count(),
                        view.index(),
                        view.length()
                    ),
                ));
            }
        }
    }
    // The gltf crate is third-party code fed untrusted bytes: a panic in it becomes an error.
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        read_document(path, bytes, &gltf, &buffers)
    }))
    .unwrap_or_else(|_| Err(err("gltf".into(), "the glTF reader failed on malformed data".into())))
}

fn read_document(
    path: &Path,
    bytes: &[u8],
    gltf: &gltf::Gltf,
    buffers: &[Vec<u8>],
) -> Result<SkinnedMesh, FormatError> {
    let err = |field: String, msg: String| FormatError::field(path, field, msg);
    let doc = &gltf.document;
    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|v| v.as_slice());

    // Parents and world transforms of every node.
    let nodes: Vec<gltf::Node> = doc.nodes().collect();
    let mut parent = vec![None; nodes.len()];
    for n in &nodes {
        for c in n.children() {
            parent[c.index()] = Some(n.index());
        }
    }
    let local: Vec<Matrix4<f64>> =
        nodes.iter().map(|n| matrix_of(n.transform().matrix())).collect();
    let mut world: Vec<Option<Matrix4<f64>>> = vec![None; nodes.len()];
    fn world_of(
        i: usize,
        parent: &[Option<usize>],
        local: &[Matrix4<f64>],
        world: &mut [Option<Matrix4<f64>>],
        depth: usize,
    ) -> Matrix4<f64> {
        if let Some(w) = world[i] {
            return w;
        }
        let w = match parent[i] {
            Some(p) if depth < parent.len() => {
                world_of(p, parent, local, world, depth + 1) * local[i]
            }
            _ => local[i],
        };
        world[i] = Some(w);
        w
    }
    for i in 0..nodes.len() {
        world_of(i, &parent, &local, &mut world, 0);
    }
    let world: Vec<Matrix4<f64>> = world.into_iter().map(|w| w.expect("computed")).collect();

    let mesh_node = nodes
        .iter()
        .find(|n| n.mesh().is_some() && n.skin().is_some())
        .or_else(|| nodes.iter().find(|n| n.mesh().is_some()))
        .ok_or_else(|| err("nodes".into(), "no node has a mesh".into()))?;
    let gmesh = mesh_node.mesh().expect("has a mesh");
    // A mesh without a skin in a file with exactly one skin (helperbones' unweighted bind.glb):
    // that skin still defines the skeleton.
    let skinned_node = mesh_node.skin().is_some();
    let skin =
        mesh_node
            .skin()
            .or_else(|| if doc.skins().count() == 1 { doc.skins().next() } else { None });

    // Skeleton: the skin's joints, parents first.
    let skin_joints: Vec<usize> =
        skin.as_ref().map(|s| s.joints().map(|j| j.index()).collect()).unwrap_or_default();
    let mut bind_world: Vec<Matrix4<f64>> = match skin.as_ref() {
        Some(s) => {
            let reader = s.reader(get);
            match reader.read_inverse_bind_matrices() {
                Some(it) => {
                    let m: Vec<Matrix4<f64>> = it.map(matrix_of).collect();
                    if let Some(j) = m.iter().position(|x| !x.iter().all(|v| v.is_finite())) {
                        return Err(err(
                            format!("skins[{}].inverseBindMatrices[{j}]", s.index()),
                            "not finite".into(),
                        ));
                    }
                    if m.len() != skin_joints.len() {
                        return Err(err(
                            format!("skins[{}].inverseBindMatrices", s.index()),
                            format!("{} matrices for {} joints", m.len(), skin_joints.len()),
                        ));
                    }
                    m.iter()
                        .enumerate()
                        .map(|(j, x)| {
                            x.try_inverse().ok_or_else(|| {
                                err(
                                    format!("skins[{}].inverseBindMatrices[{j}]", s.index()),
                                    "not invertible".into(),
                                )
                            })
                        })
                        .collect::<Result<_, _>>()?
                }
                None => skin_joints.iter().map(|&n| world[n]).collect(),
            }
        }
        None => Vec::new(),
    };
    let jcount = skin_joints.len();
    let joint_parent: Vec<Option<usize>> = skin_joints
        .iter()
        .map(|&n| {
            let mut p = parent[n];
            let mut steps = 0;
            while let Some(q) = p {
                if let Some(j) = skin_joints.iter().position(|&x| x == q) {
                    return Some(j);
                }
                p = parent[q];
                steps += 1;
                if steps > nodes.len() {
                    break;
                }
            }
            None
        })
        .collect();
    // Topological order, stable in skin order.
    let mut order: Vec<usize> = Vec::with_capacity(jcount);
    let mut placed = vec![false; jcount];
    while order.len() < jcount {
        let before = order.len();
        for j in 0..jcount {
            if !placed[j] && joint_parent[j].is_none_or(|p| placed[p]) {
                placed[j] = true;
                order.push(j);
            }
        }
        if order.len() == before {
            return Err(err("skins".into(), "joint hierarchy has a cycle".into()));
        }
    }
    // Place the bind pose in the scene's world frame: with the file's node pose at the bind
    // pose, `W_root * IBM_root` is the transform from the mesh's bind space to the world (e.g.
    // a Z-up to Y-up node above the armature). Applied to the mesh and every joint when it is
    // rigid; identity otherwise.
    let mut placement = Matrix4::identity();
    if let (Some(&root), true) = (order.first(), skin.is_some()) {
        let m = world[skin_joints[root]]
            * bind_world[root].try_inverse().unwrap_or_else(Matrix4::identity);
        let near_identity = (m - Matrix4::identity()).abs().max() < 1e-6;
        if rigid(&m).is_ok() && !near_identity {
            placement = m;
            for b in bind_world.iter_mut() {
                *b = m * *b;
            }
        }
    }
    let mut new_index = vec![0usize; jcount];
    for (k, &j) in order.iter().enumerate() {
        new_index[j] = k;
    }
    let mut joints = Vec::with_capacity(jcount);
    let mut used_names = std::collections::HashSet::new();
    for &j in &order {
        let node = &nodes[skin_joints[j]];
        let local = match joint_parent[j] {
            Some(p) => bind_world[p].try_inverse().map(|inv| inv * bind_world[j]),
            None => Some(bind_world[j]),
        }
        .ok_or_else(|| {
            err(
                format!("nodes[{}]", node.index()),
                "parent bind transform is not invertible".into(),
            )
        })?;
        let iso = rigid(&local).map_err(|m| {
            err(
                format!("nodes[{}] ({}) bind transform", node.index(), node.name().unwrap_or("")),
                m,
            )
        })?;
        let mut name = sanitize(node.name(), format!("joint{}", node.index()));
        if !used_names.insert(name.clone()) {
            let mut n = 2;
            while !used_names.insert(format!("{name}_{n}")) {
                n += 1;
            }
            name = format!("{name}_{n}");
        }
        joints.push(Joint {
            name,
            parent: joint_parent[j].map(|p| new_index[p]),
            translation: iso.translation.vector,
            orient: iso.rotation,
        });
    }
    let mut skeleton = Skeleton { joints, dofs: Vec::new() };

    // Mesh: all triangle primitives.
    let node_world = world[mesh_node.index()];
    let mut positions: Vec<Vector3<f64>> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut slots: Vec<Vec<(u32, f64)>> = Vec::new();
    let mut any_weights = false;
    let mut sets_max = 0u32;
    for prim in gmesh.primitives() {
        let f = |s: &str| format!("meshes[{}].primitives[{}].{s}", gmesh.index(), prim.index());
        if prim.mode() != gltf::mesh::Mode::Triangles {
            return Err(err(
                f("mode"),
                format!("{:?}: only triangle lists are supported", prim.mode()),
            ));
        }
        let reader = prim.reader(get);
        let base = positions.len() as u32;
        let pos: Vec<[f32; 3]> = reader
            .read_positions()
            .ok_or_else(|| err(f("attributes.POSITION"), "missing".into()))?
            .collect();
        let n = pos.len();
        for (i, p) in pos.iter().enumerate() {
            if !p.iter().all(|x| x.is_finite()) {
                return Err(err(f("attributes.POSITION"), format!("vertex {i} is not finite")));
            }
            let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            // A skinned mesh's node transform is ignored (glTF 2.0 §3.7.3.3); a plain mesh is
            // placed by it.
            positions.push(if skinned_node {
                placement.transform_point(&v.into()).coords
            } else {
                node_world.transform_point(&v.into()).coords
            });
        }
        let idx: Vec<u32> = match reader.read_indices() {
            Some(r) => r.into_u32().collect(),
            None => (0..n as u32).collect(),
        };
        if idx.len() % 3 != 0 {
            return Err(err(
                f("indices"),
                format!("{} indices do not make whole triangles", idx.len()),
            ));
        }
        for (t, c) in idx.chunks_exact(3).enumerate() {
            if let Some(&bad) = c.iter().find(|&&x| x as usize >= n) {
                return Err(err(
                    f("indices"),
                    format!("triangle {t}: index {bad} out of range ({n} vertices)"),
                ));
            }
            triangles.push([base + c[0], base + c[1], base + c[2]]);
        }
        let mut vslots: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
        let mut set = 0u32;
        while let (Some(jr), Some(wr)) = (reader.read_joints(set), reader.read_weights(set)) {
            any_weights = true;
            let js: Vec<[u16; 4]> = jr.into_u16().collect();
            let ws: Vec<[f32; 4]> = wr.into_f32().collect();
            if js.len() != n || ws.len() != n {
                return Err(err(
                    f(&format!("attributes.JOINTS_{set}")),
                    format!("{} / {} entries for {n} vertices", js.len(), ws.len()),
                ));
            }
            for i in 0..n {
                for c in 0..4 {
                    let w = ws[i][c];
                    if !w.is_finite() || w < 0.0 {
                        return Err(err(
                            f(&format!("attributes.WEIGHTS_{set}")),
                            format!("vertex {i}: weight {w}"),
                        ));
                    }
                    if w > 0.0 {
                        let jj = js[i][c] as usize;
                        if jj >= jcount {
                            return Err(err(
                                f(&format!("attributes.JOINTS_{set}")),
                                format!("vertex {i}: joint {jj} out of range ({jcount} joints)"),
                            ));
                        }
                        vslots[i].push((new_index[jj] as u32, w as f64));
                    }
                }
            }
            set += 1;
        }
        sets_max = sets_max.max(set);
        slots.extend(vslots);
    }
    let mesh = Mesh { positions, triangles };
    mesh.validate().map_err(|e| FormatError::model(path, e))?;

    let weights = if any_weights && skin.is_some() {
        let k = (sets_max as usize * 4).max(1);
        let mut bones = vec![0u32; slots.len() * k];
        let mut wts = vec![0.0f64; slots.len() * k];
        for (i, s) in slots.iter_mut().enumerate() {
            // Merge duplicate joints, sort by weight (largest first), renormalise.
            s.sort_by_key(|x| x.0);
            let mut merged: Vec<(u32, f64)> = Vec::with_capacity(s.len());
            for &(b, w) in s.iter() {
                match merged.last_mut() {
                    Some(last) if last.0 == b => last.1 += w,
                    _ => merged.push((b, w)),
                }
            }
            merged.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            let sum: f64 = merged.iter().map(|x| x.1).sum();
            if merged.is_empty() || sum <= 0.0 {
                return Err(err(
                    format!("meshes[{}] weights", gmesh.index()),
                    format!("vertex {i} has no positive weight"),
                ));
            }
            for (slot, (b, w)) in merged.iter().enumerate().take(k) {
                bones[i * k + slot] = *b;
                wts[i * k + slot] = w / sum;
            }
        }
        Some(SparseWeights { influences: k, bones, weights: wts })
    } else {
        None
    };

    // helperbones' exact data, when present (GLB only).
    let mut exact = false;
    if bytes.starts_with(b"glTF") {
        let glb = parse_glb(path, bytes)?;
        if let Some(hb) = glb.json.get("extras").and_then(|e| e.get("helperbones")) {
            let (pos, skel) = parse_exact(path, hb, &mesh, &skeleton)?;
            let mut m = mesh;
            m.positions = pos;
            skeleton = skel;
            exact = true;
            return Ok(SkinnedMesh {
                mesh: m,
                skeleton,
                weights,
                joint_nodes: order.iter().map(|&j| skin_joints[j]).collect(),
                mesh_node: mesh_node.index(),
                skin: skin.map(|s| s.index()),
                exact,
            });
        }
    }
    Ok(SkinnedMesh {
        mesh,
        skeleton,
        weights,
        joint_nodes: order.iter().map(|&j| skin_joints[j]).collect(),
        mesh_node: mesh_node.index(),
        skin: skin.map(|s| s.index()),
        exact,
    })
}

/// Checks `extras.helperbones` against the float32 data and returns the exact positions and
/// skeleton.
fn parse_exact(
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-triangle GLB whose POSITION accessor has `edit` applied.
    fn triangle_glb(edit: impl FnOnce(&mut serde_json::Map<String, Value>)) -> Vec<u8> {
        let mut b = GlbBuilder::new();
        let pos = b.push_f32(
            &[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.5],
            AccessorType::Vec3,
            Some(Target::ArrayBuffer),
            true,
        );
        let idx = b.push_u32(&[0, 1, 2], AccessorType::Scalar, Some(Target::ElementArrayBuffer));
        let mesh = b.push(
            "meshes",
            json!({"primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]}),
        );
        let node = b.push("nodes", json!({"mesh": mesh}));
        b.push("scenes", json!({"nodes": [node]}));
        edit(b.json_mut());
        b.to_bytes(Path::new("t.glb")).unwrap()
    }

    #[test]
    fn reads_a_plain_mesh() {
        let s = parse_skinned(Path::new("t.glb"), &triangle_glb(|_| {})).unwrap();
        assert_eq!((s.mesh.vertex_count(), s.mesh.triangle_count()), (3, 1));
    }

    #[test]
    fn a_glb_length_below_its_header_is_an_error_not_a_panic() {
        // Fuzzer find (fuzz/ target `gltf_skinned`): a declared length of 11 made the gltf
        // crate's `length - 12` underflow (a panic with debug assertions).
        let mut bytes = triangle_glb(|_| {});
        bytes[8..12].copy_from_slice(&11u32.to_le_bytes());
        let e = parse_skinned(Path::new("t.glb"), &bytes).unwrap_err().to_string();
        assert!(e.contains("t.glb") && e.contains("header.length"), "{e}");
    }

    #[test]
    fn non_finite_matrices_are_errors_not_endless_loops() {
        // Fuzzer find (fuzz/ target `gltf_skinned`, a timeout): a NaN in the inverse bind
        // matrices passed `rigid`'s checks and `Rotation3::from_matrix` iterated forever.
        let mut m = Matrix4::<f64>::identity();
        m[(0, 1)] = f64::NAN;
        assert!(rigid(&m).is_err());
        let mut b = GlbBuilder::new();
        let pos = b.push_f32(
            &[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.5],
            AccessorType::Vec3,
            Some(Target::ArrayBuffer),
            true,
        );
        let idx = b.push_u32(&[0, 1, 2], AccessorType::Scalar, Some(Target::ElementArrayBuffer));
        let mut ibm =
            [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        ibm[1] = f32::NAN;
        let bytes_ibm: Vec<u8> = ibm.iter().flat_map(|x| x.to_le_bytes()).collect();
        let view = b.push_view(&bytes_ibm, None);
        let acc = b.push(
            "accessors",
            json!({"bufferView": view, "componentType": 5126, "count": 1, "type": "MAT4"}),
        );
        let mesh = b.push(
            "meshes",
            json!({"primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]}),
        );
        let joint = b.push("nodes", json!({"name": "j"}));
        let skin = b.push("skins", json!({"joints": [joint], "inverseBindMatrices": acc}));
        let node = b.push("nodes", json!({"mesh": mesh, "skin": skin}));
        b.push("scenes", json!({"nodes": [joint, node]}));
        let bytes = b.to_bytes(Path::new("t.glb")).unwrap();
        let e = parse_skinned(Path::new("t.glb"), &bytes).unwrap_err().to_string();
        assert!(e.contains("t.glb") && e.contains("inverseBindMatrices[0]"), "{e}");
    }

    #[test]
    fn accessor_ranges_that_overflow_are_errors_not_panics() {
        // The accessor check summed offset + stride * (count - 1) + size unchecked: huge values
        // wrapped (release) or panicked (debug) instead of failing the check.
        for (key, value) in [("count", u64::MAX / 2), ("byteOffset", u64::MAX - 3)] {
            let bytes = triangle_glb(|j| j["accessors"][0][key] = value.into());
            match parse_skinned(Path::new("t.glb"), &bytes) {
                Err(e) => assert!(e.to_string().contains("t.glb"), "{e}"),
                Ok(s) => panic!("{key} = {value} accepted: {s:?}"),
            }
        }
    }
}
