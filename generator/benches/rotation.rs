//! The polar rotation of one element's deformation gradient, as the solver calls it: `F = R S`
//! with a stretch `S` of up to 20 % and a warm start `guess` a small rotation away from `R`
//! (about 1e-3 rad, as between two iterates of one pose, and about 0.05 rad, as between two
//! poses of the grid). `rotation` (Newton on the rotation, falling back to Higham) against
//! `higham_rotation` alone, per call over 1,024 elements.
//!
//! `cargo bench -p generator --bench rotation`
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use generator::fem::element::{higham_rotation, rotation};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cases(away: f64) -> Vec<(Matrix3<f64>, Rotation3<f64>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut v = |s: f64| Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * s);
    (0..1024)
        .map(|_| {
            let r = Rotation3::from_scaled_axis(v(6.0));
            let e = Matrix3::from_diagonal(&v(0.4));
            let q = Rotation3::from_scaled_axis(v(1.0));
            let s = q.matrix() * (Matrix3::identity() + e) * q.matrix().transpose();
            let guess = r * Rotation3::from_scaled_axis(v(2.0 * away));
            (r.matrix() * s, guess)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    for (label, away) in [("1e-3 rad", 1e-3), ("0.05 rad", 0.05)] {
        let cs = cases(away);
        c.bench_function(&format!("rotation, guess {label} away (1,024 elements)"), |b| {
            b.iter(|| {
                for (f, g) in &cs {
                    black_box(rotation(black_box(f), *g));
                }
            })
        });
        c.bench_function(&format!("higham_rotation, guess {label} away (1,024 elements)"), |b| {
            b.iter(|| {
                for (f, g) in &cs {
                    black_box(higham_rotation(black_box(f), g));
                }
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
