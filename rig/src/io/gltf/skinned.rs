//! The reader of skinned meshes in glTF 2.0 ([`read_skinned`]): any skinned glTF/GLB
//! (RiggedSimple, CesiumMan, a user's asset, a dataset's `bind.glb`), read through
//! [`super::container`]: the first node with a mesh and a skin (else the first node with a
//! mesh), all its triangle primitives concatenated, joints topologically sorted from the skin.
//! A file that carries helperbones' exact data (`bind.glb`, see [`super::bind`]) gives them
//! back bit for bit.
//!
//! [`read_skinned_dressing`] reads the same mesh (the same code, the same vertices in the same
//! order, the same bits) and also what its vertices carry for an exported rig's dressing
//! ([`crate::dress`]): `TEXCOORD_0` (float, or normalized unsigned byte/short), `NORMAL` and
//! `TANGENT` (float), each kept only when every concatenated primitive has it. Normals and
//! tangents are placed like the positions: untouched when the placement is the identity, else
//! turned by its linear part `L` (normals by `L^-T`, tangents by `L`, both renormalised; a
//! tangent's `w` times the sign of `det L`).

use super::bind::parse_exact;
use super::container::{parse, AccessorType, ComponentType, Container};
use crate::dress::SurfaceAttributes;
use crate::error::FormatError;
use crate::mesh::Mesh;
use crate::model::SparseWeights;
use crate::skeleton::{Joint, Skeleton};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Map, Value};
use std::collections::{HashMap, HashSet};
use std::path::Path;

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

/// A column-major glTF matrix (`m[c][r]`) in f64.
fn matrix_of(m: [[f32; 4]; 4]) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| m[c][r] as f64)
}

/// `T * R * S` of a node's TRS in f32, column-major, computed exactly as the `gltf` crate did
/// (this reader's former parser), so that a user's mesh reads back bit for bit as before.
fn trs_matrix(t: [f32; 3], q: [f32; 4], s: [f32; 3]) -> [[f32; 4]; 4] {
    let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
    let (x2, y2, z2) = (x + x, y + y, z + z);
    let (xx2, xy2, xz2) = (x2 * x, x2 * y, x2 * z);
    let (yy2, yz2, zz2) = (y2 * y, y2 * z, z2 * z);
    let (sy2, sz2, sx2) = (y2 * w, z2 * w, x2 * w);
    let r = [
        [1.0 - yy2 - zz2, xy2 + sz2, xz2 - sy2, 0.0],
        [xy2 - sz2, 1.0 - xx2 - zz2, yz2 + sx2, 0.0],
        [xz2 + sy2, yz2 - sx2, 1.0 - xx2 - yy2, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let tm =
        [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [t[0], t[1], t[2], 1.0]];
    let sm =
        [[s[0], 0.0, 0.0, 0.0], [0.0, s[1], 0.0, 0.0], [0.0, 0.0, s[2], 0.0], [0.0, 0.0, 0.0, 1.0]];
    mul_f32(&mul_f32(&tm, &r), &sm)
}

/// Column-major 4x4 product in f32, summed left to right.
fn mul_f32(a: &[[f32; 4]; 4], b: &[[f32; 4]; 4]) -> [[f32; 4]; 4] {
    let mut out = [[0.0f32; 4]; 4];
    for (o, bc) in out.iter_mut().zip(b) {
        for (r, x) in o.iter_mut().enumerate() {
            *x = a[0][r] * bc[0] + a[1][r] * bc[1] + a[2][r] * bc[2] + a[3][r] * bc[3];
        }
    }
    out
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
/// errors, and external buffers (`uri`) are resolved against its folder (see
/// [`super::uri`]).
pub fn parse_skinned(path: &Path, bytes: &[u8]) -> Result<SkinnedMesh, FormatError> {
    let c = parse(path, bytes)?;
    Ok(read_document(&c, false)?.0)
}

/// [`read_skinned`], plus the attributes of the mesh's vertices (see the module doc), one
/// entry per vertex of `SkinnedMesh::mesh` (whose triangles are the input's).
pub fn read_skinned_dressing(path: &Path) -> Result<(SkinnedMesh, SurfaceAttributes), FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    parse_skinned_dressing(path, &bytes)
}

/// [`parse_skinned`], plus the attributes (see [`read_skinned_dressing`]).
pub fn parse_skinned_dressing(
    path: &Path,
    bytes: &[u8],
) -> Result<(SkinnedMesh, SurfaceAttributes), FormatError> {
    let c = parse(path, bytes)?;
    let (mesh, attributes) = read_document(&c, true)?;
    Ok((mesh, attributes.unwrap_or_default()))
}

/// The attributes of the primitives read so far: `None` once a primitive lacks one.
struct AttributeLists {
    texcoords: Option<Vec<[f32; 2]>>,
    normals: Option<Vec<[f32; 3]>>,
    tangents: Option<Vec<[f32; 4]>>,
}

/// Reads `TEXCOORD_0`, `NORMAL` and `TANGENT` of a primitive of `n` vertices into `lists`
/// (`f` names a field of the primitive).
fn read_attributes(
    c: &Container,
    attrs: &Map<String, Value>,
    n: usize,
    f: &dyn Fn(&str) -> String,
    lists: &mut AttributeLists,
) -> Result<(), FormatError> {
    let values = |key: &str,
                  ty: AccessorType,
                  components: &[ComponentType]|
     -> Result<Option<Vec<f32>>, FormatError> {
        let Some(v) = attrs.get(key) else { return Ok(None) };
        let field = f(&format!("attributes.{key}"));
        let a = typed_accessor(c, v, &field, ty, components)?;
        if a.count != n {
            return Err(ferr(c, field, format!("{} entries for {n} vertices", a.count)));
        }
        if a.component != ComponentType::F32 && !a.normalized {
            return Err(ferr(
                c,
                field,
                format!("{:?} values must be normalized (glTF 2.0 §3.7.2.1)", a.component),
            ));
        }
        let out: Vec<f32> = match a.component {
            // Exact quotients (the container's `floats` multiplies by the reciprocal).
            ComponentType::U8 => a.bytes.iter().map(|&x| x as f32 / 255.0).collect(),
            ComponentType::U16 => a
                .bytes
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]) as f32 / 65535.0)
                .collect(),
            _ => a.floats(false),
        };
        if let Some(k) = out.iter().position(|x| !x.is_finite()) {
            let vertex = k / ty.components();
            return Err(ferr(c, field, format!("vertex {vertex} is not finite")));
        }
        Ok(Some(out))
    };
    if let Some(l) = lists.texcoords.as_mut() {
        let unorm = [ComponentType::F32, ComponentType::U8, ComponentType::U16];
        match values("TEXCOORD_0", AccessorType::Vec2, &unorm)? {
            Some(v) => l.extend(v.chunks_exact(2).map(|x| [x[0], x[1]])),
            None => lists.texcoords = None,
        }
    }
    if let Some(l) = lists.normals.as_mut() {
        match values("NORMAL", AccessorType::Vec3, &[ComponentType::F32])? {
            Some(v) => l.extend(v.chunks_exact(3).map(|x| [x[0], x[1], x[2]])),
            None => lists.normals = None,
        }
    }
    if let Some(l) = lists.tangents.as_mut() {
        match values("TANGENT", AccessorType::Vec4, &[ComponentType::F32])? {
            Some(v) => l.extend(v.chunks_exact(4).map(|x| [x[0], x[1], x[2], x[3]])),
            None => lists.tangents = None,
        }
    }
    Ok(())
}

/// Places normals and tangents by the mesh's placement `m` (see the module doc); `None` when
/// its linear part is singular.
fn place_attributes(a: &mut SurfaceAttributes, m: &Matrix4<f64>) -> Option<()> {
    if *m == Matrix4::identity() {
        return Some(());
    }
    let l: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let normal_m = l.try_inverse()?.transpose();
    let sign = if l.determinant() < 0.0 { -1.0f32 } else { 1.0 };
    let unit = |v: Vector3<f64>| {
        let len = v.norm();
        let v = if len > 0.0 && len.is_finite() { v / len } else { v };
        [v.x as f32, v.y as f32, v.z as f32]
    };
    let vec = |x: &[f32]| Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64);
    for n in a.normals.iter_mut().flatten() {
        *n = unit(normal_m * vec(n));
    }
    for t in a.tangents.iter_mut().flatten() {
        let [x, y, z] = unit(l * vec(t));
        *t = [x, y, z, t[3] * sign];
    }
    Some(())
}

/// A node, its references checked.
struct Node<'a> {
    name: Option<&'a str>,
    children: Vec<usize>,
    mesh: Option<usize>,
    skin: Option<usize>,
    /// Local transform, column-major (`m[c][r]`), f32 as stored.
    local: [[f32; 4]; 4],
}

/// Shorthand for an error naming `field` of the container's file.
fn ferr(c: &Container, field: impl Into<String>, msg: impl Into<String>) -> FormatError {
    FormatError::field(&c.path, field, msg)
}

/// `v[key]` as an index below `limit` (`what` names the array it indexes), if present.
fn opt_index(
    c: &Container,
    v: &Value,
    key: &str,
    field: &str,
    limit: usize,
    what: &str,
) -> Result<Option<usize>, FormatError> {
    match v.get(key) {
        None => Ok(None),
        Some(x) => match x.as_u64().and_then(|i| usize::try_from(i).ok()) {
            Some(i) if i < limit => Ok(Some(i)),
            _ => Err(ferr(
                c,
                format!("{field}.{key}"),
                format!("{x} is not an index of {what} ({limit} of them)"),
            )),
        },
    }
}

/// `v[key]`, an array of `N` numbers, as f32 (as glTF stores them), if present.
fn opt_numbers<const N: usize>(
    c: &Container,
    v: &Value,
    key: &str,
    field: &str,
) -> Result<Option<[f32; N]>, FormatError> {
    let Some(x) = v.get(key) else { return Ok(None) };
    let bad = || ferr(c, format!("{field}.{key}"), format!("expected an array of {N} numbers"));
    let a = x.as_array().filter(|a| a.len() == N).ok_or_else(bad)?;
    let mut out = [0.0f32; N];
    for (o, y) in out.iter_mut().zip(a) {
        *o = y.as_f64().ok_or_else(bad)? as f32;
    }
    Ok(Some(out))
}

fn read_nodes(c: &Container) -> Result<Vec<Node<'_>>, FormatError> {
    let list = c.items("nodes")?;
    let (n, meshes, skins) = (list.len(), c.items("meshes")?.len(), c.items("skins")?.len());
    let mut nodes = Vec::with_capacity(n);
    for (i, v) in list.iter().enumerate() {
        let field = format!("nodes[{i}]");
        if !v.is_object() {
            return Err(ferr(c, field, "not an object"));
        }
        let mut children = Vec::new();
        if let Some(a) = v.get("children") {
            let a =
                a.as_array().ok_or_else(|| ferr(c, format!("{field}.children"), "not an array"))?;
            for x in a {
                match x.as_u64().and_then(|k| usize::try_from(k).ok()) {
                    Some(k) if k < n => children.push(k),
                    _ => {
                        return Err(ferr(
                            c,
                            format!("{field}.children"),
                            format!("{x} is not an index of nodes ({n} of them)"),
                        ))
                    }
                }
            }
        }
        let local = match opt_numbers::<16>(c, v, "matrix", &field)? {
            Some(m) => [
                [m[0], m[1], m[2], m[3]],
                [m[4], m[5], m[6], m[7]],
                [m[8], m[9], m[10], m[11]],
                [m[12], m[13], m[14], m[15]],
            ],
            None => trs_matrix(
                opt_numbers::<3>(c, v, "translation", &field)?.unwrap_or([0.0; 3]),
                opt_numbers::<4>(c, v, "rotation", &field)?.unwrap_or([0.0, 0.0, 0.0, 1.0]),
                opt_numbers::<3>(c, v, "scale", &field)?.unwrap_or([1.0; 3]),
            ),
        };
        nodes.push(Node {
            name: v.get("name").and_then(Value::as_str),
            children,
            mesh: opt_index(c, v, "mesh", &field, meshes, "meshes")?,
            skin: opt_index(c, v, "skin", &field, skins, "skins")?,
            local,
        });
    }
    Ok(nodes)
}

/// Accessor `index` (named `field` in errors) with its type and component type checked.
fn typed_accessor(
    c: &Container,
    index: &Value,
    field: &str,
    ty: AccessorType,
    components: &[ComponentType],
) -> Result<super::container::AccessorData, FormatError> {
    let i = index
        .as_u64()
        .and_then(|i| usize::try_from(i).ok())
        .ok_or_else(|| ferr(c, field, format!("{index} is not an accessor index")))?;
    let a = c.accessor(i)?;
    if a.ty != ty || !components.contains(&a.component) {
        let want: Vec<String> = components.iter().map(|x| format!("{x:?}")).collect();
        return Err(ferr(
            c,
            field,
            format!(
                "accessors[{i}] is {} {:?}, expected {} of {}",
                a.ty.as_str(),
                a.component,
                ty.as_str(),
                want.join("/")
            ),
        ));
    }
    Ok(a)
}

/// The name of a primitive mode.
fn mode_name(mode: u64) -> &'static str {
    match mode {
        0 => "POINTS",
        1 => "LINES",
        2 => "LINE_LOOP",
        3 => "LINE_STRIP",
        4 => "TRIANGLES",
        5 => "TRIANGLE_STRIP",
        6 => "TRIANGLE_FAN",
        _ => "an unknown mode",
    }
}

/// Topological order of joints with parents `joint_parent`, stable in skin order: what
/// repeated passes over the joints (each placing, in skin order, every joint whose parent is
/// placed) give, computed directly: a joint lands in its parent's pass when it comes after the
/// parent, else in the next pass. `None` if the parents have a cycle.
fn joint_order(joint_parent: &[Option<usize>]) -> Option<Vec<usize>> {
    let jcount = joint_parent.len();
    let mut pass: Vec<Option<usize>> = vec![None; jcount];
    let mut up = Vec::new();
    for j in 0..jcount {
        up.clear();
        let mut at = Some(j);
        while let Some(k) = at {
            if pass[k].is_some() {
                break;
            }
            up.push(k);
            if up.len() > jcount {
                return None;
            }
            at = joint_parent[k];
        }
        for &k in up.iter().rev() {
            pass[k] = Some(match joint_parent[k] {
                None => 0,
                Some(p) => pass[p].unwrap_or(0) + usize::from(p > k),
            });
        }
    }
    let mut order: Vec<usize> = (0..jcount).collect();
    order.sort_by_key(|&j| (pass[j], j));
    Some(order)
}

/// The skinned mesh of `c`, and with `with_attributes` its vertices' attributes.
fn read_document(
    c: &Container,
    with_attributes: bool,
) -> Result<(SkinnedMesh, Option<SurfaceAttributes>), FormatError> {
    let path = c.path.as_path();
    let err = |field: String, msg: String| FormatError::field(path, field, msg);
    let nodes = read_nodes(c)?;
    let n = nodes.len();

    // Parents (a node has at most one) and world transforms of every node.
    let mut parent: Vec<Option<usize>> = vec![None; n];
    for (p, node) in nodes.iter().enumerate() {
        for &ch in &node.children {
            match parent[ch] {
                Some(q) if q != p => {
                    return Err(err(
                        format!("nodes[{ch}]"),
                        format!("a child of both nodes[{q}] and nodes[{p}]"),
                    ))
                }
                _ => parent[ch] = Some(p),
            }
        }
    }
    let local: Vec<Matrix4<f64>> = nodes.iter().map(|x| matrix_of(x.local)).collect();
    let mut world: Vec<Option<Matrix4<f64>>> = vec![None; n];
    let mut chain = Vec::new();
    for i in 0..n {
        chain.clear();
        let mut at = Some(i);
        while let Some(k) = at {
            if world[k].is_some() {
                break;
            }
            chain.push(k);
            if chain.len() > n {
                return Err(err(
                    "nodes".into(),
                    format!("the hierarchy has a cycle through nodes[{i}]"),
                ));
            }
            at = parent[k];
        }
        for &k in chain.iter().rev() {
            let w = parent[k].and_then(|p| world[p]).map_or(local[k], |pw| pw * local[k]);
            world[k] = Some(w);
        }
    }
    let world: Vec<Matrix4<f64>> =
        world.into_iter().map(|w| w.unwrap_or_else(Matrix4::identity)).collect();

    let mesh_i = nodes
        .iter()
        .position(|x| x.mesh.is_some() && x.skin.is_some())
        .or_else(|| nodes.iter().position(|x| x.mesh.is_some()))
        .ok_or_else(|| err("nodes".into(), "no node has a mesh".into()))?;
    let mesh_node = &nodes[mesh_i];
    let gmesh = mesh_node.mesh.unwrap_or_default();
    // A mesh without a skin in a file with exactly one skin (helperbones' unweighted bind.glb):
    // that skin still defines the skeleton.
    let skinned_node = mesh_node.skin.is_some();
    let skin = mesh_node.skin.or(if c.items("skins")?.len() == 1 { Some(0) } else { None });

    // Skeleton: the skin's joints, parents first.
    let mut skin_joints: Vec<usize> = Vec::new();
    let mut bind_world: Vec<Matrix4<f64>> = Vec::new();
    if let Some(s) = skin {
        let sf = format!("skins[{s}]");
        let sv = c.item("skins", s)?;
        let joints = sv
            .get("joints")
            .and_then(Value::as_array)
            .ok_or_else(|| err(format!("{sf}.joints"), "missing or not an array".into()))?;
        for x in joints {
            match x.as_u64().and_then(|k| usize::try_from(k).ok()) {
                Some(k) if k < n => skin_joints.push(k),
                _ => {
                    return Err(err(
                        format!("{sf}.joints"),
                        format!("{x} is not an index of nodes ({n} of them)"),
                    ))
                }
            }
        }
        bind_world = match sv.get("inverseBindMatrices") {
            Some(ibm) => {
                let field = format!("{sf}.inverseBindMatrices");
                let a = typed_accessor(c, ibm, &field, AccessorType::Mat4, &[ComponentType::F32])?;
                let m: Vec<Matrix4<f64>> = a
                    .floats(false)
                    .chunks_exact(16)
                    .map(|v| Matrix4::from_fn(|r, col| v[col * 4 + r] as f64))
                    .collect();
                if let Some(j) = m.iter().position(|x| !x.iter().all(|v| v.is_finite())) {
                    return Err(err(format!("{field}[{j}]"), "not finite".into()));
                }
                if m.len() != skin_joints.len() {
                    return Err(err(
                        field,
                        format!("{} matrices for {} joints", m.len(), skin_joints.len()),
                    ));
                }
                m.iter()
                    .enumerate()
                    .map(|(j, x)| {
                        x.try_inverse()
                            .ok_or_else(|| err(format!("{field}[{j}]"), "not invertible".into()))
                    })
                    .collect::<Result<_, _>>()?
            }
            None => skin_joints.iter().map(|&k| world[k]).collect(),
        };
    }
    let jcount = skin_joints.len();
    let mut joint_of_node: HashMap<usize, usize> = HashMap::with_capacity(jcount);
    for (j, &k) in skin_joints.iter().enumerate() {
        joint_of_node.entry(k).or_insert(j);
    }
    // The nearest ancestor of each joint that is a joint (the node hierarchy has no cycle).
    let joint_parent: Vec<Option<usize>> = skin_joints
        .iter()
        .map(|&k| {
            let mut p = parent[k];
            while let Some(q) = p {
                if let Some(&j) = joint_of_node.get(&q) {
                    return Some(j);
                }
                p = parent[q];
            }
            None
        })
        .collect();
    let order = joint_order(&joint_parent)
        .ok_or_else(|| err("skins".into(), "joint hierarchy has a cycle".into()))?;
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
    let mut used_names = HashSet::new();
    let mut next_suffix: HashMap<String, usize> = HashMap::new();
    for &j in &order {
        let node_i = skin_joints[j];
        let node = &nodes[node_i];
        let local = match joint_parent[j] {
            Some(p) => bind_world[p].try_inverse().map(|inv| inv * bind_world[j]),
            None => Some(bind_world[j]),
        }
        .ok_or_else(|| {
            err(format!("nodes[{node_i}]"), "parent bind transform is not invertible".into())
        })?;
        let iso = rigid(&local).map_err(|m| {
            err(format!("nodes[{node_i}] ({}) bind transform", node.name.unwrap_or("")), m)
        })?;
        let mut name = sanitize(node.name, format!("joint{node_i}"));
        if !used_names.insert(name.clone()) {
            // The first free `name_2`, `name_3`, ... (counting on from the last one given).
            let mut k = next_suffix.get(&name).copied().unwrap_or(2);
            while !used_names.insert(format!("{name}_{k}")) {
                k += 1;
            }
            next_suffix.insert(name.clone(), k + 1);
            name = format!("{name}_{k}");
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
    let node_world = world[mesh_i];
    let mf = format!("meshes[{gmesh}]");
    let prims = c
        .item("meshes", gmesh)?
        .get("primitives")
        .and_then(Value::as_array)
        .ok_or_else(|| err(format!("{mf}.primitives"), "missing or not an array".into()))?;
    let mut positions: Vec<Vector3<f64>> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut slots: Vec<Vec<(u32, f64)>> = Vec::new();
    let mut any_weights = false;
    let mut sets_max = 0u32;
    let no_attributes = Map::new();
    let mut lists = with_attributes.then_some(AttributeLists {
        texcoords: Some(Vec::new()),
        normals: Some(Vec::new()),
        tangents: Some(Vec::new()),
    });
    for (pi, prim) in prims.iter().enumerate() {
        let f = |s: &str| format!("{mf}.primitives[{pi}].{s}");
        let mode = match prim.get("mode") {
            None => 4,
            Some(m) => m.as_u64().ok_or_else(|| err(f("mode"), format!("{m} is not a mode")))?,
        };
        if mode != 4 {
            return Err(err(
                f("mode"),
                format!("{} ({mode}): only triangle lists are supported", mode_name(mode)),
            ));
        }
        let attrs = match prim.get("attributes") {
            None => &no_attributes,
            Some(a) => a.as_object().ok_or_else(|| err(f("attributes"), "not an object".into()))?,
        };
        let base = positions.len() as u32;
        let pos_v =
            attrs.get("POSITION").ok_or_else(|| err(f("attributes.POSITION"), "missing".into()))?;
        let pos = typed_accessor(
            c,
            pos_v,
            &f("attributes.POSITION"),
            AccessorType::Vec3,
            &[ComponentType::F32],
        )?
        .floats(false);
        let n = pos.len() / 3;
        for (i, p) in pos.chunks_exact(3).enumerate() {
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
        if let Some(lists) = lists.as_mut() {
            read_attributes(c, attrs, n, &f, lists)?;
        }
        let idx: Vec<u32> = match prim.get("indices") {
            Some(iv) => typed_accessor(
                c,
                iv,
                &f("indices"),
                AccessorType::Scalar,
                &[ComponentType::U8, ComponentType::U16, ComponentType::U32],
            )?
            .unsigned()
            .unwrap_or_default(),
            None => (0..n as u32).collect(),
        };
        if idx.len() % 3 != 0 {
            return Err(err(
                f("indices"),
                format!("{} indices do not make whole triangles", idx.len()),
            ));
        }
        for (t, tri) in idx.chunks_exact(3).enumerate() {
            if let Some(&bad) = tri.iter().find(|&&x| x as usize >= n) {
                return Err(err(
                    f("indices"),
                    format!("triangle {t}: index {bad} out of range ({n} vertices)"),
                ));
            }
            triangles.push([base + tri[0], base + tri[1], base + tri[2]]);
        }
        let mut vslots: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
        let mut set = 0u32;
        while let (Some(jv), Some(wv)) =
            (attrs.get(&format!("JOINTS_{set}")), attrs.get(&format!("WEIGHTS_{set}")))
        {
            any_weights = true;
            let jf = f(&format!("attributes.JOINTS_{set}"));
            let wf = f(&format!("attributes.WEIGHTS_{set}"));
            let js = typed_accessor(
                c,
                jv,
                &jf,
                AccessorType::Vec4,
                &[ComponentType::U8, ComponentType::U16],
            )?
            .unsigned()
            .unwrap_or_default();
            // Integer weights are normalized by definition (glTF 2.0 §3.7.3.3).
            let ws = typed_accessor(
                c,
                wv,
                &wf,
                AccessorType::Vec4,
                &[ComponentType::F32, ComponentType::U8, ComponentType::U16],
            )?
            .floats(true);
            if js.len() != n * 4 || ws.len() != n * 4 {
                return Err(err(
                    jf,
                    format!("{} / {} entries for {n} vertices", js.len() / 4, ws.len() / 4),
                ));
            }
            for i in 0..n {
                for s in 0..4 {
                    let w = ws[i * 4 + s];
                    if !w.is_finite() || w < 0.0 {
                        return Err(err(wf, format!("vertex {i}: weight {w}")));
                    }
                    if w > 0.0 {
                        let jj = js[i * 4 + s] as usize;
                        if jj >= jcount {
                            return Err(err(
                                jf,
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
                    format!("{mf} weights"),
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

    // helperbones' exact data, when present.
    let mut mesh = mesh;
    let mut exact = false;
    if let Some(hb) = c.json.get("extras").and_then(|e| e.get("helperbones")) {
        let (pos, skel) = parse_exact(path, hb, &mesh, &skeleton)?;
        mesh.positions = pos;
        skeleton = skel;
        exact = true;
    }
    let attributes = match lists {
        None => None,
        Some(l) => {
            let mut a = SurfaceAttributes {
                texcoords: l.texcoords,
                normals: l.normals,
                tangents: l.tangents,
            };
            let m = if skinned_node { placement } else { node_world };
            place_attributes(&mut a, &m).ok_or_else(|| {
                err(
                    format!("nodes[{mesh_i}]"),
                    "the mesh's placement is singular: its normals and tangents cannot follow"
                        .into(),
                )
            })?;
            Some(a)
        }
    };
    let skinned = SkinnedMesh {
        mesh,
        skeleton,
        weights,
        joint_nodes: order.iter().map(|&j| skin_joints[j]).collect(),
        mesh_node: mesh_i,
        skin,
        exact,
    };
    Ok((skinned, attributes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::gltf::container::{GlbBuilder, Target};
    use serde_json::json;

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
    fn dress_attributes_are_read_per_vertex_and_placed() {
        // Two primitives: f32 UVs + normals + tangents, then u16 normalized UVs only.
        let mut b = GlbBuilder::new();
        let tri = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.5];
        let arr = Some(Target::ArrayBuffer);
        let pos0 = b.push_f32(&tri, AccessorType::Vec3, arr, true);
        let pos1 = b.push_f32(&tri.map(|x| x + 2.0), AccessorType::Vec3, arr, true);
        let uv0 = b.push_f32(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6], AccessorType::Vec2, arr, false);
        let uv1 = b.push_u16(&[0, 65535, 13107, 1, 2, 3], AccessorType::Vec2, arr, true);
        let n0 = b.push_f32(&[0.0, 0.0, 1.0].repeat(3), AccessorType::Vec3, arr, false);
        let t0 = b.push_f32(&[1.0, 0.0, 0.0, -1.0].repeat(3), AccessorType::Vec4, arr, false);
        let mesh = b.push(
            "meshes",
            json!({"primitives": [
                {"attributes": {"POSITION": pos0, "TEXCOORD_0": uv0, "NORMAL": n0, "TANGENT": t0}},
                {"attributes": {"POSITION": pos1, "TEXCOORD_0": uv1}},
            ]}),
        );
        // A quarter turn about Y places the plain mesh.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let node = b.push("nodes", json!({"mesh": mesh, "rotation": [0.0, h, 0.0, h]}));
        b.push("scenes", json!({"nodes": [node]}));
        let bytes = b.to_bytes(Path::new("t.glb")).unwrap();
        let (s, a) = parse_skinned_dressing(Path::new("t.glb"), &bytes).unwrap();
        assert_eq!(s, parse_skinned(Path::new("t.glb"), &bytes).unwrap(), "the same mesh");
        let uv = a.texcoords.unwrap();
        assert_eq!(uv.len(), 6);
        assert_eq!(uv[..3], [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]);
        assert_eq!(uv[3..], [[0.0, 1.0], [0.2, 1.0 / 65535.0], [2.0 / 65535.0, 3.0 / 65535.0]]);
        assert_eq!((a.normals, a.tangents), (None, None), "the second primitive lacks them");

        // Its normals and tangents turn with the node: +Z -> +X, +X -> -Z, w kept.
        let mut b = GlbBuilder::new();
        let pos = b.push_f32(&tri, AccessorType::Vec3, arr, true);
        let n = b.push_f32(&[0.0, 0.0, 1.0].repeat(3), AccessorType::Vec3, arr, false);
        let t = b.push_f32(&[1.0, 0.0, 0.0, -1.0].repeat(3), AccessorType::Vec4, arr, false);
        let mesh = b.push(
            "meshes",
            json!({"primitives": [{"attributes": {"POSITION": pos, "NORMAL": n, "TANGENT": t}}]}),
        );
        let node = b.push("nodes", json!({"mesh": mesh, "rotation": [0.0, h, 0.0, h]}));
        b.push("scenes", json!({"nodes": [node]}));
        let bytes = b.to_bytes(Path::new("t.glb")).unwrap();
        let (s, a) = parse_skinned_dressing(Path::new("t.glb"), &bytes).unwrap();
        assert!((s.mesh.positions[1] - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
        let (n, t) = (a.normals.unwrap()[0], a.tangents.unwrap()[0]);
        assert!((n[0] - 1.0).abs() < 1e-6 && n[1].abs() < 1e-6 && n[2].abs() < 1e-6, "{n:?}");
        assert!(t[0].abs() < 1e-6 && (t[2] + 1.0).abs() < 1e-6 && t[3] == -1.0, "{t:?}");
        assert_eq!(a.texcoords, None);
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

    #[test]
    fn trs_matrices_match_the_gltf_crate_bit_for_bit() {
        let bits = |m: [[f32; 4]; 4]| m.map(|c| c.map(f32::to_bits));
        for k in 1..500u32 {
            let f = |a: f64| ((k as f64 * a).sin() * 3.0) as f32;
            let t = [f(1.1), f(2.3), f(0.7)];
            let q = [f(0.3), f(1.7), f(2.9), f(0.5)];
            let n = q.iter().map(|x| x * x).sum::<f32>().sqrt();
            let q = q.map(|x| x / n);
            let s = [1.0 + f(0.13).abs(), 1.0, 0.5 + f(0.41).abs()];
            let theirs =
                gltf::scene::Transform::Decomposed { translation: t, rotation: q, scale: s }
                    .matrix();
            assert_eq!(bits(trs_matrix(t, q, s)), bits(theirs), "{k}");
        }
    }

    #[test]
    fn joint_order_is_what_repeated_passes_give() {
        // The former algorithm: passes over the joints until all are placed.
        fn passes(parent: &[Option<usize>]) -> Vec<usize> {
            let mut order = Vec::new();
            let mut placed = vec![false; parent.len()];
            while order.len() < parent.len() {
                for j in 0..parent.len() {
                    if !placed[j] && parent[j].is_none_or(|p| placed[p]) {
                        placed[j] = true;
                        order.push(j);
                    }
                }
            }
            order
        }
        let mut seed = 12345u64;
        let mut next = |m: usize| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 33) as usize % m
        };
        for trial in 0..300 {
            let n = 1 + next(40);
            // A random forest: a random rank per joint, parents of lower rank.
            let mut rank: Vec<usize> = (0..n).collect();
            for i in (1..n).rev() {
                rank.swap(i, next(i + 1));
            }
            let parent: Vec<Option<usize>> = (0..n)
                .map(|j| {
                    let lower: Vec<usize> = (0..n).filter(|&p| rank[p] < rank[j]).collect();
                    (!lower.is_empty() && next(5) > 0).then(|| lower[next(lower.len())])
                })
                .collect();
            assert_eq!(joint_order(&parent).unwrap(), passes(&parent), "trial {trial}: {parent:?}");
        }
        assert_eq!(joint_order(&[Some(1), Some(0)]), None);
    }

    #[test]
    fn node_cycles_and_two_parents_are_errors() {
        for (children, want) in [
            (json!([[1], [0]]), "cycle"),
            (json!([[2], [2], []]), "a child of both nodes[0] and nodes[1]"),
            (json!([[7], []]), "nodes[0].children: 7 is not an index of nodes"),
        ] {
            let bytes = triangle_glb(|j| {
                let nodes: Vec<Value> = children
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|c| json!({"children": c}))
                    .chain([json!({"mesh": 0})])
                    .collect();
                j.insert("nodes".into(), Value::Array(nodes));
            });
            let e = parse_skinned(Path::new("t.glb"), &bytes).unwrap_err().to_string();
            assert!(e.contains("t.glb") && e.contains(want), "{e}");
        }
    }
}
