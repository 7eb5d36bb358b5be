//! End-to-end tests of `helperbones run / verify / study` on a reduced manifest written by the
//! test (tens of poses, a coarse mesh, few iterations): a rerun does no work, changing
//! `[fitter]` reruns the fit and what follows but not the generator, `verify` passes, 1 and 2
//! threads give the same hashes, a bad key exits 2 naming the dotted key.
use serde_json::Value;
use std::path::Path;
use std::process::Output;

mod common;
use common::REDUCED_MANIFEST as REDUCED;

fn run(args: &[&str]) -> Output {
    let out = common::bin().args(args).output().expect("the binary runs");
    out
}

fn ok(args: &[&str]) -> Output {
    common::succeeded(run(args), args)
}

fn record(dir: &Path) -> Value {
    common::run_record(dir)
}

fn cached(r: &Value, stage: &str) -> bool {
    r["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == stage)
        .unwrap_or_else(|| panic!("no stage {stage}"))["cached"]
        .as_bool()
        .unwrap()
}

/// The non-volatile outputs and their hashes.
fn stable_outputs(r: &Value) -> Vec<(String, String)> {
    let volatile: Vec<&str> = r["stages"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|s| s["volatile"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()))
        .collect();
    r["outputs"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| !volatile.contains(&k.as_str()))
        .map(|(k, v)| (k.clone(), v.as_str().unwrap().to_string()))
        .collect()
}

#[test]
fn run_rerun_change_verify_and_threads() {
    let t = tempfile::tempdir().unwrap();
    let manifest = t.path().join("reduced.toml");
    // The reduced manifest's [study] table (its last) with 2 seeds and both methods.
    let reduced = format!("{REDUCED}seeds = [1, 2]\nmethods = [\"random\", \"selected\"]\n");
    std::fs::write(&manifest, &reduced).unwrap();
    let (m, a, b) = (manifest.to_str().unwrap(), t.path().join("a"), t.path().join("b"));
    let (a_s, b_s) = (a.to_str().unwrap(), b.to_str().unwrap());

    // First run, one thread.
    ok(&["run", m, "--out", a_s, "--threads", "1"]);
    let r1 = record(&a);
    assert_eq!(r1["schema"], "helperbones.run");
    assert!(r1["work_done"].as_bool().unwrap());
    for stage in ["generate", "fit", "controller", "eval", "export", "study"] {
        assert!(!cached(&r1, stage), "{stage} ran");
    }
    for f in [
        "dataset/dataset.json",
        "rig/rig.json",
        "rig/eval.json",
        "export/rig.glb",
        "export/rig.mel",
        "export/rig.py",
        "study/study.csv",
        "study/study.png",
        "study/study.svg",
    ] {
        assert!(a.join(f).is_file(), "{f} written");
        assert!(r1["outputs"][f].as_str().is_some_and(|h| h.len() == 64), "{f} hashed in run.json");
    }
    let manifest_abs = std::fs::canonicalize(&manifest).unwrap();
    assert!(
        r1["inputs"][manifest_abs.to_str().unwrap()].is_string(),
        "the manifest is hashed as an input"
    );
    assert_eq!(r1["configuration"]["fitter"]["helpers"], 2);
    let eval: Value =
        serde_json::from_slice(&std::fs::read(a.join("rig/eval.json")).unwrap()).unwrap();
    let rmse = eval["rmse"].as_f64().unwrap();
    assert!(rmse.is_finite() && rmse > 0.0);
    // The PSD baseline side by side; timings only in run.json (eval.json is the same bytes on
    // every run and thread count).
    for key in ["rmse_psd", "max_error_psd", "p95_error_psd", "sigma_psd", "lambda_psd"] {
        assert!(eval[key].as_f64().is_some_and(f64::is_finite), "eval.json {key}");
    }
    assert!(eval["runtime_bytes_psd"].as_u64().unwrap() > eval["runtime_bytes"].as_u64().unwrap());
    assert!(eval["centres_psd"].as_u64().unwrap() >= 1 && eval["kernel_psd"] == "gaussian");
    assert!(eval["us_per_pose_psd"].is_null() && eval["us_per_pose"].is_null());
    let fig = &r1["figures"]["eval"];
    assert!(fig["us_per_pose_psd"].as_f64().is_some_and(|u| u > 0.0), "run.json has the timing");
    assert_eq!(fig["rmse_psd"], eval["rmse_psd"]);
    assert_eq!(
        r1["figures"]["eval"]["rmse"].as_f64(),
        Some(rmse),
        "headline figures come from eval.json"
    );
    // The study: 2 seeds of random subsets and the seed-independent selected subsets.
    let csv = std::fs::read_to_string(a.join("study/study.csv")).unwrap();
    assert_eq!(
        csv.lines().next(),
        Some(
            "method,seed,examples,helpers,rmse,max_error,fit_seconds,nonzero_terms,capped,\
             helper_transform,psd_rmse,psd_max_error,psd_us_per_pose,psd_runtime_bytes"
        )
    );
    // Every row carries its family and the PSD baseline of its subset (the reduced dataset has
    // validation examples to choose it on).
    for line in csv.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        assert_eq!(c[9], "rigid", "{line}");
        let psd_rmse: f64 = c[10].parse().unwrap();
        assert!(psd_rmse.is_finite() && psd_rmse > 0.0, "{line}");
    }
    let cells: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    let keys: Vec<(&str, &str, &str, &str)> =
        cells.iter().map(|c| (c[0], c[1], c[2], c[3])).collect();
    // The full set: the 24 training poses less any the status filter skips.
    let full = cells[2][2];
    assert!(full.parse::<usize>().unwrap() > 8, "{csv}");
    let mut want = Vec::new();
    for (method, seed) in [("random", "1"), ("random", "2"), ("selected", "")] {
        for n in ["8", full] {
            for h in ["0", "1"] {
                want.push((method, seed, n, h));
            }
        }
    }
    assert_eq!(keys, want, "(method, seed) x 2 sizes x 2 helper counts, in order");
    let rmse = |i: usize| cells[i][4].parse::<f64>().unwrap();
    assert!((0..cells.len()).all(|i| rmse(i).is_finite() && rmse(i) > 0.0));
    // All training examples: the same subset, the same fit, for every curve.
    for (a_, b_) in [(2, 6), (3, 7), (2, 10), (3, 11)] {
        assert_eq!(cells[a_][4], cells[b_][4], "the full set scores alike in every curve");
    }
    // 8 of 24: the two seeds draw different subsets (their scores differ).
    assert_ne!(cells[0][4], cells[4][4], "seed 1 and seed 2 differ at 8 examples");
    let md = std::fs::read_to_string(a.join("study/study.md")).unwrap();
    assert!(md.contains("Examples needed to come within 5 %"), "{md}");
    assert!(md.contains("| helpers | full-data RMSE (mm) | random | selected |"), "{md}");

    // Same manifest, two threads, another folder: the same bytes.
    ok(&["run", m, "--out", b_s, "--threads", "2"]);
    assert_eq!(
        stable_outputs(&r1),
        stable_outputs(&record(&b)),
        "1 and 2 threads give the same hashes"
    );

    // Rerun with nothing changed: no work, and it says so.
    let out = ok(&["run", m, "--out", a_s]);
    let r2 = record(&a);
    assert!(!r2["work_done"].as_bool().unwrap());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("nothing to do"),
        "the rerun says it did nothing"
    );
    assert_eq!(stable_outputs(&r1), stable_outputs(&r2));

    // verify redoes the run in a temporary folder and checks every hash.
    let out = ok(&["verify", a.join("run.json").to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("verify: passed"));

    // Change [fitter]: the fit and what follows rerun, the generator does not.
    std::fs::write(
        &manifest,
        reduced.replace("helpers = 2\niterations = 4", "helpers = 1\niterations = 4"),
    )
    .unwrap();
    ok(&["run", m, "--out", a_s]);
    let r3 = record(&a);
    assert!(cached(&r3, "generate"), "the generator is not rerun");
    for stage in ["fit", "controller", "eval", "export", "study"] {
        assert!(!cached(&r3, stage), "{stage} reran after [fitter] changed");
    }
    assert_eq!(r3["outputs"]["dataset/shapes.exr"], r1["outputs"]["dataset/shapes.exr"]);
    assert_ne!(r3["outputs"]["fit/rig.json"], r1["outputs"]["fit/rig.json"]);

    // A tampered output fails verification of the new record? No: verify redoes from the
    // configuration; tampering with a recorded hash must make it fail.
    let mut bad = r3.clone();
    bad["outputs"]["rig/rig.json"] = Value::String("0".repeat(64));
    std::fs::write(t.path().join("bad.json"), serde_json::to_vec(&bad).unwrap()).unwrap();
    let out = run(&["verify", t.path().join("bad.json").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "verify fails on a wrong hash");
    assert!(String::from_utf8_lossy(&out.stdout).contains("output differs: rig/rig.json"));
}

#[test]
fn bad_key_exits_2_naming_the_dotted_key() {
    let t = tempfile::tempdir().unwrap();
    let m = t.path().join("bad.toml");
    std::fs::write(&m, "[fitter]\nhelpers = \"four\"\n").unwrap();
    let out = run(&["run", m.to_str().unwrap(), "--out", t.path().join("o").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("fitter.helpers: expected an integer >= 0, found \"four\""), "{err}");
    assert!(err.contains("bad.toml:2"), "names the file and line: {err}");
    assert!(!t.path().join("o").exists(), "nothing is written");

    std::fs::write(&m, "[generator.sampling]\nposes = 10\nseeed = 3\n").unwrap();
    let out = run(&["run", m.to_str().unwrap(), "--out", t.path().join("o").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("generator.sampling.seeed: unknown key"), "{err}");
    assert!(err.contains("bad.toml:3"), "{err}");

    // A value the stage would refuse is refused before any stage runs.
    std::fs::write(&m, "[fitter]\ntolerance = -1.0\n").unwrap();
    let out = run(&["run", m.to_str().unwrap(), "--out", t.path().join("o").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("fitter: invalid configuration: tolerance"), "{err}");
    assert!(!t.path().join("o").exists(), "nothing ran");
}

#[test]
fn default_manifest_parses() {
    // pipeline.toml at the root must stay valid (every key documented there exists).
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let m = root.join("pipeline.toml");
    let out = run(&["run", m.to_str().unwrap(), "--stages", "nope"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown stage `nope`"),
        "the manifest parsed, then the stage name was refused: {err}"
    );
}

/// One fit folder format: `helperbones controller --fit` reads a run's `fit/` and writes the
/// same `rig.json`, byte for byte, as the run's controller stage.
#[test]
fn controller_reads_the_pipelines_fit_folder() {
    let t = tempfile::tempdir().unwrap();
    let manifest = t.path().join("reduced.toml");
    std::fs::write(&manifest, REDUCED).unwrap();
    let out = t.path().join("run");
    let (m, o) = (manifest.to_str().unwrap(), out.to_str().unwrap());
    ok(&["run", m, "--out", o, "--stages", "controller"]);
    // The manifest's [controller] table, as the command's --config.
    let cfg = t.path().join("controller.toml");
    std::fs::write(&cfg, "path_length = 10\n").unwrap();
    let cli = t.path().join("cli");
    let dataset = out.join("dataset");
    let fit = out.join("fit");
    ok(&[
        "controller",
        dataset.to_str().unwrap(),
        "--fit",
        fit.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        cli.to_str().unwrap(),
    ]);
    let a = std::fs::read(out.join("rig/rig.json")).unwrap();
    let b = std::fs::read(cli.join("rig.json")).unwrap();
    assert!(a == b, "the command's rig.json differs from the stage's");
    let rig = rig::io::rig_file::read_rig(&cli.join("rig.json")).unwrap();
    assert!(!rig.controllers.is_empty());
}

/// Every manifest in `pipelines/` loads (its `asset` file included) and validates: `run
/// --print-config` exits 0 and shows the asset's values, and the volume guard each one runs
/// with: the default (`J0 = 0.7`), or the old one that a manifest of older figures pins.
#[test]
fn pipelines_manifests_load_with_their_assets() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The old volume guard, which the manifests of figures measured before 2026-12-24 pin.
    let old_guard = "volume_guard_below = 0.5\nnear_bone_guard = 0.0\n";
    for (m, expect) in [
        ("pipelines/stylized-dragonleg.toml", "ring_vertices = 64"),
        ("pipelines/stylized-dragonleg.toml", "volume_guard_below = 0.7\n"),
        ("pipelines/miranda-arm.toml", "[generator.body]"),
        ("pipelines/miranda-arm.toml", "volume_guard_below = 0.7\nnear_bone_guard = 5.0\n"),
        ("pipelines/dragonleg-embedded.toml", "ring_vertices = 12"),
        ("pipeline.toml", "volume_guard_below = 0.7\n"),
        ("pipelines/dragonleg-embedded.toml", old_guard),
        ("pipelines/study-dragonleg.toml", old_guard),
        ("pipelines/similarity-dragonleg.toml", old_guard),
        ("pipelines/dragonleg-dynamic.toml", old_guard),
        ("pipelines/study-stylized-dragonleg.toml", old_guard),
    ] {
        let out = ok(&["run", root.join(m).to_str().unwrap(), "--print-config"]);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains(expect), "{m}: {expect} not in the printed configuration:\n{text}");
    }
}

/// A manifest over an asset with an embedded render surface (a reduced Stylized DragonLeg:
/// the asset file's muscles and DOFs, a coarser render tube and a coarser simulation tube) runs
/// every stage, gives the same bytes on 1 and 2 threads, and `verify` passes.
#[test]
fn embedded_asset_run_is_thread_independent_and_verifies() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let t = tempfile::tempdir().unwrap();
    let asset = root.join("data/stylized-dragonleg.toml");
    let text = format!(
        "[generator]\nasset = {:?}\n[generator.surface]\nrings = 30\nring_vertices = 16\n\
         [generator.simulation]\nrings = 17\nring_vertices = 10\n\
         [generator.sampling]\nmode = \"lhs\"\nposes = 16\nvalidation_fraction = 0.25\n\
         test_fraction = 0.25\nchunk = 4\n[generator.solver]\ntolerance = 1e-4\n\
         [fitter]\nhelpers = 1\niterations = 3\n[controller]\npath_length = 8\n\
         [export.glb]\nclip_frames = 3\n",
        asset.to_str().unwrap()
    );
    let manifest = t.path().join("embedded.toml");
    std::fs::write(&manifest, text).unwrap();
    let m = manifest.to_str().unwrap();
    let (a, b) = (t.path().join("a"), t.path().join("b"));
    ok(&["run", m, "--out", a.to_str().unwrap(), "--threads", "1"]);
    ok(&["run", m, "--out", b.to_str().unwrap(), "--threads", "2"]);
    let (ra, rb) = (record(&a), record(&b));
    assert_eq!(ra["configuration"]["generator"]["simulation"]["rings"], 17);
    assert_eq!(ra["figures"]["generate"]["vertices"], 30 * 16 + 2);
    assert_eq!(stable_outputs(&ra), stable_outputs(&rb));
    ok(&["verify", a.join("run.json").to_str().unwrap()]);
}
