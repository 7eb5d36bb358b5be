//! `helperbones compare A B`: how far apart the shapes of two datasets of the same poses are,
//! for instance the DragonLeg simulated on its own render surface against the same poses
//! simulated on a coarser tetrahedral mesh with the render vertices embedded (what embedding
//! costs), or one solver tolerance against another.
//!
//! For examples `k` and vertices `i` of the two datasets (positions `a_ki`, `b_ki`, the bind
//! positions plus the stored float32 offsets), with `e_ki = |a_ki - b_ki|`:
//!
//! ```text
//! RMSE = sqrt( sum_k sum_i e_ki^2 / (K I) ),   max = max_ki e_ki,   p95 = 95th percentile of e_ki
//! ```
//!
//! per role (train, validation, test) and over all examples. The datasets must be comparable:
//! the same vertex count and bind positions (within 1e-9 of the height), the same number of
//! examples with bit-identical poses and the same roles; anything else is an error that names
//! the first example, DOF or vertex that differs. Examples whose solve did not converge in
//! either dataset are counted apart and left out of the figures.
use rig::{Dataset, Role};
use serde::{Deserialize, Serialize};

/// Why two datasets cannot be compared.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum CompareError {
    /// The two meshes differ in size.
    #[error("vertex counts differ: {a} against {b}")]
    VertexCount { a: usize, b: usize },
    /// A bind vertex is not at the same place.
    #[error("bind vertex {vertex} differs by {distance:e} m (limit {limit:e} m): not the same render mesh")]
    Bind { vertex: usize, distance: f64, limit: f64 },
    /// The two datasets differ in example or DOF count.
    #[error("{what} differ: {a} against {b}")]
    Count { what: &'static str, a: usize, b: usize },
    /// An example's pose differs.
    #[error("example {example}: DOF {dof} is {a} against {b} (the poses must be the same)")]
    Pose { example: usize, dof: usize, a: f64, b: f64 },
    /// An example's role differs.
    #[error("example {example}: role {a} against {b}")]
    Role { example: usize, a: &'static str, b: &'static str },
}

/// The distances of one group of examples (metres).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Distances {
    /// Examples compared (both converged).
    pub examples: usize,
    /// Root mean square vertex distance.
    pub rmse: f64,
    /// 95th percentile of the vertex distances.
    pub p95: f64,
    /// Largest vertex distance.
    pub max: f64,
    /// Example (dataset index) and vertex of the largest distance; none when every distance is
    /// zero.
    pub argmax: Option<(usize, usize)>,
}

/// What [`compare`] finds: `compare.json`'s schema (lengths in metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// The bind mesh's height (its Y extent).
    pub height: f64,
    /// Vertices per example.
    pub vertices: usize,
    /// Every example where both solves converged.
    pub all: Distances,
    /// The training examples.
    pub train: Distances,
    /// The validation examples.
    pub validation: Distances,
    /// The test examples.
    pub test: Distances,
    /// Examples left out because a solve did not converge in A or B.
    pub not_converged: usize,
}

/// Checks that `a` and `b` hold the same poses on the same mesh (see the module doc).
pub fn check_comparable(a: &Dataset, b: &Dataset) -> Result<(), CompareError> {
    if a.vertex_count() != b.vertex_count() {
        return Err(CompareError::VertexCount { a: a.vertex_count(), b: b.vertex_count() });
    }
    let limit = 1e-9 * a.bind.height().max(1e-300);
    for (i, (p, q)) in a.bind.positions.iter().zip(&b.bind.positions).enumerate() {
        let distance = (p - q).norm();
        if !(distance <= limit) {
            return Err(CompareError::Bind { vertex: i, distance, limit });
        }
    }
    if a.example_count() != b.example_count() {
        let (a, b) = (a.example_count(), b.example_count());
        return Err(CompareError::Count { what: "example counts", a, b });
    }
    if a.dof_count() != b.dof_count() {
        return Err(CompareError::Count { what: "DOF counts", a: a.dof_count(), b: b.dof_count() });
    }
    for k in 0..a.example_count() {
        for (d, (&x, &y)) in a.pose(k).iter().zip(b.pose(k)).enumerate() {
            if x.to_bits() != y.to_bits() {
                return Err(CompareError::Pose { example: k, dof: d, a: x, b: y });
            }
        }
        if a.roles[k] != b.roles[k] {
            let (ra, rb) = (a.roles[k].as_str(), b.roles[k].as_str());
            return Err(CompareError::Role { example: k, a: ra, b: rb });
        }
    }
    Ok(())
}

/// The distances between the shapes of `a` and `b` (see the module doc).
pub fn compare(a: &Dataset, b: &Dataset) -> Result<Comparison, CompareError> {
    check_comparable(a, b)?;
    let n = a.vertex_count();
    // Per role: the squared distances of every vertex of every compared example, their sum,
    // the examples compared, and where the largest is with its square.
    #[derive(Default)]
    struct Group {
        sq: Vec<f64>,
        sum: f64,
        examples: usize,
        argmax: Option<(usize, usize)>,
        max2: f64,
    }
    let mut groups: [Group; 3] = Default::default();
    let mut not_converged = 0;
    for k in 0..a.example_count() {
        if !(a.status[k].converged && b.status[k].converged) {
            not_converged += 1;
            continue;
        }
        let g = &mut groups[role_index(a.roles[k])];
        g.examples += 1;
        let (oa, ob) = (a.offsets_of(k), b.offsets_of(k));
        for (i, (pa, pb)) in oa.chunks_exact(3).zip(ob.chunks_exact(3)).enumerate() {
            // Same bind: the distance is that of the offsets (in f64).
            let d2: f64 = pa.iter().zip(pb).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum();
            if d2 > g.max2 {
                g.argmax = Some((k, i));
                g.max2 = d2;
            }
            g.sum += d2;
            g.sq.push(d2);
        }
    }
    // The 95th percentile by selection (the square is monotone in the distance), no sort.
    let p95 = |sq: &mut [f64]| -> f64 {
        let at = ((0.95 * (sq.len() - 1) as f64).round() as usize).min(sq.len() - 1);
        sq.select_nth_unstable_by(at, f64::total_cmp).1.sqrt()
    };
    let stats = |sq: &mut [f64], sum: f64, examples: usize, argmax, max2: f64| {
        if sq.is_empty() {
            return Distances::default();
        }
        let rmse = (sum / sq.len() as f64).sqrt();
        Distances { examples, rmse, p95: p95(sq), max: max2.sqrt(), argmax }
    };
    let mut all_sq: Vec<f64> = groups.iter().flat_map(|g| g.sq.iter().copied()).collect();
    let best = groups.iter().max_by(|x, y| x.max2.total_cmp(&y.max2)).expect("three groups");
    let all = stats(
        &mut all_sq,
        groups.iter().map(|g| g.sum).sum(),
        groups.iter().map(|g| g.examples).sum(),
        best.argmax,
        best.max2,
    );
    drop(all_sq);
    let [train, validation, test] =
        groups.map(|mut g| stats(&mut g.sq, g.sum, g.examples, g.argmax, g.max2));
    Ok(Comparison {
        height: a.bind.height(),
        vertices: n,
        all,
        train,
        validation,
        test,
        not_converged,
    })
}

fn role_index(r: Role) -> usize {
    match r {
        Role::Train => 0,
        Role::Validation => 1,
        Role::Test => 2,
    }
}

/// The comparison as lines for people: one per group, in mm and % of the height.
pub fn table(c: &Comparison) -> Vec<String> {
    use crate::output::{mm, mm_of_height};
    let mut lines = Vec::new();
    for (name, d) in
        [("all", &c.all), ("train", &c.train), ("validation", &c.validation), ("test", &c.test)]
    {
        if d.examples == 0 {
            continue;
        }
        let at = d.argmax.map(|(k, i)| format!(" (example {k}, vertex {i})")).unwrap_or_default();
        lines.push(format!(
            "{name:>10}: {} examples, RMSE {}, p95 {}, max {}{at}",
            d.examples,
            mm_of_height(d.rmse, c.height),
            mm(d.p95),
            mm(d.max)
        ));
    }
    if c.not_converged > 0 {
        lines.push(format!("{} examples left out: not converged in A or B", c.not_converged));
    }
    lines
}
