//! Output folders: what a command may replace, and writing a whole folder atomically.
//!
//! A folder is written by [`StagedDir`]: the files go into an exclusive temporary folder beside
//! the output (`.NAME.hbtmp.PID.HOST.RANDOM`, see [`crate::io::atomic`]), and only when all of
//! them are complete is it renamed into place. A failure, or a drop without
//! [`StagedDir::commit`], removes the temporary folder, so an error leaves no output behind; a
//! SIGKILL leaves the temporary, which the next command writing in that folder removes
//! ([`crate::io::atomic::remove_stale_temps`]).
//!
//! **What may be replaced.** An existing output folder is replaced only when everything in it
//! was written by this program, as its own record says ([`check_output_dir`]):
//! - a folder written by a command (`fit`, `controller`, `eval`, ...) holds
//!   [`OUTPUT_MARKER`], which lists each file with its size and sha256;
//! - a dataset folder holds `dataset.json`, a valid `helperbones.dataset` manifest listing
//!   its files;
//! - a shard folder holds `header.json` (a valid `helperbones.chunks` header), `plan.json`,
//!   `chunk-NNNNNN.bin` files and its `.lock`.
//!
//! Any other entry (the user's `NOTES.md`, `renders/`, a `.git`) makes the folder foreign: an
//! error names the first such entry, and nothing is written. A listed file whose size or hash
//! changed since it was written counts as the user's edit: replacing it needs `force`. When a
//! folder is replaced, only the entries its record lists are removed; an entry that appears in
//! the meantime is kept.
use crate::error::FormatError;
use crate::io::atomic::{parent_of, remove_stale_temps, sha256_file, temp_prefix};
use crate::io::manifest::FileEntry;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The record of a command's output folder: which files it wrote.
pub const OUTPUT_MARKER: &str = ".helperbones-output.json";
/// Schema name of [`OutputMarker`].
pub const OUTPUT_SCHEMA: &str = "helperbones.output";

/// The contents of [`OUTPUT_MARKER`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputMarker {
    /// Always [`OUTPUT_SCHEMA`].
    pub schema: String,
    /// 1.
    pub version: u32,
    /// The command that wrote the folder (`fit`, `controller`, `eval`, ...).
    pub command: String,
    /// Every file written (path relative to the folder, `/`-separated), its size and sha256.
    pub files: BTreeMap<String, FileEntry>,
}

/// The lock file a shard folder keeps from its work folder (see `helperbones::engine`).
pub const SHARD_LOCK_FILE: &str = ".lock";

/// Whose record an existing output folder carries.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum OutputKind {
    /// Missing, or an empty folder.
    Empty,
    /// Written by the command named (its [`OUTPUT_MARKER`]).
    Command(String),
    /// A dataset (`dataset.json`).
    Dataset,
    /// A shard folder of `generate --shard` (`header.json`).
    Shard,
}

/// What an output folder holds now.
#[derive(Clone, Debug)]
pub struct Existing {
    /// Whose it is.
    pub kind: OutputKind,
    /// The top-level entries its record lists (what replacing it removes).
    pub entries: Vec<String>,
    /// Listed files whose size or hash is not the recorded one (the user's edits).
    pub changed: Vec<String>,
}

fn sorted_entries(dir: &Path) -> Result<Vec<(String, std::fs::FileType)>, FormatError> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))? {
        let e = e.map_err(|e| FormatError::io(dir, e))?;
        let t = e.file_type().map_err(|err| FormatError::io(e.path(), err))?;
        v.push((e.file_name().to_string_lossy().into_owned(), t));
    }
    v.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(v)
}

fn top_level(rel: &str) -> &str {
    rel.split('/').next().unwrap_or(rel)
}

/// The record of a folder with an [`OUTPUT_MARKER`], if it is valid.
fn read_marker(dir: &Path) -> Option<OutputMarker> {
    let p = dir.join(OUTPUT_MARKER);
    let bytes = crate::io::input::read_input_limited(&p, 1 << 26, "an output record").ok()?;
    parse_marker(&bytes)
}

/// Parses an [`OUTPUT_MARKER`]'s bytes: `None` unless it is a valid record whose every path is
/// a plain relative one.
pub fn parse_marker(bytes: &[u8]) -> Option<OutputMarker> {
    let m: OutputMarker = serde_json::from_slice(bytes).ok()?;
    let safe = m.files.keys().all(|k| crate::io::atomic::is_safe_relative(k));
    (m.schema == OUTPUT_SCHEMA && m.version == 1 && safe).then_some(m)
}

/// Checks what the existing folder `out` holds (see the module doc): `Ok` with its kind and
/// listed entries if this program may replace it, else an error naming the first entry it did
/// not write. `out` itself must be a folder (symlinks followed) or missing.
pub fn check_output_dir(out: &Path) -> Result<Existing, FormatError> {
    let empty = Existing { kind: OutputKind::Empty, entries: vec![], changed: vec![] };
    let meta = match std::fs::metadata(out) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if std::fs::symlink_metadata(out).is_ok() {
                return Err(FormatError::field(out, "path", "is a dangling symlink"));
            }
            return Ok(empty);
        }
        Err(e) => return Err(FormatError::io(out, e)),
    };
    if !meta.is_dir() {
        return Err(FormatError::field(out, "path", "exists and is not a directory"));
    }
    let entries = sorted_entries(out)?;
    if entries.is_empty() {
        return Ok(empty);
    }
    if let Some(run) = run_stage_folder(out) {
        return Err(FormatError::field(
            out,
            "path",
            format!(
                "is a stage folder of the helperbones run in {} (its files are the run's): write elsewhere (--out)",
                run.display()
            ),
        ));
    }
    let names: Vec<&str> = entries.iter().map(|(n, _)| n.as_str()).collect();
    let (kind, listed, changed) = if let Some(m) = read_marker(out) {
        let mut changed = Vec::new();
        for (rel, f) in &m.files {
            let p = out.join(rel);
            let same = std::fs::metadata(&p).is_ok_and(|md| md.is_file() && md.len() == f.bytes)
                && sha256_file(&p).is_ok_and(|h| h == f.sha256);
            if !same {
                changed.push(rel.clone());
            }
        }
        let mut listed: Vec<String> = m.files.keys().map(|k| top_level(k).to_string()).collect();
        listed.push(OUTPUT_MARKER.into());
        (OutputKind::Command(m.command), listed, changed)
    } else if names.contains(&crate::io::manifest::MANIFEST) {
        let mpath = out.join(crate::io::manifest::MANIFEST);
        let m = crate::io::manifest::read_manifest(&mpath).map_err(|e| {
            FormatError::field(
                &mpath,
                "schema",
                format!(
                    "not a valid helperbones dataset manifest ({e}): refusing to replace {}",
                    out.display()
                ),
            )
        })?;
        let mut changed = Vec::new();
        for (rel, f) in m.files.iter().filter(|(r, _)| crate::io::atomic::is_safe_relative(r)) {
            let p = out.join(rel);
            if !std::fs::metadata(&p).is_ok_and(|md| md.is_file() && md.len() == f.bytes) {
                changed.push(rel.clone());
            }
        }
        let mut listed: Vec<String> = m.files.keys().cloned().collect();
        listed.push(crate::io::manifest::MANIFEST.into());
        (OutputKind::Dataset, listed, changed)
    } else if names.contains(&crate::io::chunks::HEADER_FILE) {
        crate::io::chunks::read_header(out).map_err(|e| {
            FormatError::field(
                out.join(crate::io::chunks::HEADER_FILE),
                "schema",
                format!("not a valid shard header ({e}): refusing to replace {}", out.display()),
            )
        })?;
        let listed: Vec<String> = names
            .iter()
            .filter(|n| {
                **n == crate::io::chunks::HEADER_FILE
                    || **n == crate::io::chunks::PLAN_FILE
                    || **n == SHARD_LOCK_FILE
                    || crate::io::chunks::parse_chunk_file_name(n).is_some()
            })
            .map(|n| n.to_string())
            .collect();
        (OutputKind::Shard, listed, vec![])
    } else {
        return Err(foreign(out, &entries[0].0));
    };
    if let Some((n, _)) = entries.iter().find(|(n, _)| !listed.iter().any(|l| l == n)) {
        return Err(foreign(out, n));
    }
    Ok(Existing { kind, entries: names.iter().map(|n| n.to_string()).collect(), changed })
}

/// A stage folder of a `helperbones run` (its parent holds the run's `.cache/` and `run.json`):
/// the run owns it, through its cache records, so no command may write into it.
fn run_stage_folder(out: &Path) -> Option<PathBuf> {
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    (parent.join(".cache").is_dir() && parent.join("run.json").is_file())
        .then(|| parent.to_path_buf())
}

fn foreign(out: &Path, entry: &str) -> FormatError {
    FormatError::field(
        out.join(entry),
        "path",
        format!(
            "not written by helperbones: refusing to write into {}, which holds files of its own \
             (choose a new or empty output folder)",
            out.display()
        ),
    )
}

/// Lists every regular file below `root` (relative, `/`-separated, sorted).
pub fn list_files(root: &Path) -> Result<Vec<String>, FormatError> {
    fn walk(root: &Path, rel: &str, out: &mut Vec<String>) -> Result<(), FormatError> {
        let dir = if rel.is_empty() { root.to_path_buf() } else { root.join(rel) };
        for (name, t) in sorted_entries(&dir)? {
            let r = if rel.is_empty() { name } else { format!("{rel}/{name}") };
            if t.is_dir() {
                walk(root, &r, out)?;
            } else if t.is_file() {
                out.push(r);
            } else {
                return Err(FormatError::field(root.join(&r), "path", "not a regular file"));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(root, "", &mut out)?;
    out.sort();
    Ok(out)
}

/// A folder being written: files go into [`StagedDir::path`], and [`StagedDir::commit`] moves
/// the whole folder into place (see the module doc). Dropped uncommitted, the temporary folder
/// is removed.
#[derive(Debug)]
pub struct StagedDir {
    out: PathBuf,
    tmp: Option<PathBuf>,
    command: Option<String>,
    force: bool,
    /// Add the files to an existing output folder instead of replacing it.
    into: bool,
}

/// Creates an exclusive, empty temporary folder beside `target` (named by [`temp_prefix`]).
pub fn temp_dir_beside(target: &Path, tag: &str) -> Result<PathBuf, FormatError> {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| FormatError::field(target, "path", "an output folder needs a name"))?;
    let parent = parent_of(target);
    let prefix = format!("{}{tag}", temp_prefix(&name));
    let t = super::atomic::plain_temp_builder(&prefix, true)
        .tempdir_in(parent)
        .map_err(|e| FormatError::io(parent, e))?;
    Ok(t.keep())
}

impl StagedDir {
    /// Stages the folder `out`: checks now that it may be replaced (so a long computation does
    /// not end in a refusal), creates its parent if missing and removes stale temporaries
    /// there. `command` names the writer in the folder's [`OUTPUT_MARKER`]; `None` writes no
    /// marker (a dataset or shard folder carries its own record). `force` allows replacing
    /// files the user changed (never foreign ones).
    pub fn new(out: &Path, command: Option<&str>, force: bool) -> Result<StagedDir, FormatError> {
        let out = resolve_link(out)?;
        Self::check(&out, force)?;
        let parent = parent_of(&out);
        std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
        remove_stale_temps(parent);
        let tmp = temp_dir_beside(&out, "")?;
        Ok(StagedDir {
            out,
            tmp: Some(tmp),
            command: command.map(str::to_string),
            force,
            into: false,
        })
    }

    /// Stages files to be *added* to the output folder `out` of another command (`eval`
    /// writing beside the rig it scores): `out` must be missing, empty or a command's output
    /// folder; [`StagedDir::commit`] renames each file into it (replacing only files of the
    /// same name that its record lists, unchanged unless `force`) and extends its record.
    pub fn new_into(out: &Path, command: &str, force: bool) -> Result<StagedDir, FormatError> {
        let out = resolve_link(out)?;
        let existing = Self::check(&out, force)?;
        if !matches!(existing.kind, OutputKind::Empty | OutputKind::Command(_)) {
            return Err(FormatError::field(
                &out,
                "path",
                "holds a dataset or shard folder: write the output elsewhere (--out)",
            ));
        }
        let parent = parent_of(&out);
        std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
        remove_stale_temps(parent);
        let tmp = temp_dir_beside(&out, "")?;
        Ok(StagedDir { out, tmp: Some(tmp), command: Some(command.to_string()), force, into: true })
    }

    fn check(out: &Path, force: bool) -> Result<Existing, FormatError> {
        let existing = check_output_dir(out)?;
        if !force {
            if let Some(c) = existing.changed.first() {
                return Err(FormatError::field(
                    out.join(c),
                    "path",
                    "changed since helperbones wrote it: move it away, or pass --force to replace it",
                ));
            }
        }
        Ok(existing)
    }

    /// Where the files are written until [`StagedDir::commit`].
    pub fn path(&self) -> &Path {
        self.tmp.as_deref().expect("a staged folder is not used after commit")
    }

    /// The output folder.
    pub fn out(&self) -> &Path {
        &self.out
    }

    /// Writes the marker (if any), fsyncs, and renames the folder into place, replacing the
    /// previous output (re-checked now: only its listed entries are removed).
    pub fn commit(mut self) -> Result<(), FormatError> {
        let tmp = self.tmp.take().expect("commit once");
        let result = self.commit_from(&tmp);
        if result.is_err() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        result
    }

    fn commit_from(&self, tmp: &Path) -> Result<(), FormatError> {
        if self.into {
            return self.commit_into(tmp);
        }
        if let Some(command) = &self.command {
            let mut files = BTreeMap::new();
            for rel in list_files(tmp)? {
                let p = tmp.join(&rel);
                let bytes = std::fs::metadata(&p).map_err(|e| FormatError::io(&p, e))?.len();
                files.insert(rel, FileEntry { sha256: sha256_file(&p)?, bytes });
            }
            let m = OutputMarker {
                schema: OUTPUT_SCHEMA.into(),
                version: 1,
                command: command.clone(),
                files,
            };
            let json = serde_json::to_vec_pretty(&m)
                .map_err(|e| FormatError::field(tmp, "json", e.to_string()))?;
            crate::io::atomic::write_atomic(&tmp.join(OUTPUT_MARKER), &json)?;
        }
        crate::io::chunks::sync_dir(tmp);
        let out = &self.out;
        let existing = Self::check(out, self.force)?;
        if std::fs::symlink_metadata(out).is_err() {
            std::fs::rename(tmp, out).map_err(|e| FormatError::io(out, e))?;
        } else {
            let old = temp_dir_beside(out, "old.")?;
            std::fs::remove_dir(&old).map_err(|e| FormatError::io(&old, e))?;
            std::fs::rename(out, &old).map_err(|e| FormatError::io(out, e))?;
            if let Err(e) = std::fs::rename(tmp, out) {
                let _ = std::fs::rename(&old, out);
                return Err(FormatError::io(out, e));
            }
            retire(&old, out, &existing.entries);
        }
        crate::io::chunks::sync_dir(parent_of(out));
        Ok(())
    }
}

impl StagedDir {
    fn commit_into(&self, tmp: &Path) -> Result<(), FormatError> {
        let out = &self.out;
        let existing = Self::check(out, self.force)?;
        let mut marker = read_marker(out).unwrap_or(OutputMarker {
            schema: OUTPUT_SCHEMA.into(),
            version: 1,
            command: String::new(),
            files: BTreeMap::new(),
        });
        let command = self.command.clone().unwrap_or_default();
        if !marker.command.split(", ").any(|c| c == command) {
            marker.command = if marker.command.is_empty() {
                command
            } else {
                format!("{}, {command}", marker.command)
            };
        }
        let files = list_files(tmp)?;
        for rel in &files {
            if rel == OUTPUT_MARKER {
                continue;
            }
            let top = top_level(rel);
            if existing.entries.iter().any(|e| e == top) && !marker.files.contains_key(rel) {
                return Err(foreign(out, top));
            }
            let p = tmp.join(rel);
            let bytes = std::fs::metadata(&p).map_err(|e| FormatError::io(&p, e))?.len();
            marker.files.insert(rel.clone(), FileEntry { sha256: sha256_file(&p)?, bytes });
        }
        std::fs::create_dir_all(out).map_err(|e| FormatError::io(out, e))?;
        // The record first (listing the new files), then the files: an interruption leaves a
        // record that lists a missing or older file, which the next run replaces.
        let json = serde_json::to_vec_pretty(&marker)
            .map_err(|e| FormatError::field(out, "json", e.to_string()))?;
        crate::io::atomic::write_atomic(&out.join(OUTPUT_MARKER), &json)?;
        for rel in files.iter().filter(|r| *r != OUTPUT_MARKER) {
            let to = out.join(rel);
            if let Some(parent) = to.parent() {
                std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
            }
            std::fs::rename(tmp.join(rel), &to).map_err(|e| FormatError::io(&to, e))?;
        }
        let _ = std::fs::remove_dir_all(tmp);
        crate::io::chunks::sync_dir(out);
        Ok(())
    }
}

/// Removes the listed entries of the previous output `old` (moved aside), then `old` itself;
/// anything else found there (it appeared while writing) is moved back into `out`, or kept in
/// `old` with a warning.
fn retire(old: &Path, out: &Path, listed: &[String]) {
    for name in listed {
        let p = old.join(name);
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.is_dir() => {
                let _ = std::fs::remove_dir_all(&p);
            }
            Ok(_) => {
                let _ = std::fs::remove_file(&p);
            }
            Err(_) => {}
        }
    }
    if std::fs::remove_dir(old).is_ok() {
        return;
    }
    for (name, _) in sorted_entries(old).unwrap_or_default() {
        let to = out.join(&name);
        if std::fs::symlink_metadata(&to).is_err() && std::fs::rename(old.join(&name), &to).is_ok()
        {
            continue;
        }
        eprintln!(
            "warning: {}: appeared in {} while it was replaced; kept in {}",
            name,
            out.display(),
            old.display()
        );
    }
    let _ = std::fs::remove_dir(old);
}

/// `out` itself if it is not a symlink, else the folder it points to (so the link is kept and
/// the output goes where it points).
fn resolve_link(out: &Path) -> Result<PathBuf, FormatError> {
    match std::fs::symlink_metadata(out) {
        Ok(m) if m.file_type().is_symlink() => match std::fs::canonicalize(out) {
            Ok(p) => Ok(p),
            Err(_) => Err(FormatError::field(out, "path", "is a dangling symlink")),
        },
        _ => Ok(out.to_path_buf()),
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if let Some(tmp) = self.tmp.take() {
            let _ = std::fs::remove_dir_all(tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        sorted_entries(dir).unwrap().into_iter().map(|(n, _)| n).collect()
    }

    fn write(out: &Path, files: &[(&str, &str)]) -> Result<(), FormatError> {
        let s = StagedDir::new(out, Some("test"), false)?;
        for (n, t) in files {
            std::fs::write(s.path().join(n), t).unwrap();
        }
        s.commit()
    }

    #[test]
    fn writes_replaces_its_own_and_refuses_foreign_folders() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("fit");
        write(&out, &[("a.json", "1"), ("b.json", "2")]).unwrap();
        assert_eq!(names(&out), [OUTPUT_MARKER, "a.json", "b.json"]);
        // Its own output is replaced: b.json (not written this time) goes.
        write(&out, &[("a.json", "3")]).unwrap();
        assert_eq!(names(&out), [OUTPUT_MARKER, "a.json"]);
        assert_eq!(std::fs::read_to_string(out.join("a.json")).unwrap(), "3");
        assert_eq!(names(t.path()), ["fit"], "no temporaries left");

        // A user's file beside it: refused, named, nothing touched.
        std::fs::write(out.join("NOTES.md"), "mine").unwrap();
        let e = write(&out, &[("a.json", "4")]).unwrap_err().to_string();
        assert!(e.contains("fit/NOTES.md: path: not written by helperbones"), "{e}");
        assert_eq!(std::fs::read_to_string(out.join("a.json")).unwrap(), "3");
        std::fs::remove_file(out.join("NOTES.md")).unwrap();

        // A user's edit of a listed file needs force.
        std::fs::write(out.join("a.json"), "edited").unwrap();
        let e = write(&out, &[("a.json", "5")]).unwrap_err().to_string();
        assert!(e.contains("a.json: path: changed since helperbones wrote it"), "{e}");
        let s = StagedDir::new(&out, Some("test"), true).unwrap();
        std::fs::write(s.path().join("a.json"), "5").unwrap();
        s.commit().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a.json")).unwrap(), "5");

        // A folder of someone else's files (the current directory, say) is refused.
        let foreign = t.path().join("repo");
        std::fs::create_dir_all(foreign.join("src")).unwrap();
        std::fs::write(foreign.join("Cargo.toml"), "x").unwrap();
        let e = write(&foreign, &[("a.json", "1")]).unwrap_err().to_string();
        assert!(e.contains("repo/Cargo.toml: path: not written by helperbones"), "{e}");
        assert_eq!(names(&foreign), ["Cargo.toml", "src"]);
        // A file is not a folder.
        let e = write(&foreign.join("Cargo.toml"), &[]).unwrap_err().to_string();
        assert!(e.contains("exists and is not a directory"), "{e}");
        assert_eq!(names(t.path()), ["fit", "repo"], "no temporaries left");
    }

    #[test]
    fn files_added_into_another_commands_folder_extend_its_record() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("rig");
        write(&out, &[("rig.json", "r")]).unwrap();
        let s = StagedDir::new_into(&out, "eval", false).unwrap();
        std::fs::write(s.path().join("eval.json"), "e").unwrap();
        s.commit().unwrap();
        assert_eq!(names(&out), [OUTPUT_MARKER, "eval.json", "rig.json"]);
        let m = read_marker(&out).unwrap();
        assert_eq!(m.command, "test, eval");
        assert_eq!(m.files.keys().collect::<Vec<_>>(), ["eval.json", "rig.json"]);
        // Its own earlier file is replaced; the whole folder is still replaceable.
        let s = StagedDir::new_into(&out, "eval", false).unwrap();
        std::fs::write(s.path().join("eval.json"), "e2").unwrap();
        s.commit().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("eval.json")).unwrap(), "e2");
        check_output_dir(&out).unwrap();
        assert_eq!(names(t.path()), ["rig"], "no temporaries left");
    }

    #[test]
    fn a_runs_stage_folder_is_the_runs() {
        let t = tempfile::tempdir().unwrap();
        let run = t.path().join("run");
        std::fs::create_dir_all(run.join(".cache")).unwrap();
        std::fs::create_dir_all(run.join("rig")).unwrap();
        std::fs::write(run.join("run.json"), "{}").unwrap();
        std::fs::write(run.join("rig/rig.json"), "{}").unwrap();
        let e = StagedDir::new_into(&run.join("rig"), "eval", false).unwrap_err().to_string();
        assert!(e.contains("is a stage folder of the helperbones run in"), "{e}");
        assert_eq!(names(&run.join("rig")), ["rig.json"]);
    }

    #[test]
    fn a_dropped_stage_leaves_nothing() {
        let t = tempfile::tempdir().unwrap();
        let s = StagedDir::new(&t.path().join("out"), Some("test"), false).unwrap();
        std::fs::write(s.path().join("x"), "1").unwrap();
        drop(s);
        assert!(names(t.path()).is_empty());
    }

    #[test]
    fn a_file_named_dataset_json_does_not_make_a_dataset() {
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("P");
        std::fs::create_dir_all(p.join("sub")).unwrap();
        std::fs::write(p.join("dataset.json"), "{}").unwrap();
        std::fs::write(p.join("thesis.tex"), "x").unwrap();
        let e = check_output_dir(&p).unwrap_err().to_string();
        assert!(
            e.contains("P/dataset.json: schema: not a valid helperbones dataset manifest"),
            "{e}"
        );
    }
}
