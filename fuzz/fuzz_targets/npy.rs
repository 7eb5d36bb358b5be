//! NPY frames of a mesh sequence: `rig::io::npy::parse_npy_array_f32`.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let _ = rig::io::npy::parse_npy_array_f32(Path::new("frames.npy"), data);
    });
});
