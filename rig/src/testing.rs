//! Test fixtures shared by the crates' tests and benchmarks (cargo feature `testing`; enable
//! it in `[dev-dependencies]`: `rig = { workspace = true, features = ["testing"] }`).
//!
//! - [`leg`]: the hip -> knee -> ankle chain of height 2 with three DOFs.
//! - [`capped_cylinder`]: a closed cylinder along Y (side rings plus two cap centres).
//! - [`tube`]: an open tube along -Y (the runtime benchmark's and the controller tests' limb).
//! - [`fd_gradient_check`], [`fd_jacobian_check`]: central finite differences against an
//!   analytic gradient or Jacobian (the FEM tests' forces = -grad energy and
//!   stiffness = -grad forces).
use crate::mesh::Mesh;
use crate::skeleton::{Channel, Dof, Skeleton};
use nalgebra::{UnitQuaternion, Vector3};

/// hip (root, at y = 2) -> knee (y = 1, with a joint orient of 0.2 rad about Y) -> ankle
/// (y = 0); DOFs hip.rotateX in [-1.2, 0.6], hip.rotateZ in [-0.4, 0.4], knee.rotateX in
/// [0, 2].
pub fn leg() -> Skeleton {
    let mut s = Skeleton::chain(
        &[("hip", [0.0, 2.0, 0.0]), ("knee", [0.0, -1.0, 0.0]), ("ankle", [0.0, -1.0, 0.0])],
        vec![
            Dof { joint: 0, channel: Channel::RotateX, lower: -1.2, upper: 0.6 },
            Dof { joint: 0, channel: Channel::RotateZ, lower: -0.4, upper: 0.4 },
            Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.0 },
        ],
    );
    s.joints[1].orient = UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0);
    s
}

/// A closed cylinder of `radius` from y = 0 to y = `height`: `rings` x `segments` side vertices
/// (ring `r` at `y = height r / (rings - 1)`, vertex `s` at angle `2 pi s / segments` from +X
/// towards +Z), then the bottom and the top cap centres; triangles counter-clockwise seen
/// from outside. `rings >= 2`, `segments >= 3`.
pub fn capped_cylinder(rings: usize, segments: usize, radius: f64, height: f64) -> Mesh {
    let mut positions = Vec::new();
    for r in 0..rings {
        let y = height * r as f64 / (rings - 1) as f64;
        for s in 0..segments {
            let a = std::f64::consts::TAU * s as f64 / segments as f64;
            positions.push(Vector3::new(radius * a.cos(), y, radius * a.sin()));
        }
    }
    let bottom = positions.len() as u32;
    positions.push(Vector3::new(0.0, 0.0, 0.0));
    let top = positions.len() as u32;
    positions.push(Vector3::new(0.0, height, 0.0));
    let mut triangles = Vec::new();
    let id = |r: usize, s: usize| (r * segments + s % segments) as u32;
    for r in 0..rings - 1 {
        for s in 0..segments {
            let (a, b, c, d) = (id(r, s), id(r, s + 1), id(r + 1, s), id(r + 1, s + 1));
            triangles.push([a, c, b]);
            triangles.push([b, c, d]);
        }
    }
    for s in 0..segments {
        triangles.push([bottom, id(0, s), id(0, s + 1)]);
        triangles.push([top, id(rings - 1, s + 1), id(rings - 1, s)]);
    }
    Mesh { positions, triangles }
}

/// An open tube of `radius` along -Y, from `y = top` down to `y = top - length`: `rings` x
/// `per_ring` vertices (ring `r` at `y = top - length r / (rings - 1)`, vertex `s` at angle
/// `2 pi s / per_ring` from +X towards +Z), two triangles per quad, no caps. `rings >= 2`.
pub fn tube(rings: usize, per_ring: usize, radius: f64, top: f64, length: f64) -> Mesh {
    let mut positions = Vec::new();
    for r in 0..rings {
        let y = top - length * r as f64 / (rings - 1) as f64;
        for s in 0..per_ring {
            let a = s as f64 / per_ring as f64 * std::f64::consts::TAU;
            positions.push(Vector3::new(radius * a.cos(), y, radius * a.sin()));
        }
    }
    let mut triangles = Vec::new();
    for r in 0..rings - 1 {
        for s in 0..per_ring {
            let a = (r * per_ring + s) as u32;
            let b = (r * per_ring + (s + 1) % per_ring) as u32;
            triangles.push([a, b, a + per_ring as u32]);
            triangles.push([b, b + per_ring as u32, a + per_ring as u32]);
        }
    }
    Mesh { positions, triangles }
}

/// Checks a gradient by central differences: with `fd_c = (f(x + h e_c) - f(x - h e_c)) / 2h`
/// over the `n = x.len()` coordinates, returns `max_c |fd_c - grad_c| / max_c |grad_c|`, the
/// largest error relative to the gradient's largest component (the absolute error when the
/// gradient is zero). `grad` has shape `(n,)`.
pub fn fd_gradient_check(mut f: impl FnMut(&[f64]) -> f64, x: &[f64], grad: &[f64], h: f64) -> f64 {
    assert_eq!(grad.len(), x.len(), "gradient shape");
    let mut xx = x.to_vec();
    let mut err = 0.0f64;
    for c in 0..x.len() {
        xx[c] = x[c] + h;
        let fp = f(&xx);
        xx[c] = x[c] - h;
        let fm = f(&xx);
        xx[c] = x[c];
        err = err.max(((fp - fm) / (2.0 * h) - grad[c]).abs());
    }
    relative(err, grad)
}

/// Checks a Jacobian by central differences: `f` maps `x` `(n,)` to `m` values, `jacobian` is
/// `(m, n)` row-major (`d f_r / d x_c` at `[r n + c]`). Returns the largest error of a
/// difference quotient relative to the Jacobian's largest entry (absolute when it is zero).
pub fn fd_jacobian_check(
    mut f: impl FnMut(&[f64]) -> Vec<f64>,
    x: &[f64],
    jacobian: &[f64],
    h: f64,
) -> f64 {
    let n = x.len();
    assert_eq!(jacobian.len() % n.max(1), 0, "Jacobian shape");
    let m = jacobian.len() / n.max(1);
    let mut xx = x.to_vec();
    let mut err = 0.0f64;
    for c in 0..n {
        xx[c] = x[c] + h;
        let fp = f(&xx);
        xx[c] = x[c] - h;
        let fm = f(&xx);
        xx[c] = x[c];
        assert!(fp.len() == m && fm.len() == m, "f returns {} values, expected {m}", fp.len());
        for r in 0..m {
            err = err.max(((fp[r] - fm[r]) / (2.0 * h) - jacobian[r * n + c]).abs());
        }
    }
    relative(err, jacobian)
}

/// `err / max |v|`, or `err` when `v` is all zeros.
fn relative(err: f64, v: &[f64]) -> f64 {
    let scale = v.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    if scale > 0.0 {
        err / scale
    } else {
        err
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixtures_are_valid() {
        leg().validate().unwrap();
        let m = capped_cylinder(5, 8, 0.3, 2.0);
        m.check_closed_manifold().unwrap();
        assert!(m.volume() > 0.0, "outward: volume {}", m.volume());
        assert_eq!(m.vertex_count(), 5 * 8 + 2);
        let t = tube(4, 6, 0.1, 1.0, 0.9);
        assert_eq!((t.vertex_count(), t.triangles.len()), (24, 36));
        assert!((t.positions[23].y - 0.1).abs() < 1e-15);
    }

    /// The checks find a right derivative and refuse a wrong one.
    #[test]
    fn finite_difference_checks_can_fail() {
        let f = |x: &[f64]| x[0] * x[0] * x[1] + x[1].sin();
        let x = [0.7f64, -0.3];
        let g = [2.0 * x[0] * x[1], x[0] * x[0] + x[1].cos()];
        assert!(fd_gradient_check(f, &x, &g, 1e-6) < 1e-8);
        assert!(fd_gradient_check(f, &x, &[g[0], g[1] * 1.01], 1e-6) > 1e-3);
        let grad = |x: &[f64]| vec![2.0 * x[0] * x[1], x[0] * x[0] + x[1].cos()];
        let hess = [2.0 * x[1], 2.0 * x[0], 2.0 * x[0], -x[1].sin()];
        assert!(fd_jacobian_check(grad, &x, &hess, 1e-6) < 1e-8);
        let wrong = [2.0 * x[1], 2.0 * x[0], 2.0 * x[0], x[1].sin()];
        assert!(fd_jacobian_check(grad, &x, &wrong, 1e-6) > 1e-3);
    }
}
