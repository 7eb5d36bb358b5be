//! Which examples of a dataset a fit uses: by the generator's per-example status, then
//! (optionally) a subset of `N` chosen by what they add.
//!
//! The generator records for every example `k` whether its quasi-static solve converged (and
//! its residual) and how many elements ended inverted (`det F <= 0`). An example that did not
//! converge is not an equilibrium shape; one with inverted elements has tissue folded through
//! itself. By default a fit skips both kinds among its training examples and says how many it
//! skipped ([`Selection`]); [`ExampleFilter`] keeps them when told to. Validation and test
//! examples are measurements and are never filtered here.
//!
//! `select = N` ([`ExampleFilter::select`], `helperbones fit --select N`) then keeps `N` of the
//! training examples the status filter let through ([`choose_examples`]):
//! - `method = "farthest"` (the default): farthest-point sampling on the primaries-only LBS
//!   residual ([`farthest_point_order`]). Plain LBS on the primaries (weights fitted exactly on
//!   all candidates, as the fit's first step) leaves in example `k` the residual
//!   `r_k = (v_ik - sum_j w_ij S_jk u_i)_i`, a vector of `3 I` numbers: what the helpers have to
//!   explain in that pose. The first example is the one of largest `|r_k|`; each next one is
//!   the example farthest (Euclidean, in residual space) from all already chosen; ties go to the
//!   lowest index. Poses whose residuals are alike teach the helper fit the same thing; one far
//!   from every chosen residual shows a deformation the subset lacks. The order is nested (the
//!   first `n` of it for any `n`) and does not depend on a seed. It is the idea of Mukai's 2018
//!   follow-up (keep the informative poses of a first uniform pass) with the cheapest measure
//!   of information that needs no helper fit; it needs every candidate simulated.
//! - `method = "random"`: a uniformly random subset, seeded by `seed` (ChaCha8).
//!
//! `select` larger than the number of candidates is an error naming `fitter.examples.select`
//! (a subset cannot hold more than the set; silently fitting fewer would mislabel a result).
use crate::config::WeightConfig;
use crate::data::{FitData, Sample};
use crate::FitError;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use rig::{Dataset, Role};
use serde::{Deserialize, Serialize};

/// How `select = N` picks its examples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SelectMethod {
    /// Farthest-point sampling on the primaries-only LBS residual ([`farthest_point_order`]).
    #[default]
    Farthest,
    /// A seeded uniformly random subset ([`random_order`]).
    Random,
}

impl SelectMethod {
    /// The name in `pipeline.toml` (`farthest`, `random`).
    pub fn name(self) -> &'static str {
        match self {
            SelectMethod::Farthest => "farthest",
            SelectMethod::Random => "random",
        }
    }
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}
fn is_default_method(m: &SelectMethod) -> bool {
    *m == SelectMethod::default()
}
fn is_default_seed(s: &u64) -> bool {
    *s == DEFAULT_SEED
}
const DEFAULT_SEED: u64 = 1;

/// Which training examples a fit takes (`[fitter.examples]` in `pipeline.toml`).
///
/// `select`, `method` and `seed` are not serialised at their defaults, so that a manifest
/// without them keeps its JSON (and its cache keys).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExampleFilter {
    /// Also fit examples whose FEM solve did not converge. Default false.
    pub keep_not_converged: bool,
    /// Also fit examples with inverted elements. Default false.
    pub keep_inverted: bool,
    /// Fit only this many of the training examples that the status filter lets through, chosen
    /// by `method` (0: all of them; more than there are is an error). Default: 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub select: usize,
    /// How `select` chooses: `"farthest"` (farthest-point sampling on the primaries-only LBS
    /// residual, seed-independent) or `"random"` (seeded by `seed`). Default: "farthest".
    #[serde(skip_serializing_if = "is_default_method")]
    pub method: SelectMethod,
    /// Seed of `method = "random"` (ChaCha8). Default: 1.
    #[serde(skip_serializing_if = "is_default_seed")]
    pub seed: u64,
}

impl Default for ExampleFilter {
    fn default() -> Self {
        ExampleFilter {
            keep_not_converged: false,
            keep_inverted: false,
            select: 0,
            method: SelectMethod::default(),
            seed: DEFAULT_SEED,
        }
    }
}

/// The examples chosen, and why the others were left out.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Selection {
    /// Chosen example indices into the dataset, ascending, shape `(K_fit,)`.
    pub examples: Vec<usize>,
    /// Examples of the role considered.
    pub considered: usize,
    /// Left out because their solve did not converge.
    pub skipped_not_converged: usize,
    /// Left out because they have inverted elements (and converged).
    pub skipped_inverted: usize,
    /// Kept although they did not converge (`keep_not_converged`).
    pub kept_not_converged: usize,
    /// Kept although they have inverted elements (`keep_inverted`).
    pub kept_inverted: usize,
    /// With `select = N`: the method that chose the `N` examples; `None` when all the
    /// status filter let through are used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selected_by: Option<SelectMethod>,
    /// With `select = N`: how many examples the status filter let through, among which the
    /// `N` were chosen (0 without `select`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub selected_from: usize,
}

impl Selection {
    /// Examples left out.
    pub fn skipped(&self) -> usize {
        self.skipped_not_converged + self.skipped_inverted
    }

    /// One line for a log: what was used and what was left out.
    pub fn summary(&self) -> String {
        let mut s = format!("{} of {} training examples", self.examples.len(), self.considered);
        let mut parts = Vec::new();
        if self.skipped_not_converged > 0 {
            parts.push(format!("skipped {} not converged", self.skipped_not_converged));
        }
        if self.skipped_inverted > 0 {
            parts.push(format!("skipped {} with inverted elements", self.skipped_inverted));
        }
        if self.kept_not_converged > 0 {
            parts.push(format!("kept {} not converged", self.kept_not_converged));
        }
        if self.kept_inverted > 0 {
            parts.push(format!("kept {} with inverted elements", self.kept_inverted));
        }
        if let Some(m) = self.selected_by {
            parts.push(format!(
                "{} selected of {} by {}",
                self.examples.len(),
                self.selected_from,
                m.name()
            ));
        }
        if !parts.is_empty() {
            s.push_str(" (");
            s.push_str(&parts.join(", "));
            s.push(')');
        }
        s
    }
}

/// The examples of `role` in `ds` that `filter` lets through, among `candidates` if given
/// (indices into the dataset; those of another role are ignored), else all of that role.
pub fn select_examples(
    ds: &Dataset,
    role: Role,
    candidates: Option<&[usize]>,
    filter: &ExampleFilter,
) -> Selection {
    let all: Vec<usize>;
    let candidates = match candidates {
        Some(c) => c,
        None => {
            all = ds.with_role(role);
            &all
        }
    };
    let mut sel = Selection::default();
    for &k in candidates {
        if k >= ds.example_count() || ds.roles[k] != role {
            continue;
        }
        sel.considered += 1;
        let st = ds.status.get(k).copied().unwrap_or_default();
        if !st.converged {
            if !filter.keep_not_converged {
                sel.skipped_not_converged += 1;
                continue;
            }
            sel.kept_not_converged += 1;
        } else if st.inverted > 0 {
            if !filter.keep_inverted {
                sel.skipped_inverted += 1;
                continue;
            }
            sel.kept_inverted += 1;
        }
        sel.examples.push(k);
    }
    sel
}

/// [`select_examples`], then `filter.select` of them by `filter.method` (see the module doc):
/// the examples a fit of `ds` uses. `weights` is the weight solve of the farthest-point
/// method's LBS residual (the fit's `[fitter.weights]`).
pub fn choose_examples(
    ds: &Dataset,
    role: Role,
    candidates: Option<&[usize]>,
    filter: &ExampleFilter,
    weights: &WeightConfig,
) -> Result<Selection, FitError> {
    let mut sel = select_examples(ds, role, candidates, filter);
    let n = filter.select;
    if n == 0 {
        return Ok(sel);
    }
    let m = sel.examples.len();
    if n > m {
        return Err(FitError::config(
            "fitter.examples.select",
            format!(
                "asks for {n} examples but only {m} training examples are left after the \
                 status filter ({})",
                sel.summary()
            ),
        ));
    }
    let order = match filter.method {
        SelectMethod::Farthest => {
            let data = FitData::with_examples(ds, sel.examples.clone())?;
            farthest_point_order(&data, n, weights)?
        }
        SelectMethod::Random => random_order(&sel.examples, filter.seed),
    };
    let mut chosen = order[..n].to_vec();
    chosen.sort_unstable();
    sel.selected_from = m;
    sel.selected_by = Some(filter.method);
    sel.examples = chosen;
    Ok(sel)
}

/// `examples` in one seeded uniformly random order (ChaCha8 shuffle): its first `n` are a
/// random subset of size `n`, nested in `n`.
pub fn random_order(examples: &[usize], seed: u64) -> Vec<usize> {
    let mut order = examples.to_vec();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    order.shuffle(&mut rng);
    order
}

/// Vertices of the residual vectors: at most this many, evenly spaced, so that the residuals of
/// a large mesh (Miranda: 14,470 vertices x 20,000 examples) stay a fraction of the dataset.
pub const RESIDUAL_VERTICES: usize = 2048;

/// The primaries-only LBS residuals of the fit examples of `data`, shape `(K, R, 3)` row-major
/// (`R` vertices: all, or [`RESIDUAL_VERTICES`] evenly spaced ones), f32:
/// `r_ik = v_ik - sum_j w_ij S_jk u_i` with the weights over the `J` primaries fitted exactly on
/// all of `data`'s examples ([`crate::weights::solve_weights`]; Mukai 2015, "Linear Blend
/// Skinning (LBS)", the fit's first step). Returns the residuals and `R`.
pub fn lbs_residuals<S: Sample>(
    data: &FitData<'_, S>,
    weights: &WeightConfig,
) -> Result<(Vec<f32>, usize), FitError> {
    let jn = data.joint_count();
    let kn = data.example_count();
    if kn == 0 {
        return Err(FitError::TooFewExamples { what: "example selection", needed: 1, found: 0 });
    }
    let sol = crate::weights::solve_weights(data, &data.primary, jn, weights, None)?;
    let iv = data.vertex_count();
    let stride = iv.div_ceil(RESIDUAL_VERTICES).max(1);
    let rows: Vec<usize> = (0..iv).step_by(stride).collect();
    let r = rows.len();
    let u = &data.bind.positions;
    let mut out = vec![0.0f32; kn * r * 3];
    out.par_chunks_mut(r * 3).enumerate().for_each(|(kk, row)| {
        let s = data.primary_of(kk);
        for (ri, &i) in rows.iter().enumerate() {
            let mut p = nalgebra::Vector3::zeros();
            for (b, w) in sol.weights.vertex(i) {
                p += w * (s[b as usize] * nalgebra::Point3::from(u[i])).coords;
            }
            let e = data.position(kk, i) - p;
            row[3 * ri] = e.x as f32;
            row[3 * ri + 1] = e.y as f32;
            row[3 * ri + 2] = e.z as f32;
        }
    });
    Ok((out, r))
}

/// The first `n` examples (dataset indices, in the order chosen) of farthest-point sampling
/// on the primaries-only LBS residuals of `data`'s examples ([`lbs_residuals`],
/// [`farthest_point_rows`]). `n` is capped at the example count.
pub fn farthest_point_order<S: Sample>(
    data: &FitData<'_, S>,
    n: usize,
    weights: &WeightConfig,
) -> Result<Vec<usize>, FitError> {
    let (res, r) = lbs_residuals(data, weights)?;
    let rows = farthest_point_rows(&res, 3 * r, n);
    Ok(rows.into_iter().map(|kk| data.examples[kk]).collect())
}

/// Rows per parallel block of [`farthest_point_rows`] (fixed: the result never depends on the
/// thread count; each row's distance is its own sum in any case).
const FPS_CHUNK: usize = 64;

/// Farthest-point sampling (Gonzalez 1985) of the rows of `x`, shape `(K, dim)`: the first `n`
/// (capped at `K`) row indices in the order taken. The first is the row of largest norm; each
/// next is the row whose smallest squared Euclidean distance to the rows already taken is
/// largest. Ties go to the lowest index, so the order is deterministic. `O(n K dim)`.
pub fn farthest_point_rows(x: &[f32], dim: usize, n: usize) -> Vec<usize> {
    if dim == 0 {
        return Vec::new();
    }
    let kn = x.len() / dim;
    let n = n.min(kn);
    if n == 0 {
        return Vec::new();
    }
    let argmax = |d: &[f64]| -> usize {
        let mut best = 0;
        for (k, &v) in d.iter().enumerate() {
            if v > d[best] {
                best = k;
            }
        }
        best
    };
    let norms: Vec<f64> = x
        .par_chunks(dim)
        .map(|row| row.iter().map(|&a| (a as f64) * (a as f64)).sum::<f64>())
        .collect();
    let mut order = Vec::with_capacity(n);
    let mut taken = vec![false; kn];
    let mut near = vec![f64::INFINITY; kn];
    let mut next = argmax(&norms);
    while order.len() < n {
        order.push(next);
        taken[next] = true;
        if order.len() == n {
            break;
        }
        let c = &x[next * dim..(next + 1) * dim];
        near.par_chunks_mut(FPS_CHUNK).enumerate().for_each(|(b, d)| {
            for (o, dk) in d.iter_mut().enumerate() {
                let k = b * FPS_CHUNK + o;
                let row = &x[k * dim..(k + 1) * dim];
                let mut s = 0.0f64;
                for (a, b) in row.iter().zip(c) {
                    let e = (*a as f64) - (*b as f64);
                    s += e * e;
                }
                if s < *dk {
                    *dk = s;
                }
            }
        });
        let mut best: Option<usize> = None;
        for k in 0..kn {
            if !taken[k] && best.is_none_or(|b| near[k] > near[b]) {
                best = Some(k);
            }
        }
        next = best.expect("fewer taken than rows");
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig::ExampleStatus;

    fn dataset(statuses: &[(Role, bool, u32)]) -> Dataset {
        let spec = crate::synthetic::SyntheticSpec {
            examples: statuses.len(),
            ..crate::synthetic::SyntheticSpec::small()
        };
        let mut ds = crate::synthetic::make::<f32>(&spec).into_dataset();
        for (k, &(role, converged, inverted)) in statuses.iter().enumerate() {
            ds.roles[k] = role;
            ds.status[k] = ExampleStatus { converged, residual: 1e-6, iterations: 3, inverted };
        }
        ds
    }

    #[test]
    fn skips_not_converged_and_inverted_by_default_and_counts_them() {
        use Role::*;
        let ds = dataset(&[
            (Train, true, 0),
            (Train, false, 0),
            (Train, true, 5),
            (Train, false, 2),
            (Validation, false, 0),
            (Train, true, 0),
            (Test, true, 9),
        ]);
        let s = select_examples(&ds, Train, None, &ExampleFilter::default());
        assert_eq!(s.examples, vec![0, 5]);
        assert_eq!((s.considered, s.skipped_not_converged, s.skipped_inverted), (5, 2, 1));
        assert_eq!(s.skipped(), 3);
        assert!(s.summary().contains("skipped 2 not converged"), "{}", s.summary());

        let keep =
            ExampleFilter { keep_not_converged: true, keep_inverted: true, ..Default::default() };
        let s = select_examples(&ds, Train, None, &keep);
        assert_eq!(s.examples, vec![0, 1, 2, 3, 5]);
        assert_eq!((s.kept_not_converged, s.kept_inverted, s.skipped()), (2, 1, 0));

        let inv =
            ExampleFilter { keep_not_converged: false, keep_inverted: true, ..Default::default() };
        let s = select_examples(&ds, Train, Some(&[2, 3, 4, 6]), &inv);
        assert_eq!(s.examples, vec![2]);
        assert_eq!((s.considered, s.skipped_not_converged, s.kept_inverted), (2, 1, 1));
    }

    fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(f)
    }

    fn farthest(n: usize) -> ExampleFilter {
        ExampleFilter { select: n, ..Default::default() }
    }

    #[test]
    fn farthest_point_rows_on_a_line_and_ties_by_index() {
        // Points 0, 1, 2, 10 on a line: the largest norm first, then the farthest from it...
        let x = [0.0f32, 1.0, 2.0, 10.0];
        assert_eq!(farthest_point_rows(&x, 1, 4), vec![3, 0, 2, 1]);
        assert_eq!(farthest_point_rows(&x, 1, 2), vec![3, 0], "nested: a prefix");
        assert_eq!(farthest_point_rows(&x, 1, 9).len(), 4, "capped at the row count");
        // Equal rows and equal distances: the lowest index wins.
        let y = [1.0f32, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        assert_eq!(farthest_point_rows(&y, 2, 4), vec![0, 1, 3, 2]);
    }

    #[test]
    fn selection_is_deterministic_nested_and_thread_independent() {
        let spec = crate::synthetic::SyntheticSpec {
            helper: true,
            bulge: 0.3,
            examples: 50,
            ..crate::synthetic::SyntheticSpec::small()
        };
        let ds = crate::synthetic::make::<f32>(&spec).into_dataset();
        let w = WeightConfig::default();
        let run = |threads, n| {
            in_pool(threads, || choose_examples(&ds, Role::Train, None, &farthest(n), &w).unwrap())
        };
        let (a, b) = (run(1, 12), run(2, 12));
        assert_eq!(a, b, "1 and 2 threads choose the same examples");
        assert_eq!(a, run(2, 12), "the same twice");
        assert_eq!(a.examples.len(), 12);
        assert!(a.examples.windows(2).all(|p| p[0] < p[1]), "ascending, distinct");
        assert_eq!((a.selected_by, a.selected_from), (Some(SelectMethod::Farthest), 50));
        assert!(a.summary().contains("12 selected of 50 by farthest"), "{}", a.summary());
        let small = run(1, 5);
        assert!(small.examples.iter().all(|k| a.examples.contains(k)), "nested in n");
        // The order starts at the example of largest residual and is not the first n.
        assert_ne!(a.examples, (0..12).collect::<Vec<_>>());

        let data = FitData::with_examples(&ds, ds.with_role(Role::Train)).unwrap();
        let (res, r) = lbs_residuals(&data, &w).unwrap();
        let norm = |k: usize| res[k * 3 * r..(k + 1) * 3 * r].iter().map(|x| x * x).sum::<f32>();
        let first = farthest_point_order(&data, 1, &w).unwrap()[0];
        assert!((0..50).all(|k| norm(k) <= norm(first)), "starts at the largest residual");

        // Random: seeded, reproducible, and the seed matters.
        let rnd = |seed| {
            let f = ExampleFilter {
                select: 12,
                method: SelectMethod::Random,
                seed,
                ..Default::default()
            };
            choose_examples(&ds, Role::Train, None, &f, &w).unwrap().examples
        };
        assert_eq!(rnd(3), rnd(3));
        assert_ne!(rnd(3), rnd(4));
        assert_eq!(rnd(3).len(), 12);
    }

    #[test]
    fn select_larger_than_the_candidates_is_an_error_naming_the_key() {
        let ds =
            dataset(&[(Role::Train, true, 0), (Role::Train, false, 0), (Role::Train, true, 0)]);
        let w = WeightConfig::default();
        match choose_examples(&ds, Role::Train, None, &farthest(3), &w) {
            Err(FitError::Config { field, reason }) => {
                assert_eq!(field, "fitter.examples.select");
                assert!(reason.contains("asks for 3") && reason.contains("only 2"), "{reason}");
            }
            other => panic!("expected a configuration error, got {other:?}"),
        }
        let s = choose_examples(&ds, Role::Train, None, &farthest(2), &w).unwrap();
        assert_eq!(s.examples, vec![0, 2]);
        let all = choose_examples(&ds, Role::Train, None, &farthest(0), &w).unwrap();
        assert_eq!(all, select_examples(&ds, Role::Train, None, &ExampleFilter::default()));
    }

    #[test]
    fn a_selected_subset_of_exact_data_fits_to_zero_error() {
        use crate::synthetic::{make, SyntheticSpec};
        let quiet = &mut |_: &crate::IterationReport| {};
        // Plain LBS data: weights fitted on 8 selected of 40 examples reproduce all 40.
        let ds = make::<f32>(&SyntheticSpec::small()).into_dataset();
        let w = WeightConfig::default();
        let sel = choose_examples(&ds, Role::Train, None, &farthest(8), &w).unwrap();
        let data = FitData::with_examples(&ds, sel.examples.clone()).unwrap();
        let cfg = crate::FitConfig { helpers: 0, ..Default::default() };
        let fit = crate::fit_helpers(&data, &cfg, quiet).unwrap();
        let all = FitData::with_examples(&ds, ds.with_role(Role::Train)).unwrap();
        let e = crate::report::measure(&all, &all.primary, 3, &fit.rig.weights);
        let h = ds.bind.height();
        assert!(e.rmse < 1e-6 * h, "all 40 examples: rmse {} (height {h})", e.rmse);

        // One exact rigid helper: 1 helper fitted on 20 selected of 60 examples reaches ~0.
        let spec = SyntheticSpec { helper: true, examples: 60, ..SyntheticSpec::small() };
        let ds = make::<f32>(&spec).into_dataset();
        let sel = choose_examples(&ds, Role::Train, None, &farthest(20), &w).unwrap();
        let data = FitData::with_examples(&ds, sel.examples.clone()).unwrap();
        let cfg = crate::FitConfig { helpers: 1, ..Default::default() };
        let fit = crate::fit_helpers(&data, &cfg, quiet).unwrap();
        assert!(fit.report.rmse < 1e-6 * h, "selected subset: rmse {}", fit.report.rmse);
    }
}
