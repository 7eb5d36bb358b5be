//! Held-out evaluation: per-vertex errors of a rig on the test examples (which the fit never
//! saw), against plain LBS on the primaries alone (H = 0, its weights fitted on the training
//! examples).
//!
//! The per-vertex error is the Euclidean distance `e_ik = |v_ik - v'_ik|` between the example's
//! vertex and the rig's (the runtime: controllers, then skinning). Over all test examples and
//! vertices: `rmse = sqrt(mean e^2)` (Dem Bones' definition), `max_error = max e`,
//! `p95_error` the 95th percentile of `e` (nearest rank). All in metres; divide by `height`
//! (the bind mesh's Y extent) for the relative figure.
use crate::config::WeightConfig;
use crate::data::FitData;
use crate::weights::solve_weights;
use crate::FitError;
use nalgebra::Vector3;
use rayon::prelude::*;
use rig::runtime::RigWorkspace;
use rig::{Dataset, Rig, Role};
use serde::{Deserialize, Serialize};

/// Summary statistics of per-vertex errors (metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    pub rmse: f64,
    pub max_error: f64,
    pub p95_error: f64,
    pub mean_error: f64,
}

impl ErrorStats {
    /// Statistics of the Euclidean errors `errors` (any shape, flattened). Zeros when empty.
    pub fn from_errors(errors: &[f64]) -> ErrorStats {
        if errors.is_empty() {
            return ErrorStats { rmse: 0.0, max_error: 0.0, p95_error: 0.0, mean_error: 0.0 };
        }
        let n = errors.len() as f64;
        let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        let mean_error = errors.iter().sum::<f64>() / n;
        let max_error = errors.iter().copied().fold(0.0, f64::max);
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let rank = ((0.95 * n).ceil() as usize).clamp(1, sorted.len());
        ErrorStats { rmse, max_error, p95_error: sorted[rank - 1], mean_error }
    }
}

/// The evaluation of a rig, and of the LBS baseline, on a set of examples.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// The rig with its helpers.
    pub rig: ErrorStats,
    /// Plain LBS on the primaries alone.
    pub lbs: Option<ErrorStats>,
    /// Y extent of the bind mesh (metres).
    pub height: f64,
    /// The evaluated examples (dataset indices), shape `(K,)`.
    pub examples: Vec<usize>,
    /// `H`.
    pub helpers: usize,
    /// Helpers that scale (a log-scale channel: a similarity fit), at most `H`.
    pub scaling_helpers: usize,
    /// Per-vertex errors of the rig, shape `(K, I)` (metres).
    pub vertex_errors: Vec<f64>,
    /// Per-vertex errors of the baseline, shape `(K, I)`; empty without a baseline.
    pub lbs_vertex_errors: Vec<f64>,
}

/// The keys of `eval.json` (metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    pub rmse: f64,
    pub max_error: f64,
    pub p95_error: f64,
    pub rmse_lbs: Option<f64>,
    pub max_error_lbs: Option<f64>,
    pub p95_error_lbs: Option<f64>,
    pub height: f64,
    pub examples: usize,
    pub helpers: usize,
    /// `"similarity"` when some helper scales (a similarity fit); absent for a rigid rig.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub helper_transform: Option<String>,
}

impl Evaluation {
    pub fn summary(&self) -> EvalSummary {
        EvalSummary {
            rmse: self.rig.rmse,
            max_error: self.rig.max_error,
            p95_error: self.rig.p95_error,
            rmse_lbs: self.lbs.map(|s| s.rmse),
            max_error_lbs: self.lbs.map(|s| s.max_error),
            p95_error_lbs: self.lbs.map(|s| s.p95_error),
            height: self.height,
            examples: self.examples.len(),
            helpers: self.helpers,
            helper_transform: (self.scaling_helpers > 0).then(|| "similarity".to_string()),
        }
    }
    /// The larger of each vertex's errors over the examples, shape `(I,)`.
    pub fn worst_per_vertex(&self) -> Vec<f64> {
        let iv = self.vertex_errors.len().checked_div(self.examples.len()).unwrap_or(0);
        let mut out = vec![0.0f64; iv];
        for row in self.vertex_errors.chunks(iv.max(1)) {
            for (o, &e) in out.iter_mut().zip(row) {
                *o = o.max(e);
            }
        }
        out
    }
}

/// Checks that `rig` fits `dataset` (vertex and DOF counts) and is valid.
fn check(rig: &Rig, dataset: &Dataset) -> Result<(), FitError> {
    rig.validate().map_err(|e| FitError::Input { what: "rig", reason: e.to_string() })?;
    if rig.bind.vertex_count() != dataset.vertex_count() {
        return Err(FitError::Shape {
            what: "rig vertices (dataset vertices)".into(),
            expected: dataset.vertex_count(),
            found: rig.bind.vertex_count(),
        });
    }
    if rig.skeleton.dof_count() != dataset.dof_count() {
        return Err(FitError::Shape {
            what: "rig DOFs (dataset DOFs)".into(),
            expected: dataset.dof_count(),
            found: rig.skeleton.dof_count(),
        });
    }
    Ok(())
}

/// Per-vertex errors `e_ik` of `rig` on `examples` of `dataset`, shape `(K, I)`. Examples run in
/// parallel, each chunk with its own workspace; the result does not depend on the thread count.
pub fn vertex_errors(
    rig: &Rig,
    dataset: &Dataset,
    examples: &[usize],
) -> Result<Vec<f64>, FitError> {
    check(rig, dataset)?;
    let iv = dataset.vertex_count();
    if let Some(&k) = examples.iter().find(|&&k| k >= dataset.example_count()) {
        return Err(FitError::ExampleIndex { example: k, count: dataset.example_count() });
    }
    let mut out = vec![0.0; examples.len() * iv];
    out.par_chunks_mut(iv.max(1) * 16).zip(examples.par_chunks(16)).try_for_each(
        |(rows, ks)| {
            let mut ws = RigWorkspace::new(rig);
            let mut pos = vec![Vector3::zeros(); iv];
            for (row, &k) in rows.chunks_mut(iv.max(1)).zip(ks) {
                rig.deform(dataset.pose(k), &mut ws, &mut pos)
                    .map_err(|e| FitError::Pose { example: k, message: e.to_string() })?;
                for (i, (e, p)) in row.iter_mut().zip(&pos).enumerate() {
                    *e = (dataset.position(k, i) - p).norm();
                }
            }
            Ok::<(), FitError>(())
        },
    )?;
    if let Some(p) = out.iter().position(|e| !e.is_finite()) {
        return Err(FitError::NonFinite {
            example: examples[p / iv.max(1)],
            vertex: p % iv.max(1),
        });
    }
    Ok(out)
}

/// Plain LBS on the primaries alone: `rig`'s skeleton and bind mesh with no helpers and weights
/// over the `J` primaries fitted (exactly, [`solve_weights`]) to the dataset's training
/// examples.
pub fn lbs_baseline(rig: &Rig, dataset: &Dataset, cfg: &WeightConfig) -> Result<Rig, FitError> {
    check(rig, dataset)?;
    let data = FitData::from_dataset(dataset)?;
    if data.example_count() == 0 {
        return Err(FitError::TooFewExamples {
            what: "LBS baseline (train examples)",
            needed: 1,
            found: 0,
        });
    }
    let jn = rig.skeleton.joint_count();
    let sol = solve_weights(&data, &data.primary, jn, cfg, None)?;
    Ok(Rig {
        skeleton: rig.skeleton.clone(),
        bind: rig.bind.clone(),
        helpers: Vec::new(),
        weights: sol.weights,
        controllers: Vec::new(),
        dynamics: Vec::new(),
    })
}

/// Evaluates `rig` (and `lbs`, if given) on the dataset's `Role::Test` examples.
pub fn evaluate(rig: &Rig, dataset: &Dataset, lbs: Option<&Rig>) -> Result<Evaluation, FitError> {
    let examples = dataset.with_role(Role::Test);
    evaluate_on(rig, dataset, lbs, examples)
}

/// Evaluates `rig` (and `lbs`) on the given examples.
pub fn evaluate_on(
    rig: &Rig,
    dataset: &Dataset,
    lbs: Option<&Rig>,
    examples: Vec<usize>,
) -> Result<Evaluation, FitError> {
    if examples.is_empty() {
        return Err(FitError::TooFewExamples {
            what: "evaluation (test examples)",
            needed: 1,
            found: 0,
        });
    }
    let errs = vertex_errors(rig, dataset, &examples)?;
    let lbs_errs = match lbs {
        Some(b) => vertex_errors(b, dataset, &examples)?,
        None => Vec::new(),
    };
    Ok(Evaluation {
        rig: ErrorStats::from_errors(&errs),
        lbs: lbs.map(|_| ErrorStats::from_errors(&lbs_errs)),
        height: dataset.bind.height(),
        examples,
        helpers: rig.helpers.len(),
        scaling_helpers: rig.controllers.iter().filter(|c| c.scales()).count(),
        vertex_errors: errs,
        lbs_vertex_errors: lbs_errs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_known_errors() {
        let e: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        let s = ErrorStats::from_errors(&e);
        assert_eq!(s.max_error, 100.0);
        assert_eq!(s.p95_error, 95.0);
        assert!((s.mean_error - 50.5).abs() < 1e-12);
        let want = ((1..=100).map(|x| (x * x) as f64).sum::<f64>() / 100.0).sqrt();
        assert!((s.rmse - want).abs() < 1e-12);
        assert_eq!(ErrorStats::from_errors(&[]).rmse, 0.0);
    }
}
