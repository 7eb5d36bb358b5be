//! Fit configurations: plain structs with `Default`, every field documented with its default.
use crate::FitError;
use serde::{Deserialize, Serialize};

/// The per-vertex weight solve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WeightConfig {
    /// `K`: at most this many non-zero weights per vertex (engines take 4). Default 4.
    pub influences: usize,
    /// Laplacian smoothness: adds `smoothness * tr(G_i) / B * |w_i - mean of the 1-ring's
    /// previous weights|^2` to vertex `i`'s least squares (`G_i` its Gram matrix over `B` bones),
    /// a Jacobi form of Dem Bones' `weightsSmooth` (whose default is 1e-4). 0 turns it off, which
    /// minimises the reconstruction error exactly. Default 0.
    pub smoothness: f64,
}

impl Default for WeightConfig {
    fn default() -> Self {
        WeightConfig { influences: 4, smoothness: 0.0 }
    }
}

impl WeightConfig {
    /// Checks the values, naming a bad one `weights.<key>`.
    pub fn validate(&self) -> Result<(), FitError> {
        self.validate_at("weights")
    }

    /// [`Self::validate`] for the table at the dotted key `table` (`fitter.weights`,
    /// `controller.weights`): a bad value is named `<table>.<key>`.
    pub fn validate_at(&self, table: &str) -> Result<(), FitError> {
        if self.influences == 0 {
            return Err(FitError::ZeroInfluences(0));
        }
        if !(self.smoothness.is_finite() && self.smoothness >= 0.0) {
            return Err(FitError::config(
                format!("{table}.smoothness"),
                format!("must be finite and >= 0, found {}", self.smoothness),
            ));
        }
        Ok(())
    }
}

/// Extended SSDR with helper bones ([`crate::fit_helpers`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitConfig {
    /// `H`: helper bones to insert. Default 4.
    pub helpers: usize,
    /// Cap on the alternations (transforms, then weights) after the last insertion. Default 20.
    pub iterations: usize,
    /// Cap on the alternations after each earlier insertion. Default 5.
    pub insert_iterations: usize,
    /// A stage stops when the relative RMSE improvement of an iteration falls below this.
    /// Default 1e-3.
    pub tolerance: f64,
    /// Gauss-Seidel sweeps over the helpers per transform update (one when no two helpers
    /// share a vertex). Default 2.
    pub transform_sweeps: usize,
    /// Seed-region size for meshes without triangles: the worst vertex and its nearest
    /// neighbours (with triangles the 1-ring is used). Default 6.
    pub seed_neighbours: usize,
    /// A vertex considers helper `h` only within this many 1-ring steps (nearest-neighbour
    /// steps without triangles) of the vertices `h` already influences or of its seed region;
    /// the reach is renewed every iteration, so a helper's influence can spread. Default 2.
    pub helper_reach: usize,
    /// After each alternation, try a step `beta` times as long along the transforms' update
    /// (weights re-solved, kept only if the error falls; `beta` doubles on success up to 64 and
    /// halves on failure down to 1.5). Default true.
    pub extrapolate: bool,
    /// Candidate regions tried per helper insertion: the worst vertex's seed region, then the
    /// worst outside it and its 1-ring, and so on; each gets the insertion's fit stage and the
    /// one of lowest training RMSE is kept ([`crate::insertion::plan_insertions`]). 1 is Mukai
    /// 2015's insertion at the worst vertex; `c` costs about `c` times the insertion stages.
    /// Not serialised at its default. Default: 1.
    #[serde(skip_serializing_if = "is_one")]
    pub insertion_candidates: usize,
    /// How an insertion with several candidates keeps one: `"train"`, the lowest training RMSE
    /// of the fit stage (free helper transforms); `"validation"`, the lowest RMSE on the
    /// dataset's validation examples of the rig with a quick controller (the controller
    /// stage's regression with its default settings and no weight refit,
    /// [`crate::ssdr::ValidationSet`]), that is, what the finished rig does on poses it was not
    /// fitted to. Needs validation examples; no effect with one candidate. Not serialised at
    /// its default. Default: `"train"`.
    #[serde(skip_serializing_if = "InsertionChoice::is_train")]
    pub insertion_choice: InsertionChoice,
    /// The weight solve (its `influences` is the CLI's `--influences`).
    pub weights: WeightConfig,
    /// Which training examples to fit, by the generator's status: by default those that did
    /// not converge or have inverted elements are skipped ([`crate::select`]). Applied by
    /// the callers that hold a dataset (the CLI and the pipeline), not by
    /// [`crate::fit_helpers`], which fits the examples it is given. Default: skip both.
    pub examples: crate::select::ExampleFilter,
    /// Keep the artist's skin (`fit --keep-skin FILE`): the skinned glTF whose primaries'
    /// weights are kept fixed, helpers correcting only the residual
    /// ([`crate::fit_helpers_keep_skin`]); a relative path is resolved against the manifest's
    /// folder. Read by the callers that hold a dataset (the CLI and the pipeline), like
    /// `examples`. Not serialised when absent. Default: none (every weight is fitted).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub keep_skin: Option<String>,
    /// The helpers' transform per example: `"rigid"` (rotation and translation, Mukai 2015) or
    /// `"similarity"` (also one uniform scale `s` per helper and example, Umeyama 1991,
    /// clamped to [`SCALE_RANGE`]; the controller then regresses `ln s` as a seventh channel).
    /// Not written to a manifest at its default, so rigid runs keep their bytes and cache keys.
    /// Default "rigid".
    #[serde(skip_serializing_if = "HelperTransform::is_rigid")]
    pub helper_transform: HelperTransform,
}

/// The family of a helper's per-example transform ([`FitConfig::helper_transform`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HelperTransform {
    /// Rotation and translation.
    #[default]
    Rigid,
    /// Rotation, translation and one uniform scale `s` in [`SCALE_RANGE`].
    Similarity,
}

impl HelperTransform {
    /// `true` for [`HelperTransform::Rigid`].
    pub fn is_rigid(&self) -> bool {
        *self == HelperTransform::Rigid
    }
}

/// How an insertion with several candidate regions keeps one ([`FitConfig::insertion_choice`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InsertionChoice {
    /// The lowest training RMSE of the candidate's fit stage.
    #[default]
    Train,
    /// The lowest validation RMSE of the rig with quick controllers.
    Validation,
}

impl InsertionChoice {
    /// `true` for [`InsertionChoice::Train`].
    pub fn is_train(&self) -> bool {
        *self == InsertionChoice::Train
    }
}

/// The bounds `[s_min, s_max]` a similarity helper's scale is clamped to in every fit step
/// (the exact constrained minimiser: the objective is a convex quadratic in `s` for fixed
/// rotation). A helper that would need more than a factor 4 is not a helper bone.
pub const SCALE_RANGE: [f64; 2] = [0.25, 4.0];

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            helpers: 4,
            iterations: 20,
            insert_iterations: 5,
            tolerance: 1e-3,
            transform_sweeps: 2,
            seed_neighbours: 6,
            helper_reach: 2,
            extrapolate: true,
            insertion_candidates: 1,
            insertion_choice: InsertionChoice::Train,
            weights: WeightConfig::default(),
            examples: crate::select::ExampleFilter::default(),
            keep_skin: None,
            helper_transform: HelperTransform::Rigid,
        }
    }
}

impl FitConfig {
    /// Checks the values the fit would refuse; a bad one is named by its dotted key in
    /// `pipeline.toml`'s `[fitter]` table (`fitter.tolerance`, `fitter.weights.smoothness`).
    pub fn validate(&self) -> Result<(), FitError> {
        self.weights.validate_at("fitter.weights")?;
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(FitError::config(
                "fitter.tolerance",
                format!("must be finite and >= 0, found {}", self.tolerance),
            ));
        }
        if self.transform_sweeps == 0 {
            return Err(FitError::config("fitter.transform_sweeps", "must be at least 1"));
        }
        if self.keep_skin.as_deref().is_some_and(|p| p.trim().is_empty()) {
            return Err(FitError::config(
                "fitter.keep_skin",
                "is empty: name the artist's skinned glTF, or leave the key out",
            ));
        }
        if self.insertion_candidates == 0 {
            return Err(FitError::config("fitter.insertion_candidates", "must be at least 1"));
        }
        Ok(())
    }
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

/// Plain skinning decomposition ([`crate::decompose()`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DecomposeConfig {
    /// `B`: bones, all free. Default 10.
    pub bones: usize,
    /// Cap on the alternations (transforms, then weights). Default 30 (as Dem Bones' nIters).
    pub iterations: usize,
    /// Stop when the relative RMSE improvement of an iteration falls below this. Default 1e-5.
    pub tolerance: f64,
    /// Gauss-Seidel sweeps over the bones per transform update. Default 2.
    pub transform_sweeps: usize,
    /// Iterations of the rigid k-means initialisation. Default 8.
    pub init_iterations: usize,
    /// Extrapolated steps along the transforms' update, as [`FitConfig::extrapolate`]. With
    /// every bone free plain alternation does as well per second. Default false.
    pub extrapolate: bool,
    /// The weight solve.
    pub weights: WeightConfig,
}

impl Default for DecomposeConfig {
    fn default() -> Self {
        DecomposeConfig {
            bones: 10,
            iterations: 30,
            tolerance: 1e-5,
            transform_sweeps: 2,
            init_iterations: 8,
            extrapolate: false,
            weights: WeightConfig::default(),
        }
    }
}

impl DecomposeConfig {
    /// Checks the values the decomposition would refuse; a bad one is named
    /// `decompose.<key>`.
    pub fn validate(&self) -> Result<(), FitError> {
        self.weights.validate_at("decompose.weights")?;
        if self.bones == 0 {
            return Err(FitError::ZeroBones);
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(FitError::config(
                "decompose.tolerance",
                format!("must be finite and >= 0, found {}", self.tolerance),
            ));
        }
        if self.transform_sweeps == 0 {
            return Err(FitError::config("decompose.transform_sweeps", "must be at least 1"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::ControllerConfig;

    fn field(r: Result<(), FitError>) -> String {
        match r {
            Err(FitError::Config { field, .. }) => field,
            other => panic!("expected a configuration error, got {other:?}"),
        }
    }

    /// Every configuration error names the dotted key of `pipeline.toml`.
    #[test]
    fn validate_names_the_dotted_key() {
        FitConfig::default().validate().unwrap();
        ControllerConfig::default().validate().unwrap();
        DecomposeConfig::default().validate().unwrap();
        let fit = |f: &dyn Fn(&mut FitConfig)| {
            let mut c = FitConfig::default();
            f(&mut c);
            field(c.validate())
        };
        assert_eq!(fit(&|c| c.tolerance = f64::NAN), "fitter.tolerance");
        assert_eq!(fit(&|c| c.transform_sweeps = 0), "fitter.transform_sweeps");
        assert_eq!(fit(&|c| c.insertion_candidates = 0), "fitter.insertion_candidates");
        assert_eq!(fit(&|c| c.weights.smoothness = -1.0), "fitter.weights.smoothness");
        assert_eq!(fit(&|c| c.keep_skin = Some(" ".into())), "fitter.keep_skin");
        let ctl = |f: &dyn Fn(&mut ControllerConfig)| {
            let mut c = ControllerConfig::default();
            f(&mut c);
            field(c.validate())
        };
        assert_eq!(ctl(&|c| c.path_length = 0), "controller.path_length");
        assert_eq!(ctl(&|c| c.lambda_min_ratio = 1.0), "controller.lambda_min_ratio");
        assert_eq!(ctl(&|c| c.selection_tolerance = -1.0), "controller.selection_tolerance");
        assert_eq!(ctl(&|c| c.lasso.max_sweeps = 0), "controller.lasso.max_sweeps");
        assert_eq!(ctl(&|c| c.lasso.tolerance = f64::NAN), "controller.lasso.tolerance");
        assert_eq!(ctl(&|c| c.weights.smoothness = f64::INFINITY), "controller.weights.smoothness");
        let d = DecomposeConfig { tolerance: -1.0, ..DecomposeConfig::default() };
        assert_eq!(field(d.validate()), "decompose.tolerance");
        let w = WeightConfig { influences: 0, ..WeightConfig::default() };
        assert_eq!(w.validate(), Err(FitError::ZeroInfluences(0)));
        let e = FitError::config("fitter.tolerance", "must be finite and >= 0, found NaN");
        assert_eq!(
            e.to_string(),
            "invalid configuration: fitter.tolerance: must be finite and >= 0, found NaN"
        );
    }
}
