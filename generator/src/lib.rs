//! Example generation: sampling, TetGen, co-rotational FEM with muscles.
//!
//! A [`config::GeneratorConfig`] (checked by [`GeneratorConfig::validate`]) becomes a
//! [`rig::Dataset`] in four steps of [`generate`]: [`generate::prepare`] (asset, TetGen, FEM
//! set-up), [`generate::plan`] (the poses and their chunks), [`generate::solve_chunks`] (the
//! quasi-static solves, in parallel, resumable chunk by chunk) and [`generate::assemble`]. The
//! kernels do no I/O and report progress through a callback; the binary's work folder keeps the
//! finished chunks.
// `!(x > 0.0)` is used on purpose: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod asset;
pub mod body;
pub mod clips;
pub mod config;
pub mod embed;
pub mod envelope;
pub mod fem;
pub mod generate;
pub mod muscles;
pub mod sampling;
pub mod tetgen;

pub use config::{GeneratorConfig, SamplingMode};
pub use generate::GenerateError;
