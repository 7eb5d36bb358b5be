//! `helperbones fit --keep-skin FILE` (issue #17 item 4) on a glTF-sourced dataset: Blender's
//! skinned arm (data/blender-arm) assembled by `helperbones dataset`, whose cache is the
//! artist's skin itself (LBS to 1e-5 of the height), so the answer is known: the primaries'
//! weights in the fit are the glTF's bit for bit where no helper weights a vertex and exactly
//! `(1 - s) a_ij` where one does, the training error is the artist's skin's or below, and the
//! controller stage keeps them (no weight refit). Bad inputs (a glTF without skin weights,
//! joints that are not the dataset's, another mesh, a missing file) are one-line errors naming
//! the file, and leave no output.
mod common;
use std::path::{Path, PathBuf};
use std::process::Output;

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/blender-arm")
}

fn arm_dataset(out: &Path) {
    let glb = data().join("arm.glb");
    let mut cmd = common::bin();
    cmd.args(["dataset", "--quiet", "--bind"]).arg(&glb).arg("--poses").arg(&glb);
    cmd.arg("--shapes").arg(data().join("arm.pc2")).arg("--out").arg(out);
    common::succeeded(cmd.output().unwrap(), &["dataset"]);
}

fn fit(ds: &Path, skin: &Path, out: &Path, helpers: &str) -> Output {
    fit_with(ds, skin, out, helpers, &[])
}

fn fit_with(ds: &Path, skin: &Path, out: &Path, helpers: &str, extra: &[&str]) -> Output {
    let mut cmd = common::bin();
    cmd.arg("fit").args(extra).arg(ds).arg("--keep-skin").arg(skin).args(["--helpers", helpers]);
    cmd.args(["--influences", "4", "--out"]).arg(out).output().unwrap()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

/// One line on stderr naming `file` and containing `expect`; exit 2; no `out`.
fn fails(o: Output, out: &Path, file: &str, expect: &str) {
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.contains(file) && err.contains(expect), "{err:?} lacks {file:?} / {expect:?}");
    assert!(!out.exists(), "{} left behind", out.display());
}

/// Every vertex: with `s` the helpers' weights summed in increasing bone order, each primary's
/// weight is the artist's bit for bit when `s = 0`, else exactly `(1 - s) a_ij`. Returns the
/// vertices some helper weights.
fn check_kept(w: &rig::SparseWeights, artist: &rig::SparseWeights, jn: usize) -> usize {
    let mut touched = 0;
    for i in 0..w.vertex_count() {
        let mut helpers: Vec<(u32, f64)> =
            w.vertex(i).filter(|&(j, x)| j as usize >= jn && x > 0.0).collect();
        helpers.sort_by_key(|x| x.0);
        let mut s = 0.0;
        for &(_, x) in &helpers {
            s += x;
        }
        touched += (s > 0.0) as usize;
        let scale = (1.0f64 - s).max(0.0);
        let mut got: Vec<(u32, u64)> = w
            .vertex(i)
            .filter(|&(j, x)| (j as usize) < jn && x > 0.0)
            .map(|(j, x)| (j, x.to_bits()))
            .collect();
        let mut want: Vec<(u32, u64)> = artist
            .vertex(i)
            .filter(|&(_, a)| a > 0.0 && scale * a > 0.0)
            .map(|(j, a)| (j, if s == 0.0 { a } else { scale * a }.to_bits()))
            .collect();
        got.sort();
        want.sort();
        if got.is_empty() && s >= 1.0 - 1e-12 {
            continue; // the helpers take the whole weight: no primary kept
        }
        assert_eq!(got, want, "vertex {i}: the primaries' weights are not the artist's x {scale}");
    }
    touched
}

#[test]
fn keep_skin_on_blenders_arm_keeps_the_artists_weights_through_fit_and_controller() {
    let t = tempfile::tempdir().unwrap();
    let ds = t.path().join("ds");
    arm_dataset(&ds);
    let glb = data().join("arm.glb");
    let artist = rig::io::gltf::read_skinned(&glb).unwrap().weights.unwrap();
    let out = t.path().join("fit");
    let o = fit(&ds, &glb, &out, "2");
    let o = common::succeeded(o, &["fit", "--keep-skin"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("kept the artist's skin of") && err.contains("arm.glb"), "{err}");
    let report = json(&out.join("report.json"));
    let k = &report["keep_skin"];
    assert_eq!(k["file"].as_str(), Some(glb.to_str().unwrap()), "{k}");
    assert_eq!(k["vertex_mapping"], "order", "{k}");
    assert_eq!(k["vertices"], 336);
    assert_eq!(k["influences"], 4);
    assert_eq!(k["vertices_without_room"], 0, "Blender's arm uses at most two bones: {k}");
    let height = report["height"].as_f64().unwrap();
    let artist_rmse = k["artist_rmse"].as_f64().unwrap();
    assert!(artist_rmse < 1e-5 * height, "the cache is the artist's skin: {artist_rmse}");
    assert!(k["artist_rmse_test"].as_f64().unwrap() < 1e-5 * height, "{k}");
    let rmse = report["rmse"].as_f64().unwrap();
    assert!(rmse <= artist_rmse * (1.0 + 1e-9), "helpers raised the error: {rmse} > {artist_rmse}");
    let rig = rig::io::rig_file::read_rig(&out.join("rig.json")).unwrap();
    assert_eq!(rig.helpers.len(), 2);
    let touched = check_kept(&rig.weights, &artist, 3);
    assert_eq!(k["vertices_touched"].as_u64(), Some(touched as u64), "{k}");
    // The controller keeps the fit's weights (no refit), so eval scores the artist's skin.
    let ctl = t.path().join("ctl");
    let mut cmd = common::bin();
    cmd.arg("controller").arg(&ds).arg("--fit").arg(&out).arg("--out").arg(&ctl);
    let o = common::succeeded(cmd.output().unwrap(), &["controller"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("no weight refit"));
    let final_rig = rig::io::rig_file::read_rig(&ctl.join("rig.json")).unwrap();
    assert_eq!(final_rig.weights, rig.weights);
    // No helper: the artist's skin exactly.
    let zero = t.path().join("zero");
    common::succeeded(fit(&ds, &glb, &zero, "0"), &["fit", "--keep-skin", "--helpers", "0"]);
    let rig0 = rig::io::rig_file::read_rig(&zero.join("rig.json")).unwrap();
    assert_eq!(check_kept(&rig0.weights, &artist, 3), 0);
}

fn quiet(ds: &Path, skin: &Path, out: &Path, helpers: &str) -> Output {
    fit_with(ds, skin, out, helpers, &["--quiet"])
}

#[test]
fn keep_skin_refuses_a_gltf_without_weights_other_joints_another_mesh_naming_the_file() {
    let t = tempfile::tempdir().unwrap();
    let ds_dir = t.path().join("ds");
    arm_dataset(&ds_dir);
    let ds = rig::io::dataset_dir::read_dataset(&ds_dir).unwrap();
    let artist = rig::io::gltf::read_skinned(&data().join("arm.glb")).unwrap().weights.unwrap();
    let out = t.path().join("fit");
    // The dataset's own bind.glb carries no weights.
    let bind = ds_dir.join("bind.glb");
    fails(quiet(&ds_dir, &bind, &out, "1"), &out, "bind.glb", "no skin weights");
    // Joints renamed.
    let mut renamed = ds.skeleton.clone();
    renamed.joints[1].name = "forearm".into();
    let p = t.path().join("renamed.glb");
    rig::io::gltf::write_bind_glb_with(&p, &ds.bind, &renamed, Some(&artist), None).unwrap();
    fails(quiet(&ds_dir, &p, &out, "1"), &out, "renamed.glb", "\"forearm\"");
    // Another mesh: the last ring of 16 vertices dropped.
    let mut mesh = ds.bind.clone();
    let n = mesh.vertex_count() - 16;
    mesh.positions.truncate(n);
    mesh.triangles.retain(|t| t.iter().all(|&v| (v as usize) < n));
    let short = rig::SparseWeights {
        influences: artist.influences,
        bones: artist.bones[..n * artist.influences].to_vec(),
        weights: artist.weights[..n * artist.influences].to_vec(),
    };
    let p = t.path().join("short.glb");
    rig::io::gltf::write_bind_glb_with(&p, &mesh, &ds.skeleton, Some(&short), None).unwrap();
    fails(quiet(&ds_dir, &p, &out, "1"), &out, "short.glb", "not the dataset's bind mesh");
    // A missing file.
    let p = t.path().join("missing.glb");
    fails(quiet(&ds_dir, &p, &out, "1"), &out, "missing.glb", "keep-skin");
}
