//! External references of glTF files (issue #12, item 4): buffer URIs resolve against the
//! glTF file's folder, only regular files are read, never more than `byteLength` (padded to 4)
//! and nothing else (absolute paths, `file:` and other schemes, devices, FIFOs, images).
use rig::io::gltf::read_skinned;
use serde_json::json;
use std::path::Path;

/// One triangle: 3 VEC3 float positions, 36 bytes.
const TRI: [f32; 9] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.5];

fn tri_bytes() -> Vec<u8> {
    TRI.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A `.gltf` whose only buffer is `uri` with `byteLength` `len`; extra top-level keys merged.
fn gltf_text(uri: &str, len: u64, extra: serde_json::Value) -> String {
    let mut doc = json!({
        "asset": {"version": "2.0"},
        "buffers": [{"uri": uri, "byteLength": len}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                       "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.5]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
        "scene": 0,
    });
    if let serde_json::Value::Object(m) = extra {
        for (k, v) in m {
            doc[k] = v;
        }
    }
    doc.to_string()
}

/// Writes `dir/name.gltf` with the buffer `uri` of `len` bytes and reads it.
fn read_with(dir: &Path, uri: &str, len: u64) -> Result<rig::io::gltf::SkinnedMesh, String> {
    let p = dir.join("model.gltf");
    std::fs::write(&p, gltf_text(uri, len, json!({}))).unwrap();
    read_skinned(&p).map_err(|e| e.to_string())
}

fn assert_triangle(s: &rig::io::gltf::SkinnedMesh) {
    assert_eq!((s.mesh.vertex_count(), s.mesh.triangle_count()), (3, 1));
    let got: Vec<f64> = s.mesh.positions.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    assert_eq!(got, TRI.iter().map(|&x| x as f64).collect::<Vec<_>>());
}

#[test]
fn relative_uris_resolve_against_the_gltf_folder_percent_decoded() {
    let root = tempfile::tempdir().unwrap();
    let assets = root.path().join("assets/legs");
    std::fs::create_dir_all(&assets).unwrap();
    std::fs::create_dir_all(root.path().join("shared")).unwrap();
    std::fs::write(root.path().join("shared/tri data.bin"), tri_bytes()).unwrap();
    std::fs::write(assets.join("tri.bin"), tri_bytes()).unwrap();
    assert_triangle(&read_with(&assets, "tri.bin", 36).unwrap());
    assert_triangle(&read_with(&assets, "./tri.bin", 36).unwrap());
    // `../` leaves the folder (shared folders are normal); `%20` is a space.
    assert_triangle(&read_with(&assets, "../../shared/tri%20data.bin", 36).unwrap());
    // Not relative to the working directory: a relative path to the glTF works from elsewhere.
    let e = read_with(&assets, "../tri.bin", 36).unwrap_err();
    assert!(e.contains("model.gltf: buffers[0].uri") && e.contains("No such file"), "{e}");
}

#[test]
fn absolute_paths_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("tri.bin");
    std::fs::write(&bin, tri_bytes()).unwrap();
    // A valid buffer, but named by an absolute path.
    let e = read_with(dir.path(), bin.to_str().unwrap(), 36).unwrap_err();
    assert!(e.contains("model.gltf: buffers[0].uri") && e.contains("absolute path"), "{e}");
    // Also percent-encoded; and /etc/passwd's size does not appear.
    for uri in ["/etc/passwd", "%2Fetc%2Fpasswd"] {
        let e = read_with(dir.path(), uri, 36).unwrap_err();
        assert!(e.contains("buffers[0].uri") && e.contains("absolute path"), "{uri}: {e}");
        assert!(!e.contains("byteLength"), "{uri}: {e}");
    }
}

#[test]
fn file_and_other_schemes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("tri.bin");
    std::fs::write(&bin, tri_bytes()).unwrap();
    // A file literally named `file:tri.bin` exists: the URI is still a file: URI, not a name.
    std::fs::write(dir.path().join("file:tri.bin"), tri_bytes()).unwrap();
    let abs = format!("file://{}", bin.display());
    for (uri, scheme) in [
        (abs.as_str(), "file:"),
        ("file:tri.bin", "file:"),
        ("http://example.com/tri.bin", "http:"),
        ("C:tri.bin", "C:"),
    ] {
        let e = read_with(dir.path(), uri, 36).unwrap_err();
        assert!(
            e.contains("model.gltf: buffers[0].uri") && e.contains(&format!("is a {scheme} URI")),
            "{uri}: {e}"
        );
    }
    // Written as a relative reference, that file is fine.
    assert_triangle(&read_with(dir.path(), "./file:tri.bin", 36).unwrap());
}

/// Runs `f` on another thread; fails the test if it does not return within 20 s (a FIFO
/// would block `open` for ever).
fn within_20s<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(std::time::Duration::from_secs(20)).expect("the reader hung")
}

#[cfg(unix)]
#[test]
fn devices_are_refused_without_reading() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_path_buf();
    // /dev/zero through a symlink, and through `../` (the relative path reaches it).
    std::os::unix::fs::symlink("/dev/zero", d.join("zero.bin")).unwrap();
    let up = "../".repeat(d.components().count() + 1) + "dev/zero";
    for uri in ["zero.bin".to_string(), up] {
        let d = d.clone();
        let e = within_20s(move || read_with(&d, &uri, 36)).unwrap_err();
        assert!(
            e.contains("model.gltf: buffers[0].uri") && e.contains("is a character device"),
            "{e}"
        );
    }
}

#[cfg(unix)]
#[test]
fn fifos_are_refused_without_blocking() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_path_buf();
    let fifo = d.join("pipe.bin");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    assert!(made.map(|s| s.success()).unwrap_or(false), "mkfifo failed");
    let e = within_20s(move || read_with(&d, "pipe.bin", 36)).unwrap_err();
    assert!(e.contains("model.gltf: buffers[0].uri") && e.contains("FIFO"), "{e}");
}

#[cfg(unix)]
#[test]
fn symlinks_are_followed_to_regular_files_whose_size_is_checked() {
    let dir = tempfile::tempdir().unwrap();
    let other = tempfile::tempdir().unwrap();
    std::fs::write(other.path().join("tri.bin"), tri_bytes()).unwrap();
    std::os::unix::fs::symlink(other.path().join("tri.bin"), dir.path().join("tri.bin")).unwrap();
    assert_triangle(&read_with(dir.path(), "tri.bin", 36).unwrap());
    // A symlink to /etc/passwd (a regular file) is followed, and its size is not 36 bytes.
    let Ok(m) = std::fs::metadata("/etc/passwd") else { return };
    std::os::unix::fs::symlink("/etc/passwd", dir.path().join("passwd.bin")).unwrap();
    let e = read_with(dir.path(), "passwd.bin", 36).unwrap_err();
    assert!(
        e.contains("model.gltf: buffers[0].byteLength: 36 bytes")
            && e.contains(&format!("has {} bytes", m.len())),
        "{e}"
    );
}

#[test]
fn the_file_size_must_be_the_byte_length_up_to_padding() {
    let dir = tempfile::tempdir().unwrap();
    let with = |extra: &[u8], len: u64| {
        let mut b = tri_bytes();
        b.extend_from_slice(extra);
        std::fs::write(dir.path().join("tri.bin"), b).unwrap();
        read_with(dir.path(), "tri.bin", len)
    };
    assert_triangle(&with(&[], 36).unwrap());
    // byteLength 37: 37 to 40 bytes are fine (padding to 4), 36 and 41 are not.
    assert_triangle(&with(&[7], 37).unwrap());
    assert_triangle(&with(&[7, 0, 0, 0], 37).unwrap());
    for (extra, len, size) in
        [(&[7u8][..], 36, 37), (&[][..], 37, 36), (&[7, 0, 0, 0, 0][..], 37, 41)]
    {
        let e = with(extra, len).unwrap_err();
        assert!(
            e.contains(&format!("model.gltf: buffers[0].byteLength: {len} bytes"))
                && e.contains(&format!("has {size} bytes")),
            "{e}"
        );
    }
    // Shorter than its views need is still the view's error (byteLength 30 < 36).
    let e = with(&[], 30).unwrap_err();
    assert!(e.contains("byteLength: 30 bytes") && e.contains("has 36 bytes"), "{e}");
}

#[test]
fn data_uris_are_decoded_within_the_byte_length() {
    let dir = tempfile::tempdir().unwrap();
    let b64 = |b: &[u8]| {
        const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut s = String::new();
        for c in b.chunks(3) {
            let v = (c[0] as u32) << 16
                | (*c.get(1).unwrap_or(&0) as u32) << 8
                | *c.get(2).unwrap_or(&0) as u32;
            for k in 0..4 {
                s.push(if k <= c.len() {
                    A[(v >> (18 - 6 * k) & 63) as usize] as char
                } else {
                    '='
                });
            }
        }
        s
    };
    let uri = format!("data:application/octet-stream;base64,{}", b64(&tri_bytes()));
    assert_triangle(&read_with(dir.path(), &uri, 36).unwrap());
    // Longer than declared: 48 bytes for 36.
    let mut long = tri_bytes();
    long.extend_from_slice(&[0; 12]);
    let uri = format!("data:application/octet-stream;base64,{}", b64(&long));
    let e = read_with(dir.path(), &uri, 36).unwrap_err();
    assert!(e.contains("buffers[0].byteLength: 36 bytes") && e.contains("has 48 bytes"), "{e}");
    // A megabyte of base64 for a 36-byte buffer, and a petabyte declared for 36 bytes: both
    // refused by their sizes alone.
    let uri = format!("data:application/octet-stream;base64,{}", "A".repeat(1 << 20));
    let e = read_with(dir.path(), &uri, 36).unwrap_err();
    assert!(e.contains("byteLength: 36 bytes") && e.contains("has 786432 bytes"), "{e}");
    let uri = format!("data:application/octet-stream;base64,{}", b64(&tri_bytes()));
    let e = read_with(dir.path(), &uri, 1 << 50).unwrap_err();
    assert!(e.contains("has 36 bytes"), "{e}");
}

#[cfg(unix)]
#[test]
fn images_are_never_opened() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("tri.bin"), tri_bytes()).unwrap();
    let fifo = dir.path().join("texture.png");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    assert!(made.map(|s| s.success()).unwrap_or(false), "mkfifo failed");
    let images = json!({"images": [{"uri": "texture.png"}, {"uri": "/dev/zero"}, {"uri": "file:///etc/passwd"}]});
    let p = dir.path().join("model.gltf");
    std::fs::write(&p, gltf_text("tri.bin", 36, images)).unwrap();
    let s = within_20s(move || read_skinned(&p).map_err(|e| e.to_string())).unwrap();
    assert_triangle(&s);
}
