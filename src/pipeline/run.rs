//! Runs the stages in order and writes `run.json`.
//!
//! Stage graph (folder under the run folder, inputs):
//!
//! | stage | folder | reads |
//! |---|---|---|
//! | `generate` | `dataset/` | `[generator]` (+ the files it names) |
//! | `fit` | `fit/` | `dataset/` |
//! | `controller` | `rig/` | `dataset/`, `fit/` |
//! | `eval` | `rig/` (`eval.json` beside the rig) | `dataset/`, `rig/` |
//! | `export` | `export/` | `rig/` |
//! | `study` (optional) | `study/` | `dataset/` |
use super::cache::{run_stage, StageRecord, StageSpec};
use super::manifest::Manifest;
use super::{stages, study};
use anyhow::Context;
use rig::io::atomic::{sha256_file, write_atomic};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A stage of the pipeline (see the module doc's graph).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    Generate,
    Fit,
    Controller,
    Eval,
    Export,
    Study,
}

/// Every stage, in order.
pub const ALL_STAGES: [Stage; 6] =
    [Stage::Generate, Stage::Fit, Stage::Controller, Stage::Eval, Stage::Export, Stage::Study];

impl Stage {
    /// Its name in `--stages`, `run.json` and the cache: `generate`, `fit`, ...
    pub fn name(self) -> &'static str {
        match self {
            Stage::Generate => "generate",
            Stage::Fit => "fit",
            Stage::Controller => "controller",
            Stage::Eval => "eval",
            Stage::Export => "export",
            Stage::Study => "study",
        }
    }

    /// The stage named `name`.
    pub fn parse(name: &str) -> Option<Stage> {
        ALL_STAGES.into_iter().find(|s| s.name() == name)
    }

    /// The stages whose outputs it reads.
    pub fn upstream(self) -> &'static [Stage] {
        match self {
            Stage::Generate => &[],
            Stage::Fit => &[Stage::Generate],
            Stage::Controller => &[Stage::Generate, Stage::Fit],
            Stage::Eval => &[Stage::Generate, Stage::Controller],
            Stage::Export => &[Stage::Controller],
            Stage::Study => &[Stage::Generate],
        }
    }

    /// Its output folder under the run folder.
    pub fn folder(self) -> &'static str {
        match self {
            Stage::Generate => "dataset",
            Stage::Fit => "fit",
            Stage::Controller | Stage::Eval => "rig",
            Stage::Export => "export",
            Stage::Study => "study",
        }
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How to run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// The run folder.
    pub out: PathBuf,
    /// Worker threads (`None`: rayon's default, one per core). Outputs do not depend on it.
    pub threads: Option<usize>,
    /// Rerun every stage even when its outputs are cached.
    pub force: bool,
    /// Stages to run, in order (a subset of [`ALL_STAGES`]; upstream stages a selected stage
    /// reads are added).
    pub stages: Vec<String>,
    /// Print progress lines on stderr.
    pub verbose: bool,
    /// File name of the run record in `out`: `run.json` (`helperbones study` writes
    /// `study-run.json`, so that it can share a run folder and its cached dataset).
    pub record: String,
}

impl RunOptions {
    /// The stages `helperbones run` runs for `manifest`: all five, and the study when
    /// `[study] enabled = true`.
    pub fn default_stages(manifest: &Manifest) -> Vec<String> {
        let mut s: Vec<String> = ALL_STAGES[..5].iter().map(|s| s.name().to_string()).collect();
        if manifest.study.enabled {
            s.push("study".into());
        }
        s
    }
}

/// A file read or written, with its sha256.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FileHash {
    pub path: String,
    pub sha256: String,
}

/// `run.json`: everything needed to redo the run and check it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunRecord {
    /// `helperbones.run`.
    pub schema: String,
    /// Schema version, 1.
    pub version: u32,
    pub tool_version: String,
    /// The build identity, SIMD level and CPU features of the binary that ran (absent in the
    /// records of older builds); every stage's key holds the build identity.
    #[serde(default)]
    pub build: Option<rig::io::chunks::BuildInfo>,
    /// `git rev-parse HEAD` in the manifest's folder, when it works.
    pub git_commit: Option<String>,
    /// The manifest file, if the run came from one.
    pub manifest: Option<FileHash>,
    /// Folder against which relative paths in the configuration are resolved (absolute).
    pub base_dir: String,
    /// Worker threads used (informational: outputs do not depend on it).
    pub threads: usize,
    /// The whole configuration, defaults filled in.
    pub configuration: serde_json::Value,
    /// sha256 of every input file (the manifest and the files stages read).
    pub inputs: BTreeMap<String, String>,
    /// sha256 of every output file (paths relative to the run folder).
    pub outputs: BTreeMap<String, String>,
    /// Per-stage records: key, outputs, timings, figures.
    pub stages: Vec<StageRecord>,
    /// Headline figures (from the stages' figures).
    pub figures: serde_json::Value,
    /// Wall time of the whole run (s).
    pub seconds: f64,
    /// False when every stage was cached.
    pub work_done: bool,
}

impl RunRecord {
    /// Reads `run.json`.
    pub fn load(path: &Path) -> anyhow::Result<RunRecord> {
        let bytes = rig::io::input::read_input(path)?;
        let r: RunRecord = serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: not a run record", path.display()))?;
        if r.schema != "helperbones.run" || r.version != 1 {
            anyhow::bail!(
                "{}: schema: expected helperbones.run version 1, found {} version {}",
                path.display(),
                r.schema,
                r.version
            );
        }
        Ok(r)
    }
}

/// `git rev-parse HEAD` in `dir`, or `None`.
pub fn git_commit(dir: &Path) -> Option<String> {
    let out = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(dir)
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let s = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (s.len() == 40 && s.bytes().all(|b| b.is_ascii_hexdigit())).then_some(s)
}

/// The stages to run, closed under "reads", in pipeline order.
fn closure(selected: &[String]) -> anyhow::Result<Vec<Stage>> {
    let mut want = std::collections::BTreeSet::new();
    fn add(s: Stage, want: &mut std::collections::BTreeSet<Stage>) {
        if want.insert(s) {
            for &u in s.upstream() {
                add(u, want);
            }
        }
    }
    for name in selected {
        let Some(s) = Stage::parse(name) else {
            let names: Vec<&str> = ALL_STAGES.iter().map(|s| s.name()).collect();
            anyhow::bail!("unknown stage `{name}`: expected one of {}", names.join(", "));
        };
        add(s, &mut want);
    }
    Ok(ALL_STAGES.iter().copied().filter(|s| want.contains(s)).collect())
}

/// Refuses a run folder that holds anything but a run's own files (`run.json`, `.cache/`, the
/// stage folders): a folder of the user's is never written into.
fn check_run_folder(out: &Path) -> anyhow::Result<()> {
    let Ok(entries) = std::fs::read_dir(out) else {
        if out.exists() && !out.is_dir() {
            anyhow::bail!("{}: exists and is not a directory", out.display());
        }
        return Ok(());
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect();
    names.sort();
    if names.is_empty() || names.iter().any(|n| n == ".cache") {
        return Ok(());
    }
    anyhow::bail!(
        "{}: not written by helperbones run: refusing to use {} as a run folder (it holds files of its own; choose a new or empty --out)",
        out.join(&names[0]).display(),
        out.display()
    )
}

/// Runs the selected stages of `manifest` into `opts.out` and writes `OUT/run.json`.
/// `manifest_path` (if any) is hashed as an input; `base_dir` resolves relative paths.
pub fn run_pipeline(
    manifest: &Manifest,
    manifest_path: Option<&Path>,
    base_dir: &Path,
    opts: &RunOptions,
) -> anyhow::Result<RunRecord> {
    let pool = crate::threads::pool(opts.threads)?;
    pool.install(|| {
        run_in_pool(manifest, manifest_path, base_dir, opts, pool.current_num_threads())
    })
}

fn run_in_pool(
    manifest: &Manifest,
    manifest_path: Option<&Path>,
    base_dir: &Path,
    opts: &RunOptions,
    threads: usize,
) -> anyhow::Result<RunRecord> {
    let start = Instant::now();
    let out = opts.out.as_path();
    check_run_folder(out)?;
    let cache = super::cache::cache_dir(out);
    std::fs::create_dir_all(&cache)
        .with_context(|| format!("{}: cannot create the run folder", out.display()))?;
    let _lock = rig::io::lock::DirLock::acquire(
        &cache.join("lock"),
        &format!("run folder {}", out.display()),
    )?;
    let base_dir = std::fs::canonicalize(base_dir).unwrap_or_else(|_| base_dir.to_path_buf());
    // `[fitter] keep_skin` resolved against the manifest's folder for the stages that fit; the
    // keys hash the manifest as written and the file's content.
    let resolved = Manifest {
        fitter: stages::resolve_fitter(&manifest.fitter, &base_dir),
        ..manifest.clone()
    };
    let fit_inputs: Vec<PathBuf> = resolved.fitter.keep_skin.iter().map(PathBuf::from).collect();
    let order = closure(&opts.stages)?;
    let mut done: BTreeMap<Stage, StageRecord> = BTreeMap::new();
    for (n, &stage) in order.iter().enumerate() {
        let name = stage.name();
        let inputs: Vec<&StageRecord> = stage.upstream().iter().map(|u| &done[u]).collect();
        let dir_of = |s: Stage| out.join(s.folder());
        let (config, external) = match stage {
            Stage::Generate => (
                serde_json::to_value(&manifest.generator)?,
                stages::generator_inputs(&manifest.generator, &base_dir),
            ),
            Stage::Fit => (serde_json::to_value(&manifest.fitter)?, fit_inputs.clone()),
            Stage::Controller => (serde_json::to_value(&manifest.controller)?, vec![]),
            Stage::Eval => (
                serde_json::json!({"eval": manifest.eval, "lbs_weights": manifest.fitter.weights}),
                vec![],
            ),
            Stage::Export => (serde_json::to_value(&manifest.export)?, vec![]),
            Stage::Study => (
                serde_json::json!({"study": manifest.study, "fitter": manifest.fitter, "controller": manifest.controller}),
                fit_inputs.clone(),
            ),
        };
        let spec = StageSpec { name, dir: stage.folder(), config, inputs, external };
        if opts.verbose {
            let what = match stage {
                Stage::Generate => format!(
                    ": {} poses",
                    generator::generate::estimated_pose_count(&manifest.generator, None)
                ),
                _ => String::new(),
            };
            crate::output::note(format!("[{}/{}] {name}{what} ...", n + 1, order.len()));
        }
        let record = run_stage(out, &spec, opts.force, |tmp| match stage {
            Stage::Generate => stages::generate(&manifest.generator, &base_dir, tmp),
            Stage::Fit => stages::fit(&resolved.fitter, &dir_of(Stage::Generate), tmp),
            Stage::Controller => stages::controller(
                &manifest.controller,
                &dir_of(Stage::Generate),
                &dir_of(Stage::Fit),
                tmp,
            ),
            Stage::Eval => stages::eval(
                &manifest.eval,
                &manifest.fitter.weights,
                &dir_of(Stage::Generate),
                &dir_of(Stage::Controller),
                tmp,
            ),
            Stage::Export => stages::export(&manifest.export, &dir_of(Stage::Controller), tmp),
            Stage::Study => study::study_stage(&resolved, &dir_of(Stage::Generate), tmp),
        })?;
        if opts.verbose {
            let totals = stage_totals(stage, &record.figures);
            if record.cached {
                crate::output::note(format!(
                    "      {name}: up to date (key {}), no work{totals}",
                    &record.key[..12]
                ));
            } else {
                crate::output::note(format!(
                    "      {name}: done in {:.2} s, {} files{totals}",
                    record.seconds,
                    record.outputs.len()
                ));
            }
        }
        done.insert(stage, record);
    }
    let stages: Vec<StageRecord> = order.iter().map(|s| done.remove(s).unwrap()).collect();
    let work_done = stages.iter().any(|s| !s.cached);
    if opts.verbose && !work_done {
        crate::output::note(format!(
            "nothing to do: every stage is up to date in {}",
            out.display()
        ));
    }
    let mut inputs = BTreeMap::new();
    let manifest_hash = match manifest_path {
        Some(p) => {
            let h = sha256_file(p)?;
            let abs = std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
            inputs.insert(abs.to_string_lossy().into_owned(), h.clone());
            Some(FileHash { path: abs.to_string_lossy().into_owned(), sha256: h })
        }
        None => None,
    };
    let mut outputs = BTreeMap::new();
    let mut figures = serde_json::Map::new();
    for s in &stages {
        inputs.extend(s.external.clone());
        outputs.extend(s.outputs.clone());
        figures.insert(s.name.clone(), s.figures.clone());
    }
    let record = RunRecord {
        schema: "helperbones.run".into(),
        version: 1,
        tool_version: rig::TOOL_VERSION.into(),
        build: Some(crate::build_info::current()),
        git_commit: git_commit(&base_dir),
        manifest: manifest_hash,
        base_dir: base_dir.to_string_lossy().into_owned(),
        threads,
        configuration: manifest.to_json(),
        inputs,
        outputs,
        stages,
        figures: serde_json::Value::Object(figures),
        seconds: start.elapsed().as_secs_f64(),
        work_done,
    };
    let path = out.join(&opts.record);
    write_atomic(&path, serde_json::to_string_pretty(&record)?.as_bytes())?;
    Ok(record)
}

/// The totals of a finished stage for its end line (`; 36 poses (24 train, ...)`), read from
/// its figures (lengths in mm); empty when the figures lack them.
fn stage_totals(stage: Stage, f: &serde_json::Value) -> String {
    let u = |k: &str| f.get(k).and_then(serde_json::Value::as_u64);
    let x = |k: &str| f.get(k).and_then(serde_json::Value::as_f64);
    let text = match stage {
        Stage::Generate => match (u("examples"), u("train"), u("validation"), u("test")) {
            (Some(e), Some(tr), Some(va), Some(te)) => {
                format!("{e} poses ({tr} train, {va} validation, {te} test)")
            }
            _ => String::new(),
        },
        Stage::Fit => match (u("helpers"), u("examples"), x("rmse_train")) {
            (Some(h), Some(e), Some(r)) => {
                format!("{h} helpers on {e} examples, training RMSE {}", crate::output::mm(r))
            }
            _ => String::new(),
        },
        Stage::Controller => match (u("nonzero_terms"), x("selection_rmse")) {
            (Some(t), Some(r)) => format!(
                "{t} non-zero terms, {} RMSE {}",
                f.get("selection_role").and_then(serde_json::Value::as_str).unwrap_or("selection"),
                crate::output::mm(r)
            ),
            _ => String::new(),
        },
        Stage::Eval => match (u("examples"), x("rmse")) {
            (Some(e), Some(r)) => format!(
                "held-out RMSE {} on {e} test examples",
                crate::output::mm_of_height(r, x("height").unwrap_or(0.0))
            ),
            _ => String::new(),
        },
        Stage::Export => f
            .get("files")
            .and_then(serde_json::Value::as_array)
            .map(|a| a.iter().filter_map(|v| v.as_str()).collect::<Vec<_>>().join(", "))
            .unwrap_or_default(),
        Stage::Study => match u("cells") {
            Some(c) => format!("{c} cells"),
            None => String::new(),
        },
    };
    if text.is_empty() {
        text
    } else {
        format!("; {text}")
    }
}

/// The run's headline figures as `(label, value)` rows: what [`summary`] prints and
/// [`markdown`] tabulates (one reading of the stages' figures for both).
pub fn headline_rows(record: &RunRecord) -> Vec<(String, String)> {
    let f = |stage: &str, key: &str| {
        record
            .figures
            .get(stage)
            .and_then(|s| s.get(key))
            .cloned()
            .unwrap_or(serde_json::Value::Null)
    };
    let int =
        |v: serde_json::Value| v.as_u64().map(|x| x.to_string()).unwrap_or_else(|| "-".into());
    let height = f("eval", "height").as_f64();
    let metres = |v: Option<f64>| match (v, height) {
        (Some(x), Some(h)) if h > 0.0 => {
            format!("{:.2} mm ({:.3} % of the height)", x * 1e3, 100.0 * x / h)
        }
        (Some(x), _) => format!("{:.2} mm", x * 1e3),
        _ => "-".into(),
    };
    let helpers = int(f("fit", "helpers"));
    let mut rows: Vec<(String, String)> = Vec::new();
    let mut row = |k: String, v: String| rows.push((k, v));
    row(
        "examples (train / validation / test)".into(),
        format!(
            "{} ({} / {} / {})",
            int(f("generate", "examples")),
            int(f("generate", "train")),
            int(f("generate", "validation")),
            int(f("generate", "test"))
        ),
    );
    row("vertices".into(), int(f("generate", "vertices")));
    row("height".into(), height.map(|h| format!("{h:.3} m")).unwrap_or_else(|| "-".into()));
    row(
        "helpers, influences per vertex".into(),
        format!("{helpers}, {}", int(f("fit", "influences"))),
    );
    row(format!("held-out RMSE, {helpers} helpers"), metres(f("eval", "rmse").as_f64()));
    row("held-out RMSE, LBS only (H = 0)".into(), metres(f("eval", "rmse_lbs").as_f64()));
    row(format!("held-out max error, {helpers} helpers"), metres(f("eval", "max_error").as_f64()));
    row("held-out max error, LBS only".into(), metres(f("eval", "max_error_lbs").as_f64()));
    row("controller terms (non-zero, all helpers)".into(), int(f("controller", "nonzero_terms")));
    let nc = f("generate", "not_converged").as_u64();
    row("poses not converged".into(), nc.map(|x| x.to_string()).unwrap_or_else(|| "-".into()));
    let count = |k: &str| f("fit", k).as_u64().unwrap_or(0);
    row(
        "training examples fitted".into(),
        format!(
            "{} of {} (skipped: {} not converged, {} with inverted elements; kept: {} not converged, {} with inverted elements)",
            int(f("fit", "examples")),
            int(f("fit", "examples_considered")),
            count("skipped_not_converged"),
            count("skipped_inverted"),
            count("kept_not_converged"),
            count("kept_inverted")
        ),
    );
    rows
}

/// The run's summary for the console: the [`headline_rows`], the time of each stage (this run's,
/// or "cached") and the files written.
pub fn summary(record: &RunRecord, out: &Path) -> String {
    let mut s = String::new();
    let mut row = |k: &str, v: &str| s.push_str(&format!("  {k:<42} {v}\n"));
    for (k, v) in headline_rows(record) {
        row(&k, &v);
    }
    for st in &record.stages {
        let t = if st.cached {
            format!("cached (made in {:.2} s)", st.made_seconds)
        } else {
            format!("{:.2} s", st.seconds)
        };
        row(&format!("time: {}", st.name), &t);
    }
    row("time: total", &format!("{:.2} s", record.seconds));
    let mut paths = vec![out
        .join(if record.stages.iter().any(|s| s.name == "fit") {
            "run.json"
        } else {
            "study-run.json"
        })
        .display()
        .to_string()];
    for st in &record.stages {
        paths.extend(
            st.outputs
                .keys()
                .filter(|p| p.split('/').count() <= 2)
                .map(|p| out.join(p).display().to_string()),
        );
    }
    paths.dedup();
    s.push_str("  wrote:\n");
    for p in paths {
        s.push_str(&format!("    {p}\n"));
    }
    s.trim_end().to_string()
}

/// The run's results as a Markdown table (for the README's "Results" section): the
/// [`headline_rows`] and the times the outputs took to make (also when this run reused them).
pub fn markdown(record: &RunRecord) -> String {
    let mut s = String::from("| | |\n|---|---|\n");
    for (k, v) in headline_rows(record) {
        s.push_str(&format!("| {k} | {v} |\n"));
    }
    let times: Vec<String> =
        record.stages.iter().map(|st| format!("{} {:.1} s", st.name, st.made_seconds)).collect();
    s.push_str(&format!("| wall time ({} threads) | {} |\n", record.threads, times.join(", ")));
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn closure_adds_upstream_in_order() {
        assert_eq!(
            closure(&["eval".into()]).unwrap(),
            vec![Stage::Generate, Stage::Fit, Stage::Controller, Stage::Eval]
        );
        assert_eq!(closure(&["study".into()]).unwrap(), vec![Stage::Generate, Stage::Study]);
        for s in ALL_STAGES {
            assert_eq!(Stage::parse(s.name()), Some(s));
        }
        assert!(closure(&["nope".into()])
            .unwrap_err()
            .to_string()
            .contains("unknown stage `nope`"));
    }
}
