//! The controller stage on data made from a known rig whose helper transforms are a known sparse
//! quadratic function of the DOFs: skeleton, helpers, weights, controllers -> deform -> dataset.
use fitter::controller::{build_controllers, ControllerConfig};
use fitter::eval::{evaluate, lbs_baseline};
use fitter::features::{feature_terms, Design};
use fitter::lasso::{lambda_max, lasso_path, least_squares_on, LassoConfig};
use fitter::{FitReport, HelperFit, WeightConfig};
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rig::runtime::RigWorkspace;
use rig::{
    Channel, Controller, Dataset, Dof, ExampleStatus, HelperBone, Mesh, PolyTerm, Provenance, Rig,
    Role, Skeleton, SparseWeights,
};

/// A 3-DOF leg (hip X, hip Z, knee X), a 240-vertex tube and two helpers with sparse
/// controllers.
fn known_rig() -> Rig {
    let skeleton = Skeleton::chain(
        &[("hip", [0.0, 1.0, 0.0]), ("knee", [0.0, -0.5, 0.0]), ("ankle", [0.0, -0.45, 0.0])],
        vec![
            Dof { joint: 0, channel: Channel::RotateX, lower: -1.0, upper: 1.0 },
            Dof { joint: 0, channel: Channel::RotateZ, lower: -0.6, upper: 0.6 },
            Dof { joint: 1, channel: Channel::RotateX, lower: -1.2, upper: 1.2 },
        ],
    );
    let Mesh { positions, triangles } = rig::testing::tube(24, 10, 0.08, 1.0, 0.95);
    let helpers = vec![
        HelperBone {
            name: "helper1".into(),
            parent: 0,
            rest: Isometry3::new(Vector3::new(0.0, 0.75, 0.08), Vector3::new(0.0, 0.2, 0.0)),
        },
        HelperBone {
            name: "helper2".into(),
            parent: 1,
            rest: Isometry3::new(Vector3::new(0.0, 0.5, -0.08), Vector3::new(0.1, 0.0, 0.0)),
        },
    ];
    // Weights: hip/knee/ankle blend by height, plus a helper near each helper's rest position.
    let (mut bones, mut weights) = (Vec::new(), Vec::new());
    for p in &positions {
        let t = ((1.0 - p.y) / 0.95).clamp(0.0, 1.0);
        let (b0, b1, f) = if t < 0.5 { (0u32, 1u32, t * 2.0) } else { (1, 2, (t - 0.5) * 2.0) };
        let near = |h: &HelperBone| {
            let d = (h.rest.translation.vector - p).norm();
            0.45 * (-(d * d) / (0.12f64 * 0.12)).exp()
        };
        let (w3, w4) = (near(&helpers[0]), near(&helpers[1]));
        let rest = 1.0 - w3 - w4;
        let mut slots = vec![(b0, rest * (1.0 - f)), (b1, rest * f), (3, w3), (4, w4)];
        slots.sort_by(|a, b| b.1.total_cmp(&a.1));
        for (b, w) in slots {
            bones.push(b);
            weights.push(w);
        }
    }
    let t = |c: PolyTerm, v: [f64; 6]| (c, v);
    let ctrl = |rows: Vec<(PolyTerm, [f64; 6])>| Controller {
        terms: rows.iter().map(|r| r.0).collect(),
        coefficients: rows.iter().map(|r| r.1).collect(),
        log_scale: Vec::new(),
    };
    let controllers = vec![
        // helper1: dtx = 0.02 th0, dtz = -0.015 th0^2, wx = 0.3 th2 + 0.05, wy = 0.1 th1^2
        ctrl(vec![
            t(PolyTerm::Constant, [0.0, 0.0, 0.0, 0.05, 0.0, 0.0]),
            t(PolyTerm::Linear { d: 0 }, [0.02, 0.0, 0.0, 0.0, 0.0, 0.0]),
            t(PolyTerm::Square { d: 0 }, [0.0, 0.0, -0.015, 0.0, 0.0, 0.0]),
            t(PolyTerm::Linear { d: 2 }, [0.0, 0.0, 0.0, 0.3, 0.0, 0.0]),
            t(PolyTerm::Square { d: 1 }, [0.0, 0.0, 0.0, 0.0, 0.1, 0.0]),
        ]),
        // helper2: dty = 0.01 + 0.03 th2^2, dtz = 0.01 th1, wz = -0.2 th1 + 0.1 th0^2, wy = 0.05 th2
        ctrl(vec![
            t(PolyTerm::Constant, [0.0, 0.01, 0.0, 0.0, 0.0, 0.0]),
            t(PolyTerm::Square { d: 2 }, [0.0, 0.03, 0.0, 0.0, 0.0, 0.0]),
            t(PolyTerm::Linear { d: 1 }, [0.0, 0.0, 0.01, 0.0, 0.0, -0.2]),
            t(PolyTerm::Square { d: 0 }, [0.0, 0.0, 0.0, 0.0, 0.0, 0.1]),
            t(PolyTerm::Linear { d: 2 }, [0.0, 0.0, 0.0, 0.0, 0.05, 0.0]),
        ]),
    ];
    let rig = Rig {
        skeleton,
        bind: Mesh { positions, triangles },
        helpers,
        weights: SparseWeights { influences: 4, bones, weights },
        controllers,
        dynamics: Vec::new(),
    };
    rig.validate().unwrap();
    rig
}

/// Deforms the known rig at random poses (uniform in the limits): 200 train, 60 validation,
/// 60 test examples. Returns the dataset and the exact helper transforms of every example.
fn dataset_of(rig: &Rig, seed: u64) -> (Dataset, Vec<Isometry3<f64>>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (d, iv, hn) = (rig.skeleton.dof_count(), rig.bind.vertex_count(), rig.helpers.len());
    let k_all = 320;
    let mut ws = RigWorkspace::new(rig);
    let mut pos = vec![Vector3::zeros(); iv];
    let (mut poses, mut offsets, mut roles, mut helper_t) = (vec![], vec![], vec![], vec![]);
    let mut hs = vec![Isometry3::identity(); hn];
    for k in 0..k_all {
        let pose: Vec<f64> =
            rig.skeleton.dofs.iter().map(|x| rng.random_range(x.lower..x.upper)).collect();
        rig.deform(&pose, &mut ws, &mut pos).unwrap();
        rig.evaluate(&pose, &mut ws, &mut hs).unwrap();
        for (p, u) in pos.iter().zip(&rig.bind.positions) {
            offsets.extend((p - u).iter().map(|&x| x as f32));
        }
        helper_t.extend_from_slice(&hs);
        poses.extend(pose);
        roles.push(match k % 16 {
            0..=9 => Role::Train,
            10..=12 => Role::Validation,
            _ => Role::Test,
        });
    }
    let ds = Dataset {
        bind: rig.bind.clone(),
        skeleton: rig.skeleton.clone(),
        poses,
        offsets,
        roles,
        status: vec![ExampleStatus::default(); k_all],
        provenance: Provenance::default(),
        sequence: None,
    };
    ds.validate().unwrap();
    assert_eq!(d, 3);
    (ds, helper_t)
}

/// What the SSDR stage would hand over if it recovered the helpers exactly.
fn exact_fit(rig: &Rig, ds: &Dataset, helper_t: &[Isometry3<f64>]) -> HelperFit {
    let hn = rig.helpers.len();
    let examples = ds.with_role(Role::Train);
    let helper_transforms =
        examples.iter().flat_map(|&k| helper_t[k * hn..(k + 1) * hn].iter().copied()).collect();
    let mut r = rig.clone();
    r.controllers.clear();
    HelperFit {
        rig: r,
        helper_transforms,
        helper_scales: Vec::new(),
        report: FitReport {
            rmse: 0.0,
            max_error: 0.0,
            iterations: 0,
            seconds: 0.0,
            bones: rig.bone_count(),
            helpers: hn,
            influences: 4,
            examples: examples.len(),
            vertices: rig.bind.vertex_count(),
            height: rig.bind.height(),
            history: vec![],
            stages: vec![],
            similarity: None,
            phases: Default::default(),
        },
        examples,
    }
}

fn coefficient(c: &Controller, term: PolyTerm, channel: usize) -> f64 {
    c.terms.iter().position(|&t| t == term).map(|p| c.coefficients[p][channel]).unwrap_or(0.0)
}

#[test]
fn known_sparse_quadratic_is_recovered() {
    let truth = known_rig();
    let (ds, helper_t) = dataset_of(&truth, 7);
    let fit = exact_fit(&truth, &ds, &helper_t);
    // The true controllers have constants: fit them (exact_bind = false).
    let free = ControllerConfig { exact_bind: false, ..Default::default() };
    // With cross terms too: the support must still be exactly the true one.
    let cfg = ControllerConfig { cross_terms: true, ..free.clone() };
    let (rig, report) = build_controllers(&ds, &fit, &cfg).unwrap();
    assert_eq!(report.features, 10);
    check_support(&truth, &rig, &report, &feature_terms(3, true));
    let (rig, report) = build_controllers(&ds, &fit, &free).unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&report).unwrap());
    assert_eq!(report.selection_role, "validation");
    check_support(&truth, &rig, &report, &feature_terms(3, false));
    // Held-out error of the rig that runs (controllers + refitted weights).
    let lbs = lbs_baseline(&rig, &ds, &WeightConfig::default()).unwrap();
    let ev = evaluate(&rig, &ds, Some(&lbs)).unwrap();
    let height = ds.bind.height();
    assert_eq!(ev.examples, ds.with_role(Role::Test));
    assert!(ev.rig.rmse < 1e-4 * height, "held-out rmse {} (height {height})", ev.rig.rmse);
    assert!(ev.rig.max_error >= ev.rig.p95_error && ev.rig.p95_error >= 0.0);
    eprintln!("rig {:?}\nlbs {:?}", ev.rig, ev.lbs);
    assert!(ev.lbs.unwrap().rmse > 10.0 * ev.rig.rmse, "{:?} vs {:?}", ev.lbs, ev.rig);
}

/// Every true term found, no other, coefficients within 1e-3 relative; counts reported.
fn check_support(
    truth: &Rig,
    rig: &Rig,
    report: &fitter::controller::ControllerReport,
    terms: &[PolyTerm],
) {
    for h in 0..truth.helpers.len() {
        let (want, got) = (&truth.controllers[h], &rig.controllers[h]);
        for a in 0..6 {
            let mut nonzeros = 0;
            for &t in terms {
                let (w, g) = (coefficient(want, t, a), coefficient(got, t, a));
                if t == PolyTerm::Constant {
                    assert!((w - g).abs() < 1e-6, "helper {h} channel {a}: constant {g} vs {w}");
                    continue;
                }
                assert_eq!(w != 0.0, g != 0.0, "helper {h} channel {a} term {t:?}: {g} vs {w}");
                if w != 0.0 {
                    nonzeros += 1;
                    assert!((g - w).abs() <= 1e-3 * w.abs(), "helper {h} ch {a} {t:?}: {g} vs {w}");
                }
            }
            assert_eq!(report.helpers[h].nonzeros[a], nonzeros, "helper {h} channel {a}");
        }
    }
}

/// The default (`exact_bind`): no constant term, every helper at rest at `theta = 0`, the rig is
/// the bind mesh there (1e-9 m); a truth without constants is still recovered exactly, and one
/// with constants is not fitted a constant (it can only approximate it).
#[test]
fn exact_bind_pose_is_the_bind_mesh() {
    let mut truth = known_rig();
    let (ds, helper_t) = dataset_of(&truth, 7);
    let fit = exact_fit(&truth, &ds, &helper_t);
    let zero = vec![0.0; truth.skeleton.dof_count()];
    let check_bind = |rig: &Rig| {
        for (h, c) in rig.controllers.iter().enumerate() {
            assert!(!c.terms.contains(&PolyTerm::Constant), "helper {h}: {:?}", c.terms);
            assert_eq!(c.channels(&zero), [0.0; 6], "helper {h} at theta = 0");
        }
        let mut ws = RigWorkspace::new(rig);
        let mut pos = vec![Vector3::zeros(); rig.bind.vertex_count()];
        rig.deform(&zero, &mut ws, &mut pos).unwrap();
        let off =
            pos.iter().zip(&rig.bind.positions).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        assert!(off < 1e-9, "bind pose moves the mesh by {off} m");
    };
    let (rig, _) = build_controllers(&ds, &fit, &ControllerConfig::default()).unwrap();
    check_bind(&rig);
    // The same truth fitted with constants does move at theta = 0 (so the check above can fail).
    let free = ControllerConfig { exact_bind: false, ..Default::default() };
    let (loose, _) = build_controllers(&ds, &fit, &free).unwrap();
    let c0 = loose.controllers[0].channels(&zero);
    assert!((c0[3] - 0.05).abs() < 1e-6, "free fit's constant {c0:?}");
    // A truth without constants: recovered exactly by the exact-bind fit.
    for c in &mut truth.controllers {
        if let Some(p) = c.terms.iter().position(|&t| t == PolyTerm::Constant) {
            c.terms.remove(p);
            c.coefficients.remove(p);
        }
    }
    let (ds, helper_t) = dataset_of(&truth, 7);
    let fit = exact_fit(&truth, &ds, &helper_t);
    let (rig, report) = build_controllers(&ds, &fit, &ControllerConfig::default()).unwrap();
    check_bind(&rig);
    check_support(&truth, &rig, &report, &feature_terms(3, false));
}

#[test]
fn lambda_max_leaves_only_the_constant_and_zero_is_least_squares() {
    // The path from lambda_max to 0: the constant alone at the top, least squares at the bottom.
    let truth = known_rig();
    let (ds, helper_t) = dataset_of(&truth, 11);
    let d = Design::new(feature_terms(3, true), &ds.poses, 3);
    // Target: channel wz of helper 2 (-0.2 th1 + 0.1 th0^2), centred.
    let y: Vec<f64> =
        (0..ds.example_count()).map(|k| truth.controllers[1].channels(ds.pose(k))[5]).collect();
    let mean = y.iter().sum::<f64>() / y.len() as f64;
    let yc: Vec<f64> = y.iter().map(|v| v - mean).collect();
    let lm = lambda_max(&d, &yc);
    let path = lasso_path(&d, &yc, &[2.0 * lm, lm, 0.0], &LassoConfig::default());
    for p in &path[..2] {
        let orig = d.to_original(&p.beta, mean);
        assert!(orig[1..].iter().all(|&x| x == 0.0), "lambda {}: {orig:?}", p.lambda);
        assert!((orig[0] - mean).abs() < 1e-15);
    }
    let all: Vec<usize> = (0..d.width()).collect();
    let ols = least_squares_on(&d, &yc, &all);
    for c in 0..d.width() {
        assert!((path[2].beta[c] - ols[c]).abs() < 1e-8, "{c}: {} vs {}", path[2].beta[c], ols[c]);
    }
    // And least squares reproduces the exact (noise-free) polynomial.
    let orig = d.to_original(&ols, mean);
    let expect = [0.0, 0.0, -0.2, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0];
    for (t, e) in expect.iter().enumerate() {
        assert!((orig[t] - e).abs() < 1e-9, "term {t}: {} vs {e}", orig[t]);
    }
    assert_eq!(helper_t.len(), ds.example_count() * 2);
}

#[test]
fn bad_inputs_are_errors() {
    let truth = known_rig();
    let (ds, helper_t) = dataset_of(&truth, 3);
    let mut fit = exact_fit(&truth, &ds, &helper_t);
    fit.helper_transforms.pop();
    assert!(build_controllers(&ds, &fit, &ControllerConfig::default()).is_err());
    let fit = exact_fit(&truth, &ds, &helper_t);
    let cfg = ControllerConfig { lambda_min_ratio: 0.0, ..Default::default() };
    assert!(build_controllers(&ds, &fit, &cfg).is_err());
    let cfg: Result<ControllerConfig, _> = serde_json::from_str(r#"{"path_lenght": 3}"#);
    assert!(cfg.is_err());
}

/// The Done-when figure on a synthetic bulging leg (663 vertices, 5 DOFs): SSDR with 4 helpers,
/// controllers, weight refit; held-out RMSE <= 0.5x LBS and <= 1 % of the height. About 6 s
/// in debug; `HB_E2E_EXAMPLES=6750` runs the full DragonLeg size (release: a few seconds).
#[test]
fn four_helpers_halve_the_lbs_error_on_a_bulging_leg() {
    use fitter::synthetic::{make, SyntheticSpec};
    let examples: usize =
        std::env::var("HB_E2E_EXAMPLES").ok().and_then(|s| s.parse().ok()).unwrap_or(1200);
    let spec = SyntheticSpec { examples, ..SyntheticSpec::dragon_leg() };
    let mut ds = make::<f32>(&spec).into_dataset();
    for (k, r) in ds.roles.iter_mut().enumerate() {
        *r = match k % 10 {
            0..=5 => Role::Train,
            6 | 7 => Role::Validation,
            _ => Role::Test,
        };
    }
    let t0 = std::time::Instant::now();
    let data = fitter::FitData::from_dataset(&ds).unwrap();
    let fit_cfg = fitter::FitConfig { helpers: 4, ..Default::default() };
    let fit = fitter::fit_helpers(&data, &fit_cfg, &mut |_| {}).unwrap();
    let t_fit = t0.elapsed().as_secs_f64();
    let cfg = ControllerConfig { weights: fit_cfg.weights.clone(), ..Default::default() };
    let (rig, report) = build_controllers(&ds, &fit, &cfg).unwrap();
    let lbs = lbs_baseline(&rig, &ds, &fit_cfg.weights).unwrap();
    let ev = evaluate(&rig, &ds, Some(&lbs)).unwrap();
    if let Ok(out) = std::env::var("HB_E2E_OUT") {
        // Keep the dataset and the rig for `helperbones eval OUT/rig.json OUT/dataset`.
        let out = std::path::Path::new(&out);
        std::fs::create_dir_all(out).unwrap();
        rig::io::dataset_dir::write_dataset(&out.join("dataset"), &ds).unwrap();
        rig::io::rig_file::write_rig(&out.join("rig.json"), &rig).unwrap();
    }
    let (h, l) = (ev.height, ev.lbs.unwrap());
    eprintln!(
        "fit {t_fit:.1} s, controllers {:.1} s, train rmse {:.3e} (free helpers {:.3e})",
        report.seconds, report.train_rmse, report.train_rmse_free_helpers
    );
    eprintln!(
        "controller seconds: paths {:.2}, selection {:.2}, weight refits {:.2}; alternations kept {}",
        report.seconds_paths, report.seconds_selection, report.seconds_refit, report.alternations_kept
    );
    for hr in &report.helpers {
        eprintln!(
            "  {} nonzeros {:?} (of {} terms per channel)",
            hr.name,
            hr.nonzeros,
            report.features - 1
        );
    }
    eprintln!(
        "held-out ({} examples, height {h:.3} m): rig H=4 rmse {:.4e} m ({:.3} %) p95 {:.4e} max {:.4e}; LBS H=0 rmse {:.4e} m ({:.3} %) p95 {:.4e} max {:.4e}; ratio {:.3}",
        ev.examples.len(),
        ev.rig.rmse,
        100.0 * ev.rig.rmse / h,
        ev.rig.p95_error,
        ev.rig.max_error,
        l.rmse,
        100.0 * l.rmse / h,
        l.p95_error,
        l.max_error,
        ev.rig.rmse / l.rmse
    );
    assert!(ev.rig.rmse <= 0.5 * l.rmse, "rig {} vs LBS {}", ev.rig.rmse, l.rmse);
    assert!(ev.rig.rmse <= 0.01 * h, "rig {} vs height {h}", ev.rig.rmse);
}

#[test]
fn same_result_for_one_and_two_threads() {
    let truth = known_rig();
    let (ds, helper_t) = dataset_of(&truth, 5);
    let fit = exact_fit(&truth, &ds, &helper_t);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let (rig, _) = build_controllers(&ds, &fit, &ControllerConfig::default()).unwrap();
            let ev = evaluate(&rig, &ds, None).unwrap();
            (rig, ev.vertex_errors)
        })
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
}
