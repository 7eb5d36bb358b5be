//! Example generation: sampling, TetGen, co-rotational FEM with muscles.
//!
//! [`generate::generate`] turns a [`config::GeneratorConfig`] into a [`rig::Dataset`]; the
//! kernels do no I/O and report progress through a callback.
pub mod asset;
pub mod config;
pub mod fem;
pub mod generate;
pub mod muscles;
pub mod sampling;
pub mod tetgen;

pub use config::GeneratorConfig;
pub use generate::{generate, GenerateError};
