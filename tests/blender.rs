//! End to end in Blender: `helperbones export RIG --gltf rig.glb --blender rig.py`, then Debian's
//! `blender` headless (`-b`, `--factory-startup`, `--disable-autoexec`: no Python drivers could
//! run) on the script and `tests/blender_harness.py`, one Blender process per rig: 20 random
//! poses within the DOF limits set on the primaries' Euler channels, the depsgraph evaluates the
//! drivers and the Armature modifier, and the evaluated vertex positions must agree with
//! `Rig::deform` within 1e-5 of the mesh height; the helpers' channel properties must agree with
//! the controllers; every driver must be a valid simple expression. The rigs: a hand-built one
//! with large helper rotations (|w| up to about 2.7 rad) and polynomials longer than one driver
//! expression; the default DragonLeg rig (`pipeline.toml` with 40 Latin-hypercube training
//! poses, through `helperbones run`, as in `tests/export.rs`).
//!
//! Without `blender` on the PATH these tests FAIL (scripts/setup.sh installs it), unless
//! `HELPERBONES_SKIP_BLENDER=1` is set, which skips only the Blender runs (for a local machine
//! without Blender; CI never sets it).
mod common;
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rig::io::blender::{driver_count, BlenderConfig};
use rig::model::{Controller, HelperBone, PolyTerm, Rig};
use rig::runtime::RigWorkspace;
use rig::skeleton::{Channel, Dof};
use serde_json::Value;
use std::io::Write;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

/// Poses per rig.
const POSES: usize = 20;
/// Largest deviation from `Rig::deform`, as a fraction of the mesh height.
const TOLERANCE: f64 = 1e-5;

/// A line in the test output even when libtest captures the test's output.
fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// Whether Blender runs: true when `blender --version` succeeds; panics when it does not,
/// unless `HELPERBONES_SKIP_BLENDER=1` (then false, with a note in the test output).
fn have_blender(what: &str) -> bool {
    let ok = Command::new("blender")
        .arg("--version")
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        return true;
    }
    if std::env::var("HELPERBONES_SKIP_BLENDER").is_ok_and(|v| v == "1") {
        say(&format!(
            "note: {what}: Blender check SKIPPED (blender absent, HELPERBONES_SKIP_BLENDER=1)"
        ));
        return false;
    }
    panic!(
        "{what}: blender not found: this test runs the exported script in Blender \
         (scripts/setup.sh installs it; set HELPERBONES_SKIP_BLENDER=1 to skip locally)"
    );
}

/// `count` poses drawn uniformly within the DOF limits, shape `(count, D)`.
fn random_poses(rig: &Rig, count: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| rig.skeleton.dofs.iter().map(|d| rng.random_range(d.lower..=d.upper)).collect())
        .collect()
}

/// What one Blender run measured.
struct Measured {
    /// Max |Blender - Rig::deform| over all poses and vertices / mesh height.
    deviation: f64,
    /// Max |Rig::deform - bind| / height (how far the poses move the mesh).
    moved: f64,
    /// Max |Rig::deform - the same rig without controllers| / height (what the drivers add).
    helper_effect: f64,
    /// Max |channel property - controller channel| (metres or radians).
    channel_error: f64,
    drivers: usize,
    blender: String,
    seconds: f64,
}

/// Exports `rig` (written to `dir/rig.json`) with `--gltf` and `--blender`, runs Blender on the
/// script and the harness, and compares with `Rig::deform`. None when Blender is skipped.
fn check_in_blender(rig: &Rig, dir: &Path, what: &str, seed: u64) -> Option<Measured> {
    let rig_json = dir.join("rig.json");
    rig::io::rig_file::write_rig(&rig_json, rig).unwrap();
    let (glb, py) = (dir.join("rig.glb"), dir.join("rig.py"));
    let o = common::succeeded(
        common::bin()
            .arg("export")
            .arg(&rig_json)
            .arg("--gltf")
            .arg(&glb)
            .arg("--blender")
            .arg(&py)
            .output()
            .unwrap(),
        &["export", "--blender"],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    let drivers = driver_count(rig, &BlenderConfig::default());
    assert!(
        stdout.contains("Blender script") && stdout.contains(&format!("{drivers} drivers")),
        "{stdout}"
    );
    if !have_blender(what) {
        return None;
    }
    let poses = random_poses(rig, POSES, seed);
    let poses_json = dir.join("poses.json");
    std::fs::write(&poses_json, serde_json::json!({ "poses": poses }).to_string()).unwrap();
    let out_json = dir.join("blender.json");
    let harness = export_support::repo_root().join("tests/blender_harness.py");
    let start = Instant::now();
    let o = Command::new("blender")
        .args(["-b", "--factory-startup", "--disable-autoexec", "--python-exit-code", "1"])
        .arg("--python")
        .arg(&py)
        .arg("--python")
        .arg(&harness)
        .arg("--")
        .arg(&poses_json)
        .arg(&out_json)
        .output()
        .unwrap();
    let seconds = start.elapsed().as_secs_f64();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success() && out_json.is_file(), "{what}: blender failed:\n{out}\n{err}");
    assert!(out.contains("drivers (simple expressions)"), "{what}: the script's summary:\n{out}");
    let v: Value = serde_json::from_slice(&std::fs::read(&out_json).unwrap()).unwrap();

    // The drivers: as many as the script promises, all valid simple expressions, none blocked.
    assert_eq!(v["drivers"].as_u64(), Some(drivers as u64), "{what}: driver count");
    assert_eq!(v["invalid"], serde_json::json!([]), "{what}: invalid drivers");
    assert_eq!(v["not_simple"], serde_json::json!([]), "{what}: drivers needing Python");
    assert_eq!(v["autoexec_fail"], Value::Bool(false), "{what}: a Python driver was blocked");

    let h = rig.bind.height();
    let mut ws = RigWorkspace::new(rig);
    let mut bare = rig.clone();
    bare.controllers.clear();
    let mut ws_bare = RigWorkspace::new(&bare);
    let n = rig.bind.vertex_count();
    let (mut ours, mut theirs) = (vec![Vector3::zeros(); n], vec![Vector3::zeros(); n]);
    let mut m = Measured {
        deviation: 0.0,
        moved: 0.0,
        helper_effect: 0.0,
        channel_error: 0.0,
        drivers,
        blender: v["blender"].as_str().unwrap_or("?").to_string(),
        seconds,
    };
    let positions = v["positions"].as_array().unwrap();
    let channels = v["channels"].as_array().unwrap();
    assert_eq!(positions.len(), POSES);
    for (k, pose) in poses.iter().enumerate() {
        let p = positions[k].as_array().unwrap();
        assert_eq!(p.len(), 3 * n, "{what}: pose {k}: vertex count");
        rig.deform(pose, &mut ws, &mut ours).unwrap();
        bare.deform(pose, &mut ws_bare, &mut theirs).unwrap();
        for i in 0..n {
            let b = Vector3::new(
                p[3 * i].as_f64().unwrap(),
                p[3 * i + 1].as_f64().unwrap(),
                p[3 * i + 2].as_f64().unwrap(),
            );
            m.deviation = m.deviation.max((b - ours[i]).norm() / h);
            m.moved = m.moved.max((ours[i] - rig.bind.positions[i]).norm() / h);
            m.helper_effect = m.helper_effect.max((ours[i] - theirs[i]).norm() / h);
        }
        for (hh, ctl) in rig.controllers.iter().enumerate() {
            let want = ctl.channels(pose);
            for c in 0..6 {
                let got = channels[k][hh][c].as_f64().unwrap();
                m.channel_error = m.channel_error.max((got - want[c]).abs());
            }
        }
    }
    assert!(m.channel_error < 1e-5, "{what}: channel properties off by {:.3e}", m.channel_error);
    assert!(
        m.deviation < TOLERANCE,
        "{what}: Blender deviates from Rig::deform by {:.3e} of the mesh height (limit {TOLERANCE:e})",
        m.deviation
    );
    assert!(m.moved > 0.05, "{what}: the poses must move the mesh ({:.3})", m.moved);
    say(&format!(
        "checked {what} in Blender {}: {POSES} random poses within the DOF limits, {} vertices, \
         {drivers} drivers (all simple expressions, auto-run off): max deviation from \
         Rig::deform {:.2e} of the mesh height (limit {TOLERANCE:e}); the helpers move vertices \
         by up to {:.2e} of the height; channel properties within {:.1e}; largest displacement \
         {:.3} of the height; Blender ran {:.1} s",
        m.blender, n, m.deviation, m.helper_effect, m.channel_error, m.moved, m.seconds
    ));
    Some(m)
}

/// A leg with five DOFs (hip X/Y/Z, knee X, ankle X), joint orients, a capped cylinder of 2 m,
/// and two helpers whose controllers turn them a lot (|w| up to about 2.7 rad) with every kind
/// of term; helper1's channels use all 21 terms (longer than one driver expression).
fn hand_built_rig() -> Rig {
    let mut skeleton = rig::testing::leg();
    skeleton.joints[0].orient = UnitQuaternion::from_euler_angles(0.2, -0.3, 0.1);
    skeleton.joints[2].orient = UnitQuaternion::from_euler_angles(-0.4, 0.5, 0.3);
    skeleton.dofs.insert(1, Dof { joint: 0, channel: Channel::RotateY, lower: -0.5, upper: 0.5 });
    skeleton.dofs.push(Dof { joint: 2, channel: Channel::RotateX, lower: -0.6, upper: 0.6 });
    let bind = export_support::cylinder(17, 16);
    let weights = export_support::weights(&bind, true);
    let helpers = vec![
        HelperBone {
            name: "helper1".into(),
            parent: 1,
            rest: Isometry3::from_parts(
                Vector3::new(0.0, 1.0, 0.15).into(),
                UnitQuaternion::from_euler_angles(0.4, -0.7, 1.1),
            ),
        },
        HelperBone {
            name: "helper2".into(),
            parent: 0,
            rest: Isometry3::from_parts(
                Vector3::new(0.0, 1.5, -0.15).into(),
                UnitQuaternion::from_euler_angles(-0.9, 0.3, 0.6),
            ),
        },
    ];
    // helper1: every monomial of the five DOFs; the knee (q3, 0..2 rad) turns it by up to ~2.7 rad.
    let mut terms = vec![PolyTerm::Constant];
    for a in 0..5u16 {
        terms.push(PolyTerm::Linear { d: a });
        terms.push(PolyTerm::Square { d: a });
        for b in a + 1..5 {
            terms.push(PolyTerm::Cross { a, b });
        }
    }
    let coefficients = terms
        .iter()
        .enumerate()
        .map(|(t, term)| {
            let s = ((t as f64) * 1.7).sin() * 0.0312345678;
            match term {
                PolyTerm::Linear { d: 3 } => [0.01, -0.02, 0.03, 1.05, -0.35, 0.4],
                PolyTerm::Square { d: 3 } => [0.004, 0.0, -0.006, 0.12, 0.05, -0.07],
                _ => [s, -0.5 * s, 0.25 * s, 3.0 * s, -2.0 * s, s],
            }
        })
        .collect();
    let controllers = vec![
        Controller { terms, coefficients, log_scale: Vec::new() },
        Controller {
            terms: vec![
                PolyTerm::Constant,
                PolyTerm::Linear { d: 0 },
                PolyTerm::Linear { d: 1 },
                PolyTerm::Square { d: 0 },
                PolyTerm::Cross { a: 0, b: 2 },
            ],
            coefficients: vec![
                [0.01, 0.0, 0.0, 0.2, 0.0, 0.0],
                [0.0, 0.04, -0.03, 1.3, 0.0, 0.4],
                [0.02, 0.0, 0.0, 0.0, 0.9, 0.0],
                [0.0, 0.015, 0.0, 0.5, 0.0, -0.3],
                [0.0, 0.0, 0.01, 0.0, 0.6, 0.0],
            ],
            log_scale: Vec::new(),
        },
    ];
    let rig = Rig { skeleton, bind, helpers, weights, controllers, dynamics: Vec::new() };
    rig.validate().unwrap();
    rig
}

#[test]
fn blender_drivers_match_rig_deform_on_a_hand_built_rig() {
    let rig = hand_built_rig();
    // The test rig must be what the doc says: large rotations, a polynomial split in parts.
    let mut largest = 0.0f64;
    for pose in random_poses(&rig, 200, 7) {
        for c in &rig.controllers {
            let ch = c.channels(&pose);
            largest = largest.max(Vector3::new(ch[3], ch[4], ch[5]).norm());
        }
    }
    assert!(largest > 2.0, "helper rotations must be large: {largest}");
    assert!(
        (0..6).any(|c| rig::io::blender::channel_expressions(&rig.controllers[0], c, 9).len() > 1),
        "helper1 must need several driver expressions"
    );
    let dir = tempfile::tempdir().unwrap();
    if let Some(m) = check_in_blender(&rig, dir.path(), "hand-built rig", 11) {
        // Without the drivers the mesh would be off by far more than the tolerance.
        assert!(
            m.helper_effect > 1000.0 * TOLERANCE,
            "helpers move too little: {}",
            m.helper_effect
        );
        assert!(m.drivers > 2 * 13, "{} drivers", m.drivers);
    }
}

/// The default rig: `pipeline.toml` with the grid replaced by 40 Latin-hypercube training poses
/// (+ 8 validation, 8 test), through `helperbones run` (generate, fit 4 helpers, controllers,
/// eval, export), as `tests/export.rs` makes it.
#[test]
fn blender_drivers_match_rig_deform_on_the_default_dragonleg_rig() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = common::dragonleg_lhs40_manifest(dir.path());
    let run = dir.path().join("run");
    let start = Instant::now();
    common::succeeded(
        common::bin().arg("run").arg(&manifest).arg("--out").arg(&run).output().unwrap(),
        &["run", "dragonleg-lhs40.toml"],
    );
    say(&format!("helperbones run (40 LHS poses): {:.1} s", start.elapsed().as_secs_f64()));
    let rig = rig::io::rig_file::read_rig(&run.join("rig/rig.json")).unwrap();
    assert_eq!(rig.skeleton.dof_count(), 5, "the DragonLeg's 5 DOFs");
    assert_eq!(rig.helpers.len(), 4);
    let nonzero: usize = rig.controllers.iter().map(|c| c.nonzeros().iter().sum::<usize>()).sum();
    assert!(nonzero > 0, "the controllers must have terms");
    let out = dir.path().join("blender");
    std::fs::create_dir(&out).unwrap();
    // The run's export/rig.py ([export] blender, the default) is the CLI's script.
    let cli = rig::io::blender::blender_script(&rig, &Default::default()).unwrap();
    assert_eq!(std::fs::read_to_string(run.join("export/rig.py")).unwrap(), cli);
    if let Some(m) = check_in_blender(&rig, &out, "default DragonLeg rig (helperbones run)", 12) {
        // The fitted helpers matter: without their drivers the deviation would be far larger.
        assert!(m.helper_effect > 10.0 * TOLERANCE, "helpers move too little: {}", m.helper_effect);
    }
}

/// A scaling helper (a log-scale channel, `helper_transform = "similarity"`): the script drives
/// the bone's `scale` by `exp(ls)` (a simple expression) and Blender's deformation is the rig's
/// (scale up to about x1.4 and down to x0.8 at the poses).
#[test]
fn blender_drivers_match_rig_deform_on_a_scaling_rig() {
    let mut rig = hand_built_rig();
    for (h, c) in rig.controllers.iter_mut().enumerate() {
        c.log_scale = c
            .terms
            .iter()
            .map(|t| match t {
                PolyTerm::Linear { d: 3 } => 0.15,
                PolyTerm::Linear { d: 0 } => -0.2 * (h as f64 + 1.0),
                _ => 0.0,
            })
            .collect();
    }
    rig.validate().unwrap();
    let py = rig::io::blender::blender_script(&rig, &Default::default()).unwrap();
    assert!(py.contains("\"log_scale\": [") && py.contains("\"exp(x)\""));
    let dir = tempfile::tempdir().unwrap();
    if let Some(m) = check_in_blender(&rig, dir.path(), "hand-built scaling rig", 13) {
        assert!(m.helper_effect > 1000.0 * TOLERANCE, "helpers move too little");
        // The scale matters: the same rig without it is off by far more than the tolerance.
        let mut rigid = rig.clone();
        for c in &mut rigid.controllers {
            c.log_scale.clear();
        }
        let (mut a, mut b) = (
            vec![Vector3::zeros(); rig.bind.vertex_count()],
            vec![Vector3::zeros(); rig.bind.vertex_count()],
        );
        let (mut wa, mut wb) = (RigWorkspace::new(&rig), RigWorkspace::new(&rigid));
        let mut effect = 0.0f64;
        for pose in random_poses(&rig, POSES, 13) {
            rig.deform(&pose, &mut wa, &mut a).unwrap();
            rigid.deform(&pose, &mut wb, &mut b).unwrap();
            for (p, q) in a.iter().zip(&b) {
                effect = effect.max((p - q).norm() / rig.bind.height());
            }
        }
        assert!(effect > 100.0 * TOLERANCE, "the scale moves vertices by {effect:.2e} only");
    }
}
