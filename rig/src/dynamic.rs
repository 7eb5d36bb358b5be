//! The dynamic helper controller: a discrete-time linear state-space model added to the static
//! polynomial's channels (Mukai & Kuriyama, "Efficient Dynamic Skinning with Low-Rank Helper
//! Bone Controllers", ACM TOG 35(4), SIGGRAPH 2016, the jiggling part), and its runtime
//! [`Rig::step`].
//!
//! A [`DynamicController`] with `n` states, `m` inputs and `p` outputs is
//! ```text
//! x[t+1] = A x[t] + B u[t]
//! y[t]   = C x[t] + D u[t]
//! ```
//! with `A (n, n)`, `B (n, m)`, `C (p, n)`, `D (p, m)`, row-major. Output `y_o` is added to
//! channel `outputs[o].channel` (`0..6`: `[dtx, dty, dtz, wx, wy, wz]`, see [`crate::model`]) of
//! helper `outputs[o].helper`, after that helper's static controller:
//! `c_h(t) = poly_h(theta[t]) + sum_{o: outputs[o].helper = h} y_o[t] e_{channel}`.
//!
//! The input `u[t]` ([`DynamicInput`]) is made from the pose `theta[t]` (radians, `(D,)`) and the
//! previous frame's pose: [`DynamicInput::PoseVelocity`] is `u = [theta[t], (theta[t] -
//! theta[t-1]) / dt]` (`m = 2D`), [`DynamicInput::Velocity`] is `u = (theta[t] - theta[t-1]) / dt`
//! (`m = D`; the dynamic part then vanishes at any held pose). [`DynamicInput::BoneVelocity`]
//! is the angular velocity and the velocity of the origin of every joint with a DOF, each in
//! the joint's own current frame, from the world transforms of the two frames (`m = 6K` for `K`
//! such joints), and [`DynamicInput::PoseBoneVelocity`] prepends `theta[t]` (`m = D + 6K`). At
//! the first frame of a clip (and of a [`DynamicState`]) the velocity is 0 and the state `x` is
//! 0: clips start at rest.
//!
//! The model is identified for frames `dt` seconds apart (`fitter::dynamic`); [`Rig::step`]
//! takes one model step per call whatever its `dt` (used for the velocity only), so call it at
//! the model's frame rate. Every stored `A` has spectral radius below 1 ([`Rig::validate`]
//! refuses others), so the outputs stay bounded for bounded inputs.
use crate::error::ModelError;
use crate::model::Rig;
use crate::runtime::{helper_local, RigWorkspace};
use crate::skeleton::Skeleton;
use nalgebra::{DMatrix, Isometry3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// What drives a [`DynamicController`]: the input vector `u[t]` made from the pose.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DynamicInput {
    /// `u = [theta[t], (theta[t] - theta[t-1]) / dt]`, `m = 2D`.
    #[default]
    PoseVelocity,
    /// `u = (theta[t] - theta[t-1]) / dt`, `m = D`.
    Velocity,
    /// The motion of the bones in their own frames: for every joint `j` with a DOF
    /// ([`moving_joints`], `K` joints, ascending), `[omega_j, v_j]`: the angular velocity
    /// `omega_j = log(R_j[t-1]^-1 R_j[t]) / dt` (the body angular velocity, exact for a constant
    /// one) and the velocity of the joint's origin `v_j = R_j[t]^-1 (p_j[t] - p_j[t-1]) / dt`,
    /// both in the joint's current frame, from the world transforms `W_j = (R_j, p_j)`.
    /// `m = 6K`. The flesh on a bone is driven by the fictitious forces of the bone's moving
    /// frame, which are linear in these (and their rates); in theta-space that map depends on
    /// the pose.
    BoneVelocity,
    /// `u = [theta[t], omega_j, v_j ...]` (see [`DynamicInput::BoneVelocity`]), `m = D + 6K`.
    PoseBoneVelocity,
    /// `u = [theta[t], (theta[t] - theta[t-1]) / dt, theta_a[t] theta_b[t] (a <= b, row by
    /// row)]`, `m = 2D + D(D+1)/2`: [`DynamicInput::PoseVelocity`] with the quadratic pose
    /// monomials, so that the model's steady state at a held pose can be quadratic in the pose
    /// like the static polynomials.
    Pose2Velocity,
    /// `u = [theta[t], (theta[t] - theta[t-1]) / dt, (theta[t] - 2 theta[t-1] + theta[t-2]) /
    /// dt^2]`, `m = 3D` (before the clip the pose is held: `theta[-2] = theta[-1] = theta[0]`):
    /// the acceleration lets `D u` answer a sudden stop in the frame it happens.
    PoseVelocityAcceleration,
}

/// The joints whose bone motion [`DynamicInput::BoneVelocity`] feeds: every joint driven by at
/// least one DOF, ascending. (A joint without a DOF moves rigidly with its parent: its body
/// velocity is a constant linear map of the parent's.)
pub fn moving_joints(skeleton: &Skeleton) -> impl Iterator<Item = usize> + '_ {
    (0..skeleton.joint_count()).filter(move |&j| skeleton.dofs.iter().any(|d| d.joint == j))
}

/// `log(q)` as a rotation vector (angle times unit axis, `|angle| <= pi`), accurate for small
/// angles (`2 atan2(|v|, w)` rather than `acos(w)`).
#[inline]
fn rotation_vector(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    let (mut v, mut w) = (q.imag(), q.w);
    if w < 0.0 {
        v = -v;
        w = -w;
    }
    let s = v.norm();
    if s == 0.0 {
        return Vector3::zeros();
    }
    v * (2.0 * s.atan2(w) / s)
}

impl DynamicInput {
    /// `m`, the input width, for `skeleton`.
    pub fn width(self, skeleton: &Skeleton) -> usize {
        let dofs = skeleton.dof_count();
        match self {
            DynamicInput::PoseVelocity => 2 * dofs,
            DynamicInput::Velocity => dofs,
            DynamicInput::BoneVelocity => 6 * moving_joints(skeleton).count(),
            DynamicInput::PoseBoneVelocity => dofs + 6 * moving_joints(skeleton).count(),
            DynamicInput::Pose2Velocity => 2 * dofs + dofs * (dofs + 1) / 2,
            DynamicInput::PoseVelocityAcceleration => 3 * dofs,
        }
    }

    /// `m` from the DOF count and the number of distinct joints the DOFs drive (what a
    /// document without the skeleton knows).
    pub fn width_from_counts(self, dofs: usize, moving_joints: usize) -> usize {
        match self {
            DynamicInput::PoseVelocity => 2 * dofs,
            DynamicInput::Velocity => dofs,
            DynamicInput::BoneVelocity => 6 * moving_joints,
            DynamicInput::PoseBoneVelocity => dofs + 6 * moving_joints,
            DynamicInput::Pose2Velocity => 2 * dofs + dofs * (dofs + 1) / 2,
            DynamicInput::PoseVelocityAcceleration => 3 * dofs,
        }
    }

    /// The name in configs and documents: `"pose_velocity"`, `"velocity"`, `"bone_velocity"`,
    /// `"pose_bone_velocity"`.
    pub fn name(self) -> &'static str {
        match self {
            DynamicInput::PoseVelocity => "pose_velocity",
            DynamicInput::Velocity => "velocity",
            DynamicInput::BoneVelocity => "bone_velocity",
            DynamicInput::PoseBoneVelocity => "pose_bone_velocity",
            DynamicInput::Pose2Velocity => "pose2_velocity",
            DynamicInput::PoseVelocityAcceleration => "pose_velocity_acceleration",
        }
    }

    /// True for the inputs the browser runtime (`web/helperbones.js`) computes:
    /// `"pose_velocity"` and `"velocity"`.
    pub fn in_browser(self) -> bool {
        matches!(self, DynamicInput::PoseVelocity | DynamicInput::Velocity)
    }

    /// True when `u` needs the world transforms of the joints (the bone inputs).
    pub fn needs_world(self) -> bool {
        matches!(self, DynamicInput::BoneVelocity | DynamicInput::PoseBoneVelocity)
    }

    /// `u[t]` into `out` (shape `(m,)`) from `prev2 = theta[t-2]`, `prev = theta[t-1]` and
    /// `pose = theta[t]` (each `(D,)`), the world transforms `prev_world` and `world` of `prev`
    /// and `pose` (both `(J,)`, from [`Skeleton::world_transforms`]; only read by the bone
    /// inputs) and the frame time `dt` (s); pass `prev2 = prev = pose` and `prev_world = world`
    /// at the first frame, `prev2 = prev` at the second. Allocates nothing.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn write(
        self,
        skeleton: &Skeleton,
        prev2: &[f64],
        prev: &[f64],
        pose: &[f64],
        prev_world: &[Isometry3<f64>],
        world: &[Isometry3<f64>],
        dt: f64,
        out: &mut [f64],
    ) {
        let inv = 1.0 / dt;
        let d = pose.len();
        let bones = |out: &mut [f64]| {
            for (k, j) in moving_joints(skeleton).enumerate() {
                let (a, b) = (&prev_world[j], &world[j]);
                let w = rotation_vector(&(a.rotation.inverse() * b.rotation)) * inv;
                let v = b
                    .rotation
                    .inverse_transform_vector(&(b.translation.vector - a.translation.vector))
                    * inv;
                out[6 * k..6 * k + 3].copy_from_slice(w.as_slice());
                out[6 * k + 3..6 * k + 6].copy_from_slice(v.as_slice());
            }
        };
        match self {
            DynamicInput::PoseVelocity => {
                out[..d].copy_from_slice(pose);
                for ((o, &a), &b) in out[d..2 * d].iter_mut().zip(pose).zip(prev) {
                    *o = (a - b) * inv;
                }
            }
            DynamicInput::PoseVelocityAcceleration => {
                out[..d].copy_from_slice(pose);
                for ((o, &a), &b) in out[d..2 * d].iter_mut().zip(pose).zip(prev) {
                    *o = (a - b) * inv;
                }
                for (i, o) in out[2 * d..3 * d].iter_mut().enumerate() {
                    *o = ((pose[i] - prev[i]) - (prev[i] - prev2[i])) * inv * inv;
                }
            }
            DynamicInput::Pose2Velocity => {
                out[..d].copy_from_slice(pose);
                for ((o, &a), &b) in out[d..2 * d].iter_mut().zip(pose).zip(prev) {
                    *o = (a - b) * inv;
                }
                let mut k = 2 * d;
                for a in 0..d {
                    for b in a..d {
                        out[k] = pose[a] * pose[b];
                        k += 1;
                    }
                }
            }
            DynamicInput::Velocity => {
                for ((o, &a), &b) in out[..d].iter_mut().zip(pose).zip(prev) {
                    *o = (a - b) * inv;
                }
            }
            DynamicInput::BoneVelocity => bones(out),
            DynamicInput::PoseBoneVelocity => {
                out[..d].copy_from_slice(pose);
                bones(&mut out[d..]);
            }
        }
    }

    /// The inputs of a whole clip, shape `(T, m)`, from its poses, shape `(T, D)`, `dt` apart
    /// (the first frame at rest: velocity 0), exactly as [`Rig::step`] makes them (the same
    /// [`Skeleton::world_transforms`] and [`DynamicInput::write`]).
    pub fn clip_inputs(
        self,
        skeleton: &Skeleton,
        poses: &[f64],
        dt: f64,
    ) -> Result<Vec<f64>, ModelError> {
        let dofs = skeleton.dof_count();
        let m = self.width(skeleton);
        let frames = poses.len().checked_div(dofs).unwrap_or(0);
        let mut u = vec![0.0; frames * m];
        let jn = skeleton.joint_count();
        let (mut prev_world, mut world) =
            (vec![Isometry3::identity(); jn], vec![Isometry3::identity(); jn]);
        for t in 0..frames {
            let pose = &poses[t * dofs..(t + 1) * dofs];
            let prev = if t == 0 { pose } else { &poses[(t - 1) * dofs..t * dofs] };
            let prev2 = if t < 2 { prev } else { &poses[(t - 2) * dofs..(t - 1) * dofs] };
            if self.needs_world() {
                std::mem::swap(&mut prev_world, &mut world);
                skeleton.world_transforms(pose, &mut world)?;
                if t == 0 {
                    prev_world.copy_from_slice(&world);
                }
            }
            let out = &mut u[t * m..(t + 1) * m];
            self.write(skeleton, prev2, prev, pose, &prev_world, &world, dt, out);
        }
        Ok(u)
    }
}

/// The helper channel an output of a [`DynamicController`] is added to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelRef {
    /// Helper `h`.
    pub helper: u32,
    /// Channel `0..6` of `[dtx, dty, dtz, wx, wy, wz]`.
    pub channel: u8,
}

/// A stable linear state-space model whose outputs are added to helper channels (see the
/// module doc for the equations and the input).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicController {
    /// The frame time the model was identified at (s).
    pub dt: f64,
    /// What `u` is.
    pub input: DynamicInput,
    /// Where each output goes, shape `(p,)`.
    pub outputs: Vec<ChannelRef>,
    /// `n`, the state dimension (the model's rank).
    pub states: usize,
    /// `A`, shape `(n, n)`, spectral radius below 1.
    pub a: Vec<f64>,
    /// `B`, shape `(n, m)`.
    pub b: Vec<f64>,
    /// `C`, shape `(p, n)`.
    pub c: Vec<f64>,
    /// `D`, shape `(p, m)`.
    pub d: Vec<f64>,
}

impl DynamicController {
    /// `m` for `skeleton`.
    pub fn input_width(&self, skeleton: &Skeleton) -> usize {
        self.input.width(skeleton)
    }

    /// Checks the shapes, the output channels, finiteness and stability (spectral radius of
    /// `A` below 1) for a rig of `helpers` helpers whose skeleton gives `m` inputs
    /// ([`DynamicController::input_width`]); errors name controller `g`.
    pub fn validate(&self, g: usize, helpers: usize, m: usize) -> Result<(), ModelError> {
        let (n, p) = (self.states, self.outputs.len());
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(ModelError::Invalid(format!(
                "dynamic controller {g}: dt {} must be finite and > 0",
                self.dt
            )));
        }
        for (name, v, len) in [
            ("A", &self.a, n * n),
            ("B", &self.b, n * m),
            ("C", &self.c, p * n),
            ("D", &self.d, p * m),
        ] {
            if v.len() != len {
                return Err(ModelError::Count {
                    what: format!("dynamic controller {g}: entries of {name}"),
                    expected: len,
                    found: v.len(),
                });
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(ModelError::Invalid(format!(
                    "dynamic controller {g}: {name}[{i}] is not finite"
                )));
            }
        }
        for (o, r) in self.outputs.iter().enumerate() {
            if r.helper as usize >= helpers || r.channel >= 6 {
                return Err(ModelError::Invalid(format!(
                    "dynamic controller {g}: output {o} goes to helper {} channel {}, out of \
                     range ({helpers} helpers, 6 channels)",
                    r.helper, r.channel
                )));
            }
        }
        let rho = spectral_radius(n, &self.a);
        if !(rho < 1.0) {
            return Err(ModelError::Invalid(format!(
                "dynamic controller {g}: A has spectral radius {rho} (must be below 1: unstable)"
            )));
        }
        Ok(())
    }
}

/// The spectral radius `max |lambda_i(A)|` of `A` (shape `(n, n)`, row-major), from the real
/// Schur form (Francis QR iteration, nalgebra). If that does not converge, the spectral norm
/// `|A|_2 >= max |lambda_i|` (an upper bound) is returned.
pub fn spectral_radius(n: usize, a: &[f64]) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let m = DMatrix::from_row_slice(n, n, a);
    match nalgebra::Schur::try_new(m.clone(), f64::EPSILON, 1000 * n.max(10)) {
        Some(s) => s.complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max),
        None => m.singular_values().max(),
    }
}

/// The runtime state of a rig's dynamic controllers: the states `x`, the previous pose and
/// scratch. Make it once per rig with [`DynamicState::new`] (it allocates); [`Rig::step`] then
/// allocates nothing.
#[derive(Clone, Debug)]
pub struct DynamicState {
    /// States of every controller, concatenated, shape `(sum n,)`.
    x: Vec<f64>,
    /// Scratch for `A x + B u`, shape `(max n,)`.
    next: Vec<f64>,
    /// Scratch input, shape `(max m,)`.
    u: Vec<f64>,
    /// Outputs of every controller at the last step, concatenated, shape `(sum p,)`.
    y: Vec<f64>,
    /// The channel offsets of the last step, shape `(H,)`.
    offsets: Vec<[f64; 6]>,
    /// `theta[t-1]` and `theta[t-2]`, shape `(D,)` each.
    prev: Vec<f64>,
    prev2: Vec<f64>,
    /// `W_j(theta[t-1])`, shape `(J,)` when a controller has a bone input, else empty.
    prev_world: Vec<Isometry3<f64>>,
    /// False until the first step.
    started: bool,
}

impl DynamicState {
    /// A state at rest (`x = 0`, no previous pose) for `rig`.
    pub fn new(rig: &Rig) -> Self {
        let dofs = rig.skeleton.dof_count();
        let n: usize = rig.dynamics.iter().map(|g| g.states).sum();
        let p: usize = rig.dynamics.iter().map(|g| g.outputs.len()).sum();
        let max_n = rig.dynamics.iter().map(|g| g.states).max().unwrap_or(0);
        let max_m = rig.dynamics.iter().map(|g| g.input_width(&rig.skeleton)).max().unwrap_or(0);
        let bones = rig.dynamics.iter().any(|g| g.input.needs_world());
        DynamicState {
            x: vec![0.0; n],
            next: vec![0.0; max_n],
            u: vec![0.0; max_m],
            y: vec![0.0; p],
            offsets: vec![[0.0; 6]; rig.helpers.len()],
            prev: vec![0.0; dofs],
            prev2: vec![0.0; dofs],
            prev_world: if bones {
                vec![Isometry3::identity(); rig.skeleton.joint_count()]
            } else {
                Vec::new()
            },
            started: false,
        }
    }

    /// Back to rest: `x = 0`, and the next step's velocity is 0.
    pub fn reset(&mut self) {
        self.x.fill(0.0);
        self.y.fill(0.0);
        self.started = false;
    }

    /// The states of every controller, concatenated, shape `(sum n,)`.
    pub fn states(&self) -> &[f64] {
        &self.x
    }

    /// The outputs `y[t]` of every controller at the last step, concatenated, shape `(sum p,)`.
    pub fn outputs(&self) -> &[f64] {
        &self.y
    }

    /// The dynamic channel offsets added to each helper's static channels at the last step,
    /// shape `(H,)`.
    pub fn channel_offsets(&self) -> &[[f64; 6]] {
        &self.offsets
    }

    fn check(&self, rig: &Rig) -> Result<(), ModelError> {
        let n: usize = rig.dynamics.iter().map(|g| g.states).sum();
        let p: usize = rig.dynamics.iter().map(|g| g.outputs.len()).sum();
        let dofs = rig.skeleton.dof_count();
        let max_n = rig.dynamics.iter().map(|g| g.states).max().unwrap_or(0);
        let max_m = rig.dynamics.iter().map(|g| g.input_width(&rig.skeleton)).max().unwrap_or(0);
        let bones = rig.dynamics.iter().any(|g| g.input.needs_world());
        if self.x.len() != n
            || (bones && self.prev_world.len() != rig.skeleton.joint_count())
            || self.y.len() != p
            || self.prev.len() != dofs
            || self.prev2.len() != dofs
            || self.offsets.len() != rig.helpers.len()
            || self.next.len() < max_n
            || self.u.len() < max_m
        {
            return Err(ModelError::Count {
                what: "dynamic state entries (made for another rig)".into(),
                expected: n,
                found: self.x.len(),
            });
        }
        Ok(())
    }
}

/// `out = M v + out` for `M` of shape `(rows, v.len())`, row-major. Each dot product runs on
/// four partial sums (independent chains the CPU overlaps).
#[inline]
fn mul_add(m: &[f64], v: &[f64], out: &mut [f64]) {
    let cols = v.len();
    if cols == 0 {
        return;
    }
    for (o, row) in out.iter_mut().zip(m.chunks_exact(cols)) {
        let mut s = [0.0; 4];
        let (head, tail) = row.split_at(cols / 4 * 4);
        let (vh, vt) = v.split_at(cols / 4 * 4);
        for (a, b) in head.chunks_exact(4).zip(vh.chunks_exact(4)) {
            for l in 0..4 {
                s[l] += a[l] * b[l];
            }
        }
        let mut t = (s[0] + s[1]) + (s[2] + s[3]);
        for (a, b) in tail.iter().zip(vt) {
            t += a * b;
        }
        *o += t;
    }
}

impl Rig {
    /// One frame of the dynamic rig (Mukai & Kuriyama 2016): the helpers' skinning transforms
    /// `S_h` for `pose` (radians, shape `(D,)`), `dt` seconds after the previous call, into
    /// `helper_transforms` (shape `(H,)`), with each helper's channels the static polynomial's
    /// plus the outputs `y = C x + D u` of the dynamic controllers; then `x <- A x + B u`.
    /// See [`crate::dynamic`] for `u`. Without dynamic controllers this is [`Rig::evaluate`].
    /// Allocates nothing; leaves `W_j(theta)` in `ws`.
    pub fn step(
        &self,
        pose: &[f64],
        dt: f64,
        state: &mut DynamicState,
        ws: &mut RigWorkspace,
        helper_transforms: &mut [Isometry3<f64>],
    ) -> Result<(), ModelError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ModelError::Invalid(format!("step: dt {dt} must be finite and > 0")));
        }
        let dofs = self.skeleton.dof_count();
        if pose.len() != dofs {
            return Err(ModelError::PoseLength { expected: dofs, found: pose.len() });
        }
        if helper_transforms.len() != self.helpers.len() {
            return Err(ModelError::Count {
                what: "helper transforms".into(),
                expected: self.helpers.len(),
                found: helper_transforms.len(),
            });
        }
        if !self.controllers.is_empty() && self.controllers.len() != self.helpers.len() {
            return Err(ModelError::Count {
                what: "controllers".into(),
                expected: self.helpers.len(),
                found: self.controllers.len(),
            });
        }
        state.check(self)?;
        let (world, rest_local, bind_inv) = ws.step_parts();
        if world.len() != self.skeleton.joint_count() || rest_local.len() != self.helpers.len() {
            return Err(ModelError::Count {
                what: "workspace bones (made for another rig)".into(),
                expected: self.bone_count(),
                found: world.len() + rest_local.len(),
            });
        }
        self.skeleton.world_transforms(pose, world)?;
        let bones = !state.prev_world.is_empty();
        if !state.started {
            state.prev.copy_from_slice(pose);
            state.prev2.copy_from_slice(pose);
            if bones {
                state.prev_world.copy_from_slice(world);
            }
        }
        for o in state.offsets.iter_mut() {
            *o = [0.0; 6];
        }
        let (mut xs, mut ys) = (0, 0);
        for g in &self.dynamics {
            let (n, m, p) = (g.states, g.input_width(&self.skeleton), g.outputs.len());
            let u = &mut state.u[..m];
            let (p2, p1) = (&state.prev2, &state.prev);
            g.input.write(&self.skeleton, p2, p1, pose, &state.prev_world, world, dt, u);
            let x = &mut state.x[xs..xs + n];
            let y = &mut state.y[ys..ys + p];
            y.fill(0.0);
            mul_add(&g.c, x, y);
            mul_add(&g.d, u, y);
            for (r, v) in g.outputs.iter().zip(y.iter()) {
                state.offsets[r.helper as usize][r.channel as usize] += v;
            }
            let next = &mut state.next[..n];
            next.fill(0.0);
            mul_add(&g.a, x, next);
            mul_add(&g.b, u, next);
            x.copy_from_slice(next);
            xs += n;
            ys += p;
        }
        state.prev2.copy_from_slice(&state.prev);
        state.prev.copy_from_slice(pose);
        if bones {
            state.prev_world.copy_from_slice(world);
        }
        state.started = true;
        for (h, out) in helper_transforms.iter_mut().enumerate() {
            let mut c = match self.controllers.get(h) {
                Some(ctrl) => ctrl.channels(pose),
                None => [0.0; 6],
            };
            for (a, o) in c.iter_mut().zip(&state.offsets[h]) {
                *a += o;
            }
            let parent = self.helpers[h].parent;
            *out = world[parent] * helper_local(&rest_local[h], &c) * bind_inv[h];
        }
        Ok(())
    }
}
