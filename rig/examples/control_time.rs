//! Control time of a rig file: how long the helpers' controllers take per helper bone, the
//! "control" column of Mukai 2015's table (~5 us per bone there).
//!
//! `cargo run --release -p rig --example control_time -- RIG.json [POSES]`
//!
//! Times [`Rig::evaluate`](rig::model::Rig::evaluate) (forward kinematics of the whole skeleton, then every helper's
//! controller, exponential map and skinning transform) and the forward kinematics alone
//! ([`Skeleton::world_transforms`](rig::skeleton::Skeleton::world_transforms)) over `POSES` poses
//! (default 1,000) spread over the DOF limits by a golden-ratio sequence, each the best of 7
//! repeats of at least 0.2 s. Prints one JSON line: `helpers`, `poses`, `evaluate_ns` and
//! `fk_ns` per pose, and `control_ns_per_helper = (evaluate_ns - fk_ns) / helpers`. Reads only
//! the file it is given; writes nothing. A file that is not a rig, a rig without controllers or
//! a bad `POSES` is an error naming it, with exit status 2.
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use nalgebra::Isometry3;
use rig::runtime::RigWorkspace;

/// Nanoseconds per pose of `f` over `poses`: the best of `REPEATS` passes, each pass repeating
/// the sweep until it has run for at least `MIN_PASS` seconds.
fn best_ns_per_pose(poses: &[Vec<f64>], mut f: impl FnMut(&[f64])) -> f64 {
    const REPEATS: usize = 7;
    const MIN_PASS: f64 = 0.2;
    for p in poses {
        f(p);
    }
    let mut best = f64::INFINITY;
    for _ in 0..REPEATS {
        let start = Instant::now();
        let mut sweeps = 0usize;
        while start.elapsed().as_secs_f64() < MIN_PASS || sweeps == 0 {
            for p in poses {
                f(black_box(p));
            }
            sweeps += 1;
        }
        let ns = start.elapsed().as_secs_f64() * 1e9 / (sweeps * poses.len()) as f64;
        best = best.min(ns);
    }
    best
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: control_time RIG.json [POSES]";
    let Some(path) = args.first().map(PathBuf::from) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let count: usize = match args.get(1).map(|s| s.parse()) {
        None => 1000,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("control_time: POSES must be a positive whole number, got {:?}", args[1]);
            std::process::exit(2);
        }
    };
    let rig = match rig::io::rig_file::read_rig(&path) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("control_time: {}", rig::error_chain(&e));
            std::process::exit(2);
        }
    };
    let helpers = rig.helpers.len();
    if helpers == 0 || rig.controllers.len() != helpers {
        eprintln!(
            "control_time: {}: the rig has {helpers} helpers and {} controllers; nothing to time",
            path.display(),
            rig.controllers.len()
        );
        std::process::exit(2);
    }
    // Golden-ratio (Kronecker) sequence over the DOF boxes: deterministic and spread out.
    let dofs = &rig.skeleton.dofs;
    let poses: Vec<Vec<f64>> = (0..count)
        .map(|i| {
            dofs.iter()
                .enumerate()
                .map(|(d, dof)| {
                    let alpha = ((d + 1) as f64 * 0.618_033_988_749_895).fract();
                    let t = (0.5 + i as f64 * alpha).fract();
                    dof.lower + t * (dof.upper - dof.lower)
                })
                .collect()
        })
        .collect();
    let mut ws = RigWorkspace::new(&rig);
    let mut out = vec![Isometry3::identity(); helpers];
    let mut world = vec![Isometry3::identity(); rig.skeleton.joint_count()];
    let mut failed = None;
    let evaluate_ns = best_ns_per_pose(&poses, |p| {
        if let Err(e) = rig.evaluate(p, &mut ws, &mut out) {
            failed.get_or_insert(e);
        }
        black_box(&out);
    });
    let fk_ns = best_ns_per_pose(&poses, |p| {
        if let Err(e) = rig.skeleton.world_transforms(p, &mut world) {
            failed.get_or_insert(e);
        }
        black_box(&world);
    });
    if let Some(e) = failed {
        eprintln!("control_time: {}: {}", path.display(), rig::error_chain(&e));
        std::process::exit(2);
    }
    let per_helper = ((evaluate_ns - fk_ns) / helpers as f64).max(0.0);
    println!(
        "{{\"helpers\": {helpers}, \"poses\": {count}, \"evaluate_ns\": {evaluate_ns:.1}, \
         \"fk_ns\": {fk_ns:.1}, \"control_ns_per_helper\": {per_helper:.1}}}"
    );
}
