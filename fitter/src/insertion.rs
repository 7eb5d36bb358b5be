//! Helper insertion (Mukai 2015): the vertex of largest error and its 1-ring form a seed
//! region; a rigid transform per example is fitted to the region (Kabsch); the helper is bound
//! there with its joint at the region's centroid, oriented as its parent joint, the parent being
//! the primary joint that carries most of the region's weight.
use crate::affine::T34;
use crate::config::{HelperTransform, SCALE_RANGE};
use crate::data::{FitData, Sample};
use crate::kabsch::{rigid_from_moments, similarity_from_moments};
use nalgebra::{Isometry3, Translation3, Vector3};
use rayon::prelude::*;
use rig::SparseWeights;

/// A helper about to be inserted.
#[derive(Clone, Debug, PartialEq)]
pub struct Insertion {
    /// The worst vertex.
    pub vertex: usize,
    /// The seed region (the vertex first), shape `(R,)`.
    pub region: Vec<usize>,
    /// Parent primary joint `p(h)`.
    pub parent: usize,
    /// Bind (rest) world transform `B_h`.
    pub rest: Isometry3<f64>,
    /// Initial rest-to-pose transform per fit example, shape `(K,)`.
    pub transforms: Vec<T34>,
}

/// The seed region of vertex `v`: itself and its 1-ring, or (no triangles) its `neighbours`
/// nearest vertices at rest.
pub fn seed_region(
    u: &[Vector3<f64>],
    ring: &[Vec<u32>],
    v: usize,
    neighbours: usize,
) -> Vec<usize> {
    let mut region = vec![v];
    if !ring[v].is_empty() {
        region.extend(ring[v].iter().map(|&x| x as usize));
        return region;
    }
    let mut d: Vec<(f64, usize)> =
        (0..u.len()).filter(|&i| i != v).map(|i| ((u[i] - u[v]).norm_squared(), i)).collect();
    d.sort_by(|a, b| {
        a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal).then(a.1.cmp(&b.1))
    });
    region.extend(d.iter().take(neighbours).map(|x| x.1));
    region
}

/// Plans the insertion of one helper. `vertex_errors`: `(I,)` summed squared errors;
/// `taken`: vertices of earlier seed regions, skipped when another vertex is left.
///
/// Mukai 2015, slide "Insertion of Helper Bone": 1. the vertex showing the largest error and
/// its 1-ring neighbours, 2. a rigid transformation estimated per example
/// ([`robust_region_fit`]), 3. a new helper bone inserted with that transformation.
pub fn plan_insertion<S: Sample>(
    data: &FitData<'_, S>,
    weights: &SparseWeights,
    vertex_errors: &[f64],
    ring: &[Vec<u32>],
    neighbours: usize,
    taken: &[bool],
) -> Insertion {
    let u = &data.bind.positions;
    let iv = data.vertex_count();
    let mut vertex = 0;
    let mut worst = f64::NEG_INFINITY;
    for pass in 0..2 {
        for i in 0..iv {
            if pass == 0 && taken[i] {
                continue;
            }
            if vertex_errors[i] > worst {
                worst = vertex_errors[i];
                vertex = i;
            }
        }
        if worst > f64::NEG_INFINITY {
            break;
        }
    }
    let region = seed_region(u, ring, vertex, neighbours);
    // Parent: the primary joint with the largest weight over the region.
    let skeleton = data.skeleton.expect("helper insertion needs a skeleton");
    let jn = skeleton.joint_count();
    let mut carry = vec![0.0; jn];
    for &i in &region {
        for (b, w) in weights.vertex(i) {
            if (b as usize) < jn {
                carry[b as usize] += w;
            }
        }
    }
    let centroid = region.iter().map(|&i| u[i]).sum::<Vector3<f64>>() / region.len() as f64;
    let rest_world = skeleton.rest_world_transforms();
    let mut parent = 0;
    let mut best = 0.0;
    for (j, &c) in carry.iter().enumerate() {
        if c > best {
            best = c;
            parent = j;
        }
    }
    if best == 0.0 {
        // No primary weight in the region: the nearest joint.
        let mut dmin = f64::INFINITY;
        for (j, w) in rest_world.iter().enumerate() {
            let d = (w.translation.vector - centroid).norm();
            if d < dmin {
                dmin = d;
                parent = j;
            }
        }
    }
    let rest = Isometry3::from_parts(Translation3::from(centroid), rest_world[parent].rotation);
    let transforms = robust_region_fit(data, &region);
    Insertion { vertex, region, parent, rest, transforms }
}

/// Plans up to `count` candidate insertions in distinct regions: the worst vertex of
/// [`plan_insertion`], then the worst vertex outside that candidate's seed region and its
/// 1-ring, and so on (fewer when the mesh runs out of vertices). The fit driver tries each
/// with a fit stage and keeps the best (`[fitter] insertion_candidates`): Mukai 2015's
/// insertion at the single worst vertex is `count = 1`.
pub fn plan_insertions<S: Sample>(
    data: &FitData<'_, S>,
    weights: &SparseWeights,
    vertex_errors: &[f64],
    ring: &[Vec<u32>],
    neighbours: usize,
    taken: &[bool],
    count: usize,
) -> Vec<Insertion> {
    let mut local = taken.to_vec();
    let mut out: Vec<Insertion> = Vec::new();
    for c in 0..count.max(1) {
        if c > 0 && local.iter().all(|&x| x) {
            break;
        }
        let ins = plan_insertion(data, weights, vertex_errors, ring, neighbours, &local);
        if out.iter().any(|o| o.vertex == ins.vertex) {
            break;
        }
        for &i in &ins.region {
            local[i] = true;
            for &n in &ring[i] {
                local[n as usize] = true;
            }
        }
        out.push(ins);
    }
    out
}

/// Region vertices whose triples are tried by the robust seed fit.
const TRIPLE_VERTICES: usize = 8;

/// One Kabsch fit per example to the region, robust to vertices that do not move rigidly with
/// the others (blended with other bones): least median of squares over the rigid fits of
/// triples of region vertices (each scored by the median over the region of the per-vertex
/// residual summed over all examples), then a Kabsch fit on the vertices at or below the best
/// median. A rigid patch covering half the seed region is thus recovered exactly.
pub fn robust_region_fit<S: Sample>(data: &FitData<'_, S>, region: &[usize]) -> Vec<T34> {
    robust_region_fit_as(data, region, HelperTransform::Rigid)
}

/// [`robust_region_fit`] whose final fit on the inliers is of the helpers' family: Kabsch, or
/// Umeyama's similarity (`[s R | t]`, [`similarity_from_moments`]) for
/// `helper_transform = "similarity"` (then the triples are fitted by similarities too).
pub fn robust_region_fit_as<S: Sample>(
    data: &FitData<'_, S>,
    region: &[usize],
    family: HelperTransform,
) -> Vec<T34> {
    let n = region.len();
    let all = vec![1.0; n];
    let scaled = family == HelperTransform::Similarity;
    let fit_final = |c: &[f64]| match family {
        HelperTransform::Rigid => fit_region(data, region, c),
        HelperTransform::Similarity => {
            let ks: Vec<usize> = (0..data.example_count()).collect();
            fit_region_with(data, region, c, &ks, true)
        }
    };
    if n < 4 {
        return fit_final(&all);
    }
    let u = &data.bind.positions;
    // Triples are scored on at most 256 evenly spaced examples; the final fit uses all.
    let step = data.example_count().div_ceil(256).max(1);
    let sub: Vec<usize> = (0..data.example_count()).step_by(step).collect();
    let residuals = |t: &[T34], ks: &[usize]| -> Vec<f64> {
        region
            .iter()
            .map(|&i| {
                ks.iter()
                    .enumerate()
                    .map(|(s, &k)| {
                        (crate::affine::apply(&t[s], &u[i]) - data.position(k, i)).norm_squared()
                    })
                    .sum::<f64>()
            })
            .collect()
    };
    let median = |e: &[f64]| -> f64 {
        let mut s = e.to_vec();
        s.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
        s[(s.len() - 1) / 2]
    };
    let m = n.min(TRIPLE_VERTICES);
    let mut best: Option<(f64, Vec<f64>)> = None;
    let mut c = vec![0.0; n];
    for a in 0..m {
        for b in a + 1..m {
            for d in b + 1..m {
                c.fill(0.0);
                c[a] = 1.0;
                c[b] = 1.0;
                c[d] = 1.0;
                let t = fit_region_with(data, region, &c, &sub, scaled);
                let e = residuals(&t, &sub);
                let med = median(&e);
                if best.as_ref().is_none_or(|(bm, _)| med < *bm) {
                    best = Some((med, e));
                }
            }
        }
    }
    let (med, e) = best.expect("at least one triple");
    let inliers: Vec<f64> = e.iter().map(|&x| if x <= med { 1.0 } else { 0.0 }).collect();
    fit_final(&inliers)
}

/// Kabsch fit of the region per example with importance `c` per region vertex.
fn fit_region<S: Sample>(data: &FitData<'_, S>, region: &[usize], c: &[f64]) -> Vec<T34> {
    let all: Vec<usize> = (0..data.example_count()).collect();
    fit_region_on(data, region, c, &all)
}

/// [`fit_region`] on the examples `ks` only (result indexed like `ks`).
fn fit_region_on<S: Sample>(
    data: &FitData<'_, S>,
    region: &[usize],
    c: &[f64],
    ks: &[usize],
) -> Vec<T34> {
    fit_region_with(data, region, c, ks, false)
}

/// [`fit_region_on`] by Kabsch, or by Umeyama's similarity when `similarity`.
fn fit_region_with<S: Sample>(
    data: &FitData<'_, S>,
    region: &[usize],
    c: &[f64],
    ks: &[usize],
    similarity: bool,
) -> Vec<T34> {
    let u = &data.bind.positions;
    let mut m = [0.0; 16];
    for (&i, &ci) in region.iter().zip(c) {
        let ut = [u[i].x, u[i].y, u[i].z, 1.0];
        for p in 0..4 {
            for q in 0..4 {
                m[p * 4 + q] += ci * ut[p] * ut[q];
            }
        }
    }
    ks.par_iter()
        .map(|&k| {
            let mut a = [0.0; 12];
            for (&i, &ci) in region.iter().zip(c) {
                let v = data.position(k, i);
                let ut = [u[i].x, u[i].y, u[i].z, 1.0];
                for r in 0..3 {
                    for q in 0..4 {
                        a[r * 4 + q] += ci * v[r] * ut[q];
                    }
                }
            }
            let fitted = if similarity {
                similarity_from_moments(&a, &m, SCALE_RANGE).map(|x| x.0)
            } else {
                rigid_from_moments(&a, &m)
            };
            fitted.unwrap_or([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{make, SyntheticSpec};
    use crate::{fit_helpers, FitConfig, IterationReport};

    #[test]
    fn candidates_are_distinct_regions_and_the_best_is_kept() {
        let spec =
            SyntheticSpec { helper: true, bulge: 0.3, examples: 40, ..SyntheticSpec::small() };
        let syn = make::<f64>(&spec);
        let data = syn.fit_data();
        let jn = data.joint_count();
        let sol =
            crate::weights::solve_weights(&data, &data.primary, jn, &Default::default(), None)
                .unwrap();
        let ring = data.bind.one_ring();
        let taken = vec![false; data.vertex_count()];
        let c = plan_insertions(&data, &sol.weights, &sol.vertex_errors, &ring, 6, &taken, 3);
        assert_eq!(c.len(), 3);
        let first = plan_insertion(&data, &sol.weights, &sol.vertex_errors, &ring, 6, &taken);
        assert_eq!(c[0], first, "the first candidate is Mukai's worst vertex");
        for a in 0..3 {
            for b in a + 1..3 {
                assert!(c[b].region.iter().all(|i| !c[a].region.contains(i)), "{a} {b} overlap");
            }
        }
        assert!(sol.vertex_errors[c[0].vertex] >= sol.vertex_errors[c[1].vertex]);
        // One helper: the kept candidate fits no worse than the worst vertex alone.
        let quiet = &mut |_: &IterationReport| {};
        let one = FitConfig { helpers: 1, ..FitConfig::default() };
        let three = FitConfig { insertion_candidates: 3, ..one.clone() };
        let (f1, f3) =
            (fit_helpers(&data, &one, quiet).unwrap(), fit_helpers(&data, &three, quiet).unwrap());
        assert!(
            f3.report.rmse <= f1.report.rmse * (1.0 + 1e-12),
            "{} {}",
            f3.report.rmse,
            f1.report.rmse
        );
        let again = fit_helpers(&data, &three, quiet).unwrap();
        assert_eq!(again.rig, f3.rig, "deterministic");
    }
}
