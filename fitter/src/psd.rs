//! Pose space deformation (PSD): the scattered-data-interpolation baseline that Mukai 2015's
//! discussion sets against helper bones (J. P. Lewis, M. Cordner, N. Fong, "Pose Space
//! Deformation: A Unified Approach to Shape Interpolation and Skeleton-Driven Deformation",
//! SIGGRAPH 2000). Radial basis functions over the DOF space interpolate per-vertex corrective
//! offsets in the bind (rest) space, and linear blend skinning on the primaries poses the
//! corrected rest mesh. Numeric kernel: no I/O.
//!
//! ## Corrective offsets (Lewis et al. 2000, section 4: "the correction is applied in the rest
//! pose, before skinning")
//! With the primaries-only LBS weights `w_ij` (those of [`crate::eval::lbs_baseline`]), the
//! blended transform of vertex `i` in training example `k` is the 3x4 affine
//! `A_ik = sum_j w_ij S_jk = [M_ik | t_ik]`. The offset `delta_ik` with
//! `A_ik (u_i + delta_ik) = v_ik` is `delta_ik = M_ik^-1 (v_ik - A_ik u_i)`. A convex blend of
//! rotations has singular values at most 1; when `|det M_ik| < 1e-6` (the blend of nearly
//! opposite rotations, where LBS collapses) the inverse is replaced by the Moore-Penrose
//! pseudo-inverse with singular values below `1e-6` dropped: the smallest offset that brings
//! `A_ik (u_i + delta)` closest to `v_ik`. Such vertices are counted in
//! [`PsdModel::singular`].
//!
//! ## Interpolation over the DOFs (Lewis et al. 2000, section 4, equation 4)
//! DOFs are normalised by their limits, `x_d = (theta_d - lower_d) / (upper_d - lower_d)`, so one
//! kernel width fits every DOF. The Gaussian kernel `phi(r) = exp(-r^2 / (2 sigma^2))` is centred
//! at `M` of the `N` training poses `x_m`, chosen by farthest-point sampling in normalised DOF
//! space (from the first training example; ties to the lower index): all of them when
//! `N <= centres`. The coefficients `c` (shape `(M, 3I)`) are the ridge-regularised least squares
//! over *all* `N` training poses (the subset-of-regressors form):
//! `c = argmin |Phi c - Delta|^2 + lambda s |c|^2`, i.e. `(Phi^T Phi + lambda s I) c =
//! Phi^T Delta`, with `Phi_km = phi(|x_k - x_m|)` (shape `(N, M)`), `Delta` the offsets (shape
//! `(N, 3I)`) and `s = tr(Phi^T Phi) / M` making `lambda` scale-free. With every training pose a
//! centre (`M = N`, `Phi` square and invertible) and `lambda = 0` this is plain interpolation,
//! `Phi c = Delta`: PSD reproduces its training poses exactly. It is solved through the
//! eigendecomposition `Phi^T Phi = V D V^T`, computed once per `sigma` and reused for every
//! `lambda`: `c = V (D + lambda s)^-1 V^T Phi^T Delta` (at `lambda = 0`, eigenvalues below
//! `1e-13 max D` are dropped: the pseudo-inverse).
//!
//! `sigma` and `lambda` are chosen from the candidate grids of [`PsdConfig`] by the RMSE of the
//! posed vertices on the validation examples (ties to the first candidate, sigmas outer).
//!
//! Memory: `Delta` (`N x 3I`, 6.5 GiB at Miranda's 20,000 examples of 14,468 vertices) is never
//! held whole. `Phi^T Delta` is built 32 vertices at a time (their offsets for all `N` examples,
//! then one product per sigma), and the validation score poses 16 examples at a time, so the fit
//! holds `M x 3I` values per sigma beside the dataset (the blocks are made 64 at a time, their
//! products copied into those and freed).
//!
//! ## Runtime ([`PsdModel::deform`]; Lewis et al. 2000, equation 4, then LBS)
//! For a pose: `x` normalised, `phi_m = phi(|x - x_m|)`, `delta_i = sum_m phi_m c_mi`, then
//! `v_i = sum_j w_ij S_j (u_i + delta_i)`. Allocation-free with a [`PsdWorkspace`]. Its data is
//! the centres, the coefficients, the normalisation and the weights ([`PsdModel::runtime_bytes`]).
use crate::affine::{apply, to34, T34};
use crate::FitError;
use nalgebra::{DMatrix, Isometry3, Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;
use rig::runtime::{skin, BoneMatrix};
use rig::{Dataset, Skeleton, SparseWeights};
use serde::{Deserialize, Serialize};

/// Below this `|det M_ik|` the blended transform counts as singular (see the module doc).
const SINGULAR_DET: f64 = 1e-6;

/// The PSD baseline's fit: centres and the candidate grids of `sigma` and `lambda`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PsdConfig {
    /// Cap on the number of RBF centres `M` (farthest-point samples of the training poses; all
    /// of them when there are fewer). Runtime cost and memory grow with it. Default: 256.
    pub centres: usize,
    /// Candidate Gaussian widths `sigma` in normalised DOF units (each DOF's range is 1).
    /// Default: [0.1, 0.2, 0.4, 0.8, 1.6].
    pub sigmas: Vec<f64>,
    /// Candidate regularisations `lambda`, relative to the mean eigenvalue of `Phi^T Phi`
    /// (0: none). Default: [0, 1e-9, 1e-7, 1e-5, 1e-3, 1e-1].
    pub lambdas: Vec<f64>,
}

impl Default for PsdConfig {
    fn default() -> Self {
        PsdConfig {
            centres: 256,
            sigmas: vec![0.1, 0.2, 0.4, 0.8, 1.6],
            lambdas: vec![0.0, 1e-9, 1e-7, 1e-5, 1e-3, 1e-1],
        }
    }
}

impl PsdConfig {
    /// Checks the values, naming a bad one `<table>.<key>` (`table` is the dotted key of the
    /// table, e.g. `eval.psd_fit`).
    pub fn validate_at(&self, table: &str) -> Result<(), FitError> {
        if self.centres == 0 {
            return Err(FitError::config(
                format!("{table}.centres"),
                "must be at least 1, found 0",
            ));
        }
        if self.sigmas.is_empty() {
            return Err(FitError::config(
                format!("{table}.sigmas"),
                "must list at least one width",
            ));
        }
        if let Some(s) = self.sigmas.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(FitError::config(
                format!("{table}.sigmas"),
                format!("every width must be finite and > 0, found {s}"),
            ));
        }
        if self.lambdas.is_empty() {
            return Err(FitError::config(
                format!("{table}.lambdas"),
                "must list at least one value",
            ));
        }
        if let Some(l) = self.lambdas.iter().find(|l| !(l.is_finite() && **l >= 0.0)) {
            return Err(FitError::config(
                format!("{table}.lambdas"),
                format!("every value must be finite and >= 0, found {l}"),
            ));
        }
        Ok(())
    }
}

/// One candidate of the grid and its validation RMSE (metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PsdCandidate {
    pub sigma: f64,
    pub lambda: f64,
    pub validation_rmse: f64,
}

/// A fitted PSD baseline: everything [`PsdModel::deform`] needs.
#[derive(Clone, Debug, PartialEq)]
pub struct PsdModel {
    /// The primary skeleton (`J` joints, `D` DOFs).
    pub skeleton: Skeleton,
    /// Bind positions `u_i`, shape `(I,)`.
    pub bind: Vec<Vector3<f64>>,
    /// Primaries-only LBS weights over bones `0..J`.
    pub weights: SparseWeights,
    /// Chosen Gaussian width (normalised DOF units).
    pub sigma: f64,
    /// Chosen regularisation (relative, see [`PsdConfig::lambdas`]).
    pub lambda: f64,
    /// Lower DOF limits (radians), shape `(D,)`.
    pub lower: Vec<f64>,
    /// `1 / (upper - lower)` per DOF (1 for a DOF with equal limits), shape `(D,)`.
    pub inv_range: Vec<f64>,
    /// The centres in normalised DOF space, shape `(M, D)`.
    pub centres: Vec<f64>,
    /// The dataset examples the centres are, shape `(M,)`.
    pub centre_examples: Vec<usize>,
    /// RBF coefficients of the rest-space offsets, shape `(M, I, 3)` (metres).
    pub coefficients: Vec<f64>,
    /// The grid with each candidate's validation RMSE, sigmas outer.
    pub candidates: Vec<PsdCandidate>,
    /// Validation RMSE of the chosen candidate (metres).
    pub validation_rmse: f64,
    /// Training (example, vertex) pairs whose blended transform was singular (pseudo-inverse).
    pub singular: usize,
}

/// Scratch of [`PsdModel::deform`]: make it once per model, reuse it for every pose.
#[derive(Clone, Debug)]
pub struct PsdWorkspace {
    x: Vec<f64>,
    phi: Vec<f64>,
    offsets: Vec<f64>,
    rest: Vec<Vector3<f64>>,
    rest_inv: Vec<Isometry3<f64>>,
    transforms: Vec<Isometry3<f64>>,
    matrices: Vec<BoneMatrix>,
}

impl PsdWorkspace {
    /// Scratch for `model`.
    pub fn new(model: &PsdModel) -> Self {
        let jn = model.skeleton.joint_count();
        PsdWorkspace {
            x: vec![0.0; model.lower.len()],
            phi: vec![0.0; model.centre_count()],
            offsets: vec![0.0; model.bind.len() * 3],
            rest: model.bind.clone(),
            rest_inv: model.skeleton.rest_world_transforms().iter().map(|t| t.inverse()).collect(),
            transforms: vec![Isometry3::identity(); jn],
            matrices: vec![BoneMatrix::default(); jn],
        }
    }
}

impl PsdModel {
    /// `M`.
    pub fn centre_count(&self) -> usize {
        self.centre_examples.len()
    }

    /// Bytes of the runtime data at 8 bytes per float and 4 per index: centres `M D`,
    /// coefficients `3 M I`, normalisation `2 D`, `sigma`, and the weights (`I K` bone indices
    /// and weights). The bind mesh and skeleton, which a rig needs too, are not counted.
    pub fn runtime_bytes(&self) -> usize {
        8 * (self.centres.len() + self.coefficients.len() + 2 * self.lower.len() + 1)
            + weights_bytes(&self.weights)
    }

    /// Posed positions for `pose` (radians, shape `(D,)`) into `out`, shape `(I,)`: RBF offsets,
    /// then LBS (module doc, "Runtime"). Allocates nothing.
    pub fn deform(
        &self,
        pose: &[f64],
        ws: &mut PsdWorkspace,
        out: &mut [Vector3<f64>],
    ) -> Result<(), FitError> {
        let d = self.lower.len();
        let iv = self.bind.len();
        if pose.len() != d {
            return Err(FitError::Shape {
                what: "PSD pose (DOFs)".into(),
                expected: d,
                found: pose.len(),
            });
        }
        if out.len() != iv || ws.offsets.len() != 3 * iv || ws.phi.len() != self.centre_count() {
            return Err(FitError::Shape {
                what: "PSD output positions (workspace made for another model?)".into(),
                expected: iv,
                found: out.len(),
            });
        }
        for (x, ((p, lo), s)) in
            ws.x.iter_mut().zip(pose.iter().zip(&self.lower).zip(&self.inv_range))
        {
            *x = (p - lo) * s;
        }
        let g = 0.5 / (self.sigma * self.sigma);
        for (phi, c) in ws.phi.iter_mut().zip(self.centres.chunks_exact(d.max(1))) {
            let r2: f64 = ws.x.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum();
            *phi = (-r2 * g).exp();
        }
        ws.offsets.fill(0.0);
        for (&phi, row) in ws.phi.iter().zip(self.coefficients.chunks_exact(3 * iv)) {
            for (o, c) in ws.offsets.iter_mut().zip(row) {
                *o += phi * c;
            }
        }
        for (i, r) in ws.rest.iter_mut().enumerate() {
            let o = &ws.offsets[3 * i..3 * i + 3];
            *r = self.bind[i] + Vector3::new(o[0], o[1], o[2]);
        }
        self.skeleton
            .skinning_transforms(pose, &ws.rest_inv, &mut ws.transforms)
            .map_err(|e| FitError::Pose { example: 0, message: e.to_string() })?;
        for (m, t) in ws.matrices.iter_mut().zip(&ws.transforms) {
            *m = BoneMatrix::from_isometry(t);
        }
        skin(&ws.rest, &self.weights, &ws.matrices, out);
        Ok(())
    }
}

/// Bytes of sparse weights at 4 per bone index and 8 per weight.
pub fn weights_bytes(w: &SparseWeights) -> usize {
    4 * w.bones.len() + 8 * w.weights.len()
}

/// The blended transform `A_ik = sum_j w_ij S_jk` of vertex `i` from the bones' `[R | t]`.
fn blend(weights: &SparseWeights, i: usize, bones: &[T34]) -> T34 {
    let mut a = [0.0; 12];
    for (b, w) in weights.vertex(i) {
        if w != 0.0 {
            for (x, y) in a.iter_mut().zip(&bones[b as usize]) {
                *x += w * y;
            }
        }
    }
    a
}

/// `delta = M^-1 (v - A u)` (pseudo-inverse when `|det M| < 1e-6`); whether it was singular.
fn correction(a: &T34, u: &Vector3<f64>, v: &Vector3<f64>) -> (Vector3<f64>, bool) {
    let m = Matrix3::new(a[0], a[1], a[2], a[4], a[5], a[6], a[8], a[9], a[10]);
    let r = v - apply(a, u);
    if m.determinant().abs() >= SINGULAR_DET {
        if let Some(inv) = m.try_inverse() {
            return (inv * r, false);
        }
    }
    let pinv = m.svd(true, true).pseudo_inverse(SINGULAR_DET).unwrap_or_else(|_| Matrix3::zeros());
    (pinv * r, true)
}

/// `[R | t]` of the primaries' skinning transforms of `pose`, shape `(J,)`, into `out`.
fn primary34(
    skeleton: &Skeleton,
    rest_inv: &[Isometry3<f64>],
    pose: &[f64],
    k: usize,
    scratch: &mut [Isometry3<f64>],
    out: &mut [T34],
) -> Result<(), FitError> {
    skeleton
        .skinning_transforms(pose, rest_inv, scratch)
        .map_err(|e| FitError::Pose { example: k, message: e.to_string() })?;
    for (o, t) in out.iter_mut().zip(scratch.iter()) {
        *o = to34(t);
    }
    Ok(())
}

/// Farthest-point sampling of `count` rows of `x` (shape `(N, D)`), starting from row 0, ties to
/// the lower index; all rows in order when `count >= N`.
pub fn farthest_points(x: &[f64], d: usize, count: usize) -> Vec<usize> {
    let n = x.len().checked_div(d).unwrap_or(0);
    if count >= n {
        return (0..n).collect();
    }
    let row = |k: usize| &x[k * d..(k + 1) * d];
    let dist2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum::<f64>();
    let mut picked = Vec::with_capacity(count);
    let mut near = vec![f64::INFINITY; n];
    let mut next = 0usize;
    while picked.len() < count {
        picked.push(next);
        let c = row(next).to_vec();
        let mut best = (f64::NEG_INFINITY, 0usize);
        for k in 0..n {
            near[k] = near[k].min(dist2(row(k), &c));
            if near[k] > best.0 {
                best = (near[k], k);
            }
        }
        next = best.1;
    }
    picked
}

/// Row-major `C (m x n) = op(A) B`, `op(A)` the `m x k` matrix `A` (stored `m x k`) or `A^T`
/// (stored `k x m`) when `a_t`; `B` stored `k x n`.
fn gemm(m: usize, k: usize, n: usize, a: &[f64], a_t: bool, b: &[f64], c: &mut [f64]) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "gemm shapes");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c[..m * n].fill(0.0);
        return;
    }
    let (rsa, csa) = if a_t { (1, m as isize) } else { (k as isize, 1) };
    // SAFETY: the asserts above: `a` holds m x k (or k x m) values, `b` k x n and `c` m x n,
    // row-major with the strides given; `c` does not alias `a` or `b` (distinct borrows).
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            n as isize,
            1,
            0.0,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// Kernel matrix `Phi_km = exp(-|x_k - y_m|^2 / (2 sigma^2))`, shape `(rows(x), rows(y))`.
fn kernel_matrix(x: &[f64], y: &[f64], d: usize, sigma: f64) -> Vec<f64> {
    let g = 0.5 / (sigma * sigma);
    let ny = y.len() / d.max(1);
    let mut out = vec![0.0; (x.len() / d.max(1)) * ny];
    for (row, a) in out.chunks_mut(ny.max(1)).zip(x.chunks_exact(d.max(1))) {
        for (o, b) in row.iter_mut().zip(y.chunks_exact(d.max(1))) {
            let r2: f64 = a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum();
            *o = (-r2 * g).exp();
        }
    }
    out
}

/// One block of vertices' share of `B = Phi^T Delta` in [`fit_psd`]: its columns of each
/// sigma's `B` (shape `(M, 3 * block)`), its singular count and its first non-finite offset
/// (train row, vertex).
struct OffsetBlock {
    products: Vec<Vec<f64>>,
    singular: usize,
    bad: Option<(usize, usize)>,
}

/// What one sigma's solve returns: its candidates, its best lambda's coefficients.
struct SigmaFit {
    candidates: Vec<PsdCandidate>,
    best: usize,
    coefficients: Vec<f64>,
}

/// Fits the PSD baseline on the `train` examples of `ds` (offsets from the primaries-only LBS
/// weights `weights`), choosing `sigma` and `lambda` on the `validation` examples (module doc).
/// `cfg` is checked as the table `eval.psd_fit`. Sigmas run in parallel, results in order: the
/// model does not depend on the thread count.
pub fn fit_psd(
    ds: &Dataset,
    weights: &SparseWeights,
    train: &[usize],
    validation: &[usize],
    cfg: &PsdConfig,
) -> Result<PsdModel, FitError> {
    cfg.validate_at("eval.psd_fit")?;
    let (iv, d, jn) = (ds.vertex_count(), ds.dof_count(), ds.skeleton.joint_count());
    if d == 0 {
        return Err(FitError::NoDof);
    }
    if weights.vertex_count() != iv {
        return Err(FitError::Shape {
            what: "PSD weights (vertices)".into(),
            expected: iv,
            found: weights.vertex_count(),
        });
    }
    weights.validate(iv, jn, 1e-6).map_err(|e| FitError::Input {
        what: "PSD weights (primaries only)",
        reason: e.to_string(),
    })?;
    if train.is_empty() {
        return Err(FitError::TooFewExamples {
            what: "PSD baseline (train examples)",
            needed: 1,
            found: 0,
        });
    }
    if validation.is_empty() {
        return Err(FitError::TooFewExamples {
            what: "PSD baseline (validation examples, to choose sigma and lambda)",
            needed: 1,
            found: 0,
        });
    }
    if let Some(&k) = train.iter().chain(validation).find(|&&k| k >= ds.example_count()) {
        return Err(FitError::ExampleIndex { example: k, count: ds.example_count() });
    }
    let lower: Vec<f64> = ds.skeleton.dofs.iter().map(|f| f.lower).collect();
    let inv_range: Vec<f64> = ds
        .skeleton
        .dofs
        .iter()
        .map(|f| if f.upper > f.lower { 1.0 / (f.upper - f.lower) } else { 1.0 })
        .collect();
    let normalise = |ks: &[usize]| -> Vec<f64> {
        ks.iter()
            .flat_map(|&k| {
                ds.pose(k).iter().zip(&lower).zip(&inv_range).map(|((p, lo), s)| (p - lo) * s)
            })
            .collect()
    };
    let xt = normalise(train);
    let xv = normalise(validation);
    let rest_inv: Vec<_> =
        ds.skeleton.rest_world_transforms().iter().map(|t| t.inverse()).collect();
    let p = 3 * iv;

    let picked = farthest_points(&xt, d, cfg.centres);
    let m = picked.len();
    let centres: Vec<f64> = picked.iter().flat_map(|&r| xt[r * d..(r + 1) * d].to_vec()).collect();
    let n = train.len();
    let nv = validation.len();

    // The primaries' [R | t] of every train and validation example, shape (N, J) and (Nv, J).
    let bones_of = |ks: &[usize]| -> Result<Vec<T34>, FitError> {
        let mut out = vec![[0.0; 12]; ks.len() * jn];
        out.par_chunks_mut(16 * jn.max(1)).zip(ks.par_chunks(16)).try_for_each(|(rows, ks)| {
            let mut scratch = vec![Isometry3::identity(); jn];
            for (row, &k) in rows.chunks_mut(jn.max(1)).zip(ks) {
                primary34(&ds.skeleton, &rest_inv, ds.pose(k), k, &mut scratch, row)?;
            }
            Ok::<(), FitError>(())
        })?;
        Ok(out)
    };
    let train_bones = bones_of(train)?;
    let val_bones = bones_of(validation)?;

    // Per sigma: Phi (N, M) and G = Phi^T Phi (M, M); then B = Phi^T Delta (M, 3I) for every
    // sigma in one pass over the offsets Delta (N, 3I), which are never held whole: they are
    // made a block of vertices at a time (all N examples), and each block's columns of every
    // B are one product. Blocks run in parallel; each writes only its own columns, and the
    // product sums over the N examples in the same order as one product over all columns
    // would, so B does not depend on the thread count.
    let phis: Vec<Vec<f64>> =
        cfg.sigmas.par_iter().map(|&sigma| kernel_matrix(&xt, &centres, d, sigma)).collect();
    let grams: Vec<Vec<f64>> = phis
        .par_iter()
        .map(|phi| {
            let mut g = vec![0.0; m * m];
            gemm(m, n, m, phi, true, phi, &mut g);
            g
        })
        .collect();
    // Blocks of BLOCK vertices, GROUP blocks in parallel at a time: each group's products are
    // copied into B and freed before the next, so B is not held twice.
    const BLOCK: usize = 32;
    const GROUP: usize = 64;
    let nblocks = iv.div_ceil(BLOCK);
    let mut bs = vec![vec![0.0; m * p]; cfg.sigmas.len()];
    let mut singular = 0usize;
    let mut bad: Option<(usize, usize)> = None;
    for g0 in (0..nblocks).step_by(GROUP) {
        let group: Vec<OffsetBlock> = (g0..(g0 + GROUP).min(nblocks))
            .into_par_iter()
            .map(|blk| {
                let (i0, i1) = (blk * BLOCK, ((blk + 1) * BLOCK).min(iv));
                let w = 3 * (i1 - i0);
                let mut delta = vec![0.0; n * w];
                let mut singular = 0usize;
                let mut bad = None;
                for (r, &k) in train.iter().enumerate() {
                    let bones = &train_bones[r * jn..(r + 1) * jn];
                    for i in i0..i1 {
                        let a = blend(weights, i, bones);
                        let (dl, s) = correction(&a, &ds.bind.positions[i], &ds.position(k, i));
                        singular += s as usize;
                        if bad.is_none()
                            && !(dl.x.is_finite() && dl.y.is_finite() && dl.z.is_finite())
                        {
                            bad = Some((r, i));
                        }
                        let o = r * w + 3 * (i - i0);
                        delta[o..o + 3].copy_from_slice(dl.as_slice());
                    }
                }
                let products = phis
                    .iter()
                    .map(|phi| {
                        let mut b = vec![0.0; m * w];
                        gemm(m, n, w, phi, true, &delta, &mut b);
                        b
                    })
                    .collect();
                OffsetBlock { products, singular, bad }
            })
            .collect();
        for (j, block) in group.into_iter().enumerate() {
            singular += block.singular;
            bad = bad.into_iter().chain(block.bad).min();
            let c0 = 3 * (g0 + j) * BLOCK;
            for (b, prod) in bs.iter_mut().zip(block.products) {
                let w = prod.len() / m.max(1);
                for r in 0..m {
                    b[r * p + c0..r * p + c0 + w].copy_from_slice(&prod[r * w..(r + 1) * w]);
                }
            }
        }
    }
    drop(phis);
    if let Some((r, i)) = bad {
        return Err(FitError::NonFinite { example: train[r], vertex: i });
    }

    // Validation RMSE of the posed vertices for coefficients `c`, 16 validation examples at a
    // time (the blended transforms A_ik made as needed, not stored).
    let score = |c: &[f64], sigma: f64| -> f64 {
        let phi_v = kernel_matrix(&xv, &centres, d, sigma);
        let mut dv = vec![0.0; 16 * p];
        let mut e2 = 0.0;
        for (q, ks) in validation.chunks(16).enumerate() {
            let rows = ks.len();
            gemm(rows, m, p, &phi_v[16 * q * m..], false, c, &mut dv);
            for (kk, &k) in ks.iter().enumerate() {
                let v = 16 * q + kk;
                let bones = &val_bones[v * jn..(v + 1) * jn];
                for i in 0..iv {
                    let o = &dv[kk * p + 3 * i..kk * p + 3 * i + 3];
                    let u = ds.bind.positions[i] + Vector3::new(o[0], o[1], o[2]);
                    e2 += (apply(&blend(weights, i, bones), &u) - ds.position(k, i)).norm_squared();
                }
            }
        }
        (e2 / (nv * iv).max(1) as f64).sqrt()
    };
    let fits: Vec<SigmaFit> = cfg
        .sigmas
        .par_iter()
        .zip(grams.par_iter().zip(bs.par_iter()))
        .map(|(&sigma, (g, b))| {
            let eig = SymmetricEigen::new(DMatrix::from_row_slice(m, m, g));
            // V row-major (m x m): v[r * m + c] = V(r, c).
            let v: Vec<f64> = (0..m * m).map(|q| eig.eigenvectors[(q / m, q % m)]).collect();
            let mut e = vec![0.0; m * p];
            gemm(m, m, p, &v, true, b, &mut e);
            let dmax = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
            let s = eig.eigenvalues.iter().map(|x| x.max(0.0)).sum::<f64>() / m as f64;
            let mut out = SigmaFit { candidates: Vec::new(), best: 0, coefficients: Vec::new() };
            let mut scaled = vec![0.0; m * p];
            let mut c = vec![0.0; m * p];
            for &lambda in &cfg.lambdas {
                for (r, row) in scaled.chunks_mut(p.max(1)).enumerate() {
                    let dr = eig.eigenvalues[r].max(0.0);
                    let f = if lambda > 0.0 {
                        1.0 / (dr + lambda * s)
                    } else if dr > 1e-13 * dmax {
                        1.0 / dr
                    } else {
                        0.0
                    };
                    for (x, y) in row.iter_mut().zip(&e[r * p..(r + 1) * p]) {
                        *x = f * y;
                    }
                }
                gemm(m, m, p, &v, false, &scaled, &mut c);
                let rmse = score(&c, sigma);
                let rmse = if rmse.is_finite() { rmse } else { f64::INFINITY };
                if out.candidates.is_empty() || rmse < out.candidates[out.best].validation_rmse {
                    out.best = out.candidates.len();
                    out.coefficients.clone_from(&c);
                }
                out.candidates.push(PsdCandidate { sigma, lambda, validation_rmse: rmse });
            }
            out
        })
        .collect();
    let mut best = 0;
    for (q, f) in fits.iter().enumerate() {
        if f.candidates[f.best].validation_rmse
            < fits[best].candidates[fits[best].best].validation_rmse
        {
            best = q;
        }
    }
    let chosen = fits[best].candidates[fits[best].best];
    if !chosen.validation_rmse.is_finite() {
        return Err(FitError::Diverged("PSD baseline: every (sigma, lambda) candidate".into()));
    }
    let candidates = fits.iter().flat_map(|f| f.candidates.iter().copied()).collect();
    let coefficients = fits.into_iter().nth(best).map(|f| f.coefficients).unwrap_or_default();
    Ok(PsdModel {
        skeleton: ds.skeleton.clone(),
        bind: ds.bind.positions.clone(),
        weights: weights.clone(),
        sigma: chosen.sigma,
        lambda: chosen.lambda,
        lower,
        inv_range,
        centres,
        centre_examples: picked.iter().map(|&r| train[r]).collect(),
        coefficients,
        candidates,
        validation_rmse: chosen.validation_rmse,
        singular,
    })
}

/// Per-vertex errors `|v_ik - v'_ik|` of `model` on `examples` of `ds`, shape `(K, I)`, in
/// parallel over chunks of examples with results in order.
pub fn vertex_errors(
    model: &PsdModel,
    ds: &Dataset,
    examples: &[usize],
) -> Result<Vec<f64>, FitError> {
    let iv = ds.vertex_count();
    if model.bind.len() != iv {
        return Err(FitError::Shape {
            what: "PSD model vertices (dataset vertices)".into(),
            expected: iv,
            found: model.bind.len(),
        });
    }
    if let Some(&k) = examples.iter().find(|&&k| k >= ds.example_count()) {
        return Err(FitError::ExampleIndex { example: k, count: ds.example_count() });
    }
    let mut out = vec![0.0; examples.len() * iv];
    out.par_chunks_mut(16 * iv.max(1)).zip(examples.par_chunks(16)).try_for_each(
        |(rows, ks)| {
            let mut ws = PsdWorkspace::new(model);
            let mut pos = vec![Vector3::zeros(); iv];
            for (row, &k) in rows.chunks_mut(iv.max(1)).zip(ks) {
                model.deform(ds.pose(k), &mut ws, &mut pos).map_err(|e| match e {
                    FitError::Pose { message, .. } => FitError::Pose { example: k, message },
                    e => e,
                })?;
                for (i, (e, q)) in row.iter_mut().zip(&pos).enumerate() {
                    *e = (ds.position(k, i) - q).norm();
                }
            }
            Ok::<(), FitError>(())
        },
    )?;
    if let Some(q) = out.iter().position(|e| !e.is_finite()) {
        return Err(FitError::NonFinite {
            example: examples[q / iv.max(1)],
            vertex: q % iv.max(1),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{make, SyntheticSpec};
    use rig::Role;

    /// A synthetic bulging tube with its true primary weights (the bulge is the smooth
    /// function of the pose PSD must learn), roles: every `period`-th validation, the next test.
    fn bulging(examples: usize, seed: u64) -> (Dataset, SparseWeights) {
        let syn =
            make::<f32>(&SyntheticSpec { bulge: 0.3, examples, seed, ..SyntheticSpec::small() });
        let w = syn.weights.clone();
        let mut ds = syn.into_dataset();
        for (k, r) in ds.roles.iter_mut().enumerate() {
            *r = match k % 5 {
                3 => Role::Validation,
                4 => Role::Test,
                _ => Role::Train,
            };
        }
        (ds, w)
    }

    #[test]
    fn interpolates_its_training_poses_with_lambda_zero_and_every_pose_a_centre() {
        let (ds, w) = bulging(30, 3);
        // Exact f64 targets are not stored (offsets are f32), so compare against them as stored.
        let train = ds.with_role(Role::Train);
        let val = ds.with_role(Role::Validation);
        let cfg = PsdConfig { centres: train.len(), sigmas: vec![0.5], lambdas: vec![0.0] };
        let model = fit_psd(&ds, &w, &train, &val, &cfg).unwrap();
        assert_eq!(model.centre_count(), train.len());
        assert_eq!((model.sigma, model.lambda), (0.5, 0.0));
        assert_eq!(model.singular, 0);
        let errs = vertex_errors(&model, &ds, &train).unwrap();
        let worst = errs.iter().copied().fold(0.0, f64::max);
        // Relative to the offsets' size (the bulge), the training poses come back exactly.
        let scale = ds.offsets.iter().map(|x| x.abs() as f64).fold(0.0, f64::max);
        assert!(worst <= 1e-9 * scale, "worst training error {worst} (scale {scale})");
        // The same model elsewhere is not exact (it is not a trivial lookup).
        let test = ds.with_role(Role::Test);
        let t = vertex_errors(&model, &ds, &test).unwrap();
        assert!(t.iter().copied().fold(0.0, f64::max) > 1e3 * worst.max(1e-15));
        // With regularisation the fit no longer interpolates.
        let reg = PsdConfig { lambdas: vec![1e-1], ..cfg.clone() };
        let m2 = fit_psd(&ds, &w, &train, &val, &reg).unwrap();
        let e2 = vertex_errors(&m2, &ds, &train).unwrap();
        assert!(e2.iter().copied().fold(0.0, f64::max) > 1e3 * worst.max(1e-15));
    }

    #[test]
    fn more_centres_approximate_the_bulge_better() {
        let (ds, w) = bulging(400, 5);
        let train = ds.with_role(Role::Train);
        let val = ds.with_role(Role::Validation);
        let test = ds.with_role(Role::Test);
        let rmse = |centres: usize| {
            let cfg = PsdConfig { centres, ..PsdConfig::default() };
            let model = fit_psd(&ds, &w, &train, &val, &cfg).unwrap();
            assert_eq!(model.centre_count(), centres);
            let e = vertex_errors(&model, &ds, &test).unwrap();
            (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
        };
        // LBS alone (no correction): the bulge's whole error.
        let lbs = {
            let cfg = PsdConfig { centres: 1, sigmas: vec![0.1], lambdas: vec![1e9] };
            let model = fit_psd(&ds, &w, &train, &val, &cfg).unwrap();
            let e = vertex_errors(&model, &ds, &test).unwrap();
            (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
        };
        let (few, many) = (rmse(4), rmse(64));
        assert!(many < few, "64 centres {many} vs 4 centres {few}");
        assert!(many < 0.5 * lbs, "64 centres {many} vs LBS {lbs}");
    }

    #[test]
    fn bad_config_names_the_dotted_key() {
        let bad = |cfg: PsdConfig, key: &str| {
            let e = cfg.validate_at("eval.psd_fit").unwrap_err();
            assert!(matches!(&e, FitError::Config { field, .. } if field == key), "{e}");
            assert!(e.to_string().contains(key), "{e}");
        };
        bad(PsdConfig { centres: 0, ..Default::default() }, "eval.psd_fit.centres");
        bad(PsdConfig { lambdas: vec![0.0, -1e-3], ..Default::default() }, "eval.psd_fit.lambdas");
        bad(PsdConfig { lambdas: vec![], ..Default::default() }, "eval.psd_fit.lambdas");
        bad(PsdConfig { sigmas: vec![0.0], ..Default::default() }, "eval.psd_fit.sigmas");
        bad(PsdConfig { sigmas: vec![f64::NAN], ..Default::default() }, "eval.psd_fit.sigmas");
        assert!(PsdConfig::default().validate_at("eval.psd_fit").is_ok());
        // fit_psd checks it too, before any work.
        let (ds, w) = bulging(20, 1);
        let e = fit_psd(
            &ds,
            &w,
            &ds.with_role(Role::Train),
            &ds.with_role(Role::Validation),
            &PsdConfig { centres: 0, ..Default::default() },
        )
        .unwrap_err();
        assert!(e.to_string().contains("eval.psd_fit.centres"), "{e}");
    }

    #[test]
    fn farthest_points_spread_and_are_deterministic() {
        // Points on a line 0, 1, ..., 9: from 0 the farthest is 9, then the middle.
        let x: Vec<f64> = (0..10).map(|k| k as f64).collect();
        assert_eq!(farthest_points(&x, 1, 3), vec![0, 9, 4]);
        assert_eq!(farthest_points(&x, 1, 20), (0..10).collect::<Vec<_>>());
    }

    #[test]
    fn singular_blend_uses_the_pseudo_inverse() {
        // M = diag(1, 1, 0): the z component of the residual cannot be corrected.
        let a: T34 = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let (d, s) = correction(&a, &Vector3::new(1.0, 2.0, 3.0), &Vector3::new(1.5, 2.0, 7.0));
        assert!(s);
        assert!((d - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-12, "{d}");
        let (d, s) = correction(&to34(&Isometry3::identity()), &Vector3::zeros(), &Vector3::x());
        assert!(!s && (d - Vector3::x()).norm() < 1e-15);
    }
}
