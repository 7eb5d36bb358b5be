//! Per-axis scale against uniform scale, measured: fits `H` helpers to a dataset folder's
//! training examples with rigid and with similarity helpers, and prints for each fit the
//! training RMSE and what one more transform step of each family (rigid, similarity, affine:
//! [`fitter::transforms::family_gains`]) would give. Affine contains every per-axis scale, so
//! its figure bounds what a per-axis scale could add.
//! `cargo run --release -p fitter --example scale_families -- DATASET_DIR [H] [--keep-inverted]`
use fitter::config::HelperTransform;
use fitter::transforms::family_gains;
use fitter::{fit_helpers, select_examples, ExampleFilter, FitConfig, FitData};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = std::path::PathBuf::from(args.get(1).expect("DATASET_DIR"));
    let helpers: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(4);
    let filter = ExampleFilter {
        keep_inverted: args.iter().any(|a| a == "--keep-inverted"),
        ..ExampleFilter::default()
    };
    let ds = rig::io::dataset_dir::read_dataset(&dir).expect("a dataset folder");
    let sel = select_examples(&ds, rig::Role::Train, None, &filter);
    let data = FitData::with_examples(&ds, sel.examples.clone()).expect("fit data");
    let n = (data.example_count() * data.vertex_count()) as f64;
    let jn = data.joint_count();
    println!(
        "{} training examples, {} vertices, H = {helpers}",
        data.example_count(),
        data.vertex_count()
    );
    println!("family     | train RMSE mm | after one step: rigid | similarity | affine (mm)");
    for family in [HelperTransform::Rigid, HelperTransform::Similarity] {
        let cfg = FitConfig {
            helpers,
            helper_transform: family,
            examples: filter.clone(),
            ..FitConfig::default()
        };
        let fit = fit_helpers(&data, &cfg, &mut |_| {}).expect("fit");
        let t = fit.bone_matrices(&data);
        let bones = jn + helpers;
        let free: Vec<bool> = (0..bones).map(|j| j >= jn).collect();
        let g = family_gains(&data, &fit.rig.weights, &t, bones, &free);
        let mm = |sse: f64| (sse.max(0.0) / n).sqrt() * 1e3;
        println!(
            "{:10} | {:13.4} | {:21.4} | {:10.4} | {:.4}",
            format!("{family:?}").to_lowercase(),
            mm(g.sse),
            mm(g.sse - g.rigid),
            mm(g.sse - g.similarity),
            mm(g.sse - g.affine)
        );
    }
}
