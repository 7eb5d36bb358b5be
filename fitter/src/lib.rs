//! # fitter: extended SSDR with helper bones, plain skinning decomposition, LASSO controllers
//!
//! Symbols as in the `rig` crate: `i` vertex, `j` bone (primaries `0..J`, then helpers
//! `J..J+H`), `k` example, `h` helper, `d` DOF. `S_jk` is the rest-to-pose transform of bone `j`
//! in example `k`.
//!
//! The model (Mukai 2015, extending Le & Deng 2012): minimise over the fit examples
//! `sum_k sum_i | v_ik - sum_j w_ij S_jk u_i |^2` with `w_ij >= 0`, `sum_j w_ij = 1`, at most `K`
//! non-zeros per vertex. Primary transforms come from forward kinematics and stay locked;
//! helper transforms are free rigid transforms. Block coordinate descent:
//! [`transforms`] (weighted Procrustes per helper and example, Gauss-Seidel over helpers, from
//! per-bone-pair moment sums), [`weights`] (the per-vertex normal equations) and
//! [`simplex_qp`] (their exact simplex-constrained solution by an active-set method, `K`
//! influences chosen by backward elimination), [`insertion`] (a new helper at the worst vertex
//! and its 1-ring). [`ssdr::fit_helpers`] drives it;
//! [`decompose::decompose`] is the skeleton-free variant (Dem Bones' job).
//!
//! Example positions are stored as `f32` (or `f64` for exactness tests, see [`Sample`]) and
//! every accumulation is in `f64`. Parallel loops run over fixed-size chunks whose results are
//! combined in order, so the output is bit-identical for any thread count.
pub mod affine;
pub mod config;
pub mod controller;
pub mod data;
pub mod decompose;
pub mod dynamic;
pub mod error;
pub mod eval;
pub mod features;
pub mod insertion;
pub mod kabsch;
pub mod keep_skin;
pub mod lasso;
pub mod psd;
pub mod report;
pub mod select;
pub mod simplex_qp;
pub mod ssdr;
pub mod synthetic;
pub mod transforms;
pub mod weights;

pub use config::{DecomposeConfig, FitConfig, InsertionChoice, WeightConfig};
pub use data::{FitData, Sample};
pub use decompose::{decompose, Decomposition};
pub use error::FitError;
pub use keep_skin::{map_artist_skin, ArtistSkin, KeepSkinReport, VertexMapping};
pub use report::{CandidateReport, FitReport, IterationReport, StageReport, StopReason};
pub use select::{select_examples, ExampleFilter, Selection};
pub use ssdr::{
    fit_helpers, fit_helpers_keep_skin, fit_helpers_validated, HelperFit, ValidationSet,
};
