//! Criterion benches of the fitter kernels on synthetic data (small sizes, to compare changes;
//! the scale rows are in scripts/bench-fit.sh).
use criterion::{criterion_group, criterion_main, Criterion};
use fitter::synthetic::{make, SyntheticSpec};
use fitter::weights::solve_weights;
use fitter::{decompose, fit_helpers, DecomposeConfig, FitConfig, FitData, IterationReport};

fn benches(c: &mut Criterion) {
    let spec = SyntheticSpec {
        helper: true,
        bulge: 0.25,
        examples: 500,
        rings: 39,
        segments: 17,
        ..SyntheticSpec::small()
    };
    let ds = make::<f32>(&spec).into_dataset();
    let data = FitData::from_dataset(&ds).unwrap();
    let mut g = c.benchmark_group("fit");
    g.sample_size(10);
    g.bench_function("solve_weights 663 vertices x 500 examples, 3 bones", |b| {
        b.iter(|| solve_weights(&data, &data.primary, 3, &Default::default(), None).unwrap())
    });
    g.bench_function("fit_helpers 663 x 500, 2 helpers", |b| {
        let cfg = FitConfig { helpers: 2, iterations: 5, ..FitConfig::default() };
        b.iter(|| fit_helpers(&data, &cfg, &mut |_: &IterationReport| {}).unwrap())
    });
    let dir =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/dembones-bone");
    if let Ok(seq) = rig::io::sequence::read_sequence(&dir) {
        let sdata = FitData::from_sequence(&seq).unwrap();
        g.bench_function("decompose dembones-bone, 10 bones, 10 iterations", |b| {
            let cfg = DecomposeConfig { bones: 10, iterations: 10, ..DecomposeConfig::default() };
            b.iter(|| decompose(&sdata, &cfg, &mut |_: &IterationReport| {}).unwrap())
        });
    } else {
        eprintln!("note: {} absent, skipping the decomposition bench", dir.display());
    }
    g.finish();
}

criterion_group!(fit, benches);
criterion_main!(fit);
