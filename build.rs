//! The build identity of the `helperbones` library and binary: the sha256 of every source that
//! goes into them (the workspace's crate sources, build scripts, manifests, `Cargo.lock`, the
//! TetGen shim and the data files compiled in), the compiler's version and the target, as
//! `HELPERBONES_SOURCE_ID` (see `src/build_info.rs`). Only file contents and paths relative to
//! the workspace count, in sorted order, so two builds of the same tree get the same identity
//! wherever it lies; nothing is written outside `OUT_DIR`.
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// What the identity hashes: folders (recursively) and files, relative to the workspace root.
const SOURCES: &[&str] = &[
    "Cargo.toml",
    "Cargo.lock",
    "build.rs",
    "src",
    "rig/Cargo.toml",
    "rig/src",
    "generator/Cargo.toml",
    "generator/build.rs",
    "generator/src",
    "generator/shim",
    "fitter/Cargo.toml",
    "fitter/src",
    "data/dragonleg.toml",
    "data/fonts/DejaVuSans.ttf",
    "web",
];

/// Editor and patch leftovers that are never sources.
fn ignored(name: &str) -> bool {
    name.starts_with('.')
        || name.ends_with('~')
        || name.ends_with(".tmp")
        || name.ends_with(".orig")
        || name.ends_with(".rej")
}

fn walk(root: &Path, rel: &Path, files: &mut Vec<PathBuf>) {
    let path = root.join(rel);
    let Ok(meta) = std::fs::metadata(&path) else { return };
    if meta.is_file() {
        files.push(rel.to_path_buf());
    } else if meta.is_dir() {
        let Ok(entries) = std::fs::read_dir(&path) else { return };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !ignored(&name) {
                walk(root, &rel.join(name), files);
            }
        }
    }
}

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for s in SOURCES {
        println!("cargo:rerun-if-changed={s}");
        walk(&root, Path::new(s), &mut files);
    }
    let key = |p: &PathBuf| p.to_string_lossy().replace('\\', "/");
    files.sort_by_key(key);
    let mut h = Sha256::new();
    for f in &files {
        let bytes = std::fs::read(root.join(f)).unwrap_or_default();
        h.update(format!("file {} {}\n", key(f), bytes.len()).as_bytes());
        h.update(&bytes);
    }
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let version = std::process::Command::new(rustc)
        .arg("-vV")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default();
    h.update(format!("rustc {version}\n").as_bytes());
    h.update(format!("target {}\n", std::env::var("TARGET").unwrap_or_default()).as_bytes());
    let id: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
    println!("cargo:rustc-env=HELPERBONES_SOURCE_ID={id}");
    println!("cargo:rustc-env=HELPERBONES_SOURCE_FILES={}", files.len());
}
