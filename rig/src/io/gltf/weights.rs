//! The one rule by which skin weights become glTF's `JOINTS_n`/`WEIGHTS_n`, for the dataset's
//! `bind.glb` ([`super::bind`]) and the exported rig ([`super::export`]) alike: what the
//! Khronos glTF-Validator accepts without a warning (weights sorted, no joint twice, f32 values
//! that sum to 1 as it sums them).
use crate::model::SparseWeights;

/// Sets of 4 slots that hold every influence of `weights`: `ceil(K / 4)`, at least 1.
pub fn sets_for(weights: &SparseWeights) -> usize {
    weights.influences.div_ceil(4).max(1)
}

/// Per-vertex weights in `sets` sets of 4 slots (`JOINTS_0`/`WEIGHTS_0`, `JOINTS_1`/...):
/// joint indices `(I, 4*sets)` and f32 weights `(I, 4*sets)`, slot `s` of set `n` at column
/// `4n + s`. Sorted by weight (largest first, ties by bone index), duplicate bones merged, the
/// largest `4*sets` kept, renormalised in f64, converted to f32 with the largest adjusted so
/// that the f32 values sum to 1 (see `fix_largest`); unused slots are joint 0, weight 0. A
/// vertex whose weights are all zero gets joint 0 weight 1.
pub fn gltf_weight_sets(weights: &SparseWeights, sets: usize) -> (Vec<u32>, Vec<f32>) {
    let slots = sets.max(1) * 4;
    let n = weights.vertex_count();
    let mut joints = vec![0u32; n * slots];
    let mut out = vec![0f32; n * slots];
    let mut kept: Vec<(u32, f64)> = Vec::with_capacity(weights.influences);
    let mut f = vec![0f32; slots];
    for i in 0..n {
        kept.clear();
        for (b, w) in weights.vertex(i) {
            if w > 0.0 {
                match kept.iter_mut().find(|s| s.0 == b) {
                    Some(s) => s.1 += w,
                    None => kept.push((b, w)),
                }
            }
        }
        // Largest first; ties by bone index so the output is deterministic.
        kept.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        kept.truncate(slots);
        let sum: f64 = kept.iter().map(|s| s.1).sum();
        if kept.is_empty() || sum <= 0.0 {
            out[i * slots] = 1.0;
            continue;
        }
        f.fill(0.0);
        for (s, &(b, w)) in kept.iter().enumerate() {
            joints[i * slots + s] = b;
            f[s] = (w / sum) as f32;
        }
        f[0] = fix_largest(&f);
        out[i * slots..(i + 1) * slots].copy_from_slice(&f);
    }
    (joints, out)
}

/// At most 4 influences per vertex (one set, what engines take): [`gltf_weight_sets`] with
/// `sets = 1`, joint indices `(I, 4)` and f32 weights `(I, 4)`.
pub fn gltf_weights(weights: &SparseWeights) -> (Vec<u32>, Vec<f32>) {
    gltf_weight_sets(weights, 1)
}

/// The f32 value of the largest weight `f[0]` that makes the weights `f` (at least 2, sorted,
/// largest first) sum to 1 and keeps it the largest: exactly 1 in f32 (left to right, as the
/// Khronos validator sums them) with an f64 sum within 2e-7 of 1 when a value within 8 ulps
/// does that (usually), else the value with the f64 sum closest to 1 (then the f32 sum is
/// within one f32 ulp of 1 for 4 weights). The validator allows 2e-7 per non-zero weight.
fn fix_largest(f: &[f32]) -> f32 {
    let rest64: f64 = f[1..].iter().map(|&x| x as f64).sum();
    let guess = (1.0 - rest64) as f32;
    let mut best = guess;
    let mut best_key = (true, f64::INFINITY);
    let mut c = guess;
    for _ in 0..8 {
        c = next_down(c);
    }
    for _ in 0..17 {
        if c < f[1] {
            c = next_up(c);
            continue;
        }
        let f32sum = f[1..].iter().fold(c, |s, &x| s + x);
        let err = (c as f64 + rest64 - 1.0).abs();
        // Exact in f32 first (the validator sums in f32), then the closest in f64.
        let key = (f32sum != 1.0 || err > 2e-7, err);
        if key < best_key {
            best = c;
            best_key = key;
        }
        c = next_up(c);
    }
    best
}

fn next_up(x: f32) -> f32 {
    if x.is_nan() || x == f32::INFINITY {
        return x;
    }
    if x == 0.0 {
        return f32::from_bits(1);
    }
    let b = x.to_bits();
    f32::from_bits(if x > 0.0 { b + 1 } else { b - 1 })
}

fn next_down(x: f32) -> f32 {
    -next_up(-x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_sum_to_one_in_f32() {
        let w = SparseWeights {
            influences: 6,
            bones: vec![3, 1, 2, 5, 4, 1, 0, 0, 0, 0, 0, 0],
            weights: vec![0.1, 0.2, 0.3, 0.15, 0.05, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        };
        let (j, f) = gltf_weights(&w);
        // Vertex 0: bone 1 merged (0.4), then 2 (0.3), 5 (0.15), 3 (0.1); 4 dropped.
        assert_eq!(&j[0..4], &[1, 2, 5, 3]);
        let s: f32 = f[0..4].iter().sum();
        assert_eq!(s, 1.0);
        assert!(f[0] >= f[1] && f[1] >= f[2] && f[2] >= f[3]);
        // Vertex 1 had no weight: joint 0, weight 1.
        assert_eq!((&j[4..8], &f[4..8]), (&[0, 0, 0, 0][..], &[1.0, 0.0, 0.0, 0.0][..]));
        // Many random-ish vertices: f32 sums exactly 1, f64 sums within 1e-7.
        for k in 1..2000u32 {
            let a = (k as f64 * 0.6180339887).fract();
            let b = (k as f64 * 0.41421356).fract() * (1.0 - a);
            let c = (k as f64 * 0.7320508).fract() * (1.0 - a - b);
            let w = SparseWeights {
                influences: 4,
                bones: vec![0, 1, 2, 3],
                weights: vec![a, b, c, 1.0 - a - b - c],
            };
            let (_, f) = gltf_weights(&w);
            let s32: f32 = f.iter().sum();
            let s64: f64 = f.iter().map(|&x| x as f64).sum();
            assert!((s64 - 1.0).abs() <= 2e-7, "{k}: {s64}");
            // The validator sums in f32 and allows 2e-7 per non-zero weight.
            assert!((s32 - 1.0).abs() <= f32::EPSILON, "{k}: {f:?}");
            assert!(f.windows(2).all(|p| p[0] >= p[1]), "{k}: not sorted {f:?}");
        }
    }

    #[test]
    fn several_sets_keep_every_influence() {
        // 6 influences (bone 1 twice): 5 bones after merging, in two sets of 4.
        let w = SparseWeights {
            influences: 6,
            bones: vec![3, 1, 2, 5, 4, 1],
            weights: vec![0.1, 0.2, 0.3, 0.15, 0.05, 0.2],
        };
        assert_eq!(sets_for(&w), 2);
        let (j, f) = gltf_weight_sets(&w, 2);
        assert_eq!(j, vec![1, 2, 5, 3, 4, 0, 0, 0]);
        assert_eq!(f.iter().fold(0.0f32, |s, &x| s + x), 1.0);
        assert_eq!(&f[4..], &[0.05, 0.0, 0.0, 0.0]);
        assert!(f.windows(2).all(|p| p[0] >= p[1]), "{f:?}");
        for (a, b) in f[1..5].iter().zip([0.3, 0.15, 0.1, 0.05]) {
            assert_eq!(*a, b as f32);
        }
        // One set keeps the largest 4, renormalised.
        let (j1, f1) = gltf_weights(&w);
        assert_eq!(j1, vec![1, 2, 5, 3]);
        assert!((f1[1] as f64 - 0.3 / 0.95).abs() < 1e-7, "{f1:?}");
    }
}
