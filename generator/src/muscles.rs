//! Muscle activation from origin-to-insertion length.
//!
//! A muscle of bind length `L0` posed to length `L` contracts by
//! `c = clamp(gain (1 - L/L0), 0, max_contraction)` (only shortening activates it), and its
//! elements' rest shape becomes `A X` with the volume-preserving stretch along the bind fibre
//! direction `d`: `A = s d d^T + s^-1/2 (I - d d^T)`, `s = 1 - c` (so `det A = 1`; the fibre
//! shortens and the belly bulges). The solver needs `A^-1 = s^-1 d d^T + s^1/2 (I - d d^T)`.
use crate::asset::Muscle;
use crate::config::Materials;
use nalgebra::{Isometry3, Matrix3, Point3};

/// Contraction `c` of muscle `m` under the skinning transforms `bones` (shape `(J,)`).
pub fn contraction(m: &Muscle, bones: &[Isometry3<f64>], mat: &Materials) -> f64 {
    if !mat.muscles_enabled {
        return 0.0;
    }
    let l0 = (m.insertion - m.origin).norm();
    let o = bones[m.origin_joint] * Point3::from(m.origin);
    let i = bones[m.insertion_joint] * Point3::from(m.insertion);
    let l = (i - o).norm();
    (mat.contraction_gain * (1.0 - l / l0)).clamp(0.0, mat.max_contraction.clamp(0.0, 0.95))
}

/// `A^-1` of every muscle, shape `(M,)`, into `out`: the volume-preserving rest-shape change
/// `A = s d d^T + s^-1/2 (I - d d^T)`, `s = 1 - c` along the fibre direction `d` (module doc;
/// the 11 virtual muscles of Mukai 2015's slide "Experiment - DragonLeg").
pub fn rest_shape_inverses(
    muscles: &[Muscle],
    bones: &[Isometry3<f64>],
    mat: &Materials,
    out: &mut [Matrix3<f64>],
) {
    for (m, o) in muscles.iter().zip(out.iter_mut()) {
        let c = contraction(m, bones, mat);
        if c == 0.0 {
            *o = Matrix3::identity();
            continue;
        }
        let s = 1.0 - c;
        let d = (m.insertion - m.origin).normalize();
        let dd = d * d.transpose();
        *o = dd / s + (Matrix3::identity() - dd) * s.sqrt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn inverse_stretch_keeps_volume_and_shortens_fibre() {
        let m = Muscle {
            name: "m".into(),
            origin_joint: 0,
            origin: Vector3::zeros(),
            insertion_joint: 1,
            insertion: Vector3::new(0.0, -1.0, 0.0),
            radius: 0.1,
        };
        let mat = crate::config::GeneratorConfig::default().materials;
        // Insertion moved up by 0.2: 20 % shorter.
        let bones = [Isometry3::identity(), Isometry3::translation(0.0, 0.2, 0.0)];
        let c = contraction(&m, &bones, &mat);
        assert!((c - (mat.contraction_gain * 0.2).min(mat.max_contraction)).abs() < 1e-12);
        let mut out = [Matrix3::zeros()];
        rest_shape_inverses(std::slice::from_ref(&m), &bones, &mat, &mut out);
        assert!((out[0].determinant() - 1.0).abs() < 1e-12);
        let a = out[0].try_inverse().unwrap();
        // Along the fibre the rest length shrinks.
        assert!((a * Vector3::y()).norm() < 1.0);
        // Stretching does not activate.
        let bones = [Isometry3::identity(), Isometry3::translation(0.0, -0.2, 0.0)];
        assert_eq!(contraction(&m, &bones, &mat), 0.0);
    }
}
