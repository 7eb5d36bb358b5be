//! Weighted Procrustes (Kabsch) with a determinant guard: proper rotations only.
//!
//! For pairs `(u_i, q_i)` with weights `a_i`, `min sum_i |a_i (R u_i + t) - q_i|^2` over rigid
//! `(R, t)` is solved by `p = sum a^2 u / sum a^2`, `q = sum a q / sum a^2`,
//! `Sigma = sum a q u^T - (sum a q) p^T`, `R = U diag(1, 1, det(U V^T)) V^T` for
//! `Sigma = U S V^T`, `t = q - R p`. With `a_i = 1` it is the classic Kabsch fit. Everything
//! needed is in two moment sums: `A = sum a q u~^T` (3x4) and `M = sum a^2 u~ u~^T` (4x4),
//! `u~ = [u; 1]`, which is how the transform update uses it.
use crate::affine::T34;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// The rotation `R` maximising `tr(R^T sigma)` with `det R = +1`: the orthogonal polar factor
/// of `sigma` by scaled Newton iteration when `det sigma` is clearly positive (then it is that
/// rotation), else by SVD with the determinant guard.
pub fn proper_rotation(sigma: &Matrix3<f64>) -> Matrix3<f64> {
    let norm = sigma.norm();
    if norm > 0.0 && norm.is_finite() {
        let det = sigma.determinant();
        if det > 1e-6 * norm * norm * norm {
            if let Some(r) = polar_newton(&(sigma / norm)) {
                return r;
            }
        }
    }
    proper_rotation_svd(sigma)
}

/// Scaled Newton iteration `X <- (g X + X^-T / g) / 2` for the orthogonal polar factor, with
/// `g = sqrt(|X^-1| / |X|)` (Frobenius norms). `X^-T = cof(X) / det X` from the cofactor
/// matrix, on plain row-major arrays (this runs once per helper, example and Gauss-Seidel
/// sweep, so it is the transform update's inner loop). `None` if `X` becomes singular.
fn polar_newton(a: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let mut x = [0.0f64; 9];
    for r in 0..3 {
        for c in 0..3 {
            x[r * 3 + c] = a[(r, c)];
        }
    }
    for _ in 0..30 {
        let (cof, det) = cofactor(&x);
        if !(det != 0.0 && det.is_finite()) {
            return None;
        }
        let g = ((frobenius(&cof) / det.abs()) / frobenius(&x)).sqrt();
        let (s, t) = (0.5 * g, 0.5 / (g * det));
        let mut diff = 0.0;
        for e in 0..9 {
            let next = s * x[e] + t * cof[e];
            diff += (next - x[e]) * (next - x[e]);
            x[e] = next;
        }
        if diff.sqrt() < 1e-10 {
            // quadratic convergence: one more unscaled step polishes to rounding level
            let (cof, det) = cofactor(&x);
            if !(det != 0.0 && det.is_finite()) {
                return None;
            }
            let t = 0.5 / det;
            return Some(Matrix3::from_fn(|r, c| 0.5 * x[r * 3 + c] + t * cof[r * 3 + c]));
        }
    }
    None
}

/// The cofactor matrix `cof(X) = det(X) X^-T` and `det X` of a row-major 3x3 `x`.
#[inline(always)]
fn cofactor(x: &[f64; 9]) -> ([f64; 9], f64) {
    let cof = [
        x[4] * x[8] - x[5] * x[7],
        x[5] * x[6] - x[3] * x[8],
        x[3] * x[7] - x[4] * x[6],
        x[2] * x[7] - x[1] * x[8],
        x[0] * x[8] - x[2] * x[6],
        x[1] * x[6] - x[0] * x[7],
        x[1] * x[5] - x[2] * x[4],
        x[2] * x[3] - x[0] * x[5],
        x[0] * x[4] - x[1] * x[3],
    ];
    let det = x[0] * cof[0] + x[1] * cof[1] + x[2] * cof[2];
    (cof, det)
}

#[inline(always)]
fn frobenius(x: &[f64; 9]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// [`proper_rotation`] by SVD: `R = U diag(1, 1, det(U V^T)) V^T`.
pub fn proper_rotation_svd(sigma: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = sigma.svd(true, true);
    let (u, vt) = match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => (u, vt),
        _ => return Matrix3::identity(),
    };
    let d = (u * vt).determinant();
    let mut u2 = u;
    if d < 0.0 {
        // flip the direction of the smallest singular value (nalgebra sorts them descending)
        let (mut imin, mut smin) = (0, f64::INFINITY);
        for c in 0..3 {
            if svd.singular_values[c] < smin {
                smin = svd.singular_values[c];
                imin = c;
            }
        }
        for r in 0..3 {
            u2[(r, imin)] = -u2[(r, imin)];
        }
    }
    u2 * vt
}

/// [`rigid_from_moments`] warm-started from the rotation of `prev`: the rotation maximising
/// `tr(R^T Sigma)` by the iteration of Mueller et al. 2016 ("A robust method to extract the
/// rotational part of deformations"), `R <- exp(w) R` with
/// `w = sum_c r_c x s_c / (|sum_c r_c . s_c| + eps)` over the columns `r_c` of `R` and `s_c` of
/// `Sigma`, until `|w| < 1e-15` (at most 64 steps). Proper rotations only; rank-deficient
/// `Sigma` (a planar region) is handled like any other. Falls back to the SVD if it stalls.
pub fn rigid_from_moments_warm(a: &[f64; 12], m: &[f64; 16], prev: &T34) -> Option<T34> {
    let mass = m[15];
    if !(mass > 1e-300) {
        return None;
    }
    let p = Vector3::new(m[3], m[7], m[11]) / mass;
    let a1 = Vector3::new(a[3], a[7], a[11]);
    let q = a1 / mass;
    let mut sigma = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            sigma[(r, c)] = a[r * 4 + c] - a1[r] * p[c];
        }
    }
    let mut rot = Matrix3::new(
        prev[0], prev[1], prev[2], prev[4], prev[5], prev[6], prev[8], prev[9], prev[10],
    );
    let scale = sigma.norm();
    let mut ok = scale == 0.0;
    if scale > 0.0 && scale.is_finite() {
        let s = sigma / scale;
        let mut quat = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
        for _ in 0..64 {
            let rm = quat.to_rotation_matrix();
            let r = rm.matrix();
            let mut num = Vector3::zeros();
            let mut den = 0.0;
            for c in 0..3 {
                let rc = r.column(c).into_owned();
                let sc = s.column(c).into_owned();
                num += rc.cross(&sc);
                den += rc.dot(&sc);
            }
            let w = num / (den.abs() + 1e-12);
            let angle = w.norm();
            if angle < 1e-15 {
                ok = den > 0.0;
                break;
            }
            quat = UnitQuaternion::from_scaled_axis(w) * quat;
        }
        rot = *quat.to_rotation_matrix().matrix();
    }
    if !ok {
        rot = proper_rotation(&sigma);
    }
    let t = q - rot * p;
    let mut out = [0.0; 12];
    for r in 0..3 {
        for c in 0..3 {
            out[r * 4 + c] = rot[(r, c)];
        }
        out[r * 4 + 3] = t[r];
    }
    if out.iter().all(|x| x.is_finite()) {
        Some(out)
    } else {
        None
    }
}

/// Weighted Kabsch / orthogonal Procrustes (the rigid transform update of SSDR, Le & Deng
/// 2012; module doc for the formulas) from the moment sums `a` = `sum w q u~^T` (3x4,
/// row-major) and
/// `m` = `sum w^2 u~ u~^T` (4x4, row-major). `None` when `sum w^2` is (near) zero.
pub fn rigid_from_moments(a: &[f64; 12], m: &[f64; 16]) -> Option<T34> {
    let mass = m[15];
    if !(mass > 1e-300) {
        return None;
    }
    let p = Vector3::new(m[3], m[7], m[11]) / mass;
    let a1 = Vector3::new(a[3], a[7], a[11]);
    let q = a1 / mass;
    let mut sigma = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            sigma[(r, c)] = a[r * 4 + c] - a1[r] * p[c];
        }
    }
    let rot = proper_rotation(&sigma);
    let t = q - rot * p;
    let mut out = [0.0; 12];
    for r in 0..3 {
        for c in 0..3 {
            out[r * 4 + c] = rot[(r, c)];
        }
        out[r * 4 + 3] = t[r];
    }
    if out.iter().all(|x| x.is_finite()) {
        Some(out)
    } else {
        None
    }
}

/// Weighted similarity fit (Umeyama 1991, "Least-squares estimation of transformation
/// parameters between two point patterns", eqs. 40-42, with the weights of the module doc) from
/// the same moment sums as [`rigid_from_moments`]: the rotation is Kabsch's, the uniform scale
/// `s = tr(R^T Sigma) / sigma_p^2` (Umeyama's `tr(D S) / sigma_x^2`) with
/// `sigma_p^2 = sum a^2 |u - p|^2 = tr(M_3) - sum a^2 |p|^2`, clamped to `range` (the exact
/// minimiser over `s` in `range`: the objective is a convex quadratic in `s` for fixed `R`),
/// and `t = q - s R p`. Returns `[s R | t]` and `s`. A region with no spread (`sigma_p^2` at
/// rounding level) keeps `s = 1`. `None` when `sum a^2` is (near) zero.
pub fn similarity_from_moments(
    a: &[f64; 12],
    m: &[f64; 16],
    range: [f64; 2],
) -> Option<(T34, f64)> {
    let mass = m[15];
    if !(mass > 1e-300) {
        return None;
    }
    let p = Vector3::new(m[3], m[7], m[11]) / mass;
    let a1 = Vector3::new(a[3], a[7], a[11]);
    let q = a1 / mass;
    let mut sigma = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            sigma[(r, c)] = a[r * 4 + c] - a1[r] * p[c];
        }
    }
    let rot = proper_rotation(&sigma);
    let spread_total = m[0] + m[5] + m[10];
    let spread = spread_total - mass * p.norm_squared();
    let scale = if spread > 1e-12 * spread_total && spread > 0.0 {
        let s = rot.component_mul(&sigma).sum() / spread;
        if s.is_finite() {
            s.clamp(range[0], range[1])
        } else {
            1.0
        }
    } else {
        1.0
    };
    let lin = rot * scale;
    let t = q - lin * p;
    let mut out = [0.0; 12];
    for r in 0..3 {
        for c in 0..3 {
            out[r * 4 + c] = lin[(r, c)];
        }
        out[r * 4 + 3] = t[r];
    }
    if out.iter().all(|x| x.is_finite()) {
        Some((out, scale))
    } else {
        None
    }
}

/// The uniform scale and the rotation of a `[s R | t]` (`s = |s R|_F / sqrt 3`; exact to rounding
/// for a similarity), as `(s, [R | t])`.
pub fn split_similarity(t: &T34) -> (f64, T34) {
    let lin = [t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10]];
    let s = (lin.iter().map(|x| x * x).sum::<f64>() / 3.0).sqrt();
    let mut out = *t;
    if s > 0.0 && s.is_finite() {
        for r in 0..3 {
            for c in 0..3 {
                out[r * 4 + c] /= s;
            }
        }
    }
    (s, out)
}

/// Weighted Kabsch fit of `targets ~ T * points` (weights `a_i` as in the module doc, `None`
/// for all 1). Returns the identity for an empty set.
pub fn fit_rigid(
    points: &[Vector3<f64>],
    targets: &[Vector3<f64>],
    weights: Option<&[f64]>,
) -> Isometry3<f64> {
    let mut a = [0.0; 12];
    let mut m = [0.0; 16];
    for (i, (u, q)) in points.iter().zip(targets).enumerate() {
        let w = weights.map(|w| w[i]).unwrap_or(1.0);
        let ut = [u.x, u.y, u.z, 1.0];
        for r in 0..3 {
            for c in 0..4 {
                a[r * 4 + c] += w * q[r] * ut[c];
            }
        }
        for r in 0..4 {
            for c in 0..4 {
                m[r * 4 + c] += w * w * ut[r] * ut[c];
            }
        }
    }
    rigid_from_moments(&a, &m)
        .map(|t| crate::affine::from34(&t))
        .unwrap_or_else(Isometry3::identity)
}

/// Builds an isometry from a proper rotation matrix and a translation.
pub fn isometry(rot: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rot));
    Isometry3::from_parts(Translation3::from(*t), q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_rigid_transform() {
        let truth = Isometry3::new(Vector3::new(0.3, -1.0, 2.0), Vector3::new(0.4, -0.9, 1.3));
        let pts: Vec<_> = (0..7)
            .map(|i| Vector3::new((i as f64).sin(), (i as f64 * 1.7).cos(), i as f64 * 0.1))
            .collect();
        let tg: Vec<_> =
            pts.iter().map(|p| truth.transform_vector(p) + truth.translation.vector).collect();
        let fit = fit_rigid(&pts, &tg, None);
        assert!((fit.to_homogeneous() - truth.to_homogeneous()).norm() < 1e-12);
        let w: Vec<f64> = (0..7).map(|i| 0.2 + i as f64 * 0.1).collect();
        let wt: Vec<_> = tg.iter().zip(&w).map(|(q, w)| q * *w).collect();
        let fit = fit_rigid(&pts, &wt, Some(&w));
        assert!((fit.to_homogeneous() - truth.to_homogeneous()).norm() < 1e-12);
    }

    fn moments(pts: &[Vector3<f64>], tg: &[Vector3<f64>], w: &[f64]) -> ([f64; 12], [f64; 16]) {
        let mut a = [0.0; 12];
        let mut m = [0.0; 16];
        for ((u, q), &w) in pts.iter().zip(tg).zip(w) {
            let ut = [u.x, u.y, u.z, 1.0];
            for r in 0..3 {
                for c in 0..4 {
                    a[r * 4 + c] += w * q[r] * ut[c];
                }
            }
            for r in 0..4 {
                for c in 0..4 {
                    m[r * 4 + c] += w * w * ut[r] * ut[c];
                }
            }
        }
        (a, m)
    }

    #[test]
    fn umeyama_recovers_a_known_similarity_and_clamps() {
        let truth = Isometry3::new(Vector3::new(0.3, -1.0, 2.0), Vector3::new(0.4, -0.9, 1.3));
        let s_true = 1.37;
        let pts: Vec<_> = (0..7)
            .map(|i| Vector3::new((i as f64).sin(), (i as f64 * 1.7).cos(), 3.0 + i as f64 * 0.1))
            .collect();
        let tg: Vec<_> = pts
            .iter()
            .map(|p| truth.transform_vector(&(p * s_true)) + truth.translation.vector)
            .collect();
        let w: Vec<f64> = (0..7).map(|i| 0.2 + i as f64 * 0.1).collect();
        // weighted targets, as the transform update builds them (a_i q_i)
        let wt: Vec<_> = tg.iter().zip(&w).map(|(q, w)| q * *w).collect();
        let (a, m) = moments(&pts, &wt, &w);
        let (t, s) = similarity_from_moments(&a, &m, [0.25, 4.0]).unwrap();
        assert!((s - s_true).abs() < 1e-12, "{s}");
        let (s2, rigid) = split_similarity(&t);
        assert!((s2 - s_true).abs() < 1e-12, "{s2}");
        let want = crate::affine::to34(&truth);
        let d: f64 = rigid.iter().zip(&want).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(d < 1e-12, "{d}");
        for (p, q) in pts.iter().zip(&tg) {
            assert!((crate::affine::apply(&t, p) - q).norm() < 1e-12);
        }
        // same rotation as Kabsch; the clamp gives the constrained minimiser (s at the bound,
        // t optimal for it), and a smaller error than any other scale in range
        let (tc, sc) = similarity_from_moments(&a, &m, [0.5, 1.2]).unwrap();
        assert_eq!(sc, 1.2);
        let err = |t: &T34| -> f64 {
            pts.iter()
                .zip(&wt)
                .zip(&w)
                .map(|((p, q), w)| (crate::affine::apply(t, p) * *w - q).norm_squared())
                .sum()
        };
        let rigid_fit = rigid_from_moments(&a, &m).unwrap();
        assert!(err(&tc) < err(&rigid_fit));
        for ds in [-1e-4, 1e-4] {
            let mut t2 = tc;
            let f = (sc + ds) / sc;
            for r in 0..3 {
                for c in 0..3 {
                    t2[r * 4 + c] *= f;
                }
            }
            // re-centre t for the perturbed scale
            let p = Vector3::new(m[3], m[7], m[11]) / m[15];
            let shift = crate::affine::apply(&tc, &p) - crate::affine::apply(&t2, &p);
            for r in 0..3 {
                t2[r * 4 + 3] += shift[r];
            }
            if sc + ds <= 1.2 {
                assert!(err(&t2) > err(&tc), "{ds}");
            }
        }
        // a single point has no spread: scale 1, and the transform maps it exactly
        let (a1, m1) = moments(&pts[..1], &tg[..1], &[1.0]);
        let (t1, s1) = similarity_from_moments(&a1, &m1, [0.25, 4.0]).unwrap();
        assert_eq!(s1, 1.0);
        assert!((crate::affine::apply(&t1, &pts[0]) - tg[0]).norm() < 1e-12);
    }

    #[test]
    fn umeyama_of_rigid_data_is_kabsch() {
        let truth = Isometry3::new(Vector3::new(0.3, -1.0, 2.0), Vector3::new(1.4, -0.9, 1.3));
        let pts: Vec<_> = (0..9)
            .map(|i| Vector3::new((i as f64).sin(), (i as f64 * 1.7).cos(), i as f64 * 0.1))
            .collect();
        let tg: Vec<_> =
            pts.iter().map(|p| truth.transform_vector(p) + truth.translation.vector).collect();
        let (a, m) = moments(&pts, &tg, &[1.0; 9]);
        let (t, s) = similarity_from_moments(&a, &m, [0.25, 4.0]).unwrap();
        assert!((s - 1.0).abs() < 1e-12, "{s}");
        let k = rigid_from_moments(&a, &m).unwrap();
        let d: f64 = t.iter().zip(&k).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(d < 1e-12, "{d}");
    }

    #[test]
    fn warm_start_agrees_with_svd() {
        let truth = Isometry3::new(Vector3::new(0.3, -1.0, 2.0), Vector3::new(1.4, -0.9, 1.3));
        let pts: Vec<_> = (0..7)
            .map(|i| Vector3::new((i as f64).sin(), (i as f64 * 1.7).cos(), i as f64 * 0.1))
            .collect();
        let mut a = [0.0; 12];
        let mut m = [0.0; 16];
        for p in &pts {
            let q = truth.transform_vector(p)
                + truth.translation.vector
                + Vector3::new(0.01 * p.x, -0.02 * p.y, 0.0);
            let ut = [p.x, p.y, p.z, 1.0];
            for r in 0..3 {
                for c in 0..4 {
                    a[r * 4 + c] += q[r] * ut[c];
                }
            }
            for r in 0..4 {
                for c in 0..4 {
                    m[r * 4 + c] += ut[r] * ut[c];
                }
            }
        }
        let cold = rigid_from_moments(&a, &m).unwrap();
        let id = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let warm = rigid_from_moments_warm(&a, &m, &id).unwrap();
        let d: f64 = cold.iter().zip(&warm).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(d < 1e-12, "{d}");
    }

    #[test]
    fn newton_and_svd_agree() {
        for s in 0..20 {
            let f = s as f64;
            let m = Matrix3::new(
                1.0 + f.sin(),
                0.3 * f.cos(),
                0.2,
                -0.4,
                1.2 + 0.1 * f,
                0.5 * f.sin(),
                0.1,
                -0.3,
                0.9 + (2.0 * f).cos() * 0.5,
            );
            let a = proper_rotation(&m);
            let b = proper_rotation_svd(&m);
            assert!((a - b).norm() < 1e-12, "{s}: {}", (a - b).norm());
            assert!((a.determinant() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn reflection_is_never_returned() {
        // targets are a mirror image: the best proper rotation still has det +1
        let pts = [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(0.0, 0.0, 0.0),
        ];
        let tg: Vec<_> = pts.iter().map(|p| Vector3::new(-p.x, p.y, p.z)).collect();
        let fit = fit_rigid(&pts, &tg, None);
        let r = fit.rotation.to_rotation_matrix();
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
    }
}
