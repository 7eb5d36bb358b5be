//! The pipeline: `pipeline.toml` chains the stages (generate, fit, controller, eval, export and
//! the optional study), caches each stage's output under the hash of its configuration and of its
//! inputs' hashes, records every run in `run.json` and can redo a run to check every hash.
//!
//! - [`manifest`]: the TOML manifest, one table per stage, errors that name the dotted key.
//! - [`cache`]: content-keyed stage outputs; a stage whose key and outputs are unchanged is skipped.
//! - [`stages`]: one small adapter per stage over the stage crates' library APIs.
//! - [`run`]: runs the stages in order and writes `run.json`.
//! - [`verify`]: redoes a recorded run in a temporary folder and compares every hash.
//! - [`dynamic`]: the dynamic (jiggle) controller of the controller stage, for clip datasets.
//! - [`study`]: error against the number of examples, per helper count; CSV + PNG + SVG.
pub mod cache;
pub mod dynamic;
pub mod manifest;
pub mod progress;
pub mod run;
pub mod stages;
pub mod study;
pub mod verify;

pub use manifest::Manifest;
pub use run::{run_pipeline, RunOptions};
