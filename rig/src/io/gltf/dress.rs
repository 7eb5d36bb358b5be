//! What dresses an exported mesh beyond its positions: vertex normals, a default material and
//! the vertex-animation-texture lookup UV.
//!
//! - `NORMAL`: [`crate::mesh::vertex_normals`] of the bind mesh (area-weighted, unit, float32).
//!   A skinned mesh's normals are skinned by the viewer with the same matrices as the positions.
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

/// Pushes the unit vertex normals of `mesh` as a `NORMAL` accessor; returns its index.
pub fn push_normals(b: &mut GlbBuilder, mesh: &Mesh) -> usize {
    let n: Vec<f32> = vertex_normals(&mesh.positions, &mesh.triangles)
        .iter()
        .flat_map(|v| {
            // Renormalise in f32 so the validator's unit-length check holds after rounding.
            let f = [v.x as f32, v.y as f32, v.z as f32];
            let len = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
            f.map(|x| x / len)
        })
        .collect();
    b.push_f32(&n, AccessorType::Vec3, Some(Target::ArrayBuffer), false)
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
