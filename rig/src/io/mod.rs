//! Readers and writers. Every reader checks counts, shapes, hashes and finite values and names
//! the file and field in its error; every writer writes to a temporary name and renames.
pub mod atomic;
pub mod controller_json;
pub mod glb;
pub mod gltf_export;
pub mod maya;
pub mod npy;
pub mod obj;
pub mod png;
pub mod sequence;
pub mod vat;
pub mod gltf;
pub mod rig_file;
