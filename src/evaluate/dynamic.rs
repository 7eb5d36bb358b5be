//! Held-out evaluation on the test clips of a clip dataset (issue #18): `eval.json`'s `dynamic`,
//! `trajectory.csv`, `trajectory.svg` and `rank.svg` (what [`crate::evaluate::eval_to_dir`]
//! adds for a dataset with a sequence).
//!
//! # What is scored
//! Every test clip is played frame by frame from rest (a fresh [`DynamicState`] per clip) and
//! each frame's vertex error `e_ik = |v_ik - v^_ik|` (metres) is taken for
//! - plain LBS on the primaries alone (`lbs`: the eval's LBS baseline, when it is scored),
//! - the static rig ([`Rig::deform`]: the helpers' polynomials alone),
//! - the dynamic rig ([`Rig::step`]: polynomials plus the state-space model, one model step per
//!   frame),
//! - the free helpers (`rmse_free_helpers*`): each frame's helper transforms fitted to that
//!   frame (the fitter's transform step with the rig's weights), the floor of any controller of
//!   these helpers, static or dynamic: how much of the error the helpers can remove at all.
//!
//! RMSE is `sqrt(mean e_ik^2)` over the frames and vertices scored.
//!
//! # After-stop frames
//! Frame `t >= 1` of a clip is an *after-stop frame* when the skeleton holds still,
//! `max_d |theta_d[t] - theta_d[t-1]| <= STILL` ([`STILL`] = 1e-9 rad), and it moved before:
//! some frame `1 <= s < t` had `max_d |theta_d[s] - theta_d[s-1]| > STILL`. These are the frames
//! after a clip's sudden stop, where only the flesh moves (the jiggle): the static rig's
//! error there is the residual motion it cannot represent. The frames of a clip's initial rest
//! (before it first moves) are not after-stop frames.
//!
//! # Level of detail (`rank_curve`)
//! The held-out RMSE of the dynamic rig with its model replaced by the one identified at each
//! rank `r = 0..=max` tried (the controller stage's `dynamic_ranks.json`: each rank
//! re-identified, i.e. ERA truncated to `r`, stabilised, `B` and `D` re-fitted; rank 0 is
//! `y = D u`). Truncating the stored realisation instead (its first `r` states, `B` and `D`
//! kept) was tried and is unusable: on the DragonLeg every truncation below the full rank was
//! 4 to 6 times *worse* than the static rig, because the re-fitted `B` and `D` of the full
//! model rely on every state.
//!
//! # Jiggle in the data (`jiggle_after_stop`)
//! The RMS over the after-stop frames and the vertices of `|v_ik - v_i,last|`, the simulated
//! vertex's distance from where it is at its clip's last frame (where the flesh has settled,
//! given the hold of at least 0.5 s): the motion after the stops that no static rig can follow,
//! and so the most the dynamic part can remove from the static rig's after-stop error.
//!
//! # Trajectory
//! The vertex with the largest after-stop squared error summed over the test clips under the
//! static rig (the largest overall when no frame is after a stop) and the test clip where that
//! vertex's after-stop error is largest: its position per frame in the simulation, the static
//! rig and the dynamic rig (`trajectory.csv`, metres), plotted in `trajectory.svg` (the
//! coordinate of largest simulated range, as the displacement from the bind position in mm).
use crate::pipeline::dynamic::clips_of;
use anyhow::Context;
use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;
use rig::runtime::{skin, BoneMatrix, RigWorkspace};
use rig::DynamicController;
use rig::{Dataset, DynamicState, Rig, Role};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Largest DOF change (radians) between two frames for the skeleton to count as still.
pub const STILL: f64 = 1e-9;

/// One rank of the level-of-detail curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RankRmse {
    /// `r`, states kept.
    pub rank: usize,
    /// Held-out RMSE over every test-clip frame, and over the after-stop frames (metres).
    pub rmse: f64,
    pub rmse_after_stop: Option<f64>,
}

/// `eval.json`'s `dynamic` (metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DynamicEval {
    /// Test clips and their frames; after-stop frames among them (see the module doc).
    pub clips: usize,
    pub frames: usize,
    pub after_stop_frames: usize,
    /// States of the rig's dynamic controllers (0: a static rig, then dynamic = static).
    pub states: usize,
    /// RMSE over every test-clip frame: LBS (primaries only; null without the LBS baseline), the
    /// static rig, the dynamic rig.
    pub rmse_lbs: Option<f64>,
    pub rmse_static: f64,
    pub rmse_dynamic: f64,
    /// The same over the after-stop frames (null when there is none).
    pub rmse_lbs_after_stop: Option<f64>,
    pub rmse_static_after_stop: Option<f64>,
    pub rmse_dynamic_after_stop: Option<f64>,
    /// The floor of any controller of the rig's helpers and weights: the helpers' free
    /// transforms fitted to each test frame (see `free_helper_errors`), overall and after the
    /// stops (null for a rig without helpers).
    pub rmse_free_helpers: Option<f64>,
    pub rmse_free_helpers_after_stop: Option<f64>,
    /// `rmse_dynamic / rmse_static`, overall and after the stops.
    pub ratio: f64,
    pub ratio_after_stop: Option<f64>,
    /// The level-of-detail curve: the model identified at each rank tried (empty without the
    /// controller stage's `dynamic_ranks.json`).
    pub rank_curve: Vec<RankRmse>,
    /// RMS distance of the simulated vertices from their clip's last frame over the after-stop
    /// frames: the jiggle in the data (null when there is no after-stop frame).
    pub jiggle_after_stop: Option<f64>,
    /// The trajectory's vertex and clip (`trajectory.csv`, `trajectory.svg`).
    pub trajectory_vertex: usize,
    pub trajectory_clip: u32,
}

/// How a clip is played.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    Static,
    Dynamic,
}

/// Plays `examples` (one clip, in frame order) through `rig`, calling `f(frame, positions)`.
fn play(
    rig: &Rig,
    ds: &Dataset,
    examples: &[usize],
    mode: Mode,
    dt: f64,
    mut f: impl FnMut(usize, &[Vector3<f64>]),
) -> anyhow::Result<()> {
    let iv = ds.vertex_count();
    let mut ws = RigWorkspace::new(rig);
    let mut pos = vec![Vector3::zeros(); iv];
    let mut state = DynamicState::new(rig);
    let (jn, hn) = (rig.skeleton.joint_count(), rig.helpers.len());
    let mut helpers = vec![Isometry3::identity(); hn];
    let mut bones = vec![BoneMatrix::default(); jn + hn];
    for (t, &k) in examples.iter().enumerate() {
        let pose = ds.pose(k);
        match mode {
            Mode::Static => rig.deform(pose, &mut ws, &mut pos),
            Mode::Dynamic => rig.step(pose, dt, &mut state, &mut ws, &mut helpers).map(|()| {
                let (world, rest_inv) = (ws.world_transforms(), ws.primary_rest_inv());
                for b in 0..jn {
                    bones[b] = BoneMatrix::from_isometry(&(world[b] * rest_inv[b]));
                }
                for h in 0..hn {
                    bones[jn + h] = BoneMatrix::from_isometry(&helpers[h]);
                }
                skin(&rig.bind.positions, &rig.weights, &bones, &mut pos);
            }),
        }
        .with_context(|| format!("example {k}"))?;
        f(t, &pos);
    }
    Ok(())
}

/// Per-vertex errors of every frame of every clip, shape `(sum T, I)` in clip order; clips run in
/// parallel, results in order.
fn clip_errors(
    rig: &Rig,
    ds: &Dataset,
    clips: &[(u32, Vec<usize>)],
    mode: Mode,
    dt: f64,
) -> anyhow::Result<Vec<f64>> {
    let iv = ds.vertex_count();
    let parts: Vec<Vec<f64>> = clips
        .par_iter()
        .map(|(c, ex)| {
            let mut e = vec![0.0; ex.len() * iv];
            play(rig, ds, ex, mode, dt, |t, pos| {
                for (i, p) in pos.iter().enumerate() {
                    e[t * iv + i] = (ds.position(ex[t], i) - p).norm();
                }
            })
            .with_context(|| format!("test clip {c}"))?;
            Ok::<_, anyhow::Error>(e)
        })
        .collect::<anyhow::Result<_>>()?;
    let out: Vec<f64> = parts.concat();
    if let Some(p) = out.iter().position(|e| !e.is_finite()) {
        anyhow::bail!("test clip frames: vertex {} has a non-finite error", p % iv.max(1));
    }
    Ok(out)
}

/// Per-vertex errors `(sum T, I)` of the rig's skin with the *free* helper transforms of every
/// frame of `clips`: the fitter's transform step ([`fitter::transforms::update_transforms`],
/// primaries locked, the rig's weights, `sweeps` Gauss-Seidel sweeps from the static
/// prediction), i.e. the best each frame's helpers can do with these weights: the floor of any
/// controller of them, static or dynamic.
fn free_helper_errors(
    rig: &Rig,
    ds: &Dataset,
    clips: &[(u32, Vec<usize>)],
    sweeps: usize,
) -> anyhow::Result<Vec<f64>> {
    use fitter::affine::from34;
    let examples: Vec<usize> = clips.iter().flat_map(|c| c.1.iter().copied()).collect();
    let (jn, hn, iv) = (rig.skeleton.joint_count(), rig.helpers.len(), ds.vertex_count());
    let t = crate::pipeline::dynamic::solve_helper_transforms(
        ds,
        rig,
        &rig.weights,
        &examples,
        sweeps,
    )?;
    let mut out = vec![0.0; examples.len() * iv];
    let mut bones = vec![BoneMatrix::default(); jn + hn];
    let mut pos = vec![Vector3::zeros(); iv];
    for (kk, &k) in examples.iter().enumerate() {
        for (b, m) in bones.iter_mut().enumerate() {
            *m = BoneMatrix::from_isometry(&from34(&t[kk * (jn + hn) + b]));
        }
        skin(&rig.bind.positions, &rig.weights, &bones, &mut pos);
        for (i, p) in pos.iter().enumerate() {
            out[kk * iv + i] = (ds.position(k, i) - p).norm();
        }
    }
    Ok(out)
}

/// After-stop flags of one clip's frames (see the module doc).
pub fn after_stop(ds: &Dataset, examples: &[usize]) -> Vec<bool> {
    let mut moved = false;
    let mut out = vec![false; examples.len()];
    for t in 1..examples.len() {
        let (a, b) = (ds.pose(examples[t - 1]), ds.pose(examples[t]));
        let change = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        if change > STILL {
            moved = true;
        } else if moved {
            out[t] = true;
        }
    }
    out
}

/// RMSE of the rows of `errors` (`(F, I)`) with `pick[f]`, `None` when none is picked.
fn rmse_of(errors: &[f64], iv: usize, pick: &[bool]) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for (row, &p) in errors.chunks(iv.max(1)).zip(pick) {
        if p {
            s += row.iter().map(|e| e * e).sum::<f64>();
            n += row.len();
        }
    }
    (n > 0).then(|| (s / n as f64).sqrt())
}

/// Scores the test clips of `ds` (see the module doc) and writes `trajectory.csv`,
/// `trajectory.svg` and `rank.svg` into `dir`. `None` for a static dataset or one without test
/// clips.
pub fn dynamic_eval(
    rig: &Rig,
    lbs: Option<&Rig>,
    ds: &Dataset,
    ranks: Option<&[DynamicController]>,
    dir: &Path,
) -> anyhow::Result<Option<DynamicEval>> {
    let Some(seq) = &ds.sequence else { return Ok(None) };
    let clips = clips_of(ds, Role::Test);
    if clips.is_empty() {
        return Ok(None);
    }
    let dt = 1.0 / seq.fps;
    let iv = ds.vertex_count();
    let stop: Vec<bool> = clips.iter().flat_map(|(_, ex)| after_stop(ds, ex)).collect();
    let all = vec![true; stop.len()];
    let e_static = clip_errors(rig, ds, &clips, Mode::Static, dt)?;
    let e_dyn = clip_errors(rig, ds, &clips, Mode::Dynamic, dt)?;
    let e_lbs = match lbs {
        Some(l) => Some(clip_errors(l, ds, &clips, Mode::Static, dt)?),
        None => None,
    };
    let e_free = if rig.helpers.is_empty() {
        None
    } else {
        Some(free_helper_errors(rig, ds, &clips, crate::pipeline::dynamic::TARGET_SWEEPS)?)
    };
    let states: usize = rig.dynamics.iter().map(|g| g.states).sum();
    let mut rank_curve = Vec::new();
    let mut at = rig.clone();
    for (r, g) in ranks.unwrap_or(&[]).iter().enumerate() {
        at.dynamics = vec![g.clone()];
        at.validate().map_err(|e| anyhow::anyhow!("the dynamic model of rank {r}: {e}"))?;
        let e = clip_errors(&at, ds, &clips, Mode::Dynamic, dt)?;
        rank_curve.push(RankRmse {
            rank: g.states,
            rmse: rmse_of(&e, iv, &all).unwrap_or(0.0),
            rmse_after_stop: rmse_of(&e, iv, &stop),
        });
    }
    // The simulated motion after the stops (distance from each clip's last frame).
    let (mut jig, mut jn) = (0.0, 0usize);
    let mut row0 = 0;
    for (_, ex) in &clips {
        let last = *ex.last().expect("a clip has frames");
        for (t, &k) in ex.iter().enumerate() {
            if stop[row0 + t] {
                for i in 0..iv {
                    jig += (ds.position(k, i) - ds.position(last, i)).norm_squared();
                }
                jn += iv;
            }
        }
        row0 += ex.len();
    }
    // The trajectory's vertex and clip.
    let any_stop = stop.iter().any(|&s| s);
    let pick = if any_stop { &stop } else { &all };
    let mut per_vertex = vec![0.0; iv];
    for (row, &p) in e_static.chunks(iv.max(1)).zip(pick) {
        if p {
            for (a, e) in per_vertex.iter_mut().zip(row) {
                *a += e * e;
            }
        }
    }
    let vertex = (0..iv).fold(0, |b, i| if per_vertex[i] > per_vertex[b] { i } else { b });
    let (mut best_clip, mut best, mut row0) = (0, -1.0, 0);
    for (c, (_, ex)) in clips.iter().enumerate() {
        let s: f64 = (0..ex.len())
            .filter(|&t| pick[row0 + t])
            .map(|t| e_static[(row0 + t) * iv + vertex].powi(2))
            .sum();
        if s > best {
            (best, best_clip) = (s, c);
        }
        row0 += ex.len();
    }
    let (clip_id, ex) = &clips[best_clip];
    write_trajectory(rig, ds, ex, *clip_id, vertex, dt, dir)?;
    let rs = |e: &[f64], p: &[bool]| rmse_of(e, iv, p);
    let rmse_static = rs(&e_static, &all).unwrap_or(0.0);
    let rmse_dynamic = rs(&e_dyn, &all).unwrap_or(0.0);
    let (st_stop, dy_stop) = (rs(&e_static, &stop), rs(&e_dyn, &stop));
    let out = DynamicEval {
        clips: clips.len(),
        frames: stop.len(),
        after_stop_frames: stop.iter().filter(|&&s| s).count(),
        states,
        rmse_lbs: e_lbs.as_deref().and_then(|e| rs(e, &all)),
        rmse_static,
        rmse_dynamic,
        rmse_lbs_after_stop: e_lbs.as_deref().and_then(|e| rs(e, &stop)),
        rmse_static_after_stop: st_stop,
        rmse_dynamic_after_stop: dy_stop,
        rmse_free_helpers: e_free.as_deref().and_then(|e| rs(e, &all)),
        rmse_free_helpers_after_stop: e_free.as_deref().and_then(|e| rs(e, &stop)),
        ratio: rmse_dynamic / rmse_static.max(f64::MIN_POSITIVE),
        ratio_after_stop: match (st_stop, dy_stop) {
            (Some(s), Some(d)) => Some(d / s.max(f64::MIN_POSITIVE)),
            _ => None,
        },
        rank_curve,
        jiggle_after_stop: (jn > 0).then(|| (jig / jn as f64).sqrt()),
        trajectory_vertex: vertex,
        trajectory_clip: *clip_id,
    };
    write_rank_plot(&out, &dir.join("rank.svg"))?;
    Ok(Some(out))
}

/// `trajectory.csv` and `trajectory.svg` of `vertex` over the clip `examples`.
fn write_trajectory(
    rig: &Rig,
    ds: &Dataset,
    examples: &[usize],
    clip: u32,
    vertex: usize,
    dt: f64,
    dir: &Path,
) -> anyhow::Result<()> {
    let n = examples.len();
    let mut st = vec![Vector3::zeros(); n];
    let mut dy = vec![Vector3::zeros(); n];
    play(rig, ds, examples, Mode::Static, dt, |t, p| st[t] = p[vertex])?;
    play(rig, ds, examples, Mode::Dynamic, dt, |t, p| dy[t] = p[vertex])?;
    let sim: Vec<Vector3<f64>> = examples.iter().map(|&k| ds.position(k, vertex)).collect();
    let stop = after_stop(ds, examples);
    let mut csv = String::from(
        "frame,time_s,after_stop,sim_x,sim_y,sim_z,static_x,static_y,static_z,dynamic_x,dynamic_y,dynamic_z\n",
    );
    for t in 0..n {
        csv += &format!("{t},{},{}", t as f64 * dt, stop[t] as u8);
        for v in [&sim[t], &st[t], &dy[t]] {
            csv += &format!(",{},{},{}", v.x, v.y, v.z);
        }
        csv.push('\n');
    }
    rig::io::atomic::write_atomic(&dir.join("trajectory.csv"), csv.as_bytes())?;
    // The coordinate with the largest simulated range, relative to the bind position, in mm.
    let range = |a: usize| {
        let (lo, hi) = sim
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(v[a]), h.max(v[a])));
        hi - lo
    };
    let axis = (0..3).fold(0, |b, a| if range(a) > range(b) { a } else { b });
    let bind = rig.bind.positions[vertex][axis];
    let pts = |v: &[Vector3<f64>]| -> Vec<(f64, f64)> {
        v.iter().enumerate().map(|(t, p)| (t as f64 * dt, (p[axis] - bind) * 1e3)).collect()
    };
    let first_stop = stop.iter().position(|&s| s);
    let name = ["x", "y", "z"][axis];
    crate::pipeline::study::line_chart_svg(
        &dir.join("trajectory.svg"),
        &format!(
            "Vertex {vertex}, test clip {clip}{}",
            first_stop
                .map_or(String::new(), |f| format!(" (held still from {:.2} s)", f as f64 * dt))
        ),
        "time (s)",
        &format!("{name} - bind {name} (mm)"),
        &[
            ("simulation".into(), pts(&sim), false),
            ("static rig".into(), pts(&st), true),
            ("dynamic rig".into(), pts(&dy), false),
        ],
        first_stop.map(|f| f as f64 * dt),
    )
}

/// `rank.svg`: held-out RMSE (mm) against the rank kept, all frames and after-stop frames, with
/// the static rig's as flat lines.
fn write_rank_plot(ev: &DynamicEval, path: &Path) -> anyhow::Result<()> {
    if ev.rank_curve.is_empty() {
        return Ok(());
    }
    let ranks: Vec<f64> = ev.rank_curve.iter().map(|r| r.rank as f64).collect();
    let flat = |v: f64| ranks.iter().map(|&r| (r, v * 1e3)).collect::<Vec<_>>();
    let mut series = vec![
        (
            "dynamic, all frames".to_string(),
            ev.rank_curve.iter().map(|r| (r.rank as f64, r.rmse * 1e3)).collect(),
            false,
        ),
        ("static, all frames".to_string(), flat(ev.rmse_static), true),
    ];
    if let Some(s) = ev.rmse_static_after_stop {
        series.push((
            "dynamic, after stops".to_string(),
            ev.rank_curve
                .iter()
                .map(|r| (r.rank as f64, r.rmse_after_stop.unwrap_or(0.0) * 1e3))
                .collect(),
            false,
        ));
        series.push(("static, after stops".to_string(), flat(s), true));
    }
    crate::pipeline::study::line_chart_svg(
        path,
        &format!("Held-out RMSE vs rank kept ({} test clips)", ev.clips),
        "rank (states kept)",
        "held-out RMSE (mm)",
        &series,
        None,
    )
}
