// Replaces TetGen's `terminatetetgen` (an inline function in tetgen.h that libtet.so exports as a
// weak symbol and calls through the dynamic linker). Debian's 1.5.0 version frees the mesh and
// then throws, and the unwinding frees it again (a segfault before any catch runs). This one only
// throws: the mesh's destructor frees it once during unwinding, and the shim catches the code.
//
// This file must not include tetgen.h (whose inline definition would clash); the mangled name
// is that of `void terminatetetgen(tetgenmesh*, int)`.
class tetgenmesh;

__attribute__((visibility("default"), used)) void terminatetetgen(tetgenmesh *, int x) {
  throw x;
}

// Referenced from the shim so the linker keeps this object.
extern "C" int hb_tet_override_present() { return 1; }
