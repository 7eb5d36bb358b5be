//! `pipeline.toml`: `Manifest::parse` and `Manifest::validate` of the `helperbones` library
//! (`src/pipeline/manifest.rs`), and the stage records of a run folder's `.cache/`
//! (`helperbones::pipeline::cache::parse_record`), fed the same bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use helperbones::pipeline;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let _ = pipeline::cache::parse_record(data);
        if let Ok(text) = std::str::from_utf8(data) {
            let path = Path::new("pipeline.toml");
            if let Ok(m) = pipeline::manifest::Manifest::parse(text, path) {
                let _ = m.validate(path);
            }
        }
    });
});
