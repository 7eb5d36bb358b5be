//! `helperbones dataset`: a dataset folder from a user's own examples (a studio's muscle
//! simulation, sculpted correctives, captured shapes) instead of the generator: the bind mesh
//! and skeleton of a skinned glTF, one pose per example (`poses.csv`, DOFs named
//! `joint.rotateX|Y|Z` in radians) and one shape per example (a point cache: PC2, MDD or NPY).
//!
//! The rules ([`assemble`], no I/O):
//! - the DOFs are the `poses.csv` header's columns, in that order; each names a joint of the
//!   glTF's skin and a rotation channel, once; a DOF's limits are the smallest and largest
//!   value of its column (joints and channels not named stay at bind);
//! - the cache has one frame per `poses.csv` row (frame `k` is example `k`) and one point per
//!   bind vertex, in the glTF's vertex order; every position is finite;
//! - `up = Z` turns a Z-up cache (Blender's MDD export: world space, Z up) into glTF's Y up:
//!   `(x, y, z) -> (x, z, -y)`; `up = Y` takes the positions as stored;
//! - roles: the ones given (`--roles FILE`, or a `role` column of `poses.csv`), one per
//!   example, at least one `train`; else `test_fraction` and `validation_fraction` of the
//!   examples (rounded) are drawn in one seeded order (ChaCha8), the rest train, as the
//!   generator splits its poses;
//! - every example is marked converged (the data is the user's), `dataset.json`'s provenance
//!   records the three inputs and the options.
use rig::io::gltf::skinned::SkinnedMesh;
use rig::skeleton::{Channel, Dof};
use rig::{Dataset, ExampleStatus, Provenance, Role};

/// The cache's up axis.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
pub enum Up {
    /// Y up, as glTF: positions taken as stored.
    Y,
    /// Z up (Blender's world space, its MDD export): `(x, y, z) -> (x, z, -y)`.
    Z,
}

/// Options of [`assemble`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AssembleConfig {
    /// The cache's up axis. Default: `Y`.
    pub up: Up,
    /// Fraction of the examples that become validation examples. Default: 0.1.
    pub validation_fraction: f64,
    /// Fraction of the examples that become test examples. Default: 0.1.
    pub test_fraction: f64,
    /// Seed of the split. Default: 1.
    pub seed: u64,
}

impl Default for AssembleConfig {
    fn default() -> Self {
        AssembleConfig { up: Up::Y, validation_fraction: 0.1, test_fraction: 0.1, seed: 1 }
    }
}

/// Why the inputs do not make a dataset. `what` names the input (`poses`, `shapes`, `bind`).
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum AssembleError {
    /// A `poses.csv` column that is not `joint.rotateX|Y|Z` of the skin.
    #[error("poses: column {column} {name:?}: {reason}")]
    Dof { column: usize, name: String, reason: String },
    /// Counts that do not match.
    #[error("{what}: {reason}")]
    Count { what: &'static str, reason: String },
    /// A position that is not finite.
    #[error("shapes: frame {frame}, point {point}: the position is not finite")]
    NotFinite { frame: usize, point: usize },
    /// Bad options.
    #[error("{field}: {reason}")]
    Config { field: &'static str, reason: String },
    /// The assembled dataset is not valid.
    #[error("dataset: {0}")]
    Model(#[from] rig::ModelError),
}

/// The examples' shapes: `frames x points x 3` positions (C order, the cache's axes).
pub struct Shapes<'a> {
    /// Number of frames.
    pub frames: usize,
    /// Points per frame.
    pub points: usize,
    /// The positions.
    pub positions: &'a [f32],
}

/// The dataset of `bind` (the skinned glTF as read), `names`/`poses` (`poses.csv`: header and
/// values, shape `(K, D)`) and `shapes` (see the module doc for the rules). `provenance` is
/// what `dataset.json` records of the inputs.
pub fn assemble(
    bind: &SkinnedMesh,
    names: &[String],
    poses: &[f64],
    shapes: &Shapes,
    cfg: &AssembleConfig,
    given_roles: Option<Vec<Role>>,
    provenance: serde_json::Value,
) -> Result<Dataset, AssembleError> {
    let fractions = cfg.validation_fraction + cfg.test_fraction;
    for (field, f) in
        [("validation_fraction", cfg.validation_fraction), ("test_fraction", cfg.test_fraction)]
    {
        if !(0.0..=1.0).contains(&f) {
            return Err(AssembleError::Config { field, reason: format!("{f} is not in 0..1") });
        }
    }
    if !(fractions < 1.0) {
        return Err(AssembleError::Config {
            field: "validation_fraction",
            reason: format!("with test_fraction it is {fractions}: no training examples are left"),
        });
    }
    // The DOFs from the header.
    let mut skeleton = bind.skeleton.clone();
    skeleton.dofs.clear();
    let d_count = names.len();
    let k_count = poses.len().checked_div(d_count).unwrap_or(0);
    if d_count == 0 {
        return Err(AssembleError::Count {
            what: "poses",
            reason: "the header names no DOF (expected columns like knee.rotateX)".into(),
        });
    }
    for (c, name) in names.iter().enumerate() {
        let bad = |reason: String| AssembleError::Dof { column: c, name: name.clone(), reason };
        let (joint, channel) = name
            .rsplit_once('.')
            .ok_or_else(|| bad("expected joint.rotateX, joint.rotateY or joint.rotateZ".into()))?;
        let channel = Channel::parse(channel)
            .ok_or_else(|| bad(format!("{channel:?} is not rotateX, rotateY or rotateZ")))?;
        let j = skeleton.joint_index(joint).ok_or_else(|| {
            let joints: Vec<&str> = skeleton.joints.iter().map(|j| j.name.as_str()).collect();
            bad(format!("no joint {joint:?} in the skin (joints: {})", joints.join(", ")))
        })?;
        if skeleton.dofs.iter().any(|d| d.joint == j && d.channel == channel) {
            return Err(bad("named twice".into()));
        }
        let column = (0..k_count).map(|k| poses[k * d_count + c]);
        let lower = column.clone().fold(f64::INFINITY, f64::min);
        let upper = column.fold(f64::NEG_INFINITY, f64::max);
        skeleton.dofs.push(Dof { joint: j, channel, lower, upper });
    }
    // Counts.
    let i_count = bind.mesh.vertex_count();
    if shapes.frames != k_count {
        return Err(AssembleError::Count {
            what: "shapes",
            reason: format!(
                "{} frames, the poses have {k_count} rows (frame k is example k)",
                shapes.frames
            ),
        });
    }
    if shapes.points != i_count {
        return Err(AssembleError::Count {
            what: "shapes",
            reason: format!(
                "{} points per frame, the bind mesh has {i_count} vertices (same vertices, same order)",
                shapes.points
            ),
        });
    }
    if shapes.positions.len() != k_count * i_count * 3 {
        return Err(AssembleError::Count {
            what: "shapes",
            reason: format!(
                "{} values, expected {}",
                shapes.positions.len(),
                k_count * i_count * 3
            ),
        });
    }
    // Offsets from the bind positions, in the glTF's axes.
    let mut offsets = Vec::with_capacity(shapes.positions.len());
    for k in 0..k_count {
        for (i, u) in bind.mesh.positions.iter().enumerate() {
            let p = &shapes.positions[(k * i_count + i) * 3..][..3];
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            let v = match cfg.up {
                Up::Y => [x, y, z],
                Up::Z => [x, z, -y],
            };
            if !v.iter().all(|c| c.is_finite()) {
                return Err(AssembleError::NotFinite { frame: k, point: i });
            }
            offsets.extend((0..3).map(|c| (v[c] - u[c]) as f32));
        }
    }
    let roles = match given_roles {
        None => split_roles(k_count, cfg),
        Some(r) if r.len() != k_count => {
            return Err(AssembleError::Count {
                what: "roles",
                reason: format!("{} roles for {k_count} examples (one role per example)", r.len()),
            })
        }
        Some(r) if !r.contains(&Role::Train) => {
            return Err(AssembleError::Count {
                what: "roles",
                reason: "no example is train".into(),
            })
        }
        Some(r) => r,
    };
    let status =
        vec![ExampleStatus { converged: true, residual: 0.0, iterations: 0, inverted: 0 }; k_count];
    let ds = Dataset {
        bind: bind.mesh.clone(),
        skeleton,
        poses: poses.to_vec(),
        offsets,
        roles,
        status,
        provenance: Provenance {
            generator: provenance,
            seed: cfg.seed,
            tool_version: rig::TOOL_VERSION.to_string(),
        },
        sequence: None,
    };
    ds.validate()?;
    Ok(ds)
}

/// `round(test_fraction K)` test and `round(validation_fraction K)` validation examples drawn
/// in one seeded order; the rest train.
pub fn split_roles(k_count: usize, cfg: &AssembleConfig) -> Vec<Role> {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let mut order: Vec<usize> = (0..k_count).collect();
    order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed));
    let n_test = (cfg.test_fraction * k_count as f64).round() as usize;
    let n_val = ((cfg.validation_fraction * k_count as f64).round() as usize)
        .min(k_count.saturating_sub(n_test + 1));
    let mut roles = vec![Role::Train; k_count];
    for &k in &order[..n_test.min(k_count)] {
        roles[k] = Role::Test;
    }
    for &k in order.iter().skip(n_test).take(n_val) {
        roles[k] = Role::Validation;
    }
    roles
}

/// How a cache says when its frames are.
#[derive(Clone, Debug, PartialEq)]
pub enum CacheTiming {
    /// PC2: frame `k` is at frame number `start_frame + k * sample_rate`.
    Pc2 { start_frame: f64, sample_rate: f64 },
    /// MDD: the times of the frames, seconds (Blender's exporter: `k / fps` from 0).
    Mdd { times: Vec<f64> },
    /// NPY arrays, OBJ frames: no times.
    None,
}

/// The time (seconds) of each of the cache's `frames` frames, at which the animation is
/// sampled; `keys` are the animation's key times (sorted, at least one):
/// - PC2: `t_k = (start_frame + k sample_rate) / fps`;
/// - MDD: `t_k = keys_0 + (times_k - times_0)` (its times do not say where frame 0 is; an MDD
///   starts at the animation's first key);
/// - none: the key times themselves (`frames` must equal their count).
///
/// Then the cache must span the animation: `|t_0 - keys_0|` and `|t_{K-1} - keys_last|` at most
/// a quarter of the cache's frame interval (1e-6 s for one frame); else the error says both
/// spans (a cache of other frames than the animation, or another `fps`).
pub fn frame_times(
    timing: &CacheTiming,
    frames: usize,
    fps: f64,
    keys: &[f64],
) -> Result<Vec<f64>, String> {
    if keys.is_empty() {
        return Err("the animation has no keys".into());
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(format!("fps {fps} is not a positive number"));
    }
    let times: Vec<f64> = match timing {
        CacheTiming::Pc2 { start_frame, sample_rate } => {
            (0..frames).map(|k| (start_frame + k as f64 * sample_rate) / fps).collect()
        }
        CacheTiming::Mdd { times } => {
            times.iter().take(frames).map(|t| keys[0] + (t - times[0])).collect()
        }
        CacheTiming::None => {
            if frames != keys.len() {
                return Err(format!(
                    "{frames} frames, the animation has {} key times (frame k is key k)",
                    keys.len()
                ));
            }
            return Ok(keys.to_vec());
        }
    };
    if times.len() != frames || times.iter().any(|t| !t.is_finite()) {
        return Err("the cache's frame times are not finite".into());
    }
    let (first, last) = (times[0], times[frames - 1]);
    let slack = if frames > 1 { 0.25 * (last - first).abs() / (frames - 1) as f64 } else { 1e-6 };
    let (k0, k1) = (keys[0], keys[keys.len() - 1]);
    if (first - k0).abs() > slack || (last - k1).abs() > slack {
        return Err(format!(
            "{frames} frames at t = {first:.6}..{last:.6} s, the animation's {} keys at t = {k0:.6}..{k1:.6} s: \
             the cache and the animation cover different frames{}",
            keys.len(),
            if matches!(timing, CacheTiming::Pc2 { .. }) {
                format!(" (PC2 frame numbers / --fps {fps})")
            } else {
                String::new()
            }
        ));
    }
    Ok(times)
}

/// The frame number of an OBJ frame's file name: the last run of digits in its stem
/// (`arm_0012.obj` -> 12, `shape.v2.f7.obj` -> 7); `None` without digits.
pub fn obj_frame_number(stem: &str) -> Option<u64> {
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end].rfind(|c: char| !c.is_ascii_digit()).map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// Whether the triangles of an OBJ frame join the bind mesh's vertices as the bind mesh does:
/// every edge `(u, v)` of `triangles` has `u` and `v` in one bind triangle, or in two bind
/// triangles that share an edge (a quad split along the other diagonal). `Err((u, v))`: the
/// first edge that does not, i.e. the vertex order differs. Indices below the bind's vertex
/// count are the caller's check.
pub fn check_vertex_order(bind: &rig::Mesh, triangles: &[[u32; 3]]) -> Result<(), (u32, u32)> {
    let n = bind.positions.len();
    let mut around: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (t, tri) in bind.triangles.iter().enumerate() {
        for &v in tri {
            if let Some(a) = around.get_mut(v as usize) {
                a.push(t);
            }
        }
    }
    let shares = |a: &[u32; 3], b: &[u32; 3]| a.iter().filter(|v| b.contains(v)).count();
    for tri in triangles {
        for (u, v) in [(tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])] {
            let (Some(tu), Some(tv)) = (around.get(u as usize), around.get(v as usize)) else {
                return Err((u, v));
            };
            let ok = tu.iter().any(|&a| {
                tv.iter().any(|&b| a == b || shares(&bind.triangles[a], &bind.triangles[b]) == 2)
            });
            if !ok {
                return Err((u, v));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_times_from_each_cache_and_a_mismatch() {
        let keys: Vec<f64> = (1..=30).map(|f| f as f64 / 24.0).collect();
        let pc2 = CacheTiming::Pc2 { start_frame: 1.0, sample_rate: 1.0 };
        let t = frame_times(&pc2, 30, 24.0, &keys).unwrap();
        assert!(t.iter().zip(&keys).all(|(a, b)| (a - b).abs() < 1e-12));
        let mdd = CacheTiming::Mdd { times: (0..30).map(|k| k as f64 / 24.0).collect() };
        let t = frame_times(&mdd, 30, 24.0, &keys).unwrap();
        assert!(t.iter().zip(&keys).all(|(a, b)| (a - b).abs() < 1e-12));
        // Sub-frame sampling spans the same keys.
        let half = CacheTiming::Pc2 { start_frame: 1.0, sample_rate: 0.5 };
        assert_eq!(frame_times(&half, 59, 24.0, &keys).unwrap().len(), 59);
        let e = frame_times(&pc2, 25, 24.0, &keys).unwrap_err();
        assert!(e.contains("25 frames") && e.contains("30 keys"), "{e}");
        assert!(frame_times(&pc2, 30, 30.0, &keys).unwrap_err().contains("--fps 30"));
        assert_eq!(frame_times(&CacheTiming::None, 30, 24.0, &keys).unwrap(), keys);
        assert!(frame_times(&CacheTiming::None, 29, 24.0, &keys)
            .unwrap_err()
            .contains("29 frames"));
    }

    #[test]
    fn obj_frame_numbers_and_vertex_order() {
        assert_eq!(obj_frame_number("arm_0012"), Some(12));
        assert_eq!(obj_frame_number("shape.v2.f7"), Some(7));
        assert_eq!(obj_frame_number("rest"), None);
        // A quad 0-1-2-3 split along 0-2; the OBJ splits it along 1-3: the same order.
        let v = nalgebra::Vector3::zeros();
        let bind =
            rig::Mesh { positions: vec![v; 6], triangles: vec![[0, 1, 2], [0, 2, 3], [3, 4, 5]] };
        assert_eq!(check_vertex_order(&bind, &[[0, 1, 3], [1, 2, 3]]), Ok(()));
        // Vertices 0 and 5 share no triangle and no triangle pair: the order differs.
        assert_eq!(check_vertex_order(&bind, &[[0, 5, 3]]), Err((0, 5)));
    }
}
