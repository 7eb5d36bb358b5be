//! Small hand-built rigs for the export tests: a 3-joint leg-like chain, a capped cylinder of
//! height 2 around it, two helpers with hand-written controllers.
#![allow(dead_code)]
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rig::model::{Controller, HelperBone, PolyTerm, Rig, SparseWeights};
use rig::skeleton::Skeleton;
use rig::Mesh;

/// hip (root, at y = 2) -> knee (y = 1, with a joint orient) -> ankle (y = 0); DOFs hip.rotateX,
/// hip.rotateZ, knee.rotateX ([`rig::testing::leg`]).
pub fn skeleton() -> Skeleton {
    rig::testing::leg()
}

/// A cylinder of radius 0.15 from y = 0 to y = 2, `rings` x `segments` side vertices plus two
/// cap centres, closed, counter-clockwise from outside ([`rig::testing::capped_cylinder`]).
pub fn cylinder(rings: usize, segments: usize) -> Mesh {
    rig::testing::capped_cylinder(rings, segments, 0.15, 2.0)
}

/// Weights: a smooth blend of the chain's joints by height, plus the helpers near their spots.
/// Up to 4 influences, sorted, summing to 1.
pub fn weights(mesh: &Mesh, helpers: bool) -> SparseWeights {
    let mut bones = Vec::new();
    let mut weights = Vec::new();
    for p in &mesh.positions {
        let mut w: Vec<(u32, f64)> = Vec::new();
        // Hat functions around y = 2 (hip), 1 (knee), 0 (ankle), width 1.
        for (j, c) in [(0u32, 2.0), (1, 1.0), (2, 0.0)] {
            let x: f64 = 1.0 - (p.y - c).abs();
            if x > 0.0 {
                w.push((j, x));
            }
        }
        if helpers {
            // helper1 (bone 3) at the front of the knee, helper2 (bone 4) at the back of the thigh.
            let h1 = (1.0 - ((p - Vector3::new(0.0, 1.0, 0.15)).norm() / 0.45)).max(0.0);
            let h2 = (1.0 - ((p - Vector3::new(0.0, 1.5, -0.15)).norm() / 0.5)).max(0.0);
            if h1 > 0.0 {
                w.push((3, 0.8 * h1));
            }
            if h2 > 0.0 {
                w.push((4, 0.6 * h2));
            }
        }
        w.sort_by(|a, b| b.1.total_cmp(&a.1));
        w.truncate(4);
        let s: f64 = w.iter().map(|x| x.1).sum();
        for k in 0..4 {
            match w.get(k) {
                Some(&(b, x)) => {
                    bones.push(b);
                    weights.push(x / s);
                }
                None => {
                    bones.push(0);
                    weights.push(0.0);
                }
            }
        }
    }
    SparseWeights { influences: 4, bones, weights }
}

/// The test rig: 3 joints, a cylinder of `rings` x `segments`, two helpers with controllers
/// using every kind of term.
pub fn rig_with(rings: usize, segments: usize) -> Rig {
    let skeleton = skeleton();
    let bind = cylinder(rings, segments);
    let helpers = vec![
        HelperBone {
            name: "helper1".into(),
            parent: 1,
            rest: Isometry3::from_parts(
                Vector3::new(0.0, 1.0, 0.15).into(),
                UnitQuaternion::from_euler_angles(0.1, -0.3, 0.05),
            ),
        },
        HelperBone {
            name: "helper2".into(),
            parent: 0,
            rest: Isometry3::translation(0.0, 1.5, -0.15),
        },
    ];
    let controllers = vec![
        Controller {
            terms: vec![
                PolyTerm::Constant,
                PolyTerm::Linear { d: 2 },
                PolyTerm::Square { d: 2 },
                PolyTerm::Cross { a: 0, b: 2 },
            ],
            coefficients: vec![
                [0.001, 0.0, 0.002, 0.0, 0.0, 0.0],
                [0.0, 0.0123, 0.04, 0.35, 0.0, -0.05],
                [0.0, -0.006, 0.01, 0.0, 0.08, 0.0],
                [0.005, 0.0, 0.0, 0.1, 0.0, 0.0],
            ],
            log_scale: Vec::new(),
        },
        Controller {
            terms: vec![
                PolyTerm::Linear { d: 0 },
                PolyTerm::Linear { d: 1 },
                PolyTerm::Square { d: 0 },
            ],
            coefficients: vec![
                [0.0, 0.0, -0.03, -0.2, 0.0, 0.0],
                [0.02, 0.0, 0.0, 0.0, 0.0, 0.15],
                [0.0, 0.01, 0.0, 0.0, 0.0, 0.0],
            ],
            log_scale: Vec::new(),
        },
    ];
    let weights = weights(&bind, true);
    let rig = Rig { skeleton, bind, helpers, weights, controllers, dynamics: Vec::new() };
    rig.validate().expect("the test rig is valid");
    rig
}

/// The default test rig: 9 rings of 12.
pub fn rig() -> Rig {
    rig_with(9, 12)
}

/// Path of the repository root (the workspace): the first ancestor of this crate's manifest
/// directory that holds `scripts/check-gltf.sh` (this module is used by `rig` and by the
/// binary's tests).
pub fn repo_root() -> std::path::PathBuf {
    let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    here.ancestors()
        .find(|p| p.join("scripts/check-gltf.sh").is_file())
        .unwrap_or(here)
        .to_path_buf()
}

/// `bash scripts/check-gltf.sh ARGS...` (the Khronos validator and three.js checks), run to
/// completion.
pub fn check_gltf(args: &[&str]) -> std::process::Output {
    std::process::Command::new("bash")
        .arg(repo_root().join("scripts/check-gltf.sh"))
        .args(args)
        .output()
        .unwrap()
}

/// Whether node and npm are on PATH; panics when not, unless `HELPERBONES_SKIP_GLTF_CHECKS=1`.
pub fn have_node(test: &str) -> bool {
    let ok = |c: &str| {
        std::process::Command::new(c)
            .arg("--version")
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    };
    if ok("node") && ok("npm") {
        return true;
    }
    // As tests/export.rs: missing tools fail the test (CI runs scripts/setup.sh first), unless
    // skipping was asked for on a machine without Node.js.
    if std::env::var("HELPERBONES_SKIP_GLTF_CHECKS").is_ok_and(|v| v == "1") {
        eprintln!(
            "note: {test}: node checks SKIPPED (node/npm absent, HELPERBONES_SKIP_GLTF_CHECKS=1)"
        );
        return false;
    }
    panic!(
        "{test}: node/npm not found: the glTF-Validator and three.js checks need them \
         (scripts/setup.sh installs them; set HELPERBONES_SKIP_GLTF_CHECKS=1 to skip locally)"
    );
}
