//! The controller's features: second-degree monomials of the primary DOFs, standardised.
//!
//! For `D` DOF channels `theta_d` (radians) the terms are, in this order: the constant, `theta_d`
//! for every `d`, `theta_d^2` for every `d` and, as an option, `theta_a theta_b` for `a < b`
//! (`1 + 2D` terms, `1 + 2D + D(D-1)/2` with cross terms; 27 channels give 55 terms).
//!
//! The solver sees the non-constant terms standardised over the training poses,
//! `z_t = (x_t - mean_t) / scale_t` (`scale_t` the population standard deviation; a column that
//! does not vary is all zeros with `scale_t = 1`, so its coefficient stays 0), and a centred
//! target; [`Design::to_original`] maps the standardised coefficients back to original units
//! (the constant absorbs the means).
//!
//! [`Design::through_origin`] is the design of a fit with no constant (an exact bind pose: every
//! term vanishes at `theta = 0`): the columns are scaled by their root mean square
//! `z_t = x_t / rms_t` and not centred, the target is not centred, and the constant stays 0.
use rig::PolyTerm;

/// The monomials for `dofs` DOF channels: constant first, then linear, square, cross terms.
///
/// Mukai 2015, slide "Second Degree Polynomial as Controller" (each helper channel a
/// second-degree polynomial of the primary DOFs, with a constant term).
pub fn feature_terms(dofs: usize, cross_terms: bool) -> Vec<PolyTerm> {
    let mut t = vec![PolyTerm::Constant];
    t.extend((0..dofs).map(|d| PolyTerm::Linear { d: d as u16 }));
    t.extend((0..dofs).map(|d| PolyTerm::Square { d: d as u16 }));
    if cross_terms {
        for a in 0..dofs {
            for b in a + 1..dofs {
                t.push(PolyTerm::Cross { a: a as u16, b: b as u16 });
            }
        }
    }
    t
}

/// Raw feature values of every pose: `poses` shape `(N, D)`, result shape `(N, T)`.
pub fn raw_features(terms: &[PolyTerm], poses: &[f64], dofs: usize) -> Vec<f64> {
    let n = poses.len().checked_div(dofs).unwrap_or(0);
    let mut out = Vec::with_capacity(n * terms.len());
    for k in 0..n {
        let p = &poses[k * dofs..(k + 1) * dofs];
        out.extend(terms.iter().map(|t| t.value(p)));
    }
    out
}

/// The standardised design matrix of the non-constant terms over `N` training poses.
#[derive(Clone, Debug, PartialEq)]
pub struct Design {
    /// All terms, shape `(T,)`; `terms[0]` is [`PolyTerm::Constant`].
    pub terms: Vec<PolyTerm>,
    /// `N`, training poses.
    pub rows: usize,
    /// Standardised columns of terms `1..T`, column-major: shape `(T - 1, N)`.
    pub columns: Vec<f64>,
    /// Mean of each non-constant term, shape `(T - 1,)`.
    pub mean: Vec<f64>,
    /// Standard deviation of each non-constant term (1 where it is 0), shape `(T - 1,)`.
    pub scale: Vec<f64>,
    /// `|z_t|^2 / N` of each standardised column (1, or 0 for a constant column), shape `(T - 1,)`.
    pub norms: Vec<f64>,
}

impl Design {
    /// Builds the design from `poses` (shape `(N, D)`, radians) for `terms` (constant first).
    pub fn new(terms: Vec<PolyTerm>, poses: &[f64], dofs: usize) -> Design {
        Design::build(terms, poses, dofs, true)
    }
    /// The design of a fit without the constant term: columns `x_t / rms_t`, not centred, so that
    /// [`Design::to_original`] with `y_mean = 0` gives a zero constant (every term is 0 at the
    /// bind pose `theta = 0`).
    pub fn through_origin(terms: Vec<PolyTerm>, poses: &[f64], dofs: usize) -> Design {
        Design::build(terms, poses, dofs, false)
    }
    fn build(terms: Vec<PolyTerm>, poses: &[f64], dofs: usize, centre: bool) -> Design {
        assert_eq!(terms.first(), Some(&PolyTerm::Constant), "terms start with the constant");
        let n = poses.len().checked_div(dofs).unwrap_or(0);
        let p = terms.len() - 1;
        let raw = raw_features(&terms, poses, dofs);
        let mut columns = vec![0.0; p * n];
        let (mut mean, mut scale, mut norms) = (vec![0.0; p], vec![1.0; p], vec![0.0; p]);
        for c in 0..p {
            let col = &mut columns[c * n..(c + 1) * n];
            for (k, v) in col.iter_mut().enumerate() {
                *v = raw[k * terms.len() + c + 1];
            }
            let m = if centre { col.iter().sum::<f64>() / n.max(1) as f64 } else { 0.0 };
            let var = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n.max(1) as f64;
            let sd = var.sqrt();
            let max_abs = col.iter().fold(0.0f64, |a, x| a.max(x.abs()));
            mean[c] = m;
            if sd > 1e-12 * max_abs.max(1e-300) && sd > 0.0 {
                scale[c] = sd;
                for v in col.iter_mut() {
                    *v = (*v - m) / sd;
                }
                norms[c] = col.iter().map(|x| x * x).sum::<f64>() / n as f64;
            } else {
                col.fill(0.0);
            }
        }
        Design { terms, rows: n, columns, mean, scale, norms }
    }
    /// Non-constant columns, `T - 1`.
    pub fn width(&self) -> usize {
        self.terms.len() - 1
    }
    /// Standardised column `c` (term `c + 1`), shape `(N,)`.
    pub fn column(&self, c: usize) -> &[f64] {
        &self.columns[c * self.rows..(c + 1) * self.rows]
    }
    /// Coefficients in original units, shape `(T,)` (constant first), from standardised
    /// coefficients `beta` (shape `(T - 1,)`) and the target mean `y_mean`.
    pub fn to_original(&self, beta: &[f64], y_mean: f64) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.terms.len());
        out.push(0.0);
        let mut c0 = y_mean;
        for c in 0..self.width() {
            let a = if beta[c] == 0.0 { 0.0 } else { beta[c] / self.scale[c] };
            c0 -= a * self.mean[c];
            out.push(a);
        }
        out[0] = c0;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_round_trip_to_original_units() {
        assert_eq!(feature_terms(27, false).len(), 55);
        assert_eq!(feature_terms(5, true).len(), 1 + 10 + 10);
        let poses = [0.1, 0.5, -0.3, 0.2, 0.7, -0.4, 0.0, 0.0];
        let d = Design::new(feature_terms(2, true), &poses, 2);
        assert_eq!(d.rows, 4);
        for c in 0..d.width() {
            let col = d.column(c);
            assert!(col.iter().sum::<f64>().abs() < 1e-12);
            assert!((d.norms[c] - 1.0).abs() < 1e-12);
        }
        // A standardised linear model equals its original-units form at every pose.
        let beta = [0.3, -0.2, 0.0, 0.5, 0.1];
        let orig = d.to_original(&beta, 0.7);
        let raw = raw_features(&d.terms, &poses, 2);
        for k in 0..4 {
            let z: f64 = 0.7 + (0..5).map(|c| beta[c] * d.column(c)[k]).sum::<f64>();
            let x: f64 = (0..6).map(|t| orig[t] * raw[k * 6 + t]).sum();
            assert!((z - x).abs() < 1e-12, "{z} vs {x}");
        }
        assert_eq!(orig[3], 0.0);
    }

    #[test]
    fn through_origin_has_no_constant() {
        let poses = [0.1, 0.5, -0.3, 0.2, 0.7, -0.4, 0.2, 0.3];
        let d = Design::through_origin(feature_terms(2, true), &poses, 2);
        assert!(d.mean.iter().all(|&m| m == 0.0));
        for c in 0..d.width() {
            assert!((d.norms[c] - 1.0).abs() < 1e-12, "rms-scaled column {c}");
        }
        let beta = [0.3, -0.2, 0.1, 0.5, 0.1];
        let orig = d.to_original(&beta, 0.0);
        assert_eq!(orig[0], 0.0);
        let raw = raw_features(&d.terms, &poses, 2);
        for k in 0..4 {
            let z: f64 = (0..5).map(|c| beta[c] * d.column(c)[k]).sum::<f64>();
            let x: f64 = (0..6).map(|t| orig[t] * raw[k * 6 + t]).sum();
            assert!((z - x).abs() < 1e-12, "{z} vs {x}");
        }
    }

    #[test]
    fn constant_column_is_zero() {
        let poses = [0.1, 0.0, 0.5, 0.0, -0.3, 0.0];
        let d = Design::new(feature_terms(2, false), &poses, 2);
        assert!(d.column(1).iter().all(|&x| x == 0.0));
        assert_eq!(d.norms[1], 0.0);
    }
}
