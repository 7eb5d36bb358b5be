//! Compiles the C++ shim over TetGen (Debian's libtet1.5-dev: /usr/include/tetgen.h, libtet.so).
fn main() {
    println!("cargo:rerun-if-changed=shim/tetgen_shim.cpp");
    println!("cargo:rerun-if-changed=shim/terminate_override.cpp");
    if !std::path::Path::new("/usr/include/tetgen.h").exists()
        && std::env::var_os("TETGEN_INCLUDE").is_none()
    {
        println!("cargo:warning=tetgen.h not found: install libtet1.5-dev (scripts/setup.sh)");
    }
    let mut b = cc::Build::new();
    b.cpp(true)
        .file("shim/tetgen_shim.cpp")
        .file("shim/terminate_override.cpp")
        .flag_if_supported("-std=c++11")
        .warnings(false);
    if let Some(inc) = std::env::var_os("TETGEN_INCLUDE") {
        b.include(inc);
    }
    b.compile("hb_tetgen_shim");
    println!("cargo:rustc-link-lib=dylib=tet");
}
