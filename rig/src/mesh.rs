//! Triangle meshes: positions, triangles, 1-ring adjacency, bounds, the closed-manifold check.
use crate::error::ModelError;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// A triangle mesh. A mesh with no triangles (a point cloud) is allowed where a method needs none.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Mesh {
    /// Vertex positions `u_i`, shape `(I,)` (metres).
    pub positions: Vec<Vector3<f64>>,
    /// Triangles as vertex indices, counter-clockwise seen from outside; shape `(T,)`.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// `I`.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }
    /// `T`.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Checks finite positions and in-range, non-degenerate triangles.
    pub fn validate(&self) -> Result<(), ModelError> {
        for (i, p) in self.positions.iter().enumerate() {
            if !p.iter().all(|x| x.is_finite()) {
                return Err(ModelError::NonFinitePosition { vertex: i });
            }
        }
        let n = self.positions.len();
        for (t, tri) in self.triangles.iter().enumerate() {
            for &v in tri {
                if v as usize >= n {
                    return Err(ModelError::TriangleIndex { triangle: t, index: v, vertices: n });
                }
            }
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                let vertex = if tri[0] == tri[1] || tri[0] == tri[2] { tri[0] } else { tri[1] };
                return Err(ModelError::DegenerateTriangle { triangle: t, vertex });
            }
        }
        Ok(())
    }

    /// Axis-aligned bounds `(min, max)`; zeros for an empty mesh.
    pub fn bounds(&self) -> (Vector3<f64>, Vector3<f64>) {
        bounds_of(self.positions.iter().copied())
    }

    /// Extent along Y (the up axis), the scale that errors are quoted against.
    pub fn height(&self) -> f64 {
        let (lo, hi) = self.bounds();
        hi.y - lo.y
    }

    /// Length of the bounding-box diagonal.
    pub fn diagonal(&self) -> f64 {
        let (lo, hi) = self.bounds();
        (hi - lo).norm()
    }

    /// 1-ring neighbours of every vertex (sorted, no duplicates), shape `(I,)` of lists.
    pub fn one_ring(&self) -> Vec<Vec<u32>> {
        let mut ring: Vec<Vec<u32>> = vec![Vec::new(); self.positions.len()];
        for tri in &self.triangles {
            for e in 0..3 {
                let a = tri[e];
                let b = tri[(e + 1) % 3];
                ring[a as usize].push(b);
                ring[b as usize].push(a);
            }
        }
        for r in &mut ring {
            r.sort_unstable();
            r.dedup();
        }
        ring
    }

    /// Connected components over the triangles' edges: a component id per vertex, shape `(I,)`,
    /// and the number of components. An isolated vertex is a component of its own.
    pub fn components(&self) -> (Vec<u32>, usize) {
        let ring = self.one_ring();
        let mut id = vec![u32::MAX; ring.len()];
        let mut count = 0u32;
        let mut stack = Vec::new();
        for start in 0..ring.len() {
            if id[start] != u32::MAX {
                continue;
            }
            id[start] = count;
            stack.push(start);
            while let Some(v) = stack.pop() {
                for &w in &ring[v] {
                    if id[w as usize] == u32::MAX {
                        id[w as usize] = count;
                        stack.push(w as usize);
                    }
                }
            }
            count += 1;
        }
        (id, count as usize)
    }

    /// Signed volume enclosed by the surface (positive for outward-facing triangles).
    pub fn volume(&self) -> f64 {
        volume_of(&self.positions, &self.triangles)
    }

    /// Checks that the surface is closed and manifold with consistent winding: every edge is used
    /// by exactly two triangles in opposite directions, every vertex is used and its triangle fan
    /// is a single disc. The error names the first edge or vertex that fails.
    pub fn check_closed_manifold(&self) -> Result<(), ModelError> {
        self.validate()?;
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        for tri in &self.triangles {
            for e in 0..3 {
                let (a, b) = (tri[e], tri[(e + 1) % 3]);
                let c = directed.entry((a, b)).or_insert(0);
                *c += 1;
                if *c > 1 {
                    return Err(ModelError::InconsistentWinding { a, b });
                }
            }
        }
        let mut keys: Vec<_> = directed.keys().copied().collect();
        keys.sort_unstable();
        for (a, b) in keys {
            let forward = directed.get(&(a, b)).copied().unwrap_or(0);
            let back = directed.get(&(b, a)).copied().unwrap_or(0);
            if forward + back != 2 {
                let (lo, hi) = (a.min(b), a.max(b));
                return Err(ModelError::NonManifoldEdge { a: lo, b: hi, count: forward + back });
            }
        }
        // Every vertex used, and its fan a single cycle.
        let mut fan: Vec<Vec<(u32, u32)>> = vec![Vec::new(); self.positions.len()];
        for tri in &self.triangles {
            for e in 0..3 {
                fan[tri[e] as usize].push((tri[(e + 1) % 3], tri[(e + 2) % 3]));
            }
        }
        for (v, edges) in fan.iter().enumerate() {
            if edges.is_empty() {
                return Err(ModelError::IsolatedVertex { vertex: v });
            }
            // Walk next-vertex links from the first edge; a disc visits every fan edge once.
            let next: HashMap<u32, u32> = edges.iter().copied().collect();
            let start = edges[0].0;
            let mut cur = start;
            let mut steps = 0;
            loop {
                match next.get(&cur) {
                    Some(&n) => cur = n,
                    None => return Err(ModelError::NonManifoldVertex { vertex: v }),
                }
                steps += 1;
                if cur == start || steps > edges.len() {
                    break;
                }
            }
            if steps != edges.len() {
                return Err(ModelError::NonManifoldVertex { vertex: v });
            }
        }
        Ok(())
    }
}

/// Axis-aligned bounds of points; zeros when there are none.
pub fn bounds_of(points: impl Iterator<Item = Vector3<f64>>) -> (Vector3<f64>, Vector3<f64>) {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    let mut any = false;
    for p in points {
        any = true;
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    }
    if any {
        (lo, hi)
    } else {
        (Vector3::zeros(), Vector3::zeros())
    }
}

/// Unit vertex normals of a triangle surface: at each vertex the sum of its triangles' area
/// vectors `(b - a) x (c - a) / 2` (area-weighted, outward for counter-clockwise triangles),
/// normalised. A vertex with no triangle, or whose area vectors cancel, gets `+Y` (any unit
/// vector: glTF requires unit normals). Shape `(I,)`.
pub fn vertex_normals(positions: &[Vector3<f64>], triangles: &[[u32; 3]]) -> Vec<Vector3<f64>> {
    let mut n = vec![Vector3::zeros(); positions.len()];
    for t in triangles {
        let (a, b, c) =
            (positions[t[0] as usize], positions[t[1] as usize], positions[t[2] as usize]);
        let area = (b - a).cross(&(c - a)) * 0.5;
        for &v in t {
            n[v as usize] += area;
        }
    }
    for v in &mut n {
        let len = v.norm();
        *v = if len > 0.0 && len.is_finite() { *v / len } else { Vector3::y() };
    }
    n
}

/// The weld key of a position: its coordinates' bits, with `-0.0` taken as `0.0`. Two positions
/// have the same key exactly when they are bit-identical up to the sign of zero: the rule by
/// which the generator welds a user's mesh (`generator::asset::merge_coincident`) and by which
/// [`crate::dress`] finds a source vertex's welded vertex.
pub fn position_key(p: &Vector3<f64>) -> [u64; 3] {
    let z = |v: f64| if v == 0.0 { 0u64 } else { v.to_bits() };
    [z(p.x), z(p.y), z(p.z)]
}

/// Signed enclosed volume of a triangle surface over the given positions.
pub fn volume_of(positions: &[Vector3<f64>], triangles: &[[u32; 3]]) -> f64 {
    triangles
        .iter()
        .map(|t| {
            let (a, b, c) =
                (positions[t[0] as usize], positions[t[1] as usize], positions[t[2] as usize]);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron() -> Mesh {
        Mesh {
            positions: vec![Vector3::zeros(), Vector3::x(), Vector3::y(), Vector3::z()],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn normals_are_unit_and_outward() {
        let m = tetrahedron();
        let n = vertex_normals(&m.positions, &m.triangles);
        let centre = m.positions.iter().sum::<Vector3<f64>>() / 4.0;
        for (p, v) in m.positions.iter().zip(&n) {
            assert!((v.norm() - 1.0).abs() < 1e-12);
            assert!(v.dot(&(p - centre)) > 0.0, "{v} at {p}");
        }
        // The origin's three faces are the coordinate planes: the normal is -(1,1,1)/sqrt 3.
        let s = 1.0 / 3f64.sqrt();
        assert!((n[0] + Vector3::new(s, s, s)).norm() < 1e-12, "{}", n[0]);
        let lone = vertex_normals(&[Vector3::zeros()], &[]);
        assert_eq!(lone, vec![Vector3::y()]);
    }

    #[test]
    fn closed_tetrahedron_passes() {
        let m = tetrahedron();
        m.check_closed_manifold().unwrap();
        assert!((m.volume() - 1.0 / 6.0).abs() < 1e-15);
        assert_eq!(m.one_ring()[0], vec![1, 2, 3]);
        assert_eq!(m.components().1, 1);
        assert_eq!(m.height(), 1.0);
    }

    #[test]
    fn open_surface_names_the_edge() {
        let mut m = tetrahedron();
        m.triangles.pop();
        match m.check_closed_manifold() {
            Err(ModelError::NonManifoldEdge { count: 1, .. }) => {}
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn flipped_triangle_is_inconsistent_winding() {
        let mut m = tetrahedron();
        m.triangles[3] = [1, 3, 2];
        assert!(matches!(m.check_closed_manifold(), Err(ModelError::InconsistentWinding { .. })));
    }

    #[test]
    fn bad_index_and_nan() {
        let mut m = tetrahedron();
        m.triangles[0][1] = 9;
        assert!(matches!(
            m.validate(),
            Err(ModelError::TriangleIndex { triangle: 0, index: 9, .. })
        ));
        let mut m = tetrahedron();
        m.positions[2].y = f64::NAN;
        assert!(matches!(m.validate(), Err(ModelError::NonFinitePosition { vertex: 2 })));
    }

    #[test]
    fn isolated_vertex_is_named() {
        let mut m = tetrahedron();
        m.positions.push(Vector3::new(5.0, 5.0, 5.0));
        assert!(matches!(m.check_closed_manifold(), Err(ModelError::IsolatedVertex { vertex: 4 })));
    }
}
