//! The runtime of a helper bone rig: controllers -> helper transforms -> linear blend skinning.
//!
//! Per frame, [`Rig::evaluate`] computes the helpers' skinning transforms from a pose and
//! [`Rig::deform`] the deformed vertex positions; both allocate nothing: every buffer lives in a
//! [`RigWorkspace`] made once per rig by [`RigWorkspace::new`].
//!
//! Convention (see [`crate::model`]): helper `h` with parent joint `p` and rest transform in the
//! parent's space `L_h = W_p(0)^-1 B_h = T(t_h) R_h` has, for controller channels
//! `c = [dtx, dty, dtz, wx, wy, wz]`, the posed local transform
//! `L_h(theta) = T(t_h + dt) R_h exp([w]_x)` ([`helper_local`]; the inverse map is
//! [`helper_channels`]), world transform `W_p(theta) L_h(theta)` and skinning transform
//! `S_h(theta) = W_p(theta) L_h(theta) B_h^-1`. A rig without controllers (before the
//! controller stage) moves each helper rigidly with its parent (`c = 0`).
//!
//! A scaling helper (a controller with a log-scale channel `ls`, [`crate::model`]) has
//! `L_h(theta) S(s)`, `s = exp(ls)`, and the skinning transform `u -> S_h (s u)`, a similarity
//! stored as its isometry part `S_h` and its scale `s` (nalgebra's `Similarity3` convention:
//! scale first); [`RigWorkspace::bone_scales`] holds the scales (1 for every rigid bone) and
//! [`BoneMatrix::from_similarity`] the matrix `[s R | t]` that skinning applies.
//!
//! A pose outside the DOF limits is evaluated as given (no clamping); a pose of the wrong length
//! is [`ModelError::PoseLength`].
use crate::error::ModelError;
use crate::model::{Rig, SparseWeights};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

/// A bone's skinning transform as a 3x3 linear part and a translation, the fast form for
/// skinning: a rotation for a rigid bone, `s R` for a scaling helper.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoneMatrix {
    /// The linear part: `R`, or `s R` for a scaling helper.
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Default for BoneMatrix {
    fn default() -> Self {
        BoneMatrix { rotation: Matrix3::identity(), translation: Vector3::zeros() }
    }
}

impl BoneMatrix {
    /// The matrix form of `t`.
    #[inline]
    pub fn from_isometry(t: &Isometry3<f64>) -> Self {
        BoneMatrix {
            rotation: *t.rotation.to_rotation_matrix().matrix(),
            translation: t.translation.vector,
        }
    }
    /// The matrix form `[s R | t]` of the similarity `u -> t (s u)`; exactly
    /// [`BoneMatrix::from_isometry`] when `s == 1`.
    #[inline]
    pub fn from_similarity(t: &Isometry3<f64>, s: f64) -> Self {
        let mut m = BoneMatrix::from_isometry(t);
        if s != 1.0 {
            m.rotation *= s;
        }
        m
    }
    /// `R p + t`.
    #[inline]
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }
}

/// The posed local transform of a helper from its controller channels:
/// `L_h(theta) = T(t_h + dt) R_h exp([w]_x)` with `rest_local = T(t_h) R_h` and
/// `c = [dtx, dty, dtz, wx, wy, wz]`.
#[inline]
pub fn helper_local(rest_local: &Isometry3<f64>, c: &[f64; 6]) -> Isometry3<f64> {
    let dt = Vector3::new(c[0], c[1], c[2]);
    let w = Vector3::new(c[3], c[4], c[5]);
    Isometry3::from_parts(
        Translation3::from(rest_local.translation.vector + dt),
        rest_local.rotation * UnitQuaternion::from_scaled_axis(w),
    )
}

/// The inverse of [`helper_local`]: the channels `[dt, w]` with `local = T(t_h + dt) R_h exp([w]_x)`,
/// `w` the rotation vector (log map) of `R_h^-1 R`, angle in `[0, pi]`.
#[inline]
pub fn helper_channels(rest_local: &Isometry3<f64>, local: &Isometry3<f64>) -> [f64; 6] {
    let dt = local.translation.vector - rest_local.translation.vector;
    let w = (rest_local.rotation.inverse() * local.rotation).scaled_axis();
    [dt.x, dt.y, dt.z, w.x, w.y, w.z]
}

/// The skinning similarity `u -> iso (s u)` of a scaling helper:
/// `W_p(theta) L_h(theta) S(s) B_h^-1` with `L_h(theta) = helper_local(rest_local, c)` and
/// `s = exp(log_scale)`, returned as `(iso, s)` with
/// `iso = W_p L_h (R_B^T, -s R_B^T t_B)` (`bind_inv = B_h^-1 = (R_B^T, -R_B^T t_B)`).
#[inline]
pub fn helper_skinning(
    parent_world: &Isometry3<f64>,
    rest_local: &Isometry3<f64>,
    bind_inv: &Isometry3<f64>,
    c: &[f64; 6],
    log_scale: f64,
) -> (Isometry3<f64>, f64) {
    let s = log_scale.exp();
    let shifted = Isometry3::from_parts(
        Translation3::from(bind_inv.translation.vector * s),
        bind_inv.rotation,
    );
    (parent_world * helper_local(rest_local, c) * shifted, s)
}

/// The inverse of [`helper_skinning`]'s last step: the helper's world transform
/// `W_p L_h = iso (s t_B, R_B)` from its skinning similarity `u -> iso (s u)` and its bind
/// transform `B_h = rest`; with [`helper_channels`] of `W_p^-1` times it and `ln s`, the eight
/// numbers of [`helper_skinning`] are recovered.
#[inline]
pub fn helper_world(iso: &Isometry3<f64>, s: f64, rest: &Isometry3<f64>) -> Isometry3<f64> {
    iso * Isometry3::from_parts(Translation3::from(rest.translation.vector * s), rest.rotation)
}

/// Linear blend skinning (Mukai 2015, slide "Linear Blend Skinning (LBS)"; the model of the
/// slide "Optimal Skinning Weights and Helper Bone Transformation"):
/// `out_i = sum_s w_is (M_{j_is} u_i)`. `bind`: `(I,)`; `bones`:
/// `(J + H,)`; `out`: `(I,)`. Allocates nothing. Bone indices must be in range (checked by
/// [`SparseWeights::validate`]).
pub fn skin(
    bind: &[Vector3<f64>],
    weights: &SparseWeights,
    bones: &[BoneMatrix],
    out: &mut [Vector3<f64>],
) {
    let k = weights.influences;
    for (i, (o, u)) in out.iter_mut().zip(bind).enumerate() {
        let s = i * k;
        let mut acc = Vector3::zeros();
        for (&b, &w) in weights.bones[s..s + k].iter().zip(&weights.weights[s..s + k]) {
            if w != 0.0 {
                acc += bones[b as usize].apply(u) * w;
            }
        }
        *o = acc;
    }
}

/// Everything [`Rig::evaluate`] and [`Rig::deform`] need besides the rig: rest inverses and
/// scratch buffers. Make it once per rig (it allocates), then reuse it for every pose.
#[derive(Clone, Debug)]
pub struct RigWorkspace {
    /// `W_j(0)^-1` of the primary joints, shape `(J,)`.
    primary_rest_inv: Vec<Isometry3<f64>>,
    /// `L_h = W_p(0)^-1 B_h`, shape `(H,)`.
    helper_rest_local: Vec<Isometry3<f64>>,
    /// `B_h^-1`, shape `(H,)`.
    helper_bind_inv: Vec<Isometry3<f64>>,
    /// Scratch: `W_j(theta)`, shape `(J,)`.
    world: Vec<Isometry3<f64>>,
    /// Scratch: skinning transforms of all bones, shape `(J + H,)`.
    bones: Vec<Isometry3<f64>>,
    /// Scratch: the same as matrices, shape `(J + H,)`.
    matrices: Vec<BoneMatrix>,
    /// Scratch: the bones' uniform scales (1 but for scaling helpers), shape `(J + H,)`.
    scales: Vec<f64>,
}

impl RigWorkspace {
    /// Rest inverses and scratch for `rig`.
    pub fn new(rig: &Rig) -> Self {
        let rest = rig.skeleton.rest_world_transforms();
        let helper_rest_local = rig
            .helpers
            .iter()
            .map(|h| rest.get(h.parent).map(|w| w.inverse() * h.rest).unwrap_or(h.rest))
            .collect();
        RigWorkspace {
            primary_rest_inv: rest.iter().map(|t| t.inverse()).collect(),
            helper_rest_local,
            helper_bind_inv: rig.helpers.iter().map(|h| h.rest.inverse()).collect(),
            world: vec![Isometry3::identity(); rig.skeleton.joint_count()],
            bones: vec![Isometry3::identity(); rig.bone_count()],
            matrices: vec![BoneMatrix::default(); rig.bone_count()],
            scales: vec![1.0; rig.bone_count()],
        }
    }
    /// `L_h`, the rest transform of each helper in its parent's space, shape `(H,)`.
    pub fn helper_rest_local(&self) -> &[Isometry3<f64>] {
        &self.helper_rest_local
    }
    /// `W_j(0)^-1` of the primary joints, shape `(J,)`.
    pub fn primary_rest_inv(&self) -> &[Isometry3<f64>] {
        &self.primary_rest_inv
    }
    /// The skinning transforms of all bones (`J` primaries then `H` helpers) computed by the last
    /// [`Rig::skinning_transforms_into`] or [`Rig::deform`], shape `(J + H,)`.
    pub fn bone_transforms(&self) -> &[Isometry3<f64>] {
        &self.bones
    }
    /// The bones' uniform scales of the last evaluation (1 for every rigid bone), shape
    /// `(J + H,)`: bone `b`'s skinning transform is `u -> bone_transforms()[b] (s_b u)`.
    pub fn bone_scales(&self) -> &[f64] {
        &self.scales
    }
    /// World transforms `W_j(theta)` of the primary joints of the last evaluation, shape `(J,)`.
    pub fn world_transforms(&self) -> &[Isometry3<f64>] {
        &self.world
    }

    /// The FK scratch `W_j`, `L_h` and `B_h^-1`, for [`Rig::step`] (`crate::dynamic`).
    #[allow(clippy::type_complexity)]
    pub(crate) fn step_parts(
        &mut self,
    ) -> (&mut [Isometry3<f64>], &[Isometry3<f64>], &[Isometry3<f64>]) {
        (&mut self.world, &self.helper_rest_local, &self.helper_bind_inv)
    }

    fn check(&self, rig: &Rig) -> Result<(), ModelError> {
        let (j, h) = (rig.skeleton.joint_count(), rig.helpers.len());
        if self.world.len() != j || self.helper_rest_local.len() != h {
            return Err(ModelError::Count {
                what: "workspace bones (made for another rig)".into(),
                expected: j + h,
                found: self.bones.len(),
            });
        }
        if !rig.controllers.is_empty() && rig.controllers.len() != h {
            return Err(ModelError::Count {
                what: "controllers".into(),
                expected: h,
                found: rig.controllers.len(),
            });
        }
        Ok(())
    }
}

impl Rig {
    /// The helpers' skinning transforms `S_h(theta)` for `pose` (radians, shape `(D,)`) into
    /// `helper_transforms`, shape `(H,)`. Allocates nothing; also leaves `W_j(theta)` in `ws`,
    /// and the helpers' scales in [`RigWorkspace::bone_scales`] (a scaling helper's transform
    /// is `u -> helper_transforms[h] (s u)`).
    pub fn evaluate(
        &self,
        pose: &[f64],
        ws: &mut RigWorkspace,
        helper_transforms: &mut [Isometry3<f64>],
    ) -> Result<(), ModelError> {
        ws.check(self)?;
        if helper_transforms.len() != self.helpers.len() {
            return Err(ModelError::Count {
                what: "helper transforms".into(),
                expected: self.helpers.len(),
                found: helper_transforms.len(),
            });
        }
        self.skeleton.world_transforms(pose, &mut ws.world)?;
        let j = self.skeleton.joint_count();
        for (h, out) in helper_transforms.iter_mut().enumerate() {
            let (t, s) = helper_transform(self, ws, pose, h);
            *out = t;
            ws.scales[j + h] = s;
        }
        Ok(())
    }

    /// Skinning transforms of all bones (`J` primaries, then `H` helpers) for `pose` into `ws`
    /// (read them with [`RigWorkspace::bone_transforms`]). Allocates nothing.
    pub fn skinning_transforms_into(
        &self,
        pose: &[f64],
        ws: &mut RigWorkspace,
    ) -> Result<(), ModelError> {
        ws.check(self)?;
        self.skeleton.world_transforms(pose, &mut ws.world)?;
        let j = self.skeleton.joint_count();
        for b in 0..j {
            ws.bones[b] = ws.world[b] * ws.primary_rest_inv[b];
        }
        for h in 0..self.helpers.len() {
            let (t, s) = helper_transform(self, ws, pose, h);
            ws.bones[j + h] = t;
            ws.scales[j + h] = s;
        }
        for ((m, t), &s) in ws.matrices.iter_mut().zip(&ws.bones).zip(&ws.scales) {
            *m = BoneMatrix::from_similarity(t, s);
        }
        Ok(())
    }

    /// Deformed vertex positions for `pose` (radians, shape `(D,)`) into `positions`, shape
    /// `(I,)`. Allocates nothing.
    pub fn deform(
        &self,
        pose: &[f64],
        ws: &mut RigWorkspace,
        positions: &mut [Vector3<f64>],
    ) -> Result<(), ModelError> {
        if positions.len() != self.bind.vertex_count() {
            return Err(ModelError::Count {
                what: "output positions".into(),
                expected: self.bind.vertex_count(),
                found: positions.len(),
            });
        }
        if self.weights.vertex_count() != positions.len() {
            return Err(ModelError::Count {
                what: "weighted vertices".into(),
                expected: positions.len(),
                found: self.weights.vertex_count(),
            });
        }
        self.skinning_transforms_into(pose, ws)?;
        skin(&self.bind.positions, &self.weights, &ws.matrices, positions);
        Ok(())
    }
}

/// `S_h(theta)` and its scale (1 for a rigid helper); `ws.world` must hold `W_j(theta)`.
#[inline]
fn helper_transform(rig: &Rig, ws: &RigWorkspace, pose: &[f64], h: usize) -> (Isometry3<f64>, f64) {
    let ctrl = rig.controllers.get(h);
    let c = match ctrl {
        Some(ctrl) => ctrl.channels(pose),
        None => [0.0; 6],
    };
    let parent = rig.helpers[h].parent;
    match ctrl {
        Some(ctrl) if ctrl.scales() => helper_skinning(
            &ws.world[parent],
            &ws.helper_rest_local[h],
            &ws.helper_bind_inv[h],
            &c,
            ctrl.log_scale_at(pose),
        ),
        _ => (
            ws.world[parent] * helper_local(&ws.helper_rest_local[h], &c) * ws.helper_bind_inv[h],
            1.0,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;
    use crate::model::{Controller, HelperBone, PolyTerm};
    use crate::skeleton::{Channel, Dof, Skeleton};

    fn rig() -> Rig {
        let mut skeleton = Skeleton::chain(
            &[("hip", [0.0, 1.0, 0.0]), ("knee", [0.0, -0.5, 0.0])],
            vec![
                Dof { joint: 0, channel: Channel::RotateX, lower: -1.0, upper: 1.0 },
                Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.0 },
            ],
        );
        skeleton.joints[1].orient = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        let positions: Vec<_> = (0..12)
            .map(|i| {
                let a = i as f64 * 0.7;
                Vector3::new(0.1 * a.cos(), 1.0 - 0.08 * i as f64, 0.1 * a.sin())
            })
            .collect();
        let n = positions.len();
        let mut bones = Vec::new();
        let mut weights = Vec::new();
        for i in 0..n {
            let t = i as f64 / (n - 1) as f64;
            bones.extend([0u32, 1, 2]);
            weights.extend([0.6 * (1.0 - t), 0.6 * t, 0.4]);
        }
        let helper = HelperBone {
            name: "helper1".into(),
            parent: 1,
            rest: Isometry3::new(Vector3::new(0.05, 0.5, 0.02), Vector3::new(0.0, 0.3, 0.0)),
        };
        Rig {
            skeleton,
            bind: Mesh { positions, triangles: vec![] },
            helpers: vec![helper],
            weights: SparseWeights { influences: 3, bones, weights },
            controllers: vec![Controller {
                terms: vec![
                    PolyTerm::Constant,
                    PolyTerm::Linear { d: 1 },
                    PolyTerm::Square { d: 0 },
                ],
                coefficients: vec![
                    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    [0.01, 0.0, 0.02, 0.3, 0.0, 0.0],
                    [0.0, -0.03, 0.0, 0.0, 0.1, 0.0],
                ],
                log_scale: Vec::new(),
            }],
            dynamics: Vec::new(),
        }
    }

    #[test]
    fn bind_pose_gives_bind_mesh() {
        let r = rig();
        r.validate().unwrap();
        let mut ws = RigWorkspace::new(&r);
        let mut out = vec![Vector3::zeros(); r.bind.vertex_count()];
        r.deform(&[0.0, 0.0], &mut ws, &mut out).unwrap();
        for (a, b) in out.iter().zip(&r.bind.positions) {
            assert!((a - b).norm() < 1e-14, "{a} vs {b}");
        }
    }

    #[test]
    fn out_of_limits_evaluates_and_wrong_length_is_error() {
        let r = rig();
        let mut ws = RigWorkspace::new(&r);
        let mut hs = vec![Isometry3::identity(); 1];
        r.evaluate(&[5.0, -7.0], &mut ws, &mut hs).unwrap();
        assert!(hs[0].translation.vector.iter().all(|x| x.is_finite()));
        let mut out = vec![Vector3::zeros(); r.bind.vertex_count()];
        r.deform(&[5.0, -7.0], &mut ws, &mut out).unwrap();
        assert!(out.iter().all(|p| p.iter().all(|x| x.is_finite())));
        assert!(matches!(
            r.evaluate(&[0.0], &mut ws, &mut hs),
            Err(ModelError::PoseLength { expected: 2, found: 1 })
        ));
        assert!(matches!(
            r.deform(&[0.0, 0.0, 0.0], &mut ws, &mut out),
            Err(ModelError::PoseLength { expected: 2, found: 3 })
        ));
    }

    #[test]
    fn helper_follows_convention_and_channels_invert() {
        let r = rig();
        let mut ws = RigWorkspace::new(&r);
        let pose = [0.4, 1.2];
        let mut hs = vec![Isometry3::identity(); 1];
        r.evaluate(&pose, &mut ws, &mut hs).unwrap();
        // Recover the channels from the helper's skinning transform.
        let world_p = r.skeleton.skinning_transforms_vec(&pose).unwrap()[1]
            * r.skeleton.rest_world_transforms()[1];
        let local = world_p.inverse() * hs[0] * r.helpers[0].rest;
        let c = helper_channels(&ws.helper_rest_local()[0], &local);
        let expect = r.controllers[0].channels(&pose);
        for a in 0..6 {
            assert!((c[a] - expect[a]).abs() < 1e-12, "channel {a}: {} vs {}", c[a], expect[a]);
        }
        // The direct formula: translation offset in the parent's space.
        let l = helper_local(&ws.helper_rest_local()[0], &expect);
        let want =
            ws.helper_rest_local()[0].translation.vector + Vector3::new(0.012, -0.0048, 0.024);
        assert!((l.translation.vector - want).norm() < 1e-12);
    }

    #[test]
    fn scaling_helper_round_trips_and_skins_as_a_similarity() {
        let mut r = rig();
        r.controllers[0].log_scale = vec![0.0, 0.15, -0.05];
        r.validate().unwrap();
        let mut ws = RigWorkspace::new(&r);
        let pose = [0.4, 1.2];
        let ls = r.controllers[0].log_scale_at(&pose);
        assert!((ls - (0.15 * 1.2 - 0.05 * 0.16)).abs() < 1e-15);
        r.skinning_transforms_into(&pose, &mut ws).unwrap();
        let (iso, s) = (ws.bone_transforms()[2], ws.bone_scales()[2]);
        assert!((s - ls.exp()).abs() < 1e-15, "{s}");
        assert_eq!(ws.bone_scales()[..2], [1.0, 1.0]);
        // The skinning transform is W_p L_h S(s) B_h^-1, applied to a point.
        let world_p = r.skeleton.skinning_transforms_vec(&pose).unwrap()[1]
            * r.skeleton.rest_world_transforms()[1];
        let c = r.controllers[0].channels(&pose);
        let l = helper_local(&ws.helper_rest_local()[0], &c);
        let x = Vector3::new(0.3, -0.2, 0.7);
        let b_inv = r.helpers[0].rest.inverse();
        let local_x = (b_inv * nalgebra::Point3::from(x)).coords * s;
        let want = world_p * l * nalgebra::Point3::from(local_x);
        let got = iso * nalgebra::Point3::from(x * s);
        assert!((got - want).norm() < 1e-13, "{got} vs {want}");
        let m = BoneMatrix::from_similarity(&iso, s);
        assert!((m.apply(&x) - got.coords).norm() < 1e-13);
        // And back: world transform, channels and log-scale.
        let world = helper_world(&iso, s, &r.helpers[0].rest);
        let back = helper_channels(&ws.helper_rest_local()[0], &(world_p.inverse() * world));
        for a in 0..6 {
            assert!((back[a] - c[a]).abs() < 1e-12, "channel {a}: {} vs {}", back[a], c[a]);
        }
        assert!((s.ln() - ls).abs() < 1e-15);
        // The bind pose is still the bind mesh (every channel is 0 there).
        let mut out = vec![Vector3::zeros(); r.bind.vertex_count()];
        r.deform(&[0.0, 0.0], &mut ws, &mut out).unwrap();
        for (a, b) in out.iter().zip(&r.bind.positions) {
            assert!((a - b).norm() < 1e-14, "{a} vs {b}");
        }
        // A scaled helper moves its vertices off the rigid rig's positions.
        let mut rigid = r.clone();
        rigid.controllers[0].log_scale.clear();
        let mut ws2 = RigWorkspace::new(&rigid);
        let mut a = vec![Vector3::zeros(); r.bind.vertex_count()];
        let mut b = a.clone();
        r.deform(&pose, &mut ws, &mut a).unwrap();
        rigid.deform(&pose, &mut ws2, &mut b).unwrap();
        assert!(a.iter().zip(&b).any(|(p, q)| (p - q).norm() > 1e-3));
        // A log-scale row count that does not match the terms is refused.
        r.controllers[0].log_scale.pop();
        assert!(r.validate().is_err());
    }
}
