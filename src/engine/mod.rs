//! The generation engine: the resumable, shardable work folder between the generator's solve
//! (`generator`, no I/O) and the dataset writer (`rig::io`). `helperbones generate` and the
//! pipeline's generate stage both call [`generate`]; `helperbones merge` calls [`merge()`].
//!
//! Every finished chunk of poses lands on disk at once (see [`rig::io::chunks`]) in a work
//! folder beside the output, `OUT.partial/`, whose `header.json` records the sha256 of the
//! inputs (config, mesh, seeds, plan, tool version). A rerun with the same arguments loads the
//! finished chunks, solves only the missing ones and writes the same bytes as an uninterrupted
//! run; then the work folder is removed. A rerun with other inputs refuses the folder, naming
//! what differs. A torn or corrupt chunk file is recomputed, with a warning.
//!
//! With a shard `i/n`, only the chunks `c` with `c % n == i` are solved and, when they are all
//! done, `OUT.partial/` is renamed to `OUT/` (a shard folder: header, plan, chunk files);
//! [`merge()`] turns the `n` shard folders into the dataset. Rerunning a shard whose folder is
//! complete checks its chunks and solves only the damaged or missing ones.
//!
//! Before any meshing or solve ([`generate`] calls `prepare` only then): the output is checked
//! ([`rig::io::staged::check_output_dir`]: an existing dataset is replaced only with `force`,
//! a foreign folder never), the work folder is created and locked, a probe file is written and
//! removed; after meshing, the free space is compared with an estimate of what the run writes.
mod merge;
mod work;

pub use merge::merge;
pub use work::{run_inputs, work_dir, ChunkCounts};

use anyhow::bail;
use generator::config::GeneratorConfig;
use generator::generate::Prepared;
use rig::io::chunks::ShardSpec;
use rig::io::staged::{check_output_dir, OutputKind};
use std::path::Path;

/// What to generate.
#[derive(Clone, Debug)]
pub struct GenerateRequest<'a> {
    /// The generator configuration (validated by the caller).
    pub config: &'a GeneratorConfig,
    /// A Latin-hypercube run of this many training poses instead of the config's sampling.
    pub lhs_poses: Option<usize>,
    /// The dataset folder (with `shard`: the shard folder).
    pub out: &'a Path,
    /// Where the limb came from, for the work folder's header ("built-in DragonLeg", a path).
    pub mesh_source: String,
    /// Solve only this shard of the chunks.
    pub shard: Option<ShardSpec>,
    /// Replace an existing dataset (or shard folder of another run) at `out`.
    pub force: bool,
}

/// What [`generate`] made.
#[derive(Debug)]
pub enum Generated {
    /// The whole dataset, written to `out`.
    Dataset(Box<rig::Dataset>, ChunkCounts),
    /// One shard folder: its pose count.
    Shard(usize, ChunkCounts),
}

/// The whole run (see the module doc): checks `out`, creates and locks the work folder, calls
/// `prepare` (the meshing), then plans, solves through the work folder and writes the dataset
/// or the shard folder. `progress` is called with the number of poses finished (loaded or
/// solved) as they finish. On failure the work folder is removed if this call created it and
/// it holds no finished chunk.
pub fn generate(
    req: &GenerateRequest,
    prepare: impl FnOnce() -> anyhow::Result<Prepared>,
    progress: &(dyn Fn(u64) + Sync),
) -> anyhow::Result<(Prepared, Generated)> {
    check_out(req.out, req.shard, req.force)?;
    let work = work_dir(req.out)?;
    let mut w = work::WorkDir::open(&work)?;
    let result = (|| {
        let prep = prepare()?;
        w.check_free_space(req.config, req.lhs_poses, &prep, req.shard)?;
        let plan = generator::generate::plan(req.config, &prep.asset.skeleton, req.lhs_poses)?;
        let generated = match req.shard {
            None => {
                let (ds, counts) = w.dataset(&prep, req, plan, progress)?;
                Generated::Dataset(Box::new(ds), counts)
            }
            Some(shard) => {
                let (n, counts) = w.shard(&prep, req, plan, shard, progress)?;
                Generated::Shard(n, counts)
            }
        };
        Ok((prep, generated))
    })();
    if result.is_err() {
        w.clean_up();
    }
    result
}

/// Refuses an output this run must not replace: a foreign folder (naming its first entry), a
/// dataset without `force`, a shard folder where a dataset goes (or the reverse).
fn check_out(out: &Path, shard: Option<ShardSpec>, force: bool) -> anyhow::Result<()> {
    let existing = check_output_dir(out)?;
    match (&existing.kind, shard) {
        (OutputKind::Empty, _) => Ok(()),
        (OutputKind::Dataset, None) if force => Ok(()),
        (OutputKind::Dataset, None) => bail!(
            "{}: holds a dataset already: pass --force to replace it (only the files its dataset.json lists are replaced)",
            out.display()
        ),
        // A shard folder of the same shard is resumed or replaced; `work` checks its key.
        (OutputKind::Shard, Some(_)) => Ok(()),
        (OutputKind::Shard, None) => bail!(
            "{}: is a shard folder of `generate --shard`: merge it with `helperbones merge`, or choose another --out",
            out.display()
        ),
        (OutputKind::Dataset, Some(_)) => bail!(
            "{}: holds a dataset, not a shard folder: choose another --out for the shard",
            out.display()
        ),
        (OutputKind::Command(c), _) => bail!(
            "{}: holds the output of `helperbones {c}`, not a dataset: choose another --out",
            out.display()
        ),
    }
}

/// The summary line of a generated dataset (the CLI's and the pipeline's).
pub fn summary_figures(ds: &rig::Dataset) -> serde_json::Value {
    let (train, validation, test) = ds.role_counts();
    let not_converged = ds.status.iter().filter(|s| !s.converged).count();
    let inverted: u64 = ds.status.iter().map(|s| s.inverted as u64).sum();
    let max_residual = ds.status.iter().map(|s| s.residual).fold(0.0, f64::max);
    let iterations: u64 = ds.status.iter().map(|s| s.iterations as u64).sum();
    serde_json::json!({
        "examples": ds.example_count(), "train": train, "validation": validation, "test": test,
        "vertices": ds.vertex_count(), "triangles": ds.bind.triangle_count(), "dofs": ds.dof_count(),
        "height": ds.bind.height(), "not_converged": not_converged, "inverted_elements": inverted,
        "max_residual": max_residual, "mean_iterations": iterations as f64 / ds.example_count().max(1) as f64,
    })
}
