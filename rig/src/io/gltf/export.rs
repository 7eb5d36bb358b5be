//! glTF 2.0 (GLB) export of a rig: the skinned bind mesh, the primary joints and the helper
//! joints, sparse weights as `JOINTS_0`/`WEIGHTS_0`, a baked range-of-motion clip, and the
//! controllers in `extras`; and the reader of such a file ([`parse_exported_glb`]).
//!
//! # Layout
//! - Nodes `0..J`: the primary joints, in skeleton order, each with its rest TRS
//!   (`translation = t_j`, `rotation = O_j`); children as in the skeleton; `extras.helperbones =
//!   {"role": "primary", "index": j}`.
//! - Nodes `J..J+H`: the helpers, each a child of its parent primary joint, with its rest
//!   transform `L_h = T(t_h) R_h` as TRS; `extras.helperbones = {"role": "helper", "index": h,
//!   "bone": J + h, "parent": name}`.
//! - Node `J+H`: the skinned mesh, a root of the scene with no transform of its own; its
//!   primitive has `POSITION`, `NORMAL` (area-weighted unit vertex normals of the bind mesh,
//!   [`crate::mesh::vertex_normals`]), `JOINTS_0`, `WEIGHTS_0`, triangle indices and the default
//!   material of [`super::dress`] (a mesh without triangles is written as points, bare).
//! - Dressed ([`GltfExportConfig::dress`], [`crate::dress`]): the mesh is instead the source's
//!   vertex list and triangles (wound as the rig's), each source vertex `s` written as its
//!   welded bind vertex `b(s)` ([`crate::dress::map_to_bind`]): `POSITION` and
//!   `JOINTS_0`/`WEIGHTS_0` of `b(s)`, `NORMAL` the source's (else the computed normal of
//!   `b(s)`), `TEXCOORD_0` and `TANGENT` the source's when it has them (see
//!   [`super::dress`]). So the copies of a seam vertex get one position and one set of weights,
//!   and move as one. Everything else is as undressed.
//! - If the skeleton has several roots, one more node `helperbones_root` (identity) parents them
//!   and is appended to `skin.joints` after the helpers, so that the joints share a common root.
//! - `skin.joints` = `[0..J, J..J+H]` (bone `j` of the rig is joint `j` of the skin);
//!   `inverseBindMatrices` = `W_j(0)^-1` for the primaries and `B_h^-1` for the helpers.
//! - `skin.extras.helperbones` = the controller document of [`crate::io::controller_json`]
//!   (the same object as the JSON sidecar).
//! - Weights: at most 4 influences per vertex (the largest, renormalised), packed by
//!   [`super::weights::gltf_weights`] (the rule `bind.glb` uses too): sorted by weight, f32
//!   values that sum to 1 exactly as f32 and within one f32 ulp as f64 (the remainder goes on
//!   the largest); unused slots are joint 0 with weight 0. `JOINTS_0` is u8 up to 256 bones,
//!   else u16.
//! - Animation `range_of_motion` ([`GltfExportConfig::clip_frames`] frames at
//!   [`GltfExportConfig::fps`]): the path of [`range_of_motion`]; per frame the rotation of every
//!   primary joint with a DOF (`O_j Rz Ry Rx`) and the translation and rotation of every helper
//!   (`t_h + dt`, `R_h exp([w]_x)`, from its controller), LINEAR, each quaternion track kept in
//!   one hemisphere (consecutive keys have a non-negative dot product). A scaling helper (a
//!   controller with a log-scale channel) also has a `scale` track `[s, s, s]`, `s = exp(ls)`:
//!   glTF's node transform `T R S` is then exactly `L_h(theta) S(s)` of [`crate::runtime`].
//!   `animations[0].extras.helperbones = {"dof_names": [...], "poses": [[...], ...]}` holds the
//!   pose (radians) of every frame. This clip is the static rig's (the polynomial controllers
//!   alone) even when the rig has dynamic controllers: it is a sweep of the DOF space, not a
//!   motion at the dynamic model's frame rate.
//! - A baked motion ([`BakedMotion`], [`export_glb_with`]; `helperbones export --bake-clip`):
//!   one more animation, after `range_of_motion` (or the only one when `clip_frames = 0`),
//!   named [`BakedMotion::name`], one key per frame at [`BakedMotion::fps`], LINEAR, with the
//!   same tracks as `range_of_motion`. For a rig with dynamic controllers ([`crate::dynamic`])
//!   the helpers' keys are [`Rig::step`]'s, one model step per frame from rest (the clip's
//!   first frame has velocity 0 and state 0): `L_h = T(t_h + dt) R_h exp([w]_x)` with the
//!   channels `poly_h(theta[t]) + y[t]` (a scaling helper's `scale` stays the static one: the
//!   dynamic outputs are the six rigid channels). So any glTF player shows the jiggle without
//!   the runtime. The frame rate must then be the models' (`fps * dt = 1`, else an error).
//!   Its `extras.helperbones = {"dof_names", "fps", "poses", "source", "dynamic"}` (`dynamic`:
//!   whether the helper keys include the dynamic controllers).
use super::container::{parse_glb, AccessorType, Container, GlbBuilder, Target};
pub use super::weights::gltf_weights;
use crate::dress::{map_to_bind, Dressing};
use crate::dynamic::DynamicState;
use crate::error::FormatError;
use crate::error::ModelError;
use crate::io::controller_json::{self, ControllerDoc, ParsedControllers};
use crate::model::{Rig, SparseWeights};
use crate::runtime::{helper_local, RigWorkspace};
use crate::skeleton::Skeleton;
use nalgebra::{Isometry3, Matrix4, UnitQuaternion};
use serde_json::{json, Value};
use std::path::Path;
use std::sync::Arc;

/// Options of the glTF export.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GltfExportConfig {
    /// Frames of the baked range-of-motion clip; 0 writes no animation. Default: 121.
    pub clip_frames: usize,
    /// Frames per second of the clip. Default: 30.
    pub fps: f64,
    /// Dress the mesh from the mesh the rig was fitted on (see the module doc): its vertices
    /// (UV-seam copies kept), triangles, UVs, normals and tangents. Set by `helperbones export
    /// --dress-from`, never read from a manifest. Default: none (the rig's welded bind mesh
    /// with computed normals).
    #[serde(skip)]
    pub dress: Option<Arc<Dressing>>,
}

impl Default for GltfExportConfig {
    fn default() -> Self {
        GltfExportConfig { clip_frames: 121, fps: 30.0, dress: None }
    }
}

/// The name of the baked clip.
pub const CLIP_NAME: &str = "range_of_motion";

/// A motion to bake into the GLB as one more animation (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct BakedMotion {
    /// The animation's name (not [`CLIP_NAME`]).
    pub name: String,
    /// Poses (radians) of every frame, shape `(F, D)`, `F >= 1`.
    pub poses: Vec<f64>,
    /// Frames per second; for a rig with dynamic controllers it must be `1 / dt`.
    pub fps: f64,
    /// Where the motion came from (informative, written to the extras).
    pub source: String,
}

/// How far `fps * dt` may be from 1 for a motion baked with a dynamic controller of step `dt`.
pub const FPS_TOLERANCE: f64 = 1e-6;

impl BakedMotion {
    /// `F`.
    pub fn frame_count(&self, dofs: usize) -> usize {
        self.poses.len().checked_div(dofs).unwrap_or(0)
    }

    /// Checks the motion against `rig`: a name other than [`CLIP_NAME`], at least one frame of
    /// `D` finite values, a positive fps that is every dynamic controller's `1 / dt`. `path`
    /// names the output in errors.
    pub fn check(&self, rig: &Rig, path: &Path) -> Result<(), FormatError> {
        let d = rig.skeleton.dof_count();
        let bad = |field: &str, msg: String| FormatError::field(path, format!("bake.{field}"), msg);
        if self.name.is_empty() || self.name == CLIP_NAME {
            return Err(bad(
                "name",
                format!("{:?} is empty or the range-of-motion clip's", self.name),
            ));
        }
        if d == 0 || self.poses.is_empty() || self.poses.len() % d != 0 {
            return Err(bad(
                "poses",
                format!(
                    "{} values are not whole frames of {d} DOFs (at least one)",
                    self.poses.len()
                ),
            ));
        }
        if let Some(i) = self.poses.iter().position(|x| !x.is_finite()) {
            return Err(bad("poses", format!("frame {} DOF {} is not finite", i / d, i % d)));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(bad("fps", format!("must be finite and > 0, found {}", self.fps)));
        }
        for (g, c) in rig.dynamics.iter().enumerate() {
            if (self.fps * c.dt - 1.0).abs() > FPS_TOLERANCE {
                return Err(bad(
                    "fps",
                    format!(
                        "{} fps, but dynamic controller {g} steps every {} s ({} fps): a dynamic \
                         rig is baked at its models' frame rate (resample the motion)",
                        self.fps,
                        c.dt,
                        1.0 / c.dt
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The name of the extra common root added when the skeleton has several roots.
pub const EXTRA_ROOT_NAME: &str = "helperbones_root";

/// The range-of-motion path through the DOF space: `frames` poses (radians), shape `(F, D)`.
///
/// DOF `d` follows a triangle wave with `d + 1` periods over the clip, each period going from
/// its rest value `z_d = clamp(0, lower, upper)` up to `upper`, down to `lower` and back to
/// `z_d` (linear in time between those corners). So the clip starts and ends in the bind pose,
/// every DOF reaches both limits, and the DOFs' different frequencies visit combinations of
/// them (what the cross terms of the controllers respond to).
pub fn range_of_motion(skeleton: &Skeleton, frames: usize) -> Vec<f64> {
    let d_count = skeleton.dof_count();
    let mut out = vec![0.0; frames * d_count];
    for f in 0..frames {
        let s = if frames > 1 { f as f64 / (frames - 1) as f64 } else { 0.0 };
        for (d, dof) in skeleton.dofs.iter().enumerate() {
            let (lo, hi) = (dof.lower, dof.upper);
            let z = 0.0f64.clamp(lo, hi);
            // Phase in [0, 1) within the current period; the corners z -> hi -> z -> lo -> z.
            let x = s * (d + 1) as f64;
            let phase = if f + 1 == frames { 0.0 } else { x - x.floor() };
            let (up, down) = (hi - z, z - lo);
            let total = 2.0 * (up + down);
            let v = if total <= 0.0 {
                z
            } else {
                let mut u = phase * total;
                if u < up {
                    z + u
                } else {
                    u -= up;
                    if u < up + down {
                        hi - u
                    } else {
                        u -= up + down;
                        lo + u
                    }
                }
            };
            out[f * d_count + d] = v;
        }
    }
    out
}

/// `[x, y, z, w]`, each clamped to [-1, 1]: a unit quaternion's component can round to
/// 1 + 4e-16, which the glTF-Validator rejects (VALUE_NOT_IN_RANGE).
fn quat_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w].map(|c| c.clamp(-1.0, 1.0))
}

fn mat4_f32(t: &Isometry3<f64>) -> [f32; 16] {
    let m: Matrix4<f64> = t.to_homogeneous();
    let mut out = [0f32; 16];
    // nalgebra stores column-major, as glTF does.
    for (o, v) in out.iter_mut().zip(m.as_slice()) {
        *o = *v as f32;
    }
    out
}

/// Keeps consecutive quaternions in one hemisphere: flips `q` when `q . prev < 0`.
fn same_hemisphere(prev: Option<[f64; 4]>, q: [f64; 4]) -> [f64; 4] {
    match prev {
        Some(p) if p.iter().zip(&q).map(|(a, b)| a * b).sum::<f64>() < 0.0 => q.map(|x| -x),
        _ => q,
    }
}

/// The rows `order[v]` of `data` (rows of `k` values), shape `(V, k)`.
fn gather<T: Copy>(data: &[T], order: &[u32], k: usize) -> Vec<T> {
    order.iter().flat_map(|&i| &data[k * i as usize..k * (i as usize + 1)]).copied().collect()
}

/// Builds the GLB of `rig` (see the module doc). `path` only names the output in errors.
pub fn export_glb(
    rig: &Rig,
    config: &GltfExportConfig,
    path: &Path,
) -> Result<Vec<u8>, FormatError> {
    export_glb_with(rig, config, None, path)
}

/// [`export_glb`] with a baked motion (one more animation, see the module doc).
pub fn export_glb_with(
    rig: &Rig,
    config: &GltfExportConfig,
    bake: Option<&BakedMotion>,
    path: &Path,
) -> Result<Vec<u8>, FormatError> {
    rig.validate().map_err(|e| FormatError::model(path, e))?;
    if let Some(m) = bake {
        m.check(rig, path)?;
    }
    if !(config.fps.is_finite() && config.fps > 0.0) {
        return Err(FormatError::field(
            path,
            "config.fps",
            format!("must be positive, found {}", config.fps),
        ));
    }
    let sk = &rig.skeleton;
    let (j_count, h_count) = (sk.joint_count(), rig.helpers.len());
    let bones = j_count + h_count;
    if j_count == 0 {
        return Err(FormatError::field(
            path,
            "skeleton",
            "a skinned glTF needs at least one joint",
        ));
    }
    if rig.bind.vertex_count() == 0 {
        return Err(FormatError::field(path, "bind", "the bind mesh has no vertices"));
    }
    if bones + 1 > u16::MAX as usize {
        return Err(FormatError::field(
            path,
            "skin.joints",
            format!("{bones} bones exceed JOINTS_0's u16 range"),
        ));
    }
    let rest = sk.rest_world_transforms();
    let rest_local: Vec<Isometry3<f64>> =
        rig.helpers.iter().map(|h| rest[h.parent].inverse() * h.rest).collect();
    let mut b = GlbBuilder::new();

    // Mesh: the bind mesh, or the dressing source's vertices, each as its bind vertex `order[v]`.
    let dressed = match config.dress.as_deref() {
        None => None,
        Some(d) => {
            let bad = |e: crate::dress::DressError| {
                FormatError::field(&d.source, "mesh", format!("cannot dress this rig: {e}"))
            };
            d.attributes.check(d.mesh.vertex_count()).map_err(bad)?;
            Some((d, map_to_bind(&d.mesh, &rig.bind).map_err(bad)?))
        }
    };
    let order: Vec<u32> = match &dressed {
        Some((_, m)) => m.bind_vertex.clone(),
        None => (0..rig.bind.vertex_count() as u32).collect(),
    };
    let triangles: Vec<[u32; 3]> = match &dressed {
        Some((d, m)) if m.reversed => d.mesh.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(),
        Some((d, _)) => d.mesh.triangles.clone(),
        None => rig.bind.triangles.clone(),
    };
    let pos: Vec<f32> = order
        .iter()
        .flat_map(|&i| {
            let p = &rig.bind.positions[i as usize];
            [p.x as f32, p.y as f32, p.z as f32]
        })
        .collect();
    let pos_acc = b.push_f32(&pos, AccessorType::Vec3, Some(Target::ArrayBuffer), true);
    let (joints4, weights4) = gltf_weights(&rig.weights);
    let (joints4, weights4) = (gather(&joints4, &order, 4), gather(&weights4, &order, 4));
    let joints_acc = if bones <= 256 {
        let j8: Vec<u8> = joints4.iter().map(|&j| j as u8).collect();
        b.push_u8(&j8, AccessorType::Vec4, Some(Target::ArrayBuffer), false)
    } else {
        let j16: Vec<u16> = joints4.iter().map(|&j| j as u16).collect();
        b.push_u16(&j16, AccessorType::Vec4, Some(Target::ArrayBuffer), false)
    };
    let weights_acc = b.push_f32(&weights4, AccessorType::Vec4, Some(Target::ArrayBuffer), false);
    let mut prim = json!({"attributes": {"POSITION": pos_acc, "JOINTS_0": joints_acc, "WEIGHTS_0": weights_acc}, "mode": 4});
    if !triangles.is_empty() {
        let computed = gather(&super::dress::normals_f32(&rig.bind), &order, 1);
        let source = dressed.as_ref().map(|(d, _)| &d.attributes);
        let normals =
            super::dress::dressed_normals(source.and_then(|a| a.normals.as_deref()), &computed);
        prim["attributes"]["NORMAL"] = super::dress::push_vec3(&mut b, &normals).into();
        if let Some(uv) = source.and_then(|a| a.texcoords.as_ref()) {
            let flat: Vec<f32> = uv.iter().flatten().copied().collect();
            prim["attributes"]["TEXCOORD_0"] =
                b.push_f32(&flat, AccessorType::Vec2, Some(Target::ArrayBuffer), false).into();
        }
        if let Some(t) = source.and_then(|a| a.tangents.as_ref()) {
            let flat: Vec<f32> =
                super::dress::dressed_tangents(t, &normals).into_iter().flatten().collect();
            prim["attributes"]["TANGENT"] =
                b.push_f32(&flat, AccessorType::Vec4, Some(Target::ArrayBuffer), false).into();
        }
        prim["material"] = super::dress::push_default_material(&mut b).into();
        let idx = if order.len() <= u16::MAX as usize {
            let v: Vec<u16> = triangles.iter().flatten().map(|&x| x as u16).collect();
            b.push_u16(&v, AccessorType::Scalar, Some(Target::ElementArrayBuffer), false)
        } else {
            let v: Vec<u32> = triangles.iter().flatten().copied().collect();
            b.push_u32(&v, AccessorType::Scalar, Some(Target::ElementArrayBuffer))
        };
        prim["indices"] = idx.into();
    } else {
        prim["mode"] = 0.into(); // points
    }
    let mesh = b.push("meshes", json!({"name": "bind", "primitives": [prim]}));

    // Joint nodes.
    let roots: Vec<usize> = (0..j_count).filter(|&j| sk.joints[j].parent.is_none()).collect();
    for (j, joint) in sk.joints.iter().enumerate() {
        let mut children: Vec<usize> =
            (0..j_count).filter(|&c| sk.joints[c].parent == Some(j)).collect();
        children.extend((0..h_count).filter(|&h| rig.helpers[h].parent == j).map(|h| j_count + h));
        let mut node = json!({
            "name": joint.name,
            "translation": joint.translation.as_slice(),
            "rotation": quat_xyzw(&joint.orient),
            "extras": {"helperbones": {"role": "primary", "index": j}},
        });
        if !children.is_empty() {
            node["children"] = json!(children);
        }
        b.push("nodes", node);
    }
    for (h, hb) in rig.helpers.iter().enumerate() {
        let l = &rest_local[h];
        b.push(
            "nodes",
            json!({
                "name": hb.name,
                "translation": l.translation.vector.as_slice(),
                "rotation": quat_xyzw(&l.rotation),
                "extras": {"helperbones": {"role": "helper", "index": h, "bone": j_count + h, "parent": sk.joints[hb.parent].name}},
            }),
        );
    }
    let mesh_node_index = bones;
    let mut skin_joints: Vec<usize> = (0..bones).collect();
    let mut ibm: Vec<[f32; 16]> = rest.iter().map(|t| mat4_f32(&t.inverse())).collect();
    ibm.extend(rig.helpers.iter().map(|h| mat4_f32(&h.rest.inverse())));
    let mut scene_nodes: Vec<usize>;
    let skeleton_root;
    if roots.len() > 1 {
        let extra = bones + 1;
        skin_joints.push(extra);
        ibm.push(mat4_f32(&Isometry3::identity()));
        scene_nodes = vec![extra];
        skeleton_root = extra;
    } else {
        scene_nodes = vec![roots[0]];
        skeleton_root = roots[0];
    }
    let ibm_acc = b.push_mat4(&ibm);
    let doc = controller_json::controller_doc(rig);
    let doc_value = serde_json::to_value(&doc)
        .map_err(|e| FormatError::field(path, "skin.extras", e.to_string()))?;
    let skin = b.push(
        "skins",
        json!({
            "name": "rig",
            "joints": skin_joints,
            "inverseBindMatrices": ibm_acc,
            "skeleton": skeleton_root,
            "extras": {"helperbones": doc_value},
        }),
    );
    let mn = b.push("nodes", json!({"name": "bind", "mesh": mesh, "skin": skin}));
    debug_assert_eq!(mn, mesh_node_index);
    if roots.len() > 1 {
        b.push("nodes", json!({"name": EXTRA_ROOT_NAME, "children": roots}));
    }
    scene_nodes.push(mesh_node_index);
    b.push("scenes", json!({"name": "rig", "nodes": scene_nodes}));
    b.json_mut().insert("scene".into(), 0.into());

    // The clip.
    if config.clip_frames > 0 && sk.dof_count() > 0 {
        let poses = range_of_motion(sk, config.clip_frames);
        let extras = json!({"dof_names": sk.dof_names(), "fps": config.fps, "poses": pose_rows(&poses, sk.dof_count())});
        add_clip(&mut b, rig, &rest_local, CLIP_NAME, &poses, config.fps, None, extras)
            .map_err(|e| FormatError::model(path, e))?;
    }
    if let Some(m) = bake {
        let dynamic = !rig.dynamics.is_empty();
        let extras = json!({
            "dof_names": sk.dof_names(),
            "fps": m.fps,
            "poses": pose_rows(&m.poses, sk.dof_count()),
            "source": m.source,
            "dynamic": dynamic,
        });
        let mut state = dynamic.then(|| DynamicRun::new(rig));
        add_clip(&mut b, rig, &rest_local, &m.name, &m.poses, m.fps, state.as_mut(), extras)
            .map_err(|e| FormatError::model(path, e))?;
    }
    b.to_bytes(path)
}

fn pose_rows(poses: &[f64], d: usize) -> Vec<Vec<f64>> {
    poses.chunks(d.max(1)).map(|c| c.to_vec()).collect()
}

/// What [`Rig::step`] needs, made once per baked clip.
struct DynamicRun {
    state: DynamicState,
    ws: RigWorkspace,
    transforms: Vec<Isometry3<f64>>,
}

impl DynamicRun {
    fn new(rig: &Rig) -> Self {
        DynamicRun {
            state: DynamicState::new(rig),
            ws: RigWorkspace::new(rig),
            transforms: vec![Isometry3::identity(); rig.helpers.len()],
        }
    }
}

/// The helpers' channels of every frame of `poses` (shape `(F, D)`), shape `(F, H)`: the static
/// polynomial's, plus, for a rig with dynamic controllers, their outputs as [`Rig::step`] adds
/// them (one step per frame at `fps`, from rest). The static and the dynamic rig's keys of the
/// baked clip are made from these.
pub fn baked_channels(rig: &Rig, poses: &[f64], fps: f64) -> Result<Vec<[f64; 6]>, ModelError> {
    let mut run = (!rig.dynamics.is_empty()).then(|| DynamicRun::new(rig));
    clip_channels(rig, poses, fps, run.as_mut())
}

fn clip_channels(
    rig: &Rig,
    poses: &[f64],
    fps: f64,
    mut run: Option<&mut DynamicRun>,
) -> Result<Vec<[f64; 6]>, ModelError> {
    let d = rig.skeleton.dof_count();
    let h_count = rig.helpers.len();
    let frames = poses.len().checked_div(d).unwrap_or(0);
    let mut out = Vec::with_capacity(frames * h_count);
    if let Some(r) = run.as_deref_mut() {
        r.state.reset();
    }
    for f in 0..frames {
        let pose = &poses[f * d..(f + 1) * d];
        if let Some(r) = run.as_deref_mut() {
            rig.step(pose, 1.0 / fps, &mut r.state, &mut r.ws, &mut r.transforms)?;
        }
        for h in 0..h_count {
            let mut c = rig.controllers.get(h).map_or([0.0; 6], |ctl| ctl.channels(pose));
            if let Some(r) = run.as_deref() {
                for (a, o) in c.iter_mut().zip(&r.state.channel_offsets()[h]) {
                    *a += o;
                }
            }
            out.push(c);
        }
    }
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
fn add_clip(
    b: &mut GlbBuilder,
    rig: &Rig,
    rest_local: &[Isometry3<f64>],
    name: &str,
    poses: &[f64],
    fps: f64,
    run: Option<&mut DynamicRun>,
    extras: Value,
) -> Result<(), ModelError> {
    let sk = &rig.skeleton;
    let d_count = sk.dof_count();
    let frames = poses.len() / d_count;
    let j_count = sk.joint_count();
    let dynamic = run.is_some();
    let channels_of = clip_channels(rig, poses, fps, run)?;
    let h_count = rig.helpers.len();
    let times: Vec<f32> = (0..frames).map(|f| (f as f64 / fps) as f32).collect();
    let time_acc = b.push_f32(&times, AccessorType::Scalar, None, true);
    let animated: Vec<usize> =
        (0..j_count).filter(|&j| sk.dofs.iter().any(|d| d.joint == j)).collect();
    let with_ctl = !rig.controllers.is_empty() || dynamic;
    let mut joint_rot: Vec<Vec<f32>> = vec![Vec::with_capacity(frames * 4); animated.len()];
    let mut helper_t: Vec<Vec<f32>> = vec![Vec::with_capacity(frames * 3); rig.helpers.len()];
    let mut helper_r: Vec<Vec<f32>> = vec![Vec::with_capacity(frames * 4); rig.helpers.len()];
    let mut helper_s: Vec<Vec<f32>> = vec![Vec::new(); rig.helpers.len()];
    let mut prev_j: Vec<Option<[f64; 4]>> = vec![None; animated.len()];
    let mut prev_h: Vec<Option<[f64; 4]>> = vec![None; rig.helpers.len()];
    let mut local = vec![Isometry3::identity(); j_count];
    for f in 0..frames {
        let pose = &poses[f * d_count..(f + 1) * d_count];
        sk.local_transforms(pose, &mut local).expect("the path has D values per frame");
        for (a, &j) in animated.iter().enumerate() {
            let q = same_hemisphere(prev_j[a], quat_xyzw(&local[j].rotation));
            prev_j[a] = Some(q);
            joint_rot[a].extend(q.map(|x| x as f32));
        }
        if with_ctl {
            for h in 0..h_count {
                let l = helper_local(&rest_local[h], &channels_of[f * h_count + h]);
                helper_t[h].extend(l.translation.vector.iter().map(|&x| x as f32));
                let q = same_hemisphere(prev_h[h], quat_xyzw(&l.rotation));
                prev_h[h] = Some(q);
                helper_r[h].extend(q.map(|x| x as f32));
                if let Some(ctl) = rig.controllers.get(h).filter(|c| c.scales()) {
                    let s = ctl.log_scale_at(pose).exp() as f32;
                    helper_s[h].extend([s, s, s]);
                }
            }
        }
    }
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    let mut add = |b: &mut GlbBuilder, data: &[f32], ty: AccessorType, node: usize, path: &str| {
        let acc = b.push_f32(data, ty, None, false);
        samplers.push(json!({"input": time_acc, "output": acc, "interpolation": "LINEAR"}));
        channels
            .push(json!({"sampler": samplers.len() - 1, "target": {"node": node, "path": path}}));
    };
    for (a, &j) in animated.iter().enumerate() {
        add(b, &joint_rot[a], AccessorType::Vec4, j, "rotation");
    }
    if with_ctl {
        for h in 0..h_count {
            add(b, &helper_t[h], AccessorType::Vec3, j_count + h, "translation");
            add(b, &helper_r[h], AccessorType::Vec4, j_count + h, "rotation");
            if rig.controllers.get(h).is_some_and(|c| c.scales()) {
                add(b, &helper_s[h], AccessorType::Vec3, j_count + h, "scale");
            }
        }
    }
    b.push(
        "animations",
        json!({
            "name": name,
            "samplers": samplers,
            "channels": channels,
            "extras": {"helperbones": extras},
        }),
    );
    Ok(())
}

/// Writes the GLB of `rig` to `path` atomically.
pub fn write_glb(path: &Path, rig: &Rig, config: &GltfExportConfig) -> Result<(), FormatError> {
    write_glb_with(path, rig, config, None)
}

/// [`write_glb`] with a baked motion.
pub fn write_glb_with(
    path: &Path,
    rig: &Rig,
    config: &GltfExportConfig,
    bake: Option<&BakedMotion>,
) -> Result<(), FormatError> {
    let bytes = export_glb_with(rig, config, bake, path)?;
    crate::io::atomic::write_atomic(path, &bytes)
}

/// What [`parse_exported_glb`] reads back from an exported GLB.
#[derive(Clone, Debug)]
pub struct ExportedGlb {
    /// Skin joint names, primaries then helpers (`J + H`; no extra root).
    pub bone_names: Vec<String>,
    /// `J`, the primary joint count.
    pub primary_count: usize,
    /// Weights as stored (f32 widened to f64), 4 slots per vertex, shape `(I, 4)`.
    pub weights: SparseWeights,
    /// Vertex count `I`.
    pub vertex_count: usize,
    /// The controller document in `skin.extras.helperbones`.
    pub doc: ControllerDoc,
    /// Its controllers, checked.
    pub controllers: ParsedControllers,
    /// Poses of the clip's frames (radians), shape `(F, D)`; empty without a clip.
    pub clip_poses: Vec<f64>,
    /// Frame times of the clip (seconds), shape `(F,)`.
    pub clip_times: Vec<f32>,
    /// The baked motion's animation (the first animation other than [`CLIP_NAME`] with
    /// `extras.helperbones.poses`), if any.
    pub baked: Option<BakedClip>,
}

/// A baked motion read back from a GLB.
#[derive(Clone, Debug, PartialEq)]
pub struct BakedClip {
    /// Index in `animations`.
    pub animation: usize,
    pub name: String,
    /// Poses (radians), shape `(F, D)`.
    pub poses: Vec<f64>,
    /// Frame times (seconds), shape `(F,)`.
    pub times: Vec<f32>,
    /// Whether the helper keys include the dynamic controllers.
    pub dynamic: bool,
    /// `extras.helperbones.source`.
    pub source: String,
}

impl ExportedGlb {
    /// A text summary for `helperbones inspect FILE.glb`: bones, weights (influences per
    /// vertex, the largest deviation of a weight sum from 1), every controller term with its six
    /// coefficients, the clip.
    pub fn summary(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let h = self.bone_names.len() - self.primary_count;
        let _ = writeln!(
            s,
            "helperbones GLB (controllers schema {} v{}): {} primary joints, {h} helpers, {} vertices",
            self.doc.schema, self.doc.version, self.primary_count, self.vertex_count
        );
        let _ = writeln!(s, "bones: {}", self.bone_names.join(", "));
        let mut hist = [0usize; 5];
        let mut worst = 0.0f64;
        for i in 0..self.vertex_count {
            let n = self.weights.vertex(i).filter(|x| x.1 > 0.0).count();
            hist[n.min(4)] += 1;
            let sum: f64 = self.weights.vertex(i).map(|x| x.1).sum();
            worst = worst.max((sum - 1.0).abs());
        }
        let _ = writeln!(
            s,
            "weights: vertices with 1/2/3/4 influences: {}/{}/{}/{}; max |sum - 1| = {worst:.2e}",
            hist[1], hist[2], hist[3], hist[4]
        );
        let _ = writeln!(s, "DOFs (radians): {}", self.controllers.dof_names.join(", "));
        for (k, c) in self.controllers.controllers.iter().enumerate() {
            let _ = writeln!(
                s,
                "helper {k} {} (parent {}): {} terms, non-zeros per channel {:?}",
                self.controllers.helper_names[k],
                self.controllers.helper_parents[k],
                c.terms.len(),
                c.nonzeros()
            );
            for (t, co) in c.terms.iter().zip(&c.coefficients) {
                let m = controller_json::monomial_name(*t, &self.controllers.dof_names);
                let _ = writeln!(s, "  {m}: {co:?}");
            }
        }
        for (g, c) in self.controllers.dynamics.iter().enumerate() {
            let _ = writeln!(
                s,
                "dynamic controller {g}: {} states, input {:?}, {} outputs, dt {} s, spectral radius {:.4}",
                c.states,
                c.input,
                c.outputs.len(),
                c.dt,
                crate::dynamic::spectral_radius(c.states, &c.a)
            );
        }
        match (self.clip_times.first(), self.clip_times.last()) {
            (Some(a), Some(b)) => {
                let _ = writeln!(
                    s,
                    "clip {CLIP_NAME}: {} frames, {a} s to {b} s",
                    self.clip_times.len()
                );
            }
            _ => {
                let _ = writeln!(s, "no clip");
            }
        }
        if let Some(c) = &self.baked {
            let _ = writeln!(
                s,
                "baked clip {:?} ({}): {} frames, to {} s, helpers {}",
                c.name,
                c.source,
                c.times.len(),
                c.times.last().copied().unwrap_or(0.0),
                if c.dynamic { "with the dynamic controllers" } else { "static" }
            );
        }
        s
    }
}

fn get<'a>(v: &'a Value, key: &str, field: &str, path: &Path) -> Result<&'a Value, FormatError> {
    v.get(key).ok_or_else(|| FormatError::field(path, format!("{field}.{key}"), "missing"))
}

/// Reads an exported GLB back: the skin, the weights, the controllers, the clip's poses.
pub fn parse_exported_glb(path: &Path, bytes: &[u8]) -> Result<ExportedGlb, FormatError> {
    let glb: Container = parse_glb(path, bytes)?;
    let root = &glb.json;
    let skin = glb.item("skins", 0)?;
    let extras =
        get(get(skin, "extras", "skins[0]", path)?, "helperbones", "skins[0].extras", path)?;
    let doc: ControllerDoc = serde_json::from_value(extras.clone())
        .map_err(|e| FormatError::field(path, "skins[0].extras.helperbones", e.to_string()))?;
    let controllers = controller_json::parse_doc(&doc, path)?;
    let joints: Vec<usize> = get(skin, "joints", "skins[0]", path)?
        .as_array()
        .ok_or_else(|| FormatError::field(path, "skins[0].joints", "not an array"))?
        .iter()
        .enumerate()
        .map(|(a, v)| {
            v.as_u64().map(|x| x as usize).ok_or_else(|| {
                FormatError::field(path, format!("skins[0].joints[{a}]"), "not an index")
            })
        })
        .collect::<Result<_, _>>()?;
    let mut bone_names = Vec::with_capacity(joints.len());
    let mut primary_count = 0;
    for (a, &n) in joints.iter().enumerate() {
        let node = glb.item("nodes", n)?;
        let name = node.get("name").and_then(Value::as_str).unwrap_or_default().to_string();
        let role = node.pointer("/extras/helperbones/role").and_then(Value::as_str);
        match role {
            Some("primary") => {
                if a != primary_count {
                    return Err(FormatError::field(
                        path,
                        format!("skins[0].joints[{a}]"),
                        "a primary joint after a helper",
                    ));
                }
                primary_count += 1;
            }
            Some("helper") => {
                let h = a - primary_count;
                let idx = node.pointer("/extras/helperbones/index").and_then(Value::as_u64);
                if idx != Some(h as u64) {
                    return Err(FormatError::field(
                        path,
                        format!("nodes[{n}].extras.helperbones.index"),
                        format!("expected {h}, found {idx:?}"),
                    ));
                }
            }
            _ if name == EXTRA_ROOT_NAME && a + 1 == joints.len() => continue,
            _ => {
                return Err(FormatError::field(
                    path,
                    format!("nodes[{n}].extras.helperbones.role"),
                    "missing: not a helperbones export",
                ))
            }
        }
        bone_names.push(name);
    }
    let h_count = bone_names.len() - primary_count;
    if h_count != controllers.controllers.len() {
        return Err(FormatError::field(
            path,
            "skins[0].extras.helperbones.helpers",
            format!("{} helpers for {h_count} helper joints", controllers.controllers.len()),
        ));
    }
    // The skinned mesh: the node that uses skin 0.
    let nodes = root
        .get("nodes")
        .and_then(Value::as_array)
        .ok_or_else(|| FormatError::field(path, "nodes", "missing"))?;
    let mesh_node = nodes
        .iter()
        .find(|n| n.get("skin").and_then(Value::as_u64) == Some(0))
        .ok_or_else(|| FormatError::field(path, "nodes", "no node uses skins[0]"))?;
    let mesh_i =
        get(mesh_node, "mesh", "skinned node", path)?.as_u64().unwrap_or(u64::MAX) as usize;
    let prim =
        glb.item("meshes", mesh_i)?.pointer("/primitives/0/attributes").ok_or_else(|| {
            FormatError::field(
                path,
                format!("meshes[{mesh_i}].primitives[0].attributes"),
                "missing",
            )
        })?;
    let acc = |key: &str| -> Result<usize, FormatError> {
        prim.get(key).and_then(Value::as_u64).map(|x| x as usize).ok_or_else(|| {
            FormatError::field(
                path,
                format!("meshes[{mesh_i}].primitives[0].attributes.{key}"),
                "missing",
            )
        })
    };
    let (_, pos) = glb.accessor_f32(acc("POSITION")?)?;
    let (_, j4) = glb.accessor_u32(acc("JOINTS_0")?)?;
    let (_, w4) = glb.accessor_f32(acc("WEIGHTS_0")?)?;
    let vertex_count = pos.len() / 3;
    if j4.len() != vertex_count * 4 || w4.len() != vertex_count * 4 {
        return Err(FormatError::field(
            path,
            "JOINTS_0/WEIGHTS_0",
            format!("expected {} VEC4 elements", vertex_count),
        ));
    }
    if let Some(s) = j4.iter().position(|&j| j as usize >= joints.len()) {
        return Err(FormatError::field(
            path,
            format!("JOINTS_0[{}]", s / 4),
            format!("joint {} out of range", j4[s]),
        ));
    }
    let weights =
        SparseWeights { influences: 4, bones: j4, weights: w4.iter().map(|&w| w as f64).collect() };
    let d = controllers.dof_names.len();
    let anims: &[Value] =
        root.get("animations").and_then(Value::as_array).map_or(&[][..], |v| v.as_slice());
    // The range-of-motion clip: the animation of that name, else (files of before the baked
    // clips) the first one.
    let clip_index = anims
        .iter()
        .position(|a| a.get("name").and_then(Value::as_str) == Some(CLIP_NAME))
        .or_else(|| {
            (anims.len() == 1 && anims[0].pointer("/extras/helperbones/source").is_none())
                .then_some(0)
        });
    let (mut clip_poses, mut clip_times) = (Vec::new(), Vec::new());
    if let Some(a) = clip_index {
        (clip_poses, clip_times) = animation_frames(&glb, &anims[a], a, d, path)?;
    }
    let mut baked = None;
    for (a, anim) in anims.iter().enumerate() {
        if Some(a) == clip_index || anim.pointer("/extras/helperbones/poses").is_none() {
            continue;
        }
        let (poses, times) = animation_frames(&glb, anim, a, d, path)?;
        let x = anim.pointer("/extras/helperbones").unwrap_or(&Value::Null);
        baked = Some(BakedClip {
            animation: a,
            name: anim.get("name").and_then(Value::as_str).unwrap_or_default().to_string(),
            poses,
            times,
            dynamic: x.get("dynamic").and_then(Value::as_bool).unwrap_or(false),
            source: x.get("source").and_then(Value::as_str).unwrap_or_default().to_string(),
        });
        break;
    }
    Ok(ExportedGlb {
        bone_names,
        primary_count,
        weights,
        vertex_count,
        doc,
        controllers,
        clip_poses,
        clip_times,
        baked,
    })
}

/// The poses (`extras.helperbones.poses`, shape `(F, D)`) and the key times (the first
/// sampler's input) of animation `a`.
fn animation_frames(
    glb: &Container,
    anim: &Value,
    a: usize,
    d: usize,
    path: &Path,
) -> Result<(Vec<f64>, Vec<f32>), FormatError> {
    let mut poses = Vec::new();
    let mut times = Vec::new();
    if let Some(rows) = anim.pointer("/extras/helperbones/poses").and_then(Value::as_array) {
        for (f, r) in rows.iter().enumerate() {
            let field = || format!("animations[{a}].extras.helperbones.poses[{f}]");
            let r = r.as_array().filter(|r| r.len() == d).ok_or_else(|| {
                FormatError::field(path, field(), format!("expected {d} numbers"))
            })?;
            for v in r {
                poses.push(
                    v.as_f64().ok_or_else(|| FormatError::field(path, field(), "not a number"))?,
                );
            }
        }
    }
    if let Some(input) = anim.pointer("/samplers/0/input").and_then(Value::as_u64) {
        times = glb.accessor_f32(input as usize)?.1;
    }
    Ok((poses, times))
}

/// Reads an exported GLB file back.
pub fn read_exported_glb(path: &Path) -> Result<ExportedGlb, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    parse_exported_glb(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_of_motion_starts_at_rest_and_reaches_limits() {
        use crate::skeleton::{Channel, Dof, Joint};
        let sk = Skeleton {
            joints: vec![Joint {
                name: "a".into(),
                parent: None,
                translation: Default::default(),
                orient: UnitQuaternion::identity(),
            }],
            dofs: vec![
                Dof { joint: 0, channel: Channel::RotateX, lower: -1.0, upper: 0.5 },
                Dof { joint: 0, channel: Channel::RotateZ, lower: 0.2, upper: 2.0 },
            ],
        };
        let f = 161;
        let p = range_of_motion(&sk, f);
        assert_eq!(&p[0..2], &[0.0, 0.2]);
        assert_eq!(&p[(f - 1) * 2..], &[0.0, 0.2]);
        for d in 0..2 {
            let vals: Vec<f64> = (0..f).map(|k| p[k * 2 + d]).collect();
            let lo = vals.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            assert!(
                (lo - sk.dofs[d].lower).abs() < 0.05 && (hi - sk.dofs[d].upper).abs() < 0.05,
                "{d}: {lo} {hi}"
            );
            assert!(lo >= sk.dofs[d].lower && hi <= sk.dofs[d].upper);
        }
    }
}
