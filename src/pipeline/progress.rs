//! Progress of a long stage: [`crate::output::bar`] and [`crate::output::spinner`] (an indicatif
//! bar with the total and ETA on a terminal; nothing when standard error is not a terminal or
//! under `--quiet`, where the stage's start and end lines are the record).
pub use crate::output::{bar, spinner};
