//! `helperbones fit` skips the training examples the generator marked not converged or with
//! inverted elements, says how many, records it in `report.json`, and fits them when told to
//! (`--keep-not-converged`, `--keep-inverted`). The pipeline does the same through
//! `[fitter.examples]` (tests/pipeline.rs covers the stage; this covers the command).
mod common;
use rig::{ExampleStatus, Role};
use serde_json::Value;
use std::path::Path;

/// A 40-example synthetic dataset (LBS of the leg chain with a bulge), all `Train`, with
/// examples 3, 9 and 17 not converged and 5, 11, 12, 20 and 31 with inverted elements (17
/// also has some: it counts as not converged).
fn write_dataset(dir: &Path) {
    let spec = fitter::synthetic::SyntheticSpec {
        bulge: 0.2,
        ..fitter::synthetic::SyntheticSpec::small()
    };
    let mut ds = fitter::synthetic::make::<f32>(&spec).into_dataset();
    assert_eq!(ds.example_count(), 40);
    assert!(ds.roles.iter().all(|&r| r == Role::Train));
    for k in [3, 9, 17] {
        ds.status[k] =
            ExampleStatus { converged: false, residual: 3e-3, iterations: 60, inverted: 0 };
    }
    ds.status[17].inverted = 2;
    for k in [5, 11, 12, 20, 31] {
        ds.status[k] =
            ExampleStatus { converged: true, residual: 1e-6, iterations: 6, inverted: 4 };
    }
    rig::io::dataset_dir::write_dataset(dir, &ds).expect("writes the dataset");
}

fn fit(dataset: &Path, out: &Path, extra: &[&str]) -> (Value, String) {
    let o = common::bin()
        .arg("fit")
        .arg(dataset)
        .args(["--helpers", "1", "--iterations", "3", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "fit failed: {stderr}");
    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let doc: Value = serde_json::from_slice(&std::fs::read(out.join("fit.json")).unwrap()).unwrap();
    let examples: Vec<u64> =
        doc["examples"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    assert_eq!(report["examples"].as_u64(), Some(examples.len() as u64), "{report}");
    let mut r = report;
    r["fitted"] = examples.into();
    (r, stderr)
}

#[test]
fn fit_skips_unconverged_and_inverted_examples_unless_told() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("dataset");
    write_dataset(&ds);

    let (r, stderr) = fit(&ds, &tmp.path().join("default"), &[]);
    let fitted: Vec<u64> =
        r["fitted"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    let skipped = [3u64, 5, 9, 11, 12, 17, 20, 31];
    assert_eq!(fitted, (0..40).filter(|k| !skipped.contains(k)).collect::<Vec<_>>());
    let s = &r["selection"];
    assert_eq!(s["considered"], 40, "{s}");
    assert_eq!(s["skipped_not_converged"], 3, "{s}");
    assert_eq!(s["skipped_inverted"], 5, "{s}");
    assert!(
        stderr.contains("32 of 40 training examples (skipped 3 not converged, skipped 5 with inverted elements)"),
        "{stderr}"
    );

    let (r, stderr) = fit(&ds, &tmp.path().join("inverted"), &["--keep-inverted"]);
    assert_eq!(r["examples"], 37, "{r}");
    assert_eq!(r["selection"]["kept_inverted"], 5, "{r}");
    assert_eq!(r["selection"]["skipped_not_converged"], 3, "{r}");
    assert!(stderr.contains("kept 5 with inverted elements"), "{stderr}");

    let (r, _) = fit(&ds, &tmp.path().join("all"), &["--keep-inverted", "--keep-not-converged"]);
    assert_eq!(r["examples"], 40, "{r}");
    assert_eq!(r["selection"]["kept_not_converged"], 3, "{r}");
    assert_eq!(r["selection"]["kept_inverted"], 5, "{r}");
}
