//! Physics checks of the generator on a coarse DragonLeg: bind pose exact, a stiff limb with
//! muscles off follows its bones, a flexed knee bulges the thigh, determinism.
use generator::asset::segment_distance;
use generator::config::GeneratorConfig;
use generator::fem::solve::{solve_pose, SolveSettings, Workspace};
use generator::generate::{prepare, Prepared};
use generator::muscles::rest_shape_inverses;
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

fn coarse() -> GeneratorConfig {
    let mut cfg = GeneratorConfig::default();
    cfg.surface.rings = 19;
    cfg.surface.ring_vertices = 12;
    cfg.meshing.bone_point_spacing = 0.08;
    cfg
}

/// Solves `pose` from the bind shape in sub-steps; returns all node positions.
fn solve(
    prep: &Prepared,
    cfg: &GeneratorConfig,
    pose: &[f64],
) -> (Vec<Vector3<f64>>, rig::ExampleStatus) {
    let sk = &prep.asset.skeleton;
    let rest_inv: Vec<_> = sk.rest_world_transforms().iter().map(|t| t.inverse()).collect();
    let mut bones = vec![Isometry3::identity(); sk.joint_count()];
    let mut a_inv = vec![Matrix3::identity(); prep.asset.muscles.len()];
    let mut ws = Workspace::new(&prep.model);
    let steps = 6;
    let mut st = rig::ExampleStatus::default();
    for s in 1..=steps {
        let p: Vec<f64> = pose.iter().map(|v| v * s as f64 / steps as f64).collect();
        sk.skinning_transforms(&p, &rest_inv, &mut bones).unwrap();
        rest_shape_inverses(&prep.asset.muscles, &bones, &cfg.materials, &mut a_inv);
        let settings =
            SolveSettings { tolerance: cfg.solver.tolerance, max_iterations: 100, newton: false };
        st = solve_pose(&prep.model, &mut ws, &bones, &a_inv, settings);
    }
    (ws.x.clone(), st)
}

#[test]
fn bind_pose_reproduces_the_bind_shape_exactly() {
    let cfg = coarse();
    let prep = prepare(&cfg).unwrap();
    // From a perturbed warm start, too.
    let sk = &prep.asset.skeleton;
    let bones = vec![Isometry3::identity(); sk.joint_count()];
    let a_inv = vec![Matrix3::identity(); prep.asset.muscles.len()];
    let mut ws = Workspace::new(&prep.model);
    for x in ws.x.iter_mut() {
        x.x += 0.01;
    }
    let st = solve_pose(
        &prep.model,
        &mut ws,
        &bones,
        &a_inv,
        SolveSettings { tolerance: 1e-5, max_iterations: 50, newton: false },
    );
    assert!(st.converged);
    assert_eq!(st.inverted, 0);
    assert_eq!(ws.x, prep.model.rest, "bind pose must give the bind shape bit for bit");
    assert_eq!(&prep.model.rest[..prep.model.surface_count], &prep.asset.surface.positions[..]);
}

/// The elastic model alone (volume guard off) on the coarse mesh, and the default mesh with its
/// default guard: the guard's pressure in the bent knee's crease reaches the middle of the shank
/// on the coarse mesh, whose elements are 11 cm long (6.9 % of the displacement there with the
/// default guard, 4.3 % with the guard of 2026-12-20, which let the crease fold), but not on the
/// default mesh (4.0 %).
#[test]
fn stiff_limb_with_muscles_off_follows_its_bones() {
    let mut elastic = coarse();
    elastic.materials.volume_guard = 0.0;
    elastic.materials.near_bone_guard = 0.0;
    for cfg in [elastic, GeneratorConfig::default()] {
        follows_its_bones(cfg);
    }
}

fn follows_its_bones(mut cfg: GeneratorConfig) {
    cfg.materials.muscles_enabled = false;
    let prep = prepare(&cfg).unwrap();
    let knee = 3;
    let mut pose = vec![0.0; 5];
    pose[knee] = 60f64.to_radians();
    let (x, st) = solve(&prep, &cfg, &pose);
    assert!(st.converged, "{st:?}");
    let bones = prep.asset.skeleton.skinning_transforms_vec(&pose).unwrap();
    // Surface vertices around the middle of the shank and of the foot move with their bone.
    let mut worst: f64 = 0.0;
    let mut count = 0;
    for name in ["shank", "foot"] {
        let cap = prep.asset.capsules.iter().find(|c| c.name == name).unwrap();
        for i in 0..prep.model.surface_count {
            let u = prep.model.rest[i];
            let (_, t) = segment_distance(&u, &cap.seg_a, &cap.seg_b);
            let nearest = prep
                .asset
                .capsules
                .iter()
                .map(|c| c.axis_distance(&u))
                .fold(f64::INFINITY, f64::min);
            if (0.35..0.65).contains(&t) && cap.axis_distance(&u) <= nearest + 1e-12 {
                let rigid = (bones[cap.joint] * Point3::from(u)).coords;
                let moved = (rigid - u).norm();
                worst = worst.max((x[i] - rigid).norm() / moved.max(1e-9));
                count += 1;
            }
        }
    }
    assert!(count > 10, "{count} vertices tested");
    assert!(worst < 0.05, "worst deviation from rigid, relative to the displacement: {worst}");
}

#[test]
fn volume_guard_keeps_the_bent_knee_from_inverting() {
    let mut pose = vec![0.0; 5];
    pose[3] = 70f64.to_radians();
    let cfg = coarse();
    assert!(cfg.materials.volume_guard > 0.0);
    let prep = prepare(&cfg).unwrap();
    let (_, guarded) = solve(&prep, &cfg, &pose);
    let mut off = cfg.clone();
    off.materials.volume_guard = 0.0;
    let prep_off = prepare(&off).unwrap();
    let (_, unguarded) = solve(&prep_off, &off, &pose);
    assert!(guarded.converged && unguarded.converged, "{guarded:?} {unguarded:?}");
    assert!(unguarded.inverted > 0, "without the guard the crease folds: {unguarded:?}");
    assert_eq!(guarded.inverted, 0, "with the guard no element inverts: {guarded:?}");
}

/// Inverted elements of region `near` (near bone) or not at `x`.
fn inverted_by_region(prep: &Prepared, x: &[Vector3<f64>]) -> (usize, usize) {
    let m = &prep.model;
    let (mut near, mut other) = (0, 0);
    for (e, t) in m.tets.iter().enumerate() {
        let xe = t.map(|v| x[v as usize]);
        if generator::fem::element::deformation_gradient(&m.elements[e].g, &xe).determinant() <= 0.0
        {
            if m.region[e] == generator::fem::model::Region::NearBone {
                near += 1;
            } else {
                other += 1;
            }
        }
    }
    (near, other)
}

/// The default DragonLeg mesh at the knee's 70-degree limit (issue #14: at most 1 % of the
/// default poses may keep an inverted element). With the default guard (`J0 = 0.7`, near-bone
/// elements at 1) no element inverts. Each half of it is needed: without the near-bone guard an
/// interior near-bone element below the knee inverts; with the old `J0 = 0.5`, even with the
/// near-bone elements guarded at 20, a fat element of the crease's surface layer folds (the
/// second pose, with the hip turned, is one where it did on the grid).
#[test]
fn the_default_guard_keeps_every_element_of_the_bent_knee_upright() {
    let deg = |v: [f64; 5]| v.map(f64::to_radians).to_vec();
    let poses = [deg([0.0, 0.0, 0.0, 70.0, 0.0]), deg([19.0, 30.0, -25.0, 70.0, -35.0])];
    let cfg = GeneratorConfig::default();
    assert_eq!(cfg.materials.volume_guard_below, 0.7);
    assert_eq!(cfg.materials.near_bone_guard, 1.0);
    let prep = prepare(&cfg).unwrap();
    let mut near_unguarded = cfg.clone();
    near_unguarded.materials.near_bone_guard = 0.0;
    let prep_near = prepare(&near_unguarded).unwrap();
    let mut late = cfg.clone();
    late.materials.volume_guard_below = 0.5;
    late.materials.near_bone_guard = 20.0;
    let prep_late = prepare(&late).unwrap();
    let mut late_other = 0;
    for pose in &poses {
        let (x, st) = solve(&prep, &cfg, pose);
        assert!(st.converged, "{st:?}");
        assert_eq!(st.inverted, 0, "the default guard keeps every element upright: {st:?}");
        let (x_near, st_near) = solve(&prep_near, &near_unguarded, pose);
        assert!(st_near.converged, "{st_near:?}");
        let (near, _) = inverted_by_region(&prep_near, &x_near);
        assert!(near > 0, "without the near-bone guard a near-bone element inverts ({st_near:?})");
        let (x_late, st_late) = solve(&prep_late, &late, pose);
        assert!(st_late.converged, "{st_late:?}");
        let (near, other) = inverted_by_region(&prep_late, &x_late);
        assert_eq!(near, 0, "guarded at 20, no near-bone element inverts ({st_late:?})");
        late_other += other;
        assert_eq!(inverted_by_region(&prep, &x), (0, 0));
    }
    assert!(late_other > 0, "with J0 = 0.5 a fat element of the crease folds in some pose");
}

#[test]
fn bad_volume_guard_is_named() {
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        let mut cfg = coarse();
        cfg.materials.near_bone_guard = bad;
        let Err(err) = prepare(&cfg) else { panic!("near_bone_guard = {bad} was accepted") };
        assert!(err.to_string().contains("materials.near_bone_guard"), "{err}");
    }
    for (guard, below, field) in [
        (-1.0, 0.5, "materials.volume_guard"),
        (f64::NAN, 0.5, "materials.volume_guard"),
        (10.0, 0.0, "materials.volume_guard_below"),
        (10.0, 1.5, "materials.volume_guard_below"),
    ] {
        let mut cfg = coarse();
        cfg.materials.volume_guard = guard;
        cfg.materials.volume_guard_below = below;
        let Err(err) = prepare(&cfg) else { panic!("{field} = {guard}/{below} was accepted") };
        let err = err.to_string();
        assert!(err.contains(field), "{err}");
    }
}

fn thigh_radius(prep: &Prepared, x: &[Vector3<f64>], pose: &[f64]) -> f64 {
    let cap = prep.asset.capsules.iter().find(|c| c.name == "thigh").unwrap();
    let bones = prep.asset.skeleton.skinning_transforms_vec(pose).unwrap();
    let inv = bones[cap.joint].inverse();
    let (mut sum, mut n) = (0.0, 0);
    for i in 0..prep.model.surface_count {
        let (_, t) = segment_distance(&prep.model.rest[i], &cap.seg_a, &cap.seg_b);
        if (0.3..0.7).contains(&t) {
            let local = (inv * Point3::from(x[i])).coords;
            sum += segment_distance(&local, &cap.seg_a, &cap.seg_b).0;
            n += 1;
        }
    }
    assert!(n > 10);
    sum / n as f64
}

#[test]
fn flexed_knee_bulges_the_thigh() {
    let cfg = coarse();
    let prep = prepare(&cfg).unwrap();
    let mut pose = vec![0.0; 5];
    pose[3] = 70f64.to_radians();
    let bind = thigh_radius(&prep, &prep.model.rest, &[0.0; 5]);
    let (x_on, st) = solve(&prep, &cfg, &pose);
    assert!(st.converged, "{st:?}");
    let on = thigh_radius(&prep, &x_on, &pose);
    let mut off_cfg = cfg.clone();
    off_cfg.materials.muscles_enabled = false;
    let prep_off = prepare(&off_cfg).unwrap();
    let (x_off, st) = solve(&prep_off, &off_cfg, &pose);
    assert!(st.converged, "{st:?}");
    let off = thigh_radius(&prep_off, &x_off, &pose);
    eprintln!("mean thigh radius: bind {bind:.5}, flexed muscles on {on:.5}, off {off:.5}");
    assert!(on > bind * 1.01, "the muscles should bulge the thigh: bind {bind}, flexed {on}");
    assert!(on - off > 0.005 * bind, "the bulge comes from the muscles: on {on}, off {off}");
}

/// The render vertices embedded in a coarser simulation mesh: at the bind pose their offsets
/// are exactly 0; posed, every render vertex is the barycentric combination of its tet's
/// solved nodes, and the embedded limb stays within a few millimetres of the one simulated on
/// its own surface.
#[test]
fn embedded_render_surface_follows_the_simulation_mesh() {
    let own = coarse();
    let mut cfg = coarse();
    cfg.surface.rings = 37;
    cfg.surface.ring_vertices = 18;
    cfg.simulation.rings = 19;
    cfg.simulation.ring_vertices = 12;
    let prep = prepare(&cfg).unwrap();
    let emb = prep.embedding.as_ref().expect("embedded");
    assert_eq!(emb.len(), prep.asset.surface.vertex_count());
    assert_eq!(prep.model.surface_count, 19 * 12 + 2);
    // The coarse tube's chords (19 rings along a 2.3 m filleted centre line, 12-gons) leave
    // render vertices outside it at the bends, by less than 3 cm (measured 1.9 cm).
    assert!(emb.max_distance() < 0.03, "{}", emb.max_distance());
    let inside = emb.distance.iter().filter(|&&d| d == 0.0).count();
    assert!(inside > emb.len() / 4, "{inside} of {} inside", emb.len());
    let zero = prep.render_offsets(&prep.model.rest);
    assert!(zero.iter().all(|&v| v == 0.0));
    let pose = [0.3, 0.0, 0.0, 0.9, 0.0];
    let (x, st) = solve(&prep, &cfg, &pose);
    assert!(st.converged, "{st:?}");
    let off = prep.render_offsets(&x);
    for i in [0, 100, 400, 667] {
        let p = emb.position(&prep.model.tets, &x, i);
        let d = p - prep.asset.surface.positions[i];
        for k in 0..3 {
            assert!((off[3 * i + k] as f64 - d[k]).abs() < 1e-6, "vertex {i}");
        }
    }
    // Against the same render surface simulated on itself.
    let mut own_cfg = own.clone();
    own_cfg.surface.rings = 37;
    own_cfg.surface.ring_vertices = 18;
    let own_prep = prepare(&own_cfg).unwrap();
    let (y, st2) = solve(&own_prep, &own_cfg, &pose);
    assert!(st2.converged);
    let own_off = own_prep.render_offsets(&y);
    let n = off.len() / 3;
    let rmse = (off.iter().zip(&own_off).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>()
        / n as f64)
        .sqrt();
    assert!(rmse < 0.01, "RMSE {rmse} m between embedded and own-surface shapes");
}
