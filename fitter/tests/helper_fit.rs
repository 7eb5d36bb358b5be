//! The helper-bone fit on synthetic data with known answers.
use fitter::ssdr::dense_weights;
use fitter::synthetic::{make, SyntheticSpec};
use fitter::{fit_helpers, FitConfig, FitData, FitError, IterationReport};

fn quiet() -> impl FnMut(&IterationReport) {
    |_r: &IterationReport| {}
}

fn check_weights(w: &rig::SparseWeights, vertices: usize, bones: usize, k: usize) {
    assert_eq!(w.influences, k);
    assert_eq!(w.vertex_count(), vertices);
    for i in 0..vertices {
        let mut sum = 0.0;
        let mut nnz = 0;
        for (b, x) in w.vertex(i) {
            assert!(x >= 0.0, "vertex {i}: negative weight {x}");
            assert!((b as usize) < bones);
            sum += x;
            nnz += (x != 0.0) as usize;
        }
        assert!((sum - 1.0).abs() < 1e-12, "vertex {i}: weights sum to {sum}");
        assert!(nnz <= k, "vertex {i}: {nnz} non-zeros > {k}");
    }
}

#[test]
fn lbs_data_gives_back_its_weights_exactly() {
    let syn = make::<f64>(&SyntheticSpec::small());
    let data = syn.fit_data();
    let cfg = FitConfig { helpers: 0, ..FitConfig::default() };
    let fit = fit_helpers(&data, &cfg, &mut quiet()).unwrap();
    let got = dense_weights(&fit.rig.weights, 3);
    let want = dense_weights(&syn.weights, 3);
    let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "weights off by {worst}");
    let h = data.height();
    assert!(fit.report.rmse < 1e-9 * h, "rmse {} vs height {h}", fit.report.rmse);
    check_weights(&fit.rig.weights, data.vertex_count(), 3, 4);
}

#[test]
fn one_known_rigid_helper_is_recovered() {
    let spec = SyntheticSpec { helper: true, examples: 60, ..SyntheticSpec::small() };
    let syn = make::<f64>(&spec);
    let data = syn.fit_data();
    let cfg = FitConfig { helpers: 1, ..FitConfig::default() };
    let fit = fit_helpers(&data, &cfg, &mut quiet()).unwrap();
    let h = data.height();
    assert!(
        fit.report.rmse < 1e-6 * h,
        "rmse {} vs height {h} (first {})",
        fit.report.rmse,
        fit.report.history[0].rmse
    );
    assert_eq!(fit.rig.helpers.len(), 1);
    assert_eq!(fit.helper_transforms.len(), data.example_count());
    fit.rig.validate().unwrap();
}

#[test]
fn weights_are_simplex_and_sparse_and_rmse_never_rises() {
    let spec = SyntheticSpec { helper: true, bulge: 0.3, examples: 80, ..SyntheticSpec::small() };
    let syn = make::<f32>(&spec);
    let ds = syn.into_dataset();
    let data = FitData::from_dataset(&ds).unwrap();
    for k in [1, 2, 4] {
        let mut cfg =
            FitConfig { helpers: 3, iterations: 15, tolerance: 0.0, ..FitConfig::default() };
        cfg.weights.influences = k;
        let mut seen = Vec::new();
        let fit = fit_helpers(&data, &cfg, &mut |r: &IterationReport| seen.push(r.rmse)).unwrap();
        check_weights(&fit.rig.weights, data.vertex_count(), 6, k);
        assert_eq!(seen.len(), fit.report.history.len());
        for w in seen.windows(2) {
            assert!(w[1] <= w[0], "K={k}: rmse rose from {} to {}", w[0], w[1]);
        }
        assert!(seen.last().unwrap() < &seen[0], "K={k}: helpers did not help");
        fit.rig.validate().unwrap();
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    let syn = make::<f32>(&SyntheticSpec { examples: 5, ..SyntheticSpec::small() });
    let mut ds = syn.clone().into_dataset();
    // fewer than 2 training examples
    ds.roles = vec![rig::Role::Test; 5];
    ds.roles[0] = rig::Role::Train;
    let data = FitData::from_dataset(&ds).unwrap();
    assert!(matches!(
        fit_helpers(&data, &FitConfig::default(), &mut quiet()),
        Err(FitError::TooFewExamples { found: 1, .. })
    ));
    let ds = syn.clone().into_dataset();
    let data = FitData::from_dataset(&ds).unwrap();
    // K = 0
    let mut cfg = FitConfig::default();
    cfg.weights.influences = 0;
    assert!(matches!(fit_helpers(&data, &cfg, &mut quiet()), Err(FitError::ZeroInfluences(0))));
    // H > I
    let cfg = FitConfig { helpers: data.vertex_count() + 1, ..FitConfig::default() };
    assert!(matches!(fit_helpers(&data, &cfg, &mut quiet()), Err(FitError::TooManyHelpers { .. })));
    // NaN positions
    let mut ds = syn.clone().into_dataset();
    ds.offsets[3 * 17 + 1] = f32::NAN;
    let e = FitData::from_dataset(&ds).unwrap_err();
    assert_eq!(e, FitError::NonFinite { example: 0, vertex: 17 });
    assert!(e.to_string().contains("vertex 17"));
    // a skeleton with no DOF
    let mut ds = syn.into_dataset();
    ds.skeleton.dofs.clear();
    ds.poses.clear();
    assert_eq!(FitData::from_dataset(&ds).unwrap_err(), FitError::NoDof);
}

#[test]
fn result_is_bit_identical_for_1_and_2_threads() {
    let spec = SyntheticSpec {
        helper: true,
        bulge: 0.3,
        examples: 300,
        rings: 20,
        segments: 12,
        ..SyntheticSpec::small()
    };
    let syn = make::<f32>(&spec);
    let data = syn.fit_data();
    let cfg = FitConfig { helpers: 2, iterations: 5, ..FitConfig::default() };
    let run = |n: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        pool.install(|| fit_helpers(&data, &cfg, &mut quiet()).unwrap())
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.rig, b.rig);
    assert_eq!(a.helper_transforms, b.helper_transforms);
    assert_eq!(a.report.rmse.to_bits(), b.report.rmse.to_bits());
    let ha: Vec<u64> = a.report.history.iter().map(|r| r.rmse.to_bits()).collect();
    let hb: Vec<u64> = b.report.history.iter().map(|r| r.rmse.to_bits()).collect();
    assert_eq!(ha, hb);
}

/// `report.stages` says how each stage stopped: with a cap of 1 iteration on a helper that
/// takes several to fit, the last stage is capped (and the warning names the key); with a
/// generous cap the same fit stops by tolerance and no warning is made.
#[test]
fn a_fit_stopped_by_its_cap_says_so() {
    let spec = SyntheticSpec { helper: true, examples: 60, ..SyntheticSpec::small() };
    let syn = make::<f64>(&spec);
    let data = syn.fit_data();
    let capped = FitConfig { helpers: 1, iterations: 1, tolerance: 1e-9, ..FitConfig::default() };
    let fit = fit_helpers(&data, &capped, &mut quiet()).unwrap();
    assert_eq!(fit.report.stages.len(), 1);
    let s = &fit.report.stages[0];
    assert_eq!((s.helpers, s.iterations, s.cap), (1, 1, 1));
    assert_eq!(s.stopped_by, fitter::StopReason::Cap);
    assert!(s.capped && s.last_improvement.unwrap() > 1e-9, "{s:?}");
    let w = fit.report.capped_warning("[fitter] iterations").expect("a warning");
    assert!(w.contains("cap of 1 iterations") && w.contains("[fitter] iterations"), "{w}");
    // Written to report.json and read back; a report without `stages` still reads.
    let json = serde_json::to_value(&fit.report).unwrap();
    assert_eq!(json["stages"][0]["stopped_by"], "cap");
    assert_eq!(json["stages"][0]["capped"], true);
    let mut old = json.clone();
    old.as_object_mut().unwrap().remove("stages");
    let back: fitter::FitReport = serde_json::from_value(old).unwrap();
    assert!(back.stages.is_empty());

    let free = FitConfig { helpers: 1, iterations: 400, ..FitConfig::default() };
    let fit = fit_helpers(&data, &free, &mut quiet()).unwrap();
    let s = fit.report.stages.last().unwrap();
    assert!(!s.capped && s.iterations < 400, "{s:?}");
    assert_ne!(s.stopped_by, fitter::StopReason::Cap);
    assert!(fit.report.capped_warning("k").is_none());
    // Every stage's iterations are the history's "update" entries of that helper count.
    let updates = fit.report.history.iter().filter(|r| r.stage == "update").count();
    assert_eq!(updates, fit.report.stages.iter().map(|s| s.iterations).sum::<usize>());
}

/// A helper that scales with the knee (`s = exp(0.15 theta_knee)`, up to 1.35): the similarity
/// fit recovers it exactly (error, scales, transforms) and its controller's log-scale channel
/// is the known linear polynomial; the rigid fit of the same data cannot reproduce it.
#[test]
fn known_scaling_helper_is_recovered_by_the_similarity_fit_only() {
    use fitter::config::HelperTransform;
    use nalgebra::Point3;
    let spec =
        SyntheticSpec { helper: true, helper_scale: 0.15, examples: 60, ..SyntheticSpec::small() };
    let syn = make::<f64>(&spec);
    assert_eq!(syn.helper_scales.len(), 60);
    assert!(syn.helper_scales.iter().any(|&s| s > 1.2), "the data scales");
    let data = syn.fit_data();
    let h = data.height();
    let sim = FitConfig {
        helpers: 1,
        helper_transform: HelperTransform::Similarity,
        ..FitConfig::default()
    };
    let fit = fit_helpers(&data, &sim, &mut quiet()).unwrap();
    assert!(fit.report.rmse < 1e-6 * h, "similarity rmse {} vs height {h}", fit.report.rmse);
    assert_eq!(fit.helper_scales.len(), data.example_count());
    let (_, truth) = syn.helper.as_ref().unwrap();
    // the helper's own vertices (true weight of bone 3, the helper)
    let support: Vec<usize> = (0..data.vertex_count())
        .filter(|&i| syn.weights.vertex(i).any(|(b, w)| b == 3 && w > 0.0))
        .collect();
    assert!(support.len() >= 4);
    let mut worst_s = 0.0f64;
    let mut worst_p = 0.0f64;
    for k in 0..data.example_count() {
        worst_s = worst_s.max((fit.helper_scales[k] - syn.helper_scales[k]).abs());
        // the whole similarity, on the helper's vertices
        for u in support.iter().map(|&i| data.bind.positions[i]) {
            let got = fit.helper_transforms[k] * Point3::from(u * fit.helper_scales[k]);
            let want = truth[k] * Point3::from(u * syn.helper_scales[k]);
            worst_p = worst_p.max((got - want).norm());
        }
    }
    assert!(worst_s < 1e-6, "scales off by {worst_s}");
    assert!(worst_p < 1e-6 * h, "transforms off by {worst_p}");
    let summary = fit.report.similarity.as_ref().expect("report.json's similarity summary");
    assert!(summary.max > 1.2 && summary.min >= 1.0 - 1e-9, "{summary:?}");
    assert_eq!(summary.at_bound, 0);

    let rigid = fit_helpers(&data, &FitConfig { helpers: 1, ..FitConfig::default() }, &mut quiet())
        .unwrap();
    assert!(rigid.helper_scales.is_empty() && rigid.report.similarity.is_none());
    assert!(
        rigid.report.rmse > 100.0 * fit.report.rmse && rigid.report.rmse > 1e-5 * h,
        "rigid rmse {} vs similarity {}",
        rigid.report.rmse,
        fit.report.rmse
    );

    // The controller's seventh channel: ls = 0.15 theta_knee (DOF 3), nothing else.
    let cfg = fitter::controller::ControllerConfig::default();
    let (rig, report) =
        fitter::controller::build_controllers_with(&data, None, &syn.poses, &fit, &cfg).unwrap();
    let c = &rig.controllers[0];
    assert!(c.scales());
    for (t, &x) in c.terms.iter().zip(&c.log_scale) {
        let want = if *t == (rig::PolyTerm::Linear { d: 3 }) { 0.15 } else { 0.0 };
        assert!((x - want).abs() < 1e-6, "log-scale coefficient of {t:?}: {x}");
    }
    assert!(c.terms.contains(&rig::PolyTerm::Linear { d: 3 }));
    let ls = report.helpers[0].log_scale.as_ref().expect("the log-scale channel's report");
    assert!(ls.channel_rmse < 1e-6, "{ls:?}");
    assert!(
        report.train_rmse < rigid.report.rmse,
        "{} vs {}",
        report.train_rmse,
        rigid.report.rmse
    );
}

/// A weight refit to fewer influences than the previous skin (the CesiumMan report: a fit with
/// `K = 8` refitted by the controller with `K = 4` gave "vertex 44: weights sum to 0.998"): the
/// previous support, offered to every vertex's solve, must not bring more than `K` bones in,
/// and the stored weights sum to 1.
#[test]
fn a_refit_to_fewer_influences_than_the_previous_skin_stays_a_partition_of_unity() {
    let syn = make::<f64>(&SyntheticSpec::small());
    let data = syn.fit_data();
    let iv = data.vertex_count();
    // Every vertex on all three bones: more influences than the refit keeps.
    let previous = rig::SparseWeights {
        influences: 3,
        bones: (0..iv).flat_map(|_| [0u32, 1, 2]).collect(),
        weights: vec![1.0 / 3.0; iv * 3],
    };
    for k in [1, 2] {
        let cfg = fitter::WeightConfig { influences: k, ..fitter::WeightConfig::default() };
        let sol =
            fitter::weights::solve_weights(&data, &data.primary, 3, &cfg, Some(&previous)).unwrap();
        check_weights(&sol.weights, iv, 3, k);
    }
}

/// `insertion_choice = "validation"`: every candidate is scored on the validation examples
/// with quick controllers, the lowest is kept, the report lists them all, and the fit is
/// deterministic; without validation examples the choice is refused, naming its key.
#[test]
fn insertion_chosen_on_validation_keeps_the_candidate_of_lowest_validation_error() {
    let spec = SyntheticSpec { examples: 60, bulge: 0.25, ..SyntheticSpec::small() };
    let syn = make::<f64>(&spec);
    let (train_ex, val_ex): (Vec<usize>, Vec<usize>) = (0..60).partition(|k| k % 4 != 0);
    let fd = |ex: Vec<usize>| {
        FitData::new(&syn.bind, &syn.skeleton, &syn.poses, &syn.offsets, ex).unwrap()
    };
    let (train, val) = (fd(train_ex), fd(val_ex));
    let v = fitter::ValidationSet { data: &val, poses: &syn.poses };
    let cfg = FitConfig {
        helpers: 2,
        insertion_candidates: 3,
        insertion_choice: fitter::InsertionChoice::Validation,
        ..FitConfig::default()
    };
    let (fit, _) =
        fitter::fit_helpers_validated(&train, Some(v), &cfg, None, &mut quiet()).unwrap();
    assert_eq!(fit.report.stages.len(), 2);
    for st in &fit.report.stages {
        assert_eq!(st.candidates.len(), 3, "{st:?}");
        let kept: Vec<_> = st.candidates.iter().filter(|c| c.kept).collect();
        assert_eq!(kept.len(), 1);
        let best = st
            .candidates
            .iter()
            .map(|c| c.validation_rmse.expect("scored on validation"))
            .fold(f64::INFINITY, f64::min);
        assert_eq!(kept[0].validation_rmse, Some(best));
        assert!(best.is_finite() && best > 0.0);
    }
    // The helpers sit where the kept candidates were seeded.
    let (again, _) =
        fitter::fit_helpers_validated(&train, Some(v), &cfg, None, &mut quiet()).unwrap();
    assert_eq!(again.rig, fit.rig, "deterministic");
    // By training error: no validation scores, and the kept one has the lowest training RMSE.
    let by_train = FitConfig { insertion_choice: fitter::InsertionChoice::Train, ..cfg.clone() };
    let (t, _) =
        fitter::fit_helpers_validated(&train, Some(v), &by_train, None, &mut quiet()).unwrap();
    for st in &t.report.stages {
        assert!(st.candidates.iter().all(|c| c.validation_rmse.is_none()));
        let best = st.candidates.iter().map(|c| c.train_rmse).fold(f64::INFINITY, f64::min);
        assert_eq!(st.candidates.iter().find(|c| c.kept).unwrap().train_rmse, best);
    }
    // No validation examples.
    let e = fitter::fit_helpers_validated(&train, None, &cfg, None, &mut quiet()).unwrap_err();
    assert!(e.to_string().contains("fitter.insertion_choice"), "{e}");
}
