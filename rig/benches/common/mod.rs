//! The benchmarks' shared rig.
use nalgebra::Isometry3;
use rig::{Channel, Controller, Dof, HelperBone, Mesh, PolyTerm, Rig, Skeleton, SparseWeights};

/// A 5-DOF leg (hip xyz, knee x, ankle x) with a 663-vertex tube, 4 helpers with dense
/// 2nd-degree controllers (11 terms: constant + theta + theta^2 over 5 DOFs) and 4 influences.
pub fn leg() -> Rig {
    let skeleton = Skeleton::chain(
        &[("hip", [0.0, 1.0, 0.0]), ("knee", [0.0, -0.45, 0.0]), ("ankle", [0.0, -0.45, 0.0])],
        vec![
            Dof { joint: 0, channel: Channel::RotateX, lower: -1.5, upper: 0.5 },
            Dof { joint: 0, channel: Channel::RotateY, lower: -0.5, upper: 0.5 },
            Dof { joint: 0, channel: Channel::RotateZ, lower: -0.5, upper: 0.5 },
            Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.3 },
            Dof { joint: 2, channel: Channel::RotateX, lower: -0.6, upper: 0.6 },
        ],
    );
    let Mesh { positions, triangles } = rig::testing::tube(51, 13, 0.08, 1.0, 0.95); // 663 vertices
    let n = positions.len();
    let (mut bones, mut weights) = (Vec::new(), Vec::new());
    for (i, p) in positions.iter().enumerate() {
        let t = (1.0 - p.y) / 0.95;
        let h = 3 + (i % 4) as u32;
        let (b0, b1, f) = if t < 0.5 { (0, 1, t * 2.0) } else { (1, 2, (t - 0.5) * 2.0) };
        bones.extend([b0, b1, h, (h - 3 + 1) % 4 + 3]);
        weights.extend([0.7 * (1.0 - f), 0.7 * f, 0.2, 0.1]);
    }
    let terms: Vec<PolyTerm> = std::iter::once(PolyTerm::Constant)
        .chain((0..5).map(|d| PolyTerm::Linear { d }))
        .chain((0..5).map(|d| PolyTerm::Square { d }))
        .collect();
    let controllers = (0..4)
        .map(|h| Controller {
            terms: terms.clone(),
            coefficients: (0..terms.len())
                .map(|t| {
                    let v = 0.01 * (1 + t + h) as f64;
                    [v, -v, 0.5 * v, 0.1 * v, 0.2 * v, -0.1 * v]
                })
                .collect(),
            log_scale: Vec::new(),
        })
        .collect();
    let helpers = (0..4)
        .map(|h| HelperBone {
            name: format!("helper{}", h + 1),
            parent: 1 + h % 2,
            rest: Isometry3::translation(0.08, 0.8 - 0.2 * h as f64, 0.0),
        })
        .collect();
    let rig = Rig {
        skeleton,
        bind: Mesh { positions, triangles },
        helpers,
        weights: SparseWeights { influences: 4, bones, weights },
        controllers,
        dynamics: Vec::new(),
    };
    rig.validate().expect("bench rig is valid");
    assert_eq!(n, 663);
    rig
}
