//! Skinned glTF/GLB meshes (a user's asset, a dataset's `bind.glb`):
//! `rig::io::gltf::parse_skinned` (through the same container reader as `glb`). The path is in a folder that does not exist, so external
//! buffer URIs fail to open instead of reading files of this machine.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let _ = rig::io::gltf::parse_skinned(Path::new("/nonexistent-fuzz-dir/bind.glb"), data);
    });
});
