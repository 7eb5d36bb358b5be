//! `pipeline.toml`: `Manifest::parse` and `Manifest::validate` of the binary's
//! `src/pipeline/manifest.rs`. The binary has no library, so its `cmd` and `pipeline` modules
//! are compiled into this target at the crate root, where their `crate::` paths resolve as in
//! `src/main.rs`.
#![no_main]
#![allow(dead_code, unused_imports)]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

#[path = "../../src/cmd/mod.rs"]
mod cmd;
#[path = "../../src/pipeline/mod.rs"]
mod pipeline;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        if let Ok(text) = std::str::from_utf8(data) {
            let path = Path::new("pipeline.toml");
            if let Ok(m) = pipeline::manifest::Manifest::parse(text, path) {
                let _ = m.validate(path);
            }
        }
    });
});
