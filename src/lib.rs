//! helperbones as a library: what the `helperbones` binary's commands and the `pipeline.toml`
//! runner share. Each command (`src/cmd/*.rs`) turns its flags into a config and calls the same
//! function the pipeline stage calls:
//!
//! - [`assemble`]: a dataset from the user's own examples (`dataset`);
//! - [`build_info`]: the build identity, SIMD level and CPU features recorded with outputs;
//! - [`engine`]: the resumable, shardable generation work folder (`generate`, `merge`);
//! - [`compare`]: the distance between two datasets' shapes of the same poses (`compare`);
//! - [`evaluate`]: held-out scoring written to a folder (`eval.json`, error maps);
//! - [`pipeline`]: the manifest, the content-keyed stage cache, `run.json`, `verify`, `study`;
//! - [`output`]: `--quiet`, progress bars and lines, lengths in mm for people;
//! - [`threads`]: the worker-thread rule of every command.
//!
//! The walk of a `[generator]` table: `pipeline::stages::generate` (or `cmd::generate`) ->
//! [`engine::generate`] -> `generator` (plan, solve) and `rig::io` (chunks, dataset writer).
pub mod assemble;
pub mod build_info;
pub mod bulge;
pub mod compare;
pub mod engine;
pub mod evaluate;
pub mod inspect;
pub mod output;
pub mod pipeline;
pub mod threads;
