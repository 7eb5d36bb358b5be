//! Which examples of a dataset a fit uses, by the generator's per-example status.
//!
//! The generator records for every example `k` whether its quasi-static solve converged (and
//! its residual) and how many elements ended inverted (`det F <= 0`). An example that did not
//! converge is not an equilibrium shape; one with inverted elements has tissue folded through
//! itself. By default a fit skips both kinds among its training examples and says how many it
//! skipped ([`Selection`]); [`ExampleFilter`] keeps them when told to. Validation and test
//! examples are measurements and are never filtered here.
use rig::{Dataset, Role};
use serde::{Deserialize, Serialize};

/// Which training examples a fit takes (`[fitter.examples]` in `pipeline.toml`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExampleFilter {
    /// Also fit examples whose FEM solve did not converge. Default false.
    pub keep_not_converged: bool,
    /// Also fit examples with inverted elements. Default false.
    pub keep_inverted: bool,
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

        let keep = ExampleFilter { keep_not_converged: true, keep_inverted: true };
        let s = select_examples(&ds, Train, None, &keep);
        assert_eq!(s.examples, vec![0, 1, 2, 3, 5]);
        assert_eq!((s.kept_not_converged, s.kept_inverted, s.skipped()), (2, 1, 0));

        let inv = ExampleFilter { keep_not_converged: false, keep_inverted: true };
        let s = select_examples(&ds, Train, Some(&[2, 3, 4, 6]), &inv);
        assert_eq!(s.examples, vec![2]);
        assert_eq!((s.considered, s.skipped_not_converged, s.kept_inverted), (2, 1, 1));
    }
}
