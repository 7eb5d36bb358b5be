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

/// Deterministic numbers in `[-1, 1)` (an LCG: the tests need no seeded crate).
pub fn lcg(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// A stable random state-space model of `n` states driving `outputs` of a rig with `dofs` DOFs,
/// at 30 fps: entries of `A` at most `0.9 / n` (row sums below 0.9: spectral radius below 0.9).
pub fn dynamic_controller(
    seed: u64,
    n: usize,
    input: rig::DynamicInput,
    outputs: Vec<rig::ChannelRef>,
    skeleton: &rig::Skeleton,
) -> rig::DynamicController {
    let mut r = lcg(seed);
    let (m, p) = (input.width(skeleton), outputs.len());
    rig::DynamicController {
        dt: 1.0 / 30.0,
        input,
        outputs,
        states: n,
        a: (0..n * n).map(|_| 0.9 / n as f64 * r()).collect(),
        b: (0..n * m).map(|_| 0.2 * r()).collect(),
        c: (0..p * n).map(|_| 0.1 * r()).collect(),
        d: (0..p * m).map(|_| 0.005 * r()).collect(),
    }
}

/// [`rig`] with two dynamic controllers: 4 states on all six channels of helper 0 (input
/// `[theta, dtheta/dt]`), 2 states on `dtx` and `wy` of helper 1 (input `dtheta/dt`).
pub fn rig_with_dynamics() -> Rig {
    use rig::{ChannelRef, DynamicInput};
    let mut r = rig();
    let d = &r.skeleton;
    let ch = |helper, channel| ChannelRef { helper, channel };
    r.dynamics = vec![
        dynamic_controller(7, 4, DynamicInput::PoseVelocity, (0..6).map(|c| ch(0, c)).collect(), d),
        dynamic_controller(11, 2, DynamicInput::Velocity, vec![ch(1, 0), ch(1, 4)], d),
    ];
    r.validate().expect("the dynamic test rig is valid");
    r
}

/// A motion of `frames` frames at 30 fps within the DOF limits: each DOF a sum of two sines
/// around the middle of its range (fast enough that the velocities excite the dynamics), and a
/// held pose for the last quarter (the jiggle settles).
pub fn motion(skeleton: &rig::Skeleton, frames: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(frames * skeleton.dof_count());
    let hold = frames * 3 / 4;
    for f in 0..frames {
        let t = f.min(hold) as f64 / 30.0;
        for (d, dof) in skeleton.dofs.iter().enumerate() {
            let mid = 0.5 * (dof.lower + dof.upper);
            let half = 0.5 * (dof.upper - dof.lower);
            let k = d as f64;
            let s = 0.6 * (t * (3.0 + k)).sin() + 0.3 * (t * (7.0 + 2.0 * k) + k).sin();
            out.push(mid + half * s);
        }
    }
    out
}

/// A dataset of motion clips on the test rig's skeleton: clip 0 train (40 frames), clip 1
/// validation (10), clip 2 and 3 test (`frames` and 20), at 30 fps; zero offsets. Returns clip
/// 2's poses, shape `(frames, D)`.
pub fn clip_dataset(r: &Rig, dir: &std::path::Path, frames: usize) -> Vec<f64> {
    let d = r.skeleton.dof_count();
    let lens = [
        (0u32, rig::Role::Train, 40usize),
        (1, rig::Role::Validation, 10),
        (2, rig::Role::Test, frames),
        (3, rig::Role::Test, 20),
    ];
    let (mut poses, mut roles, mut frames) = (Vec::new(), Vec::new(), Vec::new());
    let mut test2 = Vec::new();
    for (clip, role, n) in lens {
        let m = motion(&r.skeleton, n + clip as usize);
        let m = &m[clip as usize * d..];
        if clip == 2 {
            test2 = m.to_vec();
        }
        poses.extend_from_slice(m);
        for f in 0..n {
            roles.push(role);
            frames.push(rig::dataset::ClipRef { clip, frame: f as u32 });
        }
    }
    let k = roles.len();
    let ds = rig::Dataset {
        bind: r.bind.clone(),
        skeleton: r.skeleton.clone(),
        poses,
        offsets: vec![0.0; k * r.bind.vertex_count() * 3],
        roles,
        status: vec![
            rig::dataset::ExampleStatus {
                converged: true,
                residual: 0.0,
                iterations: 1,
                inverted: 0
            };
            k
        ],
        provenance: Default::default(),
        sequence: Some(rig::dataset::Sequence { fps: 30.0, frames }),
    };
    rig::io::dataset_dir::write_dataset(dir, &ds).unwrap();
    test2
}
