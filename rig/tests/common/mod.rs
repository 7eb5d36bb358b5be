//! Helpers shared by the format tests.
#![allow(dead_code)]
use nalgebra::UnitQuaternion;
use rig::{Channel, Dataset, Dof, ExampleStatus, Mesh, Provenance, Role, Skeleton};
use std::path::PathBuf;

/// `../shared/data` beside the repository, if present (prints a note when not).
pub fn shared_data() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("note: {} is absent; skipping the test on shared data", p.display());
        None
    }
}

/// A closed cylinder of radius 0.3 and height 2 along Y ([`rig::testing::capped_cylinder`]).
pub fn cylinder(rings: usize, segments: usize) -> Mesh {
    rig::testing::capped_cylinder(rings, segments, 0.3, 2.0)
}

/// A 2-joint skeleton (hip at the origin, knee at y = 1) with 3 DOFs.
pub fn two_joints() -> Skeleton {
    let mut s = Skeleton::chain(
        &[("hip", [0.0, 0.0, 0.0]), ("knee", [0.0, 1.0, 0.1])],
        vec![
            Dof { joint: 0, channel: Channel::RotateX, lower: -1.2, upper: 0.7 },
            Dof { joint: 0, channel: Channel::RotateZ, lower: -0.5, upper: 0.5 },
            Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.6179938779914944 },
        ],
    );
    s.joints[1].orient = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    s
}

/// A small dataset with awkward floats (thirds, -0, tiny and huge exponents).
pub fn small_dataset(examples: usize) -> Dataset {
    let mut bind = cylinder(5, 8);
    bind.positions[3].x = 1.0 / 3.0;
    bind.positions[4].z = -1e-310;
    let skeleton = two_joints();
    let d = skeleton.dof_count();
    let i = bind.vertex_count();
    let mut poses = Vec::new();
    for k in 0..examples {
        for dd in 0..d {
            let dof = &skeleton.dofs[dd];
            let t = ((k * 7 + dd * 3) as f64 * 0.61).sin() * 0.5 + 0.5;
            poses.push(dof.lower + t * (dof.upper - dof.lower));
        }
    }
    if examples > 0 {
        poses[0] = -0.0;
    }
    let mut offsets = Vec::new();
    for k in 0..examples {
        for v in 0..i {
            for c in 0..3 {
                offsets.push(
                    ((k * 131 + v * 17 + c * 5) as f32 * 0.731).sin() * 0.01 * (k as f32 + 1.0),
                );
            }
        }
    }
    let roles = (0..examples)
        .map(|k| match k % 5 {
            3 => Role::Validation,
            4 => Role::Test,
            _ => Role::Train,
        })
        .collect();
    let status = (0..examples)
        .map(|k| ExampleStatus {
            converged: k != 1,
            residual: 1e-7 * (k as f64 + 1.0) / 3.0,
            iterations: 3 + k as u32,
            inverted: (k == 1) as u32,
        })
        .collect();
    Dataset {
        bind,
        skeleton,
        poses,
        offsets,
        roles,
        status,
        provenance: Provenance {
            generator: serde_json::json!({"grid": [3, 2], "youngs_modulus": 1.0e5, "poisson": 0.45}),
            seed: 42,
            tool_version: rig::TOOL_VERSION.to_string(),
        },
        sequence: None,
    }
}
