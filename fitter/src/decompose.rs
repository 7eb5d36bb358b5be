//! Plain skinning decomposition: no skeleton, all `B` bones free (SSDR / Dem Bones' job).
//!
//! Initialisation by rigid k-means on the vertex trajectories, which needs no triangles and
//! treats disconnected shells like any other vertices: `B` seeds by farthest-point sampling in
//! trajectory space (distance `sum_k |v_ik - v_jk|^2` over up to 64 evenly spaced frames), each
//! vertex assigned to the nearest seed; then rounds of (Kabsch fit of every cluster per frame,
//! reassignment of every vertex to the bone whose transforms reproduce its trajectory best). A
//! cluster that empties (or falls under 3 vertices) is re-seeded at the worst-fit vertex, so
//! the bone count never collapses. (Assignment uses the same frame subset as the seeding.) Then block coordinate descent as in [`crate::ssdr`] with
//! every bone free.
pub use crate::ssdr::dense_weights;

use crate::affine::{apply, from34, T34};
use crate::config::DecomposeConfig;
use crate::data::{FitData, Sample};
use crate::kabsch::rigid_from_moments;
use crate::report::{measure34, FitReport, IterationReport, PhaseTimes};
use crate::ssdr::{alternate, check_common, check_finite, AltParams};
use crate::weights::{WeightSystem, VERTEX_CHUNK};
use crate::FitError;
use nalgebra::{Isometry3, Translation3, Vector3};
use rayon::prelude::*;
use rig::SparseWeights;
use std::time::Instant;

/// The result of [`decompose`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct Decomposition {
    /// Weights over the `B` bones.
    pub weights: SparseWeights,
    /// Rest-to-frame transforms `S_jk`, shape `(K, B)`.
    pub transforms: Vec<Isometry3<f64>>,
    /// Rest (bind) world transform of each bone: its cluster's rest centroid, no rotation,
    /// shape `(B,)`. The bone's world transform in frame `k` is `S_jk * rest_bones[j]`.
    pub rest_bones: Vec<Isometry3<f64>>,
    /// Summary and history.
    pub report: FitReport,
}

const IDENTITY: T34 = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];

/// Decomposes the fit examples of `data` (absolute positions or offsets, no skeleton needed)
/// into `cfg.bones` free bones.
///
/// The SSDR model of Le & Deng 2012 (Mukai 2015, slide "Extension of SSDR Model", the first
/// objective: every bone free and rigid, weights non-negative, summing to one, sparse).
pub fn decompose<S: Sample>(
    data: &FitData<'_, S>,
    cfg: &DecomposeConfig,
    progress: &mut dyn FnMut(&IterationReport),
) -> Result<Decomposition, FitError> {
    let start = Instant::now();
    cfg.validate()?;
    check_common(data, cfg.weights.influences)?;
    let iv = data.vertex_count();
    let b = cfg.bones;
    if b > iv {
        return Err(FitError::TooManyBones { bones: b, vertices: iv });
    }
    let kn = data.example_count();
    let u = &data.bind.positions;

    // 1. Seeds by farthest-point sampling on trajectories.
    let step = kn.div_ceil(64).max(1);
    let frames: Vec<usize> = (0..kn).step_by(step).collect();
    let traj_d2 = |i: usize, j: usize| -> f64 {
        frames.iter().map(|&k| (data.position(k, i) - data.position(k, j)).norm_squared()).sum()
    };
    // First seed: the vertex farthest from the mean trajectory.
    let mean: Vec<Vector3<f64>> = frames
        .iter()
        .map(|&k| (0..iv).map(|i| data.position(k, i)).sum::<Vector3<f64>>() / iv as f64)
        .collect();
    let mut first = 0;
    let mut far = -1.0;
    for i in 0..iv {
        let d: f64 =
            frames.iter().zip(&mean).map(|(&k, m)| (data.position(k, i) - m).norm_squared()).sum();
        if d > far {
            far = d;
            first = i;
        }
    }
    let mut seeds = vec![first];
    let mut dmin: Vec<f64> = (0..iv).into_par_iter().map(|i| traj_d2(i, first)).collect();
    let mut label = vec![0u32; iv];
    while seeds.len() < b {
        let mut next = 0;
        let mut best = -1.0;
        for (i, &d) in dmin.iter().enumerate() {
            if d > best {
                best = d;
                next = i;
            }
        }
        let c = seeds.len() as u32;
        seeds.push(next);
        let dn: Vec<f64> = (0..iv).into_par_iter().map(|i| traj_d2(i, next)).collect();
        for i in 0..iv {
            if dn[i] < dmin[i] {
                dmin[i] = dn[i];
                label[i] = c;
            }
        }
    }

    // 2. Rigid k-means.
    let mut t = vec![IDENTITY; kn * b];
    let mut vertex_err = vec![0.0; iv];
    for round in 0..cfg.init_iterations.max(1) {
        fit_clusters(data, &label, b, &mut t);
        // Reassign.
        let assigned: Vec<(u32, f64)> = (0..iv)
            .into_par_iter()
            .with_min_len(VERTEX_CHUNK)
            .map(|i| {
                let mut best = (label[i], f64::INFINITY);
                for j in 0..b {
                    let mut e = 0.0;
                    for &k in &frames {
                        e += (apply(&t[k * b + j], &u[i]) - data.position(k, i)).norm_squared();
                        if e >= best.1 {
                            break;
                        }
                    }
                    if e < best.1 {
                        best = (j as u32, e);
                    }
                }
                best
            })
            .collect();
        for (i, &(l, e)) in assigned.iter().enumerate() {
            label[i] = l;
            vertex_err[i] = e;
        }
        // Re-seed clusters with fewer than 3 vertices at the worst-fit vertices.
        let mut counts = vec![0usize; b];
        for &l in &label {
            counts[l as usize] += 1;
        }
        for j in 0..b {
            if counts[j] >= 3.min(iv / b.max(1)).max(1) {
                continue;
            }
            let mut worst = usize::MAX;
            let mut we = -1.0;
            for i in 0..iv {
                if counts[label[i] as usize] > 3 && vertex_err[i] > we {
                    we = vertex_err[i];
                    worst = i;
                }
            }
            if worst == usize::MAX {
                continue;
            }
            counts[label[worst] as usize] -= 1;
            label[worst] = j as u32;
            counts[j] += 1;
            vertex_err[worst] = 0.0;
        }
        let _ = round;
    }
    fit_clusters(data, &label, b, &mut t);

    // 3. Alternation with every bone free.
    let mut phases = PhaseTimes::default();
    let mut sys = WeightSystem::new(iv, b);
    let cols: Vec<usize> = (0..b).collect();
    sys.update_rhs(data, &t, &cols, true);
    sys.update_moments(&t, kn);
    let ring = if cfg.weights.smoothness > 0.0 { Some(data.bind.one_ring()) } else { None };
    // Start from the hard assignment, so the first solve is never worse than the clustering.
    let hard = SparseWeights {
        influences: cfg.weights.influences,
        bones: (0..iv)
            .flat_map(|i| {
                std::iter::once(label[i]).chain(std::iter::repeat_n(0, cfg.weights.influences - 1))
            })
            .collect(),
        weights: (0..iv)
            .flat_map(|_| {
                std::iter::once(1.0).chain(std::iter::repeat_n(0.0, cfg.weights.influences - 1))
            })
            .collect(),
    };
    let mut sol = sys.solve(data, &cfg.weights, Some(&hard), ring.as_deref());
    check_finite(&sol)?;
    let mut history = Vec::new();
    let mut push = |history: &mut Vec<IterationReport>, stage: &str, rmse: f64| {
        let r = IterationReport {
            iteration: history.len() + 1,
            helpers: 0,
            stage: stage.into(),
            rmse,
            seconds: start.elapsed().as_secs_f64(),
        };
        progress(&r);
        history.push(r);
    };
    push(&mut history, "weights", sol.rmse);
    let free = vec![true; b];
    let params = AltParams {
        iterations: cfg.iterations,
        tolerance: cfg.tolerance,
        sweeps: cfg.transform_sweeps,
        extrapolate: cfg.extrapolate,
        weights: &cfg.weights,
        family: crate::config::HelperTransform::Rigid,
    };
    let stopped = alternate(
        data,
        &mut sys,
        &mut t,
        &mut sol,
        &free,
        &cols,
        &params,
        ring.as_deref(),
        None,
        &mut phases,
        &mut |rmse| push(&mut history, "update", rmse),
    )?;
    let stages = vec![stopped.report(0, cfg.iterations)];

    let exact = measure34(data, &t, b, &sol.weights);
    // Rest bones at the centroid of the vertices each bone carries most.
    let mut sum = vec![Vector3::zeros(); b];
    let mut mass = vec![0.0; b];
    for i in 0..iv {
        for (j, w) in sol.weights.vertex(i) {
            sum[j as usize] += u[i] * w;
            mass[j as usize] += w;
        }
    }
    let rest_bones = (0..b)
        .map(|j| {
            Isometry3::from_parts(
                Translation3::from(if mass[j] > 0.0 { sum[j] / mass[j] } else { Vector3::zeros() }),
                Default::default(),
            )
        })
        .collect();
    let report = FitReport {
        rmse: exact.rmse,
        max_error: exact.max_error,
        iterations: history.len(),
        seconds: start.elapsed().as_secs_f64(),
        bones: b,
        helpers: 0,
        influences: cfg.weights.influences,
        examples: kn,
        vertices: iv,
        height: data.height(),
        history,
        stages,
        similarity: None,
        phases,
    };
    Ok(Decomposition {
        weights: sol.weights,
        transforms: t.iter().map(from34).collect(),
        rest_bones,
        report,
    })
}

/// Kabsch fit of every cluster in every frame; a cluster without vertices keeps its transforms.
fn fit_clusters<S: Sample>(data: &FitData<'_, S>, label: &[u32], b: usize, t: &mut [T34]) {
    let u = &data.bind.positions;
    let mut m = vec![[0.0; 16]; b];
    for (i, &l) in label.iter().enumerate() {
        let ut = [u[i].x, u[i].y, u[i].z, 1.0];
        for p in 0..4 {
            for q in 0..4 {
                m[l as usize][p * 4 + q] += ut[p] * ut[q];
            }
        }
    }
    t.par_chunks_mut(b).enumerate().for_each_init(
        || vec![[0.0f64; 12]; b],
        |a, (k, row)| {
            for x in a.iter_mut() {
                *x = [0.0; 12];
            }
            for (i, &l) in label.iter().enumerate() {
                let v = data.position(k, i);
                let ut = [u[i].x, u[i].y, u[i].z, 1.0];
                let o = &mut a[l as usize];
                for r in 0..3 {
                    for q in 0..4 {
                        o[r * 4 + q] += v[r] * ut[q];
                    }
                }
            }
            for j in 0..b {
                if let Some(s) = rigid_from_moments(&a[j], &m[j]) {
                    row[j] = s;
                }
            }
        },
    );
}
