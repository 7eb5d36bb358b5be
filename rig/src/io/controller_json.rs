//! The controller sidecar: a versioned, self-describing JSON file (and the same object in the
//! exported glTF's `skin.extras.helperbones`) that carries the helper controllers.
//!
//! # Schema `helperbones.controllers`, version 1
//!
//! ```json
//! {
//!   "schema": "helperbones.controllers",
//!   "version": 1,
//!   "tool_version": "0.1.0",
//!   "units": { "length": "metre", "angle": "radian" },
//!   "axes": { "up": "+Y", "handedness": "right", "matrices": "column vectors, p' = M p" },
//!   "joint_transform": "L_j(theta) = T(t_j) * O_j * Rz(theta_z) * Ry(theta_y) * Rx(theta_x)",
//!   "helper_transform": "L_h(theta) = T(t_h + dt) * R_h * exp([w]_x)",
//!   "rotation": "rotation vector w = axis * angle (radians), applied after the rest rotation R_h",
//!   "channels": ["dtx", "dty", "dtz", "wx", "wy", "wz"],
//!   "dofs": [ { "index": 0, "name": "hip.rotateX", "joint": "hip", "channel": "rotateX",
//!               "unit": "radian", "lower": -1.0, "upper": 1.0 } ],
//!   "helpers": [ {
//!       "index": 0, "bone": 3, "name": "helper1", "parent": "hip",
//!       "rest_local": { "translation": [0.1, -0.5, 0.0], "rotation_xyzw": [0, 0, 0, 1] },
//!       "terms": [ { "monomial": "hip.rotateX", "kind": "linear", "dofs": [0],
//!                    "coefficients": [0.0123, 0, 0, 0, 0, 0.5] } ]
//!   } ]
//! }
//! ```
//!
//! - `dofs`: the primary DOFs `d` in the order of pose vectors; values are radians; `lower` and
//!   `upper` are the limits (radians).
//! - `helpers[h]`: helper `h` is skinning bone `bone = J + h`; `parent` is the primary joint whose
//!   space the helper lives in; `rest_local` is `L_h(0) = T(t_h) R_h` in that space (metres, a
//!   unit quaternion `[x, y, z, w]`).
//! - `terms`: the sparse polynomial. A term's `kind` is `constant` (`dofs` = `[]`, value 1),
//!   `linear` (`[d]`, `theta_d`), `square` (`[d]`, `theta_d^2`) or `cross` (`[a, b]` with `a < b`,
//!   `theta_a * theta_b`); `monomial` is the same term written with DOF names (`hip.rotateX *
//!   knee.rotateX`, `knee.rotateX^2`, `1`) and must agree with `dofs`. `coefficients` are the six
//!   channels `[dtx, dty, dtz, wx, wy, wz]` (metres and radians per radian^n): channel
//!   `c(theta) = sum_terms coefficient * monomial(theta)`.
//!
//! # Version 2: scaling helpers
//!
//! A rig with a scaling helper (fitted with `helper_transform = "similarity"`) is written as
//! version 2, and only such a rig (a rigid rig's document is version 1, byte for byte as
//! before): `channels` gains `"ls"`, `helper_transform` reads
//! `L_h(theta) = T(t_h + dt) * R_h * exp([w]_x) * S(exp(ls))` (one uniform scale about the
//! helper's joint) and each term of a scaling helper carries `"log_scale"`, its coefficient of
//! the log-scale channel `ls` (per radian^n; `s = exp(ls)`). A term without it has 0.
//!
//! # Version 3: dynamic helpers
//!
//! A rig with dynamic controllers ([`crate::dynamic`], Mukai & Kuriyama 2016) is written as
//! version 3, and only such a rig (a rig without them keeps its version 1 or 2 document byte for
//! byte). Everything of versions 1 and 2 stays: `channels` is the six channels, plus `"ls"` when
//! the rig has a scaling helper (only then may a term carry `log_scale`). Two keys are added:
//!
//! ```json
//! "dynamic_model": "x[t+1] = A x[t] + B u[t]; y[t] = C x[t] + D u[t]; c_h(t) = poly_h(theta[t]) + sum_{o: helper_o = h} y_o[t] e_{channel_o}",
//! "dynamics": [ {
//!     "index": 0, "dt": 0.0333333, "input": "pose_velocity",
//!     "input_vector": "u = [theta[t], (theta[t] - theta[t-1]) / dt]; first frame: theta[-1] = theta[0], x[0] = 0",
//!     "states": 2, "inputs": 4,
//!     "outputs": [ { "helper": 0, "channel": "dtx" }, { "helper": 0, "channel": "wz" } ],
//!     "a": [0.5, 0.1, 0.0, 0.4], "b": [ ... n*m ... ], "c": [ ... p*n ... ], "d": [ ... p*m ... ]
//! } ]
//! ```
//!
//! - `dynamics[g]`: one discrete-time linear state-space model, one step per frame `dt` seconds
//!   apart. `states` is `n` (the model's rank), `inputs` is `m` (`2 D` for `input =
//!   "pose_velocity"`, `u = [theta, dtheta/dt]`; `D` for `"velocity"`, `u = dtheta/dt`), the
//!   outputs are `p = outputs.len()`; `a`, `b`, `c`, `d` are `A (n, n)`, `B (n, m)`, `C (p, n)`,
//!   `D (p, m)`, row-major. Output `o` is added to channel `channel` (a name of [`CHANNELS`]) of
//!   helper `helper`, after the static polynomial. Per frame `t`: `u[t]` from the pose and the
//!   previous frame's pose, `y = C x + D u` (added to the channels), then `x <- A x + B u`; a
//!   clip starts at rest (`x = 0`, velocity 0). Every `A` has spectral radius below 1 (readers
//!   check it, as [`Rig::validate`] does).
//!
//! Readers reject unknown keys, other schema names, versions above [`SCHEMA_VERSION`], DOF or
//! helper tables that do not match the rig, and non-finite numbers, naming the element.
use crate::dynamic::{ChannelRef, DynamicController, DynamicInput};
use crate::error::FormatError;
use crate::model::{Controller, PolyTerm, Rig};
use crate::skeleton::Skeleton;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The schema name in `"schema"`.
pub const SCHEMA_NAME: &str = "helperbones.controllers";
/// The highest version this build reads (and writes, for a rig with dynamic controllers; a rig
/// without them is version 2 with scaling helpers, else version 1).
pub const SCHEMA_VERSION: u32 = 3;
/// `dynamic_model` of version 3.
pub const DYNAMIC_MODEL: &str = "x[t+1] = A x[t] + B u[t]; y[t] = C x[t] + D u[t]; c_h(t) = poly_h(theta[t]) + sum_{o: helper_o = h} y_o[t] e_{channel_o}";
/// Channel names, in coefficient order.
pub const CHANNELS: [&str; 6] = ["dtx", "dty", "dtz", "wx", "wy", "wz"];
/// The log-scale channel of version 2, after [`CHANNELS`].
pub const LOG_SCALE_CHANNEL: &str = "ls";
/// `helper_transform` of version 1.
const HELPER_TRANSFORM: &str = "L_h(theta) = T(t_h + dt) * R_h * exp([w]_x)";
/// `helper_transform` of version 2.
const HELPER_TRANSFORM_SCALED: &str = "L_h(theta) = T(t_h + dt) * R_h * exp([w]_x) * S(exp(ls))";

/// The whole sidecar document (see the module doc).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerDoc {
    pub schema: String,
    pub version: u32,
    pub tool_version: String,
    pub units: Units,
    pub axes: Axes,
    pub joint_transform: String,
    pub helper_transform: String,
    pub rotation: String,
    pub channels: Vec<String>,
    pub dofs: Vec<DofDoc>,
    pub helpers: Vec<HelperDoc>,
    /// [`DYNAMIC_MODEL`] (version 3 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamic_model: Option<String>,
    /// The dynamic controllers (version 3 only; absent for a rig without them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dynamics: Vec<DynamicDoc>,
}

/// One entry of `"dynamics"` (version 3): a state-space model, matrices row-major.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicDoc {
    pub index: usize,
    /// Seconds between frames (one model step per frame).
    pub dt: f64,
    /// `"pose_velocity"` or `"velocity"`.
    pub input: DynamicInput,
    /// The input vector in words (informative; must match `input`).
    pub input_vector: String,
    /// `n`, the state dimension (the model's rank).
    pub states: usize,
    /// `m`, the input width.
    pub inputs: usize,
    /// Where each output goes, shape `(p,)`.
    pub outputs: Vec<OutputDoc>,
    /// `A`, shape `(n, n)`.
    pub a: Vec<f64>,
    /// `B`, shape `(n, m)`.
    pub b: Vec<f64>,
    /// `C`, shape `(p, n)`.
    pub c: Vec<f64>,
    /// `D`, shape `(p, m)`.
    pub d: Vec<f64>,
}

/// One output of a dynamic controller: the helper and the channel name it is added to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputDoc {
    pub helper: usize,
    pub channel: String,
}

/// `input_vector` of an input kind.
pub fn input_vector(input: DynamicInput) -> &'static str {
    match input {
        DynamicInput::PoseVelocity => {
            "u = [theta[t], (theta[t] - theta[t-1]) / dt]; first frame: theta[-1] = theta[0], x[0] = 0"
        }
        DynamicInput::Velocity => {
            "u = (theta[t] - theta[t-1]) / dt; first frame: theta[-1] = theta[0], x[0] = 0"
        }
        DynamicInput::BoneVelocity => {
            "u = [omega_j, v_j] for every joint j with a DOF (joint order): omega_j = log(R_j[t-1]^-1 R_j[t]) / dt, v_j = R_j[t]^-1 (p_j[t] - p_j[t-1]) / dt, W_j = (R_j, p_j) world transforms; first frame: W_j[-1] = W_j[0], x[0] = 0"
        }
        DynamicInput::PoseVelocityAcceleration => {
            "u = [theta[t], (theta[t] - theta[t-1]) / dt, (theta[t] - 2 theta[t-1] + theta[t-2]) / dt^2]; first frame: theta[-2] = theta[-1] = theta[0], x[0] = 0"
        }
        DynamicInput::Pose2Velocity => {
            "u = [theta[t], (theta[t] - theta[t-1]) / dt, theta_a[t] theta_b[t] for a <= b (a-major)]; first frame: theta[-1] = theta[0], x[0] = 0"
        }
        DynamicInput::PoseBoneVelocity => {
            "u = [theta[t], omega_j, v_j] for every joint j with a DOF (joint order): omega_j = log(R_j[t-1]^-1 R_j[t]) / dt, v_j = R_j[t]^-1 (p_j[t] - p_j[t-1]) / dt, W_j = (R_j, p_j) world transforms; first frame: W_j[-1] = W_j[0], x[0] = 0"
        }
    }
}

/// The `"dynamics"` entries of `rig`.
pub fn dynamics_doc(rig: &Rig) -> Vec<DynamicDoc> {
    rig.dynamics
        .iter()
        .enumerate()
        .map(|(g, c)| DynamicDoc {
            index: g,
            dt: c.dt,
            input: c.input,
            input_vector: input_vector(c.input).into(),
            states: c.states,
            inputs: c.input_width(&rig.skeleton),
            outputs: c
                .outputs
                .iter()
                .map(|r| OutputDoc {
                    helper: r.helper as usize,
                    channel: CHANNELS
                        .get(r.channel as usize)
                        .map_or_else(|| format!("channel{}", r.channel), |c| c.to_string()),
                })
                .collect(),
            a: c.a.clone(),
            b: c.b.clone(),
            c: c.c.clone(),
            d: c.d.clone(),
        })
        .collect()
}

/// `"units"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Units {
    pub length: String,
    pub angle: String,
}

/// `"axes"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axes {
    pub up: String,
    pub handedness: String,
    pub matrices: String,
}

/// One entry of `"dofs"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DofDoc {
    pub index: usize,
    pub name: String,
    pub joint: String,
    pub channel: String,
    pub unit: String,
    pub lower: f64,
    pub upper: f64,
}

/// `"rest_local"` of a helper.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RestLocal {
    pub translation: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

/// One entry of `"helpers"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HelperDoc {
    pub index: usize,
    pub bone: usize,
    pub name: String,
    pub parent: String,
    pub rest_local: RestLocal,
    pub terms: Vec<TermDoc>,
}

/// One term of a helper's polynomial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TermDoc {
    pub monomial: String,
    pub kind: String,
    pub dofs: Vec<u16>,
    pub coefficients: [f64; 6],
    /// The log-scale channel's coefficient (version 2, scaling helpers only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_scale: Option<f64>,
}

/// `(kind, dofs)` of a term.
pub fn term_parts(t: PolyTerm) -> (&'static str, Vec<u16>) {
    match t {
        PolyTerm::Constant => ("constant", vec![]),
        PolyTerm::Linear { d } => ("linear", vec![d]),
        PolyTerm::Square { d } => ("square", vec![d]),
        PolyTerm::Cross { a, b } => ("cross", vec![a, b]),
    }
}

/// The term written with DOF names: `1`, `hip.rotateX`, `hip.rotateX^2`, `hip.rotateX * knee.rotateX`.
pub fn monomial_name(t: PolyTerm, dof_names: &[String]) -> String {
    let n = |d: u16| dof_names.get(d as usize).cloned().unwrap_or_else(|| format!("dof{d}"));
    match t {
        PolyTerm::Constant => "1".into(),
        PolyTerm::Linear { d } => n(d),
        PolyTerm::Square { d } => format!("{}^2", n(d)),
        PolyTerm::Cross { a, b } => format!("{} * {}", n(a), n(b)),
    }
}

/// Builds the document of `rig` (its controllers; helpers without a controller get no terms).
pub fn controller_doc(rig: &Rig) -> ControllerDoc {
    let sk = &rig.skeleton;
    let names = sk.dof_names();
    let rest = sk.rest_world_transforms();
    let j_count = sk.joint_count();
    let dofs = sk
        .dofs
        .iter()
        .enumerate()
        .map(|(d, dof)| DofDoc {
            index: d,
            name: names[d].clone(),
            joint: sk.joints[dof.joint].name.clone(),
            channel: dof.channel.maya_name().into(),
            unit: "radian".into(),
            lower: dof.lower,
            upper: dof.upper,
        })
        .collect();
    let helpers = rig
        .helpers
        .iter()
        .enumerate()
        .map(|(h, hb)| {
            let local = rest[hb.parent].inverse() * hb.rest;
            let q = local.rotation;
            let terms = rig
                .controllers
                .get(h)
                .map(|c| {
                    c.terms
                        .iter()
                        .zip(&c.coefficients)
                        .enumerate()
                        .map(|(i, (&t, &coefficients))| {
                            let (kind, dofs) = term_parts(t);
                            TermDoc {
                                monomial: monomial_name(t, &names),
                                kind: kind.into(),
                                dofs,
                                coefficients,
                                log_scale: c.log_scale.get(i).copied(),
                            }
                        })
                        .collect()
                })
                .unwrap_or_default();
            HelperDoc {
                index: h,
                bone: j_count + h,
                name: hb.name.clone(),
                parent: sk.joints[hb.parent].name.clone(),
                rest_local: RestLocal {
                    translation: local.translation.vector.into(),
                    rotation_xyzw: [q.i, q.j, q.k, q.w],
                },
                terms,
            }
        })
        .collect();
    let scaled = rig.has_scaling_helpers();
    let mut channels: Vec<String> = CHANNELS.iter().map(|s| s.to_string()).collect();
    if scaled {
        channels.push(LOG_SCALE_CHANNEL.into());
    }
    let dynamic = !rig.dynamics.is_empty();
    ControllerDoc {
        schema: SCHEMA_NAME.into(),
        version: if dynamic {
            3
        } else if scaled {
            2
        } else {
            1
        },
        tool_version: crate::TOOL_VERSION.into(),
        units: Units { length: "metre".into(), angle: "radian".into() },
        axes: Axes {
            up: "+Y".into(),
            handedness: "right".into(),
            matrices: "column vectors, p' = M p".into(),
        },
        joint_transform: "L_j(theta) = T(t_j) * O_j * Rz(theta_z) * Ry(theta_y) * Rx(theta_x)"
            .into(),
        helper_transform: if scaled { HELPER_TRANSFORM_SCALED } else { HELPER_TRANSFORM }.into(),
        rotation: "rotation vector w = axis * angle (radians), applied after the rest rotation R_h"
            .into(),
        channels,
        dofs,
        helpers,
        dynamic_model: dynamic.then(|| DYNAMIC_MODEL.into()),
        dynamics: dynamics_doc(rig),
    }
}

/// What the controllers of a document are, checked against nothing but themselves.
#[derive(Clone, Debug, PartialEq)]
pub struct ParsedControllers {
    /// DOF names in pose order, shape `(D,)`.
    pub dof_names: Vec<String>,
    /// Helper names, shape `(H,)`.
    pub helper_names: Vec<String>,
    /// Parent joint name per helper, shape `(H,)`.
    pub helper_parents: Vec<String>,
    /// One controller per helper, shape `(H,)`.
    pub controllers: Vec<Controller>,
    /// The dynamic controllers (version 3), checked (shapes, channels, stability).
    pub dynamics: Vec<DynamicController>,
}

/// Checks a document and returns its controllers. `path` only names the source in errors.
pub fn parse_doc(doc: &ControllerDoc, path: &Path) -> Result<ParsedControllers, FormatError> {
    let bad = |field: String, msg: String| FormatError::field(path, field, msg);
    if doc.schema != SCHEMA_NAME {
        return Err(bad(
            "schema".into(),
            format!("expected {SCHEMA_NAME:?}, found {:?}", doc.schema),
        ));
    }
    if doc.version == 0 || doc.version > SCHEMA_VERSION {
        return Err(bad(
            "version".into(),
            format!(
                "version {} is not supported (this build reads 1..={SCHEMA_VERSION})",
                doc.version
            ),
        ));
    }
    let mut want: Vec<&str> = CHANNELS.to_vec();
    // Version 2 always has the log-scale channel; version 3 has it when the rig scales.
    let scaled = doc.version == 2
        || (doc.version >= 3 && doc.channels.last().map(String::as_str) == Some(LOG_SCALE_CHANNEL));
    if scaled {
        want.push(LOG_SCALE_CHANNEL);
    }
    if doc.channels != want {
        return Err(bad(
            "channels".into(),
            format!("expected {want:?} (version {}), found {:?}", doc.version, doc.channels),
        ));
    }
    if doc.units.length != "metre" || doc.units.angle != "radian" {
        return Err(bad("units".into(), "only metre and radian are defined in version 1".into()));
    }
    let mut dof_names = Vec::with_capacity(doc.dofs.len());
    for (d, dof) in doc.dofs.iter().enumerate() {
        if dof.index != d {
            return Err(bad(
                format!("dofs[{d}].index"),
                format!("expected {d}, found {}", dof.index),
            ));
        }
        if dof.name != format!("{}.{}", dof.joint, dof.channel) {
            return Err(bad(
                format!("dofs[{d}].name"),
                format!("{:?} is not joint.channel ({}.{})", dof.name, dof.joint, dof.channel),
            ));
        }
        if !(dof.lower.is_finite() && dof.upper.is_finite() && dof.lower <= dof.upper) {
            return Err(bad(
                format!("dofs[{d}]"),
                format!("bad limits [{}, {}]", dof.lower, dof.upper),
            ));
        }
        dof_names.push(dof.name.clone());
    }
    let dcount = dof_names.len();
    let mut moving: Vec<&str> = doc.dofs.iter().map(|d| d.joint.as_str()).collect();
    moving.sort_unstable();
    moving.dedup();
    let mut controllers = Vec::with_capacity(doc.helpers.len());
    let mut helper_names = Vec::with_capacity(doc.helpers.len());
    let mut helper_parents = Vec::with_capacity(doc.helpers.len());
    for (h, hd) in doc.helpers.iter().enumerate() {
        if hd.index != h {
            return Err(bad(
                format!("helpers[{h}].index"),
                format!("expected {h}, found {}", hd.index),
            ));
        }
        let rl = &hd.rest_local;
        if rl.translation.iter().chain(&rl.rotation_xyzw).any(|x| !x.is_finite()) {
            return Err(bad(format!("helpers[{h}].rest_local"), "not finite".into()));
        }
        let mut c = Controller::default();
        for (t, td) in hd.terms.iter().enumerate() {
            let field = format!("helpers[{h}].terms[{t}]");
            let in_range = td.dofs.iter().all(|&d| (d as usize) < dcount);
            if !in_range {
                return Err(bad(
                    format!("{field}.dofs"),
                    format!("{:?} names a DOF out of range ({dcount} DOFs)", td.dofs),
                ));
            }
            let term = match (td.kind.as_str(), td.dofs.as_slice()) {
                ("constant", []) => PolyTerm::Constant,
                ("linear", &[d]) => PolyTerm::Linear { d },
                ("square", &[d]) => PolyTerm::Square { d },
                ("cross", &[a, b]) if a < b => PolyTerm::Cross { a, b },
                _ => {
                    return Err(bad(
                        format!("{field}.kind"),
                        format!("kind {:?} with dofs {:?} is not a term (constant [], linear [d], square [d], cross [a<b])", td.kind, td.dofs),
                    ))
                }
            };
            let m = monomial_name(term, &dof_names);
            if td.monomial != m {
                return Err(bad(
                    format!("{field}.monomial"),
                    format!("{:?} does not match dofs {:?} ({m:?})", td.monomial, td.dofs),
                ));
            }
            if let Some(a) = td.coefficients.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("{field}.coefficients[{a}]"), "not finite".into()));
            }
            if c.terms.contains(&term) {
                return Err(bad(field, format!("term {m:?} appears twice")));
            }
            if let Some(x) = td.log_scale {
                if !scaled {
                    return Err(bad(
                        format!("{field}.log_scale"),
                        "a log-scale coefficient needs version 2 (or version 3 with the \"ls\" channel)".into(),
                    ));
                }
                if !x.is_finite() {
                    return Err(bad(format!("{field}.log_scale"), "not finite".into()));
                }
            }
            c.terms.push(term);
            c.coefficients.push(td.coefficients);
        }
        if hd.terms.iter().any(|t| t.log_scale.is_some()) {
            c.log_scale = hd.terms.iter().map(|t| t.log_scale.unwrap_or(0.0)).collect();
        }
        controllers.push(c);
        helper_names.push(hd.name.clone());
        helper_parents.push(hd.parent.clone());
    }
    let dynamics = parse_dynamics(doc, dcount, moving.len(), path)?;
    Ok(ParsedControllers { dof_names, helper_names, helper_parents, controllers, dynamics })
}

/// The dynamic controllers of a document (version 3), checked against its `dcount` DOFs and its
/// helpers: `dynamic_model`, indices, `inputs` against `input`, channel names, helper indices,
/// matrix sizes, finiteness and stability ([`DynamicController::validate`]).
fn parse_dynamics(
    doc: &ControllerDoc,
    dcount: usize,
    moving: usize,
    path: &Path,
) -> Result<Vec<DynamicController>, FormatError> {
    let bad = |field: String, msg: String| FormatError::field(path, field, msg);
    if doc.version < 3 {
        if !doc.dynamics.is_empty() || doc.dynamic_model.is_some() {
            return Err(bad(
                "dynamics".into(),
                format!("dynamic controllers need version 3, found version {}", doc.version),
            ));
        }
        return Ok(Vec::new());
    }
    if doc.dynamic_model.as_deref() != Some(DYNAMIC_MODEL) {
        return Err(bad(
            "dynamic_model".into(),
            format!("expected {DYNAMIC_MODEL:?}, found {:?}", doc.dynamic_model),
        ));
    }
    let helpers = doc.helpers.len();
    let mut out = Vec::with_capacity(doc.dynamics.len());
    for (g, dd) in doc.dynamics.iter().enumerate() {
        let field = format!("dynamics[{g}]");
        if dd.index != g {
            return Err(bad(format!("{field}.index"), format!("expected {g}, found {}", dd.index)));
        }
        if dd.input_vector != input_vector(dd.input) {
            return Err(bad(
                format!("{field}.input_vector"),
                format!("{:?} does not describe input {:?}", dd.input_vector, dd.input),
            ));
        }
        let m = dd.input.width_from_counts(dcount, moving);
        if dd.inputs != m {
            return Err(bad(
                format!("{field}.inputs"),
                format!(
                    "{} inputs, but {:?} over {dcount} DOFs of {moving} joints has {m}",
                    dd.inputs, dd.input
                ),
            ));
        }
        let mut outputs = Vec::with_capacity(dd.outputs.len());
        for (o, od) in dd.outputs.iter().enumerate() {
            let Some(channel) = CHANNELS.iter().position(|c| *c == od.channel) else {
                return Err(bad(
                    format!("{field}.outputs[{o}].channel"),
                    format!("{:?} is not one of {CHANNELS:?}", od.channel),
                ));
            };
            if od.helper >= helpers {
                return Err(bad(
                    format!("{field}.outputs[{o}].helper"),
                    format!("helper {} out of range ({helpers} helpers)", od.helper),
                ));
            }
            outputs.push(ChannelRef { helper: od.helper as u32, channel: channel as u8 });
        }
        let c = DynamicController {
            dt: dd.dt,
            input: dd.input,
            outputs,
            states: dd.states,
            a: dd.a.clone(),
            b: dd.b.clone(),
            c: dd.c.clone(),
            d: dd.d.clone(),
        };
        c.validate(g, helpers, m).map_err(|e| bad(field.clone(), e.to_string()))?;
        out.push(c);
    }
    Ok(out)
}

/// Checks that a parsed document belongs to `skeleton` (same DOF names in the same order).
pub fn check_against(
    parsed: &ParsedControllers,
    skeleton: &Skeleton,
    path: &Path,
) -> Result<(), FormatError> {
    let names = skeleton.dof_names();
    if parsed.dof_names != names {
        return Err(FormatError::field(
            path,
            "dofs",
            format!("DOFs {:?} do not match the skeleton's {:?}", parsed.dof_names, names),
        ));
    }
    for (h, p) in parsed.helper_parents.iter().enumerate() {
        if skeleton.joint_index(p).is_none() {
            return Err(FormatError::field(
                path,
                format!("helpers[{h}].parent"),
                format!("no joint called {p:?}"),
            ));
        }
    }
    Ok(())
}

/// The document as pretty JSON text.
pub fn to_json_string(doc: &ControllerDoc) -> String {
    serde_json::to_string_pretty(doc).expect("a ControllerDoc always serialises") + "\n"
}

/// Writes the sidecar of `rig` to `path` (atomically).
pub fn write_sidecar(path: &Path, rig: &Rig) -> Result<(), FormatError> {
    crate::io::atomic::write_atomic(path, to_json_string(&controller_doc(rig)).as_bytes())
}

/// Parses a sidecar from JSON text.
pub fn parse_sidecar_str(
    text: &str,
    path: &Path,
) -> Result<(ControllerDoc, ParsedControllers), FormatError> {
    let doc: ControllerDoc = serde_json::from_str(text).map_err(|e| {
        FormatError::field(path, format!("line {} column {}", e.line(), e.column()), e.to_string())
    })?;
    let parsed = parse_doc(&doc, path)?;
    Ok((doc, parsed))
}

/// Reads a sidecar file.
pub fn read_sidecar(path: &Path) -> Result<(ControllerDoc, ParsedControllers), FormatError> {
    let text = crate::io::input::read_input_text(path)?;
    parse_sidecar_str(&text, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{HelperBone, SparseWeights};
    use crate::skeleton::{Channel, Dof};
    use crate::Mesh;
    use nalgebra::{Isometry3, Vector3};

    fn rig() -> Rig {
        let skeleton = Skeleton::chain(
            &[("hip", [0.0, 1.0, 0.0]), ("knee", [0.0, -0.5, 0.0])],
            vec![
                Dof { joint: 0, channel: Channel::RotateX, lower: -1.0, upper: 1.0 },
                Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.0 },
            ],
        );
        Rig {
            skeleton,
            bind: Mesh { positions: vec![Vector3::zeros()], triangles: vec![] },
            helpers: vec![HelperBone {
                name: "helper1".into(),
                parent: 1,
                rest: Isometry3::translation(0.1, 0.5, 0.0),
            }],
            weights: SparseWeights { influences: 1, bones: vec![0], weights: vec![1.0] },
            controllers: vec![Controller {
                terms: vec![
                    PolyTerm::Constant,
                    PolyTerm::Linear { d: 1 },
                    PolyTerm::Cross { a: 0, b: 1 },
                ],
                coefficients: vec![
                    [0.01, 0.0, 0.0, 0.0, 0.0, 0.0],
                    [0.0123, 0.0, -0.5, 0.25, 0.0, 0.0],
                    [0.0, 1e-7, 0.0, 0.0, 0.0, 3.0],
                ],
                log_scale: Vec::new(),
            }],
            dynamics: Vec::new(),
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let r = rig();
        let text = to_json_string(&controller_doc(&r));
        let (_, p) = parse_sidecar_str(&text, Path::new("x.json")).unwrap();
        assert_eq!(p.controllers, r.controllers);
        assert_eq!(p.dof_names, vec!["hip.rotateX", "knee.rotateX"]);
        check_against(&p, &r.skeleton, Path::new("x.json")).unwrap();
        assert!(text.contains("\"monomial\": \"hip.rotateX * knee.rotateX\""));
    }

    /// Every input kind round-trips through the document, `inputs` checked against the DOF
    /// table (the bone inputs count the joints the DOFs drive).
    #[test]
    fn every_dynamic_input_round_trips() {
        use crate::dynamic::ChannelRef;
        for (input, m) in [
            (DynamicInput::PoseVelocity, 4),
            (DynamicInput::Velocity, 2),
            (DynamicInput::BoneVelocity, 12),
            (DynamicInput::PoseBoneVelocity, 14),
            (DynamicInput::Pose2Velocity, 7),
            (DynamicInput::PoseVelocityAcceleration, 6),
        ] {
            let mut r = rig();
            assert_eq!(input.width(&r.skeleton), m);
            r.dynamics = vec![DynamicController {
                dt: 1.0 / 60.0,
                input,
                outputs: vec![ChannelRef { helper: 0, channel: 1 }],
                states: 1,
                a: vec![0.5],
                b: (0..m).map(|j| 0.1 * j as f64).collect(),
                c: vec![0.25],
                d: (0..m).map(|j| -0.01 * j as f64).collect(),
            }];
            r.validate().unwrap();
            let text = to_json_string(&controller_doc(&r));
            let (_, p) = parse_sidecar_str(&text, Path::new("x.json")).unwrap();
            assert_eq!(p.dynamics, r.dynamics, "{input:?}");
            let bad =
                text.replace(&format!("\"inputs\": {m},"), &format!("\"inputs\": {},", m + 1));
            assert_ne!(bad, text);
            let e = parse_sidecar_str(&bad, Path::new("x.json")).unwrap_err().to_string();
            assert!(e.contains("inputs"), "{e}");
        }
    }

    #[test]
    fn scaling_helpers_write_version_2_and_round_trip() {
        let rigid = to_json_string(&controller_doc(&rig()));
        assert!(rigid.contains("\"version\": 1,") && !rigid.contains("log_scale"));
        assert!(!rigid.contains("\"ls\""));
        let mut r = rig();
        r.controllers[0].log_scale = vec![0.0, 0.125, -1e-3];
        let text = to_json_string(&controller_doc(&r));
        assert!(text.contains("\"version\": 2,"), "{text}");
        assert!(text.contains("\"log_scale\": 0.125"));
        assert!(text.contains("S(exp(ls))"));
        let (_, p) = parse_sidecar_str(&text, Path::new("x.json")).unwrap();
        assert_eq!(p.controllers, r.controllers);
        // a version-1 document cannot carry a log-scale coefficient
        let mut doc = controller_doc(&r);
        doc.version = 1;
        doc.channels.pop();
        let e = parse_doc(&doc, Path::new("x.json")).unwrap_err().to_string();
        assert!(e.contains("helpers[0].terms[0].log_scale"), "{e}");
        let mut doc = controller_doc(&r);
        doc.helpers[0].terms[1].log_scale = Some(f64::NAN);
        let e = parse_doc(&doc, Path::new("x.json")).unwrap_err().to_string();
        assert!(e.contains("terms[1].log_scale"), "{e}");
    }

    #[test]
    fn bad_documents_name_the_field() {
        let r = rig();
        let mut doc = controller_doc(&r);
        doc.helpers[0].terms[1].monomial = "hip.rotateX".into();
        let e = parse_doc(&doc, Path::new("x.json")).unwrap_err().to_string();
        assert!(e.contains("helpers[0].terms[1].monomial"), "{e}");
        let mut doc = controller_doc(&r);
        doc.version = 4;
        assert!(parse_doc(&doc, Path::new("x.json")).unwrap_err().to_string().contains("version"));
        // Version 3 needs its dynamic model.
        let mut doc = controller_doc(&r);
        doc.version = 3;
        let e = parse_doc(&doc, Path::new("x.json")).unwrap_err().to_string();
        assert!(e.contains("dynamic_model"), "{e}");
        let mut doc = controller_doc(&r);
        doc.helpers[0].terms[2].dofs = vec![1, 0];
        assert!(parse_doc(&doc, Path::new("x.json"))
            .unwrap_err()
            .to_string()
            .contains("terms[2].kind"));
        let text = to_json_string(&controller_doc(&r))
            .replace("\"version\": 1,", "\"version\": 1, \"extra\": 3,");
        assert!(parse_sidecar_str(&text, Path::new("x.json")).is_err());
        let mut sk = r.skeleton.clone();
        sk.dofs.pop();
        let (_, p) =
            parse_sidecar_str(&to_json_string(&controller_doc(&r)), Path::new("x.json")).unwrap();
        assert!(check_against(&p, &sk, Path::new("x.json")).is_err());
    }
}
