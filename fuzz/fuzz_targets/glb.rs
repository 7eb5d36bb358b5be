//! GLB container and accessors (`rig::io::glb::parse_glb`, `accessor_f32`/`accessor_u32`) and
//! the exported rig reader built on them (`rig::io::gltf_export::parse_exported_glb`).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let path = Path::new("rig.glb");
        if let Ok(glb) = rig::io::glb::parse_glb(path, data) {
            let n = glb.json.get("accessors").and_then(|a| a.as_array()).map_or(0, |a| a.len());
            for i in 0..n.min(16) {
                let _ = glb.accessor_f32(i);
                let _ = glb.accessor_u32(i);
            }
        }
        let _ = rig::io::gltf_export::parse_exported_glb(path, data);
    });
});
