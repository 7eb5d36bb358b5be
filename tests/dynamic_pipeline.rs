//! The dynamic helper controller through the pipeline (issue #18): a tiny clip dataset on the
//! coarse DragonLeg of `tests/generate_clips.rs` (2 training, 1 validation, 1 test clip of 80
//! frames, every clip with a sudden stop) runs generate -> fit -> controller (with
//! `[controller.dynamic]`) -> eval: `rig.json` holds a dynamic controller with spectral radius
//! below 1 driving every helper channel, `controller.json` reports the rank and the validation
//! scores, `eval.json` has the test-clip fields (LBS, static, dynamic, after-stop frames, the
//! rank curve) and the trajectory files exist, export bakes a test clip; the same run on 2
//! threads gives the same bytes, and `verify` redoes it to the same bytes.
//! A static dataset with `controller.dynamic.enabled` is refused naming the key and the dataset.
mod common;

use std::path::Path;

const FRAMES: usize = 80;

/// The manifest: the coarse leg in clips mode, 2 helpers, a short-horizon dynamic model.
fn clip_manifest(dir: &Path) -> std::path::PathBuf {
    let mut cfg = common::reduced_dragonleg(8);
    cfg.sampling.mode = generator::SamplingMode::Clips;
    cfg.sampling.clips = 2;
    cfg.sampling.validation_clips = 1;
    cfg.sampling.test_clips = 1;
    cfg.sampling.frames = FRAMES;
    cfg.sampling.stop_fraction = 1.0;
    let mut m = toml::Table::new();
    m.insert("generator".into(), toml::Value::try_from(&cfg).unwrap());
    let rest: toml::Table = toml::toml! {
        [fitter]
        helpers = 2
        iterations = 4
        [controller]
        path_length = 10
        [controller.dynamic]
        enabled = true
        horizon = 4
        past = 2
        max_rank = 3
        [eval]
        psd = false
    };
    m.extend(rest);
    let p = dir.join("clips.toml");
    std::fs::write(&p, toml::to_string(&m).unwrap()).unwrap();
    p
}

fn run(manifest: &Path, out: &Path, threads: &str) -> std::process::Output {
    common::bin()
        .args(["run", "--quiet", "--threads", threads])
        .arg(manifest)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap()
}

#[test]
fn clip_run_identifies_a_stable_dynamic_rig_and_scores_the_test_clips() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = clip_manifest(tmp.path());
    let out1 = tmp.path().join("run1");
    let o = run(&manifest, &out1, "1");
    common::succeeded(o, &["run", "clips.toml"]);

    let rig = rig::io::rig_file::read_rig(&out1.join("rig/rig.json")).unwrap();
    assert_eq!(rig.helpers.len(), 2);
    assert_eq!(rig.dynamics.len(), 1, "one dynamic controller for all helpers");
    let g = &rig.dynamics[0];
    assert_eq!(g.outputs.len(), 12, "every channel of both helpers");
    let radius = rig::dynamic::spectral_radius(g.states, &g.a);
    assert!(radius < 1.0, "spectral radius {radius}");
    assert!((g.dt - 1.0 / 60.0).abs() < 1e-15, "dt {}", g.dt);

    let c = json(&out1.join("rig/controller.json"));
    let d = &c["dynamic"];
    assert_eq!(d["rank"].as_u64().unwrap() as usize, g.states);
    assert_eq!(d["train_clips"], 2);
    assert_eq!(d["validation_clips"], 1);
    assert_eq!(d["train_frames"].as_u64().unwrap() as usize, 2 * FRAMES);
    assert!(d["spectral_radius"].as_f64().unwrap() < 1.0);
    let scores = d["scores"].as_array().unwrap();
    assert!(scores.len() > g.states && !d["validated_on_training"].as_bool().unwrap());
    assert!(!d["hankel_singular_values"].as_array().unwrap().is_empty());
    // The validation clip's frames are no fit examples: their targets were solved.
    assert!(d["frames_solved"].as_u64().unwrap() as usize >= FRAMES);

    let e = json(&out1.join("rig/eval.json"));
    let v = &e["dynamic"];
    assert_eq!(v["clips"], 1);
    assert_eq!(v["frames"].as_u64().unwrap() as usize, FRAMES);
    assert_eq!(v["states"].as_u64().unwrap() as usize, g.states);
    let after = v["after_stop_frames"].as_u64().unwrap() as usize;
    assert!(after > 0 && after < FRAMES, "the test clip stops and holds: {after}");
    for key in ["rmse_lbs", "rmse_static", "rmse_dynamic", "ratio"] {
        let x = v[key].as_f64().unwrap_or_else(|| panic!("eval.json dynamic.{key}: {v}"));
        assert!(x.is_finite() && x > 0.0, "{key} = {x}");
    }
    for key in ["rmse_lbs_after_stop", "rmse_static_after_stop", "rmse_dynamic_after_stop"] {
        assert!(v[key].as_f64().is_some_and(|x| x.is_finite() && x >= 0.0), "{key}: {v}");
    }
    // The static rig on the test clips is the rig eval scores on the test examples.
    let (a, b) = (v["rmse_static"].as_f64().unwrap(), e["rmse"].as_f64().unwrap());
    assert!((a - b).abs() <= 1e-12 * b, "{a} vs {b}");
    // The level-of-detail curve: every rank scored, re-identified; the chosen one is the rig.
    let curve = v["rank_curve"].as_array().unwrap();
    assert_eq!(curve.len(), scores.len(), "one point per rank scored");
    for (r, p) in curve.iter().enumerate() {
        assert_eq!(p["rank"].as_u64().unwrap() as usize, r);
    }
    let chosen = curve[g.states]["rmse"].as_f64().unwrap();
    assert_eq!(chosen, v["rmse_dynamic"].as_f64().unwrap(), "rank n is the stored rig");
    assert!(v["jiggle_after_stop"].as_f64().is_some_and(|x| x > 0.0), "{v}");
    let csv = std::fs::read_to_string(out1.join("rig/trajectory.csv")).unwrap();
    assert_eq!(csv.lines().count(), FRAMES + 1, "a header and one row per frame");
    assert!(csv.starts_with("frame,time_s,after_stop,sim_x"));
    for svg in ["trajectory.svg", "rank.svg"] {
        let s = std::fs::read_to_string(out1.join("rig").join(svg)).unwrap();
        assert!(s.contains("<svg") && s.contains("dynamic"), "{svg}");
    }

    // Bit-identical on 2 threads.
    let out2 = tmp.path().join("run2");
    common::succeeded(run(&manifest, &out2, "2"), &["run", "clips.toml", "--threads", "2"]);
    for f in [
        "dataset/dataset.json",
        "dataset/shapes.exr",
        "fit/fit.json",
        "rig/rig.json",
        "rig/controller.json",
        "rig/dynamic_ranks.json",
        "rig/eval.json",
        "rig/trajectory.csv",
        "rig/trajectory.svg",
        "rig/rank.svg",
        "export/rig.glb",
        "export/rig.controllers.json",
        "export/rig.test_clip.glb",
    ] {
        assert!(
            std::fs::read(out1.join(f)).unwrap() == std::fs::read(out2.join(f)).unwrap(),
            "{f} differs between 1 and 2 threads"
        );
    }
    // `verify` redoes the run in a folder of its own and finds the same bytes (the baked clip
    // once named the run folder's path).
    let o = common::bin().arg("verify").arg(out1.join("run.json")).output().unwrap();
    let o = common::succeeded(o, &["verify", "run1/run.json"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(!text.contains("FAILED"), "{text}");

    // `helperbones eval` reads the models at every rank only when named: a broken
    // `dynamic_ranks.json` beside the rig is left alone; named, it is an error naming it.
    let rc = tmp.path().join("rigcopy");
    std::fs::create_dir(&rc).unwrap();
    std::fs::copy(out1.join("rig/rig.json"), rc.join("rig.json")).unwrap();
    std::fs::write(rc.join("dynamic_ranks.json"), "[{}]").unwrap();
    let eval = |extra: &[&str], out: &str| {
        common::bin()
            .arg("eval")
            .arg(rc.join("rig.json"))
            .arg(out1.join("dataset"))
            .args(["--no-maps", "--no-psd", "--quiet", "--out"])
            .arg(tmp.path().join(out))
            .args(extra)
            .output()
            .unwrap()
    };
    let o = common::succeeded(eval(&[], "eval-plain"), &["eval", "rigcopy/rig.json"]);
    drop(o);
    let plain = json(&tmp.path().join("eval-plain/eval.json"));
    assert_eq!(plain["dynamic"]["rank_curve"].as_array().map(Vec::len), Some(0));
    let named = rc.join("dynamic_ranks.json");
    let o = eval(&["--dynamic-ranks", named.to_str().unwrap()], "eval-named");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("dynamic_ranks.json"), "{err}");
    assert!(!tmp.path().join("eval-named/eval.json").exists(), "nothing written");
}

#[test]
fn static_dataset_with_dynamic_enabled_is_refused_naming_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let m = tmp.path().join("static.toml");
    let text = format!(
        "{}\n[controller.dynamic]\nenabled = true\n",
        common::reduced_manifest_without_study()
    );
    std::fs::write(&m, text).unwrap();
    let out = tmp.path().join("run");
    let o = common::bin()
        .args(["run", "--quiet", "--stages", "controller"])
        .arg(&m)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success(), "a static dataset with dynamics was accepted");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("controller.dynamic.enabled") && err.contains("is static"),
        "the error should name the key: {err}"
    );
    assert!(err.contains("dataset"), "the error should name the dataset: {err}");
    assert!(!out.join("rig/rig.json").exists(), "no rig was written");
}

/// `pipelines/dragonleg-dynamic.toml` loads and validates, with clips and the dynamic controller
/// on.
#[test]
fn dynamic_manifest_loads() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let m = root.join("pipelines/dragonleg-dynamic.toml");
    let o = common::bin().args(["run", "--print-config"]).arg(&m).output().unwrap();
    let o = common::succeeded(o, &["run", "--print-config", "pipelines/dragonleg-dynamic.toml"]);
    let text = String::from_utf8_lossy(&o.stdout);
    for want in [
        "mode = \"clips\"",
        "[controller.dynamic]",
        "enabled = true",
        "helpers = 12",
        "output_weight = \"vertex\"",
        "refine = 3",
        "after_stop_weight = 10.0",
    ] {
        assert!(text.contains(want), "{want} not in the printed configuration:\n{text}");
    }
}
