//! Maya MEL export: the helper joints under their parent joints and one expression per helper
//! channel, in the form of Mukai's slides: `helper1.translateX = 0.0123 * hip.rotateX + ...;`.
//!
//! # Units and scale
//! The script sets `currentUnit -linear cm -angle deg` and writes every length in centimetres:
//! **1 rig metre = 100 Maya centimetres** ([`MayaConfig::centimetres_per_unit`]). Every angle
//! is in degrees, so the DOFs in the expressions are Maya's `joint.rotateX` values in degrees.
//! A polynomial coefficient `c` of a term of degree `n` (radians^n) becomes
//! `c * s * (pi/180)^n` where `s` = 100 for a translation channel (metres to cm) and
//! `s` = 180/pi for a rotation channel (radians to degrees); the rest translation `t_h` is added
//! to the translation channels' constant.
//!
//! # The helper joint
//! A helper is a Maya joint parented under its primary joint, with `translate = t_h + dt`,
//! `jointOrient = R_h` (as XYZ Euler degrees: Maya applies the joint orient as
//! `Rz * Ry * Rx` in column-vector terms, X first), `rotate = exp([w]_x)` as XYZ Euler degrees,
//! rotate order `xyz`, scale 1. So Maya's `T * O * Rz Ry Rx` reproduces our
//! `T(t_h + dt) * R_h * exp([w]_x)` up to the approximation below.
//!
//! # Rotation vector to Euler degrees (an approximation)
//! One expression per channel cannot convert a rotation vector to Euler angles exactly, so the
//! script uses the first-order map `rotateX/Y/Z = (180/pi) * (wx, wy, wz)`: `Rz(wz) Ry(wy)
//! Rx(wx)` and `exp([w]_x)` agree to first order, and differ by a rotation of angle at most
//! `|w|^2 / 2` radians (about 0.4 degrees at `|w|` = 0.1 rad = 5.7 degrees; 1.7 degrees at 0.2 rad).
//! The glTF export and `Rig::deform` use the exact exponential.
//!
//! # What is bound
//! Nothing is skin-bound: the script has no mesh. Primary joints that do not exist yet are
//! created (translate, jointOrient, rotation limits), so the script also runs in an empty scene;
//! existing ones are reused and must be in the rig's bind pose. When the global
//! `$helperbonesSkinCluster` names an existing skinCluster, the helpers are added to it as
//! influences with weight 0 (their weights come with the glTF file).
use crate::model::Rig;
use crate::skeleton::Skeleton;
use nalgebra::{UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::Path;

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

fn check_names(rig: &Rig) -> Result<(), MayaError> {
    for (j, joint) in rig.skeleton.joints.iter().enumerate() {
        if !is_maya_name(&joint.name) {
            return Err(MayaError::Name { what: "joint", index: j, name: joint.name.clone() });
        }
    }
    let mut seen: std::collections::HashSet<&str> =
        rig.skeleton.joints.iter().map(|j| j.name.as_str()).collect();
    for (h, hb) in rig.helpers.iter().enumerate() {
        if !is_maya_name(&hb.name) {
            return Err(MayaError::Name { what: "helper", index: h, name: hb.name.clone() });
        }
        if !seen.insert(hb.name.as_str()) {
            return Err(MayaError::DuplicateName { helper: h, name: hb.name.clone() });
        }
    }
    Ok(())
}

/// The DOF attribute `joint.rotateX` raised to a term, in Maya's degrees, e.g. `hip.rotateX`,
/// `hip.rotateX * hip.rotateX`, `hip.rotateX * knee.rotateZ`.
fn maya_monomial(sk: &Skeleton, t: crate::model::PolyTerm) -> (String, u32) {
    use crate::model::PolyTerm;
    let n = |d: u16| sk.dof_name(d as usize);
    match t {
        PolyTerm::Constant => (String::new(), 0),
        PolyTerm::Linear { d } => (n(d), 1),
        PolyTerm::Square { d } => (format!("{} * {}", n(d), n(d)), 2),
        PolyTerm::Cross { a, b } => (format!("{} * {}", n(a), n(b)), 2),
    }
}

fn vec3(v: Vector3<f64>, digits: usize) -> String {
    format!("{} {} {}", fmt_num(v.x, digits), fmt_num(v.y, digits), fmt_num(v.z, digits))
}

/// The MEL script of `rig` (see the module doc).
pub fn mel_script(rig: &Rig, config: &MayaConfig) -> Result<String, MayaError> {
    rig.validate()?;
    check_names(rig)?;
    if !(config.centimetres_per_unit.is_finite() && config.centimetres_per_unit > 0.0) {
        return Err(MayaError::Config(format!(
            "centimetres_per_unit must be positive, found {}",
            config.centimetres_per_unit
        )));
    }
    if !(1..=17).contains(&config.digits) {
        return Err(MayaError::Config(format!("digits must be 1..=17, found {}", config.digits)));
    }
    let sk = &rig.skeleton;
    let dg = config.digits;
    let cm = config.centimetres_per_unit;
    let deg = 180.0 / std::f64::consts::PI;
    let num = |x: f64| fmt_num(x, dg);
    let rest = sk.rest_world_transforms();
    let mut s = String::new();
    let w = &mut s;
    let _ = writeln!(
        w,
        "// helperbones {}: helper joints and their controllers as Maya expressions.",
        crate::TOOL_VERSION
    );
    let _ = writeln!(w, "// Units: centimetres and degrees; scale: 1 rig metre = {} cm.", num(cm));
    let _ = writeln!(
        w,
        "// Helper channels: translate = rest + dt (cm); rotate = (180/pi) * w (degrees), the"
    );
    let _ = writeln!(
        w,
        "// first-order map from the rotation vector w to XYZ Euler angles (error <= |w|^2/2 rad)."
    );
    let _ = writeln!(w, "// Nothing is skin-bound. Set $helperbonesSkinCluster to an existing skinCluster to add the");
    let _ = writeln!(w, "// helpers to it as influences with weight 0.");
    let _ = writeln!(w, "global string $helperbonesSkinCluster;");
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
    let _ = writeln!(w, "// Helper joints under their parent joints, in their rest pose.");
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
        let _ = writeln!(
            w,
            "if (size($helperbonesSkinCluster) > 0 && `objExists $helperbonesSkinCluster`) skinCluster -edit -addInfluence \"{}\" -lockWeights true -weight 0 $helperbonesSkinCluster;",
            hb.name
        );
    }
    let _ = writeln!(w);
    let _ = writeln!(w, "// One expression per helper channel.");
    const ATTR: [&str; 6] =
        ["translateX", "translateY", "translateZ", "rotateX", "rotateY", "rotateZ"];
    let empty = crate::model::Controller::default();
    for (h, hb) in rig.helpers.iter().enumerate() {
        let local = rest[hb.parent].inverse() * hb.rest;
        let ctl = rig.controllers.get(h).unwrap_or(&empty);
        for (c, attr) in ATTR.iter().enumerate() {
            let scale = if c < 3 { cm } else { deg };
            let mut constant = if c < 3 { local.translation.vector[c] * cm } else { 0.0 };
            let mut parts: Vec<String> = Vec::new();
            for (t, coef) in ctl.terms.iter().zip(&ctl.coefficients) {
                let (m, n) = maya_monomial(sk, *t);
                let v = coef[c] * scale / deg.powi(n as i32);
                if n == 0 {
                    constant += v;
                } else if coef[c] != 0.0 {
                    parts.push(format!("{} * {m}", num(v)));
                }
            }
            // `c0 + c1 * a.rotateX - ...`, the constant left out when it is 0 and terms follow.
            let mut rhs = String::new();
            if constant != 0.0 || parts.is_empty() {
                rhs.push_str(&num(constant));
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
            let ename = format!("{}_{}_expr", hb.name, attr);
            let _ = writeln!(w, "if (`objExists \"{ename}\"`) delete \"{ename}\";");
            let _ = writeln!(
                w,
                "expression -name \"{ename}\" -alwaysEvaluate 1 -unitConversion \"all\" -string \"{}.{attr} = {rhs};\";",
                hb.name
            );
        }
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
}
