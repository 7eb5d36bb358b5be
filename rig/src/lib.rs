//! # rig: the shared data model and file formats of helperbones
//!
//! Symbols, declared once and used in every crate of the workspace (after Dem Bones and
//! Mukai 2015):
//!
//! | symbol | meaning | count |
//! |---|---|---|
//! | `i` | vertex of the bind mesh | `I` = `Mesh::vertex_count()` |
//! | `j` | skinning bone: the primary joints `0..J` first, then the helpers `J..J+H` | `J + H` |
//! | `k` | example (a pose and its deformed shape; a frame of a mesh sequence) | `K` |
//! | `h` | helper bone | `H` |
//! | `d` | primary DOF channel (`knee.rotateX`, ...) | `D` |
//!
//! `u_i` is the bind position of vertex `i`, `v_ik` its position in example `k`, `theta_kd` the
//! value of DOF `d` in example `k` (radians), `S_jk` the rest-to-pose transform of bone `j` in
//! example `k`. Arrays are flat and row-major; every doc comment gives the shape, e.g.
//! `(K, I, 3)` means index `(k * I + i) * 3 + c`.
//!
//! Units: metres, radians in memory (degrees in files that users edit), Y up.
//!
//! This crate does no FEM and no fitting. Numeric code here never does I/O; readers and
//! writers live in [`io`].

pub mod dataset;
pub mod dress;
pub mod dynamic;
pub mod error;
pub mod io;
pub mod mesh;
pub mod model;
pub mod render;
pub mod runtime;
pub mod skeleton;
/// Test fixtures and finite-difference checks (cargo feature `testing`).
#[cfg(any(test, feature = "testing"))]
pub mod testing;

pub use dataset::{
    ClipRef, Dataset, ExampleStatus, MeshSequence, Provenance, Role, Sequence, SolvedPose,
};
pub use dynamic::{ChannelRef, DynamicController, DynamicInput, DynamicState};
pub use error::{error_chain, FormatError, ModelError};
pub use mesh::Mesh;
pub use model::{Controller, HelperBone, PolyTerm, Rig, SparseWeights};
pub use skeleton::{Channel, Dof, Joint, Skeleton};

/// Tool version written into every manifest.
pub const TOOL_VERSION: &str = env!("CARGO_PKG_VERSION");
