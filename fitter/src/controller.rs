//! The controller stage: a sparse second-degree polynomial per helper channel by LASSO, chosen
//! by the vertex error on validation examples, then a weight refit against the predicted helper
//! transforms, so that the rig that runs is the rig that is scored.
//!
//! # Call
//! ```ignore
//! let fit = fitter::fit_helpers(&train_data, &fit_cfg, &mut |_| {})?;          // SSDR
//! let (rig, report) = fitter::controller::build_controllers(&dataset, &fit, &ControllerConfig {
//!     weights: fit_cfg.weights.clone(), ..Default::default() })?;
//! ```
//! `build_controllers` uses `fit.examples` as the training examples and the dataset's
//! `Role::Validation` examples to choose `lambda` (the training examples when there are none;
//! the report says which). [`build_controllers_with`] is the same on [`FitData`] of any sample
//! type.
//!
//! # Method
//! 1. Targets. For training example `k` and helper `h` with parent `p`, the fitted skinning
//!    transform `S'_hk` gives the local transform `L_hk = W_p(theta_k)^-1 S'_hk B_h` and the six
//!    channels `c = [dt, w]` of the rig convention ([`rig::runtime::helper_channels`]: translation
//!    offset in the parent's space, rotation vector by the log map after the rest rotation).
//!
//!    A similarity fit (`helper_transform = "similarity"`, [`HelperFit::helper_scales`]) adds a
//!    seventh channel, the log-scale `ls = ln s_hk` (the scale is intrinsic to the similarity,
//!    so it is the same in every frame); its local transform is from
//!    [`rig::runtime::helper_world`]. The channel is regressed like the others (LASSO path,
//!    selection by vertex error, its coefficients [`rig::Controller::log_scale`]); at run time
//!    `s = exp(ls) > 0` whatever the polynomial gives.
//! 2. Features ([`crate::features`]): constant, `theta_d`, `theta_d^2` (and optional cross terms),
//!    standardised over the training poses. With `exact_bind` (the default) there is no
//!    constant: the columns are scaled but not centred ([`Design::through_origin`]), so every
//!    channel is 0 at `theta = 0`, each helper is at its rest transform `B_h` there, every
//!    skinning matrix is the identity and the rig reproduces the bind mesh exactly (to rounding).
//!    The helper targets near the bind pose are then fitted by the other terms (the cost, in
//!    held-out RMSE, is in the README).
//! 3. Per helper and channel, the LASSO path ([`crate::lasso`]) over `path_length` values of
//!    `lambda` from `lambda_max` down to `lambda_min_ratio * lambda_max`, then `lambda = 0`,
//!    warm-started. With `refit_support` each path point is replaced by the least-squares fit on
//!    its support (the relaxed LASSO: the LASSO picks the terms, least squares removes its
//!    shrinkage). Coefficients are stored in original units.
//! 4. Selection by vertex error on the validation examples (with the current weights, every
//!    helper transform from its candidate controller): first one common path index for every
//!    channel (the best total squared error), then `selection_passes` passes over each helper
//!    and channel in turn, keeping the other channels fixed, that pick the *sparsest* candidate
//!    whose squared error over the helper's vertices is within `(1 + selection_tolerance)` of the
//!    best candidate's.
//! 5. Weight refit ([`crate::weights::solve_weights`]) on the training examples against the
//!    primaries' and the *predicted* helper transforms (never worse than the given weights on
//!    the training examples). Then, up to `alternations` times: select again with the new
//!    weights and refit; a round is kept only if it lowers the validation error.
use crate::affine::T34;
use crate::config::WeightConfig;
use crate::data::{FitData, Sample};
use crate::dynamic::DynamicConfig;
use crate::features::{feature_terms, raw_features, Design};
use crate::lasso::{lambda_max, lambda_sequence, lasso_path, least_squares_on, LassoConfig};
use crate::ssdr::scaled34;
use crate::ssdr::HelperFit;
use crate::weights::solve_weights;
use crate::FitError;
use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;
use rig::runtime::{helper_channels, helper_local, helper_skinning, helper_world, BoneMatrix};
use rig::{Controller, Dataset, PolyTerm, Rig, Role, SparseWeights};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Settings of the controller stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Add the cross terms `theta_a theta_b` (`a < b`) to the features. Default false.
    pub cross_terms: bool,
    /// Values of `lambda` on the path (before the final `lambda = 0`). Default 40.
    pub path_length: usize,
    /// Smallest `lambda` on the path as a fraction of `lambda_max`. Default 1e-5.
    pub lambda_min_ratio: f64,
    /// Replace each path point by least squares on its support (relaxed LASSO). Default true.
    pub refit_support: bool,
    /// Selection keeps the sparsest candidate whose squared vertex error on the helper's
    /// vertices is at most `1 + selection_tolerance` times the best. Default 1e-3.
    pub selection_tolerance: f64,
    /// Per-channel selection passes after the common-index start. Default 2.
    pub selection_passes: usize,
    /// The coordinate-descent solver.
    pub lasso: LassoConfig,
    /// Refit the skinning weights against the predicted helper transforms. Default true.
    pub refit_weights: bool,
    /// Extra rounds of (select, refit weights), each kept only if it lowers the validation
    /// error. Default 1.
    pub alternations: usize,
    /// The weight solve of the refit (pass the fit's own). Default: [`WeightConfig::default`].
    pub weights: WeightConfig,
    /// An exact bind pose: the polynomials have no constant term, so at `theta = 0` every helper
    /// is at its rest transform and the rig reproduces the bind mesh (the mesh does not jump when
    /// an animation or the expressions switch on). `false` fits the constant too (Mukai 2015's
    /// second-degree polynomial with a constant). Default true.
    pub exact_bind: bool,
    /// `[controller.dynamic]`: the dynamic (jiggle) controller identified after the static one,
    /// for datasets of motion clips ([`crate::dynamic`]; the pipeline's controller stage runs
    /// it). Left out of the JSON at its default, so configs without it keep their hash.
    /// Default: [`DynamicConfig::default`] (off).
    #[serde(skip_serializing_if = "DynamicConfig::is_default")]
    pub dynamic: DynamicConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            cross_terms: false,
            path_length: 40,
            lambda_min_ratio: 1e-5,
            refit_support: true,
            selection_tolerance: 1e-3,
            selection_passes: 2,
            lasso: LassoConfig::default(),
            refit_weights: true,
            alternations: 1,
            weights: WeightConfig::default(),
            exact_bind: true,
            dynamic: DynamicConfig::default(),
        }
    }
}

impl ControllerConfig {
    /// Checks the values the controller stage would refuse; a bad one is named by its dotted
    /// key in `pipeline.toml`'s `[controller]` table (`controller.path_length`,
    /// `controller.lasso.max_sweeps`, `controller.weights.smoothness`).
    pub fn validate(&self) -> Result<(), FitError> {
        self.weights.validate_at("controller.weights")?;
        self.dynamic.validate()?;
        if self.path_length == 0 {
            return Err(FitError::config("controller.path_length", "must be at least 1"));
        }
        if !(self.lambda_min_ratio > 0.0 && self.lambda_min_ratio < 1.0) {
            return Err(FitError::config(
                "controller.lambda_min_ratio",
                format!("must be in (0, 1), found {}", self.lambda_min_ratio),
            ));
        }
        if !(self.selection_tolerance.is_finite() && self.selection_tolerance >= 0.0) {
            return Err(FitError::config(
                "controller.selection_tolerance",
                format!("must be finite and >= 0, found {}", self.selection_tolerance),
            ));
        }
        if self.lasso.max_sweeps == 0 {
            return Err(FitError::config("controller.lasso.max_sweeps", "must be at least 1"));
        }
        if self.lasso.tolerance.is_nan() || self.lasso.tolerance < 0.0 {
            return Err(FitError::config(
                "controller.lasso.tolerance",
                format!("must be >= 0, found {}", self.lasso.tolerance),
            ));
        }
        Ok(())
    }
}

/// What the controller stage chose for one helper.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HelperControllerReport {
    pub name: String,
    /// Non-zero non-constant terms per channel `[dtx, dty, dtz, wx, wy, wz]`.
    pub nonzeros: [usize; 6],
    /// Terms stored in the controller (the union over channels, constant included).
    pub terms: usize,
    /// `lambda / lambda_max` of the chosen path point per channel (0: least squares).
    pub lambda_ratio: [f64; 6],
    /// RMSE of each channel's polynomial against its training targets (metres / radians).
    pub channel_rmse: [f64; 6],
    /// The log-scale channel `ls = ln s` of a scaling helper (a similarity fit); absent for a
    /// rigid one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_scale: Option<ChannelReport>,
}

/// What the controller stage chose for one extra channel (the log-scale).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChannelReport {
    /// Non-zero non-constant terms.
    pub nonzeros: usize,
    /// `lambda / lambda_max` of the chosen path point (0: least squares).
    pub lambda_ratio: f64,
    /// RMSE of the polynomial against its training targets (`ln s`, dimensionless).
    pub channel_rmse: f64,
}

/// The controller stage's summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerReport {
    pub helpers: Vec<HelperControllerReport>,
    /// Polynomial terms available per channel (constant included).
    pub features: usize,
    /// Examples the selection used, and which role they have (`validation` or `train`).
    pub selection_examples: usize,
    pub selection_role: String,
    /// Selection-set RMSE of vertex positions with the fit's weights and the chosen controllers.
    pub selection_rmse_before_refit: f64,
    /// Selection-set RMSE of the final rig.
    pub selection_rmse: f64,
    /// Training RMSE of the final rig (controllers predicting the helpers).
    pub train_rmse: f64,
    /// Training RMSE of the fit (its own free helper transforms), for comparison.
    pub train_rmse_free_helpers: f64,
    /// (select, refit) rounds kept after the first.
    pub alternations_kept: usize,
    /// Wall seconds of the LASSO paths, the selection (all rounds) and the weight refits (all
    /// rounds); not serialised, so that reports stay reproducible once `seconds` is zeroed.
    #[serde(skip)]
    pub seconds_paths: f64,
    #[serde(skip)]
    pub seconds_selection: f64,
    #[serde(skip)]
    pub seconds_refit: f64,
    /// Wall seconds of the whole stage.
    pub seconds: f64,
}

/// The controller stage on a dataset: see the module doc. Mukai 2015, slides "Bone Controller
/// Construction", "Second Degree Polynomial as Controller" and "Regression with Sparsity
/// Constraint".
pub fn build_controllers(
    dataset: &Dataset,
    fit: &HelperFit,
    cfg: &ControllerConfig,
) -> Result<(Rig, ControllerReport), FitError> {
    let train = FitData::with_examples(dataset, fit.examples.clone())?;
    let val = dataset.with_role(Role::Validation);
    let val = if val.is_empty() { None } else { Some(FitData::with_examples(dataset, val)?) };
    build_controllers_with(&train, val.as_ref(), &dataset.poses, fit, cfg)
}

/// The controller stage on explicit data: `train` must hold `fit.examples` (same order),
/// `validation` the examples that choose `lambda` (`None`: the training examples), `poses` all
/// stored poses, shape `(K_all, D)`.
pub fn build_controllers_with<S: Sample>(
    train: &FitData<'_, S>,
    validation: Option<&FitData<'_, S>>,
    poses: &[f64],
    fit: &HelperFit,
    cfg: &ControllerConfig,
) -> Result<(Rig, ControllerReport), FitError> {
    let start = Instant::now();
    cfg.validate()?;
    let rig0 = &fit.rig;
    let skeleton = &rig0.skeleton;
    let (jn, hn, dn) = (skeleton.joint_count(), rig0.helpers.len(), skeleton.dof_count());
    let kt = train.example_count();
    if train.examples != fit.examples {
        return Err(FitError::Input {
            what: "controller-stage training data",
            reason: "it must hold the fit's examples, in the fit's order".into(),
        });
    }
    if fit.helper_transforms.len() != kt * hn {
        return Err(FitError::Shape {
            what: "helper transforms (examples x helpers)".into(),
            expected: kt * hn,
            found: fit.helper_transforms.len(),
        });
    }
    // A similarity fit: a seventh channel, the log-scale.
    let scaled = !fit.helper_scales.is_empty();
    let nch = if scaled { 7 } else { 6 };
    if scaled && fit.helper_scales.len() != kt * hn {
        return Err(FitError::Shape {
            what: "helper scales (examples x helpers)".into(),
            expected: kt * hn,
            found: fit.helper_scales.len(),
        });
    }
    if let Some(p) = fit.helper_scales.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(FitError::Input {
            what: "helper scales",
            reason: format!(
                "example {}, helper {}: scale {} is not positive and finite",
                fit.examples[p / hn.max(1)],
                p % hn.max(1),
                fit.helper_scales[p]
            ),
        });
    }
    if kt < 2 {
        return Err(FitError::TooFewExamples { what: "controller fit", needed: 2, found: kt });
    }
    if dn == 0 {
        return Err(FitError::NoDof);
    }
    let all = poses.len() / dn;
    for data in std::iter::once(train).chain(validation) {
        if let Some(&k) = data.examples.iter().find(|&&k| k >= all) {
            return Err(FitError::ExampleIndex { example: k, count: all });
        }
    }
    let pose_rows = |data: &FitData<'_, S>| -> Vec<f64> {
        data.examples.iter().flat_map(|&k| poses[k * dn..(k + 1) * dn].iter().copied()).collect()
    };
    let rest = skeleton.rest_world_transforms();
    let rest_local: Vec<Isometry3<f64>> =
        rig0.helpers.iter().map(|h| rest[h.parent].inverse() * h.rest).collect();

    // 1. Targets, shape (H, nch, K).
    let mut targets = vec![vec![vec![0.0; kt]; nch]; hn];
    for k in 0..kt {
        let prim = train.primary_of(k);
        for (h, helper) in rig0.helpers.iter().enumerate() {
            let wp = prim[helper.parent] * rest[helper.parent];
            let mut c = [0.0; 7];
            if scaled {
                let s = fit.helper_scales[k * hn + h];
                let world = helper_world(&fit.helper_transforms[k * hn + h], s, &helper.rest);
                c[..6].copy_from_slice(&helper_channels(&rest_local[h], &(wp.inverse() * world)));
                c[6] = s.ln();
            } else {
                let local = wp.inverse() * fit.helper_transforms[k * hn + h] * helper.rest;
                c[..6].copy_from_slice(&helper_channels(&rest_local[h], &local));
            }
            for a in 0..nch {
                if !c[a].is_finite() {
                    return Err(FitError::Diverged(format!(
                        "helper {h} target, example {}",
                        train.examples[k]
                    )));
                }
                targets[h][a][k] = c[a];
            }
        }
    }

    // 2-3. Features and candidate paths per (h, channel).
    let terms = feature_terms(dn, cfg.cross_terms);
    let train_poses = pose_rows(train);
    let design = if cfg.exact_bind {
        Design::through_origin(terms.clone(), &train_poses, dn)
    } else {
        Design::new(terms.clone(), &train_poses, dn)
    };
    let jobs: Vec<(usize, usize)> = (0..hn).flat_map(|h| (0..nch).map(move |a| (h, a))).collect();
    let t_paths = Instant::now();
    let candidates: Vec<Vec<Candidate>> =
        jobs.par_iter().map(|&(h, a)| channel_candidates(&design, &targets[h][a], cfg)).collect();
    let seconds_paths = t_paths.elapsed().as_secs_f64();
    let (mut seconds_selection, mut seconds_refit) = (0.0, 0.0);

    // 4. Selection on the validation (or training) examples.
    let (sel_data, sel_role) = match validation {
        Some(v) if v.example_count() > 0 => (v, "validation"),
        _ => (train, "train"),
    };
    let sel_poses = pose_rows(sel_data);
    let selector =
        Selector::new(rig0, sel_data, &sel_poses, &terms, &rest, &rest_local, &candidates);
    let mut weights = rig0.weights.clone();
    let t_sel = Instant::now();
    let mut choice = selector.select(&weights, None, cfg);
    seconds_selection += t_sel.elapsed().as_secs_f64();
    let before_refit = selector.rmse(&weights, &choice);
    let mut best_rmse = before_refit;
    let mut kept = 0;
    let make_rig = |choice: &[usize], weights: &SparseWeights| -> Rig {
        let mut rig = rig0.clone();
        rig.weights = weights.clone();
        rig.controllers = (0..hn)
            .map(|h| {
                controller_of(
                    &terms,
                    &(0..nch)
                        .map(|a| &candidates[h * nch + a][choice[h * nch + a]].coef)
                        .collect::<Vec<_>>(),
                )
            })
            .collect();
        rig
    };

    // 5. Weight refit, then alternations.
    if cfg.refit_weights && hn > 0 {
        let mut refit = |choice: &[usize],
                         previous: &SparseWeights|
         -> Result<SparseWeights, FitError> {
            let t = Instant::now();
            let rig = make_rig(choice, previous);
            let (transforms, scales) =
                predicted_bone_transforms(&rig, train, &train_poses, &rest, &rest_local);
            let sol = if scaled {
                let t: Vec<T34> =
                    transforms.iter().zip(&scales).map(|(t, &s)| scaled34(t, s)).collect();
                crate::weights::solve_weights34(train, &t, jn + hn, &cfg.weights, Some(previous))?
                    .weights
            } else {
                solve_weights(train, &transforms, jn + hn, &cfg.weights, Some(previous))?.weights
            };
            seconds_refit += t.elapsed().as_secs_f64();
            Ok(sol)
        };
        weights = refit(&choice, &weights)?;
        best_rmse = selector.rmse(&weights, &choice);
        for _ in 0..cfg.alternations {
            let t_sel = Instant::now();
            let c2 = selector.select(&weights, Some(&choice), cfg);
            seconds_selection += t_sel.elapsed().as_secs_f64();
            let w2 = refit(&c2, &weights)?;
            let r2 = selector.rmse(&w2, &c2);
            if r2 < best_rmse {
                best_rmse = r2;
                choice = c2;
                weights = w2;
                kept += 1;
            } else {
                break;
            }
        }
    }
    let rig = make_rig(&choice, &weights);
    rig.validate().map_err(|e| FitError::Diverged(format!("controller rig: {e}")))?;

    // Report.
    let (train_transforms, train_scales) =
        predicted_bone_transforms(&rig, train, &train_poses, &rest, &rest_local);
    let (train_rmse, train_rmse_free) = if scaled {
        let t: Vec<T34> =
            train_transforms.iter().zip(&train_scales).map(|(t, &s)| scaled34(t, s)).collect();
        let free = fit.bone_matrices(train);
        (
            crate::report::measure34(train, &t, jn + hn, &rig.weights).rmse,
            crate::report::measure34(train, &free, jn + hn, &rig0.weights).rmse,
        )
    } else {
        let free = fit.bone_transforms(train);
        (
            crate::report::measure(train, &train_transforms, jn + hn, &rig.weights).rmse,
            crate::report::measure(train, &free, jn + hn, &rig0.weights).rmse,
        )
    };
    let raw = raw_features(&terms, &train_poses, dn);
    let helpers = (0..hn)
        .map(|h| {
            let mut nonzeros = [0; 7];
            let mut lambda_ratio = [0.0; 7];
            let mut channel_rmse = [0.0; 7];
            for a in 0..nch {
                let cand = &candidates[h * nch + a][choice[h * nch + a]];
                nonzeros[a] = cand.nonzeros;
                lambda_ratio[a] = cand.lambda_ratio;
                let sse: f64 = (0..kt)
                    .map(|k| {
                        let p: f64 =
                            (0..terms.len()).map(|t| cand.coef[t] * raw[k * terms.len() + t]).sum();
                        (p - targets[h][a][k]).powi(2)
                    })
                    .sum();
                channel_rmse[a] = (sse / kt as f64).sqrt();
            }
            HelperControllerReport {
                name: rig.helpers[h].name.clone(),
                nonzeros: std::array::from_fn(|a| nonzeros[a]),
                terms: rig.controllers[h].terms.len(),
                lambda_ratio: std::array::from_fn(|a| lambda_ratio[a]),
                channel_rmse: std::array::from_fn(|a| channel_rmse[a]),
                log_scale: scaled.then(|| ChannelReport {
                    nonzeros: nonzeros[6],
                    lambda_ratio: lambda_ratio[6],
                    channel_rmse: channel_rmse[6],
                }),
            }
        })
        .collect();
    let report = ControllerReport {
        helpers,
        features: terms.len(),
        selection_examples: sel_data.example_count(),
        selection_role: sel_role.into(),
        selection_rmse_before_refit: before_refit,
        selection_rmse: best_rmse,
        train_rmse,
        train_rmse_free_helpers: train_rmse_free,
        alternations_kept: kept,
        seconds_paths,
        seconds_selection,
        seconds_refit,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((rig, report))
}

/// A candidate polynomial for one channel.
#[derive(Clone, Debug)]
struct Candidate {
    /// Coefficients in original units, shape `(T,)` (constant first).
    coef: Vec<f64>,
    /// Non-zero non-constant coefficients.
    nonzeros: usize,
    /// `lambda / lambda_max` (0 for least squares).
    lambda_ratio: f64,
}

/// The path of candidates for one channel, largest `lambda` first.
fn channel_candidates(design: &Design, y: &[f64], cfg: &ControllerConfig) -> Vec<Candidate> {
    let n = y.len().max(1) as f64;
    // The exact-bind design is not centred: no constant, so no mean to take out.
    let mean = if cfg.exact_bind { 0.0 } else { y.iter().sum::<f64>() / n };
    let yc: Vec<f64> = y.iter().map(|v| v - mean).collect();
    let lm = lambda_max(design, &yc);
    if lm.is_nan() || lm <= 0.0 {
        // A constant target: only the constant.
        let coef = design.to_original(&vec![0.0; design.width()], mean);
        return vec![Candidate { coef, nonzeros: 0, lambda_ratio: 1.0 }];
    }
    let lambdas = lambda_sequence(lm, cfg.path_length, cfg.lambda_min_ratio, true);
    let path = lasso_path(design, &yc, &lambdas, &cfg.lasso);
    let mut out: Vec<Candidate> = Vec::with_capacity(path.len());
    let mut last_support: Option<Vec<usize>> = None;
    for p in path {
        let support: Vec<usize> = (0..design.width()).filter(|&c| p.beta[c] != 0.0).collect();
        let beta = if cfg.refit_support {
            if last_support.as_ref() == Some(&support) {
                out.push(Candidate {
                    lambda_ratio: p.lambda / lm,
                    ..out.last().cloned().expect("previous candidate")
                });
                continue;
            }
            least_squares_on(design, &yc, &support)
        } else {
            p.beta.clone()
        };
        last_support = Some(support);
        let coef = design.to_original(&beta, mean);
        let nonzeros = coef[1..].iter().filter(|&&x| x != 0.0).count();
        out.push(Candidate { coef, nonzeros, lambda_ratio: p.lambda / lm });
    }
    out
}

/// The controller from six (or, with the log-scale, seven) channels' coefficient vectors (each
/// shape `(T,)`): the terms with a non-zero coefficient in some channel.
fn controller_of(terms: &[PolyTerm], channels: &[&Vec<f64>]) -> Controller {
    let mut c = Controller::default();
    for (t, term) in terms.iter().enumerate() {
        let row: [f64; 6] = std::array::from_fn(|a| channels[a][t]);
        let ls = channels.get(6).map(|ch| ch[t]);
        if row.iter().any(|&x| x != 0.0) || ls.is_some_and(|x| x != 0.0) {
            c.terms.push(*term);
            c.coefficients.push(row);
            if let Some(x) = ls {
                c.log_scale.push(x);
            }
        }
    }
    c
}

/// All bone transforms `(K, J + H)` of `data`'s examples with the helpers from `rig`'s
/// controllers, and their scales `(K, J + H)` (empty when no helper scales; a scaling helper's
/// transform is `u -> iso (s u)`).
fn predicted_bone_transforms<S: Sample>(
    rig: &Rig,
    data: &FitData<'_, S>,
    poses: &[f64],
    rest: &[Isometry3<f64>],
    rest_local: &[Isometry3<f64>],
) -> (Vec<Isometry3<f64>>, Vec<f64>) {
    let (jn, hn, dn) = (rig.skeleton.joint_count(), rig.helpers.len(), rig.skeleton.dof_count());
    let scaled = rig.has_scaling_helpers();
    let mut out = Vec::with_capacity(data.example_count() * (jn + hn));
    let mut scales = Vec::new();
    for k in 0..data.example_count() {
        let prim = data.primary_of(k);
        out.extend_from_slice(prim);
        if scaled {
            scales.extend(std::iter::repeat_n(1.0, jn));
        }
        let pose = &poses[k * dn..(k + 1) * dn];
        for (h, helper) in rig.helpers.iter().enumerate() {
            let ctrl = &rig.controllers[h];
            let c = ctrl.channels(pose);
            let wp = prim[helper.parent] * rest[helper.parent];
            if scaled {
                let (t, s) = helper_skinning(
                    &wp,
                    &rest_local[h],
                    &helper.rest.inverse(),
                    &c,
                    ctrl.log_scale_at(pose),
                );
                out.push(t);
                scales.push(s);
            } else {
                out.push(wp * helper_local(&rest_local[h], &c) * helper.rest.inverse());
            }
        }
    }
    (out, scales)
}

/// Moments of one helper's vertices in one example (see [`Selector::select`]).
#[derive(Clone, Copy, Default)]
struct Moments {
    e0: f64,
    p: nalgebra::Matrix3<f64>,
    q: Vector3<f64>,
    s_uu: nalgebra::Matrix3<f64>,
    a: Vector3<f64>,
    s: f64,
}

/// Vertex-error bookkeeping on the selection examples.
struct Selector<'a> {
    /// `I`, `K` (selection examples), `H`.
    vertices: usize,
    examples: usize,
    helpers: usize,
    bind: &'a [Vector3<f64>],
    /// Target positions, shape `(K, I)`.
    target: Vec<Vector3<f64>>,
    /// Primary skinning matrices, shape `(K, J)`.
    primary: Vec<BoneMatrix>,
    /// `W_p(theta_k)` of each helper's parent, shape `(K, H)`.
    parent_world: Vec<Isometry3<f64>>,
    rest_local: &'a [Isometry3<f64>],
    bind_inv: Vec<Isometry3<f64>>,
    joints: usize,
    /// Channels per helper: 6, or 7 with the log-scale (a similarity fit).
    nch: usize,
    /// Channel values of every candidate on the selection examples: `[h * nch + a][candidate]`,
    /// each shape `(K,)`.
    values: Vec<Vec<Vec<f64>>>,
    /// Candidate sparsity, `[h * nch + a][candidate]`.
    nonzeros: Vec<Vec<usize>>,
}

impl<'a> Selector<'a> {
    fn new<S: Sample>(
        rig: &'a Rig,
        data: &FitData<'_, S>,
        poses: &[f64],
        terms: &[PolyTerm],
        rest: &[Isometry3<f64>],
        rest_local: &'a [Isometry3<f64>],
        candidates: &[Vec<Candidate>],
    ) -> Self {
        let (iv, kn, hn) = (data.vertex_count(), data.example_count(), rig.helpers.len());
        let jn = rig.skeleton.joint_count();
        let dn = rig.skeleton.dof_count();
        let mut target = Vec::with_capacity(kn * iv);
        let mut primary = Vec::with_capacity(kn * jn);
        let mut parent_world = Vec::with_capacity(kn * hn);
        for k in 0..kn {
            target.extend((0..iv).map(|i| data.position(k, i)));
            let prim = data.primary_of(k);
            primary.extend(prim.iter().map(BoneMatrix::from_isometry));
            parent_world.extend(rig.helpers.iter().map(|h| prim[h.parent] * rest[h.parent]));
        }
        let raw = raw_features(terms, poses, dn);
        let tn = terms.len();
        let values = candidates
            .iter()
            .map(|cands| {
                cands
                    .iter()
                    .map(|c| {
                        (0..kn)
                            .map(|k| (0..tn).map(|t| c.coef[t] * raw[k * tn + t]).sum())
                            .collect()
                    })
                    .collect()
            })
            .collect();
        let nonzeros = candidates.iter().map(|c| c.iter().map(|x| x.nonzeros).collect()).collect();
        Selector {
            vertices: iv,
            examples: kn,
            helpers: hn,
            bind: &rig.bind.positions,
            target,
            primary,
            parent_world,
            rest_local,
            bind_inv: rig.helpers.iter().map(|h| h.rest.inverse()).collect(),
            joints: jn,
            // 6 channels per helper, or 7 with the log-scale
            nch: candidates.len().checked_div(hn).unwrap_or(6),
            values,
            nonzeros,
        }
    }

    /// Channels of helper `h` in example `k` under `choice` (the log-scale last, 0 if none).
    fn channels(&self, choice: &[usize], h: usize, k: usize) -> [f64; 7] {
        let n = self.nch;
        std::array::from_fn(
            |a| if a < n { self.values[h * n + a][choice[h * n + a]][k] } else { 0.0 },
        )
    }

    fn helper_matrix(&self, h: usize, k: usize, c: &[f64; 7]) -> BoneMatrix {
        let c6: [f64; 6] = std::array::from_fn(|a| c[a]);
        let wp = &self.parent_world[k * self.helpers + h];
        if self.nch == 7 {
            let (t, s) = helper_skinning(wp, &self.rest_local[h], &self.bind_inv[h], &c6, c[6]);
            BoneMatrix::from_similarity(&t, s)
        } else {
            BoneMatrix::from_isometry(
                &(wp * helper_local(&self.rest_local[h], &c6) * self.bind_inv[h]),
            )
        }
    }

    /// All helper matrices, shape `(K, H)`.
    fn helper_matrices(&self, choice: &[usize]) -> Vec<BoneMatrix> {
        let mut m = Vec::with_capacity(self.examples * self.helpers);
        for k in 0..self.examples {
            for h in 0..self.helpers {
                m.push(self.helper_matrix(h, k, &self.channels(choice, h, k)));
            }
        }
        m
    }

    /// Skinned positions `(K, I)` and the per-helper vertex lists `(vertex, weight)`.
    fn positions(&self, weights: &SparseWeights, helper_m: &[BoneMatrix]) -> Vec<Vector3<f64>> {
        let (iv, jn, hn) = (self.vertices, self.joints, self.helpers);
        let mut out = vec![Vector3::zeros(); self.examples * iv];
        let mut bones = vec![BoneMatrix::default(); jn + hn];
        for k in 0..self.examples {
            bones[..jn].copy_from_slice(&self.primary[k * jn..(k + 1) * jn]);
            bones[jn..].copy_from_slice(&helper_m[k * hn..(k + 1) * hn]);
            rig::runtime::skin(self.bind, weights, &bones, &mut out[k * iv..(k + 1) * iv]);
        }
        out
    }

    fn sse(&self, pos: &[Vector3<f64>]) -> f64 {
        pos.iter().zip(&self.target).map(|(p, v)| (p - v).norm_squared()).sum()
    }

    /// RMSE of vertex positions under `weights` and `choice`.
    fn rmse(&self, weights: &SparseWeights, choice: &[usize]) -> f64 {
        let pos = self.positions(weights, &self.helper_matrices(choice));
        (self.sse(&pos) / (self.examples * self.vertices).max(1) as f64).sqrt()
    }

    /// Chooses a candidate per `(h, channel)`: see the module doc, step 4.
    fn select(
        &self,
        weights: &SparseWeights,
        start: Option<&[usize]>,
        cfg: &ControllerConfig,
    ) -> Vec<usize> {
        let (iv, jn, hn) = (self.vertices, self.joints, self.helpers);
        let lens: Vec<usize> = self.values.iter().map(|v| v.len()).collect();
        let mut choice: Vec<usize> = match start {
            Some(s) => s.to_vec(),
            None => {
                // Common path index: the best total error.
                let longest = lens.iter().copied().max().unwrap_or(1);
                let errs: Vec<f64> = (0..longest)
                    .into_par_iter()
                    .map(|idx| {
                        let c: Vec<usize> = lens.iter().map(|&l| idx.min(l - 1)).collect();
                        self.sse(&self.positions(weights, &self.helper_matrices(&c)))
                    })
                    .collect();
                let mut best = (f64::INFINITY, 0);
                for (idx, &e) in errs.iter().enumerate() {
                    if e < best.0 {
                        best = (e, idx);
                    }
                }
                lens.iter().map(|&l| best.1.min(l - 1)).collect()
            }
        };
        // Vertices of each helper with its total weight.
        let mut verts: Vec<Vec<(usize, f64)>> = vec![Vec::new(); hn];
        for i in 0..iv {
            for h in 0..hn {
                let w: f64 =
                    weights.vertex(i).filter(|&(b, _)| b as usize == jn + h).map(|(_, w)| w).sum();
                if w != 0.0 {
                    verts[h].push((i, w));
                }
            }
        }
        let mut helper_m = self.helper_matrices(&choice);
        let mut pos = self.positions(weights, &helper_m);
        for _ in 0..cfg.selection_passes {
            let mut changed = false;
            for h in 0..hn {
                if verts[h].is_empty() {
                    continue;
                }
                for a in 0..self.nch {
                    let slot = h * self.nch + a;
                    // Moments of the helper's vertices per example: with the residual
                    // r_i = p_i - v_i and a candidate matrix m = old + (dR, dt), the squared
                    // error over the helper's vertices is
                    // e0 + 2 (dR : P + q . dt) + (dR S) : dR + 2 dt . (dR a) + s |dt|^2, with
                    // e0 = sum |r|^2, P = sum w r u^T, q = sum w r, S = sum w^2 u u^T,
                    // a = sum w^2 u, s = sum w^2 (all small terms: no cancellation).
                    let moments: Vec<Moments> = (0..self.examples)
                        .into_par_iter()
                        .map(|k| {
                            let mut m = Moments::default();
                            for &(i, w) in &verts[h] {
                                let u = &self.bind[i];
                                let r = pos[k * iv + i] - self.target[k * iv + i];
                                m.e0 += r.norm_squared();
                                m.p += (r * w) * u.transpose();
                                m.q += r * w;
                                m.s_uu += (u * (w * w)) * u.transpose();
                                m.a += u * (w * w);
                                m.s += w * w;
                            }
                            m
                        })
                        .collect();
                    let helper_ref = &helper_m;
                    let mut errs: Vec<f64> = (0..lens[slot])
                        .into_par_iter()
                        .map(|idx| {
                            if idx > 0 && self.values[slot][idx] == self.values[slot][idx - 1] {
                                return f64::NAN;
                            }
                            let mut trial_ch = [0.0; 7];
                            let mut e = 0.0;
                            let n = self.nch;
                            for (k, mo) in moments.iter().enumerate() {
                                for (b, t) in trial_ch.iter_mut().enumerate().take(n) {
                                    let c = if b == a { idx } else { choice[h * n + b] };
                                    *t = self.values[h * n + b][c][k];
                                }
                                let m = self.helper_matrix(h, k, &trial_ch);
                                let old = &helper_ref[k * hn + h];
                                let dr = m.rotation - old.rotation;
                                let dt = m.translation - old.translation;
                                let lin = dr.component_mul(&mo.p).sum() + mo.q.dot(&dt);
                                let quad = (dr * mo.s_uu).component_mul(&dr).sum()
                                    + 2.0 * dt.dot(&(dr * mo.a))
                                    + mo.s * dt.norm_squared();
                                e += mo.e0 + 2.0 * lin + quad;
                            }
                            e
                        })
                        .collect();
                    for idx in 1..errs.len() {
                        if errs[idx].is_nan() {
                            errs[idx] = errs[idx - 1];
                        }
                    }
                    let min = errs.iter().copied().fold(f64::INFINITY, f64::min);
                    let limit = min * (1.0 + cfg.selection_tolerance);
                    let pick = (0..lens[slot])
                        .filter(|&idx| errs[idx] <= limit)
                        .min_by(|&x, &y| {
                            self.nonzeros[slot][x]
                                .cmp(&self.nonzeros[slot][y])
                                .then(errs[x].total_cmp(&errs[y]))
                                .then(x.cmp(&y))
                        })
                        .unwrap_or(choice[slot]);
                    if pick != choice[slot] {
                        changed = true;
                        choice[slot] = pick;
                        // Update the positions of the helper's vertices and its matrices.
                        for k in 0..self.examples {
                            let m = self.helper_matrix(h, k, &self.channels(&choice, h, k));
                            let old = helper_m[k * hn + h];
                            for &(i, w) in &verts[h] {
                                let u = &self.bind[i];
                                pos[k * iv + i] += (m.apply(u) - old.apply(u)) * w;
                            }
                            helper_m[k * hn + h] = m;
                        }
                    }
                }
            }
            if !changed {
                break;
            }
        }
        choice
    }
}
