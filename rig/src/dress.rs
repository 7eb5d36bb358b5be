//! Dressing an exported rig from the mesh it was fitted on: the user's input mesh, before the
//! generator welded it ([`crate::mesh::position_key`]: bit-identical positions, `-0.0 == 0.0`),
//! with what welding cannot keep (a UV seam is two vertices at one position with different UVs;
//! a hard edge two with different normals).
//!
//! [`map_to_bind`] maps each source vertex to the rig's bind vertex at its position; every
//! per-vertex quantity of the rig (bind position, weights, deformed position) reaches the source
//! vertices through that map, so the copies of a seam vertex move as one. No I/O here: the
//! reader is [`crate::io::gltf::skinned::read_skinned_dressing`], the writer
//! [`crate::io::gltf::export`].
use crate::mesh::{position_key, Mesh};
use std::collections::HashMap;
use std::path::PathBuf;

/// What a source mesh's vertices carry besides positions and weights, per source vertex (in the
/// order of the source mesh's positions), each `None` when the source lacks it. Values as the
/// file stores them (after the reader's placement of the mesh in the scene, see
/// [`crate::io::gltf::skinned`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SurfaceAttributes {
    /// `TEXCOORD_0` (glTF convention: origin at the image's top-left, `v` down), shape `(V,)`.
    pub texcoords: Option<Vec<[f32; 2]>>,
    /// `NORMAL`, shape `(V,)`.
    pub normals: Option<Vec<[f32; 3]>>,
    /// `TANGENT`: `xyz` and the bitangent sign `w`, shape `(V,)`.
    pub tangents: Option<Vec<[f32; 4]>>,
}

impl SurfaceAttributes {
    /// Checks that every attribute present has `vertices` entries.
    pub fn check(&self, vertices: usize) -> Result<(), DressError> {
        let lens = [
            ("TEXCOORD_0", self.texcoords.as_ref().map(Vec::len)),
            ("NORMAL", self.normals.as_ref().map(Vec::len)),
            ("TANGENT", self.tangents.as_ref().map(Vec::len)),
        ];
        for (attribute, len) in lens {
            if let Some(found) = len.filter(|&n| n != vertices) {
                return Err(DressError::AttributeCount { attribute, expected: vertices, found });
            }
        }
        Ok(())
    }
}

/// A dressing source: the user's mesh as read (vertices not welded) and its attributes.
#[derive(Clone, Debug, PartialEq)]
pub struct Dressing {
    /// The file it came from; only names it in errors.
    pub source: PathBuf,
    /// Source vertices (shape `(V,)`) and triangles, as the file has them.
    pub mesh: Mesh,
    /// Per source vertex.
    pub attributes: SurfaceAttributes,
}

impl Dressing {
    /// A dressing of `mesh` with `attributes` (checked to have one entry per vertex).
    pub fn new(
        source: impl Into<PathBuf>,
        mesh: Mesh,
        attributes: SurfaceAttributes,
    ) -> Result<Self, DressError> {
        attributes.check(mesh.vertex_count())?;
        Ok(Dressing { source: source.into(), mesh, attributes })
    }
}

/// Source vertex -> bind vertex (see [`map_to_bind`]).
#[derive(Clone, Debug, PartialEq)]
pub struct BindMap {
    /// The bind vertex at each source vertex's position, shape `(V,)`.
    pub bind_vertex: Vec<u32>,
    /// The source's triangles are wound the other way from the bind mesh's (the generator turns
    /// an inward-wound input outward): the writer reverses them.
    pub reversed: bool,
}

/// Why a source mesh cannot dress a rig; each names the vertex or triangle.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum DressError {
    #[error(
        "source vertex {vertex} at {position:?} matches no vertex of the rig's bind mesh (no \
         bit-identical position): the rig was not fitted on this mesh"
    )]
    NoMatch { vertex: usize, position: [f64; 3] },
    #[error(
        "bind vertex {vertex} at {position:?} is at no source vertex's position ({bind} bind \
         vertices, {sources} source vertices): the rig was not fitted on this mesh"
    )]
    Uncovered { vertex: usize, position: [f64; 3], bind: usize, sources: usize },
    #[error(
        "bind vertices {first} and {second} are both at {position:?}: the rig's bind mesh is not \
         welded, so a source vertex cannot name one"
    )]
    BindDuplicate { first: usize, second: usize, position: [f64; 3] },
    #[error(
        "source triangle {triangle} {vertices:?} welds to bind vertices {bind:?}, which are no \
         triangle of the rig's bind mesh: the rig was not fitted on this mesh"
    )]
    Triangle { triangle: usize, vertices: [u32; 3], bind: [u32; 3] },
    #[error(
        "the source's triangles weld to {found} of the bind mesh's {expected} triangles: the rig \
         was not fitted on this mesh"
    )]
    TriangleCount { expected: usize, found: usize },
    #[error(
        "{same} source triangles are wound as the bind mesh's and {reversed} the other way \
         (source triangle {triangle} is the first of the fewer)"
    )]
    Winding { same: usize, reversed: usize, triangle: usize },
    #[error("{attribute}: {found} entries for {expected} source vertices")]
    AttributeCount { attribute: &'static str, expected: usize, found: usize },
}

/// `t` rotated so that its smallest index comes first (same orientation).
fn canonical(t: [u32; 3]) -> [u32; 3] {
    let k = (0..3).min_by_key(|&k| t[k]).unwrap_or(0);
    [t[k], t[(k + 1) % 3], t[(k + 2) % 3]]
}

/// Maps each vertex of `source` (the user's mesh, not welded) to the vertex of `bind` (the
/// rig's bind mesh, the welded source) with the same [`position_key`], and checks that the two
/// meshes correspond: every bind vertex is some source vertex's, and the source's triangles,
/// mapped (those that collapse dropped, as welding drops them), are the bind mesh's triangles,
/// all with the same winding or all reversed. Errors name the first vertex or triangle that
/// fails.
pub fn map_to_bind(source: &Mesh, bind: &Mesh) -> Result<BindMap, DressError> {
    let xyz = |p: &nalgebra::Vector3<f64>| [p.x, p.y, p.z];
    let mut at: HashMap<[u64; 3], u32> = HashMap::with_capacity(bind.vertex_count());
    for (i, p) in bind.positions.iter().enumerate() {
        if let Some(&first) = at.get(&position_key(p)) {
            return Err(DressError::BindDuplicate {
                first: first as usize,
                second: i,
                position: xyz(p),
            });
        }
        at.insert(position_key(p), i as u32);
    }
    let mut covered = vec![false; bind.vertex_count()];
    let mut bind_vertex = Vec::with_capacity(source.vertex_count());
    for (s, p) in source.positions.iter().enumerate() {
        let &b =
            at.get(&position_key(p)).ok_or(DressError::NoMatch { vertex: s, position: xyz(p) })?;
        covered[b as usize] = true;
        bind_vertex.push(b);
    }
    if let Some(i) = covered.iter().position(|&c| !c) {
        return Err(DressError::Uncovered {
            vertex: i,
            position: xyz(&bind.positions[i]),
            bind: bind.vertex_count(),
            sources: source.vertex_count(),
        });
    }
    // The bind triangles as a multiset, each in its canonical rotation.
    let mut left: HashMap<[u32; 3], usize> = HashMap::with_capacity(bind.triangle_count());
    for t in &bind.triangles {
        *left.entry(canonical(*t)).or_default() += 1;
    }
    let (mut same, mut reversed) = (Vec::new(), Vec::new());
    let mut found = 0;
    for (k, t) in source.triangles.iter().enumerate() {
        let m = t.map(|v| bind_vertex.get(v as usize).copied().unwrap_or(u32::MAX));
        if m[0] == m[1] || m[1] == m[2] || m[0] == m[2] {
            continue; // collapses when welded
        }
        let (fwd, back) = (canonical(m), canonical([m[0], m[2], m[1]]));
        let hit = |key: &[u32; 3], left: &mut HashMap<[u32; 3], usize>| match left.get_mut(key) {
            Some(n) if *n > 0 => {
                *n -= 1;
                true
            }
            _ => false,
        };
        if hit(&fwd, &mut left) {
            same.push(k);
        } else if hit(&back, &mut left) {
            reversed.push(k);
        } else {
            return Err(DressError::Triangle { triangle: k, vertices: *t, bind: m });
        }
        found += 1;
    }
    if found != bind.triangle_count() {
        return Err(DressError::TriangleCount { expected: bind.triangle_count(), found });
    }
    if !same.is_empty() && !reversed.is_empty() {
        let fewer = if same.len() < reversed.len() { &same } else { &reversed };
        return Err(DressError::Winding {
            same: same.len(),
            reversed: reversed.len(),
            triangle: fewer[0],
        });
    }
    Ok(BindMap { bind_vertex, reversed: !reversed.is_empty() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A closed cylinder (4 rings of 6, caps) and the same surface with a UV seam: the first
    /// column of side vertices doubled (the copies last), the triangles of the last column
    /// using the copies.
    fn welded_and_seamed() -> (Mesh, Mesh) {
        let bind = crate::testing::capped_cylinder(4, 6, 0.2, 1.0);
        let mut source = bind.clone();
        let (rings, segments) = (4u32, 6u32);
        let first = source.positions.len() as u32;
        for r in 0..rings {
            source.positions.push(bind.positions[(r * segments) as usize]);
        }
        for t in source.triangles.iter_mut() {
            // Triangles of the last column (between s = 5 and s = 0): s = 0 -> its copy.
            let last_column = t.iter().any(|&v| v < rings * segments && v % segments == 5);
            if last_column {
                for v in t.iter_mut() {
                    if *v < rings * segments && *v % segments == 0 {
                        *v = first + *v / segments;
                    }
                }
            }
        }
        (bind, source)
    }

    #[test]
    fn dress_map_sends_seam_copies_to_their_welded_vertex() {
        let (bind, source) = welded_and_seamed();
        let m = map_to_bind(&source, &bind).unwrap();
        assert!(!m.reversed);
        assert_eq!(m.bind_vertex.len(), bind.vertex_count() + 4);
        for (s, &b) in m.bind_vertex.iter().enumerate() {
            assert_eq!(source.positions[s], bind.positions[b as usize]);
        }
        for r in 0..4 {
            assert_eq!(m.bind_vertex[bind.vertex_count() + r], (r * 6) as u32);
        }
        // -0.0 and 0.0 are one position; an inward-wound source maps reversed.
        let mut flipped = source.clone();
        for p in &mut flipped.positions {
            if p.z == 0.0 {
                p.z = -0.0;
            }
        }
        for t in &mut flipped.triangles {
            t.swap(1, 2);
        }
        assert!(map_to_bind(&flipped, &bind).unwrap().reversed);
    }

    #[test]
    fn dress_map_errors_name_the_vertex_or_triangle() {
        let (bind, mut source) = welded_and_seamed();
        // A source vertex off the bind mesh by one ulp: its index and position.
        let moved = 7;
        let p = source.positions[moved];
        source.positions[moved].x = f64::from_bits(p.x.to_bits() + 1);
        let e = map_to_bind(&source, &bind).unwrap_err();
        assert_eq!(
            e,
            DressError::NoMatch { vertex: moved, position: [source.positions[moved].x, p.y, p.z] }
        );
        let text = e.to_string();
        assert!(text.contains("source vertex 7 at [") && text.contains("not fitted"), "{text}");

        // A bind vertex no source vertex is at (the source lacks its top cap centre).
        let (bind, mut source) = welded_and_seamed();
        let top = bind.vertex_count() - 1;
        source.positions[top] = source.positions[top - 1];
        let e = map_to_bind(&source, &bind).unwrap_err();
        assert!(matches!(e, DressError::Uncovered { vertex, .. } if vertex == top), "{e}");

        // A triangle the bind mesh does not have (two of its vertices swapped in the source).
        let (bind, mut source) = welded_and_seamed();
        source.triangles[3] = [source.triangles[3][0], source.triangles[3][1], 1];
        let e = map_to_bind(&source, &bind).unwrap_err();
        assert!(matches!(e, DressError::Triangle { triangle: 3, .. }), "{e}");

        // A source with a triangle missing; one with mixed winding.
        let (bind, mut source) = welded_and_seamed();
        source.triangles.pop();
        let e = map_to_bind(&source, &bind).unwrap_err();
        assert_eq!(e, DressError::TriangleCount { expected: bind.triangle_count(), found: 47 });
        let (bind, mut source) = welded_and_seamed();
        source.triangles[5].swap(1, 2);
        let e = map_to_bind(&source, &bind).unwrap_err();
        assert!(matches!(e, DressError::Winding { reversed: 1, triangle: 5, .. }), "{e}");

        // A bind mesh that is not welded.
        let (mut bind, source) = welded_and_seamed();
        bind.positions.push(Vector3::new(0.2, 0.0, 0.0));
        let e = map_to_bind(&source, &bind).unwrap_err();
        assert!(matches!(e, DressError::BindDuplicate { first: 0, .. }), "{e}");
    }

    #[test]
    fn dress_attributes_must_have_one_entry_per_vertex() {
        let attrs = SurfaceAttributes { texcoords: Some(vec![[0.0; 2]; 3]), ..Default::default() };
        assert!(attrs.check(3).is_ok());
        assert_eq!(
            attrs.check(4),
            Err(DressError::AttributeCount { attribute: "TEXCOORD_0", expected: 4, found: 3 })
        );
    }
}
