//! 3x4 affine transforms `[R | t]` (row-major `[f64; 12]`), the form every kernel of the fitter
//! multiplies: conversion from and to [`Isometry3`] and application to a point. No fitting here;
//! [`crate::kabsch`] and [`crate::transforms`] build on it.
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A rigid (or affine) transform as a row-major 3x4 matrix `[R | t]`.
pub type T34 = [f64; 12];

/// `[R | t]` of an isometry.
pub fn to34(t: &Isometry3<f64>) -> T34 {
    let r = t.rotation.to_rotation_matrix();
    let m = r.matrix();
    let v = t.translation.vector;
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        v.x,
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        v.y,
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
        v.z,
    ]
}

/// The isometry of a `[R | t]` whose `R` is a rotation.
pub fn from34(t: &T34) -> Isometry3<f64> {
    let m = Matrix3::new(t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10]);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Isometry3::from_parts(Translation3::new(t[3], t[7], t[11]), q)
}

/// `T * u` for a 3x4 transform.
#[inline(always)]
pub fn apply(t: &T34, u: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(
        t[0] * u.x + t[1] * u.y + t[2] * u.z + t[3],
        t[4] * u.x + t[5] * u.y + t[6] * u.z + t[7],
        t[8] * u.x + t[9] * u.y + t[10] * u.z + t[11],
    )
}
