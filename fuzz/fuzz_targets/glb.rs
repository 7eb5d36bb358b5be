//! The glTF container and its accessors (`rig::io::gltf::container::parse`,
//! `accessor`/`accessor_f32`/`accessor_u32`) and the exported rig reader built on it
//! (`rig::io::gltf::export::parse_exported_glb`). The path is in a folder that does not exist,
//! so external buffer URIs fail to open instead of reading files of this machine.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let path = Path::new("/nonexistent-fuzz-dir/rig.glb");
        if let Ok(c) = rig::io::gltf::container::parse(path, data) {
            let n = c.json.get("accessors").and_then(|a| a.as_array()).map_or(0, |a| a.len());
            for i in 0..n.min(16) {
                if let Ok(a) = c.accessor(i) {
                    let _ = (a.floats(true), a.unsigned());
                }
                let _ = c.accessor_f32(i);
                let _ = c.accessor_u32(i);
            }
        }
        let _ = rig::io::gltf::export::parse_exported_glb(path, data);
    });
});
