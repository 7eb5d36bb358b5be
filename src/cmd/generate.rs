//! `helperbones generate`: sample the primary DOFs, solve the FEM muscle model per pose and
//! write the dataset directory.
//!
//! Every finished chunk of poses lands on disk at once (see [`rig::io::chunks`]) in a work
//! folder beside the output, `OUT.partial/`, whose `header.json` records the sha256 of the
//! inputs (config, mesh, seeds, plan, tool version). A rerun with the same arguments loads the
//! finished chunks, solves only the missing ones and writes the same bytes as an uninterrupted
//! run; then the work folder is removed. A rerun with other inputs refuses the folder, naming
//! what differs. A torn or corrupt chunk file is recomputed, with a warning.
//!
//! `--shard i/n` solves only the chunks `c` with `c % n == i` and, when they are all done,
//! renames `OUT.partial/` to `OUT/` (a shard folder: header, plan, chunk files);
//! `helperbones merge` turns the `n` shard folders into the dataset. Rerunning a shard whose
//! folder is complete checks its chunks and solves only the damaged or missing ones.
//!
//! Before any solve: the work folder is created and a probe file written and removed, the
//! output path is checked, and the free space on the work folder's file system is compared
//! with an estimate of what the run writes.
use anyhow::{bail, Context};
use generator::config::GeneratorConfig;
use generator::generate::{
    assemble, estimated_pose_count, plan, prepare, prepare_asset, solve_chunks, Plan, PoseResult,
    Prepared,
};
use indicatif::{ProgressBar, ProgressStyle};
use rig::io::chunks::{self, ChunkPose, RunInputs, ShardSpec, WorkHeader, WorkPlan};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Arguments of `helperbones generate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Generator configuration (TOML, like data/dragonleg.toml); the built-in DragonLeg if absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A user's skinned glTF (.glb/.gltf) to deform instead of the procedural limb; its surface
    /// must be closed and manifold. DOFs and muscles come from the config (matched by name).
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Output dataset directory (with --shard: the shard folder). Finished chunks are kept in
    /// OUT.partial/ until the run completes; rerunning the same command resumes.
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: all cores). The output does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// A Latin-hypercube run of N training poses instead of the config's sampling.
    #[arg(long)]
    pub poses: Option<usize>,
    /// Solve only shard I of N (the chunks c with c % N == I) into the shard folder OUT;
    /// `helperbones merge` joins the N shard folders into the dataset.
    #[arg(long, value_name = "I/N", value_parser = ShardSpec::parse)]
    pub shard: Option<ShardSpec>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// What one run did with the chunks of its share.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ChunkCounts {
    /// Chunks in this run's share (all chunks without a shard).
    pub total: usize,
    /// Finished chunks loaded from the work folder.
    pub loaded: usize,
    /// Chunks solved (and written) by this run.
    pub solved: usize,
    /// Of `solved`: chunks whose file was torn or corrupt.
    pub recomputed: usize,
}

impl std::fmt::Display for ChunkCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "chunks: total {}, loaded {}, solved {}, recomputed {}",
            self.total, self.loaded, self.solved, self.recomputed
        )
    }
}

/// The work folder of `out`: `NAME.partial` beside it.
pub fn work_dir(out: &Path) -> anyhow::Result<PathBuf> {
    let name = out
        .file_name()
        .with_context(|| format!("{}: the output needs a folder name", out.display()))?
        .to_string_lossy()
        .into_owned();
    Ok(out.with_file_name(format!("{name}.partial")))
}

/// Checks that `out` can be written before any work: refuses an `out` that is a file or a
/// non-empty folder of something else, creates the work folder and writes (and removes) a
/// probe file in it. Returns whether the work folder was created by this call.
pub fn preflight(out: &Path, work: &Path, shard: Option<ShardSpec>) -> anyhow::Result<bool> {
    if out.exists() {
        if !out.is_dir() {
            bail!("{}: exists and is not a directory", out.display());
        }
        let marker = if shard.is_some() { chunks::HEADER_FILE } else { "dataset.json" };
        let empty = std::fs::read_dir(out)
            .with_context(|| format!("{}: cannot read", out.display()))?
            .next()
            .is_none();
        if !empty && !out.join(marker).is_file() {
            bail!(
                "{}: exists, is not empty and holds no {marker}: refusing to replace it",
                out.display()
            );
        }
    }
    if work.exists() && !work.is_dir() {
        bail!("{}: the work folder's name is taken by a file", work.display());
    }
    let created = !work.exists();
    std::fs::create_dir_all(work)
        .with_context(|| format!("{}: cannot create the work folder", work.display()))?;
    let probe = work.join(".probe");
    let written = std::fs::write(&probe, [0u8; 4096]).and_then(|()| {
        std::fs::File::open(&probe)?.sync_all()?;
        std::fs::remove_file(&probe)
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&probe);
        if created {
            let _ = std::fs::remove_dir(work);
        }
        return Err(e).with_context(|| format!("{}: cannot write", probe.display()));
    }
    Ok(created)
}

/// Takes an exclusive lock on the work folder (flock on the folder itself, released when the
/// process ends, also by SIGKILL), so that two runs never share one work folder.
fn lock_work(work: &Path) -> anyhow::Result<std::fs::File> {
    use std::os::unix::io::AsRawFd;
    let f = std::fs::File::open(work)
        .with_context(|| format!("{}: cannot open the work folder", work.display()))?;
    // SAFETY: flock on a file descriptor we own.
    let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r != 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() == std::io::ErrorKind::WouldBlock {
            bail!("{}: another helperbones generate is using this work folder", work.display());
        }
        return Err(e).with_context(|| format!("{}: cannot lock the work folder", work.display()));
    }
    Ok(f)
}

/// Bytes available to this user on the file system holding `path` (statvfs).
fn free_bytes(path: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())?;
    // SAFETY: `c` is a valid NUL-terminated path; `s` is a plain struct statvfs fills in.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::statvfs(c.as_ptr(), &mut s) };
    if r != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok((s.f_bavail as u64).saturating_mul(s.f_frsize as u64))
}

fn human(bytes: f64) -> String {
    if bytes >= 1e12 {
        format!("{:.1} TB", bytes / 1e12)
    } else if bytes >= 1e9 {
        format!("{:.2} GB", bytes / 1e9)
    } else {
        format!("{:.1} MB", bytes / 1e6)
    }
}

/// Fails unless the file system of `work` has room for what the run writes: the chunk files
/// of its share and (without a shard) the dataset, estimated without compression, minus the
/// chunk files already there.
fn check_free_space(
    work: &Path,
    cfg: &GeneratorConfig,
    lhs_poses: Option<usize>,
    prep: &Prepared,
    shard: Option<ShardSpec>,
) -> anyhow::Result<()> {
    let k = estimated_pose_count(cfg, lhs_poses);
    let floats = 3.0 * prep.asset.surface.vertex_count() as f64;
    let dofs = prep.asset.skeleton.dof_count() as f64;
    let share = shard.map_or(1.0, |s| 1.0 / s.count as f64);
    let chunk_bytes = k * share * (24.0 + 4.0 * floats);
    let dataset_bytes = if shard.is_some() { 0.0 } else { k * (4.0 * floats + 26.0 * dofs) };
    let present: u64 = chunks::list_chunks(work)?
        .iter()
        .filter_map(|(_, p)| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
    let need = (chunk_bytes + dataset_bytes + 1e6 - present as f64).max(0.0);
    let free = free_bytes(work)
        .with_context(|| format!("{}: cannot read the free space", work.display()))?;
    if need > free as f64 {
        bail!(
            "{}: not enough free space: the run writes about {} ({k:.0} poses x {} vertices{}), {} available",
            work.display(),
            human(need),
            prep.asset.surface.vertex_count(),
            if shard.is_some() { ", this shard's chunks" } else { ": chunks + dataset" },
            human(free as f64)
        );
    }
    Ok(())
}

/// What the chunks of a run depend on (see [`RunInputs`]).
pub fn run_inputs(prep: &Prepared, cfg: &GeneratorConfig, plan: &Plan) -> RunInputs {
    let sha = rig::io::atomic::sha256_hex;
    let mut mesh = Vec::new();
    for p in &prep.asset.surface.positions {
        p.iter().for_each(|x| mesh.extend_from_slice(&x.to_bits().to_le_bytes()));
    }
    for t in &prep.asset.surface.triangles {
        t.iter().for_each(|v| mesh.extend_from_slice(&v.to_le_bytes()));
    }
    mesh.extend_from_slice(&serde_json::to_vec(&prep.asset.skeleton).unwrap_or_default());
    for p in &prep.tets.nodes {
        p.iter().for_each(|x| mesh.extend_from_slice(&x.to_bits().to_le_bytes()));
    }
    for t in &prep.tets.tets {
        t.iter().for_each(|v| mesh.extend_from_slice(&v.to_le_bytes()));
    }
    let mut p = Vec::new();
    plan.poses.iter().for_each(|x| p.extend_from_slice(&x.to_bits().to_le_bytes()));
    plan.roles.iter().for_each(|r| p.push(*r as u8));
    for c in &plan.chunks {
        p.extend_from_slice(&(c.len() as u64).to_le_bytes());
        c.iter().for_each(|k| p.extend_from_slice(&(*k as u64).to_le_bytes()));
    }
    RunInputs {
        config_sha256: sha(&serde_json::to_vec(cfg).unwrap_or_default()),
        mesh_sha256: sha(&mesh),
        seed: cfg.sampling.seed,
        holdout_seed: cfg.sampling.holdout_seed,
        plan_sha256: sha(&p),
        tool_version: rig::TOOL_VERSION.to_string(),
    }
}

/// Appends `path: a (this run) vs b (the folder)` for every leaf where `a` and `b` differ.
fn json_diff(a: &serde_json::Value, b: &serde_json::Value, path: &str, out: &mut Vec<String>) {
    use serde_json::Value;
    let join = |k: &str| if path.is_empty() { k.to_string() } else { format!("{path}.{k}") };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, v) in x {
                match y.get(k) {
                    Some(w) => json_diff(v, w, &join(k), out),
                    None => out.push(format!("{} (only in this run)", join(k))),
                }
            }
            for k in y.keys().filter(|k| !x.contains_key(*k)) {
                out.push(format!("{} (only in the folder)", join(k)));
            }
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (v, w)) in x.iter().zip(y).enumerate() {
                json_diff(v, w, &format!("{path}[{i}]"), out);
            }
        }
        _ if a != b => out.push(format!("{}: {a} (this run) vs {b} (the folder)", path)),
        _ => {}
    }
}

/// Opens (or starts) the work folder `work` for this run: writes `header.json` and `plan.json`
/// when missing, else refuses a header of another run or shard, naming what differs.
fn open_work(
    work: &Path,
    prep: &Prepared,
    cfg: &GeneratorConfig,
    plan: &Plan,
    mesh_source: &str,
    shard: Option<ShardSpec>,
) -> anyhow::Result<WorkHeader> {
    let inputs = run_inputs(prep, cfg, plan);
    let hpath = work.join(chunks::HEADER_FILE);
    let wplan = WorkPlan {
        bind: prep.asset.surface.clone(),
        skeleton: prep.asset.skeleton.clone(),
        poses: plan.poses.clone(),
        roles: plan.roles.clone(),
        chunks: plan.chunks.clone(),
        provenance: generator::generate::provenance(cfg),
    };
    if hpath.exists() {
        let old = chunks::read_header(work).with_context(|| {
            format!(
                "{}: unreadable work folder header (delete the folder to start over)",
                work.display()
            )
        })?;
        let mut diff = inputs.differences(&old.inputs, "this run", "the folder");
        if old.inputs.config_sha256 != inputs.config_sha256 {
            // Name the config fields that differ (the folder's config is in its plan.json).
            if let Ok(there) = chunks::read_plan(work, &old) {
                let mut fields = Vec::new();
                json_diff(
                    &wplan.provenance.generator,
                    &there.provenance.generator,
                    "",
                    &mut fields,
                );
                if !fields.is_empty() {
                    let n = fields.len();
                    fields.truncate(5);
                    if n > 5 {
                        fields.push(format!("and {} more", n - 5));
                    }
                    diff.insert(0, format!("config fields: {}", fields.join(", ")));
                }
            }
        } else if old.inputs.plan_sha256 != inputs.plan_sha256 {
            diff.push("the sampled poses differ (--poses?)".into());
        }
        if !diff.is_empty() {
            bail!(
                "{}: the work folder belongs to another run ({}); use the original arguments or delete {}",
                hpath.display(),
                diff.join("; "),
                work.display()
            );
        }
        if old.shard != shard {
            let show =
                |s: Option<ShardSpec>| s.map_or("the whole run".into(), |s| format!("shard {s}"));
            bail!(
                "{}: the work folder holds {}, this run is {}; use the original --shard or delete {}",
                hpath.display(),
                show(old.shard),
                show(shard),
                work.display()
            );
        }
        if chunks::read_plan(work, &old).is_err() {
            let sha = chunks::write_plan(work, &wplan)?;
            if sha != old.plan_file_sha256 {
                bail!("{}: plan.json differs from the recorded one", work.display());
            }
        }
        return Ok(old);
    }
    let plan_file_sha256 = chunks::write_plan(work, &wplan)?;
    let header = WorkHeader {
        schema: chunks::CHUNKS_SCHEMA.into(),
        version: chunks::CHUNKS_VERSION,
        key: inputs.key(),
        inputs,
        mesh_source: mesh_source.into(),
        chunks: plan.chunks.len(),
        poses: plan.roles.len(),
        floats_per_pose: 3 * prep.asset.surface.vertex_count(),
        shard,
        plan_file_sha256,
    };
    chunks::write_header(work, &header)?;
    Ok(header)
}

/// Solves the chunks of this run's share that `work` does not hold yet, writing each one as it
/// finishes, and returns the results of the whole share (loaded and solved).
pub fn solve_in_work_dir(
    work: &Path,
    header: &WorkHeader,
    prep: &Prepared,
    cfg: &GeneratorConfig,
    plan: &Plan,
    progress: &(dyn Fn(u64) + Sync),
) -> anyhow::Result<(Vec<PoseResult>, ChunkCounts)> {
    let key = header.key_bytes().map_err(|e| anyhow::anyhow!("{}: key: {e}", work.display()))?;
    let fpp = header.floats_per_pose;
    let owns = |c: usize| header.shard.is_none_or(|s| s.owns(c));
    for p in chunks::remove_temp_files(work)? {
        eprintln!("warning: removed {} (left by an interrupted write)", p.display());
    }
    let mut have = vec![false; plan.chunks.len()];
    let mut results: Vec<PoseResult> = Vec::new();
    let mut counts = ChunkCounts {
        total: (0..plan.chunks.len()).filter(|&c| owns(c)).count(),
        ..Default::default()
    };
    let mut bad = vec![false; plan.chunks.len()];
    for (c, path) in chunks::list_chunks(work)? {
        if c >= plan.chunks.len() || !owns(c) {
            eprintln!("warning: {}: not a chunk of this run's share, ignored", path.display());
            continue;
        }
        match chunks::read_chunk(&path, &key, c, &plan.chunks[c], fpp) {
            Ok(poses) => {
                have[c] = true;
                counts.loaded += 1;
                progress(poses.len() as u64);
                results.extend(poses.into_iter().map(|p| PoseResult {
                    pose: p.pose,
                    offsets: p.offsets,
                    status: p.status,
                }));
            }
            Err(e) => {
                eprintln!("warning: {e}; recomputing chunk {c}");
                bad[c] = true;
                std::fs::remove_file(&path)
                    .with_context(|| format!("{}: cannot remove", path.display()))?;
            }
        }
    }
    let todo: Vec<usize> = (0..plan.chunks.len()).filter(|&c| owns(c) && !have[c]).collect();
    let done = Mutex::new(Vec::new());
    let solved = solve_chunks(prep, cfg, plan, &todo, progress, &|c, r: Vec<PoseResult>| {
        let poses: Vec<ChunkPose> = r
            .into_iter()
            .map(|p| ChunkPose { pose: p.pose, status: p.status, offsets: p.offsets })
            .collect();
        chunks::write_chunk(work, &key, c, fpp, &poses)?;
        done.lock().unwrap_or_else(|e| e.into_inner()).push((c, poses));
        Ok::<(), rig::FormatError>(())
    });
    let done = done.into_inner().unwrap_or_else(|e| e.into_inner());
    if let Err(e) = solved {
        bail!(
            "{e} (the solve stopped; {} finished chunks are kept in {}: rerun the same command to resume)",
            counts.loaded + done.len(),
            work.display()
        );
    }
    counts.solved = done.len();
    counts.recomputed = done.iter().filter(|(c, _)| bad[*c]).count();
    for (_, poses) in done {
        results.extend(poses.into_iter().map(|p| PoseResult {
            pose: p.pose,
            offsets: p.offsets,
            status: p.status,
        }));
    }
    Ok((results, counts))
}

/// Removes the work folder after a failure if this run created it and it holds no chunks. A
/// folder made by an earlier run is left alone (its finished chunks are for the rerun; a failed
/// write already removed its own temporary file, and a killed run's are removed by the next).
fn clean_up(work: &Path, created: bool) {
    if created && chunks::list_chunks(work).map(|c| c.is_empty()).unwrap_or(false) {
        let _ = std::fs::remove_dir_all(work);
    }
}

/// The whole resumable run into the dataset folder `out` (also the pipeline's generate stage):
/// checks, plan, solve through `OUT.partial/`, the dataset written, the work folder removed.
pub fn generate_dataset(
    prep: &Prepared,
    cfg: &GeneratorConfig,
    lhs_poses: Option<usize>,
    out: &Path,
    mesh_source: &str,
    progress: &(dyn Fn(u64) + Sync),
) -> anyhow::Result<(rig::Dataset, ChunkCounts)> {
    let work = work_dir(out)?;
    let created = preflight(out, &work, None)?;
    let result = (|| {
        let _lock = lock_work(&work)?;
        check_free_space(&work, cfg, lhs_poses, prep, None)?;
        let plan = plan(cfg, &prep.asset.skeleton, lhs_poses)?;
        let header = open_work(&work, prep, cfg, &plan, mesh_source, None)?;
        let (results, counts) = solve_in_work_dir(&work, &header, prep, cfg, &plan, progress)?;
        let ds = assemble(prep, cfg, plan, vec![results])?;
        rig::io::dataset_dir::write_dataset(out, &ds)
            .with_context(|| format!("writing {}", out.display()))?;
        std::fs::remove_dir_all(&work)
            .with_context(|| format!("{}: cannot remove the work folder", work.display()))?;
        Ok((ds, counts))
    })();
    if result.is_err() {
        clean_up(&work, created);
    }
    result
}

/// One shard into the shard folder `out` (through `OUT.partial/`, renamed when complete).
fn generate_shard(
    prep: &Prepared,
    cfg: &GeneratorConfig,
    lhs_poses: Option<usize>,
    out: &Path,
    mesh_source: &str,
    shard: ShardSpec,
    progress: &(dyn Fn(u64) + Sync),
) -> anyhow::Result<(usize, ChunkCounts)> {
    let work = work_dir(out)?;
    let created = preflight(out, &work, Some(shard))?;
    let result = (|| {
        let mut lock = lock_work(&work)?;
        check_free_space(&work, cfg, lhs_poses, prep, Some(shard))?;
        let plan = plan(cfg, &prep.asset.skeleton, lhs_poses)?;
        // A finished folder of this very shard is checked and completed, not solved again.
        if !work.join(chunks::HEADER_FILE).exists() && out.join(chunks::HEADER_FILE).is_file() {
            let key = run_inputs(prep, cfg, &plan).key();
            if let Ok(h) = chunks::read_header(out) {
                if h.key == key && h.shard == Some(shard) && std::fs::remove_dir(&work).is_ok() {
                    std::fs::rename(out, &work).with_context(|| {
                        format!("{}: cannot move to {}", out.display(), work.display())
                    })?;
                    lock = lock_work(&work)?;
                }
            }
        }
        let header = open_work(&work, prep, cfg, &plan, mesh_source, Some(shard))?;
        let (results, counts) = solve_in_work_dir(&work, &header, prep, cfg, &plan, progress)?;
        chunks::sync_dir(&work);
        if out.exists() {
            let old = out.with_file_name(format!(
                ".{}.old-{}",
                out.file_name().unwrap_or_default().to_string_lossy(),
                std::process::id()
            ));
            std::fs::rename(out, &old)
                .with_context(|| format!("{}: cannot move the old shard aside", out.display()))?;
            std::fs::rename(&work, out)
                .with_context(|| format!("{}: cannot rename", out.display()))?;
            std::fs::remove_dir_all(&old)
                .with_context(|| format!("{}: cannot remove", old.display()))?;
        } else {
            std::fs::rename(&work, out)
                .with_context(|| format!("{}: cannot rename", out.display()))?;
        }
        if let Some(parent) = out.parent() {
            chunks::sync_dir(if parent.as_os_str().is_empty() { Path::new(".") } else { parent });
        }
        drop(lock);
        Ok((results.len(), counts))
    })();
    if result.is_err() {
        clean_up(&work, created);
    }
    result
}

/// Reads the generator configuration of `--config` (the built-in DragonLeg without one).
pub fn load_config(path: Option<&Path>) -> anyhow::Result<GeneratorConfig> {
    Ok(match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text)
                .with_context(|| format!("{}: invalid generator config", p.display()))?
        }
        None => GeneratorConfig::default(),
    })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = load_config(args.config.as_deref())?;
    if args.threads == Some(0) {
        bail!("--threads must be >= 1");
    }
    if args.poses == Some(0) {
        bail!("--poses must be >= 1");
    }
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        pool = pool.num_threads(n);
    }
    let pool = pool.build().context("starting the worker threads")?;
    // The output must be writable before the meshing and the solve start.
    let work = work_dir(&args.out)?;
    let created = preflight(&args.out, &work, args.shard)?;
    let prepared = (|| -> anyhow::Result<Prepared> {
        // Errors name the input they are about: the mesh file, else the config file.
        let config_name = args
            .config
            .as_ref()
            .map_or("the built-in DragonLeg config".to_string(), |p| p.display().to_string());
        Ok(match &args.mesh {
            None => prepare(&cfg).with_context(|| config_name.clone())?,
            Some(path) => {
                let sm = rig::io::gltf::read_skinned(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                let asset = generator::asset::from_skinned(
                    &sm.mesh,
                    &sm.skeleton,
                    &cfg,
                    &path.display().to_string(),
                )
                .with_context(|| config_name.clone())?;
                prepare_asset(asset, &cfg).with_context(|| format!("{}", path.display()))?
            }
        })
    })();
    let prep = match prepared {
        Ok(p) => p,
        Err(e) => {
            clean_up(&work, created);
            return Err(e);
        }
    };
    let mesh_source =
        args.mesh.as_ref().map_or("built-in DragonLeg".to_string(), |p| p.display().to_string());
    let total = estimated_pose_count(&cfg, args.poses) as u64;
    let share = args.shard.map_or(total, |s| total.div_ceil(s.count as u64));
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(share) };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} poses, ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let start = std::time::Instant::now();
    let progress = |n| bar.inc(n);
    let failed = |e: anyhow::Error| {
        clean_up(&work, created);
        e
    };
    if let Some(shard) = args.shard {
        let (poses, counts) = pool
            .install(|| {
                generate_shard(&prep, &cfg, args.poses, &args.out, &mesh_source, shard, &progress)
            })
            .map_err(failed)?;
        bar.finish_and_clear();
        println!(
            "shard {shard}: {poses} poses in {:.1} s -> {}",
            start.elapsed().as_secs_f64(),
            args.out.display()
        );
        println!("{counts}");
        return Ok(());
    }
    let (ds, counts) = pool
        .install(|| generate_dataset(&prep, &cfg, args.poses, &args.out, &mesh_source, &progress))
        .map_err(failed)?;
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    let not_converged = ds.status.iter().filter(|s| !s.converged).count();
    let iterations: u64 = ds.status.iter().map(|s| s.iterations as u64).sum();
    let inverted: u64 = ds.status.iter().map(|s| s.inverted as u64).sum();
    let worst = ds.status.iter().map(|s| s.residual).fold(0.0, f64::max);
    let (tr, va, te) = ds.role_counts();
    println!(
        "generated {} poses ({tr} train, {va} validation, {te} test) on {} vertices, {} tets, in {wall:.1} s ({:.1} ms/pose, {:.2} iterations/pose); not converged: {not_converged}; worst residual {worst:.2e}; inverted elements (sum over poses): {inverted} -> {}",
        ds.example_count(),
        ds.vertex_count(),
        prep.model.tets.len(),
        1e3 * wall / ds.example_count().max(1) as f64,
        iterations as f64 / ds.example_count().max(1) as f64,
        args.out.display()
    );
    println!("{counts}");
    Ok(())
}
