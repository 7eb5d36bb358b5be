//! Fits helper bones to a synthetic dataset of a named size and prints one row.
//! `cargo run --release -p fitter --example fit_synthetic -- dragonleg|miranda|small [HELPERS] [THREADS] [--examples N] [--write DIR]`
//! (`--examples N` overrides the size's example count, for quick profiles).
//! With `--write DIR` the dataset is written as a dataset directory (for `helperbones fit`)
//! instead of fitted.
use fitter::synthetic::{make, SyntheticSpec};
use fitter::{fit_helpers, FitConfig, FitData, IterationReport};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map(String::as_str).unwrap_or("dragonleg");
    let helpers: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(4);
    let threads: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(2);
    let mut spec = match name {
        "dragonleg" => SyntheticSpec::dragon_leg(),
        "miranda" => SyntheticSpec::miranda(),
        "small" => SyntheticSpec { bulge: 0.25, ..SyntheticSpec::small() },
        other => {
            eprintln!("unknown size {other:?}: dragonleg, miranda or small");
            std::process::exit(2);
        }
    };
    if let Some(p) = args.iter().position(|a| a == "--examples") {
        spec.examples = args.get(p + 1).and_then(|s| s.parse().ok()).expect("--examples N");
    }
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    pool.install(|| {
        let t0 = Instant::now();
        let ds = make::<f32>(&spec).into_dataset();
        let gen = t0.elapsed().as_secs_f64();
        if let Some(p) = args.iter().position(|a| a == "--write") {
            let dir = std::path::PathBuf::from(args.get(p + 1).expect("--write DIR"));
            std::fs::create_dir_all(&dir).expect("create dir");
            rig::io::dataset_dir::write_dataset(&dir, &ds).expect("write dataset");
            println!("wrote {}", dir.display());
            return;
        }
        let data = FitData::from_dataset(&ds).expect("valid synthetic data");
        let cfg = FitConfig { helpers, ..FitConfig::default() };
        let t1 = Instant::now();
        let fit = fit_helpers(&data, &cfg, &mut |r: &IterationReport| {
            eprintln!("  iteration {:>3} {:<7} helpers {} rmse {:.4e} {:.2} s", r.iteration, r.stage, r.helpers, r.rmse, r.seconds)
        })
        .expect("fit");
        let secs = t1.elapsed().as_secs_f64();
        let r = &fit.report;
        println!(
            "{name}: vertices {} examples {} dofs {} helpers {} K {} | rmse {:.4e} ({:.3e} of height {:.2}, primaries only {:.4e}) | iterations {} | fit {:.2} s (data generation {:.2} s, not counted)",
            r.vertices, r.examples, ds.dof_count(), r.helpers, r.influences, r.rmse, r.rmse / r.height, r.height, r.history[0].rmse, r.iterations, secs, gen
        );
        println!("  phases: {}", r.phases);
    });
}
