//! Runtime benchmarks: controller evaluation per helper bone (target <= 0.1 us) and the full
//! deformation of a 663-vertex leg per pose.
//!
//! `cargo bench -p rig --bench runtime`
mod common;

use common::leg;
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Vector3};
use rig::runtime::RigWorkspace;

fn bench(c: &mut Criterion) {
    let rig = leg();
    let mut ws = RigWorkspace::new(&rig);
    let pose = [0.3, -0.1, 0.2, 1.1, 0.25];
    let mut helpers = vec![Isometry3::identity(); rig.helpers.len()];
    let mut out = vec![Vector3::zeros(); rig.bind.vertex_count()];
    let per = rig.helpers.len() as f64;
    c.bench_function("controller channels, 1 helper (11 terms)", |b| {
        b.iter(|| black_box(rig.controllers[0].channels(black_box(&pose))))
    });
    let mut world = vec![Isometry3::identity(); rig.skeleton.joint_count()];
    rig.skeleton.world_transforms(&pose, &mut world).unwrap();
    let rest_local = ws.helper_rest_local()[0];
    let bind_inv = rig.helpers[0].rest.inverse();
    let wp = world[rig.helpers[0].parent];
    c.bench_function("controller evaluation, 1 helper: channels + exp map + S_h", |b| {
        b.iter(|| {
            let ch = rig.controllers[0].channels(black_box(&pose));
            black_box(wp * rig::runtime::helper_local(&rest_local, &ch) * bind_inv)
        })
    });
    c.bench_function(
        &format!("evaluate: FK + {} helpers (divide by {per})", rig.helpers.len()),
        |b| b.iter(|| rig.evaluate(black_box(&pose), &mut ws, &mut helpers).unwrap()),
    );
    c.bench_function("deform: 663-vertex leg, 4 helpers, 4 influences", |b| {
        b.iter(|| rig.deform(black_box(&pose), &mut ws, &mut out).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
