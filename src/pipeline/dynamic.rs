//! The dynamic (jiggle) controller in the controller stage (Mukai & Kuriyama 2016): targets
//! from the fit, identification ([`fitter::dynamic::identify`]) and its report.
//!
//! # Targets
//! For every frame `t` of every training and validation clip, with pose `theta[t]`:
//! - the *fitted* helper transforms `S'_h[t]`: the fit's own (`fit.json`) where the frame is a
//!   fit example, otherwise (validation clips, and training frames the fit skipped as inverted
//!   or not converged) the fitter's transform step ([`fitter::transforms::update_transforms`]:
//!   weighted Procrustes per helper, Gauss-Seidel over the helpers, [`TARGET_SWEEPS`] sweeps)
//!   on that frame with the fit's weights, primaries locked, starting from the static rig's
//!   prediction: the same fixed point the fit's alternation ends on, so validation targets are
//!   made like training ones. Whole clips are kept: the identification needs consecutive frames.
//! - channels `c_h[t] = helper_channels(L_h, W_p(theta)^-1 S'_h[t] B_h)` (the rig's six channels);
//! - the target `y[t] = [c_h[t] - poly_h(theta[t])]_{h}`, shape `(6H,)`: the residual after the
//!   static controllers of the final rig;
//! - the input `u[t]` from [`rig::DynamicInput::clip_inputs`] (the runtime's own code).
//!
//! One model for all helpers together (`p = 6H`): the flesh's vibration modes are shared by the
//! helpers that sit in it, so one state vector drives every helper (a rank-`n` joint model costs
//! `n^2 + n (m + 6H)` multiply-adds per frame where `H` separate models need `H` times the
//! states for the same modes), and the rank is chosen once on the whole rig's validation error.
use anyhow::{bail, Context};
use fitter::affine::{from34, to34, T34};
use fitter::dynamic::{
    identify_with_metric, Clip, DynamicConfig, DynamicModel, OutputWeight, RankScore,
};
use fitter::{FitData, HelperFit};
use nalgebra::{DMatrix, Isometry3};
use rig::dynamic::ChannelRef;
use rig::runtime::{helper_channels, helper_local, RigWorkspace};
use rig::{Dataset, Rig, Role};
use serde::Serialize;
use std::path::Path;

/// Gauss-Seidel sweeps of the transform step that makes the targets of frames the fit did not
/// fit (from the static prediction; the step is a contraction, 20 sweeps reach its fixed point
/// to rounding on the DragonLeg).
pub const TARGET_SWEEPS: usize = 20;

/// The clips of `role` in `ds`: per clip (ascending clip number) its examples in frame order.
pub fn clips_of(ds: &Dataset, role: Role) -> Vec<(u32, Vec<usize>)> {
    let Some(seq) = &ds.sequence else { return Vec::new() };
    let mut by: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
    for (k, f) in seq.frames.iter().enumerate() {
        if ds.roles[k] == role {
            by.entry(f.clip).or_default().push(k);
        }
    }
    // `Sequence::check` (run by every reader) guarantees frames 0, 1, 2, ... in example order.
    by.into_iter().collect()
}

/// `controller.json`'s `dynamic`: what the identification chose.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DynamicReport {
    /// `"pose_velocity"`, `"velocity"`, `"bone_velocity"` or `"pose_bone_velocity"`.
    pub input: rig::DynamicInput,
    /// `m`, `p` (`6H`).
    pub inputs: usize,
    pub outputs: usize,
    /// The chosen rank `n`.
    pub rank: usize,
    /// Spectral radius of `A` (below `rho_max`).
    pub spectral_radius: f64,
    /// Singular values of the scaled Hankel matrix, largest first.
    pub hankel_singular_values: Vec<f64>,
    /// Normalised validation error per rank `0..=max` (`sum |y - y^|^2 / sum |y|^2`).
    pub scores: Vec<RankScore>,
    /// True when the ranks were scored on the training clips (no validation clip).
    pub validated_on_training: bool,
    /// Training and validation clips and their frames.
    pub train_clips: usize,
    pub train_frames: usize,
    pub validation_clips: usize,
    pub validation_frames: usize,
    /// Frames whose targets were made by the transform step (not fit examples).
    pub frames_solved: usize,
    /// RMS of the target residual `y` over the training frames, per channel `(6H,)`
    /// (metres for `dt`, radians for `w`).
    pub residual_rms: Vec<f64>,
    /// Normalised training error of the chosen model (simulated from rest).
    pub train_error: f64,
}

/// The fitted helper transforms `(len, H)` of `examples`: the fit's where they are fit examples,
/// else the transform step (see the module doc). Returns them and how many were solved.
fn fitted_transforms(
    ds: &Dataset,
    fit: &HelperFit,
    rig: &Rig,
    examples: &[usize],
) -> anyhow::Result<(Vec<Isometry3<f64>>, usize)> {
    let hn = rig.helpers.len();
    let jn = rig.skeleton.joint_count();
    let row: std::collections::HashMap<usize, usize> =
        fit.examples.iter().enumerate().map(|(r, &k)| (k, r)).collect();
    let mut out = vec![Isometry3::identity(); examples.len() * hn];
    let missing: Vec<usize> = examples.iter().copied().filter(|k| !row.contains_key(k)).collect();
    for (e, &k) in examples.iter().enumerate() {
        if let Some(&r) = row.get(&k) {
            out[e * hn..(e + 1) * hn].copy_from_slice(&fit.helper_transforms[r * hn..(r + 1) * hn]);
        }
    }
    if !missing.is_empty() {
        let t = solve_helper_transforms(ds, rig, &fit.rig.weights, &missing, TARGET_SWEEPS)?;
        let solved: std::collections::HashMap<usize, usize> =
            missing.iter().enumerate().map(|(r, &k)| (k, r)).collect();
        for (e, &k) in examples.iter().enumerate() {
            if let Some(&r) = solved.get(&k) {
                for h in 0..hn {
                    out[e * hn + h] = from34(&t[r * (jn + hn) + jn + h]);
                }
            }
        }
    }
    Ok((out, missing.len()))
}

/// The helpers' transforms of `examples` by the fitter's transform step
/// ([`fitter::transforms::update_transforms`]: weighted Procrustes per helper, Gauss-Seidel over
/// the helpers, `sweeps` sweeps) with `weights`, the primaries locked to FK, starting from the
/// static rig's prediction. Returns every bone's matrix, shape `(len, J + H)`.
pub fn solve_helper_transforms(
    ds: &Dataset,
    rig: &Rig,
    weights: &rig::SparseWeights,
    examples: &[usize],
    sweeps: usize,
) -> anyhow::Result<Vec<T34>> {
    let (jn, hn) = (rig.skeleton.joint_count(), rig.helpers.len());
    let data = FitData::with_examples(ds, examples.to_vec())?;
    let mut ws = RigWorkspace::new(rig);
    let mut pred = vec![Isometry3::identity(); hn];
    let mut t: Vec<T34> = Vec::with_capacity(examples.len() * (jn + hn));
    for (kk, &k) in examples.iter().enumerate() {
        rig.evaluate(ds.pose(k), &mut ws, &mut pred)
            .with_context(|| format!("static rig at example {k}"))?;
        t.extend(data.primary_of(kk).iter().map(to34));
        t.extend(pred.iter().map(to34));
    }
    let free: Vec<bool> = (0..jn + hn).map(|b| b >= jn).collect();
    fitter::transforms::update_transforms(&data, weights, &mut t, jn + hn, &free, sweeps);
    Ok(t)
}

/// Refuses a static dataset when the dynamic controller is on, naming
/// `controller.dynamic.enabled` and `dataset`.
pub fn require_clips<'d>(
    ds: &'d Dataset,
    dataset: &Path,
) -> anyhow::Result<&'d rig::dataset::Sequence> {
    match &ds.sequence {
        Some(seq) => Ok(seq),
        None => bail!(
            "controller.dynamic.enabled = true, but the dataset {} is static (no motion clips): \
             generate one with [generator.sampling] mode = \"clips\", or set \
             controller.dynamic.enabled = false",
            dataset.display()
        ),
    }
}

/// `sum |y - y_hat|^2` and `sum |y|^2` of `model` simulated from rest on `clips`.
fn simulation_error(model: &DynamicModel, clips: &[Clip]) -> (f64, f64) {
    let (mut err, mut energy) = (0.0, 0.0);
    for c in clips {
        let yh = model.simulate(&c.u);
        for (a, b) in c.y.iter().zip(&yh) {
            err += (a - b) * (a - b);
            energy += a * a;
        }
    }
    (err, energy)
}

/// The clips `(u, y)` of `clips` (see the module doc), and the frames solved.
fn make_clips(
    ds: &Dataset,
    fit: &HelperFit,
    rig: &Rig,
    clips: &[(u32, Vec<usize>)],
    cfg: &DynamicConfig,
    dt: f64,
) -> anyhow::Result<(Vec<Clip>, usize)> {
    let (hn, dn) = (rig.helpers.len(), rig.skeleton.dof_count());
    let rest = rig.skeleton.rest_world_transforms();
    let rest_local: Vec<Isometry3<f64>> =
        rig.helpers.iter().map(|h| rest[h.parent].inverse() * h.rest).collect();
    let mut out = Vec::with_capacity(clips.len());
    let mut solved = 0;
    let mut world = vec![Isometry3::identity(); rig.skeleton.joint_count()];
    for (clip, examples) in clips {
        let (s, n) = fitted_transforms(ds, fit, rig, examples)
            .with_context(|| format!("targets of clip {clip}"))?;
        solved += n;
        let mut y = Vec::with_capacity(examples.len() * 6 * hn);
        let mut poses = Vec::with_capacity(examples.len() * dn);
        for (e, &k) in examples.iter().enumerate() {
            let pose = ds.pose(k);
            poses.extend_from_slice(pose);
            rig.skeleton.world_transforms(pose, &mut world)?;
            for (h, helper) in rig.helpers.iter().enumerate() {
                let local = world[helper.parent].inverse() * s[e * hn + h] * helper.rest;
                let c = helper_channels(&rest_local[h], &local);
                let p = rig.controllers.get(h).map_or([0.0; 6], |ctrl| ctrl.channels(pose));
                for a in 0..6 {
                    let v = c[a] - p[a];
                    if !v.is_finite() {
                        bail!("clip {clip}, example {k}, helper {h}: target channel {a} is not finite");
                    }
                    y.push(v);
                }
            }
        }
        let w = if cfg.after_stop_weight == 1.0 {
            Vec::new()
        } else {
            crate::evaluate::dynamic::after_stop(ds, examples)
                .into_iter()
                .map(|a| if a { cfg.after_stop_weight } else { 1.0 })
                .collect()
        };
        out.push(Clip { u: cfg.input.clip_inputs(&rig.skeleton, &poses, dt)?, y, w });
    }
    Ok((out, solved))
}

/// The vertex-displacement metric of the helper channels (`[controller.dynamic] output_weight =
/// "vertex"`): `M = J^T J / I`, shape `(6H, 6H)`, with `J` (`(3I, 6H)`) the derivative of the
/// skinned vertices `sum_b w_ib S_b u_i` with respect to the channels `[c_h]_h`, at the bind
/// pose around the static channels `poly_h(0)` (central differences, step 1e-6). `S_h = W_p
/// L_h(c) B_h^-1` with `W_p` rigid, so `M` is the same at any pose up to the change of the
/// linearisation point: `y^T M y` is the mean squared vertex displacement that a channel
/// offset `y` causes.
pub fn vertex_metric(rig: &Rig) -> DMatrix<f64> {
    let (hn, jn) = (rig.helpers.len(), rig.skeleton.joint_count());
    let p = 6 * hn;
    let rest = rig.skeleton.rest_world_transforms();
    let zero = vec![0.0; rig.skeleton.dof_count()];
    let w = &rig.weights;
    let k = w.influences;
    let verts = rig.bind.positions.len();
    let mut m = DMatrix::<f64>::zeros(p, p);
    let eps = 1e-6;
    // Per vertex, the (3, 6H) block of J, accumulated into M.
    let mut jv = DMatrix::<f64>::zeros(3, p);
    let locals: Vec<(Isometry3<f64>, [f64; 6], Isometry3<f64>)> = rig
        .helpers
        .iter()
        .enumerate()
        .map(|(h, helper)| {
            let rest_local = rest[helper.parent].inverse() * helper.rest;
            let c0 = rig.controllers.get(h).map_or([0.0; 6], |c| c.channels(&zero));
            (rest_local, c0, helper.rest.inverse())
        })
        .collect();
    for v in 0..verts {
        jv.fill(0.0);
        let x = rig.bind.positions[v];
        let mut any = false;
        for s in 0..k {
            let (b, wt) = (w.bones[v * k + s] as usize, w.weights[v * k + s]);
            if b < jn || wt == 0.0 {
                continue;
            }
            let h = b - jn;
            let (rest_local, c0, bind_inv) = &locals[h];
            let q = bind_inv * nalgebra::Point3::from(x);
            for a in 0..6 {
                let (mut cp, mut cm) = (*c0, *c0);
                cp[a] += eps;
                cm[a] -= eps;
                let d = (helper_local(rest_local, &cp) * q - helper_local(rest_local, &cm) * q)
                    / (2.0 * eps);
                for r in 0..3 {
                    jv[(r, 6 * h + a)] += wt * d[r];
                }
            }
            any = true;
        }
        if any {
            m.gemm_tr(1.0, &jv, &jv, 1.0);
        }
    }
    m / verts.max(1) as f64
}

/// `[controller.dynamic] per_helper = true`: one model per helper (`p = 6`, its own rank
/// chosen on its validation error, the metric's diagonal block). Returns the total states, the
/// largest spectral radius, every helper's rank scores (concatenated, helper by helper), the
/// normalised training error of all outputs together and the controllers.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
fn per_helper(
    cfg: &DynamicConfig,
    rig: &Rig,
    dataset: &Path,
    dt: f64,
    (train, val): (&[Clip], &[Clip]),
    m: usize,
    metric: Option<&DMatrix<f64>>,
    outputs: Vec<ChannelRef>,
) -> anyhow::Result<(usize, f64, Vec<RankScore>, f64, Vec<rig::DynamicController>)> {
    let p = 6 * rig.helpers.len();
    let slice = |clips: &[Clip], h: usize| -> Vec<Clip> {
        clips
            .iter()
            .map(|c| Clip {
                u: c.u.clone(),
                y: c.y.chunks_exact(p).flat_map(|row| row[6 * h..6 * h + 6].to_vec()).collect(),
                w: c.w.clone(),
            })
            .collect()
    };
    let (mut states, mut radius, mut scores, mut ctrls) = (0, 0.0f64, Vec::new(), Vec::new());
    let (mut err, mut energy) = (0.0, 0.0);
    for h in 0..rig.helpers.len() {
        let (tr, va) = (slice(train, h), slice(val, h));
        let mh = metric.map(|mm| mm.view((6 * h, 6 * h), (6, 6)).into_owned());
        let model = identify_with_metric(&tr, &va, m, 6, cfg, mh.as_ref()).with_context(|| {
            format!("controller.dynamic: identifying helper {h} on {}", dataset.display())
        })?;
        let (e, y2) = simulation_error(&model, &tr);
        (err, energy) = (err + e, energy + y2);
        states += model.rank;
        radius = radius.max(model.spectral_radius);
        scores.extend(model.scores.iter().cloned());
        ctrls.push(model.to_controller(dt, cfg.input, outputs[6 * h..6 * h + 6].to_vec())?);
    }
    Ok((states, radius, scores, err / energy.max(f64::MIN_POSITIVE), ctrls))
}

/// File of the controller stage (beside `rig.json`) holding the dynamic model identified at
/// every rank scored (a JSON array of [`rig::DynamicController`], index = rank), which eval's
/// level-of-detail curve plays.
pub const RANKS_FILE: &str = "dynamic_ranks.json";

/// Identifies the dynamic controller of the static rig `rig` (the controller stage's result on
/// `ds` and `fit`) and adds it to `rig.dynamics`. `dataset` names the dataset in errors. Refuses
/// a static dataset (naming `controller.dynamic.enabled`) and a similarity fit. Also returns
/// the model identified at every rank scored (runtime form, index = rank: [`RANKS_FILE`]).
pub fn add_dynamics(
    cfg: &DynamicConfig,
    ds: &Dataset,
    fit: &HelperFit,
    rig: &mut Rig,
    dataset: &Path,
) -> anyhow::Result<(DynamicReport, Vec<rig::DynamicController>)> {
    let seq = require_clips(ds, dataset)?;
    if rig.helpers.is_empty() {
        bail!("controller.dynamic.enabled = true, but the rig has no helper to drive");
    }
    if !fit.helper_scales.is_empty() {
        bail!(
            "controller.dynamic.enabled = true with a similarity fit (fitter.helper_transform = \
             \"similarity\"): the dynamic controller drives the six rigid channels only"
        );
    }
    cfg.validate()?;
    let dt = 1.0 / seq.fps;
    let train = clips_of(ds, Role::Train);
    let val = clips_of(ds, Role::Validation);
    if train.is_empty() {
        bail!("controller.dynamic: the dataset {} has no training clip", dataset.display());
    }
    let (train_c, s1) = make_clips(ds, fit, rig, &train, cfg, dt)?;
    let (val_c, s2) = make_clips(ds, fit, rig, &val, cfg, dt)?;
    let (m, p) = (cfg.input.width(&rig.skeleton), 6 * rig.helpers.len());
    let metric = match cfg.output_weight {
        OutputWeight::Rms => None,
        OutputWeight::Vertex => Some(vertex_metric(rig)),
    };
    let outputs: Vec<ChannelRef> = (0..rig.helpers.len())
        .flat_map(|h| (0..6).map(move |a| ChannelRef { helper: h as u32, channel: a as u8 }))
        .collect();
    if cfg.per_helper {
        return per_helper(cfg, rig, dataset, dt, (&train_c, &val_c), m, metric.as_ref(), outputs)
            .map(|(model_rank, radius, scores, train_error, ctrls)| {
                rig.dynamics = ctrls;
                let frames = |c: &[(u32, Vec<usize>)]| c.iter().map(|x| x.1.len()).sum::<usize>();
                let report = DynamicReport {
                    input: cfg.input,
                    inputs: m,
                    outputs: p,
                    rank: model_rank,
                    spectral_radius: radius,
                    hankel_singular_values: Vec::new(),
                    scores,
                    validated_on_training: val_c.is_empty(),
                    train_clips: train.len(),
                    train_frames: frames(&train),
                    validation_clips: val.len(),
                    validation_frames: frames(&val),
                    frames_solved: s1 + s2,
                    residual_rms: Vec::new(),
                    train_error,
                };
                (report, Vec::new())
            })
            .and_then(|r| {
                rig.validate().map_err(|e| anyhow::anyhow!("the dynamic rig: {e}"))?;
                Ok(r)
            });
    }
    let model: DynamicModel = identify_with_metric(&train_c, &val_c, m, p, cfg, metric.as_ref())
        .with_context(|| format!("controller.dynamic: identifying on {}", dataset.display()))?;
    let ctrl = model.to_controller(dt, cfg.input, outputs.clone())?;
    let ranks = model
        .ranks
        .iter()
        .map(|r| r.to_controller(dt, cfg.input, outputs.clone()))
        .collect::<Result<Vec<_>, _>>()?;
    rig.dynamics = vec![ctrl];
    rig.validate().map_err(|e| anyhow::anyhow!("the dynamic rig: {e}"))?;
    let frames = |c: &[(u32, Vec<usize>)]| c.iter().map(|x| x.1.len()).sum::<usize>();
    let tf = frames(&train);
    let mut residual_rms = vec![0.0; p];
    for c in &train_c {
        for (i, v) in c.y.iter().enumerate() {
            residual_rms[i % p] += v * v;
        }
    }
    for r in &mut residual_rms {
        *r = (*r / tf.max(1) as f64).sqrt();
    }
    let (err, energy) = simulation_error(&model, &train_c);
    let report = DynamicReport {
        input: cfg.input,
        inputs: m,
        outputs: p,
        rank: model.rank,
        spectral_radius: model.spectral_radius,
        hankel_singular_values: model.hankel_singular_values.clone(),
        scores: model.scores.clone(),
        validated_on_training: model.validated_on_training,
        train_clips: train.len(),
        train_frames: tf,
        validation_clips: val.len(),
        validation_frames: frames(&val),
        frames_solved: s1 + s2,
        residual_rms,
        train_error: err / energy.max(f64::MIN_POSITIVE),
    };
    Ok((report, ranks))
}
