//! The helper-bone fit driver (extended SSDR, Mukai 2015).
//!
//! 1. Weights over the primaries alone (their transforms are locked, so this is exact).
//! 2. For each helper `h = 1..H`: insert it at the worst vertex ([`crate::insertion`]),
//!    re-solve the weights, then alternate helper transforms ([`crate::transforms`]) and weights
//!    ([`crate::weights`]) until the relative RMSE improvement of an iteration is below
//!    `tolerance` or `iterations` is reached.
//!
//! Every step is a block minimisation (exact Procrustes per helper; per-vertex weights never
//! worse than the previous ones), so the training RMSE does not rise; an iteration that would
//! raise it through rounding is undone and ends the stage.
use crate::affine::{from34, to34, T34};
use crate::config::{FitConfig, HelperTransform, InsertionChoice, WeightConfig};
use crate::data::{FitData, Sample};
use crate::insertion::{plan_insertions, Insertion};
use crate::kabsch::split_similarity;
use crate::keep_skin::KeepSkinReport;
use crate::report::{
    measure34, CandidateReport, FitReport, IterationReport, PhaseTimes, StageReport, StopReason,
};
use crate::transforms::{extrapolate, extrapolate_similarity, update_transforms_as};
use crate::weights::{FixedSkin, WeightSolution, WeightSystem};
use crate::FitError;
use nalgebra::Isometry3;
use rayon::prelude::*;
use rig::{HelperBone, Rig, SparseWeights};
use std::sync::Arc;
use std::time::Instant;

/// The result of [`fit_helpers`].
#[derive(Clone, Debug)]
pub struct HelperFit {
    /// Skeleton, bind mesh, helpers (parent joint and rest transform `B_h`) and weights over
    /// `J + H` bones; `controllers` empty.
    pub rig: Rig,
    /// Fitted rest-to-pose transforms `S'_hk` of the helpers, shape `(K, H)`, row `k` for fit
    /// example `examples[k]`.
    pub helper_transforms: Vec<Isometry3<f64>>,
    /// The helpers' uniform scales `s_hk` of a similarity fit
    /// (`helper_transform = "similarity"`), shape `(K, H)` like `helper_transforms`: the
    /// rest-to-pose transform is then `u -> S'_hk (s_hk u)` (nalgebra's `Similarity3`
    /// convention: scale first, then the isometry). Empty for a rigid fit (every `s = 1`).
    pub helper_scales: Vec<f64>,
    /// The fit examples (indices into the dataset), shape `(K,)`.
    pub examples: Vec<usize>,
    /// Summary and history.
    pub report: FitReport,
}

impl HelperFit {
    /// `s_hk` of fit example row `k` and helper `h` (1 for a rigid fit).
    pub fn helper_scale(&self, k: usize, h: usize) -> f64 {
        let hn = self.rig.helpers.len();
        self.helper_scales.get(k * hn + h).copied().unwrap_or(1.0)
    }

    /// All bone transforms as 3x4 `[s R | t]`, shape `(K, J + H)`: primaries from `data`, then
    /// the helpers with their scales.
    pub fn bone_matrices<S: Sample>(&self, data: &FitData<'_, S>) -> Vec<T34> {
        let (jn, hn) = (data.joint_count(), self.rig.helpers.len());
        let mut out = Vec::with_capacity(data.example_count() * (jn + hn));
        for k in 0..data.example_count() {
            out.extend(data.primary_of(k).iter().map(to34));
            for h in 0..hn {
                out.push(scaled34(&self.helper_transforms[k * hn + h], self.helper_scale(k, h)));
            }
        }
        out
    }

    /// All bone transforms `(K, J + H)`: primaries from `data`, then the helpers (their
    /// isometries only: with scales use [`HelperFit::bone_matrices`]).
    pub fn bone_transforms<S: Sample>(&self, data: &FitData<'_, S>) -> Vec<Isometry3<f64>> {
        let (jn, hn) = (data.joint_count(), self.rig.helpers.len());
        let mut out = Vec::with_capacity(data.example_count() * (jn + hn));
        for k in 0..data.example_count() {
            out.extend_from_slice(data.primary_of(k));
            out.extend_from_slice(&self.helper_transforms[k * hn..(k + 1) * hn]);
        }
        out
    }
}

/// Checks the inputs shared by both fits.
pub(crate) fn check_common<S: Sample>(
    data: &FitData<'_, S>,
    influences: usize,
) -> Result<(), FitError> {
    if influences == 0 {
        return Err(FitError::ZeroInfluences(influences));
    }
    if data.example_count() < 2 {
        return Err(FitError::TooFewExamples {
            what: "fit",
            needed: 2,
            found: data.example_count(),
        });
    }
    if data.vertex_count() == 0 {
        return Err(FitError::NoVertex);
    }
    Ok(())
}

/// Fits `cfg.helpers` helper bones and the weights of every bone to the fit examples of `data`.
/// `progress` is called after every iteration.
///
/// Implements Mukai 2015, slides "Optimal Skinning Weights and Helper Bone Transformation" /
/// "Constrained Least Square Problem" (the objective and its constraints), "Extension of SSDR
/// Model" (primaries locked to forward kinematics, helpers free rigid) and "Optimization
/// Procedure" (helpers inserted one by one, then alternation of transforms and weights as in
/// SSDR, Le & Deng 2012).
pub fn fit_helpers<S: Sample>(
    data: &FitData<'_, S>,
    cfg: &FitConfig,
    progress: &mut dyn FnMut(&IterationReport),
) -> Result<HelperFit, FitError> {
    fit_impl(data, cfg, None, None, progress).map(|(fit, _)| fit)
}

/// The validation examples that judge an insertion's candidates
/// (`[fitter] insertion_choice = "validation"`, [`fit_helpers_validated`]).
#[derive(Clone, Copy)]
pub struct ValidationSet<'v, 'a, S: Sample> {
    /// The validation examples (the dataset's `Validation` role).
    pub data: &'v FitData<'a, S>,
    /// Every stored pose of the dataset, shape `(K_all, D)`, as
    /// [`crate::controller::build_controllers_with`] takes them.
    pub poses: &'v [f64],
}

/// [`fit_helpers`] (or, with `artist`, [`fit_helpers_keep_skin`]) with validation examples:
/// when `cfg.insertion_candidates > 1` and `cfg.insertion_choice` is `"validation"`, each
/// insertion keeps the candidate whose rig, with quick controllers regressed on the training
/// examples (the controller stage's defaults, no weight refit), has the lowest vertex RMSE on
/// `validation`. That is the error the finished rig is judged by; the free helper transforms'
/// training RMSE can rank two regions the other way round when one helper's motion is easy to
/// fit per example but hard to predict from the pose (the DragonLeg study's two levels).
/// Errors if the choice needs validation examples and there are none.
pub fn fit_helpers_validated<S: Sample>(
    data: &FitData<'_, S>,
    validation: Option<ValidationSet<'_, '_, S>>,
    cfg: &FitConfig,
    artist: Option<&SparseWeights>,
    progress: &mut dyn FnMut(&IterationReport),
) -> Result<(HelperFit, Option<KeepSkinReport>), FitError> {
    fit_impl(data, cfg, artist, validation, progress)
}

/// [`fit_helpers`] on top of the artist's skin (`fit --keep-skin`, issue #17 item 4): the
/// primaries' weights `artist` `(I, K_a)` over the `J` primaries are kept fixed and the helpers
/// correct only the residual, their weights taken out of the primaries' share in proportion
/// ([`crate::weights::FixedSkin`]'s rule, solved per vertex by
/// `weights::keep_vertex`): a vertex no helper touches keeps the artist's weights bit
/// for bit, a touched vertex's primaries weights are exactly `(1 - s_i) a_ij`. A vertex whose
/// artist weights use all `K = cfg.weights.influences` slots gets no helper (raise `K` to give
/// room); the worst vertex with room seeds each helper. Errors if `artist` is not a skin of
/// `data`'s mesh and primaries or uses more than `K` influences at a vertex.
///
/// Mukai 2015's objective and procedure as in [`fit_helpers`], with the primaries' weights
/// removed from the unknowns.
pub fn fit_helpers_keep_skin<S: Sample>(
    data: &FitData<'_, S>,
    cfg: &FitConfig,
    artist: &SparseWeights,
    progress: &mut dyn FnMut(&IterationReport),
) -> Result<(HelperFit, KeepSkinReport), FitError> {
    let (fit, report) = fit_impl(data, cfg, Some(artist), None, progress)?;
    let report = report.ok_or(FitError::Input {
        what: "artist skin",
        reason: "the fit made no keep-skin report".into(),
    })?;
    Ok((fit, report))
}

/// Checks the artist's skin against the fit's mesh, primaries and `K`.
fn check_artist(
    artist: &SparseWeights,
    vertices: usize,
    joints: usize,
    influences: usize,
) -> Result<(), FitError> {
    let bad = |reason: String| FitError::Input { what: "artist skin", reason };
    artist.validate(vertices, joints, 1e-6).map_err(|e| bad(e.to_string()))?;
    for i in 0..vertices {
        let n = artist.vertex(i).filter(|&(_, w)| w > 0.0).count();
        if n > influences {
            return Err(bad(format!(
                "vertex {i} has {n} non-zero weights, more than the {influences} influences per \
                 vertex (raise --influences / fitter.weights.influences to at least {n})"
            )));
        }
    }
    Ok(())
}

fn fit_impl<S: Sample>(
    data: &FitData<'_, S>,
    cfg: &FitConfig,
    artist: Option<&SparseWeights>,
    validation: Option<ValidationSet<'_, '_, S>>,
    progress: &mut dyn FnMut(&IterationReport),
) -> Result<(HelperFit, Option<KeepSkinReport>), FitError> {
    let start = Instant::now();
    cfg.validate()?;
    let judge =
        match (cfg.insertion_choice, cfg.insertion_candidates > 1) {
            (InsertionChoice::Validation, true) => match validation {
                Some(v) if v.data.example_count() > 0 => Some(v),
                _ => return Err(FitError::config(
                    "fitter.insertion_choice",
                    "\"validation\" needs validation examples and the dataset has none (give it \
                     some, or choose \"train\")",
                )),
            },
            _ => None,
        };
    check_common(data, cfg.weights.influences)?;
    let skeleton = data.skeleton.ok_or(FitError::NoJoint)?;
    if skeleton.joint_count() == 0 {
        return Err(FitError::NoJoint);
    }
    if skeleton.dof_count() == 0 {
        return Err(FitError::NoDof);
    }
    let iv = data.vertex_count();
    if cfg.helpers > iv {
        return Err(FitError::TooManyHelpers { helpers: cfg.helpers, vertices: iv });
    }
    let kn = data.example_count();
    let jn = skeleton.joint_count();
    if data.primary.len() != kn * jn {
        return Err(FitError::Shape {
            what: "primary transforms (examples x joints)".into(),
            expected: kn * jn,
            found: data.primary.len(),
        });
    }
    let ring = data.bind.one_ring();
    let smooth_ring = if cfg.weights.smoothness > 0.0 { Some(ring.as_slice()) } else { None };

    let mut phases = PhaseTimes::default();
    let mut bones = jn;
    let mut t: Vec<T34> = data.primary.iter().map(to34).collect();
    let mut sys = WeightSystem::new(iv, bones);
    if let Some(a) = artist {
        check_artist(a, iv, jn, cfg.weights.influences)?;
        sys.fixed = Some(Arc::new(FixedSkin { weights: a.clone(), primaries: jn }));
    }
    let cols: Vec<usize> = (0..bones).collect();
    PhaseTimes::time(&mut phases.rhs, || sys.update_rhs(data, &t, &cols, true));
    PhaseTimes::time(&mut phases.moments, || sys.update_moments(&t, kn));
    let mut sol =
        PhaseTimes::time(&mut phases.solve, || sys.solve(data, &cfg.weights, None, smooth_ring));
    check_finite(&sol)?;
    // Keep-skin: the artist's skin alone, measured exactly.
    let artist_error = artist.map(|_| measure34(data, &t, bones, &sol.weights));
    let mut history = Vec::new();
    let mut push = |history: &mut Vec<IterationReport>, helpers: usize, stage: &str, rmse: f64| {
        let r = IterationReport {
            iteration: history.len() + 1,
            helpers,
            stage: stage.into(),
            rmse,
            seconds: start.elapsed().as_secs_f64(),
        };
        progress(&r);
        history.push(r);
    };
    push(&mut history, 0, "weights", sol.rmse);

    let mut helpers: Vec<HelperBone> = Vec::new();
    let mut taken = vec![false; iv];
    if let Some(fx) = sys.fixed.as_deref() {
        // No seed where the artist's weights leave no room for a helper.
        for (i, t) in taken.iter_mut().enumerate() {
            *t = fx.nonzeros(i) >= cfg.weights.influences;
        }
    }
    let mut stages = Vec::with_capacity(cfg.helpers);
    let graph = neighbour_graph(data, &ring, cfg.seed_neighbours);
    let mut seeds: Vec<Vec<usize>> = Vec::new();
    for h in 0..cfg.helpers {
        let candidates = PhaseTimes::time(&mut phases.insertion, || {
            plan_insertions(
                data,
                &sol.weights,
                &sol.vertex_errors,
                &ring,
                cfg.seed_neighbours,
                &taken,
                cfg.insertion_candidates,
            )
        });
        let cap = if h + 1 == cfg.helpers {
            cfg.iterations
        } else {
            cfg.insert_iterations.min(cfg.iterations)
        };
        let candidates: Vec<Insertion> = if cfg.helper_transform == HelperTransform::Similarity {
            // The seed transforms of a scaling helper: the same robust fit, ending in Umeyama's.
            candidates
                .into_iter()
                .map(|mut ins| {
                    ins.transforms = PhaseTimes::time(&mut phases.insertion, || {
                        crate::insertion::robust_region_fit_as(
                            data,
                            &ins.region,
                            cfg.helper_transform,
                        )
                    });
                    ins
                })
                .collect()
        } else {
            candidates
        };
        let ctx = StageContext { data, cfg, jn, graph: &graph, smooth_ring, cap };
        let mut tried: Vec<CandidateReport> = Vec::new();
        let mut chosen = 0;
        let (ins, trial) = if candidates.len() == 1 {
            // One candidate: its stage reports as it goes.
            let ins = candidates.into_iter().next().expect("one candidate");
            let trial = insertion_stage(
                &ctx,
                &ins,
                (t.clone(), bones, sys.clone(), sol.clone(), seeds.clone()),
                &mut phases,
                &mut |stage, rmse| push(&mut history, h + 1, stage, rmse),
            )?;
            (ins, trial)
        } else {
            // Each candidate region gets the stage; the lowest score (training RMSE, or the
            // validation RMSE with quick controllers) is kept and its iterations reported
            // (ties: the worse-vertex candidate, the first).
            let mut best: Option<(f64, Insertion, Trial, Vec<Event>)> = None;
            for ins in candidates {
                let mut events = Vec::new();
                let trial = insertion_stage(
                    &ctx,
                    &ins,
                    (t.clone(), bones, sys.clone(), sol.clone(), seeds.clone()),
                    &mut phases,
                    &mut |stage, rmse| events.push((stage, rmse)),
                )?;
                let validation_rmse = match &judge {
                    Some(v) => Some(PhaseTimes::time(&mut phases.insertion, || {
                        validation_rmse(data, v, cfg, skeleton, &helpers, &ins, &trial)
                    })?),
                    None => None,
                };
                let score = validation_rmse.unwrap_or(trial.sol.rmse);
                tried.push(CandidateReport {
                    vertex: ins.vertex,
                    parent: ins.parent,
                    train_rmse: trial.sol.rmse,
                    validation_rmse,
                    kept: false,
                });
                if best.as_ref().is_none_or(|b| score < b.0) {
                    best = Some((score, ins, trial, events));
                    chosen = tried.len() - 1;
                }
            }
            let (_, ins, trial, events) = best.expect("at least one candidate");
            for (stage, rmse) in events {
                push(&mut history, h + 1, stage, rmse);
            }
            (ins, trial)
        };
        if let Some(c) = tried.get_mut(chosen) {
            c.kept = true;
        }
        for &i in &ins.region {
            taken[i] = true;
        }
        helpers.push(HelperBone {
            name: format!("helper{}", h + 1),
            parent: ins.parent,
            rest: ins.rest,
        });
        (t, bones, sys, sol, seeds) = (trial.t, trial.bones, trial.sys, trial.sol, trial.seeds);
        stages.push(StageReport { candidates: tried, ..trial.stopped.report(h + 1, cap) });
    }

    let exact = PhaseTimes::time(&mut phases.measure, || measure34(data, &t, bones, &sol.weights));
    let hn = helpers.len();
    let (helper_transforms, helper_scales) =
        helper_parts(&t, kn, bones, jn, hn, cfg.helper_transform);
    let keep = match (sys.fixed.as_deref(), artist_error) {
        (Some(fx), Some(ae)) => Some(KeepSkinReport::new(fx, &sol.weights, cfg, ae)),
        _ => None,
    };
    let rig = Rig {
        skeleton: skeleton.clone(),
        bind: data.bind.clone(),
        helpers,
        weights: sol.weights,
        controllers: Vec::new(),
        dynamics: Vec::new(),
    };
    let report = FitReport {
        rmse: exact.rmse,
        max_error: exact.max_error,
        iterations: history.len(),
        seconds: start.elapsed().as_secs_f64(),
        bones,
        helpers: hn,
        influences: cfg.weights.influences,
        examples: kn,
        vertices: iv,
        height: data.height(),
        history,
        stages,
        similarity: crate::report::ScaleSummary::of(&helper_scales),
        phases,
    };
    Ok((
        HelperFit {
            rig,
            helper_transforms,
            helper_scales,
            examples: data.examples.clone(),
            report,
        },
        keep,
    ))
}

/// The helpers' isometries `(K, H)` and, for a similarity fit, their scales `(K, H)` (empty
/// for a rigid fit), split out of the fit's bone matrices `t` `(K, bones)`.
fn helper_parts(
    t: &[T34],
    kn: usize,
    bones: usize,
    jn: usize,
    hn: usize,
    family: HelperTransform,
) -> (Vec<Isometry3<f64>>, Vec<f64>) {
    let mut helper_transforms = Vec::with_capacity(kn * hn);
    let mut helper_scales = Vec::new();
    for k in 0..kn {
        for h in 0..hn {
            let m = &t[k * bones + jn + h];
            match family {
                HelperTransform::Rigid => helper_transforms.push(from34(m)),
                HelperTransform::Similarity => {
                    let (s, r) = split_similarity(m);
                    helper_transforms.push(from34(&r));
                    helper_scales.push(s);
                }
            }
        }
    }
    (helper_transforms, helper_scales)
}

/// `insertion_choice = "validation"`'s score of one candidate: the fit so far with the
/// candidate's helper (`helpers` before it, then `ins`'s) and its stage's transforms and
/// weights, given quick controllers ([`crate::controller::build_controllers_with`] with the
/// controller stage's defaults and no weight refit, the fit's weight settings), scored by the
/// vertex RMSE on the validation examples (the controller report's `selection_rmse`).
fn validation_rmse<S: Sample>(
    data: &FitData<'_, S>,
    v: &ValidationSet<'_, '_, S>,
    cfg: &FitConfig,
    skeleton: &rig::Skeleton,
    helpers: &[HelperBone],
    ins: &Insertion,
    trial: &Trial,
) -> Result<f64, FitError> {
    let mut all = helpers.to_vec();
    all.push(HelperBone {
        name: format!("helper{}", helpers.len() + 1),
        parent: ins.parent,
        rest: ins.rest,
    });
    let (jn, hn, kn) = (skeleton.joint_count(), all.len(), data.example_count());
    let (helper_transforms, helper_scales) =
        helper_parts(&trial.t, kn, trial.bones, jn, hn, cfg.helper_transform);
    let fit = HelperFit {
        rig: Rig {
            skeleton: skeleton.clone(),
            bind: data.bind.clone(),
            helpers: all,
            weights: trial.sol.weights.clone(),
            controllers: Vec::new(),
            dynamics: Vec::new(),
        },
        helper_transforms,
        helper_scales,
        examples: data.examples.clone(),
        report: FitReport::default(),
    };
    let quick = crate::controller::ControllerConfig {
        refit_weights: false,
        weights: cfg.weights.clone(),
        ..Default::default()
    };
    let (_, report) =
        crate::controller::build_controllers_with(data, Some(v.data), v.poses, &fit, &quick)?;
    Ok(report.selection_rmse)
}

/// What every insertion stage of one fit shares.
struct StageContext<'d, 'a, S: Sample> {
    data: &'d FitData<'a, S>,
    cfg: &'d FitConfig,
    jn: usize,
    graph: &'d [Vec<u32>],
    smooth_ring: Option<&'d [Vec<u32>]>,
    /// Iteration cap of this stage.
    cap: usize,
}

/// A reported step of a stage: its name (`"insert"`, `"update"`) and the training RMSE.
type Event = (&'static str, f64);

/// The fit state before or after one insertion stage: transforms, bone count, weight system,
/// weights, seed regions.
type StageState = (Vec<T34>, usize, WeightSystem, WeightSolution, Vec<Vec<usize>>);

/// The fit state after one insertion stage.
struct Trial {
    t: Vec<T34>,
    bones: usize,
    sys: WeightSystem,
    sol: WeightSolution,
    seeds: Vec<Vec<usize>>,
    stopped: Stopped,
}

/// One insertion stage (Mukai 2015, "Insertion of Helper Bone", then "Optimization Procedure"):
/// the helper of `ins` bound with its initial transforms, the weights re-solved, then the
/// alternation of helper transforms and weights up to `ctx.cap` iterations, from the state
/// `(t, bones, sys, sol, seeds)`. `on_event(stage, rmse)` is called after the insertion
/// (`"insert"`) and after every iteration (`"update"`).
fn insertion_stage<S: Sample>(
    ctx: &StageContext<'_, '_, S>,
    ins: &Insertion,
    state: StageState,
    phases: &mut PhaseTimes,
    on_event: &mut dyn FnMut(&'static str, f64),
) -> Result<Trial, FitError> {
    let (data, cfg, jn) = (ctx.data, ctx.cfg, ctx.jn);
    let (mut t, mut bones, mut sys, mut sol, mut seeds) = state;
    let kn = data.example_count();
    // Widen the transform table by one column.
    let nb = bones + 1;
    let mut t2 = Vec::with_capacity(kn * nb);
    for k in 0..kn {
        t2.extend_from_slice(&t[k * bones..(k + 1) * bones]);
        t2.push(ins.transforms[k]);
    }
    t = t2;
    bones = nb;
    seeds.push(ins.region.clone());
    sys.grow(bones);
    restrict_helpers(&mut sys, &sol.weights, jn, ctx.graph, cfg.helper_reach, &seeds);
    let helper_cols: Vec<usize> = (jn..bones).collect();
    PhaseTimes::time(&mut phases.rhs, || sys.update_rhs(data, &t, &helper_cols, false));
    PhaseTimes::time(&mut phases.moments, || sys.update_moments(&t, kn));
    let new = PhaseTimes::time(&mut phases.solve, || {
        sys.solve(data, &cfg.weights, Some(&sol.weights), ctx.smooth_ring)
    });
    check_finite(&new)?;
    let before = sol.rmse;
    if new.rmse <= before {
        sol = new;
    }
    on_event("insert", sol.rmse);

    let free: Vec<bool> = (0..bones).map(|j| j >= jn).collect();
    let params = AltParams {
        iterations: ctx.cap,
        tolerance: cfg.tolerance,
        sweeps: cfg.transform_sweeps,
        extrapolate: cfg.extrapolate,
        weights: &cfg.weights,
        family: cfg.helper_transform,
    };
    let stopped = {
        let seeds = &seeds;
        let restrict = |sys: &mut WeightSystem, w: &SparseWeights| {
            restrict_helpers(sys, w, jn, ctx.graph, cfg.helper_reach, seeds)
        };
        alternate(
            data,
            &mut sys,
            &mut t,
            &mut sol,
            &free,
            &helper_cols,
            &params,
            ctx.smooth_ring,
            Some(&restrict),
            phases,
            &mut |rmse| on_event("update", rmse),
        )?
    };
    Ok(Trial { t, bones, sys, sol, seeds, stopped })
}

/// Vertex adjacency for helper reach: the 1-rings, or (no triangles) the symmetric
/// `neighbours`-nearest-neighbour graph at rest.
pub(crate) fn neighbour_graph<S: Sample>(
    data: &FitData<'_, S>,
    ring: &[Vec<u32>],
    neighbours: usize,
) -> Vec<Vec<u32>> {
    if !data.bind.triangles.is_empty() {
        return ring.to_vec();
    }
    let u = &data.bind.positions;
    let iv = u.len();
    let near: Vec<Vec<u32>> = (0..iv)
        .into_par_iter()
        .map(|i| {
            let mut d: Vec<(f64, u32)> = (0..iv)
                .filter(|&j| j != i)
                .map(|j| ((u[j] - u[i]).norm_squared(), j as u32))
                .collect();
            let n = neighbours.min(d.len());
            if n > 0 && n < d.len() {
                d.select_nth_unstable_by(n - 1, |a, b| {
                    a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal)
                });
            }
            let mut v: Vec<u32> = d[..n].iter().map(|x| x.1).collect();
            v.sort_unstable();
            v
        })
        .collect();
    let mut g = near.clone();
    for (i, list) in near.iter().enumerate() {
        for &j in list {
            g[j as usize].push(i as u32);
        }
    }
    for l in &mut g {
        l.sort_unstable();
        l.dedup();
    }
    g
}

/// Restricts each helper's candidate vertices to its current support and seed region, grown
/// by `reach` steps over `graph`; primaries stay candidates everywhere.
pub(crate) fn restrict_helpers(
    sys: &mut WeightSystem,
    weights: &SparseWeights,
    jn: usize,
    graph: &[Vec<u32>],
    reach: usize,
    seeds: &[Vec<usize>],
) {
    let b = sys.bones;
    let iv = sys.vertices;
    let mut mark = vec![false; iv];
    let mut next = vec![false; iv];
    for (h, seed) in seeds.iter().enumerate() {
        let a = jn + h;
        if a >= b {
            break;
        }
        mark.fill(false);
        for i in 0..iv {
            if weights.vertex(i).any(|(j, w)| j as usize == a && w > 0.0) {
                mark[i] = true;
            }
        }
        for &i in seed {
            mark[i] = true;
        }
        for _ in 0..reach {
            next.copy_from_slice(&mark);
            for i in 0..iv {
                if mark[i] {
                    for &n in &graph[i] {
                        next[n as usize] = true;
                    }
                }
            }
            std::mem::swap(&mut mark, &mut next);
        }
        for i in 0..iv {
            sys.active[i * b + a] = mark[i];
        }
    }
}

/// Parameters of [`alternate`].
pub(crate) struct AltParams<'c> {
    pub iterations: usize,
    pub tolerance: f64,
    pub sweeps: usize,
    pub extrapolate: bool,
    pub weights: &'c WeightConfig,
    /// The free bones' transform family.
    pub family: HelperTransform,
}

/// Narrows each vertex's candidate helpers before a weight solve (the helper reach).
pub(crate) type Restrict<'a> = dyn Fn(&mut WeightSystem, &SparseWeights) + 'a;

/// Block coordinate descent: transforms of the `free` bones (columns `cols` of the weight
/// system), then weights, with the extrapolated step of [`extrapolate`], until the relative
/// improvement falls below the tolerance or the cap is reached (which of them is returned,
/// for the report's `stages`). `sys` and `sol` must match `t` on entry and do on exit; the
/// RMSE never rises (a rounding rise undoes the iteration and stops).
pub(crate) fn alternate<S: Sample>(
    data: &FitData<'_, S>,
    sys: &mut WeightSystem,
    t: &mut Vec<T34>,
    sol: &mut WeightSolution,
    free: &[bool],
    cols: &[usize],
    p: &AltParams<'_>,
    ring: Option<&[Vec<u32>]>,
    restrict: Option<&Restrict<'_>>,
    times: &mut PhaseTimes,
    on_iter: &mut dyn FnMut(f64),
) -> Result<Stopped, FitError> {
    let bones = free.len();
    let kn = data.example_count();
    let mut beta = 2.0;
    let mut stop = Stopped { iterations: 0, by: StopReason::Cap, last_improvement: None };
    for _ in 0..p.iterations {
        if let Some(r) = restrict {
            r(sys, &sol.weights);
        }
        let t_old = t.clone();
        PhaseTimes::time(&mut times.transforms, || {
            update_transforms_as(data, &sol.weights, t, bones, free, p.sweeps, p.family)
        });
        // The extrapolated trial transforms depend only on `t_old` and `t`: their right-hand
        // sides share the pass over the examples with those of `t`.
        let mut trial = if p.extrapolate {
            let t_ext = PhaseTimes::time(&mut times.extrapolate, || match p.family {
                HelperTransform::Rigid => extrapolate(&t_old, t, beta, free),
                HelperTransform::Similarity => extrapolate_similarity(&t_old, t, beta, free),
            });
            let mut ext_sys = sys.clone();
            PhaseTimes::time(&mut times.rhs, || {
                sys.update_rhs_pair(&mut ext_sys, data, t, &t_ext, cols)
            });
            Some((t_ext, ext_sys))
        } else {
            PhaseTimes::time(&mut times.rhs, || sys.update_rhs(data, t, cols, false));
            None
        };
        PhaseTimes::time(&mut times.moments, || sys.update_moments(t, kn));
        let new = PhaseTimes::time(&mut times.solve, || {
            sys.solve(data, p.weights, Some(&sol.weights), ring)
        });
        check_finite(&new)?;
        let before = sol.rmse;
        if new.rmse > before {
            // Rounding only: undo and stop.
            *t = t_old;
            sys.update_rhs(data, t, cols, false);
            sys.update_moments(t, kn);
            stop.by = StopReason::NoImprovement;
            break;
        }
        *sol = new;
        if let Some((t_ext, mut ext_sys)) = trial.take() {
            PhaseTimes::time(&mut times.moments, || ext_sys.update_moments(&t_ext, kn));
            let ext = PhaseTimes::time(&mut times.solve, || {
                ext_sys.solve(data, p.weights, Some(&sol.weights), ring)
            });
            if ext.rmse.is_finite() && ext.rmse < sol.rmse {
                *t = t_ext;
                *sol = ext;
                *sys = ext_sys;
                beta = (beta * 2.0).min(64.0);
            } else {
                beta = (beta * 0.5).max(1.5);
            }
        }
        on_iter(sol.rmse);
        stop.iterations += 1;
        let gain = if before > 0.0 { (before - sol.rmse) / before } else { 0.0 };
        stop.last_improvement = Some(gain);
        if before <= 0.0 || gain < p.tolerance {
            stop.by = StopReason::Tolerance;
            break;
        }
    }
    Ok(stop)
}

/// How [`alternate`] stopped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Stopped {
    /// Iterations kept (an undone one is not counted).
    pub iterations: usize,
    pub by: StopReason,
    pub last_improvement: Option<f64>,
}

impl Stopped {
    pub(crate) fn report(&self, helpers: usize, cap: usize) -> StageReport {
        StageReport {
            helpers,
            iterations: self.iterations,
            cap,
            stopped_by: self.by,
            capped: self.by == StopReason::Cap,
            last_improvement: self.last_improvement,
            candidates: Vec::new(),
        }
    }
}

pub(crate) fn check_finite(sol: &WeightSolution) -> Result<(), FitError> {
    if let Some(i) = sol.weights.weights.iter().position(|w| !w.is_finite()) {
        return Err(FitError::Diverged(format!(
            "weights of vertex {}",
            i / sol.weights.influences
        )));
    }
    if !sol.rmse.is_finite() {
        return Err(FitError::Diverged("rmse".into()));
    }
    Ok(())
}

/// `[s R | t]` of the similarity `u -> iso (s u)`; the isometry's own `[R | t]` when `s == 1`.
pub fn scaled34(iso: &Isometry3<f64>, s: f64) -> T34 {
    let mut m = to34(iso);
    if s != 1.0 {
        for r in 0..3 {
            for c in 0..3 {
                m[r * 4 + c] *= s;
            }
        }
    }
    m
}

/// Converts weights over `B` bones to a dense `(I, B)` table (tests, diagnostics).
pub fn dense_weights(w: &SparseWeights, bones: usize) -> Vec<f64> {
    let iv = w.vertex_count();
    let mut out = vec![0.0; iv * bones];
    for i in 0..iv {
        for (b, x) in w.vertex(i) {
            out[i * bones + b as usize] += x;
        }
    }
    out
}
