//! OBJ rest meshes: `rig::io::obj::parse_obj` (on the bytes as `read_obj` decodes them).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let text = String::from_utf8_lossy(data);
        let _ = rig::io::obj::parse_obj(Path::new("rest.obj"), &text);
    });
});
