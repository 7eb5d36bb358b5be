//! PC2 point caches: `rig::io::pointcache::parse_pc2`, and what it accepts is
//! written back the same byte for byte (`encode_pc2`).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let path = Path::new("cache.pc2");
        if let Ok(c) = rig::io::pointcache::parse_pc2(path, data) {
            let again = rig::io::pointcache::encode_pc2(path, &c).expect("a parsed cache encodes");
            assert!(again == data, "encode(parse(x)) != x");
        }
    });
});
