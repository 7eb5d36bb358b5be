//! `helperbones verify run.json`: redo a recorded run from scratch in a temporary folder and check
//! that every input still has its recorded hash and every output comes out with its recorded
//! hash (outputs that carry timings, marked volatile, are listed but not compared).
use super::manifest::Manifest;
use super::run::{run_pipeline, RunOptions, RunRecord};
use rig::io::atomic::sha256_file;
use std::path::{Path, PathBuf};

/// The outcome of a verification.
#[derive(Clone, Debug, Default)]
pub struct VerifyReport {
    /// Outputs whose hash matched.
    pub matched: usize,
    /// Volatile outputs (timings), not compared.
    pub volatile: Vec<String>,
    /// Inputs whose file changed or disappeared since the run: `(path, problem)`.
    pub changed_inputs: Vec<(String, String)>,
    /// Outputs that differ: `(path, recorded, redone)` (`"missing"` when absent).
    pub mismatches: Vec<(String, String, String)>,
    /// Outputs whose file in the run folder, as it is on disk now, is not the one `run.json`
    /// records (tampered, truncated, removed): `(path, problem)`.
    pub on_disk: Vec<(String, String)>,
    /// Wall time of the redo (s).
    pub seconds: f64,
    /// The build, SIMD level and CPU features that made the recorded run (`None` for a record
    /// of an older build) and those of this redo: printed when outputs differ.
    pub recorded_build: Option<rig::io::chunks::BuildInfo>,
    pub this_build: Option<rig::io::chunks::BuildInfo>,
}

impl VerifyReport {
    pub fn passed(&self) -> bool {
        self.changed_inputs.is_empty() && self.mismatches.is_empty() && self.on_disk.is_empty()
    }
}

/// Redoes the run recorded in `run_json` in a fresh temporary folder (or in `keep`, which must
/// not exist yet or be empty) and compares every hash.
pub fn verify(
    run_json: &Path,
    threads: Option<usize>,
    keep: Option<&Path>,
    verbose: bool,
) -> anyhow::Result<VerifyReport> {
    let record = RunRecord::load(run_json)?;
    let manifest = Manifest::from_json(&record.configuration, run_json)?;
    let mut report = VerifyReport {
        recorded_build: record.build.clone(),
        this_build: Some(crate::build_info::current()),
        ..Default::default()
    };
    for (path, hash) in &record.inputs {
        match sha256_file(Path::new(path)) {
            Ok(h) if &h == hash => {}
            Ok(h) => {
                report.changed_inputs.push((path.clone(), format!("sha256 {h}, recorded {hash}")))
            }
            Err(e) => {
                report.changed_inputs.push((path.clone(), format!("{:#}", anyhow::Error::from(e))))
            }
        }
    }
    // The deliverables as they are on disk now: every recorded output, volatile ones included
    // (their bytes are recorded too; only a redo may give other timings).
    let run_dir = run_json.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    for (path, hash) in &record.outputs {
        if !rig::io::atomic::is_safe_relative(path) {
            report.on_disk.push((path.clone(), "not a path inside the run folder".into()));
            continue;
        }
        match sha256_file(&run_dir.join(path)) {
            Ok(h) if &h == hash => {}
            Ok(h) => {
                report.on_disk.push((path.clone(), format!("sha256 {h}, run.json records {hash}")))
            }
            Err(e) => report.on_disk.push((path.clone(), format!("{:#}", anyhow::Error::from(e)))),
        }
    }
    if !report.changed_inputs.is_empty() {
        return Ok(report);
    }
    let tmp;
    let out: PathBuf = match keep {
        Some(k) => k.to_path_buf(),
        None => {
            tmp = tempfile::Builder::new().prefix("helperbones-verify-").tempdir()?;
            tmp.path().to_path_buf()
        }
    };
    let opts = RunOptions {
        out: out.clone(),
        threads,
        force: true,
        stages: record.stages.iter().map(|s| s.name.clone()).collect(),
        verbose,
        record: "run.json".into(),
    };
    // The manifest's hash was checked above; the redo runs from the recorded configuration.
    let redo = run_pipeline(&manifest, None, Path::new(&record.base_dir), &opts)?;
    report.seconds = redo.seconds;
    let volatile: std::collections::BTreeSet<&String> =
        record.stages.iter().flat_map(|s| s.volatile.iter()).collect();
    for (path, hash) in &record.outputs {
        if volatile.contains(path) {
            report.volatile.push(path.clone());
            continue;
        }
        match redo.outputs.get(path) {
            Some(h) if h == hash => report.matched += 1,
            Some(h) => report.mismatches.push((path.clone(), hash.clone(), h.clone())),
            None => report.mismatches.push((path.clone(), hash.clone(), "missing".into())),
        }
    }
    for path in redo.outputs.keys() {
        if !record.outputs.contains_key(path) {
            report.mismatches.push((path.clone(), "missing".into(), redo.outputs[path].clone()));
        }
    }
    Ok(report)
}
