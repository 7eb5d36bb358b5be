//! `poses.csv`: `rig::io::poses_csv::parse_poses_csv` (on the bytes as `read_poses_csv` decodes
//! them).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        if let Ok(text) = std::str::from_utf8(data) {
            let _ = rig::io::poses_csv::parse_poses_csv(Path::new("poses.csv"), text);
        }
    });
});
