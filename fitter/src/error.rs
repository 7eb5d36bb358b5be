//! [`FitError`]: every error of the fitter, naming what is wrong and where.

/// Errors of the fitter: each names what is wrong and where (the example, the vertex, the
/// dotted configuration key).
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum FitError {
    #[error("{what}: need at least {needed} fit examples, found {found}")]
    TooFewExamples { what: &'static str, needed: usize, found: usize },
    #[error("influences per vertex (K) must be at least 1, found {0}")]
    ZeroInfluences(usize),
    #[error("{helpers} helpers requested but the mesh has only {vertices} vertices")]
    TooManyHelpers { helpers: usize, vertices: usize },
    #[error("{bones} bones requested but the mesh has only {vertices} vertices")]
    TooManyBones { bones: usize, vertices: usize },
    #[error("plain decomposition needs at least 1 bone, found 0")]
    ZeroBones,
    #[error("example {example}, vertex {vertex}: position is not finite")]
    NonFinite { example: usize, vertex: usize },
    #[error("rest vertex {vertex}: position is not finite")]
    NonFiniteRest { vertex: usize },
    #[error("the skeleton has no DOF: the primary transforms cannot vary")]
    NoDof,
    #[error("the skeleton has no joint")]
    NoJoint,
    #[error("the mesh has no vertex")]
    NoVertex,
    #[error("{what}: expected {expected}, found {found}")]
    Shape { what: String, expected: usize, found: usize },
    #[error("example {example}: index out of range ({count} examples)")]
    ExampleIndex { example: usize, count: usize },
    #[error("example {example}: {message}")]
    Pose { example: usize, message: String },
    /// A configuration value out of range. `field` is its dotted key as `pipeline.toml` spells
    /// it (`fitter.tolerance`, `controller.path_length`, `fitter.weights.smoothness`; the
    /// skeleton-free decomposition's keys start with `decompose.`).
    #[error("invalid configuration: {field}: {reason}")]
    Config { field: String, reason: String },
    /// An input that is not configuration is invalid: `what` names it (`skeleton`, `rig`,
    /// `previous weights`, ...), `reason` says why.
    #[error("invalid {what}: {reason}")]
    Input { what: &'static str, reason: String },
    #[error("the fit produced a non-finite value at {0}")]
    Diverged(String),
}

impl FitError {
    /// A [`FitError::Config`] for the dotted key `field`.
    pub fn config(field: impl Into<String>, reason: impl Into<String>) -> FitError {
        FitError::Config { field: field.into(), reason: reason.into() }
    }
}
