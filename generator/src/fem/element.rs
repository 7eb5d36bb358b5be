//! One linear tetrahedron with co-rotational linear elasticity.
//!
//! Rest edges `Dm = [X1-X0, X2-X0, X3-X0]`, volume `V = det(Dm)/6`; `g1..g3` are the rows of
//! `Dm^-1` and `g0 = -(g1+g2+g3)`, so the deformation gradient is `F = sum_a x_a g_a^T`.
//! Lamé parameters `mu = E/(2(1+nu))`, `lambda = E nu/((1+nu)(1-2nu))`.
//!
//! With `R` the rotation of the polar decomposition `F = R S` and the small strain in the
//! rotated frame `eps = sym(R^T F) - I`, the energy is
//! `W = V (mu eps:eps + lambda/2 tr(eps)^2)`, the first Piola stress `P = R (2 mu eps + lambda
//! tr(eps) I)` and the elastic force on node `a` is `f_a = -V P g_a` (equal to `-R K (R^T x - X)`
//! of the element's linear stiffness `K`). For the exact polar `R`, `f = -dW/dx` (the rotation's
//! derivative drops out because `R^T F` is symmetric).
//!
//! The warped stiffness used by the solver is `R K R^T`, with 3x3 blocks
//! `K_ab = V [lambda h_a h_b^T + mu h_b h_a^T + mu (g_a . g_b) I]`, `h_a = R g_a`: the exact
//! derivative `-df/dx` with `R` held fixed. (The full tangent adds a `dR/dx` term; the
//! fixed-point iteration of [`crate::fem::solve`] omits it and iterates to the exact equilibrium.)
//!
//! The exact tangent (the Hessian of `W`) adds the rotation's derivative. With `S = R^T F`,
//! `M = R^T dF`, `a = axial(M - M^T)` and `dR = R [w]x`, polar calculus gives
//! `(tr(S) I - S) w = a`, and `dP = R [2 mu sym(M) + lambda tr(M) I] + R [B a]x` with
//! `B = mu I + (lambda tr(eps) - 2 mu) (tr(S) I - S)^-1`. Since `a = sum_b [g_b]x R^T dx_b`, the
//! extra blocks are `V C_a^T B C_b` with `C_a = [g_a]x R^T`. `B` shares the eigenvectors of `S`
//! (eigenvalues `mu + (lambda tr(eps) - 2 mu) / (s_j + s_k)`); the projected tangent clamps them
//! at 0, so it is positive semi-definite wherever the warped part is, and Newton's step is a
//! descent direction.
//!
//! Muscles change an element's rest shape by a symmetric, volume-preserving `A` (an
//! eigenstrain): `X' = A X`, so `g'_a = A^-1 g_a` and `V' = V`; every formula above then holds
//! with `g'`.
//!
//! The co-rotational energy stays finite as an element collapses and inverts, so compressed
//! tissue (a bent knee's crease) can fold through itself. An optional volume guard adds
//! `W_g = V psi(J)`, `J = det F`, `psi(J) = k (J0 - J)^3 / (3 J0)` below `J0` and 0 above (C2 at
//! `J0`, no effect on elements that keep their volume): [`guard_energy`], [`guard_forces`],
//! [`guard_stiffness`]; the solver's matrix takes its positive semi-definite part.
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Rest data of one element.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ElementRest {
    /// Shape-function gradients `g_a`, shape `(4,)`.
    pub g: [Vector3<f64>; 4],
    /// Rest volume `V` (> 0).
    pub volume: f64,
    pub mu: f64,
    pub lambda: f64,
    /// Volume guard stiffness `k` (Pa; 0 disables the guard, see [`guard_energy`]).
    pub guard: f64,
    /// Volume ratio below which the guard acts, `J0` in (0, 1].
    pub guard_below: f64,
}

/// Lamé parameters from Young's modulus and Poisson ratio: `mu = E / (2 (1 + nu))`,
/// `lambda = E nu / ((1 + nu) (1 - 2 nu))` (Sifakis & Barbic 2012, FEM course notes).
pub fn lame(young: f64, poisson: f64) -> (f64, f64) {
    (young / (2.0 * (1.0 + poisson)), young * poisson / ((1.0 + poisson) * (1.0 - 2.0 * poisson)))
}

impl ElementRest {
    /// Rest data of the tet `x` (positively oriented); `None` if degenerate or inverted.
    pub fn new(x: &[Vector3<f64>; 4], young: f64, poisson: f64) -> Option<ElementRest> {
        let dm = Matrix3::from_columns(&[x[1] - x[0], x[2] - x[0], x[3] - x[0]]);
        let det = dm.determinant();
        if !(det > 0.0) {
            return None;
        }
        let inv = dm.try_inverse()?;
        let g1 = inv.row(0).transpose();
        let g2 = inv.row(1).transpose();
        let g3 = inv.row(2).transpose();
        let (mu, lambda) = lame(young, poisson);
        Some(ElementRest {
            g: [-(g1 + g2 + g3), g1, g2, g3],
            volume: det / 6.0,
            mu,
            lambda,
            guard: 0.0,
            guard_below: 1.0,
        })
    }
}

/// `F = sum_a x_a g_a^T` (Sifakis & Barbic 2012: `F = Ds Dm^-1` for a linear tetrahedron).
#[inline]
pub fn deformation_gradient(g: &[Vector3<f64>; 4], x: &[Vector3<f64>; 4]) -> Matrix3<f64> {
    x[0] * g[0].transpose()
        + x[1] * g[1].transpose()
        + x[2] * g[2].transpose()
        + x[3] * g[3].transpose()
}

/// Convergence threshold of the rotation extraction (the norm of its last axis-angle update).
pub const ROT_EPS: f64 = 1e-11;

/// Rotation of the polar decomposition of `F`.
///
/// For `det F > 0`: first [`refine_rotation`], Newton's method on the rotation itself from
/// `guess` (in the solver, the element's rotation at the previous iterate, a few milliradians
/// away, so one or two steps converge); if that does not converge to the polar rotation, the
/// scaled Newton iteration of [`higham_rotation`] from `guess`, which converges from any guess.
///
/// Collapsed (`det F <= 1e-3 |F|^3`) or inverted: the rotation maximising `tr(R^T F)`,
/// `R = U diag(1, 1, det(U V^T)) V^T` from the SVD `F = U S V^T` (the polar rotation where
/// `det F > 0`, the nearest proper rotation otherwise; Kabsch 1976), and if the SVD fails the
/// iteration of Mueller et al. 2016 warm-started from `guess`.
#[inline]
pub fn rotation(f: &Matrix3<f64>, guess: Rotation3<f64>) -> Rotation3<f64> {
    let det = f.determinant();
    let scale = f.norm();
    if det > 1e-3 * scale * scale * scale {
        if let Some(r) = refine_rotation(f, &guess) {
            return r;
        }
        if let Some(r) = higham_rotation(f, &guess) {
            return r;
        }
    }
    max_trace_rotation(f).unwrap_or_else(|| Rotation3::from_matrix_eps(f, ROT_EPS, 100, guess))
}

/// Newton steps this many at most in [`refine_rotation`].
pub const REFINE_STEPS: usize = 6;

/// The polar rotation of `F` by Newton's method on the rotation, from `guess`; `None` if it
/// does not reach it in [`REFINE_STEPS`] steps (`rotation` then falls back to
/// [`higham_rotation`]).
///
/// With `Q` the current rotation and `X = Q^T F`, write the polar rotation as `Q R'` with
/// `R' = exp([w]x)`. Then `X = R' S` with `S` symmetric, and to first order in `w`,
/// `X - X^T = [w]x S + S [w]x = [(tr(S) I - S) w]x` (the identity of the polar calculus in the
/// module doc). So each step solves
///
/// `(tr(S) I - S) w = axial(X - X^T)`, `S = sym(X)`,
///
/// and sets `Q <- Q R(w)`, with `R(w)` the rotation of the unit quaternion along `(1, w/2)`
/// (angle `2 atan(|w|/2) = |w| + O(|w|^3)`: still Newton's step to second order, with no
/// trigonometry). The error after a step is `O(|w|^2)`, so the iteration stops once
/// `|w| < 1e-6`; the result then matches the SVD's polar rotation to about `1e-12`.
///
/// The fixed points of the step are all `Q` with `Q^T F` symmetric: the polar rotation (`S`
/// positive definite) but also rotations by pi about an eigenvector of the stretch, where `S`
/// has two negative eigenvalues `s_j`, `s_k` and `tr(S) I - S` (eigenvalues `s_j + s_k`, ...)
/// is not positive definite. Each step therefore requires `tr(S) I - S` positive definite
/// (its `LDL^T` pivots, relative to `tr(S)`, above `1e-6`): with `det F = det S > 0` that rules
/// out every fixed point but the polar one.
#[inline]
pub fn refine_rotation(f: &Matrix3<f64>, guess: &Rotation3<f64>) -> Option<Rotation3<f64>> {
    let mut q = *guess.matrix();
    for _ in 0..REFINE_STEPS {
        let x = q.transpose() * f;
        let a = Vector3::new(x[(2, 1)] - x[(1, 2)], x[(0, 2)] - x[(2, 0)], x[(1, 0)] - x[(0, 1)]);
        let tr = x[(0, 0)] + x[(1, 1)] + x[(2, 2)];
        // M = tr(S) I - S, symmetric; LDL^T by hand.
        let m00 = tr - x[(0, 0)];
        let m11 = tr - x[(1, 1)];
        let m22 = tr - x[(2, 2)];
        let m10 = -0.5 * (x[(1, 0)] + x[(0, 1)]);
        let m20 = -0.5 * (x[(2, 0)] + x[(0, 2)]);
        let m21 = -0.5 * (x[(2, 1)] + x[(1, 2)]);
        let tiny = 1e-6 * tr;
        if m00 <= tiny {
            return None;
        }
        let l10 = m10 / m00;
        let l20 = m20 / m00;
        let d1 = m11 - l10 * m10;
        if d1 <= tiny {
            return None;
        }
        let l21 = (m21 - l20 * m10) / d1;
        let d2 = m22 - l20 * m20 - l21 * l21 * d1;
        if d2 <= tiny {
            return None;
        }
        // Solve L D L^T w = a.
        let y0 = a.x;
        let y1 = a.y - l10 * y0;
        let y2 = a.z - l20 * y0 - l21 * y1;
        let w2 = y2 / d2;
        let w1 = y1 / d1 - l21 * w2;
        let w0 = y0 / m00 - l10 * w1 - l20 * w2;
        let w = Vector3::new(w0, w1, w2);
        if !(w.x.is_finite() && w.y.is_finite() && w.z.is_finite()) {
            return None;
        }
        q *= quaternion_rotation(0.5 * w);
        if w.norm_squared() < 1e-12 {
            // One orthonormalising step `Q <- Q (3 I - Q^T Q) / 2` (Björck & Bowie 1971): the
            // solver feeds each result back as the next guess, so without it the round-off of
            // the products would build up over the thousands of calls of a run.
            let qtq = q.transpose() * q;
            q *= (Matrix3::identity() * 3.0 - qtq) * 0.5;
            return Some(Rotation3::from_matrix_unchecked(q));
        }
    }
    None
}

/// The rotation matrix of the unit quaternion along `(1, h)`.
#[inline]
fn quaternion_rotation(h: Vector3<f64>) -> Matrix3<f64> {
    let s = 1.0 / (1.0 + h.norm_squared());
    let (x, y, z) = (h.x, h.y, h.z);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (xy, xz, yz) = (x * y, x * z, y * z);
    Matrix3::new(
        1.0 + (xx - yy - zz),
        2.0 * (xy - z),
        2.0 * (xz + y),
        2.0 * (xy + z),
        1.0 + (yy - xx - zz),
        2.0 * (yz - x),
        2.0 * (xz - y),
        2.0 * (yz + x),
        1.0 + (zz - xx - yy),
    ) * s
}

/// The polar rotation of `F` (`det F > 0`) by Higham's Newton iteration
/// `X <- (g X + (g X)^-T) / 2` with the Frobenius scaling `g = (|X^-1|_F / |X|_F)^(1/2)`
/// (Higham 1986, "Computing the polar decomposition with applications"; quadratic convergence,
/// exact polar), run on `Q^T F` with `Q = guess`: since `polar(Q^T F) = Q^T polar(F)` for a
/// rotation `Q`, the result is the same rotation, and `Q^T F` near symmetric takes fewer steps.
/// `None` if an iterate is singular or 30 steps do not converge.
pub fn higham_rotation(f: &Matrix3<f64>, guess: &Rotation3<f64>) -> Option<Rotation3<f64>> {
    let q = guess.matrix();
    let mut x = q.transpose() * f;
    for _ in 0..30 {
        let inv = x.try_inverse()?;
        let g = (inv.norm() / x.norm()).sqrt();
        let next = (x * g + inv.transpose() / g) * 0.5;
        let delta = (next - x).norm();
        x = next;
        if delta < 1e-5 {
            // Quadratic convergence: the error is now about delta^2 <= 1e-10, and one more
            // step takes it to round-off.
            let inv = x.try_inverse()?;
            x = (x + inv.transpose()) * 0.5;
            return Some(Rotation3::from_matrix_unchecked(q * x));
        }
    }
    None
}

/// The rotation maximising `tr(R^T F)` by SVD: `R = U diag(1, 1, det(U V^T)) V^T`, the sign
/// on the direction of the smallest singular value; `None` if the SVD does not converge or is
/// not finite.
fn max_trace_rotation(f: &Matrix3<f64>) -> Option<Rotation3<f64>> {
    let svd = f.try_svd(true, true, 1e-15, 200)?;
    let (mut u, vt) = (svd.u?, svd.v_t?);
    if (u * vt).determinant() < 0.0 {
        let mut imin = 0;
        for c in 1..3 {
            if svd.singular_values[c] < svd.singular_values[imin] {
                imin = c;
            }
        }
        for r in 0..3 {
            u[(r, imin)] = -u[(r, imin)];
        }
    }
    let r = u * vt;
    r.iter().all(|v| v.is_finite()).then(|| Rotation3::from_matrix_unchecked(r))
}

/// Strain in the rotated frame, `sym(R^T F) - I`.
#[inline]
fn strain(f: &Matrix3<f64>, r: &Rotation3<f64>) -> Matrix3<f64> {
    let rf = r.matrix().transpose() * f;
    (rf + rf.transpose()) * 0.5 - Matrix3::identity()
}

/// Energy `W = V (mu eps:eps + lambda/2 tr(eps)^2)`: the co-rotated linear energy (Müller &
/// Gross 2004; Sifakis & Barbic 2012).
pub fn energy(e: &ElementRest, f: &Matrix3<f64>, r: &Rotation3<f64>) -> f64 {
    let eps = strain(f, r);
    e.volume * (e.mu * eps.norm_squared() + 0.5 * e.lambda * eps.trace().powi(2))
}

/// Elastic forces `f_a = -V P g_a` with gradients `g` (possibly muscle-modified): the warped
/// force `f = -R K (R^T x - X)` of Müller & Gross 2004.
#[inline]
pub fn forces(
    e: &ElementRest,
    g: &[Vector3<f64>; 4],
    f: &Matrix3<f64>,
    r: &Rotation3<f64>,
    out: &mut [Vector3<f64>; 4],
) {
    let eps = strain(f, r);
    let stress = eps * (2.0 * e.mu) + Matrix3::identity() * (e.lambda * eps.trace());
    let p = r.matrix() * stress * e.volume;
    for a in 0..4 {
        out[a] = -(p * g[a]);
    }
}

/// Warped stiffness blocks `K_ab` (row node `a`, column node `b`), shape `(4, 4)` of 3x3:
/// `R K R^T` of Müller & Gross 2004 with the linear element stiffness
/// `K_ab = V [lambda g_a g_b^T + mu g_b g_a^T + mu (g_a . g_b) I]` (Sifakis & Barbic 2012).
#[inline]
pub fn stiffness(
    e: &ElementRest,
    g: &[Vector3<f64>; 4],
    r: &Rotation3<f64>,
    out: &mut [[Matrix3<f64>; 4]; 4],
) {
    let h = [r * g[0], r * g[1], r * g[2], r * g[3]];
    for a in 0..4 {
        for b in a..4 {
            let k = (h[a] * h[b].transpose() * e.lambda
                + h[b] * h[a].transpose() * e.mu
                + Matrix3::identity() * (e.mu * g[a].dot(&g[b])))
                * e.volume;
            out[a][b] = k;
            out[b][a] = k.transpose();
        }
    }
}

/// Tangent blocks `K_ab = d^2 W / dx_a dx_b` (exact for the exact polar `R`), or with `project`
/// the positive semi-definite projection of the rotational part (see the module doc).
pub fn tangent(
    e: &ElementRest,
    g: &[Vector3<f64>; 4],
    f: &Matrix3<f64>,
    r: &Rotation3<f64>,
    project: bool,
    out: &mut [[Matrix3<f64>; 4]; 4],
) {
    stiffness(e, g, r, out);
    let rt = r.matrix().transpose();
    let s = rt * f;
    let s = (s + s.transpose()) * 0.5;
    let c = e.lambda * (s.trace() - 3.0) - 2.0 * e.mu;
    let eig = nalgebra::SymmetricEigen::new(s);
    let sig = eig.eigenvalues;
    let mut bd = Vector3::zeros();
    for i in 0..3 {
        let denom = sig[(i + 1) % 3] + sig[(i + 2) % 3];
        let mut b = if denom > 1e-9 { e.mu + c / denom } else { 0.0 };
        if project {
            b = b.max(0.0);
        }
        bd[i] = b;
    }
    let q = eig.eigenvectors;
    let bm = q * Matrix3::from_diagonal(&bd) * q.transpose() * e.volume;
    let cm: [Matrix3<f64>; 4] = std::array::from_fn(|a| g[a].cross_matrix() * rt);
    for a in 0..4 {
        let left = cm[a].transpose() * bm;
        for b in a..4 {
            let k = left * cm[b];
            out[a][b] += k;
            if b != a {
                out[b][a] += k.transpose();
            }
        }
    }
}

/// `cof(F) = det(F) F^-T`, columns `f1 x f2, f2 x f0, f0 x f1` of the columns `f_i` of `F`.
#[inline]
fn cofactor(f: &Matrix3<f64>) -> Matrix3<f64> {
    let (c0, c1, c2) = (f.column(0), f.column(1), f.column(2));
    Matrix3::from_columns(&[c1.cross(&c2), c2.cross(&c0), c0.cross(&c1)])
}

/// `(psi(J), psi'(J), psi''(J))` of the guard, `psi = k (J0 - J)^3 / (3 J0)` below `J0`.
#[inline]
fn guard_psi(e: &ElementRest, j: f64) -> (f64, f64, f64) {
    let d = e.guard_below - j;
    if e.guard <= 0.0 || d <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let s = e.guard / e.guard_below;
    (s * d * d * d / 3.0, -s * d * d, 2.0 * s * d)
}

/// Whether the guard acts at `F` (`k > 0` and `det F < J0`).
#[inline]
pub fn guard_active(e: &ElementRest, f: &Matrix3<f64>) -> bool {
    e.guard > 0.0 && f.determinant() < e.guard_below
}

/// Energy of the volume guard, `W_g = V psi(J)` with `J = det F` and
/// `psi(J) = k (J0 - J)^3 / (3 J0)` for `J < J0`, 0 above: C2 at `J0`, so elements that keep
/// their volume are untouched, and the restoring pressure `-psi'(J) = k (J0 - J)^2 / J0` grows
/// without bound as an element collapses and inverts (co-rotational elasticity alone resists
/// inversion only linearly).
pub fn guard_energy(e: &ElementRest, f: &Matrix3<f64>) -> f64 {
    e.volume * guard_psi(e, f.determinant()).0
}

/// Adds the guard's forces `f_a = -V psi'(J) cof(F) g_a` (since `dJ/dx_a = cof(F) g_a`).
#[inline]
pub fn guard_forces(
    e: &ElementRest,
    g: &[Vector3<f64>; 4],
    f: &Matrix3<f64>,
    out: &mut [Vector3<f64>; 4],
) {
    let (_, d1, _) = guard_psi(e, f.determinant());
    if d1 == 0.0 {
        return;
    }
    let c = cofactor(f) * (-e.volume * d1);
    for a in 0..4 {
        out[a] += c * g[a];
    }
}

/// Adds the guard's stiffness blocks. Exact (`d^2 W_g / dx_a dx_b`):
/// `V [psi'' (cof g_a)(cof g_b)^T - psi' [F (g_a x g_b)]x]`, from
/// `d^2 J / dF_ij dF_kl = e_ikm e_jln F_mn`. With `exact = false` only the first, positive
/// semi-definite term (`psi'' >= 0`), which the solver's matrix uses.
#[inline]
pub fn guard_stiffness(
    e: &ElementRest,
    g: &[Vector3<f64>; 4],
    f: &Matrix3<f64>,
    exact: bool,
    out: &mut [[Matrix3<f64>; 4]; 4],
) {
    let (_, d1, d2) = guard_psi(e, f.determinant());
    if d1 == 0.0 && d2 == 0.0 {
        return;
    }
    let cof = cofactor(f);
    let c: [Vector3<f64>; 4] = std::array::from_fn(|a| cof * g[a]);
    for a in 0..4 {
        for b in a..4 {
            let mut k = c[a] * c[b].transpose() * (e.volume * d2);
            if exact && b != a {
                k -= (f * g[a].cross(&g[b])).cross_matrix() * (e.volume * d1);
            }
            out[a][b] += k;
            if b != a {
                out[b][a] += k.transpose();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rig::testing::{fd_gradient_check, fd_jacobian_check};

    fn random_tet(rng: &mut ChaCha8Rng) -> [Vector3<f64>; 4] {
        loop {
            let x: [Vector3<f64>; 4] = std::array::from_fn(|_| {
                Vector3::new(rng.random::<f64>(), rng.random::<f64>(), rng.random::<f64>())
            });
            let det = (x[1] - x[0]).dot(&(x[2] - x[0]).cross(&(x[3] - x[0])));
            if det > 0.05 {
                return x;
            }
        }
    }

    fn perturb(rng: &mut ChaCha8Rng, x: &[Vector3<f64>; 4], s: f64) -> [Vector3<f64>; 4] {
        let rot = Rotation3::from_euler_angles(
            rng.random::<f64>() * 3.0,
            rng.random::<f64>() * 3.0,
            rng.random::<f64>() * 3.0,
        );
        std::array::from_fn(|a| {
            rot * x[a]
                + Vector3::new(
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                ) * s
        })
    }

    fn exact_energy(e: &ElementRest, x: &[Vector3<f64>; 4]) -> f64 {
        let f = deformation_gradient(&e.g, x);
        energy(e, &f, &rotation(&f, Rotation3::identity()))
    }

    /// `rotation` is the polar rotation (SVD: `U V^T`) for `det F > 0` whatever the guess, and
    /// for collapsed or inverted `F` the proper rotation maximising `tr(R^T F)`: no other
    /// rotation near it scores higher.
    #[test]
    fn rotation_is_the_polar_rotation_for_any_guess() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for case in 0..200 {
            let f = Matrix3::from_fn(|_, _| rng.random::<f64>() - 0.5)
                + Matrix3::identity() * if case % 2 == 0 { 1.0 } else { 0.0 };
            let guess = Rotation3::from_scaled_axis(Vector3::from_fn(|_, _| {
                (rng.random::<f64>() - 0.5) * if case % 4 < 2 { 0.1 } else { 6.0 }
            }));
            let r = rotation(&f, guess);
            let m = r.matrix();
            assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12, "case {case}");
            assert!((m.determinant() - 1.0).abs() < 1e-12, "case {case}");
            if f.determinant() > 1e-3 * f.norm().powi(3) {
                let svd = f.svd(true, true);
                let polar = svd.u.unwrap() * svd.v_t.unwrap();
                assert!((m - polar).norm() < 1e-10, "case {case}: {}", (m - polar).norm());
            }
            let score = (m.transpose() * f).trace();
            for k in 0..3 {
                for sgn in [-1.0, 1.0] {
                    let w = Vector3::from_fn(|i, _| if i == k { sgn * 1e-4 } else { 0.0 });
                    let q = Rotation3::from_scaled_axis(w) * r;
                    assert!((q.matrix().transpose() * f).trace() <= score + 1e-12, "case {case}");
                }
            }
        }
    }

    /// `refine_rotation` (the solver's fast path) reaches the polar rotation from a guess up to
    /// 0.3 rad away, and refuses the other fixed point of its step: the polar rotation turned
    /// by pi about an eigenvector of the stretch, where `Q^T F` is symmetric too.
    #[test]
    fn refine_rotation_finds_the_polar_rotation_and_refuses_the_flipped_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut v = |s: f64| Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * s);
        for case in 0..200 {
            let r = Rotation3::from_scaled_axis(v(6.0));
            let q = Rotation3::from_scaled_axis(v(6.0));
            let stretch = Matrix3::identity() + Matrix3::from_diagonal(&v(0.6));
            let s = q.matrix() * stretch * q.matrix().transpose();
            let f = r.matrix() * s;
            let guess = r * Rotation3::from_scaled_axis(v(0.6 / 3f64.sqrt()));
            let got = refine_rotation(&f, &guess).unwrap_or_else(|| panic!("case {case}"));
            assert!((got.matrix() - r.matrix()).norm() < 1e-11, "case {case}");
            let m = got.matrix();
            assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-13, "case {case}");
            // Turned by pi about the stretch's first eigenvector: Q^T F = diag(1, -1, -1) S'
            // is symmetric, so the step is 0 there, but it is not the polar rotation.
            let axis = nalgebra::Unit::new_normalize(q.matrix().column(0).into_owned());
            let flipped = r * Rotation3::from_axis_angle(&axis, std::f64::consts::PI);
            assert!(refine_rotation(&f, &flipped).is_none(), "case {case}");
            let fallback = rotation(&f, flipped);
            assert!((fallback.matrix() - r.matrix()).norm() < 1e-10, "case {case}");
        }
    }

    /// Warm-started along a path of 100,000 slowly turning and stretching `F` (as the solver
    /// chains each element's rotation through every iterate and pose), the rotation stays
    /// orthonormal and polar: round-off in `Q R(w)` does not build up.
    #[test]
    fn chained_rotations_stay_orthonormal() {
        let mut r = Rotation3::identity();
        for k in 0..100_000 {
            let t = k as f64 * 1e-3;
            let turn = Rotation3::from_scaled_axis(Vector3::new(t.sin(), 0.5 * t, t.cos()));
            let s = Matrix3::new(1.1, 0.05, 0.0, 0.05, 0.95, 0.02, 0.0, 0.02, 1.0 + 0.1 * t.sin());
            let f = turn.matrix() * s;
            r = rotation(&f, r);
            if k % 10_000 == 9_999 {
                let m = r.matrix();
                assert!(
                    (m.transpose() * m - Matrix3::identity()).norm() < 1e-13,
                    "step {k}: {:e}",
                    (m.transpose() * m - Matrix3::identity()).norm()
                );
                assert!((m - turn.matrix()).norm() < 1e-11, "step {k}");
            }
        }
    }

    /// The 4 node positions (or forces) as one `(12,)` vector, node-major.
    fn flat(x: &[Vector3<f64>; 4]) -> Vec<f64> {
        x.iter().flat_map(|v| [v.x, v.y, v.z]).collect()
    }

    fn unflat(v: &[f64]) -> [Vector3<f64>; 4] {
        std::array::from_fn(|a| Vector3::new(v[3 * a], v[3 * a + 1], v[3 * a + 2]))
    }

    /// The Jacobian of the forces, `-K`, as `(12, 12)` row-major (row `3a + i`, column `3b + c`).
    fn minus_k(k: &[[Matrix3<f64>; 4]; 4]) -> Vec<f64> {
        let mut j = vec![0.0; 144];
        for a in 0..4 {
            for b in 0..4 {
                for i in 0..3 {
                    for c in 0..3 {
                        j[(3 * a + i) * 12 + 3 * b + c] = -k[a][b][(i, c)];
                    }
                }
            }
        }
        j
    }

    #[test]
    fn force_is_minus_energy_gradient() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let rest = random_tet(&mut rng);
            let e = ElementRest::new(&rest, 1000.0, 0.4).unwrap();
            let x = perturb(&mut rng, &rest, 0.3);
            let f = deformation_gradient(&e.g, &x);
            if f.determinant() < 0.2 {
                continue;
            }
            let r = rotation(&f, Rotation3::identity());
            let mut out = [Vector3::zeros(); 4];
            forces(&e, &e.g, &f, &r, &mut out);
            let grad: Vec<f64> = flat(&out).iter().map(|f| -f).collect();
            let err = fd_gradient_check(|v| exact_energy(&e, &unflat(v)), &flat(&x), &grad, 1e-6);
            assert!(err <= 1e-5, "forces vs -grad energy: relative error {err}");
        }
    }

    #[test]
    fn stiffness_is_minus_force_gradient_at_fixed_rotation() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..20 {
            let rest = random_tet(&mut rng);
            let e = ElementRest::new(&rest, 1000.0, 0.45).unwrap();
            let x = perturb(&mut rng, &rest, 0.3);
            let r = rotation(&deformation_gradient(&e.g, &x), Rotation3::identity());
            let mut k = [[Matrix3::zeros(); 4]; 4];
            stiffness(&e, &e.g, &r, &mut k);
            let force_at = |v: &[f64]| {
                let mut out = [Vector3::zeros(); 4];
                forces(&e, &e.g, &deformation_gradient(&e.g, &unflat(v)), &r, &mut out);
                flat(&out)
            };
            let err = fd_jacobian_check(force_at, &flat(&x), &minus_k(&k), 1e-6);
            assert!(err <= 1e-6, "stiffness vs -grad forces: relative error {err}");
        }
    }

    #[test]
    fn exact_tangent_is_minus_force_gradient() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut tested = 0;
        while tested < 20 {
            let rest = random_tet(&mut rng);
            let e = ElementRest::new(&rest, 1000.0, 0.45).unwrap();
            let x = perturb(&mut rng, &rest, 0.25);
            let f0 = deformation_gradient(&e.g, &x);
            if f0.determinant() < 0.3 {
                continue;
            }
            tested += 1;
            let r = rotation(&f0, Rotation3::identity());
            let mut k = [[Matrix3::zeros(); 4]; 4];
            tangent(&e, &e.g, &f0, &r, false, &mut k);
            let scale = k.iter().flatten().map(|m| m.norm()).fold(0.0, f64::max);
            let force_at = |v: &[f64]| {
                let f = deformation_gradient(&e.g, &unflat(v));
                let mut out = [Vector3::zeros(); 4];
                forces(&e, &e.g, &f, &rotation(&f, r), &mut out);
                flat(&out)
            };
            let err = fd_jacobian_check(force_at, &flat(&x), &minus_k(&k), 1e-6);
            assert!(err <= 1e-5, "exact tangent vs -grad forces: relative error {err}");
            // The projection only removes negative curvature: v^T K_proj v >= v^T K v.
            let mut kp = [[Matrix3::zeros(); 4]; 4];
            tangent(&e, &e.g, &f0, &r, true, &mut kp);
            let v: [Vector3<f64>; 4] = std::array::from_fn(|_| {
                Vector3::new(
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                )
            });
            let quad = |m: &[[Matrix3<f64>; 4]; 4]| -> f64 {
                (0..4).map(|a| (0..4).map(|b| v[a].dot(&(m[a][b] * v[b]))).sum::<f64>()).sum()
            };
            assert!(quad(&kp) >= quad(&k) - 1e-9 * scale);
            assert!(quad(&kp) >= -1e-9 * scale);
        }
    }

    #[test]
    fn rigid_motion_gives_zero_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..20 {
            let rest = random_tet(&mut rng);
            let e = ElementRest::new(&rest, 1000.0, 0.45).unwrap();
            let x = perturb(&mut rng, &rest, 0.0);
            let f = deformation_gradient(&e.g, &x);
            let r = rotation(&f, Rotation3::identity());
            let mut out = [Vector3::zeros(); 4];
            forces(&e, &e.g, &f, &r, &mut out);
            for v in out {
                assert!(v.norm() < 1e-9 * 1000.0, "{v}");
            }
            assert!(energy(&e, &f, &r).abs() < 1e-18 * 1000.0);
        }
    }

    #[test]
    fn guard_force_and_stiffness_are_energy_derivatives() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut tested = 0;
        let mut inverted = 0;
        while tested < 40 {
            let rest = random_tet(&mut rng);
            let mut e = ElementRest::new(&rest, 1000.0, 0.45).unwrap();
            e.guard = 5000.0;
            e.guard_below = 0.8;
            let x = perturb(&mut rng, &rest, 0.6);
            let f0 = deformation_gradient(&e.g, &x);
            let j = f0.determinant();
            // Away from the kink of psi'' at J0, where the energy is C2 but not C3.
            if !guard_active(&e, &f0) || (j - e.guard_below).abs() < 0.05 {
                continue;
            }
            tested += 1;
            inverted += (j <= 0.0) as u32;
            let mut out = [Vector3::zeros(); 4];
            guard_forces(&e, &e.g, &f0, &mut out);
            let mut k = [[Matrix3::zeros(); 4]; 4];
            guard_stiffness(&e, &e.g, &f0, true, &mut k);
            let kscale = k.iter().flatten().map(|m| m.norm()).fold(0.0, f64::max);
            assert!(out.iter().any(|v| v.norm() > 0.0));
            let energy_at = |v: &[f64]| guard_energy(&e, &deformation_gradient(&e.g, &unflat(v)));
            let force_at = |v: &[f64]| {
                let mut o = [Vector3::zeros(); 4];
                guard_forces(&e, &e.g, &deformation_gradient(&e.g, &unflat(v)), &mut o);
                flat(&o)
            };
            let grad: Vec<f64> = flat(&out).iter().map(|f| -f).collect();
            let err = fd_gradient_check(energy_at, &flat(&x), &grad, 1e-6);
            assert!(err <= 1e-6, "J {j}: guard forces vs -grad energy: relative error {err}");
            let err = fd_jacobian_check(force_at, &flat(&x), &minus_k(&k), 1e-6);
            assert!(err <= 1e-5, "J {j}: guard stiffness vs -grad forces: relative error {err}");
            // The solver's part is positive semi-definite.
            let mut kp = [[Matrix3::zeros(); 4]; 4];
            guard_stiffness(&e, &e.g, &f0, false, &mut kp);
            let v: [Vector3<f64>; 4] = std::array::from_fn(|_| {
                Vector3::new(
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                )
            });
            let quad: f64 =
                (0..4).map(|a| (0..4).map(|b| v[a].dot(&(kp[a][b] * v[b]))).sum::<f64>()).sum();
            assert!(quad >= -1e-9 * kscale);
        }
        assert!(inverted > 0, "some tested states are inverted");
        // Off above J0 and when disabled.
        let rest = random_tet(&mut rng);
        let mut e = ElementRest::new(&rest, 1000.0, 0.45).unwrap();
        let f = Matrix3::identity() * 0.5;
        assert_eq!(guard_energy(&e, &f), 0.0);
        e.guard = 1.0;
        e.guard_below = 0.1;
        assert_eq!(guard_energy(&e, &f), 0.0);
        e.guard_below = 0.5;
        assert!(guard_energy(&e, &f) > 0.0);
    }
}
