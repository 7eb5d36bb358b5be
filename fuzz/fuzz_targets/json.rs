//! The JSON readers: `dataset.json` (`rig::io::manifest::parse_manifest`), `rig.json`
//! (`rig::io::rig_file::parse_rig`) and the controller sidecar
//! (`rig::io::controller_json::parse_sidecar_str`), a fit folder's `fit.json`
//! (`rig::io::fit_dir::parse_fit_record`) and an output folder's record
//! (`rig::io::staged::parse_marker`), all fed the same bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let _ = rig::io::manifest::parse_manifest(Path::new("dataset.json"), data);
        let _ = rig::io::rig_file::parse_rig(Path::new("rig.json"), data);
        let _ = rig::io::fit_dir::parse_fit_record(Path::new("fit.json"), data);
        let _ = rig::io::staged::parse_marker(data);
        if let Ok(text) = std::str::from_utf8(data) {
            let _ =
                rig::io::controller_json::parse_sidecar_str(text, Path::new("controllers.json"));
        }
    });
});
