//! `merge`: the shard folders of `generate --shard i/n` into the dataset, with the same bytes
//! as a run on one machine.
//!
//! Checks, before writing anything: every folder is a chunks folder of the same run (same
//! header key; else the error names the folder and what differs), the shards are `0..n` of the
//! same `n`, each exactly once, and together they hold every chunk once, each intact (size,
//! checksum, key, indices), solved under one SIMD level (the headers' `solved_by`; see
//! [`crate::build_info`]). Chunk `c` belongs to shard `c % n`. An existing dataset at `out` is
//! replaced only with `force`; a foreign folder never.
use anyhow::{bail, Context};
use generator::generate::Assembly;
use rig::io::chunks::{self, ShardSpec, WorkHeader};
use rig::io::staged::{check_output_dir, OutputKind};
use std::path::{Path, PathBuf};

/// What [`merge`] wrote: shards, chunks, poses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Merged {
    pub shards: usize,
    pub chunks: usize,
    pub poses: usize,
}

/// Checks the shard folders `shards` (see the module doc) and writes the dataset `out`.
pub fn merge(shards: &[PathBuf], out: &Path, force: bool) -> anyhow::Result<Merged> {
    if shards.is_empty() {
        bail!("merge: no shard folders given");
    }
    match check_output_dir(out)?.kind {
        OutputKind::Empty => {}
        OutputKind::Dataset if force => {}
        OutputKind::Dataset => bail!(
            "{}: holds a dataset already: pass --force to replace it (only the files its dataset.json lists are replaced)",
            out.display()
        ),
        _ => bail!("{}: exists and is not a dataset: choose another --out", out.display()),
    }
    let mut headers: Vec<(PathBuf, WorkHeader)> = Vec::new();
    for dir in shards {
        rig::io::input::check_dir(dir)?;
        let h = chunks::read_header(dir)
            .with_context(|| format!("{}: not a shard folder", dir.display()))?;
        headers.push((dir.clone(), h));
    }
    let (first_dir, first) = &headers[0];
    let spec = |h: &WorkHeader| h.shard.unwrap_or(ShardSpec { index: 0, count: 1 });
    let n = spec(first).count;
    let mut by_index: Vec<Option<usize>> = vec![None; n];
    for (s, (dir, h)) in headers.iter().enumerate() {
        if h.key != first.key {
            bail!(
                "{}: not a shard of the same run as {} ({})",
                dir.display(),
                first_dir.display(),
                h.inputs
                    .differences(
                        &first.inputs,
                        &dir.display().to_string(),
                        &first_dir.display().to_string()
                    )
                    .join("; ")
            );
        }
        let sp = spec(h);
        if sp.count != n {
            bail!(
                "{}: shard {sp} of {} shards, but {} is one of {n}",
                dir.display(),
                sp.count,
                first_dir.display()
            );
        }
        if let Some(other) = by_index[sp.index] {
            bail!(
                "{} and {} are both shard {sp}: the shards must be disjoint",
                headers[other].0.display(),
                dir.display()
            );
        }
        by_index[sp.index] = Some(s);
    }
    // Shards solved under two SIMD levels may differ in their last bits: never mixed.
    let level = |h: &WorkHeader| h.solved_by.as_ref().map(|b| b.simd.clone());
    if let Some((dir, h)) = headers.iter().find(|(_, h)| level(h) != level(first)) {
        let show = |h: &WorkHeader| match &h.solved_by {
            Some(b) => crate::build_info::describe(b),
            None => "no SIMD level recorded".into(),
        };
        bail!(
            "{} and {} were solved with different SIMD code paths ({}: {}; {}: {}): their chunks may differ in their last bits, so the merge would not be the bytes of one machine; solve every shard on machines of one level (rerun the odd shards there)",
            first_dir.display(),
            dir.display(),
            first_dir.display(),
            show(first),
            dir.display(),
            show(h)
        );
    }
    let plan = chunks::read_plan(first_dir, first)?;
    for (c, _) in plan.chunks.iter().enumerate() {
        if by_index[c % n].is_none() {
            bail!(
                "shard {}/{n} is missing (no folder given holds it): chunk {c} and every chunk c with c % {n} == {} are not there",
                c % n,
                c % n
            );
        }
    }
    if let Some(i) = by_index.iter().position(|s| s.is_none()) {
        // A shard with no chunks (n > chunks) still has to be given, so that n is checked.
        bail!("shard {i}/{n} is missing (no folder given holds it)");
    }
    let key =
        first.key_bytes().map_err(|e| anyhow::anyhow!("{}: key: {e}", first_dir.display()))?;
    // Each chunk goes into the dataset's buffer as it is read, so the offsets are held once.
    let mut all = Assembly::new(plan.roles.len(), plan.bind.vertex_count());
    for (dir, h) in &headers {
        let sp = spec(h);
        if h.plan_file_sha256 != first.plan_file_sha256 {
            bail!(
                "{}: plan.json differs from {}'s (sha256 {} vs {})",
                dir.display(),
                first_dir.display(),
                h.plan_file_sha256,
                first.plan_file_sha256
            );
        }
        let files = chunks::list_chunks(dir)?;
        if let Some((c, p)) = files.iter().find(|(c, _)| *c >= plan.chunks.len() || !sp.owns(*c)) {
            bail!(
                "{}: chunk {c} is not shard {sp}'s (chunk c belongs to shard c % {n}): the shards must be disjoint",
                p.display()
            );
        }
        let mut have = vec![false; plan.chunks.len()];
        for (c, path) in files {
            let poses = chunks::read_chunk(&path, &key, c, &plan.chunks[c], h.floats_per_pose)
                .with_context(|| {
                    format!("shard {sp}: rerun `helperbones generate --shard {sp}` for it")
                })?;
            have[c] = true;
            all.add(poses);
        }
        if let Some(c) = (0..plan.chunks.len()).find(|&c| sp.owns(c) && !have[c]) {
            bail!(
                "{}: chunk {c} ({}) is missing: shard {sp} did not finish; rerun `helperbones generate --shard {sp}` for it",
                dir.display(),
                chunks::chunk_file_name(c)
            );
        }
    }
    let k = plan.roles.len();
    let ds = all.into_dataset(
        plan.bind,
        plan.skeleton,
        plan.provenance,
        plan.poses,
        plan.roles,
        plan.sequence,
    );
    rig::io::dataset_dir::write_dataset_with(out, &ds, force)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(Merged { shards: n, chunks: first.chunks, poses: k })
}
