//! Runs that know their build (issue #19): every stage is keyed on the build identity, so a
//! binary built from other sources (here: `HELPERBONES_BUILD_SALT`, which stands for a rebuild)
//! reruns every stage while an unchanged build stays cached; `run.json` records the build, the
//! SIMD level and the CPU features, and `verify` prints both builds when outputs differ. Shards
//! carry the same record in their header: `merge` refuses shards of two builds or two SIMD
//! levels, naming both folders, and writes nothing.
use serde_json::Value;
use std::path::Path;
use std::process::Output;

mod common;
use common::REDUCED_MANIFEST as REDUCED;

const SALT: &str = "HELPERBONES_BUILD_SALT";
const STAGES: &str = "generate,fit,controller,eval,export";

fn run(args: &[&str], salt: Option<&str>) -> Output {
    let mut c = common::bin();
    c.args(args).env_remove(SALT);
    if let Some(s) = salt {
        c.env(SALT, s);
    }
    c.output().expect("the binary runs")
}

fn ok(args: &[&str], salt: Option<&str>) -> Output {
    common::succeeded(run(args, salt), args)
}

fn record(dir: &Path) -> Value {
    common::run_record(dir)
}

fn cached(r: &Value) -> Vec<(String, bool)> {
    r["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["name"].as_str().unwrap().to_string(), s["cached"].as_bool().unwrap()))
        .collect()
}

#[test]
fn a_rebuilt_binary_reruns_every_stage_and_an_unchanged_one_stays_cached() {
    let t = tempfile::tempdir().unwrap();
    let manifest = t.path().join("reduced.toml");
    std::fs::write(&manifest, REDUCED).unwrap();
    let (m, a) = (manifest.to_str().unwrap(), t.path().join("a"));
    let a_s = a.to_str().unwrap();
    ok(&["run", m, "--out", a_s, "--stages", STAGES], None);
    let r1 = record(&a);
    let build = &r1["build"];
    let id = build["build"].as_str().unwrap();
    assert_eq!(id.len(), 64, "{build}");
    assert!(build["simd"].as_str().unwrap().starts_with(std::env::consts::ARCH), "{build}");
    assert!(build["cpu_features"].is_array(), "{build}");
    assert_eq!(cached(&r1).len(), 5);
    assert!(cached(&r1).iter().all(|(_, c)| !c), "{:?}", cached(&r1));

    // The same build: nothing to do.
    let out = ok(&["run", m, "--out", a_s, "--stages", STAGES], None);
    assert!(String::from_utf8_lossy(&out.stderr).contains("nothing to do"));
    let r2 = record(&a);
    assert!(cached(&r2).iter().all(|(_, c)| *c), "{:?}", cached(&r2));
    assert_eq!(r2["build"], r1["build"]);

    // Another build (what a rebuilt binary is): every stage reruns, and says which build.
    ok(&["run", m, "--out", a_s, "--stages", STAGES], Some("rebuilt"));
    let r3 = record(&a);
    assert!(cached(&r3).iter().all(|(_, c)| !c), "{:?}", cached(&r3));
    let id3 = r3["build"]["build"].as_str().unwrap();
    assert_ne!(id3, id);
    assert_eq!(id3.len(), 64);
    for (s1, s3) in r1["stages"].as_array().unwrap().iter().zip(r3["stages"].as_array().unwrap()) {
        assert_ne!(s1["key"], s3["key"], "stage {} keeps its key across builds", s1["name"]);
    }
    // The outputs are the same bytes (the code did not change, only its identity).
    assert_eq!(r3["outputs"]["dataset/shapes.exr"], r1["outputs"]["dataset/shapes.exr"]);
    // And that build, unchanged, stays cached.
    ok(&["run", m, "--out", a_s, "--stages", STAGES], Some("rebuilt"));
    assert!(cached(&record(&a)).iter().all(|(_, c)| *c));

    // verify prints the recorded build and this one when outputs differ.
    let mut bad = r1.clone();
    bad["outputs"]["rig/rig.json"] = Value::String("0".repeat(64));
    let bad_path = t.path().join("bad.json");
    std::fs::write(&bad_path, serde_json::to_vec(&bad).unwrap()).unwrap();
    let out = run(&["verify", bad_path.to_str().unwrap()], Some("other"));
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("output differs: rig/rig.json"), "{text}");
    let simd = r1["build"]["simd"].as_str().unwrap();
    assert!(text.contains(&format!("recorded run: build {id} (simd {simd}")), "{text}");
    let line =
        text.lines().find(|l| l.starts_with("this redo:")).unwrap_or_else(|| panic!("{text}"));
    assert!(!line.contains(id) && line.contains(&format!("(simd {simd}")), "{line}");
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn merge_refuses_shards_of_two_builds_or_two_simd_levels() {
    let t = tempfile::tempdir().unwrap();
    let cfg = t.path().join("config.toml");
    std::fs::write(&cfg, toml::to_string(&common::reduced_dragonleg(7)).unwrap()).unwrap();
    let shard = |i: usize, salt: Option<&str>| {
        let dir = t.path().join(format!("shard{i}"));
        let spec = format!("{i}/2");
        ok(&["generate", "--quiet", "--config", s(&cfg), "--shard", &spec, "--out", s(&dir)], salt);
        dir
    };
    let (s0, s1) = (shard(0, None), shard(1, None));
    let header = |d: &Path| -> Value {
        serde_json::from_slice(&std::fs::read(d.join("header.json")).unwrap()).unwrap()
    };
    let h1 = header(&s1);
    let level = h1["solved_by"]["simd"].as_str().unwrap().to_string();
    assert!(level.starts_with(std::env::consts::ARCH), "{h1}");
    assert_eq!(h1["inputs"]["build"], h1["solved_by"]["build"]);
    let out = t.path().join("merged");
    ok(&["merge", s(&s0), s(&s1), "--out", s(&out)], None);
    std::fs::remove_dir_all(&out).unwrap();

    // Shard 1 as another machine would have solved it: another SIMD level.
    let mut other = h1.clone();
    other["solved_by"]["simd"] = Value::String("x86_64: pulp scalar, gemm portable".into());
    std::fs::write(s1.join("header.json"), serde_json::to_vec_pretty(&other).unwrap()).unwrap();
    let o = run(&["merge", s(&s0), s(&s1), "--out", s(&out)], None);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("different SIMD code paths"), "{e}");
    assert!(e.contains(s(&s0)) && e.contains(s(&s1)), "{e}");
    assert!(e.contains(&level) && e.contains("pulp scalar, gemm portable"), "{e}");
    assert!(!out.exists(), "nothing is written");
    // Resuming that folder on this machine is refused too (its chunks would be mixed).
    std::fs::rename(&s1, t.path().join("shard1.partial")).unwrap();
    let o =
        run(&["generate", "--quiet", "--config", s(&cfg), "--shard", "1/2", "--out", s(&s1)], None);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("solved with SIMD level `x86_64: pulp scalar"), "{e}");
    assert!(e.contains(&format!("this machine's is `{level}`")), "{e}");
    std::fs::remove_dir_all(t.path().join("shard1.partial")).unwrap();

    // Shard 1 from another build: not a shard of the same run, naming the build.
    let s1 = shard(1, Some("rebuilt"));
    let o = run(&["merge", s(&s0), s(&s1), "--out", s(&out)], None);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("not a shard of the same run") && e.contains("build: "), "{e}");
    assert!(e.contains(s(&s0)) && e.contains(s(&s1)), "{e}");
    assert!(!out.exists(), "nothing is written");
}
