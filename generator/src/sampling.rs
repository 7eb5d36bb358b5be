//! Pose sampling: the full grid (walked along a serpentine path), seeded Latin hypercube, and
//! the held-out validation/test poses drawn off the grid with their own seed.
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Grid values of one DOF (radians): `n` points from `lower` to `upper` inclusive, or the
/// midpoint when `n == 1`.
pub fn grid_values(lower: f64, upper: f64, n: usize) -> Vec<f64> {
    if n <= 1 {
        return vec![0.5 * (lower + upper)];
    }
    (0..n).map(|i| lower + (upper - lower) * i as f64 / (n - 1) as f64).collect()
}

/// Grid index digits of the `k`-th pose along the serpentine path (the reflected mixed-radix
/// Gray code): consecutive poses differ by one step of one DOF. `counts`: `(D,)`.
pub fn serpentine_digits(k: usize, counts: &[usize], out: &mut [usize]) {
    let mut stride: usize = counts.iter().product();
    for (d, &n) in counts.iter().enumerate() {
        let outer = stride;
        stride /= n;
        let raw = (k / stride) % n;
        let flip = (k / outer) % 2 == 1;
        out[d] = if flip { n - 1 - raw } else { raw };
    }
}

/// Lexicographic (row-major, last DOF fastest) index of grid digits.
pub fn lexicographic_index(digits: &[usize], counts: &[usize]) -> usize {
    digits.iter().zip(counts).fold(0, |acc, (&g, &n)| acc * n + g)
}

/// Mukai 2015, slide "Experiment - DragonLeg": uniform sampling of the joint DOFs (6,750
/// examples for the 5-DOF leg).
///
/// The full grid: poses `(K, D)` in lexicographic order and the serpentine path as a list of
/// pose indices. The path nests the DOFs by grid step, the largest step outermost, so that
/// consecutive poses differ by the smallest steps.
pub fn grid(limits: &[(f64, f64)], counts: &[usize]) -> (Vec<f64>, Vec<usize>) {
    let d = limits.len();
    let values: Vec<Vec<f64>> =
        limits.iter().zip(counts).map(|(&(lo, hi), &n)| grid_values(lo, hi, n)).collect();
    let total: usize = counts.iter().product();
    let mut poses = vec![0.0; total * d];
    let mut digits = vec![0usize; d];
    for k in 0..total {
        let mut r = k;
        for c in (0..d).rev() {
            digits[c] = r % counts[c];
            r /= counts[c];
        }
        for c in 0..d {
            poses[k * d + c] = values[c][digits[c]];
        }
    }
    let step = |c: usize| {
        if counts[c] > 1 {
            (limits[c].1 - limits[c].0) / (counts[c] - 1) as f64
        } else {
            0.0
        }
    };
    let mut order: Vec<usize> = (0..d).collect();
    order.sort_by(|&a, &b| step(b).total_cmp(&step(a)).then(a.cmp(&b)));
    let ordered_counts: Vec<usize> = order.iter().map(|&c| counts[c]).collect();
    let mut od = vec![0usize; d];
    let path = (0..total)
        .map(|k| {
            serpentine_digits(k, &ordered_counts, &mut od);
            for (p, &c) in order.iter().enumerate() {
                digits[c] = od[p];
            }
            lexicographic_index(&digits, counts)
        })
        .collect();
    (poses, path)
}

/// `n` poses by Latin hypercube within `limits`, seeded: shape `(n, D)`.
pub fn latin_hypercube(limits: &[(f64, f64)], n: usize, seed: u64) -> Vec<f64> {
    let d = limits.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut poses = vec![0.0; n * d];
    for (c, &(lo, hi)) in limits.iter().enumerate() {
        let mut strata: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let j = rng.random_range(0..=i);
            strata.swap(i, j);
        }
        for k in 0..n {
            let u = (strata[k] as f64 + rng.random::<f64>()) / n as f64;
            poses[k * d + c] = lo + (hi - lo) * u;
        }
    }
    poses
}

/// `n` poses uniform within `limits`, seeded, none of them a grid pose (`grid`: per DOF the
/// grid values; a draw equal to a grid pose in every DOF is drawn again). Shape `(n, D)`.
pub fn off_grid(
    limits: &[(f64, f64)],
    grid: &[Vec<f64>],
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let d = limits.len();
    let mut poses = Vec::with_capacity(n * d);
    let mut p = vec![0.0; d];
    while poses.len() < n * d {
        for (c, &(lo, hi)) in limits.iter().enumerate() {
            p[c] = if hi > lo { lo + (hi - lo) * rng.random::<f64>() } else { lo };
        }
        let on_grid = p.iter().zip(grid).all(|(v, g)| g.iter().any(|x| (x - v).abs() < 1e-9));
        if !on_grid {
            poses.extend_from_slice(&p);
        }
    }
    poses
}

/// Validation and test poses, shape `(n_val, D)` and `(n_test, D)`, from `seed`.
pub fn holdout(
    limits: &[(f64, f64)],
    grid: &[Vec<f64>],
    n_val: usize,
    n_test: usize,
    seed: u64,
) -> (Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let v = off_grid(limits, grid, n_val, &mut rng);
    let t = off_grid(limits, grid, n_test, &mut rng);
    (v, t)
}

/// A nearest-neighbour path through `poses` (shape `(n, D)`), starting from the pose nearest the
/// bind pose, distances scaled by each DOF's range: a good warm-start order. Deterministic.
pub fn greedy_path(poses: &[f64], limits: &[(f64, f64)]) -> Vec<usize> {
    let d = limits.len();
    if d == 0 {
        return (0..poses.len()).collect();
    }
    let n = poses.len() / d;
    let scale: Vec<f64> =
        limits.iter().map(|&(lo, hi)| if hi > lo { 1.0 / (hi - lo) } else { 0.0 }).collect();
    let dist = |a: &[f64], b: &[f64]| -> f64 {
        a.iter().zip(b).zip(&scale).map(|((x, y), s)| ((x - y) * s).powi(2)).sum()
    };
    let zero = vec![0.0; d];
    let mut left: Vec<usize> = (0..n).collect();
    let mut path = Vec::with_capacity(n);
    let mut cur: &[f64] = &zero;
    while !left.is_empty() {
        let (best, _) = left
            .iter()
            .enumerate()
            .map(|(i, &k)| (i, dist(cur, &poses[k * d..(k + 1) * d])))
            .fold((0, f64::INFINITY), |acc, x| if x.1 < acc.1 { x } else { acc });
        let k = left.swap_remove(best);
        path.push(k);
        cur = &poses[k * d..(k + 1) * d];
    }
    path
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serpentine_visits_every_grid_pose_once_in_unit_steps() {
        let counts = [3, 2, 4];
        let total = 24;
        let mut seen = vec![false; total];
        let mut prev = vec![0usize; 3];
        let mut cur = vec![0usize; 3];
        for k in 0..total {
            serpentine_digits(k, &counts, &mut cur);
            let idx = lexicographic_index(&cur, &counts);
            assert!(!seen[idx]);
            seen[idx] = true;
            if k > 0 {
                let steps: usize = cur.iter().zip(&prev).map(|(a, b)| a.abs_diff(*b)).sum();
                assert_eq!(steps, 1, "step {k}: {prev:?} -> {cur:?}");
            }
            prev.clone_from(&cur);
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn lhs_has_one_sample_per_stratum_and_holdout_is_off_grid() {
        let limits = [(-1.0, 1.0), (0.0, 2.0)];
        let p = latin_hypercube(&limits, 10, 3);
        for c in 0..2 {
            let mut strata: Vec<usize> = (0..10)
                .map(|k| {
                    ((p[k * 2 + c] - limits[c].0) / (limits[c].1 - limits[c].0) * 10.0) as usize
                })
                .collect();
            strata.sort_unstable();
            assert_eq!(strata, (0..10).collect::<Vec<_>>());
        }
        assert_eq!(p, latin_hypercube(&limits, 10, 3));
        assert_ne!(p, latin_hypercube(&limits, 10, 4));
        let g: Vec<Vec<f64>> = vec![grid_values(-1.0, 1.0, 3), grid_values(0.0, 2.0, 3)];
        let (v, t) = holdout(&limits, &g, 5, 5, 9);
        assert_eq!(v.len(), 10);
        assert_ne!(v, t);
        let path = greedy_path(&v, &limits);
        let mut sorted = path.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..5).collect::<Vec<_>>());
    }
}
