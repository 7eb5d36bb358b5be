//! Blender export: a Python script that builds the rig in Blender, with live controllers.
//!
//! `helperbones export RIG --blender rig.py` writes a script that, run in Blender
//! (`blender --python rig.py`, or opened in the Text Editor and run), creates in a new collection
//! an armature object (the primary joints and the helper bones), the bind mesh parented to it
//! with one vertex group per bone and an Armature modifier (linear blend skinning), and **a
//! driver on every helper channel** that evaluates the helper's controller polynomial
//! ([`crate::model::Controller`]) from the primaries' rotations: posing a primary joint moves
//! its helpers, as [`crate::runtime`] does.
//!
//! # Where the rig comes from
//! The script is self-contained: the skeleton, the helpers and the controllers are written into
//! it as Python literals (f64, shortest round-trip), and the bind mesh and the weights as
//! base64 blobs (little-endian f32 positions and weights, u32 triangles and bone indices; Blender
//! keeps all of them in f32, so nothing is lost). It does **not** read `rig.glb`: Debian's
//! Blender 3.4 glTF importer fails on the removed `numpy.bool`, and the importer re-orients
//! bones and may split vertices. Building the armature from the script's data gives bone rest
//! frames equal to the rig's joint frames (below), the rig's own vertex order, and all `K`
//! influences of the rig's weights (the GLB keeps at most 4).
//!
//! # Axes and units
//! The rig is Y up in metres. The armature's object transform is `Rx(+90 degrees)`, the glTF
//! importer's Y-up to Z-up turn (`(x, y, z)` -> `(x, -z, y)`); inside the armature and the mesh
//! (the mesh is parented to the armature with an identity transform) coordinates are the rig's
//! own. DOFs are radians, as the rig's.
//!
//! # Bones and their rest frames
//! Blender poses a bone `b` as `P_b = P_parent (A_parent^-1 A_b) M_b` (armature space), where
//! `A_b` is the bone's rest matrix (`Bone.matrix_local`, from head, tail and roll) and
//! `M_b = T(location) R(rotation)` the pose bone's basis; the Armature modifier skins with
//! `P_b A_b^-1`. The script sets every rest matrix to the rig's frame: `A_j = W_j(0)` for a
//! primary joint (its rest world transform, [`crate::skeleton`]) and `A_h = B_h` for a helper
//! (its bind transform), so each bone's local Y axis is the joint's Y axis (the bone may not
//! point at its child). Then:
//! - Primary joint `j`: with `A = W(0)`, `P_j = W_p(theta) L_j(0) M_j`, and
//!   `L_j(theta) = T(t_j) O_j Rz Ry Rx` needs `M_j = Rz(theta_z) Ry(theta_y) Rx(theta_x)`:
//!   Blender's Euler rotation in mode `XYZ` (X applied first, Maya's rotate order `xyz`), so
//!   `pose.bones[joint].rotation_euler[axis]` **is** the DOF value in radians. The script sets
//!   mode `XYZ` and locks location, scale and the rotation axes that are no DOF.
//! - Helper `h` with parent `p`: `P_h = W_p(theta) L_h M_h` with `L_h = T(t_h) R_h`, and
//!   `L_h(theta) = T(t_h + dt) R_h exp([w]_x)` needs `M_h = T(R_h^T dt) exp([w]_x)`: location
//!   `R_h^T dt` (Blender's bone location is in the bone's rest axes) and the rotation `exp([w]_x)`
//!   **exactly**, in mode `AXIS_ANGLE`: angle `|w|`, axis `w` (Blender normalises the axis; `w = 0`
//!   gives the identity).
//!
//! # The drivers (simple expressions only)
//! Each helper's pose bone gets six custom properties, the controller channels in the rig's
//! units: `dt_x`, `dt_y`, `dt_z` (metres) and `w_x`, `w_y`, `w_z` (radians). Each is driven by
//! its polynomial `sum_t c_t m_t(theta)` as a scripted expression in variables `q0`, `q1`, ...
//! (`q<d>` reads DOF `d`: `pose.bones["knee"].rotation_euler[0]`), e.g.
//! `0.001+0.0123*q2-0.006*q2*q2+0.005*q0*q2`, coefficients with [`BlenderConfig::digits`]
//! significant digits. Blender cuts a driver expression at [`EXPRESSION_LIMIT`] = 255
//! characters, so a longer polynomial is split into partial sums, properties `dt_x.0`,
//! `dt_x.1`, ..., and the channel's driver is of type Sum over them. The bone's channels read
//! the properties: `location[i] = sum_k (R_h)_ki dt_k`, `rotation_axis_angle =
//! (sqrt(w_x*w_x+w_y*w_y+w_z*w_z), w_x, w_y, w_z)`. Every expression uses only numbers,
//! variables, `+ - *` and `sqrt`: Blender's *simple expressions*, which it evaluates without
//! Python, so the drivers run with auto-run Python scripts disabled (nothing to enable;
//! `tests/blender.rs` runs Blender with `--disable-autoexec` and checks that every driver is a
//! valid simple expression).
//!
//! A scaling helper (a controller with a log-scale channel, [`crate::model`]) has a seventh
//! property [`LOG_SCALE_PROPERTY`] `ls` driven by its polynomial and `scale[i]` driven by the
//! simple expression `exp(x)` of it: Blender's pose basis is `T(location) R S(scale)`, so
//! `M_h = T(R_h^T dt) exp([w]_x) S(s)` and the bone is `L_h(theta) S(s)`.
//!
//! # Precision
//! Blender stores rest matrices, vertex positions, weights, rotations and driver results in
//! f32 (driver expressions are evaluated in f64), so a posed vertex agrees with
//! [`crate::model::Rig::deform`] to about f32 rounding times the rig's size; `tests/blender.rs`
//! requires 1e-5 of the mesh height.
use crate::error::{FormatError, ModelError};
use crate::io::maya::fmt_num;
use crate::model::{Controller, PolyTerm, Rig};
use nalgebra::Isometry3;
use std::fmt::Write as _;
use std::path::Path;

/// The longest driver expression Blender keeps (`ChannelDriver.expression` is 256 bytes).
pub const EXPRESSION_LIMIT: usize = 255;
/// The longest bone, vertex group or object name Blender keeps, in bytes.
pub const NAME_LIMIT: usize = 63;
/// The custom properties of a helper's pose bone that hold its controller channels
/// `[dtx, dty, dtz, wx, wy, wz]`.
pub const CHANNEL_PROPERTIES: [&str; 6] = ["dt_x", "dt_y", "dt_z", "w_x", "w_y", "w_z"];
/// The custom property of a scaling helper's pose bone that holds its log-scale channel `ls`;
/// the bone's `scale[i]` is driven by `exp(ls)`.
pub const LOG_SCALE_PROPERTY: &str = "ls";

/// Options of the Blender export.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BlenderConfig {
    /// Name of the collection and the armature object (the mesh is `NAME_mesh`); Blender adds
    /// `.001` when the name is taken. Default: `helperbones`.
    pub name: String,
    /// Significant digits of the coefficients in the driver expressions. Default: 9 (f32
    /// round trip).
    pub digits: usize,
}

impl Default for BlenderConfig {
    fn default() -> Self {
        BlenderConfig { name: "helperbones".into(), digits: 9 }
    }
}

/// Why a rig cannot be written as a Blender script.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum BlenderError {
    #[error("rig: {0}")]
    Model(#[from] ModelError),
    #[error("{what} {index}: name {name:?} {reason}")]
    Name { what: &'static str, index: usize, name: String, reason: String },
    #[error("helper {helper} ({name}): the name is already used by a joint or another helper")]
    DuplicateName { helper: usize, name: String },
    #[error("config.{field}: {reason}")]
    Config { field: &'static str, reason: String },
}

/// Why `name` cannot be a Blender bone name, if it cannot: empty, longer than [`NAME_LIMIT`]
/// bytes (Blender would cut it, and the drivers' paths would miss it) or with a control
/// character.
fn name_problem(name: &str, limit: usize) -> Option<String> {
    if name.is_empty() {
        Some("is empty".into())
    } else if name.len() > limit {
        Some(format!("is {} bytes long; Blender keeps at most {limit}", name.len()))
    } else if name.chars().any(char::is_control) {
        Some("contains a control character".into())
    } else {
        None
    }
}

impl BlenderConfig {
    /// Checks the options alone (before any rig): the name fits Blender's object names, 1 to
    /// 17 digits. Errors name the field ([`BlenderError::Config`]).
    pub fn validate(&self) -> Result<(), BlenderError> {
        let config = self;
        if let Some(reason) = name_problem(&config.name, NAME_LIMIT - "_mesh".len()) {
            return Err(BlenderError::Config {
                field: "name",
                reason: format!("{:?} {reason}", config.name),
            });
        }
        if !(1..=17).contains(&config.digits) {
            return Err(BlenderError::Config {
                field: "digits",
                reason: format!("must be 1..=17, found {}", config.digits),
            });
        }
        Ok(())
    }
}

fn check(rig: &Rig, config: &BlenderConfig) -> Result<(), BlenderError> {
    rig.validate()?;
    config.validate()?;
    let mut seen = std::collections::HashSet::new();
    for (j, joint) in rig.skeleton.joints.iter().enumerate() {
        if let Some(reason) = name_problem(&joint.name, NAME_LIMIT) {
            return Err(BlenderError::Name {
                what: "joint",
                index: j,
                name: joint.name.clone(),
                reason,
            });
        }
        seen.insert(joint.name.as_str());
    }
    for (h, hb) in rig.helpers.iter().enumerate() {
        if let Some(reason) = name_problem(&hb.name, NAME_LIMIT) {
            return Err(BlenderError::Name {
                what: "helper",
                index: h,
                name: hb.name.clone(),
                reason,
            });
        }
        if !seen.insert(hb.name.as_str()) {
            return Err(BlenderError::DuplicateName { helper: h, name: hb.name.clone() });
        }
    }
    Ok(())
}

/// The monomial `m_t` in the driver variables: `""` (constant), `q3`, `q3*q3`, `q1*q4`.
fn monomial(t: PolyTerm) -> String {
    match t {
        PolyTerm::Constant => String::new(),
        PolyTerm::Linear { d } => format!("q{d}"),
        PolyTerm::Square { d } => format!("q{d}*q{d}"),
        PolyTerm::Cross { a, b } => format!("q{a}*q{b}"),
    }
}

/// Appends `term` (a signed product) to the sum `expr`: `a+b`, `a-b`.
fn push_term(expr: &mut String, term: &str) {
    if !expr.is_empty() && !term.starts_with('-') {
        expr.push('+');
    }
    expr.push_str(term);
}

/// Channel `c` (0..6) of `controller` as driver expressions in `q<d>`, each at most
/// [`EXPRESSION_LIMIT`] characters, whose values sum to the channel: the non-zero terms in
/// order, `coefficient*monomial` with `digits` significant digits, a new part begun when the
/// next term would not fit. Empty when the channel is identically 0.
pub fn channel_expressions(controller: &Controller, c: usize, digits: usize) -> Vec<String> {
    expressions(controller.terms.iter().zip(controller.coefficients.iter().map(|x| x[c])), digits)
}

/// [`channel_expressions`] of a scaling helper's log-scale channel `ls` (empty for a rigid
/// helper).
pub fn log_scale_expressions(controller: &Controller, digits: usize) -> Vec<String> {
    expressions(controller.terms.iter().zip(controller.log_scale.iter().copied()), digits)
}

/// The parts of [`channel_expressions`] for `(term, coefficient)` pairs.
fn expressions<'a>(pairs: impl Iterator<Item = (&'a PolyTerm, f64)>, digits: usize) -> Vec<String> {
    let mut parts = Vec::new();
    let mut cur = String::new();
    for (t, v) in pairs {
        if v == 0.0 {
            continue;
        }
        let m = monomial(*t);
        let term =
            if m.is_empty() { fmt_num(v, digits) } else { format!("{}*{m}", fmt_num(v, digits)) };
        let extra = term.len() + usize::from(!term.starts_with('-'));
        if !cur.is_empty() && cur.len() + extra > EXPRESSION_LIMIT {
            parts.push(std::mem::take(&mut cur));
        }
        push_term(&mut cur, &term);
    }
    if !cur.is_empty() {
        parts.push(cur);
    }
    parts
}

/// The helper bone's location expressions `location[i] = sum_k (R_h)_ki dt_k` in the variables
/// `x`, `y`, `z` (= `dt_x`, `dt_y`, `dt_z`), shape `(3,)`.
fn location_expressions(rest_local: &Isometry3<f64>, digits: usize) -> [String; 3] {
    let r = rest_local.rotation.to_rotation_matrix();
    let m = r.matrix();
    std::array::from_fn(|i| {
        let mut e = String::new();
        for (k, var) in ["x", "y", "z"].iter().enumerate() {
            let v = m[(k, i)];
            if v != 0.0 {
                push_term(&mut e, &format!("{}*{var}", fmt_num(v, digits)));
            }
        }
        if e.is_empty() {
            e.push('0');
        }
        e
    })
}

/// Standard base64 (RFC 4648, with padding), in lines of 76 characters.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len() * 4 / 3 + bytes.len() / 57 + 4);
    for (n, chunk) in bytes.chunks(3).enumerate() {
        if n > 0 && n % 19 == 0 {
            out.push('\n');
        }
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let v = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(A[(v >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// A Python string literal (JSON's escapes are Python's).
fn py_str(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// A float as a Python literal that reads back to the same f64.
fn py_f64(x: f64) -> String {
    format!("{x:?}")
}

/// A rigid transform as a Python 4x4 row tuple.
fn py_matrix(t: &Isometry3<f64>) -> String {
    let m = t.to_homogeneous();
    let rows: Vec<String> = (0..4)
        .map(|r| {
            let cols: Vec<String> = (0..4).map(|c| py_f64(m[(r, c)])).collect();
            format!("({})", cols.join(", "))
        })
        .collect();
    format!("({})", rows.join(", "))
}

/// Display length of each bone, shape `(J + H,)`: a primary's distance to its first child joint
/// (a tenth of the mesh height when it has none or the child sits on it), a helper's a
/// twentieth of the height.
fn bone_lengths(rig: &Rig, rest: &[Isometry3<f64>]) -> Vec<f64> {
    let h = rig.bind.height();
    let scale = if h.is_finite() && h > 0.0 { h } else { 1.0 };
    let sk = &rig.skeleton;
    let mut out: Vec<f64> = (0..sk.joint_count())
        .map(|j| {
            let child = (0..sk.joint_count()).find(|&c| sk.joints[c].parent == Some(j));
            let d = child
                .map(|c| (rest[c].translation.vector - rest[j].translation.vector).norm())
                .unwrap_or(0.0);
            if d > 1e-3 * scale {
                d
            } else {
                0.1 * scale
            }
        })
        .collect();
    out.extend(std::iter::repeat_n(0.05 * scale, rig.helpers.len()));
    out
}

/// The Python script of `rig` (see the module doc).
pub fn blender_script(rig: &Rig, config: &BlenderConfig) -> Result<String, BlenderError> {
    check(rig, config)?;
    let sk = &rig.skeleton;
    let dg = config.digits;
    let rest = sk.rest_world_transforms();
    let j_count = sk.joint_count();
    let lengths = bone_lengths(rig, &rest);
    let mut s = String::new();
    let w = &mut s;
    let _ = writeln!(
        w,
        "# helperbones {}: the rig for Blender, helper bones driven by their controllers.",
        crate::TOOL_VERSION
    );
    let _ = writeln!(w, "#");
    let _ = writeln!(
        w,
        "# Run: blender --python THIS_FILE (or open it in the Text Editor and press Run Script)."
    );
    let _ = writeln!(
        w,
        "# Builds, in a new collection, an armature (the primary joints and the helper bones), the"
    );
    let _ = writeln!(w, "# bind mesh with one vertex group per bone and an Armature modifier, and a driver on every");
    let _ = writeln!(w, "# helper channel. Pose the primary joints with their Euler XYZ rotation channels (the DOFs");
    let _ = writeln!(w, "# below, radians): the helpers follow. Every driver is a simple expression, so no auto-run");
    let _ = writeln!(w, "# Python is needed. The script reads no other file.");
    let _ = writeln!(w, "#");
    let _ = writeln!(
        w,
        "# Convention (rig::model): helper h with parent joint p has the posed local transform"
    );
    let _ = writeln!(
        w,
        "# L_h = T(t_h + dt) R_h exp([w]_x); the channels dt (metres) and w (radians) are the pose"
    );
    let _ = writeln!(w, "# bone's custom properties dt_x .. w_z, each a polynomial in the DOFs q0, q1, ...; the bone's");
    let _ = writeln!(
        w,
        "# location is R_h^T dt and its rotation (AXIS_ANGLE) is angle |w| about w. Units: metres,"
    );
    let _ = writeln!(
        w,
        "# radians; the rig is Y up, the armature object turns it Z up (rotation X +90 degrees)."
    );
    let warning = crate::io::maya::dynamics_warning(rig, "this script");
    if let Some(text) = &warning {
        let _ = writeln!(w, "#");
        let _ = writeln!(w, "# WARNING: {text}.");
    }
    let _ = writeln!(w, "import base64");
    let _ = writeln!(w, "import json");
    let _ = writeln!(w, "import re");
    let _ = writeln!(w, "import struct");
    let _ = writeln!(w);
    let _ = writeln!(w, "import bpy");
    let _ = writeln!(w, "from mathutils import Matrix");
    let _ = writeln!(w);
    let _ = writeln!(w, "TOOL = {}", py_str(&format!("helperbones {}", crate::TOOL_VERSION)));
    let _ = writeln!(w, "NAME = {}", py_str(&config.name));
    let _ = writeln!(w);
    let _ = writeln!(w, "# DOFs in pose order: (name, joint, axis 0/1/2 = rotation_euler X/Y/Z, lower, upper in radians).");
    let _ = writeln!(w, "# Driver variable q<d> reads DOF d.");
    let _ = writeln!(w, "DOFS = [");
    for (d, dof) in sk.dofs.iter().enumerate() {
        let _ = writeln!(
            w,
            "    ({}, {}, {}, {}, {}),  # q{d}",
            py_str(&sk.dof_name(d)),
            py_str(&sk.joints[dof.joint].name),
            dof.channel.axis(),
            py_f64(dof.lower),
            py_f64(dof.upper)
        );
    }
    let _ = writeln!(w, "]");
    let _ = writeln!(w);
    let _ = writeln!(
        w,
        "# Bones: the {j_count} primary joints, then the {} helpers. (name, parent bone or None,",
        rig.helpers.len()
    );
    let _ = writeln!(
        w,
        "# display length, rest matrix in the rig's space: W_j(0) for a joint, B_h for a helper)."
    );
    let _ = writeln!(w, "BONES = [");
    for (j, joint) in sk.joints.iter().enumerate() {
        let parent = joint.parent.map(|p| p.to_string()).unwrap_or_else(|| "None".into());
        let _ = writeln!(
            w,
            "    ({}, {parent}, {}, {}),",
            py_str(&joint.name),
            py_f64(lengths[j]),
            py_matrix(&rest[j])
        );
    }
    for (h, hb) in rig.helpers.iter().enumerate() {
        let _ = writeln!(
            w,
            "    ({}, {}, {}, {}),",
            py_str(&hb.name),
            hb.parent,
            py_f64(lengths[j_count + h]),
            py_matrix(&hb.rest)
        );
    }
    let _ = writeln!(w, "]");
    let _ = writeln!(w, "PRIMARY_COUNT = {j_count}");
    let _ = writeln!(w);
    let _ = writeln!(w, "# Per helper: the expressions of its channels dt_x, dt_y, dt_z, w_x, w_y, w_z (several parts");
    let _ = writeln!(
        w,
        "# are summed; none: 0) and of its bone's location in x, y, z = dt_x, dt_y, dt_z."
    );
    let _ = writeln!(w, "HELPERS = [");
    let empty = Controller::default();
    for (h, hb) in rig.helpers.iter().enumerate() {
        let ctl = rig.controllers.get(h).unwrap_or(&empty);
        let rest_local = rest[hb.parent].inverse() * hb.rest;
        let _ = writeln!(w, "    {{");
        let _ = writeln!(w, "        \"bone\": {},", py_str(&hb.name));
        let _ = writeln!(w, "        \"channels\": [");
        for c in 0..6 {
            let parts: Vec<String> =
                channel_expressions(ctl, c, dg).iter().map(|e| format!("\"{e}\"")).collect();
            let _ = writeln!(w, "            [{}],  # {}", parts.join(", "), CHANNEL_PROPERTIES[c]);
        }
        let _ = writeln!(w, "        ],");
        let loc: Vec<String> =
            location_expressions(&rest_local, dg).iter().map(|e| format!("\"{e}\"")).collect();
        let _ = writeln!(w, "        \"location\": [{}],", loc.join(", "));
        if ctl.scales() {
            let parts: Vec<String> =
                log_scale_expressions(ctl, dg).iter().map(|e| format!("\"{e}\"")).collect();
            let _ = writeln!(
                w,
                "        \"log_scale\": [{}],  # {LOG_SCALE_PROPERTY}",
                parts.join(", ")
            );
        }
        let _ = writeln!(w, "    }},");
    }
    let _ = writeln!(w, "]");
    let _ = writeln!(w);
    // The mesh and the weights, in Blender's precision (f32 values, u32 indices).
    let positions: Vec<u8> = rig
        .bind
        .positions
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .flat_map(|x| (x as f32).to_le_bytes())
        .collect();
    let triangles: Vec<u8> =
        rig.bind.triangles.iter().flatten().flat_map(|i| i.to_le_bytes()).collect();
    let bones: Vec<u8> = rig.weights.bones.iter().flat_map(|b| b.to_le_bytes()).collect();
    let weights: Vec<u8> =
        rig.weights.weights.iter().flat_map(|x| (*x as f32).to_le_bytes()).collect();
    let _ = writeln!(
        w,
        "# The bind mesh: {} vertices (in the rig's order), {} triangles; weights: {} slots per",
        rig.bind.vertex_count(),
        rig.bind.triangles.len(),
        rig.weights.influences
    );
    let _ = writeln!(w, "# vertex (bone index into BONES, weight). Base64 of little-endian f32 (\"f\") or u32 (\"I\").");
    let _ = writeln!(w, "VERTEX_COUNT = {}", rig.bind.vertex_count());
    let _ = writeln!(w, "INFLUENCES = {}", rig.weights.influences);
    for (name, bytes) in [
        ("POSITIONS", &positions),
        ("TRIANGLES", &triangles),
        ("WEIGHT_BONES", &bones),
        ("WEIGHTS", &weights),
    ] {
        let _ = writeln!(w, "{name} = \"\"\"\n{}\n\"\"\"", base64(bytes));
    }
    w.push_str(PY_BODY);
    if let Some(text) = &warning {
        let _ = writeln!(w, "\nprint(\"helperbones: warning: \" + {})", py_str(text));
    }
    Ok(s)
}

/// The script's code after its data.
const PY_BODY: &str = r#"
EXPRESSION_LIMIT = 255
CHANNELS = ("dt_x", "dt_y", "dt_z", "w_x", "w_y", "w_z")
LOG_SCALE = "ls"
# The glTF importer's Y-up to Z-up turn: rotation X +90 degrees.
Y_UP_TO_Z_UP = Matrix(((1, 0, 0, 0), (0, 0, -1, 0), (0, 1, 0, 0), (0, 0, 0, 1)))


def _blob(text, kind):
    raw = base64.b64decode(text)
    return struct.unpack("<%d%s" % (len(raw) // 4, kind), raw)


def _bone_path(bone):
    return 'pose.bones["%s"]' % bpy.utils.escape_identifier(bone)


def _channel_drivers(arm, pb, path, channel, parts):
    """The custom property channel of pb driven by its polynomial's parts (one driver, or one
    per part and a Sum driver); returns the number of drivers made."""
    pb[channel] = 0.0
    if len(parts) == 1:
        _driver(arm, pb, '["%s"]' % channel, None, _dof_variables(parts[0]), parts[0])
        return 1
    if len(parts) > 1:
        sums = []
        for k, part in enumerate(parts):
            prop = "%s.%d" % (channel, k)
            pb[prop] = 0.0
            _driver(arm, pb, '["%s"]' % prop, None, _dof_variables(part), part)
            sums.append(("p%d" % k, '%s["%s"]' % (path, prop)))
        _driver(arm, pb, '["%s"]' % channel, None, sums, None)
        return len(parts) + 1
    return 0


def _driver(arm, owner, path, index, variables, expression):
    """A driver on owner.path[index] (index None: the whole property): a scripted simple
    expression, or the sum of the variables when expression is None. variables: (name,
    data path on arm)."""
    curve = owner.driver_add(path) if index is None else owner.driver_add(path, index)
    for m in list(curve.modifiers):
        curve.modifiers.remove(m)
    driver = curve.driver
    driver.type = "SUM" if expression is None else "SCRIPTED"
    for name, data_path in variables:
        v = driver.variables.new()
        v.name = name
        v.type = "SINGLE_PROP"
        v.targets[0].id_type = "OBJECT"
        v.targets[0].id = arm
        v.targets[0].data_path = data_path
    if expression is not None:
        if len(expression) > EXPRESSION_LIMIT:
            raise ValueError("driver expression longer than %d characters" % EXPRESSION_LIMIT)
        driver.expression = expression
    return driver


def _dof_variables(expression):
    used = sorted({int(d) for d in re.findall(r"\bq(\d+)\b", expression)})
    return [
        ("q%d" % d, "%s.rotation_euler[%d]" % (_bone_path(DOFS[d][1]), DOFS[d][2])) for d in used
    ]


def build():
    """Builds the rig in the current scene; returns (armature object, mesh object)."""
    if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    collection = bpy.data.collections.new(NAME)
    bpy.context.scene.collection.children.link(collection)
    arm_data = bpy.data.armatures.new(NAME)
    arm = bpy.data.objects.new(NAME, arm_data)
    collection.objects.link(arm)
    arm.matrix_world = Y_UP_TO_Z_UP
    arm.show_in_front = True
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = arm
    arm.select_set(True)

    # Rest frames: each bone's matrix_local is the rig's frame (its Y axis the joint's Y).
    bpy.ops.object.mode_set(mode="EDIT")
    edit = []
    for name, parent, length, matrix in BONES:
        eb = arm_data.edit_bones.new(name)
        if eb.name != name:
            raise ValueError("bone %r was renamed %r by Blender" % (name, eb.name))
        eb.head = (0.0, 0.0, 0.0)
        eb.tail = (0.0, length, 0.0)
        eb.matrix = Matrix(matrix)
        eb.use_connect = False
        eb.use_deform = True
        if parent is not None:
            eb.parent = edit[parent]
        edit.append(eb)
    bpy.ops.object.mode_set(mode="OBJECT")
    rest_error = 0.0
    for name, _, _, matrix in BONES:
        got = arm_data.bones[name].matrix_local
        want = Matrix(matrix)
        rest_error = max(rest_error, max(abs(got[r][c] - want[r][c]) for r in range(3) for c in range(4)))

    # Primary joints: Euler XYZ (Maya's rotate order xyz), only the DOF axes free.
    for b, (name, _, _, _) in enumerate(BONES[:PRIMARY_COUNT]):
        pb = arm.pose.bones[name]
        pb.rotation_mode = "XYZ"
        axes = {dof[2] for dof in DOFS if dof[1] == name}
        pb.lock_location = (True, True, True)
        pb.lock_scale = (True, True, True)
        pb.lock_rotation = tuple(a not in axes for a in range(3))

    # Helpers: channel properties driven by the controller polynomials, bone channels by them.
    drivers = 0
    for helper in HELPERS:
        bone = helper["bone"]
        pb = arm.pose.bones[bone]
        pb.rotation_mode = "AXIS_ANGLE"
        path = _bone_path(bone)
        for channel, parts in zip(CHANNELS, helper["channels"]):
            drivers += _channel_drivers(arm, pb, path, channel, parts)
        dt = [(v, '%s["%s"]' % (path, c)) for v, c in zip("xyz", CHANNELS[:3])]
        w = [(v, '%s["%s"]' % (path, c)) for v, c in zip("xyz", CHANNELS[3:])]
        for i, expression in enumerate(helper["location"]):
            _driver(arm, pb, "location", i, dt, expression)
        _driver(arm, pb, "rotation_axis_angle", 0, w, "sqrt(x*x+y*y+z*z)")
        for i, v in enumerate("xyz"):
            _driver(arm, pb, "rotation_axis_angle", i + 1, w, v)
        drivers += 7
        if "log_scale" in helper:
            # A scaling helper: uniform bone scale exp(ls) (the pose basis is T R S).
            drivers += _channel_drivers(arm, pb, path, LOG_SCALE, helper["log_scale"])
            ls = [("x", '%s["%s"]' % (path, LOG_SCALE))]
            pb.lock_scale = (False, False, False)
            for i in range(3):
                _driver(arm, pb, "scale", i, ls, "exp(x)")
            drivers += 3

    # Bone colours: helpers red, primaries blue (Blender 4 bone colours, else 3.x bone groups).
    for b, (name, _, _, _) in enumerate(BONES):
        palette = "THEME04" if b < PRIMARY_COUNT else "THEME01"
        pb = arm.pose.bones[name]
        if hasattr(pb, "color"):
            pb.color.palette = palette
        elif hasattr(arm.pose, "bone_groups"):
            kind = "primary" if b < PRIMARY_COUNT else "helper"
            group = arm.pose.bone_groups.get(kind) or arm.pose.bone_groups.new(name=kind)
            group.color_set = palette
            pb.bone_group = group

    # The bind mesh, skinned by the armature (vertex groups, linear blend skinning).
    co = _blob(POSITIONS, "f")
    tri = _blob(TRIANGLES, "I")
    mesh = bpy.data.meshes.new(NAME + "_mesh")
    mesh.from_pydata(
        [co[3 * i : 3 * i + 3] for i in range(VERTEX_COUNT)],
        [],
        [tri[3 * t : 3 * t + 3] for t in range(len(tri) // 3)],
    )
    mesh.update()
    if len(mesh.vertices) != VERTEX_COUNT:
        raise ValueError("the mesh has %d vertices, not %d" % (len(mesh.vertices), VERTEX_COUNT))
    try:
        mesh.shade_smooth()
    except AttributeError:
        mesh.polygons.foreach_set("use_smooth", [True] * len(mesh.polygons))
    body = bpy.data.objects.new(NAME + "_mesh", mesh)
    collection.objects.link(body)
    body.parent = arm
    body.matrix_parent_inverse = Matrix.Identity(4)
    body.matrix_basis = Matrix.Identity(4)
    groups = [body.vertex_groups.new(name=name) for name, _, _, _ in BONES]
    slot_bones = _blob(WEIGHT_BONES, "I")
    slot_weights = _blob(WEIGHTS, "f")
    for s, (b, x) in enumerate(zip(slot_bones, slot_weights)):
        if x > 0.0:
            groups[b].add([s // INFLUENCES], x, "REPLACE")
    modifier = body.modifiers.new(name="helperbones", type="ARMATURE")
    modifier.object = arm
    modifier.use_vertex_groups = True
    modifier.use_bone_envelopes = False
    modifier.use_deform_preserve_volume = False

    info = {
        "tool": TOOL,
        "dofs": [
            {"name": d[0], "joint": d[1], "axis": d[2], "lower": d[3], "upper": d[4]} for d in DOFS
        ],
        "helpers": [h["bone"] for h in HELPERS],
        "mesh": body.name,
        "drivers": drivers,
        "rest_frame_error": rest_error,
    }
    arm["helperbones"] = json.dumps(info)
    bpy.context.view_layer.update()
    print(
        "%s: built %s: %d joints + %d helpers, %d vertices, %d drivers (simple expressions); "
        "rest frames within %.1e" % (TOOL, arm.name, PRIMARY_COUNT, len(HELPERS), VERTEX_COUNT, drivers, rest_error)
    )
    return arm, body


if __name__ == "__main__":
    build()
"#;

/// Writes the Blender script of `rig` to `path` (atomically).
pub fn write_blender(path: &Path, rig: &Rig, config: &BlenderConfig) -> Result<(), FormatError> {
    let text = blender_script(rig, config).map_err(|e| script_error(path, e))?;
    crate::io::atomic::write_atomic(path, text.as_bytes())
}

/// A [`BlenderError`] as a [`FormatError`] naming `path`.
pub fn script_error(path: &Path, e: BlenderError) -> FormatError {
    match e {
        BlenderError::Model(m) => FormatError::model(path, m),
        other => FormatError::field(path, "rig", other.to_string()),
    }
}

/// Drivers the script creates for `rig`: per helper, one per channel part, one Sum per
/// channel of several parts, 3 location and 4 rotation drivers; a scaling helper also the parts
/// of its log-scale channel (and a Sum if several) and 3 scale drivers.
pub fn driver_count(rig: &Rig, config: &BlenderConfig) -> usize {
    let empty = Controller::default();
    (0..rig.helpers.len())
        .map(|h| {
            let ctl = rig.controllers.get(h).unwrap_or(&empty);
            let parts = |n: usize| match n {
                0 => 0,
                1 => 1,
                n => n + 1,
            };
            let scale = if ctl.scales() {
                3 + parts(log_scale_expressions(ctl, config.digits).len())
            } else {
                0
            };
            7 + scale
                + (0..6)
                    .map(|c| parts(channel_expressions(ctl, c, config.digits).len()))
                    .sum::<usize>()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::HelperBone;

    /// The value of an expression of [`channel_expressions`] (a sum of `number*q<d>*...`).
    fn eval(expr: &str, pose: &[f64]) -> f64 {
        let b = expr.as_bytes();
        let mut starts = vec![0];
        for i in 1..b.len() {
            if (b[i] == b'+' || b[i] == b'-') && b[i - 1] != b'e' {
                starts.push(i);
            }
        }
        starts.push(b.len());
        let mut sum = 0.0;
        for k in 0..starts.len() - 1 {
            let term = expr[starts[k]..starts[k + 1]].trim_start_matches('+');
            let mut f = term.split('*');
            let mut v: f64 = f.next().unwrap().parse().unwrap();
            for q in f {
                v *= pose[q.strip_prefix('q').unwrap().parse::<usize>().unwrap()];
            }
            sum += v;
        }
        sum
    }

    fn big_controller(d: u16) -> Controller {
        let mut terms = vec![PolyTerm::Constant];
        for a in 0..d {
            terms.push(PolyTerm::Linear { d: a });
            terms.push(PolyTerm::Square { d: a });
            for b in a + 1..d {
                terms.push(PolyTerm::Cross { a, b });
            }
        }
        let coefficients = (0..terms.len())
            .map(|t| {
                let x = (t as f64 * 0.37).sin() * 10f64.powi(t as i32 % 7 - 4);
                [x, -x, 0.0, 1.234567891 * x, if t % 2 == 0 { x } else { 0.0 }, -0.5]
            })
            .collect();
        Controller { terms, coefficients, log_scale: Vec::new() }
    }

    fn small_rig() -> Rig {
        let skeleton = crate::testing::leg();
        let bind = crate::testing::capped_cylinder(3, 4, 0.1, 2.0);
        let n = bind.vertex_count();
        let rig = Rig {
            skeleton,
            bind,
            helpers: vec![HelperBone {
                name: "helper1".into(),
                parent: 1,
                rest: Isometry3::translation(0.0, 1.0, 0.1),
            }],
            weights: crate::model::SparseWeights {
                influences: 1,
                bones: vec![1; n],
                weights: vec![1.0; n],
            },
            controllers: vec![big_controller(3)],
            dynamics: Vec::new(),
        };
        rig.validate().unwrap();
        rig
    }

    #[test]
    fn long_polynomials_split_into_parts_that_sum_to_the_channel() {
        let ctl = big_controller(8);
        let pose: Vec<f64> = (0..8).map(|d| 0.3 * d as f64 - 1.1).collect();
        let want = ctl.channels(&pose);
        let mut split = false;
        for c in 0..6 {
            let parts = channel_expressions(&ctl, c, 17);
            if c == 2 {
                assert!(parts.is_empty(), "a zero channel has no expression");
                continue;
            }
            split |= parts.len() > 1;
            for p in &parts {
                assert!(p.len() <= EXPRESSION_LIMIT, "{} characters: {p}", p.len());
                assert!(p.chars().all(|ch| ch.is_ascii_digit() || "+-*.eq".contains(ch)), "{p}");
            }
            let got: f64 = parts.iter().map(|p| eval(p, &pose)).sum();
            assert!(
                (got - want[c]).abs() <= 1e-12 * (1.0 + want[c].abs()),
                "{c}: {got} vs {}",
                want[c]
            );
        }
        assert!(split, "45 terms must need several parts");
        // 9 digits: within 5e-9 relative per term.
        let parts = channel_expressions(&ctl, 3, 9);
        let got: f64 = parts.iter().map(|p| eval(p, &pose)).sum();
        let bound: f64 = ctl
            .terms
            .iter()
            .zip(&ctl.coefficients)
            .map(|(t, k)| (k[3] * t.value(&pose)).abs())
            .sum();
        assert!((got - want[3]).abs() <= 1e-8 * bound, "{got} vs {}", want[3]);
    }

    #[test]
    fn base64_matches_rfc_4648() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        let long = base64(&[255u8; 60]);
        assert_eq!(long.lines().map(str::len).collect::<Vec<_>>(), vec![76, 4]);
        assert!(long.starts_with("////"));
    }

    #[test]
    fn bad_names_and_config_are_errors_naming_them() {
        let mut rig = small_rig();
        let cfg = BlenderConfig::default();
        assert!(blender_script(&rig, &cfg).is_ok());
        rig.helpers[0].name = "x".repeat(64);
        let e = blender_script(&rig, &cfg).unwrap_err().to_string();
        assert!(e.contains("helper 0") && e.contains("64 bytes"), "{e}");
        rig.helpers[0].name = rig.skeleton.joints[0].name.clone();
        let e = blender_script(&rig, &cfg).unwrap_err().to_string();
        assert!(e.contains("already used"), "{e}");
        rig.helpers[0].name = "h".into();
        rig.skeleton.joints[1].name = "a\nb".into();
        let e = blender_script(&rig, &cfg).unwrap_err().to_string();
        assert!(e.contains("joint 1") && e.contains("control character"), "{e}");
        rig.skeleton.joints[1].name = "knee".into();
        let e = blender_script(&rig, &BlenderConfig { digits: 0, ..cfg.clone() }).unwrap_err();
        assert!(e.to_string().contains("config.digits"), "{e}");
        let e = blender_script(&rig, &BlenderConfig { name: String::new(), ..cfg }).unwrap_err();
        assert!(e.to_string().contains("config.name"), "{e}");
    }
}
