//! The dynamic runtime (`Rig::step`, Mukai & Kuriyama 2016): per frame, FK, the static
//! controllers and one state-space model per helper (rank 8, m = 10 inputs: the 5 DOFs and
//! their velocities, p = 6 outputs: the helper's channels), beside `Rig::evaluate` (static
//! only) on the same rig. Divide by 4 for the time per helper (target <= 0.2 us per helper).
//!
//! `cargo bench -p rig --bench dynamic`
mod common;

use common::leg;
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::Isometry3;
use rig::runtime::RigWorkspace;
use rig::{ChannelRef, DynamicController, DynamicInput, DynamicState, Rig};

/// One rank-8 model per helper on its six channels, driven by `[theta, dtheta/dt]`.
fn with_dynamics(mut rig: Rig) -> Rig {
    let (n, m, p) = (8, 10, 6);
    let mut s = 1u64;
    let mut r = move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    rig.dynamics = (0..rig.helpers.len() as u32)
        .map(|h| DynamicController {
            dt: 1.0 / 30.0,
            input: DynamicInput::PoseVelocity,
            outputs: (0..6).map(|channel| ChannelRef { helper: h, channel }).collect(),
            states: n,
            // Row sums below 0.8: spectral radius below 1.
            a: (0..n * n).map(|_| 0.1 * r()).collect(),
            b: (0..n * m).map(|_| 0.01 * r()).collect(),
            c: (0..p * n).map(|_| 0.01 * r()).collect(),
            d: (0..p * m).map(|_| 0.001 * r()).collect(),
        })
        .collect();
    rig.validate().expect("bench rig with dynamics is valid");
    rig
}

fn bench(c: &mut Criterion) {
    let rig = with_dynamics(leg());
    let mut ws = RigWorkspace::new(&rig);
    let mut state = DynamicState::new(&rig);
    let mut helpers = vec![Isometry3::identity(); rig.helpers.len()];
    let poses: Vec<[f64; 5]> = (0..64)
        .map(|t| {
            let t = t as f64 * 0.1;
            [0.3 * t.sin(), -0.1 * t.cos(), 0.2 * t.sin(), 1.1 + 0.5 * t.sin(), 0.25 * t.cos()]
        })
        .collect();
    let mut g = c.benchmark_group("dynamic");
    g.warm_up_time(std::time::Duration::from_secs(1));
    g.measurement_time(std::time::Duration::from_secs(3));
    let mut t = 0;
    g.bench_function("evaluate: FK + 4 helpers, static only (divide by 4)", |b| {
        b.iter(|| {
            t = (t + 1) % poses.len();
            rig.evaluate(black_box(&poses[t]), &mut ws, &mut helpers).unwrap()
        })
    });
    g.bench_function("step: FK + 4 helpers, static + rank-8 dynamic (divide by 4)", |b| {
        b.iter(|| {
            t = (t + 1) % poses.len();
            rig.step(black_box(&poses[t]), 1.0 / 30.0, &mut state, &mut ws, &mut helpers).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
