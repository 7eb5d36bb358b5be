//! Fit reports (the CLI's `report.json`) and the exact reconstruction error.
use crate::affine::{to34, T34};
use crate::data::{FitData, Sample};
use nalgebra::Isometry3;
use rayon::prelude::*;
use rig::SparseWeights;
use serde::{Deserialize, Serialize};

/// One iteration of a fit, as passed to the progress callback.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IterationReport {
    /// 1-based count over the whole fit.
    pub iteration: usize,
    /// Helpers present during this iteration (plain decomposition: 0).
    pub helpers: usize,
    /// What the iteration did: `weights` (initial solve), `insert` (a helper was inserted and
    /// the weights re-solved), `update` (transforms, then weights).
    pub stage: String,
    /// Training RMSE after the iteration (Gram form; see [`crate::weights`]).
    pub rmse: f64,
    /// Seconds since the start of the fit.
    pub seconds: f64,
}

/// The summary of a fit, written as `report.json`. (`Default`: an empty report, for a fit
/// assembled in passing, like an insertion candidate's.)
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// Root of the mean over fit examples and vertices of the squared Euclidean vertex error
    /// (Dem Bones' definition), computed exactly from the final rig.
    pub rmse: f64,
    /// Largest Euclidean vertex error over fit examples and vertices.
    pub max_error: f64,
    /// Iterations run (entries of `history`).
    pub iterations: usize,
    /// Wall seconds of the fit.
    pub seconds: f64,
    /// Skinning bones (`J + H`, or `B` in plain decomposition).
    pub bones: usize,
    /// Helper bones `H`.
    pub helpers: usize,
    /// `K`, influences per vertex.
    pub influences: usize,
    /// Fit examples.
    pub examples: usize,
    /// Vertices.
    pub vertices: usize,
    /// Mesh height (Y extent); `rmse / height` is the relative error.
    pub height: f64,
    /// Per-iteration history.
    pub history: Vec<IterationReport>,
    /// How each alternation stage ended, in order: one per helper insertion (extended SSDR),
    /// or the one stage of a plain decomposition. Absent from reports written before it
    /// existed (read as empty).
    #[serde(default)]
    pub stages: Vec<StageReport>,
    /// The helpers' scales of a similarity fit (`helper_transform = "similarity"`); absent for
    /// a rigid fit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub similarity: Option<ScaleSummary>,
    /// Wall seconds per phase (diagnostics for benchmarks; not written to `report.json`).
    #[serde(skip)]
    pub phases: PhaseTimes,
}

/// The fitted helper scales `s_hk` of a similarity fit (`report.json`'s `similarity`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScaleSummary {
    /// Smallest and largest `s_hk` over helpers and fit examples.
    pub min: f64,
    pub max: f64,
    /// Root mean square of `ln s_hk` (0: the helpers did not scale).
    pub rms_log: f64,
    /// Entries at a bound of `fitter::config::SCALE_RANGE` (clamped).
    pub at_bound: usize,
}

impl ScaleSummary {
    /// The summary of `scales` (any shape); `None` when empty.
    pub fn of(scales: &[f64]) -> Option<ScaleSummary> {
        if scales.is_empty() {
            return None;
        }
        let [lo, hi] = crate::config::SCALE_RANGE;
        Some(ScaleSummary {
            min: scales.iter().copied().fold(f64::INFINITY, f64::min),
            max: scales.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            rms_log: (scales.iter().map(|s| s.ln().powi(2)).sum::<f64>() / scales.len() as f64)
                .sqrt(),
            at_bound: scales.iter().filter(|&&s| s <= lo || s >= hi).count(),
        })
    }
}

/// Why an alternation stage stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// An iteration improved the RMSE by less than the relative `tolerance` (or the fit is
    /// exact): converged.
    Tolerance,
    /// An iteration would have raised the RMSE (rounding): undone, converged.
    NoImprovement,
    /// The stage ran its cap of iterations, each improving by at least the tolerance: the fit
    /// stopped early and more iterations would lower the training error further.
    Cap,
}

/// How one alternation stage ended (`report.json`'s `stages`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// Helpers present during the stage (plain decomposition: 0).
    pub helpers: usize,
    /// Alternations run.
    pub iterations: usize,
    /// The stage's cap: `iterations` after the last insertion, `insert_iterations` after the
    /// earlier ones (a deliberate budget: the next insertion goes on refining), the
    /// decomposition's `iterations`.
    pub cap: usize,
    /// Why it stopped.
    pub stopped_by: StopReason,
    /// `stopped_by == Cap`.
    pub capped: bool,
    /// Relative RMSE improvement of the stage's last iteration, `(before - after) / before`
    /// (`None` when it ran none).
    pub last_improvement: Option<f64>,
    /// With several insertion candidates (`[fitter] insertion_candidates`), each one tried, in
    /// the order tried, and which was kept. Empty (and not written) with one candidate.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<CandidateReport>,
}

/// One insertion candidate of a stage ([`StageReport::candidates`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CandidateReport {
    /// The candidate's seed vertex.
    pub vertex: usize,
    /// Its parent primary joint.
    pub parent: usize,
    /// Training RMSE after the candidate's fit stage.
    pub train_rmse: f64,
    /// Validation RMSE of the rig with quick controllers (`insertion_choice = "validation"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_rmse: Option<f64>,
    /// Whether this candidate was kept.
    pub kept: bool,
}

impl FitReport {
    /// The last stage, when it stopped at its cap: the fit as a whole stopped early (earlier
    /// insertion stages stopping at `insert_iterations` is the budget working as meant).
    pub fn capped_final_stage(&self) -> Option<&StageReport> {
        self.stages.last().filter(|s| s.capped)
    }

    /// One line for the console when the fit stopped at its cap, naming the config key that
    /// raises it; `None` when the fit converged.
    pub fn capped_warning(&self, key: &str) -> Option<String> {
        let s = self.capped_final_stage()?;
        Some(format!(
            "warning: the fit stopped at its cap of {} iterations (`{key}`) while the training RMSE still fell {:.2} % per iteration: more iterations would lower it (report.json `stages`)",
            s.cap,
            100.0 * s.last_improvement.unwrap_or(0.0),
        ))
    }
}

/// Wall seconds spent in each phase of a fit, summed over iterations.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PhaseTimes {
    /// Right-hand sides `N_ia` of the weight solve (streams the examples).
    pub rhs: f64,
    /// Transform moments `M_ab` of the weight solve.
    pub moments: f64,
    /// Per-vertex weight solves.
    pub solve: f64,
    /// Transform updates (Procrustes data moments, Gauss-Seidel).
    pub transforms: f64,
    /// Extrapolated steps (building the trial transforms only; their right-hand sides and
    /// solves count under `rhs`, `moments`, `solve`).
    pub extrapolate: f64,
    /// Helper insertion (seed region, robust region fit).
    pub insertion: f64,
    /// The exact final error.
    pub measure: f64,
}

impl PhaseTimes {
    /// Adds the seconds since `t0` to `slot` and returns the result of `f`.
    pub fn time<R>(slot: &mut f64, f: impl FnOnce() -> R) -> R {
        let t0 = std::time::Instant::now();
        let r = f();
        *slot += t0.elapsed().as_secs_f64();
        r
    }
}

impl std::fmt::Display for PhaseTimes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "rhs {:.2} s, moments {:.2} s, solve {:.2} s, transforms {:.2} s, extrapolate {:.2} s, insertion {:.2} s, measure {:.2} s",
            self.rhs, self.moments, self.solve, self.transforms, self.extrapolate, self.insertion, self.measure
        )
    }
}

/// Exact reconstruction error of LBS with `weights` and transforms on the fit examples: the
/// training-side figure of a fit (Mukai 2015's "reconstruction error of vertex position").
/// Held-out statistics of a finished rig (with the 95th percentile) are
/// [`crate::eval::ErrorStats`]; `rmse` and `max_error` are defined alike in both.
#[derive(Clone, Debug, PartialEq)]
pub struct ExactError {
    /// Root of the mean over examples and vertices of the squared error.
    pub rmse: f64,
    /// Largest vertex error.
    pub max_error: f64,
    /// `sum_k |v_ik - sum_j w_ij S_jk u_i|^2`, shape `(I,)`.
    pub vertex_sq: Vec<f64>,
}

/// Exact error of `weights` with `transforms` `(K, B)` on the fit examples of `data`.
pub fn measure<S: Sample>(
    data: &FitData<'_, S>,
    transforms: &[Isometry3<f64>],
    bones: usize,
    weights: &SparseWeights,
) -> ExactError {
    let t: Vec<T34> = transforms.iter().map(to34).collect();
    measure34(data, &t, bones, weights)
}

/// Vertices per parallel block of [`measure34`] (long runs per example for the memory stream).
const MEASURE_CHUNK: usize = 256;

pub(crate) fn measure34<S: Sample>(
    data: &FitData<'_, S>,
    t: &[T34],
    bones: usize,
    weights: &SparseWeights,
) -> ExactError {
    let iv = data.vertex_count();
    let kn = data.example_count();
    let kk = weights.influences;
    let u = &data.bind.positions;
    let mut sq = vec![0.0; iv];
    let mut mx = vec![0.0f64; iv.div_ceil(MEASURE_CHUNK)];
    sq.par_chunks_mut(MEASURE_CHUNK).zip(mx.par_iter_mut()).enumerate().for_each(
        |(c, (sq, mx))| {
            let i0 = c * MEASURE_CHUNK;
            let span = 3 * i0..3 * (i0 + sq.len());
            for k in 0..kn {
                if k + 2 < kn {
                    crate::data::prefetch(&data.example_values(k + 2)[span.clone()]);
                }
                let vals = data.example_values(k);
                let tk = &t[k * bones..(k + 1) * bones];
                for (li, e) in sq.iter_mut().enumerate() {
                    let i = i0 + li;
                    let v = crate::data::target(&vals[i * 3..i * 3 + 3], &u[i], data.absolute);
                    let mut p = [0.0; 3];
                    for s in 0..kk {
                        let w = weights.weights[i * kk + s];
                        if w == 0.0 {
                            continue;
                        }
                        let m = &tk[weights.bones[i * kk + s] as usize];
                        for r in 0..3 {
                            p[r] += w
                                * (m[r * 4] * u[i].x
                                    + m[r * 4 + 1] * u[i].y
                                    + m[r * 4 + 2] * u[i].z
                                    + m[r * 4 + 3]);
                        }
                    }
                    let d2 = (v.x - p[0]).powi(2) + (v.y - p[1]).powi(2) + (v.z - p[2]).powi(2);
                    *e += d2;
                    if d2 > *mx {
                        *mx = d2;
                    }
                }
            }
        },
    );
    let total: f64 = sq.iter().sum();
    let max_error = mx.iter().fold(0.0f64, |a, &b| a.max(b)).sqrt();
    ExactError { rmse: (total / (iv as f64 * kn.max(1) as f64)).sqrt(), max_error, vertex_sq: sq }
}
