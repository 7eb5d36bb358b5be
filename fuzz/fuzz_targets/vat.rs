//! EXR shapes (`shapes.exr`, `errors.exr`): `rig::io::vat::parse_vat`.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let _ = rig::io::vat::parse_vat(Path::new("shapes.exr"), data);
    });
});
