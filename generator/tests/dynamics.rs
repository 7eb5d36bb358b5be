//! The implicit-Euler dynamic step (`generator::fem::dynamic`) on small box meshes: linear
//! momentum of a free body, the quasi-static limit as the mass goes to zero, a damped box
//! settling on its quasi-static shape; and the motion clips (`generator::clips`).
use generator::clips::{Clip, ClipMotion, ClipSettings};
use generator::config::GeneratorConfig;
use generator::fem::dynamic::{step, DynamicModel, DynamicWorkspace, StepSettings};
use generator::fem::element::ElementRest;
use generator::fem::model::{FemModel, Region};
use generator::fem::solve::{solve_pose, SolveSettings, Workspace};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rig::Role;

/// A box of `n x n x n` cubes of side `side` (metres), each split into the 6 Kuhn tets; fat-like
/// material (10 kPa, 0.4, volume guard 20 x the bulk modulus below `J = 0.5`). With `fixed`,
/// the bottom face (`z = 0`) is fixed to joint 0 and the top face to joint 1; otherwise the
/// body is free.
fn box_model(n: usize, side: f64, fixed: bool) -> FemModel {
    let m = n + 1;
    let id = |i: usize, j: usize, k: usize| (i + m * (j + m * k)) as u32;
    let mut rest = Vec::new();
    for k in 0..m {
        for j in 0..m {
            for i in 0..m {
                rest.push(Vector3::new(i as f64, j as f64, k as f64) * side);
            }
        }
    }
    let perms = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    let mut tets = Vec::new();
    let mut elements = Vec::new();
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                for p in perms {
                    let mut c = [i, j, k];
                    let mut t = [id(c[0], c[1], c[2]); 4];
                    for (s, &axis) in p.iter().enumerate() {
                        c[axis] += 1;
                        t[s + 1] = id(c[0], c[1], c[2]);
                    }
                    let x = t.map(|v| rest[v as usize]);
                    let (t, x) = match ElementRest::new(&x, 1e4, 0.4) {
                        Some(_) => (t, x),
                        None => ([t[0], t[2], t[1], t[3]], [x[0], x[2], x[1], x[3]]),
                    };
                    let mut e = ElementRest::new(&x, 1e4, 0.4).expect("a Kuhn tet");
                    e.guard = 20.0 * (e.lambda + 2.0 * e.mu / 3.0);
                    e.guard_below = 0.5;
                    tets.push(t);
                    elements.push(e);
                }
            }
        }
    }
    let top = n as f64 * side;
    let fixed_joint = rest
        .iter()
        .map(|p| match fixed {
            true if p.z <= 1e-12 => Some(0),
            true if p.z >= top - 1e-12 => Some(1),
            _ => None,
        })
        .collect();
    let region = vec![Region::Fat; tets.len()];
    FemModel::from_parts(rest, tets, elements, region, fixed_joint, 0).unwrap()
}

fn settings(fps: f64, alpha: f64, beta: f64, tolerance: f64) -> StepSettings {
    StepSettings { h: 1.0 / fps, alpha, beta, tolerance, max_iterations: 60, newton: false }
}

/// The top joint's pose: the top face turned by `angle` about X through its centre, then moved
/// by `shift`.
fn top_pose(n: usize, side: f64, angle: f64, shift: Vector3<f64>) -> Vec<Isometry3<f64>> {
    let c = Vector3::new(0.5, 0.5, n as f64) * side;
    let turn = Translation3::from(c + shift)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), angle)
        * Translation3::from(-c);
    vec![Isometry3::identity(), turn]
}

fn max_distance(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).fold(0.0, f64::max)
}

/// The quasi-static equilibrium of `bones` from the bind shape, solved tightly.
fn quasi_static(model: &FemModel, bones: &[Isometry3<f64>]) -> Vec<Vector3<f64>> {
    let mut ws = Workspace::new(model);
    let st = solve_pose(
        model,
        &mut ws,
        bones,
        &[],
        SolveSettings { tolerance: 1e-11, max_iterations: 100, newton: false },
    );
    assert!(st.converged && st.inverted == 0, "{st:?}");
    ws.x.clone()
}

/// A free body (no Dirichlet node, no muscle, no gravity) deformed and spinning: backward Euler
/// keeps its linear momentum to round-off (each iterate's residual sums to zero), with or
/// without stiffness damping; mass damping scales it by exactly `1 / (1 + alpha h)` a step.
/// (Angular momentum is not conserved by backward Euler and is not tested.)
#[test]
fn free_body_conserves_linear_momentum() {
    let (n, side) = (3, 0.03);
    let model = box_model(n, side, false);
    assert_eq!(model.free_count, model.node_count());
    let dynm = DynamicModel::new(&model, &vec![1000.0; model.tets.len()]).unwrap();
    let total = 1000.0 * (n as f64 * side).powi(3);
    assert!((dynm.total_mass() - total).abs() <= 1e-12 * total, "{}", dynm.total_mass());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let centre = Vector3::repeat(0.5 * n as f64 * side);
    let x0: Vec<Vector3<f64>> = model
        .rest
        .iter()
        .map(|p| p + Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 0.1 * side))
        .collect();
    let spin = Vector3::new(1.0, -2.0, 6.0);
    let v0: Vec<Vector3<f64>> = model
        .rest
        .iter()
        .map(|p| {
            Vector3::new(0.3, -0.1, 0.2)
                + spin.cross(&(p - centre))
                + Vector3::from_fn(|_, _| rng.random::<f64>() - 0.5) * 0.2
        })
        .collect();
    let p0 = dynm.momentum(&v0);
    for (alpha, beta) in [(0.0, 0.0), (0.0, 0.01), (2.0, 0.0)] {
        let s = settings(60.0, alpha, beta, 1e-6);
        let mut ws = DynamicWorkspace::new(&model);
        ws.set_state(&x0, &v0);
        let steps = 30;
        let mut iterations = 0;
        for k in 0..steps {
            let st = step(&model, &dynm, &mut ws, &[], &[], s);
            assert!(st.converged, "alpha {alpha}, beta {beta}, step {k}: {st:?}");
            iterations += st.iterations;
        }
        assert!(iterations >= steps, "the elastic forces did work: {iterations} iterations");
        let want = p0 / (1.0 + alpha * s.h).powi(steps as i32);
        let got = dynm.momentum(&ws.v);
        let err = (got - want).norm() / p0.norm();
        assert!(err <= 1e-9, "alpha {alpha}, beta {beta}: momentum {got} vs {want}: {err:e}");
        // The body deformed on its way (not a rigid drift): its shape is not x0 moved.
        let drift = x0[0] - ws.x[0];
        let moved: f64 =
            x0.iter().zip(&ws.x).map(|(a, b)| (a - b - drift).norm()).fold(0.0, f64::max);
        assert!(moved > 0.1 * side, "{moved}");
    }
}

/// With a vanishing mass (density 1e-9 kg/m^3) and no damping, one step from the bind shape at
/// rest lands on the quasi-static equilibrium of the pose, to the solvers' tolerance; with
/// tissue density it does not (the mass term matters at 60 fps).
#[test]
fn massless_step_is_the_quasi_static_solve() {
    let (n, side) = (3, 0.03);
    let model = box_model(n, side, true);
    let bones = top_pose(n, side, 12f64.to_radians(), Vector3::new(0.006, -0.004, -0.003));
    let qs = quasi_static(&model, &bones);
    let disp = max_distance(&qs, &model.rest);
    assert!(disp > 0.1 * side, "{disp}");
    for newton in [false, true] {
        let light = DynamicModel::new(&model, &vec![1e-9; model.tets.len()]).unwrap();
        let mut ws = DynamicWorkspace::new(&model);
        let s = StepSettings { newton, ..settings(60.0, 0.0, 0.0, 1e-11) };
        let st = step(&model, &light, &mut ws, &bones, &[], s);
        assert!(st.converged && st.inverted == 0, "{st:?}");
        let err = max_distance(&ws.x, &qs) / disp;
        assert!(err <= 1e-8, "newton {newton}: massless step vs quasi-static: {err:e}");
    }
    let heavy = DynamicModel::new(&model, &vec![1000.0; model.tets.len()]).unwrap();
    let mut ws = DynamicWorkspace::new(&model);
    let st = step(&model, &heavy, &mut ws, &bones, &[], settings(60.0, 0.0, 0.0, 1e-11));
    assert!(st.converged, "{st:?}");
    let lag = max_distance(&ws.x, &qs) / disp;
    assert!(lag > 1e-2, "with tissue density the flesh lags its bones: {lag:e}");
}

/// A damped box released from its bind shape with its top moved (a deformed state) moves
/// dynamically (after one frame it is far from equilibrium, and it overshoots) and settles on
/// the quasi-static shape of the pose.
#[test]
fn damped_box_settles_on_the_quasi_static_shape() {
    let (n, side) = (3, 0.03);
    let model = box_model(n, side, true);
    let bones = top_pose(n, side, 0.0, Vector3::new(0.012, 0.0, 0.0));
    let qs = quasi_static(&model, &bones);
    let disp = max_distance(&qs, &model.rest);
    let dynm = DynamicModel::new(&model, &vec![1000.0; model.tets.len()]).unwrap();
    let mut ws = DynamicWorkspace::new(&model);
    let s = settings(60.0, 1.0, 0.002, 1e-9);
    // Mean X displacement of the free nodes: the sway, which overshoots its equilibrium.
    let sway = |x: &[Vector3<f64>]| -> f64 {
        let (mut sum, mut count) = (0.0, 0);
        for (i, p) in x.iter().enumerate() {
            if model.fixed_joint[i].is_none() {
                sum += p.x - model.rest[i].x;
                count += 1;
            }
        }
        sum / count as f64
    };
    let target = sway(&qs);
    let mut peak: f64 = 0.0;
    let mut first = 0.0;
    let steps = 240;
    for k in 0..steps {
        let st = step(&model, &dynm, &mut ws, &bones, &[], s);
        assert!(st.converged && st.inverted == 0, "step {k}: {st:?}");
        if k == 0 {
            first = max_distance(&ws.x, &qs) / disp;
        }
        peak = peak.max(sway(&ws.x));
    }
    assert!(first > 0.1, "after one frame the flesh still lags: {first}");
    assert!(peak > 1.05 * target, "the sway overshoots: peak {peak}, equilibrium {target}");
    let err = max_distance(&ws.x, &qs) / disp;
    assert!(err <= 1e-6, "settled on the quasi-static shape: {err:e}");
    let speed = ws.v.iter().map(|v| v.norm()).fold(0.0, f64::max);
    assert!(speed * s.h <= 1e-6 * disp, "at rest: {speed}");
}

fn clip_settings() -> ClipSettings {
    let mut cfg = GeneratorConfig::default();
    cfg.sampling.frames = 150;
    ClipSettings::from_config(&cfg).unwrap()
}

/// The DragonLeg's DOF limits (radians), plus a DOF whose range excludes 0 and a fixed one.
fn limits() -> Vec<(f64, f64)> {
    let mut l: Vec<(f64, f64)> = GeneratorConfig::default()
        .dofs
        .iter()
        .map(|d| (d.lower.to_radians(), d.upper.to_radians()))
        .collect();
    l.push((10f64.to_radians(), 50f64.to_radians()));
    l.push((0.2, 0.2));
    l
}

/// Every frame of every clip is inside the DOFs' ranges; speed and acceleration stay under the
/// caps, both analytically (on a fine time grid) and by finite differences between frames;
/// clips start at rest at the start pose; stopped clips hold still after the stop.
#[test]
fn clips_stay_in_range_with_bounded_speed_and_acceleration() {
    let s = clip_settings();
    let lim = limits();
    let d = lim.len();
    let (vmax, amax) = (s.max_speed, s.max_acceleration);
    let (mut stops, mut peak_v, mut peak_a) = (0, 0.0f64, 0.0f64);
    let (mut th, mut v, mut a) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
    for c in 0..24 {
        let clip = Clip::sample(&lim, &s, 5, c, Role::Train);
        assert_eq!(clip.frame_count(), s.frames);
        let p = &clip.poses;
        for f in 0..s.frames {
            for (dof, &(lo, hi)) in lim.iter().enumerate() {
                let x = p[f * d + dof];
                assert!((lo..=hi).contains(&x), "clip {c} frame {f} dof {dof}: {x}");
                if f >= 1 {
                    let sp = (x - p[(f - 1) * d + dof]).abs() * s.fps;
                    assert!(sp <= vmax * (1.0 + 1e-9), "clip {c} frame {f} dof {dof}: {sp}");
                }
                if f >= 2 {
                    let acc = (x - 2.0 * p[(f - 1) * d + dof] + p[(f - 2) * d + dof]).abs()
                        * s.fps
                        * s.fps;
                    assert!(acc <= amax * (1.0 + 1e-9), "clip {c} frame {f} dof {dof}: {acc}");
                }
            }
        }
        let duration = (s.frames - 1) as f64 / s.fps;
        let samples = 4000;
        for k in 0..=samples {
            let t = duration * k as f64 / samples as f64;
            clip.motion.eval(t, &mut th, &mut v, &mut a);
            for dof in 0..d {
                peak_v = peak_v.max(v[dof].abs() / vmax);
                peak_a = peak_a.max(a[dof].abs() / amax);
                assert!(v[dof].abs() <= vmax * (1.0 + 1e-9), "clip {c} t {t} dof {dof}");
                assert!(a[dof].abs() <= amax * (1.0 + 1e-9), "clip {c} t {t} dof {dof}");
            }
        }
        // At rest at the start pose (0 clamped into the range).
        clip.motion.eval(0.0, &mut th, &mut v, &mut a);
        for (dof, &(lo, hi)) in lim.iter().enumerate() {
            assert_eq!(th[dof], 0f64.clamp(lo, hi));
            assert_eq!(p[dof], th[dof]);
            assert_eq!((v[dof], a[dof]), (0.0, 0.0));
        }
        if let Some((ts, ds)) = clip.motion.stop {
            stops += 1;
            assert!(ts >= clip.motion.ramp);
            let held = ((ts + ds) * s.fps).ceil() as usize;
            assert!(held < s.frames);
            for f in held..s.frames {
                assert_eq!(&p[f * d..(f + 1) * d], &p[held * d..(held + 1) * d], "clip {c}");
            }
            // A stop, not a standstill: it was moving just before.
            clip.motion.eval(ts, &mut th, &mut v, &mut a);
            assert!(v.iter().any(|x| x.abs() > 0.05 * vmax), "clip {c}: {v:?}");
        }
    }
    assert!((4..=20).contains(&stops), "about half the clips stop: {stops} of 24");
    // The caps are used, not just respected.
    assert!(peak_v > 0.3 && peak_a > 0.3, "peak speed {peak_v}, acceleration {peak_a} of the caps");
}

/// Clips are reproducible by seed and stream; other seeds, streams or caps give other clips.
#[test]
fn clips_are_deterministic_by_seed() {
    let s = clip_settings();
    let lim = limits();
    let a = Clip::sample(&lim, &s, 5, 3, Role::Train);
    assert_eq!(a, Clip::sample(&lim, &s, 5, 3, Role::Train));
    assert_ne!(a.poses, Clip::sample(&lim, &s, 6, 3, Role::Train).poses);
    assert_ne!(a.poses, Clip::sample(&lim, &s, 5, 4, Role::Train).poses);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    rng.set_stream(3);
    assert_eq!(a.motion, ClipMotion::sample(&lim, &s, &mut rng));
    let slow = ClipSettings { max_speed: 0.5 * s.max_speed, ..s };
    assert_ne!(a.poses, Clip::sample(&lim, &slow, 5, 3, Role::Train).poses);
}

/// `plan_clips`: training clips from `sampling.seed`, validation and test clips from
/// `holdout_seed`, each a separate sequence; bad clip keys are refused by name.
#[test]
fn plan_clips_gives_roles_per_clip_and_checks_keys() {
    let mut cfg = GeneratorConfig::default();
    cfg.sampling.clips = 3;
    cfg.sampling.validation_clips = 1;
    cfg.sampling.test_clips = 2;
    cfg.sampling.frames = 40;
    let sk = generator::asset::build_asset(&cfg).unwrap().skeleton;
    let clips = generator::clips::plan_clips(&cfg, &sk).unwrap();
    let roles: Vec<Role> = clips.iter().map(|c| c.role).collect();
    use Role::{Test, Train, Validation};
    assert_eq!(roles, [Train, Train, Train, Validation, Test, Test]);
    // Distinct sequences: after the common start, no two clips share a frame.
    let d = sk.dof_count();
    for (i, a) in clips.iter().enumerate() {
        assert_eq!(a.frame_count(), 40);
        for b in &clips[i + 1..] {
            for f in 10..40 {
                assert_ne!(&a.poses[f * d..(f + 1) * d], &b.poses[f * d..(f + 1) * d]);
            }
        }
    }
    let field = |c: &GeneratorConfig| match generator::clips::plan_clips(c, &sk) {
        Err(generator::GenerateError::Config { field, .. }) => field,
        other => panic!("expected a config error, got {other:?}"),
    };
    let mut c = cfg.clone();
    c.sampling.frames = 1;
    assert_eq!(field(&c), "sampling.frames");
    let mut c = cfg.clone();
    c.sampling.max_acceleration = 0.0;
    assert_eq!(field(&c), "sampling.max_acceleration");
    let mut c = cfg.clone();
    c.dynamics.fps = f64::NAN;
    assert_eq!(field(&c), "dynamics.fps");
    let mut c = cfg.clone();
    c.materials.muscle.density = -1.0;
    assert_eq!(field(&c), "materials.muscle.density");
    // `generate::plan` runs clips: one chunk per clip, its frames consecutive examples, each
    // example's clip and frame in the plan's sequence, every clip in one role.
    let mut c = cfg.clone();
    c.sampling.mode = generator::SamplingMode::Clips;
    c.sampling.clips = 3;
    c.sampling.frames = 5;
    let plan = generator::generate::plan(&c, &sk, None).unwrap();
    let n_clips = 3 + c.sampling.validation_clips + c.sampling.test_clips;
    assert_eq!(plan.chunks.len(), n_clips);
    let seq = plan.sequence.as_ref().expect("a plan of clips has a sequence");
    seq.check(&plan.roles).unwrap();
    for (ci, chunk) in plan.chunks.iter().enumerate() {
        assert_eq!(chunk, &(ci * 5..ci * 5 + 5).collect::<Vec<_>>());
        for (f, &k) in chunk.iter().enumerate() {
            assert_eq!(seq.frames[k], rig::ClipRef { clip: ci as u32, frame: f as u32 });
        }
    }
    // Its clips are `plan_clips`' clips, in order.
    let clips = generator::clips::plan_clips(&c, &sk).unwrap();
    let d = sk.dof_count();
    for (ci, clip) in clips.iter().enumerate() {
        assert_eq!(&plan.poses[ci * 5 * d..(ci + 1) * 5 * d], &clip.poses[..]);
        assert_eq!(plan.roles[ci * 5], clip.role);
    }
    c.sampling.clips = 0;
    c.sampling.validation_clips = 0;
    c.sampling.test_clips = 0;
    match generator::generate::plan(&c, &sk, None) {
        Err(generator::GenerateError::Config { field, .. }) => assert_eq!(field, "sampling.clips"),
        other => panic!("expected a config error, got {other:?}"),
    }
}

fn coarse_leg() -> GeneratorConfig {
    let mut cfg = GeneratorConfig::default();
    cfg.surface.rings = 19;
    cfg.surface.ring_vertices = 12;
    cfg.meshing.bone_point_spacing = 0.08;
    cfg
}

/// A clip on a coarse DragonLeg, solved frame by frame: frame 0 is the bind shape at rest,
/// every frame converges, the result is reproducible, and after a sudden stop the flesh keeps
/// moving while the bones hold (the jiggle), and that motion dies down.
#[test]
fn solve_clip_on_a_coarse_leg_jiggles_after_a_stop() {
    let mut cfg = coarse_leg();
    cfg.sampling.frames = 90;
    let prep = generator::generate::prepare(&cfg).unwrap();
    let settings = ClipSettings::from_config(&cfg).unwrap();
    let limits: Vec<(f64, f64)> =
        prep.asset.skeleton.dofs.iter().map(|d| (d.lower, d.upper)).collect();
    // The first stream of seed 1 whose clip stops (the chance is one half a clip).
    let clip = (0..64)
        .map(|c| Clip::sample(&limits, &settings, 1, c, Role::Train))
        .find(|c| c.motion.stop.is_some())
        .expect("a clip with a stop");
    let frames = generator::clips::solve_clip(&prep, &cfg, &clip).unwrap();
    assert_eq!(frames.len(), 90);
    assert!(frames[0].offsets.iter().all(|&o| o == 0.0), "frame 0 is the bind shape");
    for (f, fr) in frames.iter().enumerate() {
        assert!(fr.status.converged, "frame {f}: {:?}", fr.status);
    }
    assert_eq!(frames, generator::clips::solve_clip(&prep, &cfg, &clip).unwrap());
    let (ts, ds) = clip.motion.stop.unwrap();
    let held = ((ts + ds) * settings.fps).ceil() as usize;
    let d = limits.len();
    assert_eq!(&clip.poses[held * d..(held + 1) * d], &clip.poses[(89) * d..90 * d]);
    let change = |a: usize, b: usize| -> f32 {
        frames[a]
            .offsets
            .iter()
            .zip(&frames[b].offsets)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    };
    // The bones hold from `held`; the flesh still moves over the next frames.
    let jiggle = change(held, held + 3);
    assert!(jiggle > 1e-5, "the flesh moves after the stop: {jiggle} m");
    assert!(change(88, 89) < jiggle, "and settles: {} vs {jiggle}", change(88, 89));
}

/// Figures for docs/results/dynfem.md (run with `--ignored --nocapture`): per-step cost and
/// iterations of the first training clip on the default DragonLeg, with the warped-stiffness
/// fixed point (the default) and with Newton.
#[test]
#[ignore]
fn dragonleg_clip_figures() {
    let mut cfg = GeneratorConfig::default();
    cfg.sampling.frames = 120;
    let t0 = std::time::Instant::now();
    let prep = generator::generate::prepare(&cfg).unwrap();
    let setup = t0.elapsed().as_secs_f64();
    let sk = &prep.asset.skeleton;
    let clips = generator::clips::plan_clips(&cfg, sk).unwrap();
    let clip = &clips[0];
    println!(
        "nodes {} free {} tets {}; set-up {setup:.2} s; clip ramp {:.2} s, stop {:?}",
        prep.model.node_count(),
        prep.model.free_count,
        prep.model.tets.len(),
        clip.motion.ramp,
        clip.motion.stop,
    );
    for newton in [false, true] {
        cfg.solver.newton = newton;
        let t1 = std::time::Instant::now();
        let frames = generator::clips::solve_clip(&prep, &cfg, clip).unwrap();
        let solve = t1.elapsed().as_secs_f64();
        let iters: Vec<u32> = frames[1..].iter().map(|f| f.status.iterations).collect();
        let total: u32 = iters.iter().sum();
        let max = iters.iter().max().unwrap();
        let conv = frames.iter().filter(|f| f.status.converged).count();
        let inv = frames.iter().filter(|f| f.status.inverted > 0).count();
        println!(
            "newton {newton}: {} frames in {solve:.2} s ({:.1} ms/frame, {:.1} ms/iteration); \
             iterations/step mean {:.2} max {max}; converged {conv}/{}; frames with inverted \
             elements {inv}",
            frames.len(),
            1e3 * solve / frames.len() as f64,
            1e3 * solve / total.max(1) as f64,
            total as f64 / iters.len() as f64,
            frames.len(),
        );
        println!("iterations per step: {iters:?}");
        assert_eq!(conv, frames.len());
    }
}

/// Bad model parts and densities are refused naming the element or the array, not a panic.
#[test]
fn bad_parts_and_densities_are_named() {
    use generator::fem::dynamic::DynamicSetupError;
    use generator::fem::model::ModelSetupError;
    let m = box_model(1, 0.1, false);
    let parts = |tets: Vec<[u32; 4]>, fixed: Vec<Option<u16>>| {
        FemModel::from_parts(m.rest.clone(), tets, m.elements.clone(), m.region.clone(), fixed, 0)
    };
    let mut tets = m.tets.clone();
    tets[2][1] = 99;
    match parts(tets, vec![None; m.node_count()]) {
        Err(ModelSetupError::NodeOutOfRange { element: 2, node: 99, .. }) => {}
        other => panic!("{other:?}"),
    }
    match parts(m.tets.clone(), vec![None; 3]) {
        Err(ModelSetupError::LengthMismatch { what: "fixed_joint", len: 3, .. }) => {}
        other => panic!("{other:?}"),
    }
    let mut rho = vec![1000.0; m.tets.len()];
    rho[4] = f64::NAN;
    match DynamicModel::new(&m, &rho) {
        Err(DynamicSetupError::Density { element: 4, .. }) => {}
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        DynamicModel::new(&m, &rho[1..]),
        Err(DynamicSetupError::DensityCount { .. })
    ));
}
