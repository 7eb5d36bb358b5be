//! Top level: configuration -> [`rig::Dataset`].
//!
//! 1. Build the asset (surface, skeleton, capsules, muscles) and mesh it with TetGen, seeding
//!    interior points along the bones so every capsule holds nodes.
//! 2. Set the FEM model up once (materials, Dirichlet nodes, pattern, symbolic factorisation).
//! 3. Plan the poses: training poses (grid or Latin hypercube), validation and test poses off
//!    the grid by their own seed; each set is walked along a path (serpentine for the grid,
//!    nearest-neighbour otherwise) cut into fixed chunks.
//! 4. Solve the chunks in parallel (rayon, results in order). Inside a chunk each pose
//!    warm-starts from the previous one; a DOF step above `max_step` is split into sub-steps
//!    (continuation), and the first pose of a chunk continues from the bind pose. The chunking
//!    does not depend on the thread count, so neither does the output.
use crate::asset::{build_asset, Asset, AssetError};
use crate::config::{GeneratorConfig, SamplingMode};
use crate::embed::{embed, Embedding};
use crate::fem::model::{FemModel, ModelSetupError};
use crate::fem::solve::{solve_pose, SolveSettings, Workspace};
use crate::muscles::rest_shape_inverses;
use crate::sampling;
use crate::tetgen::{tetrahedralize, TetError, TetMesh};
use nalgebra::{Isometry3, Matrix3, Vector3};
use rayon::prelude::*;
use rig::{Dataset, ExampleStatus, Provenance, Role, SolvedPose};

/// Why generation failed.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error(transparent)]
    Asset(#[from] AssetError),
    #[error("meshing the limb")]
    Tet(#[from] TetError),
    #[error("FEM set-up")]
    Model(#[from] ModelSetupError),
    #[error("bone `{bone}` leaves the surface: its axis point ({x:.4}, {y:.4}, {z:.4}) is outside the mesh; with --mesh, set `[envelope] cell` (metres) to simulate on an envelope around the mesh, to which the bones are clipped")]
    BoneOutside { bone: String, x: f64, y: f64, z: f64 },
    #[error("config field {field}: {reason}")]
    Config { field: String, reason: String },
}

/// The meshed, set-up limb: everything that is built once per mesh.
#[derive(Debug)]
pub struct Prepared {
    pub asset: Asset,
    pub tets: TetMesh,
    pub model: FemModel,
    /// The render vertices embedded in `tets` when the FEM meshes a separate simulation
    /// surface ([`Asset::simulation`]); `None`: render vertex `i` is node `i`.
    pub embedding: Option<Embedding>,
}

impl Prepared {
    /// Displacements of the render vertices for node positions `x`, as `(I, 3)` f32.
    pub fn render_offsets(&self, x: &[Vector3<f64>]) -> Vec<f32> {
        let n = self.asset.surface.vertex_count();
        let mut out = Vec::with_capacity(3 * n);
        for i in 0..n {
            let d = match &self.embedding {
                Some(emb) => emb.displacement(&self.model.tets, x, &self.model.rest, i),
                None => x[i] - self.model.rest[i],
            };
            out.extend_from_slice(&[d.x as f32, d.y as f32, d.z as f32]);
        }
        out
    }
}

/// Interior points along each capsule's axis (and a small ring around it), `spacing` apart.
pub fn bone_points(asset: &Asset, spacing: f64) -> Vec<Vector3<f64>> {
    let mut pts = Vec::new();
    for c in &asset.capsules {
        let axis = c.b - c.a;
        let len = axis.norm();
        let steps = ((len / spacing).ceil() as usize).max(1);
        let dir = if len > 0.0 { axis / len } else { Vector3::y() };
        let mut u = Vector3::x() - dir * dir.x;
        if u.norm() < 1e-6 {
            u = Vector3::z() - dir * dir.z;
        }
        let u = u.normalize();
        let v = dir.cross(&u);
        for s in 0..=steps {
            let p = c.a + axis * (s as f64 / steps as f64);
            pts.push(p);
            if s % 2 == 0 {
                for k in 0..3 {
                    let phi = std::f64::consts::TAU * (k as f64 + 0.5 * (s / 2 % 2) as f64) / 3.0;
                    pts.push(p + (u * phi.cos() + v * phi.sin()) * (0.6 * c.radius));
                }
            }
            if len == 0.0 {
                break;
            }
        }
    }
    pts
}

/// Generalised winding number of the closed surface `mesh` at `p` (1 inside, 0 outside), by
/// the solid angles of its triangles (Van Oosterom and Strackee).
pub fn winding_number(mesh: &rig::Mesh, p: &Vector3<f64>) -> f64 {
    let mut sum = 0.0;
    for t in &mesh.triangles {
        let a = mesh.positions[t[0] as usize] - p;
        let b = mesh.positions[t[1] as usize] - p;
        let c = mesh.positions[t[2] as usize] - p;
        let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
        let num = a.dot(&b.cross(&c));
        let den = la * lb * lc + a.dot(&b) * lc + b.dot(&c) * la + c.dot(&a) * lb;
        sum += 2.0 * num.atan2(den);
    }
    sum / (4.0 * std::f64::consts::PI)
}

/// Builds, meshes and sets up the limb of `cfg`.
pub fn prepare(cfg: &GeneratorConfig) -> Result<Prepared, GenerateError> {
    let asset = build_asset(cfg)?;
    prepare_asset(asset, cfg)
}

/// Meshes and sets up a given asset (a procedural one or a user's mesh).
pub fn prepare_asset(asset: Asset, cfg: &GeneratorConfig) -> Result<Prepared, GenerateError> {
    cfg.validate_fem()?;
    let interior = bone_points(&asset, cfg.meshing.bone_point_spacing);
    let surface = asset.simulation_surface();
    // Every seeded point must be inside the surface (winding number 1), else TetGen drops it.
    for p in &interior {
        if winding_number(surface, p) < 0.5 {
            let bone = asset
                .capsules
                .iter()
                .min_by(|a, b| a.axis_distance(p).total_cmp(&b.axis_distance(p)))
                .map(|c| c.name.clone())
                .unwrap_or_default();
            return Err(GenerateError::BoneOutside { bone, x: p.x, y: p.y, z: p.z });
        }
    }
    let tets =
        tetrahedralize(&surface.positions, &surface.triangles, &interior, &cfg.meshing.switches)?;
    let model = FemModel::new(&tets, &asset, &cfg.materials)?;
    let embedding = asset
        .simulation
        .as_ref()
        .map(|_| embed(&model.rest, &model.tets, &asset.surface.positions));
    Ok(Prepared { asset, tets, model, embedding })
}

/// The poses to solve: `(K, D)` radians, roles, and the chunks (lists of pose indices in solve
/// order). With `sequence` (`sampling.mode = "clips"`), each chunk is one clip, its frames in
/// order, solved as one sequence ([`crate::clips::solve_clip_poses`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub poses: Vec<f64>,
    pub roles: Vec<Role>,
    pub chunks: Vec<Vec<usize>>,
    /// Clip and frame of every example, for a plan of motion clips.
    pub sequence: Option<rig::Sequence>,
}

/// Checks `cfg.sampling` (what [`plan`] refuses) without planning, for callers that validate
/// a configuration before the run (the pipeline).
pub fn check_sampling(
    cfg: &GeneratorConfig,
    lhs_poses: Option<usize>,
) -> Result<(), GenerateError> {
    let s = &cfg.sampling;
    let cerr = |field: &str, reason: &str| GenerateError::Config {
        field: field.into(),
        reason: reason.into(),
    };
    if train_mode(cfg, lhs_poses) == SamplingMode::Clips {
        cfg.validate_dynamics()?;
        let n = (s.clips + s.validation_clips + s.test_clips) as f64 * s.frames as f64;
        if s.clips + s.validation_clips + s.test_clips == 0 {
            return Err(cerr("sampling.clips", "clips mode needs at least one clip"));
        }
        if n > MAX_POSES as f64 || s.frames > u32::MAX as usize {
            return Err(GenerateError::Config {
                field: "sampling.frames".into(),
                reason: format!("{n:.0} frames in all: more than the {MAX_POSES} a run may have"),
            });
        }
        return Ok(());
    }
    if s.chunk == 0 {
        return Err(cerr("sampling.chunk", "must be >= 1"));
    }
    if !(0.0..=1.0).contains(&s.validation_fraction) {
        return Err(cerr("sampling.validation_fraction", "must be in 0..1"));
    }
    if !(0.0..=1.0).contains(&s.test_fraction) {
        return Err(cerr("sampling.test_fraction", "must be in 0..1"));
    }
    let n = estimated_pose_count(cfg, lhs_poses);
    if n > MAX_POSES as f64 {
        let field = match train_mode(cfg, lhs_poses) {
            SamplingMode::Lhs => "sampling.poses",
            SamplingMode::Grid | SamplingMode::Clips => "dofs.samples",
        };
        return Err(GenerateError::Config {
            field: field.into(),
            reason: format!("{n:.0} poses in all: more than the {MAX_POSES} a run may have"),
        });
    }
    match train_mode(cfg, lhs_poses) {
        SamplingMode::Grid | SamplingMode::Clips => Ok(()),
        SamplingMode::Lhs if lhs_poses.unwrap_or(s.poses) == 0 => {
            Err(cerr("sampling.poses", "must be >= 1"))
        }
        SamplingMode::Lhs => Ok(()),
    }
}

/// The sampling of the training poses: `cfg.sampling.mode`, or a Latin hypercube when
/// `lhs_poses` overrides it.
fn train_mode(cfg: &GeneratorConfig, lhs_poses: Option<usize>) -> SamplingMode {
    if lhs_poses.is_some() {
        SamplingMode::Lhs
    } else {
        cfg.sampling.mode
    }
}

/// Plans the poses of `cfg` for `skeleton`; `lhs_poses` overrides the sampling with a Latin
/// hypercube of that many training poses.
pub fn plan(
    cfg: &GeneratorConfig,
    skeleton: &rig::Skeleton,
    lhs_poses: Option<usize>,
) -> Result<Plan, GenerateError> {
    check_sampling(cfg, lhs_poses)?;
    if train_mode(cfg, lhs_poses) == SamplingMode::Clips {
        return plan_clip_examples(cfg, skeleton);
    }
    let s = &cfg.sampling;
    let limits: Vec<(f64, f64)> = skeleton.dofs.iter().map(|d| (d.lower, d.upper)).collect();
    let counts: Vec<usize> = cfg.dofs.iter().map(|d| d.samples.max(1)).collect();
    let grid_vals: Vec<Vec<f64>> = limits
        .iter()
        .zip(&counts)
        .map(|(&(lo, hi), &n)| sampling::grid_values(lo, hi, n))
        .collect();
    let (train, train_path) = match train_mode(cfg, lhs_poses) {
        // Clips are planned above.
        SamplingMode::Grid | SamplingMode::Clips => sampling::grid(&limits, &counts),
        SamplingMode::Lhs => {
            let p = sampling::latin_hypercube(&limits, lhs_poses.unwrap_or(s.poses), s.seed);
            let path = sampling::greedy_path(&p, &limits);
            (p, path)
        }
    };
    let d = limits.len();
    let k_train = train.len() / d.max(1);
    let n_val = (s.validation_fraction * k_train as f64).round() as usize;
    let n_test = (s.test_fraction * k_train as f64).round() as usize;
    let (val, test) = sampling::holdout(&limits, &grid_vals, n_val, n_test, s.holdout_seed);
    let mut poses = train;
    poses.extend_from_slice(&val);
    poses.extend_from_slice(&test);
    let mut roles = vec![Role::Train; k_train];
    roles.extend(std::iter::repeat_n(Role::Validation, n_val));
    roles.extend(std::iter::repeat_n(Role::Test, n_test));
    let mut chunks = Vec::new();
    let mut push_path = |path: Vec<usize>, offset: usize| {
        for c in path.chunks(s.chunk) {
            chunks.push(c.iter().map(|&k| k + offset).collect());
        }
    };
    push_path(train_path, 0);
    push_path(sampling::greedy_path(&val, &limits), k_train);
    push_path(sampling::greedy_path(&test, &limits), k_train + n_val);
    Ok(Plan { poses, roles, chunks, sequence: None })
}

/// The plan of `sampling.mode = "clips"`: the clips of [`crate::clips::plan_clips`] (training,
/// then validation, then test), their frames as consecutive examples, one chunk per clip.
fn plan_clip_examples(
    cfg: &GeneratorConfig,
    skeleton: &rig::Skeleton,
) -> Result<Plan, GenerateError> {
    let clips = crate::clips::plan_clips(cfg, skeleton)?;
    let (mut poses, mut roles, mut chunks, mut frames) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (c, clip) in clips.iter().enumerate() {
        let n = clip.frame_count();
        let first = roles.len();
        poses.extend_from_slice(&clip.poses);
        roles.extend(std::iter::repeat_n(clip.role, n));
        chunks.push((first..first + n).collect());
        frames.extend((0..n).map(|f| rig::ClipRef { clip: c as u32, frame: f as u32 }));
    }
    let sequence = Some(rig::Sequence { fps: cfg.dynamics.fps, frames });
    Ok(Plan { poses, roles, chunks, sequence })
}

struct PoseSolver<'a> {
    prep: &'a Prepared,
    cfg: &'a GeneratorConfig,
    rest_inv: Vec<Isometry3<f64>>,
    bones: Vec<Isometry3<f64>>,
    a_inv: Vec<Matrix3<f64>>,
    ws: Workspace,
    theta: Vec<f64>,
    sub: Vec<f64>,
    /// The solution before the current one and the DOF step between them (for extrapolation).
    x_old: Vec<Vector3<f64>>,
    dtheta_old: Vec<f64>,
    has_old: bool,
    /// The solution before `x_old`, when the step from it to `x_old` was `dtheta_old` too.
    x_old2: Vec<Vector3<f64>>,
    has_old2: bool,
}

impl<'a> PoseSolver<'a> {
    fn new(prep: &'a Prepared, cfg: &'a GeneratorConfig) -> Self {
        let sk = &prep.asset.skeleton;
        PoseSolver {
            prep,
            cfg,
            rest_inv: sk.rest_world_transforms().iter().map(|t| t.inverse()).collect(),
            bones: vec![Isometry3::identity(); sk.joint_count()],
            a_inv: vec![Matrix3::identity(); prep.asset.muscles.len()],
            ws: Workspace::new(&prep.model),
            theta: vec![0.0; sk.dof_count()],
            sub: vec![0.0; sk.dof_count()],
            x_old: prep.model.rest.clone(),
            dtheta_old: vec![0.0; sk.dof_count()],
            has_old: false,
            x_old2: prep.model.rest.clone(),
            has_old2: false,
        }
    }

    fn solve_at(&mut self, pose: &[f64], tolerance: f64) -> ExampleStatus {
        let sk = &self.prep.asset.skeleton;
        sk.skinning_transforms(pose, &self.rest_inv, &mut self.bones)
            .expect("pose length checked by the plan");
        rest_shape_inverses(
            &self.prep.asset.muscles,
            &self.bones,
            &self.cfg.materials,
            &mut self.a_inv,
        );
        let settings = SolveSettings {
            tolerance,
            max_iterations: self.cfg.solver.max_iterations,
            newton: self.cfg.solver.newton,
        };
        solve_pose(&self.prep.model, &mut self.ws, &self.bones, &self.a_inv, settings)
    }

    /// From the current state (`theta`) to `target`, in sub-steps no larger than `max_step`.
    fn walk_to(&mut self, target: &[f64], max_step: f64) -> ExampleStatus {
        let span = self.theta.iter().zip(target).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let steps = ((span / max_step - 1e-9).ceil() as usize).max(1);
        let tol = self.cfg.solver.tolerance;
        let mut sub_iterations = 0;
        let start = self.theta.clone();
        for s in 1..steps {
            let t = s as f64 / steps as f64;
            let mut sub = std::mem::take(&mut self.sub);
            for c in 0..sub.len() {
                sub[c] = start[c] + (target[c] - start[c]) * t;
            }
            let st = self.solve_at(&sub, (tol * 100.0).min(1e-2));
            self.sub = sub;
            sub_iterations += st.iterations;
            if !st.residual.is_finite() {
                break;
            }
        }
        // Warm start: extrapolate along the previous step when this one continues it; when
        // the last two steps were this same step (a grid line), quadratically through the last
        // three solutions, `x + (x - x1) + ((x - x1) - (x1 - x2))`.
        let model = &self.prep.model;
        let mut alpha = 0.0;
        let mut same = false;
        if steps == 1 && self.has_old {
            let (mut dot, mut nn, mut diff) = (0.0, 0.0, 0.0f64);
            for c in 0..target.len() {
                let d = target[c] - self.theta[c];
                dot += d * self.dtheta_old[c];
                nn += self.dtheta_old[c] * self.dtheta_old[c];
                diff = diff.max((d - self.dtheta_old[c]).abs());
            }
            if nn > 0.0 {
                alpha = (dot / nn).clamp(0.0, 1.0);
                same = diff <= 1e-12 * nn.sqrt();
            }
        }
        let quadratic = same && self.has_old2;
        for n in 0..model.rest.len() {
            let cur = self.ws.x[n];
            if model.free_index[n] != crate::fem::model::NONE {
                if quadratic {
                    self.ws.x[n] += (cur - self.x_old[n]) * 2.0 - (self.x_old[n] - self.x_old2[n]);
                } else if alpha > 0.0 {
                    self.ws.x[n] += (cur - self.x_old[n]) * alpha;
                }
            }
            self.x_old2[n] = self.x_old[n];
            self.x_old[n] = cur;
        }
        self.has_old2 = same;
        for c in 0..target.len() {
            self.dtheta_old[c] = target[c] - self.theta[c];
        }
        self.has_old = steps == 1;
        let mut st = self.solve_at(target, tol);
        st.iterations += sub_iterations;
        self.theta.copy_from_slice(target);
        st
    }

    fn reset(&mut self) {
        self.ws.reset(&self.prep.model);
        self.theta.fill(0.0);
        self.has_old = false;
        self.has_old2 = false;
    }

    fn offsets(&self) -> Vec<f32> {
        self.prep.render_offsets(&self.ws.x)
    }
}

/// Solves one chunk (pose indices in solve order) from the bind pose. Deterministic.
pub fn solve_chunk(
    prep: &Prepared,
    cfg: &GeneratorConfig,
    poses: &[f64],
    chunk: &[usize],
    progress: &(dyn Fn(u64) + Sync),
) -> Vec<SolvedPose> {
    let d = prep.asset.skeleton.dof_count();
    let max_step = cfg.solver.max_step.to_radians().max(1e-3);
    let mut solver = PoseSolver::new(prep, cfg);
    let mut out = Vec::with_capacity(chunk.len());
    for &k in chunk {
        let target = &poses[k * d..(k + 1) * d];
        let mut st = solver.walk_to(target, max_step);
        if !st.converged {
            // Retry from the bind pose in finer steps.
            let spent = st.iterations;
            solver.reset();
            let st2 = solver.walk_to(target, max_step / 3.0);
            st = ExampleStatus { iterations: st2.iterations + spent, ..st2 };
            if !st.residual.is_finite() {
                let offsets = vec![0.0; 3 * prep.asset.surface.vertex_count()];
                solver.reset();
                out.push(SolvedPose { pose: k, offsets, status: st });
                progress(1);
                continue;
            }
        }
        out.push(SolvedPose { pose: k, offsets: solver.offsets(), status: st });
        progress(1);
    }
    out
}

/// Solves one chunk of a plan of clips: the chunk's examples are one clip's frames in order,
/// solved as one sequence ([`crate::clips::solve_clip_poses`]). Deterministic. A clip that
/// cannot be set up (which [`plan`]'s checks rule out) gives frames of zero offsets, not
/// converged, with residual `f64::MAX` (finite, so the dataset can record them).
pub fn solve_clip_chunk(
    prep: &Prepared,
    cfg: &GeneratorConfig,
    poses: &[f64],
    chunk: &[usize],
    progress: &(dyn Fn(u64) + Sync),
) -> Vec<SolvedPose> {
    let d = prep.asset.skeleton.dof_count();
    let mut clip_poses = Vec::with_capacity(chunk.len() * d);
    for &k in chunk {
        clip_poses.extend_from_slice(&poses[k * d..(k + 1) * d]);
    }
    let frames = crate::clips::solve_clip_poses(prep, cfg, &clip_poses, chunk.len());
    let n = 3 * prep.asset.surface.vertex_count();
    let out = match frames {
        Ok(f) => chunk
            .iter()
            .zip(f)
            .map(|(&k, fr)| SolvedPose { pose: k, status: fr.status, offsets: fr.offsets })
            .collect(),
        Err(_) => chunk
            .iter()
            .map(|&k| SolvedPose {
                pose: k,
                status: ExampleStatus {
                    converged: false,
                    residual: f64::MAX,
                    iterations: 0,
                    inverted: 0,
                },
                offsets: vec![0.0; n],
            })
            .collect(),
    };
    progress(chunk.len() as u64);
    out
}

/// Solves the chunks `which` (indices into `plan.chunks`) on the current rayon pool and hands
/// each one's results to `done(chunk, results)` as soon as it finishes (from a worker thread,
/// in no particular order). A chunk's results depend only on the chunk, so they are the same
/// whichever chunks are solved together, in whatever order, on however many threads: a caller
/// that keeps finished chunks (on disk) and later solves only the missing ones gets the same
/// dataset as one uninterrupted run. Stops at the first error `done` returns (chunks already
/// started finish first, and are not handed over) and returns it.
pub fn solve_chunks<E: Send>(
    prep: &Prepared,
    cfg: &GeneratorConfig,
    plan: &Plan,
    which: &[usize],
    progress: &(dyn Fn(u64) + Sync),
    done: &(dyn Fn(usize, Vec<SolvedPose>) -> Result<(), E> + Sync),
) -> Result<(), E> {
    let failed = std::sync::atomic::AtomicBool::new(false);
    which.par_iter().with_max_len(1).try_for_each(|&c| {
        if failed.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(());
        }
        let r = if plan.sequence.is_some() {
            solve_clip_chunk(prep, cfg, &plan.poses, &plan.chunks[c], progress)
        } else {
            solve_chunk(prep, cfg, &plan.poses, &plan.chunks[c], progress)
        };
        if failed.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(());
        }
        done(c, r).inspect_err(|_| failed.store(true, std::sync::atomic::Ordering::Relaxed))
    })
}

/// The most examples (training + validation + test) one run may have: its plan (poses, roles,
/// chunks) then takes at most about 6 GB.
pub const MAX_POSES: usize = 100_000_000;

/// The number of examples [`plan`] will make (training poses plus the validation and test
/// fractions), computed without sampling: for checks (disk space) before any work. Saturates
/// instead of overflowing.
pub fn estimated_pose_count(cfg: &GeneratorConfig, lhs_poses: Option<usize>) -> f64 {
    let s = &cfg.sampling;
    if train_mode(cfg, lhs_poses) == SamplingMode::Clips {
        return (s.clips + s.validation_clips + s.test_clips) as f64 * s.frames as f64;
    }
    let train = if train_mode(cfg, lhs_poses) == SamplingMode::Lhs {
        lhs_poses.unwrap_or(s.poses) as f64
    } else {
        cfg.dofs.iter().map(|d| d.samples.max(1) as f64).product()
    };
    train
        + (s.validation_fraction * train).round().max(0.0)
        + (s.test_fraction * train).round().max(0.0)
}

/// The dataset's provenance for `cfg`.
pub fn provenance(cfg: &GeneratorConfig) -> Provenance {
    Provenance {
        generator: serde_json::to_value(cfg).unwrap_or(serde_json::Value::Null),
        seed: cfg.sampling.seed,
        tool_version: rig::TOOL_VERSION.to_string(),
    }
}

/// The dataset from the plan and every chunk's results (in any order; see [`Assembly`]).
pub fn assemble(
    prep: &Prepared,
    cfg: &GeneratorConfig,
    plan: Plan,
    results: Vec<Vec<SolvedPose>>,
) -> Dataset {
    let mut all = Assembly::new(plan.roles.len(), prep.asset.surface.vertex_count());
    for chunk in results {
        all.add(chunk);
    }
    all.finish(prep, cfg, plan)
}

/// The examples of a plan gathered as their chunks finish, in any order, straight into the
/// dataset's buffer: a run holds each pose's offsets once, `(K, 3 I)` f32, instead of once in
/// the chunks' results and again in the dataset (on the Miranda-like arm, 22,000 poses of
/// 14,468 vertices, each copy is 3.8 GB). A pose never added keeps zero offsets and a default
/// status (callers check completeness first).
#[derive(Debug)]
pub struct Assembly {
    floats: usize,
    offsets: Vec<f32>,
    status: Vec<ExampleStatus>,
}

impl Assembly {
    /// Room for `examples` poses of `vertices` vertices (zero offsets, default statuses).
    pub fn new(examples: usize, vertices: usize) -> Assembly {
        let floats = 3 * vertices;
        Assembly {
            floats,
            offsets: vec![0.0; examples * floats],
            status: vec![ExampleStatus::default(); examples],
        }
    }

    /// Copies one chunk's poses into place (and frees them).
    pub fn add(&mut self, poses: Vec<SolvedPose>) {
        for r in poses {
            self.add_one(r);
        }
    }

    fn add_one(&mut self, r: SolvedPose) {
        let n = self.floats;
        self.offsets[r.pose * n..(r.pose + 1) * n].copy_from_slice(&r.offsets);
        self.status[r.pose] = r.status;
    }

    /// The dataset of `plan` (its poses, roles and clips) on `prep`'s bind mesh and skeleton.
    pub fn finish(self, prep: &Prepared, cfg: &GeneratorConfig, plan: Plan) -> Dataset {
        let (bind, skeleton) = (prep.asset.surface.clone(), prep.asset.skeleton.clone());
        self.into_dataset(bind, skeleton, provenance(cfg), plan.poses, plan.roles, plan.sequence)
    }

    /// The dataset from the parts (as a work folder stores them): bind mesh, skeleton,
    /// provenance, poses `(K, D)`, roles `(K,)` and the clips and frames of a plan of clips.
    pub fn into_dataset(
        self,
        bind: rig::Mesh,
        skeleton: rig::Skeleton,
        provenance: Provenance,
        poses: Vec<f64>,
        roles: Vec<Role>,
        sequence: Option<rig::Sequence>,
    ) -> Dataset {
        let Assembly { offsets, status, .. } = self;
        Dataset { bind, skeleton, poses, offsets, roles, status, provenance, sequence }
    }
}
