//! The browser viewer (`helperbones view`, `web/helperbones.js`) in headless Chromium against the
//! rig's own runtime: a reduced DragonLeg run (`common::REDUCED_MANIFEST`, 2 helpers, through
//! `helperbones run`), its viewer served by `helperbones view --serve --port 0`, and
//! `scripts/js/web-check.mjs` (playwright-core) setting the DOF sliders to 20 random poses and
//! reading back the skinned vertex positions (three.js `SkinnedMesh.getVertexPosition`, i.e.
//! `applyBoneTransform`, in the rig's vertex order):
//! - mode "helpers" agrees with `Rig::deform` within 1e-5 of the mesh height;
//! - mode "LBS alone" agrees with the rig evaluated with its helpers at rest (no controllers);
//! - mode "nearest example" shows the dataset example nearest in the range-scaled DOF space
//!   (chosen in Rust the same way) and the per-vertex errors are `|Rig::deform - example|`.
//!
//! And `HelperBoneRig.update()` under Node (`scripts/js/update-check.mjs`): the DOFs read back
//! from primaries posed by an `AnimationMixer` on the run's baked clip, and the helpers set from
//! them, agree with the clip's poses and helper keys.
//!
//! Needs node, Debian's chromium and playwright-core (`scripts/setup.sh` installs them all; the
//! npm packages through `scripts/check-gltf.sh install`): without them the test FAILS, unless
//! `HELPERBONES_SKIP_BROWSER=1` is set.
mod common;
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rig::runtime::RigWorkspace;
use rig::Rig;
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn chromium() -> String {
    std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into())
}

/// True when node and chromium are there (and installs the pinned npm packages); panics when
/// they are not, unless `HELPERBONES_SKIP_BROWSER=1`.
fn browser_tools(what: &str) -> bool {
    let ok = |c: &str| {
        Command::new(c).arg("--version").output().map(|o| o.status.success()).unwrap_or(false)
    };
    if ok("node") && ok("npm") && ok(&chromium()) {
        let o = Command::new("bash")
            .arg(root().join("scripts/check-gltf.sh"))
            .arg("install")
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "scripts/check-gltf.sh install failed:\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        return true;
    }
    if std::env::var("HELPERBONES_SKIP_BROWSER").is_ok_and(|v| v == "1") {
        say(&format!("note: {what}: browser checks SKIPPED (HELPERBONES_SKIP_BROWSER=1)"));
        return false;
    }
    panic!(
        "{what}: node, npm or {} not found: the browser test needs them (scripts/setup.sh \
         installs them; set HELPERBONES_SKIP_BROWSER=1 to skip locally)",
        chromium()
    );
}

/// `helperbones view ... --serve --port 0`, killed (by its own handle) when dropped.
struct Server {
    child: Child,
    url: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(input: &Path, out: &Path) -> Server {
    let mut child = common::bin()
        .arg("view")
        .arg(input)
        .arg("--out")
        .arg(out)
        .args(["--serve", "--port", "0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut seen = String::new();
    let url = loop {
        match lines.next() {
            Some(Ok(l)) => {
                seen.push_str(&l);
                seen.push('\n');
                if let Some(u) = l.split(" at ").nth(1).and_then(|r| r.split(' ').next()) {
                    if l.starts_with("serving ") {
                        break u.to_string();
                    }
                }
            }
            _ => {
                let _ = child.kill();
                panic!("helperbones view --serve ended before serving:\n{seen}");
            }
        }
    };
    say(&seen);
    Server { child, url }
}

fn positions(v: &Value) -> Vec<Vector3<f64>> {
    let p = v.as_array().unwrap();
    p.chunks(3)
        .map(|c| {
            Vector3::new(c[0].as_f64().unwrap(), c[1].as_f64().unwrap(), c[2].as_f64().unwrap())
        })
        .collect()
}

fn max_dist(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max)
}

#[test]
fn viewer_in_chromium_matches_the_rig_runtime() {
    let t0 = std::time::Instant::now();
    if !browser_tools("viewer in chromium") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let manifest = dir.path().join("reduced.toml");
    let text = common::REDUCED_MANIFEST.replace("enabled = true", "enabled = false");
    std::fs::write(&manifest, text).unwrap();
    let run = dir.path().join("run");
    common::succeeded(
        common::bin().arg("run").arg(&manifest).arg("--out").arg(&run).output().unwrap(),
        &["run", "reduced.toml"],
    );
    let rig = rig::io::rig_file::read_rig(&run.join("rig/rig.json")).unwrap();
    let ds = rig::io::dataset_dir::read_dataset(&run.join("dataset")).unwrap();
    let mut at_rest = rig.clone();
    at_rest.controllers.clear();
    let h = rig.bind.height();

    // update(): the DOFs read back from primaries posed by an AnimationMixer (the run's GLB and
    // its baked clip, under Node), and the helpers set from them, against the clip's own keys.
    let o = Command::new("node")
        .arg(root().join("scripts/js/update-check.mjs"))
        .arg(run.join("export/rig.glb"))
        .output()
        .unwrap();
    assert!(o.status.success(), "update-check.mjs failed:\n{}", String::from_utf8_lossy(&o.stderr));
    let u: Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    say(&format!("HelperBoneRig.update() on the clip of export/rig.glb: {u}"));
    assert!(u["keys"].as_u64().unwrap() >= 2);
    assert!(u["dof"].as_f64().unwrap() < 1e-6, "DOFs read back: {u}");
    assert!(u["translation"].as_f64().unwrap() < 1e-6 * h, "helper translations: {u}");
    assert!(u["rotation"].as_f64().unwrap() < 1e-6, "helper rotations: {u}");
    assert!(u["helper_moved"].as_f64().unwrap() > 1e-3 * h, "the clip must move the helpers: {u}");

    let viewer = dir.path().join("viewer");
    let server = serve(&run, &viewer);
    let meta: Value =
        serde_json::from_slice(&std::fs::read(viewer.join("viewer.json")).unwrap()).unwrap();
    let ex = &meta["examples"];
    let count = ex["count"].as_u64().unwrap() as usize;
    assert_eq!(count, ds.example_count().min(128));

    // 20 random poses within the limits.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
    let poses: Vec<Vec<f64>> = (0..20)
        .map(|_| rig.skeleton.dofs.iter().map(|d| rng.random_range(d.lower..=d.upper)).collect())
        .collect();
    let spec = serde_json::json!({"poses": poses, "modes": ["helpers", "lbs", "example"]});
    let spec_path = dir.path().join("poses.json");
    std::fs::write(&spec_path, spec.to_string()).unwrap();
    let out = dir.path().join("page.json");
    let o = Command::new("node")
        .arg(root().join("scripts/js/web-check.mjs"))
        .arg(&server.url)
        .arg(&spec_path)
        .arg(&out)
        .output()
        .unwrap();
    say(&String::from_utf8_lossy(&o.stdout));
    assert!(o.status.success(), "web-check.mjs failed:\n{}", String::from_utf8_lossy(&o.stderr));
    drop(server);
    let page: Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let dof_names: Vec<String> =
        page["dofs"].as_array().unwrap().iter().map(|v| v.as_str().unwrap().into()).collect();
    assert_eq!(dof_names, rig.skeleton.dof_names());

    let ex_poses: Vec<Vec<f64>> = ex["poses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect())
        .collect();
    let ex_indices: Vec<usize> =
        ex["indices"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect();
    let nearest = |pose: &[f64]| -> usize {
        let d2 = |q: &[f64]| -> f64 {
            pose.iter()
                .zip(q)
                .zip(&rig.skeleton.dofs)
                .map(|((a, b), d)| ((a - b) / (d.upper - d.lower)).powi(2))
                .sum()
        };
        (0..ex_poses.len()).min_by(|&a, &b| d2(&ex_poses[a]).total_cmp(&d2(&ex_poses[b]))).unwrap()
    };
    let deform = |r: &Rig, pose: &[f64]| {
        let mut ws = RigWorkspace::new(r);
        let mut p = vec![Vector3::zeros(); r.bind.vertex_count()];
        r.deform(pose, &mut ws, &mut p).unwrap();
        p
    };
    let (mut worst_h, mut worst_l, mut worst_e, mut worst_err, mut helper_motion) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let results = page["results"].as_array().unwrap();
    assert_eq!(results.len(), 3 * poses.len());
    for r in results {
        let p = r["pose"].as_u64().unwrap() as usize;
        let pose = &poses[p];
        let sliders: Vec<f64> =
            r["sliders"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        // Chromium keeps a range input's value to 15 significant digits: the rig is evaluated
        // at the pose the sliders hold, which must be the one set.
        for (a, b) in sliders.iter().zip(pose) {
            assert!((a - b).abs() <= 1e-12, "pose {p}: a slider holds {a}, set to {b}");
        }
        assert_eq!(sliders.len(), pose.len());
        let pose = &sliders;
        let shown = positions(&r["positions"]);
        let ours = deform(&rig, pose);
        let lbs = deform(&at_rest, pose);
        helper_motion = helper_motion.max(max_dist(&ours, &lbs));
        match r["mode"].as_str().unwrap() {
            "helpers" => worst_h = worst_h.max(max_dist(&shown, &ours)),
            "lbs" => worst_l = worst_l.max(max_dist(&shown, &lbs)),
            "example" => {
                let k = nearest(pose);
                assert_eq!(r["nearest"]["slot"].as_u64(), Some(k as u64), "pose {p}: nearest");
                let example: Vec<Vector3<f64>> = (0..ds.vertex_count())
                    .map(|i| ds.position(ex_indices[k], i).map(|x| x as f32 as f64))
                    .collect();
                worst_e = worst_e.max(max_dist(&shown, &example));
                let errors: Vec<f64> =
                    r["errors"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
                for (i, e) in errors.iter().enumerate() {
                    worst_err = worst_err.max((e - (ours[i] - example[i]).norm()).abs());
                }
            }
            m => panic!("unexpected mode {m}"),
        }
    }
    say(&format!(
        "viewer in chromium (three.js r{}), {} vertices, {} DOFs, {} helpers, 20 random poses: \
         helpers mode vs Rig::deform {:.2e}, LBS mode vs helpers at rest {:.2e}, nearest example \
         {:.2e}, error colours {:.2e} of the mesh height (limit 1e-5); helpers move vertices by \
         up to {:.2e} of the height; {:.1} s",
        page["three"].as_str().unwrap_or("?"),
        rig.bind.vertex_count(),
        rig.skeleton.dof_count(),
        rig.helpers.len(),
        worst_h / h,
        worst_l / h,
        worst_e / h,
        worst_err / h,
        helper_motion / h,
        t0.elapsed().as_secs_f64()
    ));
    assert!(helper_motion > 1e-3 * h, "the rig's helpers must move vertices ({helper_motion})");
    assert!(worst_h < 1e-5 * h, "helpers mode deviates by {worst_h} (height {h})");
    assert!(worst_l < 1e-5 * h, "LBS mode deviates by {worst_l} (height {h})");
    assert!(worst_e < 1e-5 * h, "example mode deviates by {worst_e} (height {h})");
    assert!(worst_err < 1e-5 * h, "error colours deviate by {worst_err} (height {h})");
}

/// The vendored three.js files are the pinned npm package's, byte for byte.
#[test]
fn vendored_three_is_the_pinned_package() {
    let vendor = root().join("web/vendor/three");
    let npm = root().join("scripts/js/node_modules/three");
    // check-gltf.sh install puts three@0.187.0 into scripts/js/node_modules.
    if !browser_tools("vendored three.js") {
        return;
    }
    let pkg: Value =
        serde_json::from_slice(&std::fs::read(npm.join("package.json")).unwrap()).unwrap();
    assert_eq!(pkg["version"], "0.187.0");
    let files = rig::io::staged::list_files(&vendor).unwrap();
    assert!(files.len() >= 7, "{files:?}");
    for f in files {
        let (a, b) = (std::fs::read(vendor.join(&f)).unwrap(), std::fs::read(npm.join(&f)));
        assert!(b.is_ok_and(|b| b == a), "web/vendor/three/{f} differs from three@0.187.0's");
    }
}

/// A rig without a dataset: no examples; bad arguments are one-line errors naming the problem.
#[test]
fn view_of_a_rig_alone_and_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let rig_path = dir.path().join("rig.json");
    rig::io::rig_file::write_rig(&rig_path, &export_support::rig()).unwrap();
    let out = dir.path().join("v");
    let o = common::succeeded(
        common::bin().arg("view").arg(&rig_path).arg("--out").arg(&out).output().unwrap(),
        &["view", "rig.json"],
    );
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("nearest-example mode is off"), "{text}");
    let meta: Value =
        serde_json::from_slice(&std::fs::read(out.join("viewer.json")).unwrap()).unwrap();
    assert!(meta["examples"].is_null());
    for f in ["index.html", "viewer.js", "helperbones.js", "rig.glb", "vendor/three/LICENSE"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    assert!(!out.join("examples.bin").exists());
    // Again into the same folder: an earlier viewer is replaced.
    common::succeeded(
        common::bin().arg("view").arg(&rig_path).arg("--out").arg(&out).output().unwrap(),
        &["view", "rig.json", "again"],
    );
    let bad = |args: &[&str], want: &str| {
        let o = common::bin().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    };
    let r = rig_path.to_str().unwrap();
    let o2 = dir.path().join("v2");
    let o2 = o2.to_str().unwrap();
    bad(&["view", r, "--out", o2, "--examples", "0"], "--examples 0");
    bad(&["view", "/nonexistent/rig.json", "--out", o2], "/nonexistent/rig.json");
    std::fs::write(dir.path().join("notes.txt"), "mine").unwrap();
    bad(&["view", r, "--out", dir.path().to_str().unwrap()], "not written by helperbones");
    assert!(!Path::new(o2).exists());
    // A dynamic controller whose input the browser runtime does not compute is refused,
    // naming the input.
    let mut bones = export_support::rig_with_dynamics();
    let ch = |helper, channel| rig::ChannelRef { helper, channel };
    bones.dynamics[1] = export_support::dynamic_controller(
        3,
        2,
        rig::DynamicInput::BoneVelocity,
        vec![ch(1, 0), ch(1, 4)],
        &bones.skeleton,
    );
    bones.validate().unwrap();
    let bones_path = dir.path().join("bones.json");
    rig::io::rig_file::write_rig(&bones_path, &bones).unwrap();
    let o3 = dir.path().join("v3");
    let o3 = o3.to_str().unwrap();
    bad(&["view", bones_path.to_str().unwrap(), "--out", o3], "\"bone_velocity\"");
    assert!(!Path::new(o3).exists());
}
