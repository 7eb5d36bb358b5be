//! A rig without dynamic controllers keeps the bytes of its exports (issue #18: the dynamic
//! helpers are written only when `rig.dynamics` is non-empty): the sha256 of the sidecar, the
//! GLB, the MEL and the Blender script of the hand-built test rig, pinned from the exports of
//! commit 2fbabb3 (before the dynamic export). A deliberate change of a static export updates
//! the pins (the test prints the new ones).
mod export_support;

use rig::io::atomic::sha256_hex;
use rig::io::blender::{blender_script, BlenderConfig};
use rig::io::controller_json::{controller_doc, to_json_string};
use rig::io::gltf::export::{export_glb, GltfExportConfig};
use rig::io::maya::{mel_script, MayaConfig};
use std::path::Path;

fn hashes() -> [(&'static str, String); 4] {
    let r = export_support::rig();
    let glb = export_glb(&r, &GltfExportConfig::default(), Path::new("t.glb")).unwrap();
    [
        ("sidecar", sha256_hex(to_json_string(&controller_doc(&r)).as_bytes())),
        ("glb", sha256_hex(&glb)),
        ("mel", sha256_hex(mel_script(&r, &MayaConfig::default()).unwrap().as_bytes())),
        ("py", sha256_hex(blender_script(&r, &BlenderConfig::default()).unwrap().as_bytes())),
    ]
}

const PINS: [(&str, &str); 4] = [
    ("sidecar", "c20c55f3ab732eca1df4ed9423b07221c3a4aeb05e7e228058494bb4f2e737a3"),
    ("glb", "488fdbf8adeb6539198b8131229e4ef97772c360d509c2a7cd96c4f536811781"),
    ("mel", "5ac70de6a14f77f79b3c4015593bb90ed8f179867e322b571d267db7a4a3ca03"),
    ("py", "ee26698a04f2238a9b28eecfabafa3cdb6082ef5abe15eb2751ca821f201ddf9"),
];

#[test]
fn static_exports_keep_their_bytes() {
    let got = hashes();
    for (n, h) in &got {
        eprintln!("(\"{n}\", \"{h}\"),");
    }
    for ((n, h), (pn, ph)) in got.iter().zip(PINS) {
        assert_eq!(*n, pn);
        assert_eq!(h, ph, "{n}: the static export's bytes changed");
    }
}
