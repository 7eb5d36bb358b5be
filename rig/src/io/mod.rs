//! Readers and writers. Every reader checks counts, shapes, hashes and finite values and names
//! the file and field in its error; every writer writes to a temporary name and renames.
pub mod atomic;
pub mod blender;
pub mod chunks;
pub mod clip_poses;
pub mod controller_json;
pub mod dataset_dir;
pub mod fit_dir;
pub mod gltf;
pub mod input;
pub mod lock;
pub mod manifest;
pub mod maya;
pub mod npy;
pub mod obj;
pub mod png;
pub mod pointcache;
pub mod poses_csv;
pub mod rig_file;
pub mod sequence;
pub mod staged;
pub mod vat;
