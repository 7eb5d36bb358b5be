//! Datasets: a bind mesh, a primary skeleton and `K` examples (pose, deformed shape, role), and,
//! for a dataset of motion clips, each example's clip and frame ([`Sequence`]).
use crate::error::ModelError;
use crate::mesh::Mesh;
use crate::skeleton::Skeleton;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// What an example is for. The fit sees only `Train`; `Validation` chooses hyper-parameters
/// (the LASSO's lambda); `Test` is held out for the reported error.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Train,
    Validation,
    Test,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Train => "train",
            Role::Validation => "validation",
            Role::Test => "test",
        }
    }
}

/// How the generator's solve of one example ended.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExampleStatus {
    /// The relative residual reached the tolerance.
    pub converged: bool,
    /// Final relative residual `|f| / |f_ref|`.
    pub residual: f64,
    /// Solver iterations taken.
    pub iterations: u32,
    /// Elements with `det F <= 0` at the end.
    pub inverted: u32,
}

/// One solved example: the generator's result for pose `k`, as the chunk files store it and
/// the dataset is assembled from.
#[derive(Clone, Debug, PartialEq)]
pub struct SolvedPose {
    /// Example index `k`.
    pub pose: usize,
    /// Solver status.
    pub status: ExampleStatus,
    /// Offsets from the bind position, shape `(I, 3)`.
    pub offsets: Vec<f32>,
}

impl Default for ExampleStatus {
    fn default() -> Self {
        ExampleStatus { converged: true, residual: 0.0, iterations: 0, inverted: 0 }
    }
}

/// Where a dataset came from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The generator's whole configuration, as written (JSON), or `null`.
    pub generator: serde_json::Value,
    /// The sampling seed.
    pub seed: u64,
    /// `helperbones` version that wrote it.
    pub tool_version: String,
}

/// Where an example lies in a dataset of motion clips: clip `clip`, frame `frame` (frame `f` is
/// at time `f / fps`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ClipRef {
    pub clip: u32,
    pub frame: u32,
}

/// The sequences of a dataset of motion clips: the frame rate and each example's clip and
/// frame. Every clip has one role (train, validation and test clips share no frame) and its
/// examples, in example order, are its frames `0, 1, 2, ...`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sequence {
    /// Frames per second (the time step is `1 / fps`).
    pub fps: f64,
    /// Clip and frame of each example, shape `(K,)`.
    pub frames: Vec<ClipRef>,
}

impl Sequence {
    /// Checks the sequence against the examples' `roles`: one entry per example, `fps` finite
    /// and positive, every clip in one role, its frames consecutive from 0 in example order.
    /// The error names the example and the clip.
    pub fn check(&self, roles: &[Role]) -> Result<(), String> {
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(format!("fps {} must be finite and > 0", self.fps));
        }
        if self.frames.len() != roles.len() {
            return Err(format!("{} clip frames for {} examples", self.frames.len(), roles.len()));
        }
        // Per clip: (role, next frame expected, first example).
        let mut seen: std::collections::BTreeMap<u32, (Role, u32, usize)> = Default::default();
        for (k, (cf, &role)) in self.frames.iter().zip(roles).enumerate() {
            match seen.get_mut(&cf.clip) {
                None => {
                    if cf.frame != 0 {
                        return Err(format!(
                            "example {k}: clip {} starts at frame {}, not 0 (its frames must be consecutive)",
                            cf.clip, cf.frame
                        ));
                    }
                    seen.insert(cf.clip, (role, 1, k));
                }
                Some((r, next, first)) => {
                    if *r != role {
                        return Err(format!(
                            "example {k}: clip {} is in two roles ({} at example {first}, {} here): train, validation and test clips must not share frames",
                            cf.clip,
                            r.as_str(),
                            role.as_str()
                        ));
                    }
                    if cf.frame != *next {
                        return Err(format!(
                            "example {k}: clip {} has frame {} after frame {} (its frames must be consecutive)",
                            cf.clip,
                            cf.frame,
                            *next - 1
                        ));
                    }
                    *next += 1;
                }
            }
        }
        Ok(())
    }

    /// Number of distinct clips.
    pub fn clip_count(&self) -> usize {
        let mut c: Vec<u32> = self.frames.iter().map(|f| f.clip).collect();
        c.sort_unstable();
        c.dedup();
        c.len()
    }
}

/// Bind mesh + skeleton + `K` examples.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// Bind mesh: `u_i`, shape `(I,)`, and its triangles.
    pub bind: Mesh,
    /// Primary skeleton with `D` DOFs, in its bind pose (all DOFs 0) when skinned to `bind`.
    pub skeleton: Skeleton,
    /// Poses `theta_kd` in radians, shape `(K, D)`.
    pub poses: Vec<f64>,
    /// Offsets `v_ik - u_i` as stored (float32, as in the VAT texture), shape `(K, I, 3)`.
    pub offsets: Vec<f32>,
    /// Role of each example, shape `(K,)`.
    pub roles: Vec<Role>,
    /// Solver status of each example, shape `(K,)`.
    pub status: Vec<ExampleStatus>,
    pub provenance: Provenance,
    /// Clip and frame of each example, for a dataset of motion clips; `None` for a static one.
    pub sequence: Option<Sequence>,
}

impl Dataset {
    /// `K`.
    pub fn example_count(&self) -> usize {
        self.roles.len()
    }
    /// `I`.
    pub fn vertex_count(&self) -> usize {
        self.bind.vertex_count()
    }
    /// `D`.
    pub fn dof_count(&self) -> usize {
        self.skeleton.dof_count()
    }
    /// `theta_k`, shape `(D,)`.
    pub fn pose(&self, k: usize) -> &[f64] {
        let d = self.dof_count();
        &self.poses[k * d..(k + 1) * d]
    }
    /// Offsets of example `k`, shape `(I, 3)`.
    pub fn offsets_of(&self, k: usize) -> &[f32] {
        let n = self.vertex_count() * 3;
        &self.offsets[k * n..(k + 1) * n]
    }
    /// `v_ik = u_i + offset_ik`, computed in f64.
    pub fn position(&self, k: usize, i: usize) -> Vector3<f64> {
        let o = &self.offsets_of(k)[i * 3..i * 3 + 3];
        self.bind.positions[i] + Vector3::new(o[0] as f64, o[1] as f64, o[2] as f64)
    }
    /// All `v_ik` of example `k` into `out`, shape `(I,)`.
    pub fn positions_into(&self, k: usize, out: &mut [Vector3<f64>]) {
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.position(k, i);
        }
    }
    /// Indices of the examples with `role`, ascending.
    pub fn with_role(&self, role: Role) -> Vec<usize> {
        (0..self.example_count()).filter(|&k| self.roles[k] == role).collect()
    }
    /// Counts of `(train, validation, test)` examples.
    pub fn role_counts(&self) -> (usize, usize, usize) {
        let c = |r| self.roles.iter().filter(|&&x| x == r).count();
        (c(Role::Train), c(Role::Validation), c(Role::Test))
    }

    /// Checks every count and that every value is finite. The error names the element.
    pub fn validate(&self) -> Result<(), ModelError> {
        self.bind.validate()?;
        self.skeleton.validate()?;
        let (k, i, d) = (self.example_count(), self.vertex_count(), self.dof_count());
        let count = |what: &str, expected, found| {
            if expected != found {
                Err(ModelError::Count { what: what.into(), expected, found })
            } else {
                Ok(())
            }
        };
        count("pose values (examples x dofs)", k * d, self.poses.len())?;
        count("offset values (examples x vertices x 3)", k * i * 3, self.offsets.len())?;
        count("example statuses", k, self.status.len())?;
        if let Some(seq) = &self.sequence {
            seq.check(&self.roles).map_err(ModelError::Invalid)?;
        }
        if let Some(p) = self.poses.iter().position(|x| !x.is_finite()) {
            return Err(ModelError::Invalid(format!(
                "example {}: DOF {} ({}) is not finite",
                p / d.max(1),
                p % d.max(1),
                self.skeleton.dof_name(p % d.max(1))
            )));
        }
        if let Some(p) = self.offsets.iter().position(|x| !x.is_finite()) {
            return Err(ModelError::Invalid(format!(
                "example {}: vertex {} is not finite",
                p / (3 * i),
                (p / 3) % i
            )));
        }
        Ok(())
    }
}

/// A mesh sequence without a skeleton (the input of plain skinning decomposition): a rest mesh
/// and `F` frames of absolute positions, as read from OBJ + NPY.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshSequence {
    /// Rest mesh: `u_i`, shape `(I,)`; may have no triangles.
    pub rest: Mesh,
    /// Absolute positions `v_ik`, shape `(F, I, 3)`, float32 (accumulate in f64).
    pub frames: Vec<f32>,
}

impl MeshSequence {
    /// `F` (= `K`).
    pub fn frame_count(&self) -> usize {
        let n = self.rest.vertex_count() * 3;
        self.frames.len().checked_div(n).unwrap_or(0)
    }
    /// Frame `k`, shape `(I, 3)`.
    pub fn frame(&self, k: usize) -> &[f32] {
        let n = self.rest.vertex_count() * 3;
        &self.frames[k * n..(k + 1) * n]
    }
}
