//! Example generation: sampling, TetGen, co-rotational FEM with muscles.
//!
//! [`generate::generate`] turns a [`config::GeneratorConfig`] into a [`rig::Dataset`]; the
//! kernels do no I/O and report progress through a callback.
// `!(x > 0.0)` is used on purpose: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod asset;
pub mod config;
pub mod fem;
pub mod generate;
pub mod muscles;
pub mod sampling;
pub mod tetgen;

pub use config::GeneratorConfig;
pub use generate::{generate, GenerateError};
