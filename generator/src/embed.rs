//! Render vertices embedded in the simulation's tetrahedral mesh.
//!
//! The FEM runs on its own tet mesh (of the simulation surface, coarser than the render
//! surface where `[simulation]` says so). Each render vertex `p` is tied to one tetrahedron `e`
//! with nodes `x_0..x_3` by its barycentric coordinates `w` (`p = sum_a w_a X_a` at rest,
//! `sum_a w_a = 1`), and moves with the tet's affine map: `p' = sum_a w_a x_a`. A vertex inside
//! the mesh takes the tet containing it (all `w_a >= 0`); a vertex outside (the render surface
//! bulges past a coarse simulation surface) takes the nearest tet by Euclidean distance and
//! extrapolates its affine map (some `w_a < 0`). A vertex at a node moves exactly with that
//! node, one on a face or an edge with the face's or edge's nodes only, so the embedding is
//! continuous across tets. The mesh-free weights make the map exact for any affine motion of
//! the whole mesh (a rigid motion of the limb moves every render vertex rigidly).
//!
//! Search: a uniform grid over the tets' bounding boxes (cell about the mean tet size), visited
//! in shells of growing Chebyshev radius around the vertex's cell until the best distance found
//! is below the distance to the next shell. Ties go to the lowest tet index, so the embedding is
//! deterministic.
use nalgebra::{Matrix3, Vector3};

/// Render vertices embedded in a tet mesh: vertex `i` follows tet `tet[i]` with barycentric
/// weights `weights[i]` (summing to 1; negative outside the mesh).
#[derive(Clone, Debug, PartialEq)]
pub struct Embedding {
    /// Tet of each render vertex, shape `(I,)`.
    pub tet: Vec<u32>,
    /// Barycentric weights of each render vertex in its tet, shape `(I, 4)`.
    pub weights: Vec<[f64; 4]>,
    /// Distance from each render vertex to its tet at rest (0 inside the mesh), shape `(I,)`.
    pub distance: Vec<f64>,
}

impl Embedding {
    /// Number of embedded vertices `I`.
    pub fn len(&self) -> usize {
        self.tet.len()
    }

    /// No vertex embedded.
    pub fn is_empty(&self) -> bool {
        self.tet.is_empty()
    }

    /// Position of render vertex `i` for node positions `x` (shape `(N,)`):
    /// `sum_a w_a x[tet_a]`.
    #[inline]
    pub fn position(&self, tets: &[[u32; 4]], x: &[Vector3<f64>], i: usize) -> Vector3<f64> {
        let t = &tets[self.tet[i] as usize];
        let w = &self.weights[i];
        x[t[0] as usize] * w[0]
            + x[t[1] as usize] * w[1]
            + x[t[2] as usize] * w[2]
            + x[t[3] as usize] * w[3]
    }

    /// Displacement of render vertex `i`, `sum_a w_a (x - X)[tet_a]`, for node positions `x`
    /// and rest positions `rest` (shape `(N,)`). Exact for the render vertex's own rest
    /// position, so a mesh at rest gives exactly 0.
    #[inline]
    pub fn displacement(
        &self,
        tets: &[[u32; 4]],
        x: &[Vector3<f64>],
        rest: &[Vector3<f64>],
        i: usize,
    ) -> Vector3<f64> {
        let t = &tets[self.tet[i] as usize];
        let w = &self.weights[i];
        let d = |a: usize| x[t[a] as usize] - rest[t[a] as usize];
        d(0) * w[0] + d(1) * w[1] + d(2) * w[2] + d(3) * w[3]
    }

    /// Largest distance from a render vertex to its tet at rest (metres).
    pub fn max_distance(&self) -> f64 {
        self.distance.iter().copied().fold(0.0, f64::max)
    }
}

/// Barycentric coordinates of `p` in the tet `x` (`None` if the tet is degenerate).
pub fn barycentric(x: &[Vector3<f64>; 4], p: &Vector3<f64>) -> Option<[f64; 4]> {
    let m = Matrix3::from_columns(&[x[1] - x[0], x[2] - x[0], x[3] - x[0]]);
    let l = m.try_inverse()? * (p - x[0]);
    Some([1.0 - l.x - l.y - l.z, l.x, l.y, l.z])
}

/// Closest point to `p` on the triangle `(a, b, c)` (Ericson, "Real-Time Collision
/// Detection", 5.1.5).
pub fn closest_on_triangle(
    p: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    c: &Vector3<f64>,
) -> Vector3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Distance from `p` to the solid tet `x` with barycentric coordinates `w` of `p` (0 inside).
fn tet_distance(x: &[Vector3<f64>; 4], p: &Vector3<f64>, w: &[f64; 4]) -> f64 {
    if w.iter().all(|&v| v >= 0.0) {
        return 0.0;
    }
    const FACES: [[usize; 3]; 4] = [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]];
    FACES
        .iter()
        .map(|f| (closest_on_triangle(p, &x[f[0]], &x[f[1]], &x[f[2]]) - p).norm())
        .fold(f64::INFINITY, f64::min)
}

/// Embeds `points` in the tet mesh `(nodes, tets)` (see the module docs). `tets` must be
/// non-empty and non-degenerate (as [`crate::tetgen::tetrahedralize`] returns them).
pub fn embed(nodes: &[Vector3<f64>], tets: &[[u32; 4]], points: &[Vector3<f64>]) -> Embedding {
    let tx = |e: usize| tets[e].map(|v| nodes[v as usize]);
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    let mut edge_sum = 0.0;
    for e in 0..tets.len() {
        let x = tx(e);
        for p in &x {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        edge_sum += (x[1] - x[0]).norm();
    }
    // About one tet edge a cell, but at most MAX_CELLS cells (a long, thin mesh gets larger ones).
    const MAX_CELLS: f64 = 4_194_304.0;
    let ext = (hi - lo).map(|v| v.max(0.0));
    let mut cell = (edge_sum / tets.len().max(1) as f64).max(1e-9);
    let cells = |c: f64| ext.iter().map(|v| (v / c).floor() + 1.0).product::<f64>();
    while cells(cell) > MAX_CELLS {
        cell *= 1.25;
    }
    let dims = ext.map(|v| (v / cell).floor() as usize + 1);
    let cell_of = |p: &Vector3<f64>| -> [i64; 3] {
        std::array::from_fn(|k| ((p[k] - lo[k]) / cell).floor() as i64)
    };
    let flat = |c: [usize; 3]| (c[2] * dims.y + c[1]) * dims.x + c[0];
    let mut grid: Vec<Vec<u32>> = vec![Vec::new(); dims.x * dims.y * dims.z];
    for e in 0..tets.len() {
        let x = tx(e);
        let (mut a, mut b) = (x[0], x[0]);
        for p in &x[1..] {
            a = a.inf(p);
            b = b.sup(p);
        }
        let (ca, cb) = (cell_of(&a), cell_of(&b));
        for k in ca[2].max(0)..=cb[2].min(dims.z as i64 - 1) {
            for j in ca[1].max(0)..=cb[1].min(dims.y as i64 - 1) {
                for i in ca[0].max(0)..=cb[0].min(dims.x as i64 - 1) {
                    grid[flat([i as usize, j as usize, k as usize])].push(e as u32);
                }
            }
        }
    }
    let dim = [dims.x as i64, dims.y as i64, dims.z as i64];
    let max_r = *dim.iter().max().unwrap_or(&1);
    let mut out = Embedding {
        tet: Vec::with_capacity(points.len()),
        weights: Vec::with_capacity(points.len()),
        distance: Vec::with_capacity(points.len()),
    };
    for p in points {
        // The start cell, clamped into the grid: a point far outside starts at the nearest cell.
        let c = cell_of(p);
        let c0: [i64; 3] = std::array::from_fn(|k| c[k].clamp(0, dim[k] - 1));
        // Distance from p to the grid box, so shells count from there.
        let outside =
            (0..3).map(|k| (lo[k] - p[k]).max(p[k] - hi[k]).max(0.0).powi(2)).sum::<f64>().sqrt();
        let mut best: Option<(f64, u32, [f64; 4])> = None;
        for r in 0..=max_r {
            // Every point in a shell-r cell is at least (r - 1) cells from p.
            if let Some((d, _, _)) = best {
                if d < outside + (r - 1).max(0) as f64 * cell {
                    break;
                }
            }
            for k in c0[2] - r..=c0[2] + r {
                for j in c0[1] - r..=c0[1] + r {
                    for i in c0[0] - r..=c0[0] + r {
                        let on_shell = (i - c0[0]).abs() == r
                            || (j - c0[1]).abs() == r
                            || (k - c0[2]).abs() == r;
                        if !on_shell
                            || i < 0
                            || j < 0
                            || k < 0
                            || i >= dim[0]
                            || j >= dim[1]
                            || k >= dim[2]
                        {
                            continue;
                        }
                        for &e in &grid[flat([i as usize, j as usize, k as usize])] {
                            let x = tx(e as usize);
                            let Some(w) = barycentric(&x, p) else { continue };
                            let d = tet_distance(&x, p, &w);
                            let better = match best {
                                None => true,
                                Some((bd, be, _)) => d < bd || (d == bd && e < be),
                            };
                            if better {
                                best = Some((d, e, w));
                            }
                        }
                    }
                }
            }
        }
        let (d, e, w) = best.expect("a non-empty tet mesh has a nearest tet");
        out.tet.push(e);
        out.weights.push(w);
        out.distance.push(d);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Two tets sharing the face (1, 2, 3), positively oriented.
    fn two_tets() -> (Vec<Vector3<f64>>, Vec<[u32; 4]>) {
        let nodes = vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(1.0, 1.0, 1.0),
        ];
        let tets = vec![[0, 1, 2, 3], [4, 2, 1, 3]];
        for t in &tets {
            let x = t.map(|v| nodes[v as usize]);
            assert!((x[1] - x[0]).dot(&(x[2] - x[0]).cross(&(x[3] - x[0]))) > 0.0);
        }
        (nodes, tets)
    }

    fn moved(nodes: &[Vector3<f64>], seed: u64) -> Vec<Vector3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        nodes.iter().map(|p| p + Vector3::from_fn(|_, _| rng.random::<f64>() - 0.5) * 0.3).collect()
    }

    /// A vertex at a node moves exactly with it; one on the shared face moves with the face's
    /// three nodes only (the same from either tet); one inside moves with its barycentric
    /// combination.
    #[test]
    fn node_face_and_interior_vertices_move_with_the_tet() {
        let (nodes, tets) = two_tets();
        let face = (nodes[1] + nodes[2] * 2.0 + nodes[3]) / 4.0;
        let inside = (nodes[0] + nodes[1] + nodes[2] + nodes[3] * 2.0) / 5.0;
        let pts = vec![nodes[4], nodes[0], face, inside];
        let emb = embed(&nodes, &tets, &pts);
        assert!(emb.distance.iter().all(|&d| d == 0.0), "{:?}", emb.distance);
        let x = moved(&nodes, 3);
        assert_eq!(emb.position(&tets, &x, 0), x[4]);
        assert_eq!(emb.position(&tets, &x, 1), x[0]);
        let face_x = (x[1] + x[2] * 2.0 + x[3]) / 4.0;
        assert!((emb.position(&tets, &x, 2) - face_x).norm() < 1e-14);
        let in_x = (x[0] + x[1] + x[2] + x[3] * 2.0) / 5.0;
        assert!((emb.position(&tets, &x, 3) - in_x).norm() < 1e-14);
        // Displacements of a mesh at rest are exactly 0.
        for i in 0..pts.len() {
            assert_eq!(emb.displacement(&tets, &nodes, &nodes, i), Vector3::zeros());
        }
    }

    /// A vertex outside takes the nearest tet and extrapolates its affine map: under an affine
    /// motion of the mesh it moves by the same affine map.
    #[test]
    fn outside_vertices_extrapolate_the_nearest_tet() {
        let (nodes, tets) = two_tets();
        let p = Vector3::new(-0.2, 0.3, 0.3); // outside, beside tet 0's face x = 0
        let q = Vector3::new(1.2, 1.1, 1.3); // beyond node 4 of tet 1
        let emb = embed(&nodes, &tets, &[p, q]);
        assert_eq!(emb.tet, vec![0, 1]);
        assert!((emb.distance[0] - 0.2).abs() < 1e-12, "{}", emb.distance[0]);
        let a = Matrix3::new(1.1, 0.2, -0.1, 0.0, 0.9, 0.3, 0.1, -0.2, 1.2);
        let t = Vector3::new(0.5, -1.0, 2.0);
        let x: Vec<_> = nodes.iter().map(|n| a * n + t).collect();
        assert!((emb.position(&tets, &x, 0) - (a * p + t)).norm() < 1e-12);
        assert!((emb.position(&tets, &x, 1) - (a * q + t)).norm() < 1e-12);
    }

    /// The grid search finds the same tet as a brute-force scan (the nearest, lowest index on
    /// ties) for random points in and around a larger mesh.
    #[test]
    fn grid_search_matches_brute_force() {
        // A 3 x 3 x 3 block of cubes, 6 tets each (Kuhn subdivision).
        let n = 4usize;
        let id = |i: usize, j: usize, k: usize| ((k * n + j) * n + i) as u32;
        let mut nodes = Vec::new();
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    nodes.push(Vector3::new(i as f64, j as f64, k as f64) * 0.1);
                }
            }
        }
        let mut tets = Vec::new();
        for k in 0..n - 1 {
            for j in 0..n - 1 {
                for i in 0..n - 1 {
                    let c = |d: usize| id(i + (d & 1), j + (d >> 1 & 1), k + (d >> 2 & 1));
                    for path in [[1, 3], [1, 5], [2, 3], [2, 6], [4, 5], [4, 6]] {
                        let mut t = [c(0), c(path[0]), c(path[1]), c(7)];
                        let x = t.map(|v| nodes[v as usize]);
                        if (x[1] - x[0]).dot(&(x[2] - x[0]).cross(&(x[3] - x[0]))) < 0.0 {
                            t.swap(1, 2);
                        }
                        tets.push(t);
                    }
                }
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let pts: Vec<_> =
            (0..300).map(|_| Vector3::from_fn(|_, _| rng.random::<f64>() * 0.5 - 0.1)).collect();
        let emb = embed(&nodes, &tets, &pts);
        for (i, p) in pts.iter().enumerate() {
            let mut best = (f64::INFINITY, 0u32);
            for e in 0..tets.len() {
                let x = tets[e].map(|v| nodes[v as usize]);
                let d = tet_distance(&x, p, &barycentric(&x, p).unwrap());
                if d < best.0 {
                    best = (d, e as u32);
                }
            }
            assert!((emb.distance[i] - best.0).abs() < 1e-12, "point {i}");
            let x = tets[emb.tet[i] as usize].map(|v| nodes[v as usize]);
            let w = barycentric(&x, p).unwrap();
            assert!((tet_distance(&x, p, &w) - best.0).abs() < 1e-12, "point {i}");
        }
    }
}
