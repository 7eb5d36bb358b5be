//! Bone transform updates: weighted Procrustes per free bone and example on the residual left
//! by the other bones, Gauss-Seidel over the free bones, all from moment sums (Dem Bones).
//!
//! For free bone `h` in example `k` with the other bones fixed, the target of vertex `i` is
//! `q_i = v_ik - sum_{l != h} w_il S_lk u~_i`, and the Procrustes moments are
//! `A_hk = sum_i w_ih q_i u~_i^T = C_hk - sum_{l != h} S_lk W_lh` with the data term
//! `C_hk = sum_i w_ih v_ik u~_i^T` (3x4, one pass over the vertices per example) and the weight
//! moments `W_lh = sum_i w_il w_ih u~_i u~_i^T` (4x4, once per iteration). A Gauss-Seidel sweep
//! then costs `O(B^2)` per example, independent of the vertex count; examples are independent
//! and run in parallel.
use crate::affine::{from34, to34, T34};
use crate::config::{HelperTransform, SCALE_RANGE};
use crate::data::{FitData, Sample};
use crate::kabsch::{rigid_from_moments, similarity_from_moments, split_similarity};
use nalgebra::{Isometry3, Translation3, Vector3};
use rayon::prelude::*;
use rig::SparseWeights;

/// Weight moments `W_ab = sum_i w_ia w_ib u~_i u~_i^T`, shape `(B, B)` of 4x4 (row-major).
pub fn weight_moments(u: &[Vector3<f64>], weights: &SparseWeights, bones: usize) -> Vec<[f64; 16]> {
    const CHUNK: usize = 2048;
    let iv = weights.vertex_count();
    let kk = weights.influences;
    let chunks = iv.div_ceil(CHUNK);
    let partial: Vec<Vec<[f64; 16]>> = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let mut m = vec![[0.0; 16]; bones * bones];
            for i in c * CHUNK..((c + 1) * CHUNK).min(iv) {
                let ut = [u[i].x, u[i].y, u[i].z, 1.0];
                let mut uu = [0.0; 16];
                for p in 0..4 {
                    for q in 0..4 {
                        uu[p * 4 + q] = ut[p] * ut[q];
                    }
                }
                for s in 0..kk {
                    let (a, wa) = (weights.bones[i * kk + s] as usize, weights.weights[i * kk + s]);
                    if wa == 0.0 {
                        continue;
                    }
                    for r in 0..kk {
                        let (b, wb) =
                            (weights.bones[i * kk + r] as usize, weights.weights[i * kk + r]);
                        if wb == 0.0 {
                            continue;
                        }
                        let w = wa * wb;
                        let o = &mut m[a * bones + b];
                        for e in 0..16 {
                            o[e] += w * uu[e];
                        }
                    }
                }
            }
            m
        })
        .collect();
    let mut m = vec![[0.0; 16]; bones * bones];
    for p in &partial {
        for (o, x) in m.iter_mut().zip(p) {
            for e in 0..16 {
                o[e] += x[e];
            }
        }
    }
    m
}

/// Examples per parallel block of the transform update.
const TR_EX_BLOCK: usize = 64;
/// Carrier vertices per GEMM of the data term.
const CARRIER_BLOCK: usize = 256;

/// Updates the transforms of the bones with `free[j]` in every example, in place.
///
/// The transform step of SSDR (Le & Deng 2012: per bone and example, the weighted rigid
/// Procrustes fit to the residual of the other bones, [`crate::kabsch`]) for the helpers of
/// Mukai 2015, slide "Constrained Least Square Problem" (`S_h,n`: rigid transformation),
/// computed from Dem Bones' per-bone-pair moment sums.
/// `t`: `(K, B)`. `sweeps` Gauss-Seidel sweeps over the free bones (in index order).
///
/// The data terms `C_jk = sum_i w_ij v_ik u~_i^T` of the `F` free bones are, for a block of
/// examples, the product `C = V^T Y` of the block's positions `V` `(Ic, 3 nb)` over the carrier
/// vertices and `Y` `(Ic, 4F)`, `Y[i, 4f + q] = w_{i j_f} u~_i[q]`: blocks of examples run in
/// parallel, each summing its carriers in fixed blocks in order (single-threaded GEMMs), so the
/// result does not depend on the thread count.
pub fn update_transforms<S: Sample>(
    data: &FitData<'_, S>,
    weights: &SparseWeights,
    t: &mut [T34],
    bones: usize,
    free: &[bool],
    sweeps: usize,
) {
    update_transforms_as(data, weights, t, bones, free, sweeps, HelperTransform::Rigid)
}

/// [`update_transforms`] with the free bones' transform family: [`HelperTransform::Rigid`]
/// (Kabsch, exactly [`update_transforms`]) or [`HelperTransform::Similarity`] (Umeyama 1991,
/// [`similarity_from_moments`]: `t` then holds `[s R | t]` with `s` in [`SCALE_RANGE`]).
pub fn update_transforms_as<S: Sample>(
    data: &FitData<'_, S>,
    weights: &SparseWeights,
    t: &mut [T34],
    bones: usize,
    free: &[bool],
    sweeps: usize,
    family: HelperTransform,
) {
    let u = &data.bind.positions;
    let wm = weight_moments(u, weights, bones);
    let free_list: Vec<usize> = (0..bones).filter(|&j| free[j]).collect();
    if free_list.is_empty() {
        return;
    }
    let nf = free_list.len();
    let mut slot = vec![usize::MAX; bones];
    for (f, &j) in free_list.iter().enumerate() {
        slot[j] = f;
    }
    let kk = weights.influences;
    let iv = data.vertex_count();
    // Vertices that carry a free bone, shape `(Ic,)`, and whether free bones share vertices at
    // all (if not, one Gauss-Seidel sweep is exact).
    let carriers: Vec<usize> = (0..iv)
        .filter(|&i| {
            (0..kk).any(|s| {
                weights.weights[i * kk + s] != 0.0 && free[weights.bones[i * kk + s] as usize]
            })
        })
        .collect();
    let coupled = free_list
        .iter()
        .any(|&h| free_list.iter().any(|&l| l != h && wm[l * bones + h][15] != 0.0));
    let sweeps = if coupled { sweeps } else { 1 };
    // Y: (Ic, 4F).
    let w4 = 4 * nf;
    let mut y = vec![0.0f64; carriers.len() * w4];
    for (ci, &i) in carriers.iter().enumerate() {
        let ut = [u[i].x, u[i].y, u[i].z, 1.0];
        for s in 0..kk {
            let j = weights.bones[i * kk + s] as usize;
            let w = weights.weights[i * kk + s];
            if w == 0.0 || !free[j] {
                continue;
            }
            for q in 0..4 {
                y[ci * w4 + 4 * slot[j] + q] += w * ut[q];
            }
        }
    }
    t.par_chunks_mut(bones * TR_EX_BLOCK).enumerate().for_each(|(blk, tb)| {
        let k0 = blk * TR_EX_BLOCK;
        let nb = tb.len() / bones;
        // cm: (3 nb, 4F), row 3k' + r, column 4f + q = C_{j_f, k0 + k'}[r][q].
        let mut cm = vec![0.0f64; 3 * nb * w4];
        let mut vb = vec![0.0f64; nb * 3 * CARRIER_BLOCK.min(carriers.len())];
        for (cb, rows) in carriers.chunks(CARRIER_BLOCK).enumerate() {
            let m = rows.len();
            data.gather(rows, k0, k0 + nb, &mut vb[..nb * 3 * m], None);
            for r in 0..3 {
                // SAFETY: live buffers with these shapes and strides: `V_r^T` is
                // `vb[k' 3m + 3 ci + r]` (nb x m), the rows of `y` of this carrier block
                // (m x w4, row-major), and the rows 3k' + r of `cm` (nb x w4, row stride 3 w4).
                unsafe {
                    matrixmultiply::dgemm(
                        nb,
                        m,
                        w4,
                        1.0,
                        vb.as_ptr().add(r),
                        (3 * m) as isize,
                        3,
                        y.as_ptr().add(cb * CARRIER_BLOCK * w4),
                        w4 as isize,
                        1,
                        1.0,
                        cm.as_mut_ptr().add(r * w4),
                        (3 * w4) as isize,
                        1,
                    );
                }
            }
        }
        let mut c = vec![[0.0f64; 12]; bones];
        for (kl, tk) in tb.chunks_mut(bones).enumerate() {
            for (f, &h) in free_list.iter().enumerate() {
                for r in 0..3 {
                    let row = &cm[(3 * kl + r) * w4 + 4 * f..(3 * kl + r) * w4 + 4 * f + 4];
                    c[h][r * 4..r * 4 + 4].copy_from_slice(row);
                }
            }
            // Subtract the fixed bones once: P_h = C_h - sum_{l fixed} S_l W_lh.
            for &h in &free_list {
                for l in 0..bones {
                    if free[l] {
                        continue;
                    }
                    sub_mul(&mut c[h], &tk[l], &wm[l * bones + h]);
                }
            }
            for _ in 0..sweeps {
                for &h in &free_list {
                    let mut a = c[h];
                    for &l in &free_list {
                        if l != h {
                            sub_mul(&mut a, &tk[l], &wm[l * bones + h]);
                        }
                    }
                    let m = &wm[h * bones + h];
                    let fitted = match family {
                        HelperTransform::Rigid => rigid_from_moments(&a, m),
                        HelperTransform::Similarity => {
                            similarity_from_moments(&a, m, SCALE_RANGE).map(|x| x.0)
                        }
                    };
                    if let Some(s) = fitted {
                        tk[h] = s;
                    }
                }
            }
        }
    });
}

/// `a -= s * w` for a 3x4 `s` and a 4x4 `w` (row-major).
#[inline(always)]
fn sub_mul(a: &mut [f64; 12], s: &T34, w: &[f64; 16]) {
    for r in 0..3 {
        for q in 0..4 {
            a[r * 4 + q] -= s[r * 4] * w[q]
                + s[r * 4 + 1] * w[4 + q]
                + s[r * 4 + 2] * w[8 + q]
                + s[r * 4 + 3] * w[12 + q];
        }
    }
}

/// Extrapolates the free bones' transforms along the last update:
/// `R = R_old (R_old^T R_new)^beta`, `t = t_old + beta (t_new - t_old)` (beta > 1 steps beyond
/// the new transforms). Used as a line search on the alternation (accepted only if it lowers
/// the error), which removes most of the slow linear convergence of block coordinate descent.
pub fn extrapolate(t_old: &[T34], t_new: &[T34], beta: f64, free: &[bool]) -> Vec<T34> {
    let bones = free.len();
    let mut out = t_new.to_vec();
    out.par_chunks_mut(bones).enumerate().for_each(|(k, row)| {
        for j in 0..bones {
            if !free[j] {
                continue;
            }
            let a = from34(&t_old[k * bones + j]);
            let b = from34(&t_new[k * bones + j]);
            let delta = a.rotation.inverse() * b.rotation;
            let r = a.rotation * delta.powf(beta);
            let t = a.translation.vector + (b.translation.vector - a.translation.vector) * beta;
            row[j] = to34(&Isometry3::from_parts(Translation3::from(t), r));
        }
    });
    out
}

/// [`extrapolate`] for similarity transforms `[s R | t]`: the rotation and translation as
/// there, the scale geometrically, `s = s_old (s_new / s_old)^beta`, clamped to
/// [`SCALE_RANGE`].
pub fn extrapolate_similarity(t_old: &[T34], t_new: &[T34], beta: f64, free: &[bool]) -> Vec<T34> {
    let bones = free.len();
    let mut out = t_new.to_vec();
    out.par_chunks_mut(bones).enumerate().for_each(|(k, row)| {
        for j in 0..bones {
            if !free[j] {
                continue;
            }
            let (sa, ra) = split_similarity(&t_old[k * bones + j]);
            let (sb, rb) = split_similarity(&t_new[k * bones + j]);
            let a = from34(&ra);
            let b = from34(&rb);
            let delta = a.rotation.inverse() * b.rotation;
            let r = a.rotation * delta.powf(beta);
            let t = a.translation.vector + (b.translation.vector - a.translation.vector) * beta;
            let s = (sa * (sb / sa).powf(beta)).clamp(SCALE_RANGE[0], SCALE_RANGE[1]);
            let mut m = to34(&Isometry3::from_parts(Translation3::from(t), r));
            for rr in 0..3 {
                for c in 0..3 {
                    m[rr * 4 + c] *= s;
                }
            }
            row[j] = m;
        }
    });
    out
}

/// What one transform step of a richer family could still buy at a fit (see
/// [`family_gains`]): squared-error sums over the fit examples and vertices.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FamilyGains {
    /// The fit's total squared error `sum_k sum_i |v_ik - sum_j w_ij S_jk u_i|^2`.
    pub sse: f64,
    /// Decrease of the total squared error, summed over the free bones `h` and examples `k`,
    /// when `S_hk` alone is replaced by its best rigid (Kabsch), similarity (Umeyama, scale
    /// clamped to [`SCALE_RANGE`]) or affine (`[L | t]` free, `A M^-1`) transform, every other
    /// transform and the weights fixed; negative when the family cannot reach the current
    /// transform (a rigid step from a scaled helper).
    pub rigid: f64,
    pub similarity: f64,
    pub affine: f64,
}

/// Per-axis scale or shear against uniform scale, argued from residuals: at a converged fit
/// `t` `(K, B)` with `weights`, the gains of one block step per free bone and example
/// ([`FamilyGains`]; the one-block objective `sum_i |w_ih T u~_i - q_i|^2` with
/// `q_i = v_ik - sum_{l != h} w_il S_lk u~_i`, its moments `A = sum w q u~^T`,
/// `M = sum w^2 u~ u~^T`, `err(T) = tr(T M T^T) - 2 tr(T A^T) + c`). Rigid < similarity <
/// per-axis scale < affine as families, so the affine gain bounds what a per-axis scale could
/// add to a uniform one. Diagnostics: allocates, runs the examples in parallel.
pub fn family_gains<S: Sample>(
    data: &FitData<'_, S>,
    weights: &SparseWeights,
    t: &[T34],
    bones: usize,
    free: &[bool],
) -> FamilyGains {
    let u = &data.bind.positions;
    let kk = weights.influences;
    let iv = data.vertex_count();
    let per_k: Vec<FamilyGains> = (0..data.example_count())
        .into_par_iter()
        .map(|k| {
            let tk = &t[k * bones..(k + 1) * bones];
            // residuals r_i = v_ik - sum_j w_ij S_j u~_i
            let r: Vec<Vector3<f64>> = (0..iv)
                .map(|i| {
                    let mut p = Vector3::zeros();
                    for s in 0..kk {
                        let w = weights.weights[i * kk + s];
                        if w != 0.0 {
                            p += crate::affine::apply(
                                &tk[weights.bones[i * kk + s] as usize],
                                &u[i],
                            ) * w;
                        }
                    }
                    data.position(k, i) - p
                })
                .collect();
            let mut g = FamilyGains {
                sse: r.iter().map(|x| x.norm_squared()).sum(),
                ..FamilyGains::default()
            };
            for h in (0..bones).filter(|&j| free[j]) {
                let mut a = [0.0; 12];
                let mut m = [0.0; 16];
                for i in 0..iv {
                    let w: f64 = (0..kk)
                        .filter(|&s| weights.bones[i * kk + s] as usize == h)
                        .map(|s| weights.weights[i * kk + s])
                        .sum();
                    if w == 0.0 {
                        continue;
                    }
                    let q = r[i] + crate::affine::apply(&tk[h], &u[i]) * w;
                    let ut = [u[i].x, u[i].y, u[i].z, 1.0];
                    for row in 0..3 {
                        for c in 0..4 {
                            a[row * 4 + c] += w * q[row] * ut[c];
                        }
                    }
                    for p in 0..4 {
                        for c in 0..4 {
                            m[p * 4 + c] += w * w * ut[p] * ut[c];
                        }
                    }
                }
                if m[15] == 0.0 {
                    continue;
                }
                // err(T) - c = tr(T M T^T) - 2 tr(T A^T)
                let e = |t: &T34| -> f64 {
                    let mut v = 0.0;
                    for row in 0..3 {
                        for p in 0..4 {
                            let mut tm = 0.0;
                            for c in 0..4 {
                                tm += t[row * 4 + c] * m[c * 4 + p];
                            }
                            v += tm * t[row * 4 + p] - 2.0 * t[row * 4 + p] * a[row * 4 + p];
                        }
                    }
                    v
                };
                let now = e(&tk[h]);
                if let Some(x) = rigid_from_moments(&a, &m) {
                    g.rigid += now - e(&x);
                }
                if let Some((x, _)) = similarity_from_moments(&a, &m, SCALE_RANGE) {
                    g.similarity += now - e(&x);
                }
                let mm = nalgebra::Matrix4::from_row_slice(&m);
                if let Some(inv) = mm.try_inverse() {
                    let am = nalgebra::Matrix3x4::from_row_slice(&a) * inv;
                    let x: T34 = std::array::from_fn(|e| am[(e / 4, e % 4)]);
                    g.affine += now - e(&x);
                }
            }
            g
        })
        .collect();
    per_k.iter().fold(FamilyGains::default(), |acc, g| FamilyGains {
        sse: acc.sse + g.sse,
        rigid: acc.rigid + g.rigid,
        similarity: acc.similarity + g.similarity,
        affine: acc.affine + g.affine,
    })
}
