//! A dataset's `shapes.exr` plays as a vertex animation texture: three.js in headless Chromium
//! (`scripts/check-gltf.sh vat`: GLTFLoader for `bind.glb`, EXRLoader for `shapes.exr`, a vertex
//! shader that samples the texture at `TEXCOORD_1` plus the frame's offset) reproduces example
//! `k`'s positions within 1e-6 m. The mesh has more vertices than the texture's 8,192 columns,
//! so each frame takes two rows (the wrap is tested too).
//!
//! Needs node, npm and chromium (scripts/setup.sh installs them): without them this test FAILS,
//! unless `HELPERBONES_SKIP_BROWSER=1` is set, which skips it with a note (a local machine
//! without a browser; CI never sets it).
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;

use nalgebra::Vector3;
use rig::{Channel, Dataset, Dof, ExampleStatus, Provenance, Role, Skeleton};
use std::io::Write;
use std::process::Command;

fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

fn browser_tools() -> bool {
    let ok = |c: &str| {
        Command::new(c).arg("--version").output().map(|o| o.status.success()).unwrap_or(false)
    };
    if ok("node") && ok("npm") && ok("chromium") {
        return true;
    }
    if std::env::var("HELPERBONES_SKIP_BROWSER").is_ok_and(|v| v == "1") {
        say("note: VAT playback in Chromium SKIPPED (node/npm/chromium absent, HELPERBONES_SKIP_BROWSER=1)");
        return false;
    }
    panic!(
        "node, npm or chromium not found: the VAT check needs them (scripts/setup.sh installs \
         them; set HELPERBONES_SKIP_BROWSER=1 to skip locally)"
    );
}

/// A 9,000-vertex tube (100 rings of 90) with 6 examples of smooth, distinct offsets.
fn dataset() -> Dataset {
    let bind = rig::testing::tube(100, 90, 0.1, 1.0, 1.0);
    let skeleton = Skeleton::chain(
        &[("root", [0.0, 1.0, 0.0]), ("tip", [0.0, -1.0, 0.0])],
        vec![Dof { joint: 0, channel: Channel::RotateX, lower: -1.0, upper: 1.0 }],
    );
    let k_all = 6;
    let mut offsets = Vec::with_capacity(k_all * bind.vertex_count() * 3);
    for k in 0..k_all {
        let a = 0.01 * (k as f64 + 1.0);
        for (i, p) in bind.positions.iter().enumerate() {
            let o = Vector3::new(
                a * (7.0 * p.y + k as f64).sin(),
                0.5 * a * (3.0 * p.x * (k as f64 + 1.0)).cos(),
                a * ((i % 13) as f64 / 13.0 - 0.5),
            );
            offsets.extend(o.iter().map(|&x| x as f32));
        }
    }
    let ds = Dataset {
        bind,
        skeleton,
        poses: (0..k_all).map(|k| -0.5 + 0.2 * k as f64).collect(),
        offsets,
        roles: vec![Role::Train; k_all],
        status: vec![ExampleStatus::default(); k_all],
        provenance: Provenance::default(),
        sequence: None,
    };
    ds.validate().unwrap();
    ds
}

#[test]
fn shapes_exr_plays_as_a_vertex_animation_texture_in_three_js() {
    let ds = dataset();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("dataset");
    rig::io::dataset_dir::write_dataset(&dir, &ds).unwrap();
    if !browser_tools() {
        return;
    }
    let out = tmp.path().join("vat.json");
    let frames = [0usize, 3, 5];
    let o = Command::new("bash")
        .arg(export_support::repo_root().join("scripts/check-gltf.sh"))
        .arg("vat")
        .arg(&dir)
        .arg(&out)
        .args(frames.iter().map(|f| f.to_string()))
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "check-gltf.sh vat failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let n = ds.vertex_count();
    assert_eq!(v["vertex_count"].as_u64(), Some(n as u64));
    let mut worst = 0.0f64;
    for (fi, &k) in frames.iter().enumerate() {
        let got = v["frames"][fi]["positions"].as_array().unwrap();
        assert_eq!(got.len(), 3 * n);
        let mut frame_worst = 0.0f64;
        for i in 0..n {
            let off = &ds.offsets_of(k)[3 * i..3 * i + 3];
            for c in 0..3 {
                let want = ds.bind.positions[i][c] + off[c] as f64;
                let g = got[3 * i + c].as_f64().unwrap();
                frame_worst = frame_worst.max((g - want).abs());
            }
        }
        assert!(frame_worst < 1e-6, "frame {k}: three.js VAT playback off by {frame_worst} m");
        worst = worst.max(frame_worst);
    }
    say(&format!(
        "VAT: three.js r{} in Chromium played frames {frames:?} of a {n}-vertex shapes.exr \
         (texture {}x{}); max deviation {worst:.2e} m",
        v["three"].as_str().unwrap_or("?"),
        v["texture"][0],
        v["texture"][1]
    ));
}
