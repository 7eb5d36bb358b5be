//! Maya MEL export: ONE script that builds the whole rig in an empty scene: the bind mesh, the
//! primary and helper joints, a skinCluster with the fitted weights and bind matrices, and one
//! expression per helper that evaluates its controller exactly (Mukai 2015, "Second Degree
//! Polynomial as Controller"; the expressions play the part of the slides'
//! `helper1.translateX = 0.0123 * hip.rotateX + ...`).
//!
//! # Units and scale
//! The script sets `currentUnit -linear cm -angle deg` and writes every length in centimetres:
//! **1 rig metre = 100 Maya centimetres** ([`MayaConfig::centimetres_per_unit`]). Every angle
//! it writes (`jointOrient`, `rotate`, limits) is in degrees. The expressions are created with
//! `-unitConversion "all"`, so they read and write attributes in these UI units; inside, they
//! convert the DOFs to radians (`deg_to_rad`) and evaluate the polynomials with the rig's own
//! coefficients (metres and radians per radian^n), then scale back (`* 100`, `rad_to_deg`).
//!
//! # What the script builds, in order
//! 1. **Primary joints** (rotate order `xyz`, `translate` = `t_j` in cm, `jointOrient` = `O_j`
//!    as XYZ Euler degrees, the DOF limits as `transformLimits`). A joint that already exists
//!    is reused as it is and must be in the rig's bind pose (same translate and jointOrient,
//!    rotate 0): the skin's bind matrices below are the rig's, not the scene's.
//! 2. **Helper joints** under their parent joints, at rest: `translate = t_h`, `jointOrient =
//!    R_h` (XYZ Euler degrees), `rotate = 0`, rotate order `xyz`, segment scale compensate off.
//!    An existing node of a helper's name is deleted first, so the script can be rerun.
//! 3. **The mesh** `helperbonesMesh` (shape `helperbonesMeshShape`), made the way Maya ASCII
//!    files make one: `createNode mesh`, then `setAttr` of the vertex positions `.vt` (cm), the
//!    edges `.ed` (vertex pairs, each undirected edge once, in order of first use) and the faces
//!    `.fc -type "polyFaces"` (`f 3 e0 e1 e2`, edge `e` walked backwards written `-e - 1`), in
//!    ranges of at most 1,000 elements; the triangles keep their order and winding. It joins
//!    `initialShadingGroup`. An existing `helperbonesMesh` and `helperbonesSkinCluster` are
//!    deleted first.
//! 4. **The skinCluster** `helperbonesSkinCluster` (classic linear, `skinMethod 0`) over the
//!    `J` primaries then the `H` helpers, in bone order `j`, so Maya's influence index is `j`
//!    (`-removeUnusedInfluence false`; a check block stops the script with an error if Maya
//!    numbered them otherwise). Weights: Maya's default bind weights are removed
//!    (`normalizeWeights` off, `skinPercent -pruneWeights 100 -normalize false` zeroes every
//!    weight), then the fitted weights are set with one `setAttr` per run of consecutive bone
//!    indices of a vertex, `setAttr -s n "helperbonesSkinCluster.wl[i].w[a:b]" w_a ... w_b`
//!    (`wl` = `weightList`, `w` = `weights`); only the non-zero weights of `rig.weights` are
//!    written, as stored (they sum to 1 within 1e-9; nothing is renormalised). Afterwards
//!    `normalizeWeights` is set to 1 (interactive: Maya's paint tools keep the sum at 1; the
//!    deformation never rescales) and `maxInfluences` is the rig's `K`
//!    (`maintainMaxInfluences` on). `bindPreMatrix[j]` is set to the inverse of the rig's bind
//!    world matrix of bone `j` (`W_j(0)^-1` for a primary, `B_h^-1` for a helper), in cm, and
//!    `geomMatrix` to the identity, so the skin is the rig's bind whatever Maya measured when it
//!    bound. The bind pose Maya records (`dagPose`) is the rest pose of step 1 and 2.
//! 5. **One expression per helper**, `HELPER_controller`, created after the bind.
//!
//! Maya's skinCluster then computes, with row vectors, `v' = sum_j w_ij (v G P_j M_j)`
//! (`G` = geomMatrix, `P_j` = bindPreMatrix, `M_j` = the influence's worldMatrix), which with
//! the matrices above is the rig's linear blend skinning `v_i = sum_j w_ij S_j u_i`.
//!
//! # The helper joint and its exact expression
//! Maya's joint matrix (column vectors, scale 1, no rotate axis) is
//! `T(translate) * JO * R(rotate)`, with `JO = Rz Ry Rx` of the jointOrient angles and, for rotate
//! order `xyz`, `R(rotate) = Rz(rz) Ry(ry) Rx(rx)` (X applied first). The rig's helper is
//! `L_h(theta) = T(t_h + dt) R_h exp([w]_x)` ([`crate::runtime::helper_local`]). With
//! `JO = R_h`, the expression sets `translate = 100 (t_h + dt)` and the Euler angles of
//! `exp([w]_x)`, computed exactly in the expression:
//! 1. `theta_d = deg_to_rad(joint.rotateX)` for each DOF the controller uses; the six channels
//!    `dt`, `w` are the controller's polynomial (`c = sum_t coefficient_t * term_t(theta)`).
//! 2. Axis-angle to quaternion: `a = |w| + 1e-30` (the tiny term keeps `w = 0` finite and is
//!    below rounding for any `|w| > 1e-14`), `q = (cos(a/2), w sin(a/2) / a)`.
//! 3. Quaternion to matrix: `r00 = 1 - 2 (qy^2 + qz^2)`, `r01 = 2 (qx qy - qz qw)`,
//!    `r02 = 2 (qx qz + qy qw)`, `r10 = 2 (qx qy + qz qw)`, `r11 = 1 - 2 (qx^2 + qz^2)`,
//!    `r12 = 2 (qy qz - qx qw)`, `r20 = 2 (qx qz - qy qw)`.
//! 4. `R = Rz(rz) Ry(ry) Rx(rx)` decomposed without a branch at gimbal lock (Day, "Extracting
//!    Euler angles from a rotation matrix", 2012): `rz = atan2(r10, r00)`, then
//!    `ry = atan2(-r20, cos(rz) r00 + sin(rz) r10)` and
//!    `rx = atan2(sin(rz) r02 - cos(rz) r12, cos(rz) r11 - sin(rz) r01)` from
//!    `Rz(rz)^T R = Ry(ry) Rx(rx)`; at `cos(ry) = 0` (`r00 = r10 = 0`) `rz = atan2(0, 0) = 0`
//!    and `rx` still makes the product exact.
//! 5. A scaling helper (a controller with a log-scale channel, [`crate::model`]) also sets
//!    `scaleX = scaleY = scaleZ = exp(ls)`, `ls` its polynomial: the joint matrix is then
//!    `T JO R S(s) = L_h(theta) S(s)` (segment scale compensate is off).
//!
//! So the joint's matrix equals `L_h(theta)` up to rounding (9 significant digits by default,
//! [`MayaConfig::digits`]); [`euler_xyz_of_rotation_vector`] is the same formula in Rust.
//! (Before, the script wrote the first-order map `rotate = (180/pi) w`, off by up to
//! `|w|^2/2` radians.)
//!
//! # Re-running and existing scenes
//! The script is meant for an empty scene and can be rerun: the helpers, the mesh, the
//! skinCluster and the expressions it made are replaced; existing primary joints are reused.
//! The earlier global `$helperbonesSkinCluster` (add the helpers to a skinCluster of your own
//! with weight 0) is gone: the script binds its own mesh with the fitted weights and never
//! edits another skinCluster.
use crate::model::{PolyTerm, Rig};
use crate::skeleton::Skeleton;

/// The warning for a script export (`what`: "the Maya script", "the Blender script") of a rig
/// with dynamic controllers, which such scripts do not carry: `None` for a rig without them.
/// The library never prints it; the binary does (and the scripts print it when run).
///
/// Decided (issue #18): the dynamic part `x[t+1] = A x + B u` needs a state carried from frame
/// to frame. A Maya expression could keep it in global variables and a Blender frame-change
/// handler in Python, but both are wrong as soon as the user scrubs, jumps or plays backwards
/// (the state is that of the frames evaluated before, not of the frames before), Blender
/// drivers cannot keep state at all, and a handler would need auto-run Python (the script
/// needs none). So the scripts keep the static controllers live and say so, and the jiggle
/// travels as a baked clip (`helperbones export --gltf ... --bake-clip ...`: every helper key
/// from `Rig::step`), which Maya and Blender import as keys.
pub fn dynamics_warning(rig: &Rig, what: &str) -> Option<String> {
    if rig.dynamics.is_empty() {
        return None;
    }
    let states: usize = rig.dynamics.iter().map(|g| g.states).sum();
    Some(format!(
        "{what} drives the helpers with the static controllers only: the rig's {} dynamic \
         (jiggle) controller(s) ({states} states) need a state from frame to frame, which \
         {what} does not carry; bake a motion with them into a GLB (helperbones export --gltf \
         OUT.glb --bake-clip DATASET[:CLIP] or POSES.csv) and import its keys",
        rig.dynamics.len()
    ))
}
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::Path;

/// The mesh transform the script creates.
pub const MESH_NAME: &str = "helperbonesMesh";
/// The mesh shape under [`MESH_NAME`].
pub const SHAPE_NAME: &str = "helperbonesMeshShape";
/// The skinCluster the script creates.
pub const SKIN_NAME: &str = "helperbonesSkinCluster";
/// Elements per `setAttr` range of the mesh (`.vt`, `.ed`, `.fc`).
const CHUNK: usize = 1000;

/// Options of the MEL export.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MayaConfig {
    /// Maya centimetres per rig unit (metre). Default: 100.
    pub centimetres_per_unit: f64,
    /// Significant digits of the numbers in the script. Default: 9.
    pub digits: usize,
}

impl Default for MayaConfig {
    fn default() -> Self {
        MayaConfig { centimetres_per_unit: 100.0, digits: 9 }
    }
}

/// Why a rig cannot be written as MEL.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum MayaError {
    #[error("rig: {0}")]
    Model(#[from] crate::error::ModelError),
    #[error("{what} {index}: name {name:?} is not a Maya node name (letters, digits, _; not starting with a digit)")]
    Name { what: &'static str, index: usize, name: String },
    #[error("helper {helper} ({name}): the name is already used by a joint or another helper")]
    DuplicateName { helper: usize, name: String },
    #[error(
        "{what} {index} ({name}): the name is the script's own node {name:?} (mesh or skinCluster)"
    )]
    ReservedName { what: &'static str, index: usize, name: String },
    #[error("dof {dof} ({name}): the channel is already driven by dof {first}; a Maya attribute holds one DOF")]
    SharedChannel { dof: usize, first: usize, name: String },
    #[error("bind mesh: it has no triangles; a Maya mesh needs faces to be skinned")]
    NoTriangles,
    #[error("config: {0}")]
    Config(String),
}

/// A valid Maya node name: ASCII letters, digits and `_`, not starting with a digit.
pub fn is_maya_name(s: &str) -> bool {
    let mut c = s.chars();
    match c.next() {
        Some(f) if f.is_ascii_alphabetic() || f == '_' => {}
        _ => return false,
    }
    c.all(|x| x.is_ascii_alphanumeric() || x == '_')
}

/// A number with `digits` significant digits, without trailing zeros, in a form MEL parses
/// (plain decimals; exponent form for very small or large magnitudes).
pub fn fmt_num(x: f64, digits: usize) -> String {
    if x == 0.0 || !x.is_finite() {
        return "0".into();
    }
    let mag = x.abs().log10().floor() as i32;
    if !(-5..=9).contains(&mag) {
        let s = format!("{:.*e}", digits.saturating_sub(1), x);
        let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
        let m = if m.contains('.') { m.trim_end_matches('0').trim_end_matches('.') } else { m };
        return format!("{m}e{e}");
    }
    let decimals = (digits as i32 - 1 - mag).max(0) as usize;
    let s = format!("{:.*}", decimals, x);
    let s =
        if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s };
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

/// XYZ Euler angles (radians) `[a, b, c]` with `q = Rz(c) Ry(b) Rx(a)`.
pub fn euler_xyz_of(q: &UnitQuaternion<f64>) -> [f64; 3] {
    // nalgebra's euler_angles returns (roll, pitch, yaw) for R = Rz(yaw) Ry(pitch) Rx(roll).
    let (r, p, y) = q.euler_angles();
    [r, p, y]
}

/// The XYZ Euler angles `[rx, ry, rz]` (radians) of `exp([w]_x)`, `Rz(rz) Ry(ry) Rx(rx) =
/// exp([w]_x)`, by exactly the steps the helper expressions evaluate (see the module doc):
/// rotation vector -> quaternion -> matrix -> branch-free decomposition.
pub fn euler_xyz_of_rotation_vector(w: [f64; 3]) -> [f64; 3] {
    let [wx, wy, wz] = w;
    let a = (wx * wx + wy * wy + wz * wz).sqrt() + 1e-30;
    let s = (0.5 * a).sin() / a;
    let qw = (0.5 * a).cos();
    let (qx, qy, qz) = (s * wx, s * wy, s * wz);
    let r00 = 1.0 - 2.0 * (qy * qy + qz * qz);
    let r01 = 2.0 * (qx * qy - qz * qw);
    let r02 = 2.0 * (qx * qz + qy * qw);
    let r10 = 2.0 * (qx * qy + qz * qw);
    let r11 = 1.0 - 2.0 * (qx * qx + qz * qz);
    let r12 = 2.0 * (qy * qz - qx * qw);
    let r20 = 2.0 * (qx * qz - qy * qw);
    let rz = r10.atan2(r00);
    let (cz, sz) = (rz.cos(), rz.sin());
    let ry = (-r20).atan2(cz * r00 + sz * r10);
    let rx = (sz * r02 - cz * r12).atan2(cz * r11 - sz * r01);
    [rx, ry, rz]
}

fn check_names(rig: &Rig) -> Result<(), MayaError> {
    let reserved = [MESH_NAME, SHAPE_NAME, SKIN_NAME];
    for (j, joint) in rig.skeleton.joints.iter().enumerate() {
        if !is_maya_name(&joint.name) {
            return Err(MayaError::Name { what: "joint", index: j, name: joint.name.clone() });
        }
        if reserved.contains(&joint.name.as_str()) {
            return Err(MayaError::ReservedName {
                what: "joint",
                index: j,
                name: joint.name.clone(),
            });
        }
    }
    let mut seen: std::collections::HashSet<&str> =
        rig.skeleton.joints.iter().map(|j| j.name.as_str()).collect();
    for (h, hb) in rig.helpers.iter().enumerate() {
        if !is_maya_name(&hb.name) {
            return Err(MayaError::Name { what: "helper", index: h, name: hb.name.clone() });
        }
        if reserved.contains(&hb.name.as_str()) {
            return Err(MayaError::ReservedName {
                what: "helper",
                index: h,
                name: hb.name.clone(),
            });
        }
        if !seen.insert(hb.name.as_str()) {
            return Err(MayaError::DuplicateName { helper: h, name: hb.name.clone() });
        }
    }
    Ok(())
}

/// Each Maya attribute `joint.rotateX` holds one DOF.
fn check_channels(sk: &Skeleton) -> Result<(), MayaError> {
    for (d, dof) in sk.dofs.iter().enumerate() {
        if let Some(first) =
            sk.dofs[..d].iter().position(|e| e.joint == dof.joint && e.channel == dof.channel)
        {
            return Err(MayaError::SharedChannel { dof: d, first, name: sk.dof_name(d) });
        }
    }
    Ok(())
}

fn vec3(v: Vector3<f64>, digits: usize) -> String {
    format!("{} {} {}", fmt_num(v.x, digits), fmt_num(v.y, digits), fmt_num(v.z, digits))
}

/// Maya's row-vector `matrix` of the isometry `t` with its translation scaled by `cm`: the 16
/// numbers row by row, i.e. the columns of our column-vector matrix, translation last.
fn maya_matrix(t: &Isometry3<f64>, cm: f64, digits: usize) -> String {
    let r = t.rotation.to_rotation_matrix();
    let m = r.matrix();
    let p = t.translation.vector * cm;
    let mut s = String::new();
    for c in 0..3 {
        for row in 0..3 {
            let _ = write!(s, "{} ", fmt_num(m[(row, c)], digits));
        }
        s.push_str("0 ");
    }
    let _ = write!(s, "{} 1", vec3(p, digits));
    s
}

/// The polynomial `sum_t coef_t[c] * term_t` in the expression's radian locals `$tD`, e.g.
/// `0.01 + 0.35 * $t2 - 0.006 * $t2 * $t2`; `0` when every coefficient is 0.
fn channel_polynomial(ctl: &crate::model::Controller, c: usize, digits: usize) -> String {
    polynomial(ctl.terms.iter().zip(ctl.coefficients.iter().map(|coef| coef[c])), digits)
}

/// [`channel_polynomial`] of a scaling helper's log-scale channel `ls`.
fn log_scale_polynomial(ctl: &crate::model::Controller, digits: usize) -> String {
    polynomial(ctl.terms.iter().zip(ctl.log_scale.iter().copied()), digits)
}

/// `sum_t v_t * term_t` over `(term, v)` pairs, as [`channel_polynomial`] writes it.
fn polynomial<'a>(pairs: impl Iterator<Item = (&'a PolyTerm, f64)>, digits: usize) -> String {
    let mut constant = 0.0;
    let mut parts: Vec<String> = Vec::new();
    for (t, v) in pairs {
        let m = match *t {
            PolyTerm::Constant => {
                constant += v;
                continue;
            }
            PolyTerm::Linear { d } => format!("$t{d}"),
            PolyTerm::Square { d } => format!("$t{d} * $t{d}"),
            PolyTerm::Cross { a, b } => format!("$t{a} * $t{b}"),
        };
        if v != 0.0 {
            parts.push(format!("{} * {m}", fmt_num(v, digits)));
        }
    }
    let mut rhs = String::new();
    if constant != 0.0 || parts.is_empty() {
        rhs.push_str(&fmt_num(constant, digits));
    }
    for p in parts {
        let (neg, mag) = match p.strip_prefix('-') {
            Some(m) => (true, m),
            None => (false, p.as_str()),
        };
        match (rhs.is_empty(), neg) {
            (true, false) => {}
            (true, true) => rhs.push('-'),
            (false, false) => rhs.push_str(" + "),
            (false, true) => rhs.push_str(" - "),
        }
        rhs.push_str(mag);
    }
    rhs
}

/// The DOFs a controller reads, sorted.
fn used_dofs(ctl: &crate::model::Controller) -> Vec<u16> {
    let mut d: Vec<u16> = Vec::new();
    for (i, (t, coef)) in ctl.terms.iter().zip(&ctl.coefficients).enumerate() {
        let ls = ctl.log_scale.get(i).copied().unwrap_or(0.0);
        if coef.iter().all(|x| *x == 0.0) && ls == 0.0 {
            continue;
        }
        match *t {
            PolyTerm::Constant => {}
            PolyTerm::Linear { d: x } | PolyTerm::Square { d: x } => d.push(x),
            PolyTerm::Cross { a, b } => d.extend([a, b]),
        }
    }
    d.sort_unstable();
    d.dedup();
    d
}

/// The undirected edges of `triangles` in order of first use, and each triangle's three edge
/// references in Maya's polyFaces form (`e`, or `-e - 1` when walked from its second vertex).
fn mesh_edges(triangles: &[[u32; 3]]) -> (Vec<[u32; 2]>, Vec<[i64; 3]>) {
    let mut index: std::collections::HashMap<(u32, u32), u32> =
        std::collections::HashMap::with_capacity(triangles.len() * 2);
    let mut edges = Vec::with_capacity(triangles.len() * 3 / 2 + 8);
    let mut faces = Vec::with_capacity(triangles.len());
    for tri in triangles {
        let mut f = [0i64; 3];
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            let key = (a.min(b), a.max(b));
            let e = *index.entry(key).or_insert_with(|| {
                edges.push([a, b]);
                (edges.len() - 1) as u32
            });
            f[k] = if edges[e as usize] == [a, b] { e as i64 } else { -(e as i64) - 1 };
        }
        faces.push(f);
    }
    (edges, faces)
}

/// The MEL script of `rig` (see the module doc).
pub fn mel_script(rig: &Rig, config: &MayaConfig) -> Result<String, MayaError> {
    rig.validate()?;
    check_names(rig)?;
    check_channels(&rig.skeleton)?;
    if !(config.centimetres_per_unit.is_finite() && config.centimetres_per_unit > 0.0) {
        return Err(MayaError::Config(format!(
            "centimetres_per_unit must be positive, found {}",
            config.centimetres_per_unit
        )));
    }
    if !(1..=17).contains(&config.digits) {
        return Err(MayaError::Config(format!("digits must be 1..=17, found {}", config.digits)));
    }
    if rig.bind.triangles.is_empty() {
        return Err(MayaError::NoTriangles);
    }
    let sk = &rig.skeleton;
    let dg = config.digits;
    let cm = config.centimetres_per_unit;
    let deg = 180.0 / std::f64::consts::PI;
    let num = |x: f64| fmt_num(x, dg);
    let rest = sk.rest_world_transforms();
    let n_vert = rig.bind.vertex_count();
    let mut s = String::with_capacity(4096 + n_vert * 120);
    let w = &mut s;
    let bones: Vec<&str> = sk
        .joints
        .iter()
        .map(|j| j.name.as_str())
        .chain(rig.helpers.iter().map(|h| h.name.as_str()))
        .collect();
    let _ = writeln!(
        w,
        "// helperbones {}: the whole rig (mesh, joints, skinCluster, helper controllers).",
        crate::TOOL_VERSION
    );
    let _ = writeln!(
        w,
        "// Run it once in an empty scene (it can be rerun: it replaces what it made)."
    );
    let _ = writeln!(w, "// Units: centimetres and degrees; scale: 1 rig metre = {} cm.", num(cm));
    let _ = writeln!(
        w,
        "// {} vertices, {} triangles; bones (skinCluster influence order): {}.",
        n_vert,
        rig.bind.triangle_count(),
        bones.join(", ")
    );
    let _ = writeln!(
        w,
        "// Helper h: translate = 100 (t_h + dt) cm, jointOrient = R_h, rotate = the exact XYZ Euler"
    );
    let _ = writeln!(
        w,
        "// angles of exp([w]x); dt, w = the controller polynomial in the DOFs (radians)."
    );
    let warning = dynamics_warning(rig, "this script");
    if let Some(text) = &warning {
        let _ = writeln!(w, "// WARNING: {text}.");
    }
    let _ = writeln!(w, "currentUnit -linear cm -angle deg;");
    let _ = writeln!(w);
    let _ = writeln!(
        w,
        "// Primary joints (created when missing; DOFs in pose order: {}).",
        sk.dof_names().join(", ")
    );
    for (j, joint) in sk.joints.iter().enumerate() {
        let o = euler_xyz_of(&joint.orient);
        let _ = writeln!(w, "if (!`objExists \"{}\"`) {{", joint.name);
        let _ = writeln!(w, "    select -clear;");
        let _ = writeln!(w, "    joint -name \"{}\";", joint.name);
        if let Some(p) = joint.parent {
            let _ =
                writeln!(w, "    parent -relative \"{}\" \"{}\";", joint.name, sk.joints[p].name);
        }
        let _ = writeln!(
            w,
            "    setAttr \"{}.translate\" {};",
            joint.name,
            vec3(joint.translation * cm, dg)
        );
        let _ = writeln!(
            w,
            "    setAttr \"{}.jointOrient\" {};",
            joint.name,
            vec3(Vector3::from(o) * deg, dg)
        );
        let _ = writeln!(w, "    setAttr \"{}.rotateOrder\" 0;", joint.name);
        for dof in sk.dofs.iter().filter(|d| d.joint == j) {
            let fl = ["x", "y", "z"][dof.channel.axis()];
            let _ = writeln!(
                w,
                "    transformLimits -r{fl} {} {} -er{fl} 1 1 \"{}\";",
                num(dof.lower * deg),
                num(dof.upper * deg),
                joint.name
            );
        }
        let _ = writeln!(w, "}}");
    }
    let _ = writeln!(w);
    let _ = writeln!(w, "// Helper joints under their parent joints, at rest (rotate 0).");
    for hb in &rig.helpers {
        let local = rest[hb.parent].inverse() * hb.rest;
        let o = euler_xyz_of(&local.rotation);
        let parent = &sk.joints[hb.parent].name;
        let _ = writeln!(w, "if (`objExists \"{}\"`) delete \"{}\";", hb.name, hb.name);
        let _ = writeln!(w, "select -clear;");
        let _ = writeln!(w, "joint -name \"{}\";", hb.name);
        let _ = writeln!(w, "parent -relative \"{}\" \"{}\";", hb.name, parent);
        let _ = writeln!(
            w,
            "setAttr \"{}.translate\" {};",
            hb.name,
            vec3(local.translation.vector * cm, dg)
        );
        let _ = writeln!(
            w,
            "setAttr \"{}.jointOrient\" {};",
            hb.name,
            vec3(Vector3::from(o) * deg, dg)
        );
        let _ = writeln!(w, "setAttr \"{}.rotate\" 0 0 0;", hb.name);
        let _ = writeln!(w, "setAttr \"{}.rotateOrder\" 0;", hb.name);
        let _ = writeln!(w, "setAttr \"{}.segmentScaleCompensate\" 0;", hb.name);
    }

    // The mesh, as Maya ASCII files build one.
    let (edges, faces) = mesh_edges(&rig.bind.triangles);
    let _ = writeln!(w);
    let _ = writeln!(
        w,
        "// The bind mesh: {} vertices (cm), {} edges, {} triangles.",
        n_vert,
        edges.len(),
        faces.len()
    );
    let _ = writeln!(w, "if (`objExists \"{SKIN_NAME}\"`) delete \"{SKIN_NAME}\";");
    let _ = writeln!(w, "if (`objExists \"{MESH_NAME}\"`) delete \"{MESH_NAME}\";");
    let _ = writeln!(w, "createNode transform -name \"{MESH_NAME}\";");
    let _ = writeln!(w, "createNode mesh -name \"{SHAPE_NAME}\" -parent \"{MESH_NAME}\";");
    let _ = writeln!(w, "setAttr -s {n_vert} \"{SHAPE_NAME}.vt\";");
    for start in (0..n_vert).step_by(CHUNK) {
        let end = (start + CHUNK).min(n_vert);
        let _ = write!(w, "setAttr \"{SHAPE_NAME}.vt[{start}:{}]\"", end - 1);
        for (k, p) in rig.bind.positions[start..end].iter().enumerate() {
            w.push_str(if k % 4 == 0 { "\n    " } else { "  " });
            w.push_str(&vec3(p * cm, dg));
        }
        w.push_str(";\n");
    }
    let _ = writeln!(w, "setAttr -s {} \"{SHAPE_NAME}.ed\";", edges.len());
    for start in (0..edges.len()).step_by(CHUNK) {
        let end = (start + CHUNK).min(edges.len());
        let _ = write!(w, "setAttr \"{SHAPE_NAME}.ed[{start}:{}]\"", end - 1);
        for (k, e) in edges[start..end].iter().enumerate() {
            w.push_str(if k % 8 == 0 { "\n    " } else { "  " });
            let _ = write!(w, "{} {} 0", e[0], e[1]);
        }
        w.push_str(";\n");
    }
    let _ = writeln!(w, "setAttr -s {} \"{SHAPE_NAME}.fc\";", faces.len());
    for start in (0..faces.len()).step_by(CHUNK) {
        let end = (start + CHUNK).min(faces.len());
        let _ = write!(
            w,
            "setAttr -s {} -ch {} \"{SHAPE_NAME}.fc[{start}:{}]\" -type \"polyFaces\"",
            end - start,
            3 * (end - start),
            end - 1
        );
        for (k, f) in faces[start..end].iter().enumerate() {
            w.push_str(if k % 6 == 0 { "\n    " } else { "  " });
            let _ = write!(w, "f 3 {} {} {}", f[0], f[1], f[2]);
        }
        w.push_str(";\n");
    }
    let _ = writeln!(w, "sets -edit -forceElement initialShadingGroup \"{MESH_NAME}\";");

    // The skinCluster.
    let k = rig.weights.influences;
    let _ = writeln!(w);
    let _ = writeln!(
        w,
        "// The skinCluster: influence j = bone j (primaries, then helpers); at most {k} weights per vertex."
    );
    let _ = writeln!(w, "select -clear;");
    let mut cmd = format!(
        "skinCluster -name \"{SKIN_NAME}\" -toSelectedBones -bindMethod 0 -skinMethod 0 \
         -normalizeWeights 1 -maximumInfluences {k} -obeyMaxInfluences true \
         -removeUnusedInfluence false"
    );
    for b in &bones {
        let _ = write!(cmd, " \"{b}\"");
    }
    let _ = writeln!(w, "{cmd} \"{MESH_NAME}\";");
    let _ = writeln!(w, "{{");
    let _ = writeln!(
        w,
        "    string $hbBones[] = {{{}}};",
        bones.iter().map(|b| format!("\"{b}\"")).collect::<Vec<_>>().join(", ")
    );
    let _ = writeln!(w, "    for ($hbJ = 0; $hbJ < size($hbBones); $hbJ++) {{");
    let _ = writeln!(
        w,
        "        string $hbIn[] = `listConnections -source true -destination false (\"{SKIN_NAME}.matrix[\" + $hbJ + \"]\")`;"
    );
    let _ = writeln!(
        w,
        "        if (size($hbIn) != 1 || $hbIn[0] != $hbBones[$hbJ]) error (\"helperbones: influence \" + $hbJ + \" of {SKIN_NAME} is not \" + $hbBones[$hbJ] + \"; the weights assume bone order\");"
    );
    let _ = writeln!(w, "    }}");
    let _ = writeln!(w, "}}");
    let _ = writeln!(w, "// Replace Maya's default bind weights by the fitted ones.");
    let _ = writeln!(w, "setAttr \"{SKIN_NAME}.normalizeWeights\" 0;");
    let _ = writeln!(
        w,
        "skinPercent -pruneWeights 100 -normalize false \"{SKIN_NAME}\" \"{MESH_NAME}\";"
    );
    let mut slots: Vec<(u32, f64)> = Vec::with_capacity(k);
    for i in 0..n_vert {
        slots.clear();
        for (b, x) in rig.weights.vertex(i) {
            if x != 0.0 {
                match slots.iter_mut().find(|s| s.0 == b) {
                    Some(s) => s.1 += x,
                    None => slots.push((b, x)),
                }
            }
        }
        slots.sort_by_key(|s| s.0);
        let mut a = 0;
        while a < slots.len() {
            let mut b = a + 1;
            while b < slots.len() && slots[b].0 == slots[b - 1].0 + 1 {
                b += 1;
            }
            let _ = write!(
                w,
                "setAttr -s {} \"{SKIN_NAME}.wl[{i}].w[{}:{}]\"",
                b - a,
                slots[a].0,
                slots[b - 1].0
            );
            for s in &slots[a..b] {
                w.push(' ');
                w.push_str(&num(s.1));
            }
            w.push_str(";\n");
            a = b;
        }
    }
    let _ = writeln!(w, "setAttr \"{SKIN_NAME}.normalizeWeights\" 1;");
    let _ = writeln!(w, "setAttr \"{SKIN_NAME}.maintainMaxInfluences\" 1;");
    let _ = writeln!(w, "// bindPreMatrix[j] = the inverse of bone j's bind world matrix (cm).");
    for (j, b) in bones.iter().enumerate() {
        let bind =
            if j < sk.joint_count() { rest[j] } else { rig.helpers[j - sk.joint_count()].rest };
        let _ = writeln!(
            w,
            "setAttr \"{SKIN_NAME}.bindPreMatrix[{j}]\" -type \"matrix\" {}; // {b}",
            maya_matrix(&bind.inverse(), cm, dg)
        );
    }
    let _ = writeln!(
        w,
        "setAttr \"{SKIN_NAME}.geomMatrix\" -type \"matrix\" 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1;"
    );

    // The controllers.
    let _ = writeln!(w);
    let _ = writeln!(
        w,
        "// One expression per helper: the controller's six channels (dt in m, w in rad) from the DOFs"
    );
    let _ = writeln!(w, "// (radians), then rotate = the exact XYZ Euler angles of exp([w]x).");
    let empty = crate::model::Controller::default();
    for (h, hb) in rig.helpers.iter().enumerate() {
        let local = rest[hb.parent].inverse() * hb.rest;
        let ctl = rig.controllers.get(h).unwrap_or(&empty);
        let mut body: Vec<String> = Vec::new();
        for d in used_dofs(ctl) {
            body.push(format!("float $t{d} = deg_to_rad({});", sk.dof_name(d as usize)));
        }
        for (c, v) in ["dx", "dy", "dz", "wx", "wy", "wz"].iter().enumerate() {
            body.push(format!("float ${v} = {};", channel_polynomial(ctl, c, dg)));
        }
        body.extend(
            [
                "float $a = sqrt($wx * $wx + $wy * $wy + $wz * $wz) + 1e-30;",
                "float $s = sin(0.5 * $a) / $a;",
                "float $qw = cos(0.5 * $a);",
                "float $qx = $s * $wx;",
                "float $qy = $s * $wy;",
                "float $qz = $s * $wz;",
                "float $r00 = 1 - 2 * ($qy * $qy + $qz * $qz);",
                "float $r01 = 2 * ($qx * $qy - $qz * $qw);",
                "float $r02 = 2 * ($qx * $qz + $qy * $qw);",
                "float $r10 = 2 * ($qx * $qy + $qz * $qw);",
                "float $r11 = 1 - 2 * ($qx * $qx + $qz * $qz);",
                "float $r12 = 2 * ($qy * $qz - $qx * $qw);",
                "float $r20 = 2 * ($qx * $qz - $qy * $qw);",
                "float $rz = atan2($r10, $r00);",
                "float $cz = cos($rz);",
                "float $sz = sin($rz);",
                "float $ry = atan2(-$r20, $cz * $r00 + $sz * $r10);",
                "float $rx = atan2($sz * $r02 - $cz * $r12, $cz * $r11 - $sz * $r01);",
            ]
            .iter()
            .map(|x| x.to_string()),
        );
        for (c, (attr, v)) in
            [("translateX", "dx"), ("translateY", "dy"), ("translateZ", "dz")].iter().enumerate()
        {
            body.push(format!(
                "{}.{attr} = {} + {} * ${v};",
                hb.name,
                num(local.translation.vector[c] * cm),
                num(cm)
            ));
        }
        for (attr, v) in [("rotateX", "rx"), ("rotateY", "ry"), ("rotateZ", "rz")] {
            body.push(format!("{}.{attr} = rad_to_deg(${v});", hb.name));
        }
        if ctl.scales() {
            // a scaling helper: uniform joint scale exp(ls) (segment scale compensate is off,
            // so the joint matrix is T JO R S = L_h(theta) S(s))
            body.push(format!("float $ls = {};", log_scale_polynomial(ctl, dg)));
            body.push("float $sc = exp($ls);".into());
            for attr in ["scaleX", "scaleY", "scaleZ"] {
                body.push(format!("{}.{attr} = $sc;", hb.name));
            }
        }
        let ename = format!("{}_controller", hb.name);
        let _ = writeln!(w, "if (`objExists \"{ename}\"`) delete \"{ename}\";");
        let _ = writeln!(
            w,
            "expression -name \"{ename}\" -alwaysEvaluate 1 -unitConversion \"all\" -string ("
        );
        let last = body.len() - 1;
        for (n, line) in body.iter().enumerate() {
            let _ = writeln!(w, "    \"{line}\\n\"{}", if n == last { ");" } else { " +" });
        }
    }
    let _ = writeln!(w, "select -clear;");
    if let Some(text) = &warning {
        let _ = writeln!(w, "warning \"helperbones: {}\";", text.replace('"', "'"));
    }
    Ok(s)
}

/// Writes the MEL script of `rig` to `path` (atomically).
pub fn write_mel(
    path: &Path,
    rig: &Rig,
    config: &MayaConfig,
) -> Result<(), crate::error::FormatError> {
    let text = mel_script(rig, config).map_err(|e| match e {
        MayaError::Model(m) => crate::error::FormatError::model(path, m),
        other => crate::error::FormatError::field(path, "rig", other.to_string()),
    })?;
    crate::io::atomic::write_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (xorshift64*), uniform in `[lo, hi)`.
    struct Rng(u64);
    impl Rng {
        fn random_range(&mut self, r: std::ops::Range<f64>) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let u = (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64;
            r.start + (r.end - r.start) * u
        }
    }

    #[test]
    fn numbers_are_short_and_parseable() {
        assert_eq!(fmt_num(0.0123, 9), "0.0123");
        assert_eq!(fmt_num(-2.5, 9), "-2.5");
        assert_eq!(fmt_num(100.0, 9), "100");
        assert_eq!(fmt_num(1.0 / 3.0, 4), "0.3333");
        assert_eq!(fmt_num(-1e-9, 9), "-1e-9");
        assert_eq!(fmt_num(-0.0, 9), "0");
        for x in [1.234567e-7, 0.5, 12345.678, -3.3e11] {
            let back: f64 = fmt_num(x, 9).parse().unwrap();
            assert!((back - x).abs() <= 1e-8 * x.abs(), "{x}");
        }
    }

    #[test]
    fn names_are_checked() {
        assert!(is_maya_name("helper_1"));
        assert!(!is_maya_name("1helper"));
        assert!(!is_maya_name("a\"; system(\"rm"));
        assert!(!is_maya_name(""));
    }

    #[test]
    fn euler_inverse_of_skeleton_convention() {
        let a = [0.3, -0.2, 0.7];
        let q = crate::skeleton::euler_xyz(a);
        let b = euler_xyz_of(&q);
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() < 1e-12);
        }
    }

    /// The expressions' decomposition against nalgebra's exponential map: random rotation
    /// vectors of every size up to pi, and ones whose Y angle is at or within 1e-9 of +-90
    /// degrees (gimbal lock), where the X and Z angles are not unique but the rotation must be.
    #[test]
    fn euler_of_rotation_vector_recomposes_exactly_incl_gimbal_lock() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut cases: Vec<Vector3<f64>> = vec![Vector3::zeros(), Vector3::new(1e-20, 0.0, 0.0)];
        for _ in 0..2000 {
            let dir = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let angle = rng.random_range(0.0..std::f64::consts::PI);
            cases.push(dir.normalize() * angle);
        }
        for eps in [0.0, 1e-12, 1e-9, 1e-6, 1e-3] {
            for sign in [-1.0, 1.0] {
                for _ in 0..20 {
                    let e = [
                        rng.random_range(-3.0..3.0),
                        sign * (std::f64::consts::FRAC_PI_2 - eps),
                        rng.random_range(-3.0..3.0),
                    ];
                    cases.push(crate::skeleton::euler_xyz(e).scaled_axis());
                }
            }
        }
        let mut worst = 0.0f64;
        for w in &cases {
            let want = UnitQuaternion::from_scaled_axis(*w);
            let e = euler_xyz_of_rotation_vector([w.x, w.y, w.z]);
            let got = crate::skeleton::euler_xyz(e);
            let err = (want.to_rotation_matrix().matrix() - got.to_rotation_matrix().matrix())
                .abs()
                .max();
            worst = worst.max(err);
            assert!(err < 1e-12, "w = {w:?}: recomposed Euler {e:?} is off by {err}");
            assert!(e[1].abs() <= std::f64::consts::FRAC_PI_2 + 1e-12);
        }
        eprintln!(
            "Euler decomposition: {} rotations, worst matrix entry error {worst:.1e}",
            cases.len()
        );
    }

    /// A 15k-vertex rig: the script holds every vertex, face and weight and is built fast.
    #[test]
    fn script_of_a_15k_vertex_rig_is_complete_and_fast() {
        let bind = crate::testing::capped_cylinder(150, 100, 0.15, 2.0);
        let n = bind.vertex_count();
        assert_eq!(n, 15_002);
        let skeleton = crate::testing::leg();
        let mut bones = Vec::new();
        let mut weights = Vec::new();
        for p in &bind.positions {
            let t = 0.05 + 0.9 * (p.y / 2.0).clamp(0.0, 1.0);
            bones.extend([0u32, 1, 3, 2]);
            weights.extend([0.5 * t, 0.5 * (1.0 - t), 0.25, 0.25]);
        }
        let rig = Rig {
            skeleton,
            bind,
            helpers: vec![crate::model::HelperBone {
                name: "helper1".into(),
                parent: 1,
                rest: Isometry3::translation(0.0, 1.0, 0.15),
            }],
            weights: crate::model::SparseWeights { influences: 4, bones, weights },
            controllers: vec![],
            dynamics: Vec::new(),
        };
        let t0 = std::time::Instant::now();
        let text = mel_script(&rig, &MayaConfig::default()).unwrap();
        let secs = t0.elapsed().as_secs_f64();
        eprintln!(
            "15k-vertex script: {} vertices, {} triangles, {} bytes ({:.2} MB), built in {:.3} s",
            n,
            rig.bind.triangle_count(),
            text.len(),
            text.len() as f64 / 1e6,
            secs
        );
        // Every vertex has its weights: bones 0..=3 are one run, so one setAttr per vertex.
        assert_eq!(text.matches(".wl[").count(), n);
        assert!(text.contains(&format!("setAttr -s 4 \"{SKIN_NAME}.wl[{}].w[0:3]\"", n - 1)));
        assert!(text.contains(&format!("\"{SHAPE_NAME}.vt[15000:15001]\"")));
        let faces = rig.bind.triangle_count();
        assert_eq!(text.matches("f 3 ").count(), faces);
        assert!(text.len() < 250 * n, "{} bytes for {n} vertices", text.len());
        assert!(secs < 10.0, "{secs} s");
    }

    #[test]
    fn edges_are_shared_and_faces_walk_them_in_order() {
        let tris = [[0u32, 1, 2], [2, 1, 3]];
        let (edges, faces) = mesh_edges(&tris);
        assert_eq!(edges, vec![[0, 1], [1, 2], [2, 0], [1, 3], [3, 2]]);
        // The second triangle walks edge 1 (1 -> 2) backwards: -1 - 1 = -2.
        assert_eq!(faces, vec![[0, 1, 2], [-2, 3, 4]]);
    }
}
