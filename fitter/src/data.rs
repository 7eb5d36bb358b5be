//! The fit input: bind mesh, example values (f32 or f64), the fit examples and the locked
//! primary transforms. Borrowed from a [`rig::Dataset`] or [`rig::MeshSequence`] without
//! copying the example array.
use crate::FitError;
use nalgebra::{Isometry3, Vector3};
use rig::{Dataset, Mesh, MeshSequence, Role, Skeleton};

/// Storage type of example values: `f32` (datasets, the default) or `f64` (exactness tests).
/// Everything is accumulated in `f64`.
pub trait Sample: Copy + Send + Sync + std::fmt::Debug + 'static {
    fn to_f64(self) -> f64;
    fn from_f64(x: f64) -> Self;
}
impl Sample for f32 {
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
}
impl Sample for f64 {
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
}

/// What the fitter fits: `K` examples (a subset of the stored ones) of a mesh with `I` vertices.
#[derive(Clone, Debug)]
pub struct FitData<'a, S: Sample = f32> {
    /// Bind mesh: `u_i`, shape `(I,)`, and triangles (1-rings for insertion and smoothing).
    pub bind: &'a Mesh,
    /// Stored example values, shape `(K_all, I, 3)`: offsets `v_ik - u_i` when `absolute` is
    /// false (datasets), positions `v_ik` when true (mesh sequences).
    pub values: &'a [S],
    /// Whether `values` are absolute positions (true) or offsets from the bind mesh (false).
    pub absolute: bool,
    /// The fit examples: indices into the first axis of `values`, shape `(K,)`.
    pub examples: Vec<usize>,
    /// Primary skeleton (`None` for plain decomposition).
    pub skeleton: Option<&'a Skeleton>,
    /// Rest-to-pose transforms `S_jk` of the primary joints for the fit examples, shape `(K, J)`
    /// (row `k` belongs to `examples[k]`); empty for plain decomposition.
    pub primary: Vec<Isometry3<f64>>,
}

impl<'a> FitData<'a, f32> {
    /// The `Role::Train` examples of `dataset`.
    pub fn from_dataset(dataset: &'a Dataset) -> Result<Self, FitError> {
        Self::with_examples(dataset, dataset.with_role(Role::Train))
    }

    /// The given examples of `dataset` (indices into its examples).
    pub fn with_examples(dataset: &'a Dataset, examples: Vec<usize>) -> Result<Self, FitError> {
        let d = dataset.dof_count();
        if dataset.poses.len() != dataset.example_count() * d {
            return Err(FitError::Shape {
                what: "pose values (examples x DOFs)".into(),
                expected: dataset.example_count() * d,
                found: dataset.poses.len(),
            });
        }
        FitData::new(&dataset.bind, &dataset.skeleton, &dataset.poses, &dataset.offsets, examples)
    }

    /// All frames of a mesh sequence (absolute positions), for plain decomposition.
    pub fn from_sequence(seq: &'a MeshSequence) -> Result<Self, FitError> {
        FitData::from_positions(&seq.rest, &seq.frames)
    }
}

impl<'a, S: Sample> FitData<'a, S> {
    /// Helper-mode data: `offsets` `(K_all, I, 3)` from `bind`, `poses` `(K_all, D)`, fit on
    /// `examples`. Computes the primary transforms and checks shapes and finiteness.
    pub fn new(
        bind: &'a Mesh,
        skeleton: &'a Skeleton,
        poses: &'a [f64],
        offsets: &'a [S],
        examples: Vec<usize>,
    ) -> Result<Self, FitError> {
        skeleton
            .validate()
            .map_err(|e| FitError::Input { what: "skeleton", reason: e.to_string() })?;
        if skeleton.joint_count() == 0 {
            return Err(FitError::NoJoint);
        }
        if skeleton.dof_count() == 0 {
            return Err(FitError::NoDof);
        }
        let d = skeleton.dof_count();
        let all = poses.len() / d;
        let mut data = FitData {
            bind,
            values: offsets,
            absolute: false,
            examples,
            skeleton: Some(skeleton),
            primary: Vec::new(),
        };
        data.check(all)?;
        let rest_inv: Vec<_> =
            skeleton.rest_world_transforms().iter().map(|t| t.inverse()).collect();
        let jn = skeleton.joint_count();
        let mut primary = vec![Isometry3::identity(); data.examples.len() * jn];
        for (kk, &k) in data.examples.iter().enumerate() {
            let pose = &poses[k * d..(k + 1) * d];
            if let Some(c) = pose.iter().position(|x| !x.is_finite()) {
                return Err(FitError::Pose {
                    example: k,
                    message: format!("DOF {c} is not finite"),
                });
            }
            skeleton
                .skinning_transforms(pose, &rest_inv, &mut primary[kk * jn..(kk + 1) * jn])
                .map_err(|e| FitError::Pose { example: k, message: e.to_string() })?;
        }
        data.primary = primary;
        Ok(data)
    }

    /// Plain-mode data: absolute positions `(F, I, 3)` of every frame, rest mesh `rest`.
    pub fn from_positions(rest: &'a Mesh, positions: &'a [S]) -> Result<Self, FitError> {
        let n = rest.vertex_count() * 3;
        if n == 0 {
            return Err(FitError::NoVertex);
        }
        let all = positions.len() / n;
        let mut data = FitData {
            bind: rest,
            values: positions,
            absolute: true,
            examples: (0..all).collect(),
            skeleton: None,
            primary: Vec::new(),
        };
        data.check(all)?;
        Ok(data)
    }

    fn check(&mut self, all: usize) -> Result<(), FitError> {
        let i = self.bind.vertex_count();
        if i == 0 {
            return Err(FitError::NoVertex);
        }
        if self.values.len() != all * i * 3 {
            return Err(FitError::Shape {
                what: "example values (examples x vertices x 3)".into(),
                expected: all * i * 3,
                found: self.values.len(),
            });
        }
        for (v, p) in self.bind.positions.iter().enumerate() {
            if !p.iter().all(|x| x.is_finite()) {
                return Err(FitError::NonFiniteRest { vertex: v });
            }
        }
        for &k in &self.examples {
            if k >= all {
                return Err(FitError::ExampleIndex { example: k, count: all });
            }
            let s = &self.values[k * i * 3..(k + 1) * i * 3];
            if let Some(p) = s.iter().position(|x| !x.to_f64().is_finite()) {
                return Err(FitError::NonFinite { example: k, vertex: p / 3 });
            }
        }
        Ok(())
    }

    /// `I`.
    #[inline]
    pub fn vertex_count(&self) -> usize {
        self.bind.vertex_count()
    }
    /// `K`, the number of fit examples.
    #[inline]
    pub fn example_count(&self) -> usize {
        self.examples.len()
    }
    /// `J` (0 in plain mode).
    #[inline]
    pub fn joint_count(&self) -> usize {
        self.skeleton.map(|s| s.joint_count()).unwrap_or(0)
    }
    /// Stored values of fit example `kk` (an index into `examples`), shape `(I, 3)`.
    #[inline]
    pub fn example_values(&self, kk: usize) -> &'a [S] {
        let n = self.vertex_count() * 3;
        let k = self.examples[kk];
        &self.values[k * n..(k + 1) * n]
    }
    /// `v_ik` of fit example `kk`, in f64.
    #[inline(always)]
    pub fn position(&self, kk: usize, i: usize) -> Vector3<f64> {
        let s = &self.example_values(kk)[i * 3..i * 3 + 3];
        target(s, &self.bind.positions[i], self.absolute)
    }
    /// Primary transforms of fit example `kk`, shape `(J,)`.
    #[inline]
    pub fn primary_of(&self, kk: usize) -> &[Isometry3<f64>] {
        let j = self.joint_count();
        &self.primary[kk * j..(kk + 1) * j]
    }
    /// Writes `v_ik` in f64 for the vertices `rows` and the fit examples `k0..k1` into `out`,
    /// shape `(k1 - k0, R, 3)` (row-major, `R = rows.len()`); with `norms` (shape `(R,)`) also
    /// adds `|v_ik|^2` to it. The blocked passes over the examples feed their GEMMs with this.
    pub(crate) fn gather(
        &self,
        rows: &[usize],
        k0: usize,
        k1: usize,
        out: &mut [f64],
        mut norms: Option<&mut [f64]>,
    ) {
        let m = rows.len();
        if m == 0 {
            return;
        }
        let u = &self.bind.positions;
        // The rows' span in an example, prefetched `AHEAD` examples early: the pass reads short
        // runs far apart (one per example), which the hardware prefetchers do not follow.
        const AHEAD: usize = 2;
        let (lo, hi) = (3 * rows[0], 3 * rows[m - 1] + 3);
        for k in k0..k1 {
            if k + AHEAD < self.example_count() {
                prefetch(&self.example_values(k + AHEAD)[lo..hi]);
            }
            let vals = self.example_values(k);
            let o = &mut out[(k - k0) * 3 * m..(k - k0 + 1) * 3 * m];
            for (ri, &i) in rows.iter().enumerate() {
                let v = target(&vals[i * 3..i * 3 + 3], &u[i], self.absolute);
                o[3 * ri] = v.x;
                o[3 * ri + 1] = v.y;
                o[3 * ri + 2] = v.z;
                if let Some(n) = norms.as_deref_mut() {
                    n[ri] += v.x * v.x + v.y * v.y + v.z * v.z;
                }
            }
        }
    }
    /// Mesh height (Y extent), the scale errors are quoted against.
    pub fn height(&self) -> f64 {
        self.bind.height()
    }
}

/// Hints the cache to load `s` (every 64-byte line of it).
#[inline(always)]
pub(crate) fn prefetch<S>(s: &[S]) {
    #[cfg(target_arch = "x86_64")]
    {
        let bytes = std::mem::size_of_val(s);
        let p = s.as_ptr() as *const i8;
        let mut o = 0;
        while o < bytes {
            // SAFETY: `p + o` lies within `s`; a prefetch has no other effect.
            #[allow(unused_unsafe)]
            unsafe {
                std::arch::x86_64::_mm_prefetch(p.add(o), std::arch::x86_64::_MM_HINT_T0);
            }
            o += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = s;
}

/// `v = u + s` (offsets) or `v = s` (absolute), in f64.
#[inline(always)]
pub(crate) fn target<S: Sample>(s: &[S], u: &Vector3<f64>, absolute: bool) -> Vector3<f64> {
    let v = Vector3::new(s[0].to_f64(), s[1].to_f64(), s[2].to_f64());
    if absolute {
        v
    } else {
        v + u
    }
}
