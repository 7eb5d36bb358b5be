//! Regression tests of the file-handling safety rules (issue 12): no command deletes, overwrites
//! or reads what the user did not name, and each hostile input is one clear error. Each test
//! fails on b9927a3 (the behaviour it checks was missing there).
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::rigcommon;
use common::REDUCED_MANIFEST as MANIFEST;

fn run(args: &[&str]) -> Output {
    common::bin().args(args).output().expect("the binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Exit 2 and one `error:` line containing every `want`.
fn refused(o: &Output, want: &[&str]) -> String {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error: ")).collect();
    assert_eq!(lines.len(), 1, "{e}");
    for w in want {
        assert!(lines[0].contains(w), "no {w:?} in: {e}");
    }
    lines[0].to_string()
}

fn names(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect()
}

fn set(v: &[&str]) -> BTreeSet<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// A rig fitted on a small dataset (no helpers): `DIR/rig/rig.json`.
fn fitted_rig(dir: &Path) -> PathBuf {
    let ds = dir.join("rig-ds");
    rig::io::dataset_dir::write_dataset(&ds, &rigcommon::small_dataset(6)).unwrap();
    let out = dir.join("rig");
    let o = run(&["fit", s(&ds), "--out", s(&out), "--helpers", "0", "--iterations", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    out.join("rig.json")
}

fn reduced_config(dir: &Path) -> PathBuf {
    let mut cfg = generator::config::GeneratorConfig::default();
    cfg.surface.rings = 13;
    cfg.surface.ring_vertices = 8;
    cfg.meshing.bone_point_spacing = 0.1;
    cfg.sampling.chunk = 4;
    let p = dir.join("config.toml");
    std::fs::write(&p, toml::to_string(&cfg).unwrap()).unwrap();
    p
}

/// Rule 1: A folder that merely holds a file named dataset.json is not a dataset: generate and merge
/// refuse it (they deleted all of it on b9927a3); a real dataset with the user's notes beside
/// it is refused naming the notes; a dataset alone is replaced only with --force.
#[test]
fn generate_and_merge_never_delete_a_folder_of_the_users() {
    let t = tempfile::tempdir().unwrap();
    let cfg = reduced_config(t.path());
    let p = t.path().join("P");
    std::fs::create_dir_all(p.join("sub")).unwrap();
    std::fs::write(p.join("dataset.json"), "{}").unwrap();
    std::fs::write(p.join("thesis.tex"), "x").unwrap();
    let o = run(&["generate", "--quiet", "--config", s(&cfg), "--poses", "4", "--out", s(&p)]);
    refused(&o, &["P/dataset.json", "not a valid helperbones dataset manifest"]);
    let o = run(&["merge", s(&p), "--out", s(&p)]);
    refused(&o, &["P/dataset.json"]);
    assert_eq!(names(&p), set(&["dataset.json", "sub", "thesis.tex"]));
    assert!(!t.path().join("P.partial").exists());

    // A real dataset, then the user's notes beside it.
    let ds = t.path().join("ds");
    let gen = |extra: &[&str]| {
        let mut a =
            vec!["generate", "--quiet", "--config", s(&cfg), "--poses", "4", "--out", s(&ds)];
        a.extend_from_slice(extra);
        run(&a)
    };
    assert!(gen(&[]).status.success());
    let o = gen(&[]);
    refused(&o, &["ds: holds a dataset already: pass --force to replace it"]);
    std::fs::write(ds.join("NOTES.md"), "mine").unwrap();
    let o = gen(&["--force"]);
    refused(&o, &["ds/NOTES.md: path: not written by helperbones"]);
    assert_eq!(std::fs::read_to_string(ds.join("NOTES.md")).unwrap(), "mine");
    std::fs::remove_file(ds.join("NOTES.md")).unwrap();
    let o = gen(&["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    rig::io::dataset_dir::read_dataset(&ds).unwrap();
    assert_eq!(names(t.path()), set(&["P", "config.toml", "ds"]), "no temporaries left");
}

/// Rule 2: `run` never deletes a path it read from a cache record outside its stage folder.
#[test]
fn run_ignores_cache_records_that_point_outside_the_run() {
    let t = tempfile::tempdir().unwrap();
    let manifest = t.path().join("pipeline.toml");
    std::fs::write(&manifest, MANIFEST).unwrap();
    let out = t.path().join("run");
    let victim = t.path().join("victim.txt");
    std::fs::write(&victim, "precious").unwrap();
    let o = run(&["run", s(&manifest), "--out", s(&out), "--stages", "generate,fit"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // A hostile record: the fit stage's outputs include ../victim.txt and an absolute path.
    let rec = out.join(".cache/fit.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&rec).unwrap()).unwrap();
    let outputs = v["outputs"].as_object_mut().unwrap();
    outputs.insert("../victim.txt".into(), "00".into());
    outputs.insert(s(&victim).into(), "00".into());
    std::fs::write(&rec, serde_json::to_vec(&v).unwrap()).unwrap();
    let o = run(&["run", s(&manifest), "--out", s(&out), "--stages", "generate,fit"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("fit.json: output") && e.contains("record not trusted"), "{e}");
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    assert!(out.join("fit/rig.json").is_file());

    // A folder of the user's is not a run folder.
    let mine = t.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("thesis.tex"), "x").unwrap();
    let o = run(&["run", s(&manifest), "--out", s(&mine), "--stages", "generate"]);
    refused(&o, &["mine/thesis.tex: not written by helperbones run"]);
    assert_eq!(names(&mine), set(&["thesis.tex"]));

    // 10. A second run on a locked run folder says who holds it.
    let _held = rig::io::lock::DirLock::acquire(&out.join(".cache/lock"), "test").unwrap();
    let o = run(&["run", s(&manifest), "--out", s(&out), "--stages", "generate"]);
    refused(&o, &["run/.cache/lock", "is in use by another helperbones process (pid "]);

    // 8. verify hashes the files on disk: one flipped byte of a deliverable fails it.
    drop(_held);
    let fit = out.join("fit/rig.json");
    let mut bytes = std::fs::read(&fit).unwrap();
    let last = bytes.len() - 2;
    bytes[last] ^= 1;
    std::fs::write(&fit, &bytes).unwrap();
    let o = run(&["verify", s(&out.join("run.json"))]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let so = String::from_utf8_lossy(&o.stdout);
    assert!(so.contains("output changed on disk: fit/rig.json: sha256"), "{so}");
}

/// Rule 3: A planted symlink at the old predictable temporary name is never followed, and the
/// target's own symlink is replaced, not written through.
#[cfg(unix)]
#[test]
fn export_never_writes_through_planted_symlinks() {
    let t = tempfile::tempdir().unwrap();
    let rig_json = fitted_rig(t.path());
    let out = t.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let victim = t.path().join("victim");
    std::fs::write(&victim, "precious").unwrap();
    std::os::unix::fs::symlink(&victim, out.join(".rig.glb.tmp")).unwrap();
    std::os::unix::fs::symlink(&victim, out.join(".rig.mel.tmp")).unwrap();
    let o = run(&[
        "export",
        s(&rig_json),
        "--gltf",
        s(&out.join("rig.glb")),
        "--maya",
        s(&out.join("rig.mel")),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    assert!(std::fs::metadata(out.join("rig.glb")).unwrap().len() > 100);
}

/// Rule 4: Inputs that are not regular files are refused at once (a FIFO hung for ever, /dev/zero
/// ate the memory); rule 12: inspect on a FIFO dataset.json says so.
#[cfg(unix)]
#[test]
fn devices_and_fifos_as_inputs_are_one_line_errors() {
    let t = tempfile::tempdir().unwrap();
    let ds = t.path().join("ds");
    rig::io::dataset_dir::write_dataset(&ds, &rigcommon::small_dataset(6)).unwrap();
    std::fs::remove_file(ds.join("dataset.json")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", ds.join("dataset.json")).unwrap();
    let o = run(&["inspect", s(&ds)]);
    refused(&o, &["dataset.json: path: is a character device, not a regular file"]);
    let o = run(&["fit", s(&ds), "--out", s(&t.path().join("fit"))]);
    refused(&o, &["dataset.json: path: is a character device"]);
    std::fs::remove_file(ds.join("dataset.json")).unwrap();
    let ok = Command::new("mkfifo").arg(ds.join("dataset.json")).status().unwrap();
    assert!(ok.success());
    let o = run(&["inspect", s(&ds)]);
    refused(&o, &["dataset.json: path: is a FIFO (named pipe)"]);
    let o = run(&["generate", "--config", "/dev/zero", "--out", s(&t.path().join("g"))]);
    refused(&o, &["/dev/zero: path: is a character device"]);
}

/// Rule 5: A small shapes.exr that claims more than dataset.json declares is refused before any
/// pixel is decoded.
#[test]
fn an_exr_larger_than_the_manifest_declares_is_not_decoded() {
    let t = tempfile::tempdir().unwrap();
    let ds = t.path().join("ds");
    let small = rigcommon::small_dataset(6);
    rig::io::dataset_dir::write_dataset(&ds, &small).unwrap();
    // Replace shapes.exr by a valid VAT of 5000 frames of zeros (compresses to little) and
    // record its hash, so only the count check can catch it.
    let i = small.vertex_count();
    let frames = 5000;
    let p = ds.join("shapes.exr");
    rig::io::vat::write_vat(&p, i, frames, &vec![0.0f32; i * frames * 3], &[]).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    let mpath = ds.join("dataset.json");
    let mut m: serde_json::Value = serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
    m["files"]["shapes.exr"]["sha256"] = rig::io::atomic::sha256_hex(&bytes).into();
    m["files"]["shapes.exr"]["bytes"] = bytes.len().into();
    std::fs::write(&mpath, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
    let e = rig::io::dataset_dir::read_dataset(&ds).unwrap_err().to_string();
    assert!(e.contains("shapes.exr: dataWindow:") && e.contains("dataset.json declares"), "{e}");
}

/// Rule 6: Sizes from input or flags have ranges checked up front (they aborted on allocation).
#[test]
fn huge_sizes_are_errors_not_aborts() {
    let t = tempfile::tempdir().unwrap();
    for (key, toml) in [
        ("generator.surface.rings", "[surface]\nrings = 1000000\n"),
        ("generator.surface.ring_vertices", "[surface]\nring_vertices = 1000000\n"),
        ("generator.meshing.bone_point_spacing", "[meshing]\nbone_point_spacing = 1e-9\n"),
    ] {
        let p = t.path().join("pipeline.toml");
        std::fs::write(&p, format!("[generator.{}", toml.trim_start_matches('['))).unwrap();
        let o = run(&["run", s(&p), "--out", s(&t.path().join("out"))]);
        refused(&o, &[key, "must be"]);
        assert!(!t.path().join("out").exists());
    }
    let rig_json = fitted_rig(t.path());
    let glb = t.path().join("x.glb");
    let o = run(&["export", s(&rig_json), "--gltf", s(&glb), "--clip-frames", "1000000000"]);
    refused(&o, &["--clip-frames 1000000000", "must be"]);
    assert!(!glb.exists());
    let ds = t.path().join("rig-ds");
    let png = t.path().join("x.png");
    let o = run(&["render", s(&ds), "--out", s(&png), "--count", "1000000000"]);
    refused(&o, &["--count 1000000000", "must be"]);
    assert!(!png.exists());
}

/// Rule 7: One thread rule: absent or 0 = all cores, too many clamped with a warning.
#[test]
fn threads_zero_means_all_cores_and_too_many_is_clamped() {
    let t = tempfile::tempdir().unwrap();
    let bone = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/dembones-bone");
    for n in ["0", "100000"] {
        let out = t.path().join(format!("fit{n}"));
        let o = run(&[
            "fit",
            s(&bone),
            "--bones",
            "2",
            "--iterations",
            "1",
            "--threads",
            n,
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "--threads {n}: {}", stderr(&o));
        assert_eq!(stderr(&o).contains("warning: --threads 100000: this machine has"), n != "0");
    }
}

/// Rule 9: A pose outside its DOF's limits is an error naming the example and the DOF.
#[test]
fn poses_outside_the_dof_limits_are_refused() {
    let t = tempfile::tempdir().unwrap();
    let ds = t.path().join("ds");
    let mut d = rigcommon::small_dataset(6);
    let dofs = d.dof_count();
    d.poses[3 * dofs] = 10.0;
    rig::io::dataset_dir::write_dataset(&ds, &d).unwrap();
    let o = run(&["fit", s(&ds), "--out", s(&t.path().join("fit"))]);
    let name = d.skeleton.dof_names()[0].clone();
    refused(&o, &["poses.csv: row 5 (example 3), ", &name, "10 rad", "outside the DOF's limits"]);
}

/// Rule 11: Temporaries a killed process left beside an output are removed by the next command
/// writing there, and only those.
#[cfg(unix)]
#[test]
fn stale_temporaries_of_dead_processes_are_removed() {
    let t = tempfile::tempdir().unwrap();
    let ds = t.path().join("ds");
    rig::io::dataset_dir::write_dataset(&ds, &rigcommon::small_dataset(8)).unwrap();
    let mut child = Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let host = rig::io::atomic::host_name();
    let stale = t.path().join(format!(".fit.hbtmp.{dead}.{host}.AbCdEfGh"));
    std::fs::create_dir(&stale).unwrap();
    std::fs::write(stale.join("rig.json"), "half").unwrap();
    let other_host = t.path().join(format!(".fit.hbtmp.{dead}.elsewhere.AbCdEfGh"));
    std::fs::create_dir(&other_host).unwrap();
    let o = run(&[
        "fit",
        s(&ds),
        "--out",
        s(&t.path().join("fit")),
        "--helpers",
        "1",
        "--iterations",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stale.exists());
    assert!(other_host.exists(), "a temporary of another host is not ours to judge");
}

/// Rule 12: Messages: one line, naming the file.
#[test]
fn messages_are_one_line_and_name_the_file() {
    let t = tempfile::tempdir().unwrap();
    let cfg = t.path().join("bad.toml");
    std::fs::write(&cfg, "[sampling]\nchunk = \n").unwrap();
    let o = run(&["generate", "--config", s(&cfg), "--out", s(&t.path().join("o"))]);
    refused(&o, &["bad.toml:2:9:"]);
    let mut c = generator::config::GeneratorConfig::default();
    c.sampling.chunk = 0;
    std::fs::write(&cfg, toml::to_string(&c).unwrap()).unwrap();
    let o = run(&["generate", "--config", s(&cfg), "--out", s(&t.path().join("o"))]);
    refused(&o, &["bad.toml", "sampling.chunk", "must be >= 1"]);
    assert!(!t.path().join("o").exists() && !t.path().join("o.partial").exists());
    // A poses.csv header of a million columns: a short error line.
    let ds = t.path().join("ds");
    rig::io::dataset_dir::write_dataset(&ds, &rigcommon::small_dataset(6)).unwrap();
    let header: Vec<String> = (0..1_000_000).map(|i| format!("c{i}")).collect();
    let text = format!("{}\n", header.join(","));
    std::fs::write(ds.join("poses.csv"), &text).unwrap();
    let mpath = ds.join("dataset.json");
    let mut m: serde_json::Value = serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
    m["files"]["poses.csv"]["sha256"] = rig::io::atomic::sha256_hex(text.as_bytes()).into();
    m["files"]["poses.csv"]["bytes"] = text.len().into();
    std::fs::write(&mpath, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
    let o = run(&["inspect", s(&ds)]);
    let line = refused(&o, &["poses.csv"]);
    assert!(line.len() < 1000, "{} characters", line.len());
}

/// Rule 12: eval's errors name the dataset (a dataset without test examples said only "no test
/// examples").
#[test]
fn eval_errors_name_the_dataset() {
    let t = tempfile::tempdir().unwrap();
    let rig_json = fitted_rig(t.path());
    let ds = t.path().join("train-only");
    let mut d = rigcommon::small_dataset(6);
    for r in d.roles.iter_mut() {
        *r = rig::Role::Train;
    }
    rig::io::dataset_dir::write_dataset(&ds, &d).unwrap();
    let out = t.path().join("eval");
    let o = run(&["eval", s(&rig_json), s(&ds), "--out", s(&out)]);
    refused(&o, &["train-only", "test"]);
    assert!(!out.exists());
}
