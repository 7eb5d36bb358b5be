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
    /// Displays the path only: the OS error is the `source`, so a printed error chain (the
    /// CLI's error line, `anyhow`'s `{:#}`) shows it once, as `PATH: OS error`.
    #[error("{path}")]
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

/// An error and its causes on one line, `A: B: C`, each text once (a cause whose text the line
/// already ends with is not repeated): for messages built from an error, so that the OS's
/// reason (`No space left on device`) is never dropped.
pub fn error_chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut line = String::new();
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(c) = cur {
        let text = c.to_string();
        if !line.ends_with(&text) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&text);
        }
        cur = c.source();
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn io_error_shows_its_os_error_once_in_a_chain() {
        let e = FormatError::io(
            "/no/such/dataset.json",
            std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory"),
        );
        assert_eq!(e.to_string(), "/no/such/dataset.json");
        assert_eq!(e.source().map(|s| s.to_string()).as_deref(), Some("No such file or directory"));
        let chain = anyhow_like(&e);
        assert_eq!(chain, "/no/such/dataset.json: No such file or directory");
    }

    #[test]
    fn a_full_disk_says_so() {
        let e = FormatError::io(
            "/out/ds.partial/chunk-000003.bin",
            std::io::Error::from_raw_os_error(28),
        );
        let line = error_chain(&e);
        assert!(
            line.starts_with("/out/ds.partial/chunk-000003.bin: No space left on device"),
            "{line}"
        );
    }

    /// The chain joined by ": " (what the CLI's error line and `anyhow`'s `{:#}` print).
    fn anyhow_like(e: &FormatError) -> String {
        let mut parts = vec![e.to_string()];
        let mut cur = e.source();
        while let Some(s) = cur {
            parts.push(s.to_string());
            cur = s.source();
        }
        parts.join(": ")
    }
}
