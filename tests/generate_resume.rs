//! Interrupted runs lose nothing: `helperbones generate` is SIGKILLed at seeded random moments
//! (while meshing, and after a random number of finished chunks plus a random delay, so also
//! mid-write), rerun to completion, and the dataset is byte-identical to an uninterrupted run.
//! No finished chunk is computed twice: after every kill each chunk file on disk is complete and
//! valid, a chunk file once written is never rewritten (same inode and mtime in every later
//! snapshot), and the final run loads exactly the chunks on disk and solves only the others.
//! Also: a torn and a corrupt chunk file are recomputed with a warning; a rerun with another
//! config refuses the work folder naming what differs; an unwritable output folder and a disk
//! without room fail before the solve, leaving nothing behind.
mod common;

use generator::config::GeneratorConfig;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const FILES: [&str; 4] = ["dataset.json", "bind.glb", "poses.csv", "shapes.exr"];

/// tests/generate.rs's reduced DragonLeg (28 poses), in chunks of 2: 14 chunks.
fn reduced() -> GeneratorConfig {
    common::reduced_dragonleg(2)
}
const CHUNKS: usize = 14;

fn write_config(path: &Path, cfg: &GeneratorConfig) -> PathBuf {
    std::fs::write(path, toml::to_string(cfg).unwrap()).unwrap();
    path.to_path_buf()
}

fn command(config: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = common::bin();
    c.args(["generate", "--quiet", "--threads", "2", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(extra);
    c
}

/// Runs to completion (at most `limit`), returns (success, stdout, stderr).
fn run(mut c: Command, limit: Duration) -> (bool, String, String) {
    let mut child = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let start = Instant::now();
    loop {
        if let Some(_status) = child.try_wait().unwrap() {
            break;
        }
        if start.elapsed() > limit {
            child.kill().unwrap();
            let o = child.wait_with_output().unwrap();
            panic!("still running after {limit:?}: {}", String::from_utf8_lossy(&o.stderr));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `chunks: total T, loaded L, solved S, recomputed R` from a run's stdout.
fn counts(stdout: &str) -> [usize; 4] {
    let line = stdout.lines().find(|l| l.starts_with("chunks: ")).expect(stdout);
    let v: Vec<usize> =
        line.split(',').map(|p| p.split_whitespace().last().unwrap().parse().unwrap()).collect();
    [v[0], v[1], v[2], v[3]]
}

fn chunk_files(work: &Path) -> Vec<(usize, PathBuf)> {
    if !work.is_dir() {
        return Vec::new();
    }
    rig::io::chunks::list_chunks(work).unwrap()
}

/// chunk -> (inode, mtime ns) of every chunk file, after checking that each one is complete.
fn snapshot(work: &Path) -> BTreeMap<usize, (u64, i64)> {
    let mut out = BTreeMap::new();
    let files = chunk_files(work);
    if files.is_empty() {
        return out;
    }
    // A chunk file exists only after the header and the plan were written.
    let h = rig::io::chunks::read_header(work).unwrap();
    let plan = rig::io::chunks::read_plan(work, &h).unwrap();
    let key = h.key_bytes().unwrap();
    for (c, p) in files {
        rig::io::chunks::read_chunk(&p, &key, c, &plan.chunks[c], h.floats_per_pose)
            .unwrap_or_else(|e| panic!("a chunk file on disk after SIGKILL is not whole: {e}"));
        let m = std::fs::metadata(&p).unwrap();
        out.insert(c, (m.ino(), m.mtime() * 1_000_000_000 + m.mtime_nsec()));
    }
    out
}

#[test]
fn killed_runs_resume_to_the_same_bytes_and_no_chunk_is_solved_twice() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(&tmp.path().join("config.toml"), &reduced());
    let limit = Duration::from_secs(120);
    // The uninterrupted run.
    let reference = tmp.path().join("reference");
    let t0 = Instant::now();
    let (ok, stdout, stderr) = run(command(&cfg, &reference, &[]), limit);
    let full = t0.elapsed();
    assert!(ok, "{stderr}");
    assert_eq!(counts(&stdout), [CHUNKS, 0, CHUNKS, 0], "{stdout}");
    assert!(!tmp.path().join("reference.partial").exists(), "work folder left behind");

    let out = tmp.path().join("ds");
    let work = tmp.path().join("ds.partial");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20261215);
    let mut before = BTreeMap::new();
    let mut kills = 0;
    let mut mid_solve = 0;
    let mut finished = None;
    for round in 0..8 {
        // Stop killing while three chunks are left: at most two are in flight at a kill, so no
        // killed run can finish.
        let have = chunk_files(&work).len();
        if have >= CHUNKS - 3 {
            break;
        }
        let mut child =
            command(&cfg, &out, &[]).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
        let start = Instant::now();
        if round == 0 {
            // Anywhere in the first fifth of a run: meshing, set-up, header, first chunks.
            std::thread::sleep(full.mul_f64(rng.random_range(0.0..0.2)));
        } else {
            // After a random number of new chunks, then a random delay (possibly mid-write).
            let target = (have + rng.random_range(1..=2)).min(CHUNKS - 3);
            while chunk_files(&work).len() < target
                && child.try_wait().unwrap().is_none()
                && start.elapsed() < limit
            {
                std::thread::sleep(Duration::from_millis(2));
            }
            std::thread::sleep(Duration::from_micros(rng.random_range(0..40_000)));
        }
        if child.try_wait().unwrap().is_some() {
            // It finished before the kill: that run is the last one.
            finished = Some(child.wait_with_output().unwrap());
            break;
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        kills += 1;
        let now = snapshot(&work);
        if now.len() > before.len() && now.len() < CHUNKS {
            mid_solve += 1;
        }
        for (c, id) in &before {
            assert_eq!(now.get(c), Some(id), "round {round}: finished chunk {c} was rewritten");
        }
        before = now;
        assert!(!out.exists(), "round {round}: the dataset appeared before the run finished");
    }
    assert!(finished.is_none(), "a run finished before its kill: no resume tested");
    assert!(kills >= 3 && mid_solve >= 2, "kills {kills}, of them mid-solve {mid_solve}");

    // A rerun with another config must refuse the folder and leave it alone.
    let mut other = reduced();
    other.solver.tolerance *= 0.5;
    let other = write_config(&tmp.path().join("other.toml"), &other);
    let (ok, _, stderr) = run(command(&other, &out, &[]), limit);
    assert!(!ok);
    assert!(
        stderr.contains("ds.partial/header.json")
            && stderr.contains("belongs to another run")
            && stderr.contains("config sha256")
            && stderr.contains("config fields: solver.tolerance: "),
        "{stderr}"
    );
    assert_eq!(snapshot(&work), before);

    // Damage two kept chunks (one bit flipped, one torn) and leave a stale temporary file.
    let files = chunk_files(&work);
    assert!(files.len() >= 2, "{files:?}");
    let (flipped, torn) = (&files[0], &files[files.len() - 1]);
    let mut bytes = std::fs::read(&flipped.1).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&flipped.1, &bytes).unwrap();
    let bytes = std::fs::read(&torn.1).unwrap();
    std::fs::write(&torn.1, &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(work.join(".chunk-000099.bin.tmp"), b"partial").unwrap();

    let (ok, stdout, stderr) = run(command(&cfg, &out, &[]), limit);
    assert!(ok, "{stderr}");
    let kept = before.len() - 2;
    assert_eq!(counts(&stdout), [CHUNKS, kept, CHUNKS - kept, 2], "{stdout}\n{stderr}");
    for (c, p) in [flipped, torn] {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            stderr.lines().any(|l| l.starts_with("warning:")
                && l.contains(&name)
                && l.contains(&format!("recomputing chunk {c}"))),
            "no warning for {name}: {stderr}"
        );
    }
    assert!(stderr.contains("checksum") && stderr.contains("torn or truncated"), "{stderr}");
    assert!(!work.exists(), "work folder left behind");
    for f in FILES {
        let a = std::fs::read(reference.join(f)).unwrap();
        let b = std::fs::read(out.join(f)).unwrap();
        assert!(a == b, "{f} differs from the uninterrupted run's");
    }
    eprintln!(
        "uninterrupted run {full:?}; {kills} kills ({mid_solve} mid-solve), {kept} chunks kept"
    );
}

#[test]
fn unwritable_output_fails_before_the_solve_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(&tmp.path().join("config.toml"), &reduced());
    let ro = tmp.path().join("readonly");
    std::fs::create_dir(&ro).unwrap();
    std::fs::set_permissions(&ro, std::os::unix::fs::PermissionsExt::from_mode(0o555)).unwrap();
    // As root, mode bits do not stop writes: then use a path under a regular file instead.
    let privileged = std::fs::write(ro.join("probe"), b"x").is_ok();
    let (out, parent) = if privileged {
        eprintln!("running with write access to a 0555 folder (root): using a path under a file");
        let _ = std::fs::remove_file(ro.join("probe"));
        let file = tmp.path().join("a-file");
        std::fs::write(&file, b"not a folder").unwrap();
        (file.join("ds"), file)
    } else {
        (ro.join("ds"), ro.clone())
    };
    let t0 = Instant::now();
    let (ok, _, stderr) = run(command(&cfg, &out, &[]), Duration::from_secs(60));
    assert!(!ok);
    if privileged {
        // The output path itself cannot be a folder: said before anything else.
        assert!(stderr.contains(&out.display().to_string()), "{stderr}");
        assert!(stderr.contains("Not a directory"), "{stderr}");
    } else {
        assert!(stderr.contains(&parent.join("ds.partial").display().to_string()), "{stderr}");
        assert!(stderr.contains("cannot create the work folder"), "{stderr}");
    }
    // Before the meshing: far quicker than a run (which takes seconds).
    assert!(!stderr.contains("generated"), "{stderr}");
    if !privileged {
        assert_eq!(std::fs::read_dir(&ro).unwrap().count(), 0, "left something in {ro:?}");
        std::fs::set_permissions(&ro, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    }
    eprintln!("failed in {:?}", t0.elapsed());

    // An output path taken by something else is refused up front too.
    let taken = tmp.path().join("taken");
    std::fs::create_dir(&taken).unwrap();
    std::fs::write(taken.join("notes.txt"), b"mine").unwrap();
    let (ok, _, stderr) = run(command(&cfg, &taken, &[]), Duration::from_secs(60));
    assert!(!ok);
    assert!(stderr.contains("taken/notes.txt: path: not written by helperbones"), "{stderr}");
    assert_eq!(std::fs::read(taken.join("notes.txt")).unwrap(), b"mine");
    assert!(!tmp.path().join("taken.partial").exists());
}

#[test]
fn a_disk_without_room_fails_before_the_solve_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(&tmp.path().join("config.toml"), &reduced());
    let out = tmp.path().join("huge");
    // 8 x 10^7 Latin-hypercube poses (with the held-out ones near the most a run may have):
    // about 5 x 10^11 bytes, more than
    // any disk here. Sampling them would take hours, so finishing within the limit shows the
    // check comes first.
    let (ok, _, stderr) =
        run(command(&cfg, &out, &["--poses", "80000000"]), Duration::from_secs(60));
    assert!(!ok);
    assert!(
        stderr.contains("huge.partial") && stderr.contains("not enough free space"),
        "{stderr}"
    );
    assert!(stderr.contains("available"), "{stderr}");
    assert!(!out.exists() && !tmp.path().join("huge.partial").exists());
}

#[test]
fn two_runs_never_share_a_work_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(&tmp.path().join("config.toml"), &reduced());
    let out = tmp.path().join("ds");
    let work = tmp.path().join("ds.partial");
    let mut first =
        command(&cfg, &out, &[]).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    let start = Instant::now();
    while !work.join("header.json").exists() && start.elapsed() < Duration::from_secs(60) {
        assert!(first.try_wait().unwrap().is_none(), "the first run ended early");
        std::thread::sleep(Duration::from_millis(5));
    }
    let (ok, _, stderr) = run(command(&cfg, &out, &[]), Duration::from_secs(60));
    let first_done = first.try_wait().unwrap().is_some();
    assert!(!ok || first_done, "a second run used the busy work folder");
    if !first_done {
        assert!(
            stderr.contains("ds.partial is in use by another helperbones process (pid "),
            "{stderr}"
        );
    }
    let o = first.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(rig::io::dataset_dir::read_dataset(&out).is_ok() && !work.exists());
}
