//! Readers and writers. Every reader checks counts, shapes, hashes and finite values and names
//! the file and field in its error; every writer writes to a temporary name and renames.
pub mod atomic;
pub mod glb;
pub mod png;
