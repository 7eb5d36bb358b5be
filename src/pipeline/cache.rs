//! Content-keyed stage outputs.
//!
//! A stage's key is the sha256 of the canonical JSON (keys sorted, no spaces) of
//! `{stage, tool_version, build, config, inputs: {upstream stage: digest of its outputs},
//! external: {file: sha256}}`, where `build` is the build identity
//! ([`crate::build_info::build_id`]): a binary built from other sources reruns every stage.
//! The outputs of the last run of each stage are recorded, with their sha256, in
//! `OUT/.cache/STAGE.json`; a stage whose key is unchanged and whose outputs are all present with
//! the recorded hashes is not run again. A stage that runs writes into `OUT/.cache/tmp-STAGE/`,
//! and only when it has succeeded are its files moved into place and its record written (so an
//! interrupted stage leaves no record and runs again).
//!
//! Because downstream keys hash their inputs' *output* hashes, a stage whose config changed but
//! whose output bytes did not leaves the stages after it cached.
use anyhow::Context;
use rig::io::atomic::{sha256_file, sha256_hex, write_atomic};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a stage is, for keying: its name, its output folder and everything it depends on.
#[derive(Debug)]
pub struct StageSpec<'a> {
    /// Stage name: `generate`, `fit`, `controller`, `eval`, `export`, `study`.
    pub name: &'a str,
    /// Output folder relative to the run's folder; stages may share one (they own files, not
    /// folders).
    pub dir: &'a str,
    /// The stage's configuration (its manifest table, defaults filled in).
    pub config: serde_json::Value,
    /// Records of the stages whose outputs it reads.
    pub inputs: Vec<&'a StageRecord>,
    /// Files outside the run folder that it reads (absolute paths).
    pub external: Vec<PathBuf>,
}

/// One stage of one run, as recorded in the cache and in `run.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    pub name: String,
    /// sha256 of the key material (see the module doc).
    pub key: String,
    /// Output folder relative to the run folder.
    pub dir: String,
    /// Every output file (path relative to the run folder, `/`-separated) and its sha256.
    pub outputs: BTreeMap<String, String>,
    /// Outputs that carry timings and so differ between runs: recorded, but left out of the
    /// downstream keys and of `verify`.
    #[serde(default)]
    pub volatile: Vec<String>,
    /// External inputs (absolute path) and their sha256.
    #[serde(default)]
    pub external: BTreeMap<String, String>,
    /// Wall time of the stage's work in this run; 0 when it was cached.
    pub seconds: f64,
    /// Wall time when the outputs were made (equal to `seconds` unless cached).
    pub made_seconds: f64,
    /// True when this run reused the outputs.
    pub cached: bool,
    /// The stage's headline figures (JSON object).
    pub figures: serde_json::Value,
}

impl StageRecord {
    /// sha256 of the canonical JSON of the non-volatile outputs: what downstream keys hash.
    pub fn digest(&self) -> String {
        let stable: BTreeMap<&String, &String> =
            self.outputs.iter().filter(|(k, _)| !self.volatile.contains(k)).collect();
        sha256_hex(canonical_json(&serde_json::to_value(stable).unwrap()).as_bytes())
    }
}

/// Canonical JSON: object keys sorted (serde_json's map is a BTreeMap here), no whitespace,
/// numbers as serde_json prints them (shortest round trip).
pub fn canonical_json(v: &serde_json::Value) -> String {
    fn sort(v: &serde_json::Value) -> serde_json::Value {
        match v {
            serde_json::Value::Object(m) => {
                let sorted: BTreeMap<String, serde_json::Value> =
                    m.iter().map(|(k, v)| (k.clone(), sort(v))).collect();
                serde_json::Value::Object(sorted.into_iter().collect())
            }
            serde_json::Value::Array(a) => serde_json::Value::Array(a.iter().map(sort).collect()),
            x => x.clone(),
        }
    }
    serde_json::to_string(&sort(v)).unwrap()
}

/// The key of a stage, and the external inputs' hashes.
pub fn stage_key(spec: &StageSpec) -> anyhow::Result<(String, BTreeMap<String, String>)> {
    let mut external = BTreeMap::new();
    for p in &spec.external {
        let h = sha256_file(p).with_context(|| format!("stage `{}`: input file", spec.name))?;
        external.insert(p.to_string_lossy().into_owned(), h);
    }
    let inputs: BTreeMap<&str, String> =
        spec.inputs.iter().map(|r| (r.name.as_str(), r.digest())).collect();
    let material = serde_json::json!({
        "stage": spec.name,
        "tool_version": rig::TOOL_VERSION,
        "build": crate::build_info::build_id(),
        "config": spec.config,
        "inputs": inputs,
        "external": external,
    });
    Ok((sha256_hex(canonical_json(&material).as_bytes()), external))
}

/// What a stage's work returns: its headline figures and which of its files carry timings.
#[derive(Debug, Default)]
pub struct StageOutput {
    /// Headline figures, a JSON object.
    pub figures: serde_json::Value,
    /// Files (relative to the stage folder) that differ between runs (timings).
    pub volatile: Vec<String>,
}

/// The cache folder of a run folder.
pub fn cache_dir(out: &Path) -> PathBuf {
    out.join(".cache")
}

fn record_path(out: &Path, name: &str) -> PathBuf {
    cache_dir(out).join(format!("{name}.json"))
}

/// A stage record's bytes, if they are one.
pub fn parse_record(bytes: &[u8]) -> Option<StageRecord> {
    serde_json::from_slice(bytes).ok()
}

/// The recorded outputs of `name` in `out`, if its record exists and reads. A record naming
/// an output outside `OUT/DIR/` (absolute, `..`, not under its own folder) is not trusted: a
/// warning is printed, its unsafe entries are dropped and it is marked so that the stage
/// reruns (`key` cleared).
pub fn load_record(out: &Path, name: &str) -> Option<StageRecord> {
    let path = record_path(out, name);
    let bytes = rig::io::input::read_input_limited(&path, 1 << 28, "a stage record").ok()?;
    let mut r = parse_record(&bytes)?;
    let inside = |rel: &str| {
        rig::io::atomic::is_safe_relative(rel)
            && (r.dir.is_empty() || rel.starts_with(&format!("{}/", r.dir)))
    };
    let bad: Vec<String> = r.outputs.keys().filter(|k| !inside(k)).cloned().collect();
    if !rig::io::atomic::is_safe_relative(&r.dir) && !r.dir.is_empty() {
        eprintln!(
            "warning: {}: dir {:?} is not a folder inside the run: record ignored, the stage reruns",
            path.display(),
            r.dir
        );
        return None;
    }
    if !bad.is_empty() {
        eprintln!(
            "warning: {}: output {:?} is not inside {}: record not trusted, the stage reruns",
            path.display(),
            bad[0],
            out.join(&r.dir).display()
        );
        for k in &bad {
            r.outputs.remove(k);
        }
        r.key.clear();
    }
    Some(r)
}

/// True if every recorded output exists and every non-volatile one has its recorded hash.
fn outputs_intact(out: &Path, r: &StageRecord) -> bool {
    r.outputs.iter().all(|(rel, h)| {
        let p = out.join(rel);
        if r.volatile.contains(rel) {
            p.is_file()
        } else {
            sha256_file(&p).map(|x| &x == h).unwrap_or(false)
        }
    })
}

/// Runs the stage unless its outputs for this key are already in `out`. `work` gets an empty
/// folder to write the stage's files into (they are moved under `OUT/DIR/` afterwards).
pub fn run_stage(
    out: &Path,
    spec: &StageSpec,
    force: bool,
    work: impl FnOnce(&Path) -> anyhow::Result<StageOutput>,
) -> anyhow::Result<StageRecord> {
    let (key, external) = stage_key(spec)?;
    if !force {
        if let Some(old) = load_record(out, spec.name) {
            if old.key == key && old.dir == spec.dir && outputs_intact(out, &old) {
                return Ok(StageRecord { seconds: 0.0, cached: true, external, ..old });
            }
        }
    }
    let cache = cache_dir(out);
    std::fs::create_dir_all(&cache)
        .with_context(|| format!("{}: cannot create", cache.display()))?;
    let tmp = cache.join(format!("tmp-{}", spec.name));
    if std::fs::symlink_metadata(&tmp).is_ok() {
        // The run's own scratch folder (under `.cache/`, locked by this run).
        if std::fs::symlink_metadata(&tmp).is_ok_and(|m| m.file_type().is_symlink()) {
            std::fs::remove_file(&tmp)
        } else {
            std::fs::remove_dir_all(&tmp)
        }
        .with_context(|| format!("{}: cannot remove", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("{}: cannot create", tmp.display()))?;
    let start = Instant::now();
    let result = work(&tmp).with_context(|| format!("stage `{}`", spec.name))?;
    let seconds = start.elapsed().as_secs_f64();

    // Retire the previous outputs (record first, so that a crash here means "run again").
    // Only paths inside OUT/DIR/ (see `load_record`), and only regular files, are removed.
    let old = load_record(out, spec.name);
    let _ = std::fs::remove_file(record_path(out, spec.name));
    let dest = out.join(spec.dir);
    let mut files = Vec::new();
    list_files(&tmp, Path::new(""), &mut files)?;
    files.sort();
    let old_outputs: std::collections::BTreeSet<String> =
        old.iter().flat_map(|o| o.outputs.keys().cloned()).collect();
    for rel in &files {
        let rel_s = rel.iter().map(|c| c.to_string_lossy()).collect::<Vec<_>>().join("/");
        let key_rel =
            if spec.dir.is_empty() { rel_s.clone() } else { format!("{}/{}", spec.dir, rel_s) };
        let to = dest.join(rel);
        if std::fs::symlink_metadata(&to).is_ok() && !old_outputs.contains(&key_rel) {
            anyhow::bail!(
                "{}: not written by an earlier run of stage `{}`: refusing to replace it (move it away)",
                to.display(),
                spec.name
            );
        }
    }
    for rel in &old_outputs {
        let p = out.join(rel);
        if std::fs::symlink_metadata(&p).is_ok_and(|m| m.is_file() || m.file_type().is_symlink()) {
            let _ = std::fs::remove_file(&p);
        }
    }
    let mut outputs = BTreeMap::new();
    let mut volatile = Vec::new();
    for rel in &files {
        let to = dest.join(rel);
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("{}: cannot create", parent.display()))?;
        }
        std::fs::rename(tmp.join(rel), &to)
            .with_context(|| format!("{}: cannot move into place", to.display()))?;
        let rel_s = rel.iter().map(|c| c.to_string_lossy()).collect::<Vec<_>>().join("/");
        let key_rel =
            if spec.dir.is_empty() { rel_s.clone() } else { format!("{}/{}", spec.dir, rel_s) };
        outputs.insert(key_rel.clone(), sha256_file(&to)?);
        if result.volatile.contains(&rel_s) {
            volatile.push(key_rel);
        }
    }
    let _ = std::fs::remove_dir_all(&tmp);
    let record = StageRecord {
        name: spec.name.to_string(),
        key,
        dir: spec.dir.to_string(),
        outputs,
        volatile,
        external,
        seconds,
        made_seconds: seconds,
        cached: false,
        figures: result.figures,
    };
    let path = record_path(out, spec.name);
    write_atomic(&path, serde_json::to_string_pretty(&record)?.as_bytes())?;
    Ok(record)
}

fn list_files(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> anyhow::Result<()> {
    let dir = root.join(rel);
    for e in std::fs::read_dir(&dir).with_context(|| format!("{}: cannot list", dir.display()))? {
        let e = e?;
        let r = rel.join(e.file_name());
        if e.file_type()?.is_dir() {
            list_files(root, &r, out)?;
        } else {
            out.push(r);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    fn spec<'a>(
        name: &'a str,
        dir: &'a str,
        config: serde_json::Value,
        inputs: Vec<&'a StageRecord>,
    ) -> StageSpec<'a> {
        StageSpec { name, dir, config, inputs, external: vec![] }
    }

    #[test]
    fn rerun_does_no_work_and_change_reruns_downstream_only() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path();
        let runs = Cell::new(0);
        let write = |dir: &Path, name: &str, text: String| -> anyhow::Result<StageOutput> {
            runs.set(runs.get() + 1);
            std::fs::write(dir.join(name), text)?;
            Ok(StageOutput::default())
        };
        let a = run_stage(out, &spec("a", "a", serde_json::json!({"n": 1}), vec![]), false, |d| {
            write(d, "x.txt", "1".into())
        })
        .unwrap();
        let b =
            run_stage(out, &spec("b", "b", serde_json::json!({"m": 1}), vec![&a]), false, |d| {
                write(d, "y.txt", "b1".into())
            })
            .unwrap();
        assert_eq!(runs.get(), 2);
        assert!(!a.cached && !b.cached);
        assert_eq!(a.outputs.keys().collect::<Vec<_>>(), vec!["a/x.txt"]);

        // Nothing changed: nothing runs.
        let a2 = run_stage(out, &spec("a", "a", serde_json::json!({"n": 1}), vec![]), false, |d| {
            write(d, "x.txt", "1".into())
        })
        .unwrap();
        let b2 =
            run_stage(out, &spec("b", "b", serde_json::json!({"m": 1}), vec![&a2]), false, |d| {
                write(d, "y.txt", "b1".into())
            })
            .unwrap();
        assert_eq!(runs.get(), 2);
        assert!(a2.cached && b2.cached);
        assert_eq!(a2.key, a.key);

        // Change b's config: b reruns, a does not.
        let a3 = run_stage(out, &spec("a", "a", serde_json::json!({"n": 1}), vec![]), false, |d| {
            write(d, "x.txt", "1".into())
        })
        .unwrap();
        let b3 =
            run_stage(out, &spec("b", "b", serde_json::json!({"m": 2}), vec![&a3]), false, |d| {
                write(d, "z.txt", "b2".into())
            })
            .unwrap();
        assert_eq!(runs.get(), 3);
        assert!(a3.cached && !b3.cached);
        assert!(!out.join("b/y.txt").exists(), "old outputs of b are retired");
        assert!(out.join("b/z.txt").exists());

        // A tampered output is detected and rebuilt.
        std::fs::write(out.join("a/x.txt"), "tampered").unwrap();
        let a4 = run_stage(out, &spec("a", "a", serde_json::json!({"n": 1}), vec![]), false, |d| {
            write(d, "x.txt", "1".into())
        })
        .unwrap();
        assert!(!a4.cached);
        assert_eq!(std::fs::read_to_string(out.join("a/x.txt")).unwrap(), "1");
    }

    #[test]
    fn failed_stage_leaves_no_record() {
        let t = tempfile::tempdir().unwrap();
        let r = run_stage(t.path(), &spec("a", "a", serde_json::json!({}), vec![]), false, |_| {
            anyhow::bail!("boom")
        });
        assert!(format!("{:#}", r.unwrap_err()).contains("stage `a`: boom"));
        assert!(load_record(t.path(), "a").is_none());
    }

    #[test]
    fn canonical_json_sorts_keys() {
        let v: serde_json::Value =
            serde_json::from_str(r#"{"b": 1, "a": {"d": [1, 2.5], "c": null}}"#).unwrap();
        assert_eq!(canonical_json(&v), r#"{"a":{"c":null,"d":[1,2.5]},"b":1}"#);
    }
}
