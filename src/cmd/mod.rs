//! One module per subcommand: `Args` (clap derive) and `run`, which turns the flags into a
//! config and calls the library function the pipeline stage calls (`helperbones::...`).
pub mod compare;
pub mod controller;
pub mod dataset;
pub mod eval;
pub mod export;
pub mod fit;
pub mod generate;
pub mod inspect;
pub mod merge;
pub mod render;
pub mod run;
pub mod study;
pub mod verify;
pub mod view;
