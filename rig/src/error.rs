//! Errors of the data model (validation) and of the file formats (I/O).
use std::path::PathBuf;

/// A model that does not hold together: each variant names the element that fails.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelError {
    #[error("joint {joint} ({name}): parent {parent} must come before it")]
    JointOrder { joint: usize, name: String, parent: usize },
    #[error("joint names must be unique: {0:?} appears twice")]
    DuplicateJoint(String),
    #[error("DOF {dof} ({name}): lower limit {lower} > upper limit {upper}")]
    DofLimits { dof: usize, name: String, lower: f64, upper: f64 },
    #[error("DOF {dof}: joint index {joint} out of range ({joints} joints)")]
    DofJoint { dof: usize, joint: usize, joints: usize },
    #[error("pose has {found} values, the skeleton has {expected} DOFs")]
    PoseLength { expected: usize, found: usize },
    #[error("triangle {triangle}: vertex index {index} out of range ({vertices} vertices)")]
    TriangleIndex { triangle: usize, index: u32, vertices: usize },
    #[error("triangle {triangle} is degenerate (repeats vertex {vertex})")]
    DegenerateTriangle { triangle: usize, vertex: u32 },
    #[error("vertex {vertex}: position is not finite")]
    NonFinitePosition { vertex: usize },
    #[error("edge ({a}, {b}) is used by {count} triangles (a closed manifold needs exactly 2)")]
    NonManifoldEdge { a: u32, b: u32, count: usize },
    #[error("edge ({a}, {b}) is oriented the same way by two triangles (inconsistent winding)")]
    InconsistentWinding { a: u32, b: u32 },
    #[error("vertex {vertex} is not used by any triangle")]
    IsolatedVertex { vertex: usize },
    #[error("vertex {vertex}: its triangle fan is not a single disc (non-manifold vertex)")]
    NonManifoldVertex { vertex: usize },
    #[error("{what}: expected {expected}, found {found}")]
    Count { what: String, expected: usize, found: usize },
    #[error("{0}")]
    Invalid(String),
}

/// An error reading or writing a file: always names the file, and the field or element.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// `field` names the JSON key, CSV column, EXR attribute, glTF accessor, ... that is wrong.
    #[error("{path}: {field}: {message}")]
    Field { path: PathBuf, field: String, message: String },
    #[error("{path}: {source}")]
    Model { path: PathBuf, source: ModelError },
}

impl FormatError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        FormatError::Io { path: path.into(), source }
    }
    pub fn field(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        FormatError::Field { path: path.into(), field: field.into(), message: message.into() }
    }
    pub fn model(path: impl Into<PathBuf>, source: ModelError) -> Self {
        FormatError::Model { path: path.into(), source }
    }
}
