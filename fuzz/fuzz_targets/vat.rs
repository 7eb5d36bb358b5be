//! EXR shapes (`shapes.exr`, `errors.exr`): `rig::io::vat::parse_vat`, and the dataset
//! reader's `parse_vat_expecting` (header checked against the manifest's counts first).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let p = Path::new("shapes.exr");
        let _ = rig::io::vat::parse_vat(p, data);
        let _ = rig::io::vat::parse_vat_expecting(p, data, 7, 3);
        let _ = rig::io::vat::parse_vat_expecting(p, data, 8200, 1);
    });
});
