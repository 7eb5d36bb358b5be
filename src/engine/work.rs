//! The work folder `OUT.partial/` of one run: created, locked and probed before any work;
//! chunks loaded, solved and written; the dataset or shard folder written from it at the end.
use super::GenerateRequest;
use anyhow::{bail, Context};
use generator::config::GeneratorConfig;
use generator::generate::{estimated_pose_count, solve_chunks, Assembly, Plan, Prepared};
use rig::io::chunks::{self, RunInputs, ShardSpec, WorkHeader, WorkPlan};
use rig::io::lock::DirLock;
use rig::SolvedPose;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The lock file inside a work folder (and, after the rename, a shard folder).
pub const LOCK_FILE: &str = ".lock";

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

/// True for the entries a work (or shard) folder may hold: its header, plan, chunks, lock and
/// temporaries of interrupted writes.
fn is_work_entry(name: &str) -> bool {
    name == chunks::HEADER_FILE
        || name == chunks::PLAN_FILE
        || name == LOCK_FILE
        || chunks::parse_chunk_file_name(name).is_some()
        || (name.starts_with('.')
            && (name.ends_with(".tmp") || rig::io::atomic::temp_owner(name).is_some()))
}

/// An open, locked work folder.
pub(super) struct WorkDir {
    path: PathBuf,
    created: bool,
    lock: Option<DirLock>,
}

impl WorkDir {
    /// Creates (or reopens) the work folder, takes its lock and writes and removes a probe
    /// file, so an unwritable folder fails now. A folder of that name that holds anything but
    /// a work folder's files is refused, naming the entry.
    pub(super) fn open(work: &Path) -> anyhow::Result<WorkDir> {
        match std::fs::symlink_metadata(work) {
            Ok(m) if !m.is_dir() => {
                bail!("{}: the work folder's name is taken by something else", work.display())
            }
            Ok(_) => {
                let mut names: Vec<String> = std::fs::read_dir(work)
                    .with_context(|| format!("{}: cannot read", work.display()))?
                    .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
                    .collect();
                names.sort();
                if let Some(n) = names.iter().find(|n| !is_work_entry(n)) {
                    bail!(
                        "{}: not a file of a helperbones work folder: refusing to use {} (move it away)",
                        work.join(n).display(),
                        work.display()
                    );
                }
            }
            Err(_) => {}
        }
        let created = !work.exists();
        std::fs::create_dir_all(work)
            .with_context(|| format!("{}: cannot create the work folder", work.display()))?;
        let mut w = WorkDir { path: work.to_path_buf(), created, lock: None };
        let result = (|| {
            w.lock = Some(DirLock::acquire(
                &work.join(LOCK_FILE),
                &format!("work folder {}", work.display()),
            )?);
            let probe = tempfile::Builder::new()
                .prefix(&rig::io::atomic::temp_prefix("probe"))
                .tempfile_in(work)
                .and_then(|mut f| {
                    use std::io::Write;
                    f.write_all(&[0u8; 4096])?;
                    f.as_file().sync_all()?;
                    Ok(f)
                });
            probe.map(drop).with_context(|| format!("{}: cannot write", work.display()))
        })();
        if let Err(e) = result {
            w.clean_up();
            return Err(e);
        }
        Ok(w)
    }

    /// Removes the work folder after a failure if this run created it and it holds no chunks.
    /// A folder made by an earlier run is left alone (its finished chunks are for the rerun).
    pub(super) fn clean_up(&mut self) {
        if self.created && chunks::list_chunks(&self.path).map(|c| c.is_empty()).unwrap_or(false) {
            self.remove();
        } else {
            self.lock = None;
        }
    }

    /// Removes the work folder's own files, then the folder (a file of someone else's found
    /// there is kept, with the folder).
    fn remove(&mut self) {
        let names: Vec<String> = std::fs::read_dir(&self.path)
            .map(|d| {
                d.filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
                    .collect()
            })
            .unwrap_or_default();
        for n in names.iter().filter(|n| is_work_entry(n) && *n != LOCK_FILE) {
            let _ = std::fs::remove_file(self.path.join(n));
        }
        self.lock = None;
        let _ = std::fs::remove_file(self.path.join(LOCK_FILE));
        let _ = std::fs::remove_dir(&self.path);
    }

    /// Fails unless the file system of the work folder has room for what the run writes: the
    /// chunk files of its share and (without a shard) the dataset, estimated without
    /// compression, minus the chunk files already there.
    pub(super) fn check_free_space(
        &self,
        cfg: &GeneratorConfig,
        lhs_poses: Option<usize>,
        prep: &Prepared,
        shard: Option<ShardSpec>,
    ) -> anyhow::Result<()> {
        let work = &self.path;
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
        let free = rig::io::lock::free_bytes(work)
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

    /// The whole run into the dataset folder: solve through the work folder, write the
    /// dataset, remove the work folder.
    pub(super) fn dataset(
        &mut self,
        prep: &Prepared,
        req: &GenerateRequest,
        plan: Plan,
        progress: &(dyn Fn(u64) + Sync),
    ) -> anyhow::Result<(rig::Dataset, ChunkCounts)> {
        let header = open_work(&self.path, prep, req.config, &plan, &req.mesh_source, None)?;
        // Each chunk goes into the dataset's buffer as it is loaded or solved, so the offsets
        // are held once.
        let all = Mutex::new(Assembly::new(plan.roles.len(), prep.asset.surface.vertex_count()));
        let sink =
            |poses: Vec<SolvedPose>| all.lock().unwrap_or_else(|e| e.into_inner()).add(poses);
        let (_, counts) =
            solve_in_work_dir(&self.path, &header, prep, req.config, &plan, progress, &sink)?;
        let all = all.into_inner().unwrap_or_else(|e| e.into_inner());
        let ds = all.finish(prep, req.config, plan);
        rig::io::dataset_dir::write_dataset_with(req.out, &ds, req.force)
            .with_context(|| format!("writing {}", req.out.display()))?;
        self.remove();
        Ok((ds, counts))
    }

    /// One shard into the shard folder `req.out` (renamed from the work folder when complete).
    pub(super) fn shard(
        &mut self,
        prep: &Prepared,
        req: &GenerateRequest,
        plan: Plan,
        shard: ShardSpec,
        progress: &(dyn Fn(u64) + Sync),
    ) -> anyhow::Result<(usize, ChunkCounts)> {
        let (work, out) = (self.path.clone(), req.out);
        // A finished folder of this very shard is checked and completed, not solved again: its
        // files move back into the work folder.
        if !work.join(chunks::HEADER_FILE).exists() && out.join(chunks::HEADER_FILE).is_file() {
            let key = run_inputs(prep, req.config, &plan).key();
            if let Ok(h) = chunks::read_header(out) {
                if h.key == key && h.shard == Some(shard) {
                    move_work_files(out, &work)?;
                    let _ = std::fs::remove_file(out.join(LOCK_FILE));
                    let _ = std::fs::remove_dir(out);
                }
            }
        }
        if out.exists() && !req.force {
            bail!(
                "{}: holds a shard folder of another run or shard: pass --force to replace it",
                out.display()
            );
        }
        let header = open_work(&work, prep, req.config, &plan, &req.mesh_source, Some(shard))?;
        let (solved, counts) =
            solve_in_work_dir(&work, &header, prep, req.config, &plan, progress, &|p| drop(p))?;
        chunks::sync_dir(&work);
        if out.exists() {
            // --force: the other run's shard folder is retired (only its own files).
            let old = rig::io::staged::temp_dir_beside(out, "old.")?;
            std::fs::remove_dir(&old).with_context(|| format!("{}", old.display()))?;
            std::fs::rename(out, &old)
                .with_context(|| format!("{}: cannot move the old shard aside", out.display()))?;
            std::fs::rename(&work, out)
                .with_context(|| format!("{}: cannot rename", out.display()))?;
            let mut retired = WorkDir { path: old, created: true, lock: None };
            retired.remove();
        } else {
            std::fs::rename(&work, out)
                .with_context(|| format!("{}: cannot rename", out.display()))?;
        }
        self.created = false;
        self.path = out.to_path_buf();
        chunks::sync_dir(rig::io::atomic::parent_of(out));
        self.lock = None;
        Ok((solved, counts))
    }
}

/// Moves the work-folder files of `from` (header, plan, chunks) into `to`.
fn move_work_files(from: &Path, to: &Path) -> anyhow::Result<()> {
    for e in std::fs::read_dir(from).with_context(|| format!("{}: cannot read", from.display()))? {
        let e = e?;
        let name = e.file_name().to_string_lossy().into_owned();
        if is_work_entry(&name) && name != LOCK_FILE && !name.starts_with('.') {
            std::fs::rename(e.path(), to.join(&name)).with_context(|| {
                format!("{}: cannot move to {}", e.path().display(), to.display())
            })?;
        }
    }
    Ok(())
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
    // Absent from static plans, whose hashes stay what they were.
    if let Some(seq) = &plan.sequence {
        p.extend_from_slice(b"sequence");
        p.extend_from_slice(&seq.fps.to_bits().to_le_bytes());
        for f in &seq.frames {
            p.extend_from_slice(&f.clip.to_le_bytes());
            p.extend_from_slice(&f.frame.to_le_bytes());
        }
    }
    RunInputs {
        config_sha256: sha(&serde_json::to_vec(cfg).unwrap_or_default()),
        mesh_sha256: sha(&mesh),
        seed: cfg.sampling.seed,
        holdout_seed: cfg.sampling.holdout_seed,
        plan_sha256: sha(&p),
        tool_version: rig::TOOL_VERSION.to_string(),
        build: crate::build_info::build_id(),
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
        sequence: plan.sequence.clone(),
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
        let here = crate::build_info::current();
        if let Some(by) = old.solved_by.as_ref().filter(|b| b.simd != here.simd) {
            bail!(
                "{}: the work folder's chunks were solved with SIMD level `{}`, this machine's is `{}`: chunks of two levels may differ in their last bits and are never mixed; rerun on a machine of level `{}` or delete {}",
                hpath.display(),
                by.simd,
                here.simd,
                by.simd,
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
        solved_by: Some(crate::build_info::current()),
    };
    chunks::write_header(work, &header)?;
    Ok(header)
}

/// Solves the chunks of this run's share that `work` does not hold yet, writing each one as it
/// finishes, and returns the results of the whole share (loaded and solved).
fn solve_in_work_dir(
    work: &Path,
    header: &WorkHeader,
    prep: &Prepared,
    cfg: &GeneratorConfig,
    plan: &Plan,
    progress: &(dyn Fn(u64) + Sync),
    sink: &(dyn Fn(Vec<SolvedPose>) + Sync),
) -> anyhow::Result<(usize, ChunkCounts)> {
    let key = header.key_bytes().map_err(|e| anyhow::anyhow!("{}: key: {e}", work.display()))?;
    let fpp = header.floats_per_pose;
    let owns = |c: usize| header.shard.is_none_or(|s| s.owns(c));
    for p in chunks::remove_temp_files(work)? {
        eprintln!("warning: removed {} (left by an interrupted write)", p.display());
    }
    let mut have = vec![false; plan.chunks.len()];
    let mut poses_done = 0usize;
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
                poses_done += poses.len();
                sink(poses);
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
    let solved = solve_chunks(prep, cfg, plan, &todo, progress, &|c, poses: Vec<SolvedPose>| {
        chunks::write_chunk(work, &key, c, fpp, &poses)?;
        done.lock().unwrap_or_else(|e| e.into_inner()).push((c, poses.len()));
        sink(poses);
        Ok::<(), rig::FormatError>(())
    });
    let done = done.into_inner().unwrap_or_else(|e| e.into_inner());
    if let Err(e) = solved {
        bail!(
            "{} (the solve stopped; {} finished chunks are kept in {}: rerun the same command to resume)",
            rig::error_chain(&e),
            counts.loaded + done.len(),
            work.display()
        );
    }
    counts.solved = done.len();
    counts.recomputed = done.iter().filter(|(c, _)| bad[*c]).count();
    poses_done += done.iter().map(|(_, n)| n).sum::<usize>();
    Ok((poses_done, counts))
}
