//! What dresses an exported mesh beyond its positions: vertex normals, a default material and
//! the vertex-animation-texture lookup UV.
//!
//! - `NORMAL`: [`crate::mesh::vertex_normals`] of the bind mesh (area-weighted, unit, float32).
//!   A skinned mesh's normals are skinned by the viewer with the same matrices as the positions.
//! - A dressed export ([`crate::dress`], `GltfExportConfig::dress`): the source's `NORMAL`
//!   where it has them, else the computed normal of the vertex's welded bind vertex; its
//!   `TEXCOORD_0` as is; its `TANGENT`. Vectors within 1e-3 of unit length are kept bit for bit
//!   (the validator allows 6.7e-3), others renormalised; a zero normal becomes the computed one,
//!   a zero tangent a unit vector perpendicular to the normal; a tangent's `w` that is not
//!   +-1 becomes its sign (+1 for 0).
//! - The default material [`DEFAULT_MATERIAL`]: metallic-roughness, base colour 0.8 grey,
//!   metallic 0, roughness 0.6, single-sided (the surfaces are closed and wound outward).
//! - [`vat_lookup_uv`]: for the dataset's `shapes.exr` ([`crate::io::vat`], Houdini's soft-body
//!   layout, `W` columns, `R` rows per frame, `F` frames), vertex `i`'s texel centre in frame 0,
//!   in glTF's UV convention (origin at the image's top-left, `v` down):
//!   `u = (i % W + 0.5) / W`, `v = (floor(i / W) + 0.5) / (F R)`; frame `k` is at
//!   `v + k / F`. An engine that puts `v = 0` at the image's bottom row (OpenGL-style loaders:
//!   three.js's `EXRLoader`, Houdini, Unity) samples at `(u, 1 - (v + k / F))`.
use super::container::{AccessorType, GlbBuilder, Target};
use crate::mesh::{vertex_normals, Mesh};
use serde_json::json;

/// Name of the default material.
pub const DEFAULT_MATERIAL: &str = "helperbones_default";

/// The unit vertex normals of `mesh` in f32, shape `(I,)`.
pub fn normals_f32(mesh: &Mesh) -> Vec<[f32; 3]> {
    vertex_normals(&mesh.positions, &mesh.triangles)
        .iter()
        .map(|v| {
            // Renormalise in f32 so the validator's unit-length check holds after rounding.
            let f = [v.x as f32, v.y as f32, v.z as f32];
            let len = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
            f.map(|x| x / len)
        })
        .collect()
}

/// Pushes the unit vertex normals of `mesh` as a `NORMAL` accessor; returns its index.
pub fn push_normals(b: &mut GlbBuilder, mesh: &Mesh) -> usize {
    push_vec3(b, &normals_f32(mesh))
}

/// Pushes per-vertex 3-vectors (`NORMAL`) as an accessor; returns its index.
pub fn push_vec3(b: &mut GlbBuilder, v: &[[f32; 3]]) -> usize {
    let flat: Vec<f32> = v.iter().flatten().copied().collect();
    b.push_f32(&flat, AccessorType::Vec3, Some(Target::ArrayBuffer), false)
}

/// How far from unit length a carried vector may be and still be kept bit for bit.
const UNIT_TOLERANCE: f32 = 1e-3;

/// `v` if it is within [`UNIT_TOLERANCE`] of unit length, else `v` renormalised (rounding to
/// f32 keeps it well within the tolerance); `None` when it has no direction (zero or not
/// finite).
fn unit_f32(v: [f32; 3]) -> Option<[f32; 3]> {
    let len = (v[0] as f64).hypot(v[1] as f64).hypot(v[2] as f64);
    if !(len > 0.0 && len.is_finite()) {
        return None;
    }
    if (len - 1.0).abs() <= UNIT_TOLERANCE as f64 {
        return Some(v);
    }
    Some(v.map(|x| (x as f64 / len) as f32))
}

/// The normals of a dressed mesh: `source`'s (kept or renormalised, see the module doc) where
/// it has them, `computed[v]` (the welded vertex's computed normal) where it has none or a
/// zero one. Shape `(V,)`.
pub fn dressed_normals(source: Option<&[[f32; 3]]>, computed: &[[f32; 3]]) -> Vec<[f32; 3]> {
    match source {
        None => computed.to_vec(),
        Some(s) => s.iter().zip(computed).map(|(&n, &c)| unit_f32(n).unwrap_or(c)).collect(),
    }
}

/// The tangents of a dressed mesh (see the module doc) against its exported `normals`. Shape
/// `(V,)`.
pub fn dressed_tangents(source: &[[f32; 4]], normals: &[[f32; 3]]) -> Vec<[f32; 4]> {
    source
        .iter()
        .zip(normals)
        .map(|(t, n)| {
            let xyz = unit_f32([t[0], t[1], t[2]]).unwrap_or_else(|| perpendicular(*n));
            let w = if t[3] == 1.0 || t[3] == -1.0 {
                t[3]
            } else if t[3] < 0.0 {
                -1.0
            } else {
                1.0
            };
            [xyz[0], xyz[1], xyz[2], w]
        })
        .collect()
}

/// A unit vector perpendicular to the unit vector `n`.
fn perpendicular(n: [f32; 3]) -> [f32; 3] {
    let n = nalgebra::Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
    // The axis least aligned with n.
    let k = (0..3).min_by(|&a, &b| n[a].abs().total_cmp(&n[b].abs())).unwrap_or(0);
    let mut axis = nalgebra::Vector3::zeros();
    axis[k] = 1.0;
    let p = n.cross(&axis);
    let len = p.norm();
    let p = if len > 0.0 { p / len } else { nalgebra::Vector3::x() };
    [p.x as f32, p.y as f32, p.z as f32]
}

/// Pushes the default material (see the module doc); returns its index.
pub fn push_default_material(b: &mut GlbBuilder) -> usize {
    b.push(
        "materials",
        json!({
            "name": DEFAULT_MATERIAL,
            "pbrMetallicRoughness": {
                "baseColorFactor": [0.8, 0.8, 0.8, 1.0],
                "metallicFactor": 0.0,
                "roughnessFactor": 0.6
            }
        }),
    )
}

/// The VAT lookup UV of every vertex (see the module doc) for `vertex_count` vertices and
/// `frames` frames, shape `(I, 2)` flattened.
pub fn vat_lookup_uv(vertex_count: usize, frames: usize) -> Vec<f32> {
    let (w, rows) = crate::io::vat::layout(vertex_count);
    let height = (frames.max(1) * rows) as f64;
    (0..vertex_count)
        .flat_map(|i| {
            let (x, y) = (i % w, i / w);
            [((x as f64 + 0.5) / w as f64) as f32, ((y as f64 + 0.5) / height) as f32]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dress_vectors_are_kept_unit_or_made_unit() {
        let computed = [[0.0, 1.0, 0.0]; 4];
        let (a, b) = (0.6f32, 0.8f32); // |(a, b)| = 1 within an ulp
        let src = [[a, b, 0.0], [0.0, 0.0, 2.0], [0.0; 3], [1.0, f32::NAN, 0.0]];
        let n = dressed_normals(Some(&src), &computed);
        assert_eq!(n[0].map(f32::to_bits), [a, b, 0.0].map(f32::to_bits), "kept bit for bit");
        assert_eq!(n[1], [0.0, 0.0, 1.0]);
        assert_eq!((n[2], n[3]), (computed[2], computed[3]), "no direction: the computed one");
        assert_eq!(dressed_normals(None, &computed), computed.to_vec());
        let t = dressed_tangents(
            &[[1.0, 0.0, 0.0, -1.0], [0.0, 3.0, 0.0, 0.2], [0.0; 4], [0.0, 0.0, 1.0, -0.5]],
            &[[0.0, 1.0, 0.0]; 4],
        );
        assert_eq!(t[0], [1.0, 0.0, 0.0, -1.0]);
        assert_eq!(t[1], [0.0, 1.0, 0.0, 1.0]);
        let p = t[2];
        assert!((p[0] * p[0] + p[1] * p[1] + p[2] * p[2] - 1.0).abs() < 1e-6 && p[1] == 0.0);
        assert_eq!(t[3][3], -1.0);
    }

    #[test]
    fn lookup_uv_hits_each_vertex_texel() {
        // 20,000 vertices wrap at 8,192 columns: 3 rows per frame; 5 frames.
        let (i_count, frames) = (20_000, 5);
        let uv = vat_lookup_uv(i_count, frames);
        let (w, rows) = crate::io::vat::layout(i_count);
        assert_eq!((w, rows), (8192, 3));
        let h = frames * rows;
        for i in [0, 1, 8191, 8192, 19_999] {
            for k in 0..frames {
                let (u, v) = (uv[2 * i] as f64, uv[2 * i + 1] as f64 + k as f64 / frames as f64);
                let (x, y) = ((u * w as f64).floor() as usize, (v * h as f64).floor() as usize);
                assert_eq!((x, y), (i % w, k * rows + i / w), "vertex {i} frame {k}");
            }
        }
    }
}
