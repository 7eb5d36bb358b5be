//! The rig: sparse skinning weights over primary + helper bones, helper bones, controllers.
//!
//! Bones `j` are the primary joints `0..J` (in skeleton order) followed by the helpers
//! `J..J+H`. A helper `h` has a bind (rest) world transform `B_h` and a parent primary joint
//! `p(h)`; its rest transform in the parent's space is `L_h = W_p(0)^-1 B_h = T(t_h) R_h`.
//!
//! Controller convention (stored in the rig and every export): the controller of helper `h`
//! predicts six channels `c = [dtx, dty, dtz, wx, wy, wz]` as a polynomial in the primary DOFs
//! (radians), and the helper's posed local transform is
//! `L_h(theta) = T(t_h + dt) * R_h * exp([w]_x)`, i.e. translation offset in the parent joint's
//! space and a rotation vector (log map) applied after the rest rotation; its world transform is
//! `W_p(theta) L_h(theta)` and its skinning transform `W_p(theta) L_h(theta) B_h^-1`.
//! The polynomial is `c(theta) = sum_t coefficients[t] * terms[t](theta)` over the stored terms
//! (coefficients in original units: metres or radians per radian^n), fitted as a function of the
//! pose by `fitter::controller` (the targets come from the fitted helper transforms through the
//! log map: `w = log(R_h^-1 R)`, angle in `[0, pi]`). [`crate::runtime`] evaluates it without
//! allocating ([`crate::runtime::helper_local`] / [`crate::runtime::helper_channels`] are the
//! map and its inverse).
//!
//! A *scaling* helper (a rig fitted with `helper_transform = "similarity"`) has a seventh
//! channel, the log-scale `ls` ([`Controller::log_scale`], a polynomial over the same terms):
//! `L_h(theta) = T(t_h + dt) R_h exp([w]_x) S(e^ls)`, one uniform scale about the helper's
//! joint, so its skinning transform `W_p L_h S(s) B_h^-1` is a similarity
//! ([`crate::runtime::helper_skinning`]). A controller without `log_scale` has `s = 1`: rigid
//! rigs are exactly as before, in memory and in every file.
use crate::error::ModelError;
use crate::mesh::Mesh;
use crate::skeleton::Skeleton;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// Skinning weights with at most `influences` (`K`) non-zeros per vertex.
///
/// Slot `s` of vertex `i` is at `i * influences + s`. Used slots come first, sorted by weight,
/// largest first; unused slots have bone 0 and weight 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SparseWeights {
    /// `K`, slots per vertex.
    pub influences: usize,
    /// Bone index `j` per slot, shape `(I, K)`.
    pub bones: Vec<u32>,
    /// Weight per slot, shape `(I, K)`; non-negative, each vertex sums to 1.
    pub weights: Vec<f64>,
}

impl SparseWeights {
    /// Vertex count `I`.
    pub fn vertex_count(&self) -> usize {
        self.bones.len().checked_div(self.influences).unwrap_or(0)
    }
    /// `(bone, weight)` slots of vertex `i`, shape `(K,)`.
    pub fn vertex(&self, i: usize) -> impl Iterator<Item = (u32, f64)> + '_ {
        let s = i * self.influences;
        self.bones[s..s + self.influences]
            .iter()
            .copied()
            .zip(self.weights[s..s + self.influences].iter().copied())
    }
    /// Checks shape, bone range, non-negativity, the sum to 1 within `tol`.
    pub fn validate(&self, vertices: usize, bones: usize, tol: f64) -> Result<(), ModelError> {
        if self.influences == 0 {
            return Err(ModelError::Invalid(
                "weights: influences per vertex must be at least 1".into(),
            ));
        }
        if self.bones.len() != vertices * self.influences || self.weights.len() != self.bones.len()
        {
            return Err(ModelError::Count {
                what: "weight slots (vertices x influences)".into(),
                expected: vertices * self.influences,
                found: self.bones.len().min(self.weights.len()),
            });
        }
        for i in 0..vertices {
            let mut sum = 0.0;
            for (b, w) in self.vertex(i) {
                if b as usize >= bones {
                    return Err(ModelError::Invalid(format!(
                        "vertex {i}: bone {b} out of range ({bones} bones)"
                    )));
                }
                if !(w.is_finite() && w >= 0.0) {
                    return Err(ModelError::Invalid(format!(
                        "vertex {i}: weight {w} of bone {b} is negative or not finite"
                    )));
                }
                sum += w;
            }
            if (sum - 1.0).abs() > tol {
                return Err(ModelError::Invalid(format!(
                    "vertex {i}: weights sum to {sum}, not 1"
                )));
            }
        }
        Ok(())
    }
}

/// A helper bone `h`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HelperBone {
    /// Node name, e.g. `helper1`.
    pub name: String,
    /// Parent primary joint `p(h)`.
    pub parent: usize,
    /// Bind (rest) world transform `B_h`.
    pub rest: Isometry3<f64>,
}

/// One monomial of the controller polynomial in the DOFs `theta_d` (radians).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum PolyTerm {
    /// `1`
    Constant,
    /// `theta_d`
    Linear { d: u16 },
    /// `theta_d^2`
    Square { d: u16 },
    /// `theta_a * theta_b`, `a < b`
    Cross { a: u16, b: u16 },
}

impl PolyTerm {
    /// The monomial's value at `pose`, shape `(D,)`.
    #[inline]
    pub fn value(self, pose: &[f64]) -> f64 {
        match self {
            PolyTerm::Constant => 1.0,
            PolyTerm::Linear { d } => pose[d as usize],
            PolyTerm::Square { d } => pose[d as usize] * pose[d as usize],
            PolyTerm::Cross { a, b } => pose[a as usize] * pose[b as usize],
        }
    }
}

/// The controller of one helper: sparse polynomial coefficients for the six channels
/// `[dtx, dty, dtz, wx, wy, wz]` and, for a scaling helper, the log-scale `ls = ln s` (see the
/// module doc for the convention).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Controller {
    /// The terms with a non-zero coefficient in at least one channel, shape `(T,)`.
    pub terms: Vec<PolyTerm>,
    /// Coefficients in original units (metres / radians per radian^n), shape `(T, 6)`.
    pub coefficients: Vec<[f64; 6]>,
    /// The log-scale channel's coefficients (per radian^n), shape `(T,)`, or empty: a rigid
    /// helper (`s = 1`). Not serialised when empty, so rigid rigs keep their files' bytes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub log_scale: Vec<f64>,
}

impl Controller {
    /// Non-zero coefficients per channel, shape `(6,)`.
    pub fn nonzeros(&self) -> [usize; 6] {
        let mut n = [0; 6];
        for c in &self.coefficients {
            for (a, v) in n.iter_mut().zip(c) {
                *a += (*v != 0.0) as usize;
            }
        }
        n
    }
    /// The six channels at `pose`. Allocates nothing.
    #[inline]
    pub fn channels(&self, pose: &[f64]) -> [f64; 6] {
        let mut out = [0.0; 6];
        for (t, c) in self.terms.iter().zip(&self.coefficients) {
            let x = t.value(pose);
            for a in 0..6 {
                out[a] += c[a] * x;
            }
        }
        out
    }
    /// Whether the helper scales (it has a log-scale channel).
    #[inline]
    pub fn scales(&self) -> bool {
        !self.log_scale.is_empty()
    }
    /// The log-scale channel `ls` at `pose` (0 for a rigid helper). Allocates nothing.
    #[inline]
    pub fn log_scale_at(&self, pose: &[f64]) -> f64 {
        let mut out = 0.0;
        for (t, c) in self.terms.iter().zip(&self.log_scale) {
            out += c * t.value(pose);
        }
        out
    }
}

/// A helper bone rig: the result of the fitter, the input of export and evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rig {
    /// Primary skeleton (`J` joints, `D` DOFs).
    pub skeleton: Skeleton,
    /// Bind mesh, `I` vertices.
    pub bind: Mesh,
    /// Helper bones, shape `(H,)`.
    pub helpers: Vec<HelperBone>,
    /// Skinning weights over bones `0..J+H`.
    pub weights: SparseWeights,
    /// One controller per helper, shape `(H,)`; empty before the controller stage.
    pub controllers: Vec<Controller>,
    /// Dynamic controllers whose outputs add to helper channels ([`crate::dynamic`]); empty
    /// (and not written) for a static rig.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dynamics: Vec<crate::dynamic::DynamicController>,
}

impl Rig {
    /// `J + H`.
    pub fn bone_count(&self) -> usize {
        self.skeleton.joint_count() + self.helpers.len()
    }
    /// Whether any helper scales (a controller with a log-scale channel).
    pub fn has_scaling_helpers(&self) -> bool {
        self.controllers.iter().any(Controller::scales)
    }
    /// Checks every part and that they agree.
    pub fn validate(&self) -> Result<(), ModelError> {
        self.skeleton.validate()?;
        self.bind.validate()?;
        self.weights.validate(self.bind.vertex_count(), self.bone_count(), 1e-9)?;
        for (h, helper) in self.helpers.iter().enumerate() {
            if helper.parent >= self.skeleton.joint_count() {
                return Err(ModelError::Invalid(format!(
                    "helper {h} ({}): parent joint {} out of range",
                    helper.name, helper.parent
                )));
            }
        }
        if !self.controllers.is_empty() && self.controllers.len() != self.helpers.len() {
            return Err(ModelError::Count {
                what: "controllers".into(),
                expected: self.helpers.len(),
                found: self.controllers.len(),
            });
        }
        let d = self.skeleton.dof_count();
        for (h, c) in self.controllers.iter().enumerate() {
            if c.terms.len() != c.coefficients.len() {
                return Err(ModelError::Count {
                    what: format!("controller {h}: coefficient rows"),
                    expected: c.terms.len(),
                    found: c.coefficients.len(),
                });
            }
            for t in &c.terms {
                let bad = match *t {
                    PolyTerm::Constant => false,
                    PolyTerm::Linear { d: x } | PolyTerm::Square { d: x } => x as usize >= d,
                    PolyTerm::Cross { a, b } => a as usize >= d || b as usize >= d,
                };
                if bad {
                    return Err(ModelError::Invalid(format!(
                        "controller {h}: term {t:?} names a DOF out of range ({d} DOFs)"
                    )));
                }
            }
            if c.scales() && c.log_scale.len() != c.terms.len() {
                return Err(ModelError::Count {
                    what: format!("controller {h}: log-scale coefficients"),
                    expected: c.terms.len(),
                    found: c.log_scale.len(),
                });
            }
            if c.coefficients.iter().flatten().chain(&c.log_scale).any(|x| !x.is_finite()) {
                return Err(ModelError::Invalid(format!(
                    "controller {h}: a coefficient is not finite"
                )));
            }
        }
        for (g, dynamic) in self.dynamics.iter().enumerate() {
            dynamic.validate(g, self.helpers.len(), dynamic.input_width(&self.skeleton))?;
        }
        Ok(())
    }
}
