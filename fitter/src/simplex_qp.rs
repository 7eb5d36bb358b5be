//! The simplex-constrained, `K`-sparse quadratic program of one vertex's skinning weights:
//! `min_w f(w) = w^T G w - 2 b^T w` subject to `w >= 0`, `sum w = 1`, at most `K` non-zeros,
//! for the Gram matrix `G` `(B, B)` and right-hand side `b` `(B,)` that [`crate::weights`]
//! assembles: the weight update of SSDR (Le & Deng 2012) under the constraints of Mukai 2015's
//! slide "Constrained Least Square Problem" (non-negative, partition of unity, maximum count of
//! non-zeros for each vertex).
//!
//! The simplex-constrained problem is solved exactly by a primal active-set method
//! (Lawson-Hanson on the simplex, `simplex_qp`: each step solves the equality-constrained
//! problem on the passive set by Cholesky, `eq_solve`). If the exact solution has more than
//! `K` non-zeros, the support is reduced by backward elimination: repeatedly drop the bone
//! whose removal (with an exact re-solve on the rest) costs least. The result is compared with
//! the exact solution on the `K` largest weights (Mukai's rule: keep the `K` largest, re-solve)
//! and on the previous support, and the best is kept (`solve_vertex`).

/// Per-thread scratch for one vertex's solve, sized for `B` bones.
pub(crate) struct Workspace {
    n: usize,
    /// The Gram matrix `G`, shape `(B, B)`.
    pub g: Vec<f64>,
    /// The right-hand side `b`, shape `(B,)`.
    pub b: Vec<f64>,
    /// `G` and `b` with the smoothness prior, used instead when `smooth`.
    pub gs: Vec<f64>,
    pub bs: Vec<f64>,
    pub smooth: bool,
    /// Dense weights of the last `simplex_qp`, shape `(B,)`.
    pub w: Vec<f64>,
    z: Vec<f64>,
    x: Vec<f64>,
    y: Vec<f64>,
    chol: Vec<f64>,
    passive: Vec<usize>,
    set: Vec<usize>,
    trial: Vec<usize>,
    cand: Vec<f64>,
    /// The chosen weights of `solve_vertex`, shape `(B,)`.
    pub best: Vec<f64>,
    /// Scratch for bone orderings, capacity `B`.
    pub order: Vec<usize>,
}

impl Workspace {
    pub fn new(n: usize) -> Self {
        Workspace {
            n,
            g: vec![0.0; n * n],
            b: vec![0.0; n],
            gs: vec![0.0; n * n],
            bs: vec![0.0; n],
            smooth: false,
            w: vec![0.0; n],
            z: vec![0.0; n],
            x: vec![0.0; n],
            y: vec![0.0; n],
            chol: vec![0.0; n * n],
            passive: Vec::with_capacity(n),
            set: Vec::with_capacity(n),
            trial: Vec::with_capacity(n),
            cand: vec![0.0; n],
            best: vec![0.0; n],
            order: Vec::with_capacity(n),
        }
    }
}

/// `w^T G w - 2 b^T w` for dense `w`.
#[inline]
pub(crate) fn objective(g: &[f64], b: &[f64], n: usize, w: &[f64]) -> f64 {
    let mut f = 0.0;
    for a in 0..n {
        if w[a] == 0.0 {
            continue;
        }
        let mut s = 0.0;
        for c in 0..n {
            if w[c] != 0.0 {
                s += g[a * n + c] * w[c];
            }
        }
        f += w[a] * (s - 2.0 * b[a]);
    }
    f
}

/// Chooses the best `<= k`-sparse simplex weights of one vertex into `ws.best`, using the
/// Gram `ws.g`/`ws.b` (or the smoothed `ws.gs`/`ws.bs` when `ws.smooth`).
///
/// Mukai 2015, slide "Constrained Least Square Problem", the weight constraints: non-negative,
/// partition of unity, maximum count of non-zeros for each vertex.
pub(crate) fn solve_vertex(
    ws: &mut Workspace,
    k: usize,
    prev: Option<(&[u32], &[f64])>,
    active: &[bool],
) {
    let n = ws.n;
    let smooth = std::mem::replace(&mut ws.smooth, false);
    let (g, b) = if smooth {
        (std::mem::take(&mut ws.gs), std::mem::take(&mut ws.bs))
    } else {
        (std::mem::take(&mut ws.g), std::mem::take(&mut ws.b))
    };
    let mut best_f = f64::INFINITY;
    ws.best.fill(0.0);
    // 1. exact solution over all bones.
    ws.set.clear();
    ws.set.extend((0..n).filter(|&a| active[a]));
    let f_all = simplex_qp(&g, &b, n, ws);
    let nnz = ws.w.iter().filter(|&&x| x > 0.0).count();
    if nnz <= k {
        ws.best.copy_from_slice(&ws.w);
        best_f = f_all;
    } else {
        ws.cand.copy_from_slice(&ws.w);
        // 2a. Mukai: the k largest, re-solved.
        ws.order.clear();
        ws.order.extend((0..n).filter(|&a| ws.cand[a] > 0.0));
        let cand = &ws.cand;
        ws.order.sort_by(|&x, &y| {
            cand[y].partial_cmp(&cand[x]).unwrap_or(std::cmp::Ordering::Equal).then(x.cmp(&y))
        });
        ws.set.clear();
        for s in 0..k {
            ws.set.push(ws.order[s]);
        }
        let f = simplex_qp(&g, &b, n, ws);
        if f < best_f {
            best_f = f;
            ws.best.copy_from_slice(&ws.w);
        }
        // 2b. backward elimination from the exact support (at most 3k + 2 largest).
        let keep = ws.order.len().min(3 * k + 2);
        ws.passive.clear();
        ws.passive.extend_from_slice(&ws.order[..keep]);
        while ws.passive.len() > k {
            let mut drop_at = 0;
            let mut drop_f = f64::INFINITY;
            for r in 0..ws.passive.len() {
                ws.set.clear();
                for (s, &a) in ws.passive.iter().enumerate() {
                    if s != r {
                        ws.set.push(a);
                    }
                }
                let f = simplex_qp(&g, &b, n, ws);
                if f < drop_f {
                    drop_f = f;
                    drop_at = r;
                }
            }
            ws.passive.remove(drop_at);
        }
        ws.set.clear();
        ws.set.extend_from_slice(&ws.passive);
        let f = simplex_qp(&g, &b, n, ws);
        if f < best_f {
            best_f = f;
            ws.best.copy_from_slice(&ws.w);
        }
    }
    // 3. the previous support, re-solved exactly: never worse than the previous weights. A
    // previous skin with more than `k` influences (a refit to a smaller `K`) offers its `k`
    // largest weights, so the support stays within `k`.
    if let Some((pb, pw)) = prev {
        ws.set.clear();
        ws.order.clear();
        ws.order.extend((0..pb.len()).filter(|&s| pw[s] > 0.0 && (pb[s] as usize) < n));
        ws.order.sort_by(|&x, &y| {
            pw[y].partial_cmp(&pw[x]).unwrap_or(std::cmp::Ordering::Equal).then(x.cmp(&y))
        });
        for s in 0..ws.order.len() {
            let bone = pb[ws.order[s]] as usize;
            if ws.set.len() < k && !ws.set.contains(&bone) {
                ws.set.push(bone);
            }
        }
        if !ws.set.is_empty() {
            let f = simplex_qp(&g, &b, n, ws);
            if f < best_f {
                ws.best.copy_from_slice(&ws.w);
            }
        }
    }
    if smooth {
        ws.gs = g;
        ws.bs = b;
    } else {
        ws.g = g;
        ws.b = b;
    }
}

/// Exact `min w^T G w - 2 b^T w` over the simplex restricted to the bones in `ws.set`; writes
/// the dense solution into `ws.w` and returns the objective. Primal active set.
fn simplex_qp(g: &[f64], b: &[f64], n: usize, ws: &mut Workspace) -> f64 {
    ws.w.fill(0.0);
    let set_len = ws.set.len();
    if set_len == 0 {
        return f64::INFINITY;
    }
    // Start at the best vertex of the simplex.
    let mut j0 = ws.set[0];
    let mut f0 = f64::INFINITY;
    let mut scale: f64 = 0.0;
    for &j in &ws.set {
        let f = g[j * n + j] - 2.0 * b[j];
        scale = scale.max(g[j * n + j].abs());
        if f < f0 {
            f0 = f;
            j0 = j;
        }
    }
    ws.w[j0] = 1.0;
    if set_len == 1 {
        return f0;
    }
    let scale = if scale > 0.0 { scale } else { 1.0 };
    let tol = 1e-13 * scale;
    // (`passive` belongs to the elimination loop; the active set lives in `trial`.)
    ws.trial.clear();
    ws.trial.push(j0);
    let cap = 4 * set_len + 8;
    for _ in 0..cap {
        // Gradient (halved) r = G w - b on the set; multiplier from the passive set.
        let mut lambda = 0.0;
        for &p in &ws.trial {
            lambda += grad(g, b, n, &ws.w, p);
        }
        lambda /= ws.trial.len() as f64;
        let mut add = usize::MAX;
        let mut most = -tol;
        for &j in &ws.set {
            if ws.trial.contains(&j) {
                continue;
            }
            let r = grad(g, b, n, &ws.w, j) - lambda;
            if r < most {
                most = r;
                add = j;
            }
        }
        if add == usize::MAX {
            break;
        }
        ws.trial.push(add);
        // Inner loop: equality-constrained solve on the passive set, step back if infeasible.
        for _ in 0..cap {
            eq_solve(g, b, n, ws);
            let mut alpha = 1.0f64;
            let mut hit = usize::MAX;
            for (s, &p) in ws.trial.iter().enumerate() {
                let z = ws.z[s];
                if z <= 0.0 {
                    let wp = ws.w[p];
                    let a = if wp - z > 0.0 { wp / (wp - z) } else { 0.0 };
                    if a < alpha {
                        alpha = a;
                        hit = s;
                    }
                }
            }
            if hit == usize::MAX {
                for (s, &p) in ws.trial.iter().enumerate() {
                    ws.w[p] = ws.z[s];
                }
                break;
            }
            for (s, &p) in ws.trial.iter().enumerate() {
                ws.w[p] += alpha * (ws.z[s] - ws.w[p]);
            }
            let hp = ws.trial[hit];
            ws.w[hp] = 0.0;
            let w = &mut ws.w;
            ws.trial.retain(|&p| {
                if p == hp || w[p] <= 0.0 {
                    w[p] = 0.0;
                    false
                } else {
                    true
                }
            });
            if ws.trial.is_empty() {
                // Cannot happen for a feasible start; recover at the best vertex.
                ws.w.fill(0.0);
                ws.w[j0] = 1.0;
                ws.trial.push(j0);
                break;
            }
        }
    }
    // Renormalise (rounding) and evaluate.
    let s: f64 = ws.trial.iter().map(|&p| ws.w[p]).sum();
    if s > 0.0 {
        for &p in &ws.trial {
            ws.w[p] /= s;
        }
    }
    objective(g, b, n, &ws.w)
}

#[inline]
fn grad(g: &[f64], b: &[f64], n: usize, w: &[f64], j: usize) -> f64 {
    let row = &g[j * n..(j + 1) * n];
    let mut s = -b[j];
    for (c, &x) in w.iter().enumerate() {
        if x != 0.0 {
            s += row[c] * x;
        }
    }
    s
}

/// Solves `min w^T G w - 2 b^T w` s.t. `sum w = 1` on `ws.trial` into `ws.z` (by position).
fn eq_solve(g: &[f64], b: &[f64], n: usize, ws: &mut Workspace) {
    let m = ws.trial.len();
    let mut scale: f64 = 0.0;
    for &p in &ws.trial {
        scale = scale.max(g[p * n + p].abs());
    }
    let scale = if scale > 0.0 { scale } else { 1.0 };
    let mut ridge = 0.0;
    for attempt in 0..6 {
        for (r, &p) in ws.trial.iter().enumerate() {
            for (c, &q) in ws.trial.iter().enumerate() {
                ws.chol[r * m + c] = g[p * n + q];
            }
            ws.chol[r * m + r] += ridge;
        }
        if cholesky(&mut ws.chol[..m * m], m, 1e-14 * scale) {
            break;
        }
        ridge = scale * 1e-12 * 100f64.powi(attempt);
    }
    for (r, &p) in ws.trial.iter().enumerate() {
        ws.x[r] = b[p];
        ws.y[r] = 1.0;
    }
    chol_solve(&ws.chol[..m * m], m, &mut ws.x[..m]);
    chol_solve(&ws.chol[..m * m], m, &mut ws.y[..m]);
    let sx: f64 = ws.x[..m].iter().sum();
    let sy: f64 = ws.y[..m].iter().sum();
    let mu = if sy != 0.0 { (sx - 1.0) / sy } else { 0.0 };
    for r in 0..m {
        ws.z[r] = ws.x[r] - mu * ws.y[r];
    }
}

/// In-place lower Cholesky of the `m x m` row-major `a`; false if a pivot is below `eps`.
fn cholesky(a: &mut [f64], m: usize, eps: f64) -> bool {
    for j in 0..m {
        let mut d = a[j * m + j];
        for k in 0..j {
            d -= a[j * m + k] * a[j * m + k];
        }
        if !(d > eps) {
            return false;
        }
        let d = d.sqrt();
        a[j * m + j] = d;
        for i in j + 1..m {
            let mut s = a[i * m + j];
            for k in 0..j {
                s -= a[i * m + k] * a[j * m + k];
            }
            a[i * m + j] = s / d;
        }
    }
    true
}

/// Solves `L L^T x = rhs` in place.
fn chol_solve(l: &[f64], m: usize, x: &mut [f64]) {
    for i in 0..m {
        let mut s = x[i];
        for k in 0..i {
            s -= l[i * m + k] * x[k];
        }
        x[i] = s / l[i * m + i];
    }
    for i in (0..m).rev() {
        let mut s = x[i];
        for k in i + 1..m {
            s -= l[k * m + i] * x[k];
        }
        x[i] = s / l[i * m + i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ws_with(g: &[f64], b: &[f64]) -> Workspace {
        let n = b.len();
        let mut ws = Workspace::new(n);
        ws.g.copy_from_slice(g);
        ws.b.copy_from_slice(b);
        ws
    }

    /// Brute force over a fine grid of the 2-simplex (3 bones) agrees with the active set.
    #[test]
    fn active_set_matches_brute_force() {
        // G = A^T A for a random-ish A, b = A^T y.
        let a = [[1.0, 0.2, -0.3], [0.1, 0.9, 0.4], [-0.2, 0.3, 1.1], [0.5, -0.4, 0.2]];
        for y in [[1.0, -2.0, 0.5, 0.3], [0.2, 0.1, 3.0, -1.0], [-1.0, -1.0, -1.0, 2.0]] {
            let mut g = [0.0; 9];
            let mut b = [0.0; 3];
            for r in 0..4 {
                for p in 0..3 {
                    b[p] += a[r][p] * y[r];
                    for q in 0..3 {
                        g[p * 3 + q] += a[r][p] * a[r][q];
                    }
                }
            }
            let mut ws = ws_with(&g, &b);
            solve_vertex(&mut ws, 3, None, &[true; 3]);
            let f = objective(&g, &b, 3, &ws.best);
            let steps = 400;
            let mut fmin = f64::INFINITY;
            for s in 0..=steps {
                for t in 0..=steps - s {
                    let w = [
                        s as f64 / steps as f64,
                        t as f64 / steps as f64,
                        (steps - s - t) as f64 / steps as f64,
                    ];
                    fmin = fmin.min(objective(&g, &b, 3, &w));
                }
            }
            assert!(f <= fmin + 1e-12, "active set {f} worse than grid {fmin}");
            assert!(ws.best.iter().all(|&x| x >= 0.0));
            assert!((ws.best.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }

    /// With K = 1 the best single bone is chosen even when the unconstrained optimum mixes.
    #[test]
    fn sparsity_picks_best_support() {
        let g = [2.0, 0.5, 0.1, 0.5, 2.0, 0.2, 0.1, 0.2, 2.0];
        let b = [1.0, 1.2, 0.9];
        let mut ws = ws_with(&g, &b);
        solve_vertex(&mut ws, 1, None, &[true; 3]);
        let nnz = ws.best.iter().filter(|&&x| x > 0.0).count();
        assert_eq!(nnz, 1);
        let f = objective(&g, &b, 3, &ws.best);
        for j in 0..3 {
            let mut w = [0.0; 3];
            w[j] = 1.0;
            assert!(f <= objective(&g, &b, 3, &w) + 1e-15);
        }
    }
}
