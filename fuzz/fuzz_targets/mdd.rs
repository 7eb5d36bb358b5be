//! MDD point caches: `rig::io::pointcache::parse_mdd`, and what it accepts is
//! written back the same byte for byte (`encode_mdd`).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    common::check(|| {
        let path = Path::new("cache.mdd");
        if let Ok(c) = rig::io::pointcache::parse_mdd(path, data) {
            let again = rig::io::pointcache::encode_mdd(path, &c).expect("a parsed cache encodes");
            assert!(again == data, "encode(parse(x)) != x");
        }
    });
});
