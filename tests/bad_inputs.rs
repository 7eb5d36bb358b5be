//! The bad-input corpus (`tests/bad/cases.toml`, described in `tests/bad/README.md`): every
//! case exits with status 2 and one error line naming the file and what is wrong, never
//! panics, and leaves no output behind.
mod common;
use common::rigcommon;
use serde::Deserialize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Cases {
    case: Vec<Case>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    args: Vec<String>,
    /// Build `{dataset}` and change it so.
    dataset: Option<DatasetEdit>,
    /// Build `{config}`: data/dragonleg.toml with these top-level keys replaced.
    overlay: Option<toml::Table>,
    /// The offending file's name: the error line must contain it.
    file: String,
    /// What is wrong: the error line must contain each.
    expect: Vec<String>,
    /// A known defect outside this corpus's files, not fixed yet: the case must still fail
    /// (so that the fix is noticed and this entry removed); the text says what is missing.
    pending: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DatasetEdit {
    truncate: Option<String>,
    flip: Option<String>,
    set: Option<toml::Table>,
    #[serde(default)]
    rehash: bool,
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn bad_dir() -> PathBuf {
    root().join("tests/bad")
}

/// Every path under `dir`, relative to it.
fn listing(dir: &Path) -> BTreeSet<PathBuf> {
    fn walk(base: &Path, dir: &Path, out: &mut BTreeSet<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            out.insert(p.strip_prefix(base).unwrap().to_path_buf());
            if p.is_dir() {
                walk(base, &p, out);
            }
        }
    }
    let mut out = BTreeSet::new();
    walk(dir, dir, &mut out);
    out
}

fn sha256_hex(bytes: &[u8]) -> String {
    rig::io::atomic::sha256_hex(bytes)
}

/// A small valid dataset (it reads back), changed as `edit` says.
fn make_dataset(dir: &Path, edit: &DatasetEdit) -> Result<(), String> {
    let ds = rigcommon::small_dataset(6);
    rig::io::dataset_dir::write_dataset(dir, &ds).map_err(|e| e.to_string())?;
    rig::io::dataset_dir::read_dataset(dir).map_err(|e| format!("the base dataset: {e}"))?;
    let mpath = dir.join("dataset.json");
    let mut m: serde_json::Value = serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
    let mut changed = None;
    if let Some(f) = &edit.truncate {
        let p = dir.join(f);
        let b = std::fs::read(&p).unwrap();
        std::fs::write(&p, &b[..b.len() / 2]).unwrap();
        changed = Some(f.clone());
    }
    if let Some(f) = &edit.flip {
        let p = dir.join(f);
        let mut b = std::fs::read(&p).unwrap();
        *b.last_mut().unwrap() ^= 1;
        std::fs::write(&p, &b).unwrap();
        changed = Some(f.clone());
    }
    for (key, value) in edit.set.iter().flatten() {
        let mut at = &mut m;
        for part in key.split('.') {
            at = at.get_mut(part).ok_or_else(|| format!("dataset.json has no {key}"))?;
        }
        *at = serde_json::to_value(value).unwrap();
    }
    if edit.rehash {
        let f = changed.ok_or("rehash without truncate or flip")?;
        let b = std::fs::read(dir.join(&f)).unwrap();
        m["files"][&f] = serde_json::json!({"sha256": sha256_hex(&b), "bytes": b.len()});
    }
    std::fs::write(&mpath, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
    Ok(())
}

/// data/dragonleg.toml with the top-level keys of `overlay` replaced.
fn make_config(path: &Path, overlay: &toml::Table) {
    let text = std::fs::read_to_string(root().join("data/dragonleg.toml")).unwrap();
    let mut cfg: toml::Table = toml::from_str(&text).unwrap();
    for (k, v) in overlay {
        cfg.insert(k.clone(), v.clone());
    }
    std::fs::write(path, toml::to_string(&cfg).unwrap()).unwrap();
}

/// Runs one case; `Err` says what is wrong with the outcome.
fn run_case(c: &Case) -> Result<(), String> {
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("in");
    std::fs::create_dir(&input).unwrap();
    let out = tmp.path().join("out");
    let mut subst = vec![
        ("{bad}", bad_dir().display().to_string()),
        ("{tmp}", tmp.path().display().to_string()),
        ("{out}", out.display().to_string()),
    ];
    if let Some(edit) = &c.dataset {
        let d = input.join("dataset");
        make_dataset(&d, edit)?;
        subst.push(("{dataset}", d.display().to_string()));
    }
    if let Some(overlay) = &c.overlay {
        let p = input.join("config.toml");
        make_config(&p, overlay);
        subst.push(("{config}", p.display().to_string()));
    }
    let args: Vec<String> =
        c.args.iter().map(|a| subst.iter().fold(a.clone(), |a, (k, v)| a.replace(k, v))).collect();
    if let Some(a) = args.iter().find(|a| a.contains('{')) {
        return Err(format!("unknown placeholder in {a:?}"));
    }
    let before = listing(tmp.path());
    let o = common::bin().args(&args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let mut problems = Vec::new();
    if o.status.code() != Some(2) {
        problems.push(format!("exit status {:?}, expected 2", o.status.code()));
    }
    if err.contains("panicked") {
        problems.push("stderr says \"panicked\"".into());
    }
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error: ")).collect();
    match lines.as_slice() {
        [line] => {
            if !line.contains(&c.file) {
                problems.push(format!("the error line does not name {:?}", c.file));
            }
            for x in &c.expect {
                if !line.contains(x.as_str()) {
                    problems.push(format!("the error line does not say {x:?}"));
                }
            }
            // Each cause printed once (e.g. an OS error is not repeated by its wrapper).
            if line.matches("os error").count() > 1 {
                problems.push("the OS error is printed more than once".into());
            }
        }
        _ => problems.push(format!("{} lines start with \"error: \", expected 1", lines.len())),
    }
    if out.exists() {
        problems.push(format!("{} was left behind", out.display()));
    }
    let after = listing(tmp.path());
    let new: Vec<_> = after.difference(&before).collect();
    if !new.is_empty() {
        problems.push(format!("left behind in the temporary folder: {new:?}"));
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(format!("{}\n    args: {args:?}\n    stderr: {err}", problems.join("; ")))
    }
}

fn cases() -> Vec<Case> {
    let text = std::fs::read_to_string(bad_dir().join("cases.toml")).unwrap();
    toml::from_str::<Cases>(&text).unwrap().case
}

#[test]
fn every_bad_input_is_one_clear_error_with_no_output_left() {
    let cases = cases();
    let names: BTreeSet<&str> = cases.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names.len(), cases.len(), "case names must be unique");
    let corpus_before = listing(&bad_dir());
    let failures: Vec<String> = cases
        .iter()
        .filter_map(|c| match (run_case(c), &c.pending) {
            (Ok(()), None) => None,
            (Err(e), None) => Some(format!("{}: {e}", c.name)),
            (Err(e), Some(why)) => {
                eprintln!("pending case {} still fails as expected ({why}): {e}", c.name);
                None
            }
            (Ok(()), Some(_)) => Some(format!("{}: passes now; remove its `pending`", c.name)),
        })
        .collect();
    assert_eq!(listing(&bad_dir()), corpus_before, "a case wrote into tests/bad");
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

/// The corpus covers every failure issue 8 lists (a case removed is a test failure).
#[test]
fn the_corpus_covers_the_listed_failures() {
    let cases = cases();
    let names: BTreeSet<&str> = cases.iter().map(|c| c.name.as_str()).collect();
    for n in [
        "exr-truncated",
        "exr-bit-flipped",
        "npy-wrong-dtype",
        "npy-wrong-shape",
        "obj-index-out-of-range",
        "glb-broken-buffer-view",
        "gltf-not-watertight",
        "self-intersecting-surface",
        "manifest-hash-disagrees",
        "manifest-count-disagrees",
        "pipeline-unknown-key",
        "pipeline-mistyped-value",
        "obj-nan-position",
        "npy-infinite-position",
        "zero-volume",
        "dof-limits-reversed",
    ] {
        assert!(names.contains(n), "no case {n:?} in tests/bad/cases.toml");
    }
}

/// The staged outputs: `fit` refuses a folder holding the user's files (naming the first one,
/// leaving it untouched), writes a new folder with no temporary left, and replaces its own
/// earlier output on a rerun.
#[test]
fn fit_refuses_a_folder_of_the_users_and_replaces_its_own_output() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    rig::io::dataset_dir::write_dataset(&ds, &rigcommon::small_dataset(8)).unwrap();
    let fit = |out: &Path| {
        common::bin()
            .args(["fit", ds.to_str().unwrap(), "--out", out.to_str().unwrap()])
            .args(["--helpers", "1", "--iterations", "2"])
            .output()
            .unwrap()
    };
    let names = |dir: &Path| -> BTreeSet<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect()
    };
    let set = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<BTreeSet<_>>();
    let mine = tmp.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), "mine").unwrap();
    std::fs::write(mine.join("rig.json"), "my own rig.json").unwrap();
    let o = fit(&mine);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("mine/notes.txt: path: not written by helperbones"), "{err}");
    assert_eq!(std::fs::read_to_string(mine.join("rig.json")).unwrap(), "my own rig.json");
    assert_eq!(names(&mine), set(&["notes.txt", "rig.json"]));

    let out = tmp.path().join("fit");
    for round in 0..2 {
        let o = fit(&out);
        assert!(o.status.success(), "round {round}: {}", String::from_utf8_lossy(&o.stderr));
        let want = [".helperbones-output.json", "fit.json", "report.json", "rig.json"];
        assert_eq!(names(&out), set(&want));
        assert_eq!(names(tmp.path()), set(&["ds", "fit", "mine"]), "no temporaries left");
        rig::io::rig_file::read_rig(&out.join("rig.json")).unwrap();
    }
}
