//! LASSO by cyclic coordinate descent, with a warm-started regularisation path.
//!
//! For a standardised design `Z` (shape `(N, P)`, see [`crate::features::Design`]) and a centred
//! target `y` (shape `(N,)`), minimises
//! `f(beta) = |y - Z beta|^2 / (2N) + lambda |beta|_1`.
//! The coordinate update is the soft threshold
//! `beta_c <- S(beta_c n_c + z_c . r / N, lambda) / n_c` with `n_c = |z_c|^2 / N` and the
//! residual `r = y - Z beta` kept up to date. `lambda_max = max_c |z_c . y| / N` is the smallest
//! `lambda` at which `beta = 0`; `lambda = 0` is ordinary least squares.
//! [`lasso_path`] solves a geometric sequence of `lambda` from `lambda_max` down, each
//! warm-started from the previous solution, with the same updates in covariance form ([`Gram`]:
//! `O(P)` per update instead of `O(N)`).
use crate::features::Design;
use serde::{Deserialize, Serialize};

/// Coordinate-descent settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LassoConfig {
    /// Cap on full sweeps over the coordinates per `lambda`. Default 20000.
    pub max_sweeps: usize,
    /// A solve stops when no coordinate moves the fit by more than this times the target's
    /// standard deviation in a sweep (`max_c |delta beta_c| sqrt(n_c) <= tol * sd(y)`).
    /// Default 1e-10.
    pub tolerance: f64,
}

impl Default for LassoConfig {
    fn default() -> Self {
        LassoConfig { max_sweeps: 20000, tolerance: 1e-10 }
    }
}

/// `lambda_max = max_c |z_c . y| / N`: at or above it the solution is `beta = 0`.
pub fn lambda_max(design: &Design, y: &[f64]) -> f64 {
    let n = design.rows.max(1) as f64;
    (0..design.width()).map(|c| dot(design.column(c), y).abs() / n).fold(0.0, f64::max)
}

/// Solves at `lambda` by coordinate descent from `beta` (warm start; shape `(P,)`) and its
/// residual `residual = y - Z beta` (shape `(N,)`), both updated in place. `y_sd`: the target's
/// standard deviation (the scale of the stopping test). Returns the sweeps taken.
/// Allocates nothing.
pub fn coordinate_descent(
    design: &Design,
    lambda: f64,
    y_sd: f64,
    beta: &mut [f64],
    residual: &mut [f64],
    cfg: &LassoConfig,
) -> usize {
    let n = design.rows.max(1) as f64;
    let stop = cfg.tolerance * y_sd.max(1e-300);
    for sweep in 1..=cfg.max_sweeps {
        let mut moved = 0.0f64;
        for c in 0..design.width() {
            let nc = design.norms[c];
            if nc == 0.0 {
                beta[c] = 0.0;
                continue;
            }
            let z = design.column(c);
            let rho = beta[c] * nc + dot(z, residual) / n;
            let new = soft_threshold(rho, lambda) / nc;
            let delta = new - beta[c];
            if delta != 0.0 {
                for (r, &zk) in residual.iter_mut().zip(z) {
                    *r -= delta * zk;
                }
                beta[c] = new;
                moved = moved.max(delta.abs() * nc.sqrt());
            }
        }
        if moved <= stop {
            return sweep;
        }
    }
    cfg.max_sweeps
}

/// One point of a regularisation path.
#[derive(Clone, Debug, PartialEq)]
pub struct PathPoint {
    pub lambda: f64,
    /// Standardised coefficients, shape `(P,)`.
    pub beta: Vec<f64>,
    pub sweeps: usize,
}

/// The geometric sequence `lambda_max * ratio^(s / (count - 1))`, `s = 0..count` (largest first),
/// with `ratio = min_ratio`; a final `0` (least squares) when `include_zero`.
pub fn lambda_sequence(
    lambda_max: f64,
    count: usize,
    min_ratio: f64,
    include_zero: bool,
) -> Vec<f64> {
    let mut out: Vec<f64> = (0..count)
        .map(|s| {
            let f = if count > 1 { s as f64 / (count - 1) as f64 } else { 0.0 };
            lambda_max * min_ratio.powf(f)
        })
        .collect();
    if include_zero {
        out.push(0.0);
    }
    out
}

/// The covariance form of a problem: `G = Z^T Z / N` (shape `(P, P)`), `c = Z^T y / N`
/// (shape `(P,)`) and `sd(y)`. A coordinate update then costs `O(P)` instead of `O(N)`
/// (glmnet's "covariance updates"), which pays when `N >> P` (thousands of poses, tens of terms).
#[derive(Clone, Debug, PartialEq)]
pub struct Gram {
    pub width: usize,
    pub g: Vec<f64>,
    pub c: Vec<f64>,
    pub y_sd: f64,
}

impl Gram {
    /// `G`, `c` and `sd(y)` of `design` and the centred target `y`, shape `(N,)`.
    pub fn new(design: &Design, y: &[f64]) -> Gram {
        let p = design.width();
        let n = design.rows.max(1) as f64;
        let mut g = vec![0.0; p * p];
        for a in 0..p {
            for b in 0..=a {
                let v = dot(design.column(a), design.column(b)) / n;
                g[a * p + b] = v;
                g[b * p + a] = v;
            }
        }
        let c = (0..p).map(|a| dot(design.column(a), y) / n).collect();
        let y_sd = (y.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
        Gram { width: p, g, c, y_sd }
    }
}

/// Coordinate descent in covariance form at `lambda` from `beta` (warm start) and its gradient
/// `grad = c - G beta` (both shape `(P,)`, updated in place); the same updates and stopping test
/// as [`coordinate_descent`]. Returns the sweeps taken. Allocates nothing.
pub fn coordinate_descent_gram(
    gram: &Gram,
    lambda: f64,
    beta: &mut [f64],
    grad: &mut [f64],
    cfg: &LassoConfig,
) -> usize {
    let p = gram.width;
    let stop = cfg.tolerance * gram.y_sd.max(1e-300);
    for sweep in 1..=cfg.max_sweeps {
        let mut moved = 0.0f64;
        for c in 0..p {
            let nc = gram.g[c * p + c];
            if nc == 0.0 {
                beta[c] = 0.0;
                continue;
            }
            let rho = beta[c] * nc + grad[c];
            let new = soft_threshold(rho, lambda) / nc;
            let delta = new - beta[c];
            if delta != 0.0 {
                let row = &gram.g[c * p..(c + 1) * p];
                for (gr, &gv) in grad.iter_mut().zip(row) {
                    *gr -= gv * delta;
                }
                beta[c] = new;
                moved = moved.max(delta.abs() * nc.sqrt());
            }
        }
        if moved <= stop {
            return sweep;
        }
    }
    cfg.max_sweeps
}

/// Mukai 2015, slide "Regression with Sparsity Constraint" (the LASSO solver that zeroes most
/// coefficients of the polynomial controller).
///
/// Solves the LASSO for every `lambda` in `lambdas` (largest first), each warm-started from the
/// previous solution (covariance form, [`coordinate_descent_gram`]). `y`: the centred target,
/// shape `(N,)`.
pub fn lasso_path(
    design: &Design,
    y: &[f64],
    lambdas: &[f64],
    cfg: &LassoConfig,
) -> Vec<PathPoint> {
    let gram = Gram::new(design, y);
    let mut beta = vec![0.0; design.width()];
    let mut grad = gram.c.clone();
    lambdas
        .iter()
        .map(|&lambda| {
            let sweeps = coordinate_descent_gram(&gram, lambda, &mut beta, &mut grad, cfg);
            PathPoint { lambda, beta: beta.clone(), sweeps }
        })
        .collect()
}

/// Ordinary least squares on the columns in `support` (standardised), by Cholesky of the normal
/// equations (with a ridge of `1e-12` relative to the diagonal should they be singular).
/// Returns the full-width coefficients, zero off the support, shape `(P,)`.
pub fn least_squares_on(design: &Design, y: &[f64], support: &[usize]) -> Vec<f64> {
    let mut beta = vec![0.0; design.width()];
    let s: Vec<usize> = support.iter().copied().filter(|&c| design.norms[c] > 0.0).collect();
    if s.is_empty() {
        return beta;
    }
    let m = s.len();
    let mut g = nalgebra::DMatrix::<f64>::zeros(m, m);
    let mut b = nalgebra::DVector::<f64>::zeros(m);
    for (a, &ca) in s.iter().enumerate() {
        b[a] = dot(design.column(ca), y);
        for (bb, &cb) in s.iter().enumerate().take(a + 1) {
            let v = dot(design.column(ca), design.column(cb));
            g[(a, bb)] = v;
            g[(bb, a)] = v;
        }
    }
    let x = match g.clone().cholesky() {
        Some(ch) => ch.solve(&b),
        None => {
            let ridge = 1e-12 * (0..m).map(|a| g[(a, a)]).fold(0.0, f64::max).max(1e-300);
            for a in 0..m {
                g[(a, a)] += ridge;
            }
            match g.clone().cholesky() {
                Some(ch) => ch.solve(&b),
                None => g
                    .svd(true, true)
                    .solve(&b, 1e-14)
                    .unwrap_or_else(|_| nalgebra::DVector::zeros(m)),
            }
        }
    };
    for (a, &c) in s.iter().enumerate() {
        beta[c] = x[a];
    }
    beta
}

#[inline]
fn soft_threshold(x: f64, lambda: f64) -> f64 {
    if x > lambda {
        x - lambda
    } else if x < -lambda {
        x + lambda
    } else {
        0.0
    }
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::feature_terms;
    use rand::{Rng, SeedableRng};

    fn problem(seed: u64) -> (Design, Vec<f64>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let poses: Vec<f64> = (0..3 * 80).map(|_| rng.random_range(-1.0..1.5)).collect();
        let d = Design::new(feature_terms(3, true), &poses, 3);
        let mut y: Vec<f64> = (0..80)
            .map(|k| {
                let p = &poses[k * 3..k * 3 + 3];
                0.4 * p[0] - 0.7 * p[1] * p[1]
                    + 0.2 * p[0] * p[2]
                    + 0.05 * rng.random_range(-1.0..1.0)
            })
            .collect();
        let m = y.iter().sum::<f64>() / 80.0;
        y.iter_mut().for_each(|v| *v -= m);
        (d, y)
    }

    #[test]
    fn residual_and_covariance_forms_agree() {
        let (d, y) = problem(3);
        let lm = lambda_max(&d, &y);
        let cfg = LassoConfig::default();
        for lam in [0.5 * lm, 0.05 * lm, 0.0] {
            let n = d.rows as f64;
            let sd = (y.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
            let (mut b1, mut r) = (vec![0.0; d.width()], y.clone());
            coordinate_descent(&d, lam, sd, &mut b1, &mut r, &cfg);
            let b2 = &lasso_path(&d, &y, &[lam], &cfg)[0].beta;
            for c in 0..d.width() {
                assert!(
                    (b1[c] - b2[c]).abs() < 1e-7 * (1.0 + b1[c].abs()),
                    "{lam} {c}: {} vs {}",
                    b1[c],
                    b2[c]
                );
                assert_eq!(b1[c] == 0.0, b2[c] == 0.0, "{lam} {c}: {} vs {}", b1[c], b2[c]);
            }
        }
    }

    #[test]
    fn lambda_zero_is_least_squares() {
        let (d, y) = problem(1);
        let path = lasso_path(&d, &y, &[0.0], &LassoConfig::default());
        let all: Vec<usize> = (0..d.width()).collect();
        let ols = least_squares_on(&d, &y, &all);
        for c in 0..d.width() {
            assert!(
                (path[0].beta[c] - ols[c]).abs() < 1e-7 * (1.0 + ols[c].abs()),
                "{c}: {} vs {}",
                path[0].beta[c],
                ols[c]
            );
        }
        assert!(path[0].sweeps < LassoConfig::default().max_sweeps);
    }

    #[test]
    fn lambda_max_leaves_nothing_and_below_it_something() {
        let (d, y) = problem(2);
        let lm = lambda_max(&d, &y);
        let path = lasso_path(&d, &y, &[lm * 1.5, lm, lm * 0.99], &LassoConfig::default());
        assert!(path[0].beta.iter().all(|&b| b == 0.0));
        assert!(path[1].beta.iter().all(|&b| b == 0.0));
        assert!(path[2].beta.iter().any(|&b| b != 0.0));
        // The KKT conditions hold on a mid-path point.
        let lam = lm * 0.1;
        let p =
            &lasso_path(&d, &y, &lambda_sequence(lm, 10, 0.1, false), &LassoConfig::default())[9];
        assert_eq!(p.lambda, lam);
        let mut r = y.clone();
        for c in 0..d.width() {
            for (rk, zk) in r.iter_mut().zip(d.column(c)) {
                *rk -= p.beta[c] * zk;
            }
        }
        for c in 0..d.width() {
            let g = dot(d.column(c), &r) / d.rows as f64;
            if p.beta[c] != 0.0 {
                assert!((g - lam * p.beta[c].signum()).abs() < 1e-8, "{c}: {g}");
            } else {
                assert!(g.abs() <= lam + 1e-8, "{c}: {g}");
            }
        }
    }
}
