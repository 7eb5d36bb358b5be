//! `helperbones generate` with `sampling.mode = "clips"` on a coarse DragonLeg (4 clips of 8
//! frames): one chunk per clip; the dataset (version 2: each example's clip and frame, the frame
//! rate) is bit-identical for 1 and 2 threads and reads back; a run killed after its first
//! finished clip resumes to the same bytes, loading that clip; a hand-edited dataset.json whose
//! clip is in two roles, or whose clip skips a frame, is refused naming the file and the clip.
mod common;

use generator::config::GeneratorConfig;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

const FILES: [&str; 4] = ["dataset.json", "bind.glb", "poses.csv", "shapes.exr"];
const FRAMES: usize = 8;
const CLIPS: usize = 4;

/// The coarse DragonLeg of the generator tests, 2 training, 1 validation and 1 test clip.
fn clips_config() -> GeneratorConfig {
    let mut cfg = common::reduced_dragonleg(8);
    cfg.sampling.mode = generator::SamplingMode::Clips;
    cfg.sampling.clips = 2;
    cfg.sampling.validation_clips = 1;
    cfg.sampling.test_clips = 1;
    cfg.sampling.frames = FRAMES;
    cfg
}

fn write_config(dir: &Path, cfg: &GeneratorConfig) -> PathBuf {
    let p = dir.join("config.toml");
    std::fs::write(&p, toml::to_string(cfg).unwrap()).unwrap();
    p
}

fn generate(cfg: &Path, out: &Path, threads: &str) -> std::process::Command {
    let mut c = common::bin();
    c.args(["generate", "--quiet", "--threads", threads, "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out);
    c
}

/// `chunks: total T, loaded L, solved S, recomputed R` from a run's stdout.
fn counts(stdout: &str) -> [usize; 4] {
    let line = stdout.lines().find(|l| l.starts_with("chunks: ")).expect(stdout);
    let v: Vec<usize> =
        line.split(',').map(|p| p.split_whitespace().last().unwrap().parse().unwrap()).collect();
    [v[0], v[1], v[2], v[3]]
}

fn same_files(a: &Path, b: &Path, what: &str) {
    for name in FILES {
        let x = std::fs::read(a.join(name)).unwrap();
        let y = std::fs::read(b.join(name)).unwrap();
        assert!(x == y, "{name} differs: {what}");
    }
}

#[test]
fn clip_run_is_identical_for_one_and_two_threads_and_bad_clips_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(tmp.path(), &clips_config());
    let mut dirs = Vec::new();
    for threads in ["1", "2"] {
        let out = tmp.path().join(format!("ds{threads}"));
        let stdout = common::ok(&mut generate(&cfg, &out, threads), "generate clips");
        assert_eq!(counts(&stdout), [CLIPS, 0, CLIPS, 0], "one chunk per clip: {stdout}");
        dirs.push(out);
    }
    same_files(&dirs[0], &dirs[1], "between --threads 1 and 2");
    let ds = rig::io::dataset_dir::read_dataset(&dirs[0]).unwrap();
    assert_eq!(ds.example_count(), CLIPS * FRAMES);
    assert_eq!(ds.role_counts(), (2 * FRAMES, FRAMES, FRAMES));
    let seq = ds.sequence.as_ref().expect("a clip dataset reads back with its sequence");
    assert_eq!(seq.fps, clips_config().dynamics.fps);
    for (k, f) in seq.frames.iter().enumerate() {
        assert_eq!(*f, rig::ClipRef { clip: (k / FRAMES) as u32, frame: (k % FRAMES) as u32 });
    }
    assert!(ds.status.iter().all(|s| s.converged), "{:?}", ds.status);
    // The poses are plan_clips' clips, frame by frame.
    let cfgv = clips_config();
    let sk = generator::asset::build_asset(&cfgv).unwrap().skeleton;
    let clips = generator::clips::plan_clips(&cfgv, &sk).unwrap();
    let all: Vec<f64> = clips.iter().flat_map(|c| c.poses.iter().copied()).collect();
    assert_eq!(ds.poses, all);
    // The flesh moves between frames (it is a motion, not one pose repeated).
    assert!(ds.offsets_of(FRAMES - 1) != ds.offsets_of(1));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dirs[0].join("dataset.json")).unwrap()).unwrap();
    assert_eq!(manifest["version"], 2);
    assert_eq!(manifest["sequence"]["clips"], CLIPS);
    assert_eq!(manifest["sequence"]["fps"], cfgv.dynamics.fps);
    assert_eq!(manifest["examples"][FRAMES + 3]["clip"], 1);
    assert_eq!(manifest["examples"][FRAMES + 3]["frame"], 3);

    // Hand edits: clip 1's frame 3 made a test example (roles kept consistent), then clip 2's
    // frame 5 renumbered 6.
    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let dir = tmp.path().join("edited");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir(&dir).unwrap();
        for name in FILES {
            std::fs::copy(dirs[0].join(name), dir.join(name)).unwrap();
        }
        let mut m = manifest.clone();
        f(&mut m);
        std::fs::write(dir.join("dataset.json"), serde_json::to_vec_pretty(&m).unwrap()).unwrap();
        let e = rig::io::dataset_dir::read_dataset(&dir).expect_err("an edited dataset was read");
        rig::error_chain(&e)
    };
    let msg = edit(&|m| {
        m["examples"][FRAMES + 3]["role"] = "test".into();
        m["roles"]["train"] = (2 * FRAMES - 1).into();
        m["roles"]["test"] = (FRAMES + 1).into();
    });
    assert!(
        msg.contains("dataset.json") && msg.contains("clip 1 is in two roles"),
        "the error should name the file and the clip: {msg}"
    );
    let msg = edit(&|m| m["examples"][2 * FRAMES + 5]["frame"] = 6.into());
    assert!(
        msg.contains("dataset.json") && msg.contains("clip 2 has frame 6 after frame 4"),
        "the error should name the file and the clip: {msg}"
    );
    let msg = edit(&|m| m["version"] = 1.into());
    assert!(msg.contains("dataset.json") && msg.contains("sequence"), "{msg}");
}

#[test]
fn killed_clip_run_resumes_to_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(tmp.path(), &clips_config());
    let reference = tmp.path().join("reference");
    common::ok(&mut generate(&cfg, &reference, "1"), "generate clips");
    // Killed as soon as its first clip is on disk.
    let out = tmp.path().join("ds");
    let work = tmp.path().join("ds.partial");
    let mut child =
        generate(&cfg, &out, "1").stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let start = Instant::now();
    loop {
        let n = if work.is_dir() { rig::io::chunks::list_chunks(&work).unwrap().len() } else { 0 };
        if n >= 1 {
            child.kill().unwrap();
            child.wait().unwrap();
            break;
        }
        assert!(child.try_wait().unwrap().is_none(), "the run finished before it could be killed");
        assert!(start.elapsed() < Duration::from_secs(120), "no clip finished in 120 s");
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(!out.join("dataset.json").exists());
    let on_disk = rig::io::chunks::list_chunks(&work).unwrap().len();
    assert!((1..CLIPS).contains(&on_disk), "{on_disk} clips on disk after the kill");
    let stdout = common::ok(&mut generate(&cfg, &out, "2"), "resume");
    assert_eq!(counts(&stdout), [CLIPS, on_disk, CLIPS - on_disk, 0], "{stdout}");
    assert!(!work.exists(), "work folder left behind");
    same_files(&reference, &out, "between an uninterrupted and a resumed run");
}
