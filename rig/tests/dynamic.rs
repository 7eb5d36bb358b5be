//! The dynamic controllers' runtime (`Rig::step`): it matches a plain reference simulation of
//! the state-space models, allocates nothing (a counting allocator, per thread), is
//! `Rig::evaluate` without dynamic controllers; `rig.json` without them keeps today's bytes.
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rig::io::rig_file::{read_rig, write_rig};
use rig::runtime::{helper_local, RigWorkspace};
use rig::{
    Channel, ChannelRef, Controller, Dof, DynamicController, DynamicInput, DynamicState,
    HelperBone, Joint, Mesh, PolyTerm, Rig, Skeleton, SparseWeights,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;
thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static A: Counting = Counting;

fn allocs() -> usize {
    ALLOCS.with(|c| c.get())
}

/// Deterministic numbers in `[-1, 1)`.
fn lcg(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

fn controller(
    seed: u64,
    n: usize,
    input: DynamicInput,
    outputs: Vec<ChannelRef>,
    m: usize,
) -> DynamicController {
    let mut r = lcg(seed);
    let p = outputs.len();
    // Entries of at most 0.3 / n: row sums below 0.3, so the spectral radius is below 1.
    let a = (0..n * n).map(|_| 0.3 / n as f64 * r()).collect();
    DynamicController {
        dt: 1.0 / 30.0,
        input,
        outputs,
        states: n,
        a,
        b: (0..n * m).map(|_| 0.1 * r()).collect(),
        c: (0..p * n).map(|_| 0.1 * r()).collect(),
        d: (0..p * m).map(|_| 0.01 * r()).collect(),
    }
}

fn rig(dynamic: bool) -> Rig {
    let j = |name: &str, parent, y| Joint {
        name: name.into(),
        parent,
        translation: Vector3::new(0.0, y, 0.0),
        orient: UnitQuaternion::identity(),
    };
    let dofs = vec![
        Dof { joint: 0, channel: Channel::RotateX, lower: -1.0, upper: 1.0 },
        Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.0 },
    ];
    let ch = |helper, channel| ChannelRef { helper, channel };
    let dynamics = if dynamic {
        vec![
            controller(1, 3, DynamicInput::PoseVelocity, (0..6).map(|c| ch(0, c)).collect(), 4),
            controller(2, 2, DynamicInput::Velocity, vec![ch(1, 0), ch(1, 4), ch(0, 2)], 2),
        ]
    } else {
        Vec::new()
    };
    Rig {
        skeleton: Skeleton { joints: vec![j("hip", None, 1.0), j("knee", Some(0), -0.5)], dofs },
        bind: Mesh {
            positions: (0..20).map(|i| Vector3::new(0.05, 1.0 - 0.05 * i as f64, 0.0)).collect(),
            triangles: vec![],
        },
        helpers: vec![
            HelperBone {
                name: "helper1".into(),
                parent: 1,
                rest: Isometry3::translation(0.05, 0.5, 0.0),
            },
            HelperBone {
                name: "helper2".into(),
                parent: 0,
                rest: Isometry3::new(Vector3::new(-0.05, 0.8, 0.01), Vector3::new(0.0, 0.2, 0.1)),
            },
        ],
        weights: SparseWeights {
            influences: 3,
            bones: (0..20).flat_map(|_| [0u32, 2, 3]).collect(),
            weights: (0..20).flat_map(|_| [0.5, 0.3, 0.2]).collect(),
        },
        controllers: vec![
            Controller {
                terms: vec![PolyTerm::Linear { d: 1 }, PolyTerm::Cross { a: 0, b: 1 }],
                coefficients: vec![
                    [0.01, 0.0, 0.0, 0.2, 0.0, 0.0],
                    [0.0, 0.02, 0.0, 0.0, 0.1, 0.0],
                ],
                log_scale: Vec::new(),
            },
            Controller {
                terms: vec![PolyTerm::Square { d: 0 }],
                coefficients: vec![[0.0, 0.0, 0.03, 0.0, -0.1, 0.05]],
                log_scale: Vec::new(),
            },
        ],
        dynamics,
    }
}

fn pose(t: usize) -> [f64; 2] {
    let t = t as f64;
    // Partly outside the limits, with a jump at frame 40.
    [0.9 * (0.11 * t).sin() + if t >= 40.0 { 0.3 } else { 0.0 }, 1.0 + 1.3 * (0.07 * t).cos()]
}

/// The models simulated with plain loops: the outputs `(T, sum p)`.
fn reference(rig: &Rig, frames: usize, dt: f64) -> Vec<f64> {
    let mut xs: Vec<Vec<f64>> = rig.dynamics.iter().map(|g| vec![0.0; g.states]).collect();
    let mut out = Vec::new();
    for t in 0..frames {
        let (now, before) = (pose(t), pose(t.saturating_sub(1)));
        let vel: Vec<f64> = (0..2).map(|d| (now[d] - before[d]) / dt).collect();
        for (g, x) in rig.dynamics.iter().zip(xs.iter_mut()) {
            let u: Vec<f64> = match g.input {
                DynamicInput::PoseVelocity => now.iter().chain(&vel).copied().collect(),
                DynamicInput::Velocity => vel.clone(),
                _ => unreachable!("the reference covers the theta inputs"),
            };
            let (n, m) = (g.states, u.len());
            for o in 0..g.outputs.len() {
                let mut y = 0.0;
                for i in 0..n {
                    y += g.c[o * n + i] * x[i];
                }
                for j in 0..m {
                    y += g.d[o * m + j] * u[j];
                }
                out.push(y);
            }
            let next: Vec<f64> = (0..n)
                .map(|i| {
                    (0..n).map(|k| g.a[i * n + k] * x[k]).sum::<f64>()
                        + (0..m).map(|j| g.b[i * m + j] * u[j]).sum::<f64>()
                })
                .collect();
            *x = next;
        }
    }
    out
}

/// (e) `step` matches the reference simulation to 1e-12 (outputs and helper transforms) and
/// allocates nothing; `reset` starts again at rest.
#[test]
fn step_matches_reference_and_allocates_nothing() {
    let rig = rig(true);
    rig.validate().unwrap();
    let (frames, dt, h, p) = (300, 1.0 / 30.0, rig.helpers.len(), 9);
    let mut ws = RigWorkspace::new(&rig);
    let mut state = DynamicState::new(&rig);
    let mut hs = vec![Isometry3::identity(); h];
    let mut outputs = vec![0.0; frames * p];
    let mut offsets = vec![[0.0; 6]; frames * h];
    let mut transforms = vec![Isometry3::identity(); frames * h];
    let mut worlds = vec![Isometry3::identity(); frames * 2];
    let before = allocs();
    for t in 0..frames {
        rig.step(&pose(t), dt, &mut state, &mut ws, &mut hs).unwrap();
        outputs[t * p..(t + 1) * p].copy_from_slice(state.outputs());
        offsets[t * h..(t + 1) * h].copy_from_slice(state.channel_offsets());
        transforms[t * h..(t + 1) * h].copy_from_slice(&hs);
        worlds[t * 2..(t + 1) * 2].copy_from_slice(ws.world_transforms());
    }
    assert_eq!(allocs() - before, 0, "allocations during step");

    let want = reference(&rig, frames, dt);
    let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(scale > 1e-3, "the dynamic part is not negligible: {scale}");
    for (i, (a, b)) in outputs.iter().zip(&want).enumerate() {
        assert!((a - b).abs() <= 1e-12 * scale.max(1.0), "output {i}: {a} vs {b}");
    }
    let rest_local = ws.helper_rest_local().to_vec();
    for t in 0..frames {
        let y = &want[t * p..(t + 1) * p];
        // Controller 0 goes to helper 0's six channels, controller 1 to (1, 0), (1, 4), (0, 2).
        let mut off = [[0.0; 6]; 2];
        off[0].copy_from_slice(&y[..6]);
        off[1][0] = y[6];
        off[1][4] = y[7];
        off[0][2] += y[8];
        for hh in 0..h {
            let mut c = rig.controllers[hh].channels(&pose(t));
            for a in 0..6 {
                assert!((offsets[t * h + hh][a] - off[hh][a]).abs() <= 1e-12 * scale.max(1.0));
                c[a] += off[hh][a];
            }
            let parent = rig.helpers[hh].parent;
            let expect = worlds[t * 2 + parent]
                * helper_local(&rest_local[hh], &c)
                * rig.helpers[hh].rest.inverse();
            let got = transforms[t * h + hh];
            let dt_ = (got.translation.vector - expect.translation.vector).norm();
            let dr = got.rotation.angle_to(&expect.rotation);
            assert!(dt_ < 1e-12 && dr < 1e-12, "frame {t} helper {hh}: {dt_} m, {dr} rad");
        }
    }

    // Back at rest: the first frame again.
    state.reset();
    rig.step(&pose(0), dt, &mut state, &mut ws, &mut hs).unwrap();
    assert_eq!(state.outputs(), &outputs[..p]);
    assert_eq!(&hs[..], &transforms[..h]);
}

/// Without dynamic controllers `step` is `evaluate`, bit for bit.
#[test]
fn step_without_dynamics_is_evaluate() {
    let rig = rig(false);
    let mut ws = RigWorkspace::new(&rig);
    let mut state = DynamicState::new(&rig);
    let (mut a, mut b) = (vec![Isometry3::identity(); 2], vec![Isometry3::identity(); 2]);
    for t in 0..20 {
        rig.step(&pose(t), 0.02, &mut state, &mut ws, &mut a).unwrap();
        rig.evaluate(&pose(t), &mut ws, &mut b).unwrap();
        assert_eq!(a, b, "frame {t}");
    }
}

#[test]
fn step_refuses_bad_calls() {
    let rig = rig(true);
    let mut ws = RigWorkspace::new(&rig);
    let mut state = DynamicState::new(&rig);
    let mut hs = vec![Isometry3::identity(); 2];
    for dt in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = rig.step(&pose(0), dt, &mut state, &mut ws, &mut hs).unwrap_err();
        assert!(e.to_string().contains("dt"), "{e}");
    }
    assert!(matches!(
        rig.step(&[0.0], 0.1, &mut state, &mut ws, &mut hs),
        Err(rig::ModelError::PoseLength { expected: 2, found: 1 })
    ));
    let mut other = DynamicState::new(&rig_static_like());
    let e = rig.step(&pose(0), 0.1, &mut other, &mut ws, &mut hs).unwrap_err();
    assert!(e.to_string().contains("dynamic state"), "{e}");
    assert!(rig.step(&pose(0), 0.1, &mut state, &mut ws, &mut hs[..1]).is_err());
}

fn rig_static_like() -> Rig {
    rig(false)
}

#[test]
fn validate_refuses_unstable_or_misshapen_models() {
    let mut r = rig(true);
    // A = 1.2 I: spectral radius 1.2.
    let n = r.dynamics[1].states;
    r.dynamics[1].a = (0..n * n).map(|i| if i % (n + 1) == 0 { 1.2 } else { 0.0 }).collect();
    let e = r.validate().unwrap_err().to_string();
    assert!(e.contains("dynamic controller 1") && e.contains("spectral radius 1.2"), "{e}");
    let mut r = rig(true);
    r.dynamics[0].outputs[3].channel = 6;
    assert!(r.validate().unwrap_err().to_string().contains("output 3"));
    let mut r = rig(true);
    r.dynamics[0].b.pop();
    assert!(r.validate().unwrap_err().to_string().contains("entries of B"));
    let mut r = rig(true);
    r.dynamics[0].c[0] = f64::NAN;
    assert!(r.validate().unwrap_err().to_string().contains("C[0] is not finite"));
    let mut r = rig(true);
    r.dynamics[0].dt = 0.0;
    assert!(r.validate().is_err());
}

/// (f) A rig without dynamic controllers writes the same JSON as before they existed (no
/// `dynamics` key) and round-trips byte-identical; a dynamic rig round-trips exactly; an
/// unstable model in a rig.json is refused naming the file and the controller.
#[test]
fn rig_json_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rig.json");
    write_rig(&p, &rig(false)).unwrap();
    let first = std::fs::read(&p).unwrap();
    let back = read_rig(&p).unwrap();
    assert_eq!(back, rig(false));
    write_rig(&p, &back).unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), first, "round trip changed the bytes");
    let doc: serde_json::Value = serde_json::from_slice(&first).unwrap();
    let keys: Vec<&str> = doc["rig"].as_object().unwrap().keys().map(|k| k.as_str()).collect();
    // serde_json's map is sorted: these are today's five keys, no `dynamics`.
    assert_eq!(keys, ["bind", "controllers", "helpers", "skeleton", "weights"]);

    let mut bones = rig(true);
    bones.dynamics[1].input = DynamicInput::BoneVelocity;
    bones.dynamics[1].b = (0..2 * 12).map(|i| 0.01 * i as f64).collect();
    bones.dynamics[1].d = (0..3 * 12).map(|i| -0.001 * i as f64).collect();
    bones.validate().unwrap();
    write_rig(&p, &bones).unwrap();
    assert!(std::fs::read_to_string(&p).unwrap().contains("\"bone_velocity\""));
    assert_eq!(read_rig(&p).unwrap(), bones);

    write_rig(&p, &rig(true)).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains("\"dynamics\"") && text.contains("\"pose_velocity\""));
    assert_eq!(read_rig(&p).unwrap(), rig(true));
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    doc["rig"]["dynamics"][0]["a"] = serde_json::json!([2.0, 0, 0, 0, 0.1, 0, 0, 0, 0.1]);
    std::fs::write(&p, serde_json::to_vec(&doc).unwrap()).unwrap();
    let e = rig::error_chain(&read_rig(&p).unwrap_err());
    assert!(e.contains("rig.json") && e.contains("dynamic controller 0"), "{e}");
}

/// A controller with no state that copies inputs `first..first + p` to its `p` outputs
/// (`D` one-hot rows of 1.0), so `state.outputs()` is those inputs bit for bit.
fn copier(
    input: DynamicInput,
    m: usize,
    first: usize,
    outputs: Vec<ChannelRef>,
) -> DynamicController {
    let p = outputs.len();
    let mut d = vec![0.0; p * m];
    for o in 0..p {
        d[o * m + first + o] = 1.0;
    }
    DynamicController {
        dt: 1.0 / 30.0,
        input,
        outputs,
        states: 0,
        a: vec![],
        b: vec![],
        c: vec![],
        d,
    }
}

/// The bone inputs, the acceleration and the quadratic pose inputs: `Rig::step` makes exactly (bit for bit) the `u` of
/// `DynamicInput::clip_inputs` on the same poses, allocates nothing, and starts at rest again
/// after `reset`.
#[test]
fn new_inputs_of_step_and_clip_inputs_agree_bit_for_bit() {
    let mut r = rig(false);
    let all: Vec<ChannelRef> =
        (0..2).flat_map(|h| (0..6).map(move |c| ChannelRef { helper: h, channel: c })).collect();
    assert_eq!(DynamicInput::BoneVelocity.width(&r.skeleton), 12);
    assert_eq!(DynamicInput::PoseBoneVelocity.width(&r.skeleton), 14);
    r.dynamics = vec![
        copier(DynamicInput::BoneVelocity, 12, 0, all.clone()),
        copier(DynamicInput::PoseBoneVelocity, 14, 0, all.clone()),
        copier(DynamicInput::PoseBoneVelocity, 14, 2, all.clone()),
        copier(DynamicInput::PoseVelocityAcceleration, 6, 0, all[..6].to_vec()),
        copier(DynamicInput::Pose2Velocity, 7, 0, all[..7].to_vec()),
    ];
    r.validate().unwrap();
    let (frames, dt) = (120, 1.0 / 30.0);
    let poses: Vec<f64> = (0..frames).flat_map(pose).collect();
    let u1 = DynamicInput::BoneVelocity.clip_inputs(&r.skeleton, &poses, dt).unwrap();
    let u2 = DynamicInput::PoseBoneVelocity.clip_inputs(&r.skeleton, &poses, dt).unwrap();
    let u3 = DynamicInput::PoseVelocityAcceleration.clip_inputs(&r.skeleton, &poses, dt).unwrap();
    let u4 = DynamicInput::Pose2Velocity.clip_inputs(&r.skeleton, &poses, dt).unwrap();
    assert_eq!((u1.len(), u2.len()), (frames * 12, frames * 14));
    assert_eq!((u3.len(), u4.len()), (frames * 6, frames * 7));
    // The acceleration by hand at frames 0, 1 (the pose held before the clip) and 7.
    let at = |t: usize| pose(t.min(frames));
    for t in [0usize, 1, 7] {
        let (a, b, c) = (at(t), at(t.saturating_sub(1)), at(t.saturating_sub(2)));
        for d in 0..2 {
            let want = ((a[d] - b[d]) - (b[d] - c[d])) / dt / dt;
            assert!((u3[t * 6 + 4 + d] - want).abs() <= 1e-9 * want.abs().max(1.0), "frame {t}");
        }
        assert_eq!(&u4[t * 7 + 4..t * 7 + 7], &[a[0] * a[0], a[0] * a[1], a[1] * a[1]]);
    }
    assert!(u1[..12].iter().all(|&v| v == 0.0), "the first frame is at rest");
    assert!(u1.iter().any(|&v| v.abs() > 0.1), "the bones move");
    let mut ws = RigWorkspace::new(&r);
    let mut state = DynamicState::new(&r);
    let mut hs = vec![Isometry3::identity(); 2];
    let q = 36 + 6 + 7;
    let mut got = vec![0.0; frames * q];
    let before = allocs();
    for t in 0..frames {
        r.step(&pose(t), dt, &mut state, &mut ws, &mut hs).unwrap();
        got[t * q..(t + 1) * q].copy_from_slice(state.outputs());
    }
    assert_eq!(allocs() - before, 0, "allocations during step");
    for t in 0..frames {
        let y = &got[t * q..(t + 1) * q];
        assert_eq!(&y[36..42], &u3[t * 6..(t + 1) * 6], "frame {t}: pose_velocity_acceleration");
        assert_eq!(&y[42..49], &u4[t * 7..(t + 1) * 7], "frame {t}: pose2_velocity");
        assert_eq!(&y[..12], &u1[t * 12..(t + 1) * 12], "frame {t}: bone_velocity");
        assert_eq!(&y[12..24], &u2[t * 14..t * 14 + 12], "frame {t}: pose_bone_velocity");
        assert_eq!(&y[24..36], &u2[t * 14 + 2..(t + 1) * 14], "frame {t}: pose_bone_velocity");
    }
    state.reset();
    r.step(&pose(5), dt, &mut state, &mut ws, &mut hs).unwrap();
    assert!(state.outputs()[..12].iter().all(|&v| v == 0.0), "reset: at rest again");
}

/// A joint turning at a constant rate `w` about its own z axis gives exactly that angular
/// velocity; its child (held at a fixed angle about x, at distance `l` along x) gets the same
/// rotation expressed in its own frame, and the velocity of its origin is the chord of the
/// circle it moves on per frame, in the child's frame.
#[test]
fn bone_velocity_of_a_constant_rotation_is_exact() {
    let orient = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7);
    let (w, l, phi, dt) = (2.5, 0.4, 0.6, 1.0 / 60.0);
    let skeleton = Skeleton {
        joints: vec![
            Joint {
                name: "root".into(),
                parent: None,
                translation: Vector3::new(0.1, 0.2, 0.3),
                orient,
            },
            Joint {
                name: "child".into(),
                parent: Some(0),
                translation: Vector3::new(l, 0.0, 0.0),
                orient: UnitQuaternion::identity(),
            },
        ],
        dofs: vec![
            Dof { joint: 0, channel: Channel::RotateZ, lower: -10.0, upper: 10.0 },
            Dof { joint: 1, channel: Channel::RotateX, lower: -1.0, upper: 1.0 },
        ],
    };
    let frames = 50;
    let poses: Vec<f64> = (0..frames).flat_map(|t| [w * dt * t as f64 - 1.0, phi]).collect();
    let u = DynamicInput::BoneVelocity.clip_inputs(&skeleton, &poses, dt).unwrap();
    let a = w * dt;
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), phi);
    let omega_child = rx.inverse_transform_vector(&Vector3::new(0.0, 0.0, w));
    let chord =
        rx.inverse_transform_vector(&Vector3::new(l * (1.0 - a.cos()), l * a.sin(), 0.0)) / dt;
    for t in 1..frames {
        let row = &u[t * 12..(t + 1) * 12];
        let want = [0.0, 0.0, w, 0.0, 0.0, 0.0];
        for k in 0..6 {
            assert!(
                (row[k] - want[k]).abs() < 1e-12,
                "frame {t} root {k}: {} vs {}",
                row[k],
                want[k]
            );
        }
        for k in 0..3 {
            assert!((row[6 + k] - omega_child[k]).abs() < 1e-12, "frame {t} child omega {k}");
            assert!(
                (row[9 + k] - chord[k]).abs() < 1e-12,
                "frame {t} child v {k}: {} vs {}",
                row[9 + k],
                chord[k]
            );
        }
    }
}
