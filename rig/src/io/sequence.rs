//! Mesh sequences in: an OBJ rest mesh plus an NPY array of frames, shape `(F, I, 3)`, float32
//! or float64, C order (the form of `../shared/data/dembones-bone/`).
use crate::dataset::MeshSequence;
use crate::error::FormatError;
use crate::io::npy::read_npy_array_f32;
use crate::io::obj::read_obj;
use crate::mesh::Mesh;
use std::path::{Path, PathBuf};

/// The two files of a sequence: `(rest.obj, frames.npy)`.
///
/// `path` is either a directory holding exactly one `.obj` and one `.npy`, or an `.obj` file:
/// then the `.npy` with the same stem beside it, else the only `.npy` in its directory.
pub fn sequence_files(path: &Path) -> Result<(PathBuf, PathBuf), FormatError> {
    let obj = obj_file(path)?;
    let npy = npy_file(path, &obj)?;
    Ok((obj, npy))
}

fn list(dir: &Path, ext: &str) -> Result<Vec<PathBuf>, FormatError> {
    let rd = std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case(ext)))
        .collect();
    v.sort();
    Ok(v)
}

fn only(dir: &Path, ext: &str) -> Result<PathBuf, FormatError> {
    let v = list(dir, ext)?;
    match v.len() {
        1 => Ok(v.into_iter().next().expect("one")),
        0 => Err(FormatError::field(
            dir,
            format!("*.{ext}"),
            format!("no .{ext} file in the directory"),
        )),
        n => Err(FormatError::field(
            dir,
            format!("*.{ext}"),
            format!("{n} .{ext} files; expected exactly one"),
        )),
    }
}

/// The rest mesh of the sequence at `path` (see [`sequence_files`]).
fn obj_file(path: &Path) -> Result<PathBuf, FormatError> {
    if path.is_dir() {
        return only(path, "obj");
    }
    if !path.exists() {
        return Err(FormatError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory"),
        ));
    }
    let is_obj = path.extension().is_some_and(|x| x.eq_ignore_ascii_case("obj"));
    if !is_obj {
        return Err(FormatError::field(
            path,
            "path",
            "a mesh sequence is a directory or an .obj file with a .npy beside it",
        ));
    }
    Ok(path.to_path_buf())
}

/// The frames of the sequence at `path` whose rest mesh is `obj` (see [`sequence_files`]).
fn npy_file(path: &Path, obj: &Path) -> Result<PathBuf, FormatError> {
    if path.is_dir() {
        return only(path, "npy");
    }
    let same = obj.with_extension("npy");
    if same.is_file() {
        return Ok(same);
    }
    let dir = obj.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    only(dir, "npy")
}

/// Reads a mesh sequence (see [`sequence_files`]): checks the frames' shape `(F, I, 3)` against
/// the rest mesh and that every value is finite (the error names frame and vertex).
pub fn read_sequence(path: &Path) -> Result<MeshSequence, FormatError> {
    read_sequence_and_files(path).map(|(s, _, _)| s)
}

/// Like [`read_sequence`], also returning the two files read `(rest.obj, frames.npy)`. The
/// rest mesh is parsed before the `.npy` is looked for, so a broken OBJ reports its own error
/// (line and index) rather than a missing sibling.
pub fn read_sequence_and_files(
    path: &Path,
) -> Result<(MeshSequence, PathBuf, PathBuf), FormatError> {
    let obj = obj_file(path)?;
    let rest = read_obj(&obj)?;
    let npy = npy_file(path, &obj)?;
    let seq = sequence_from(rest, &obj, &npy)?;
    Ok((seq, obj, npy))
}

/// Reads a mesh sequence from its two files.
pub fn read_sequence_files(obj: &Path, npy: &Path) -> Result<MeshSequence, FormatError> {
    sequence_from(read_obj(obj)?, obj, npy)
}

fn sequence_from(rest: Mesh, obj: &Path, npy: &Path) -> Result<MeshSequence, FormatError> {
    let arr = read_npy_array_f32(npy)?;
    let i = rest.vertex_count();
    if arr.shape.len() != 3 || arr.shape[1] != i || arr.shape[2] != 3 {
        return Err(FormatError::field(
            npy,
            "shape",
            format!(
                "{:?}, expected (frames, {i}, 3) for the {i} vertices of {}",
                arr.shape,
                obj.display()
            ),
        ));
    }
    if arr.shape[0] == 0 {
        return Err(FormatError::field(npy, "shape", "no frames"));
    }
    if let Some(p) = arr.data.iter().position(|x| !x.is_finite()) {
        return Err(FormatError::field(
            npy,
            format!("frame {} vertex {}", p / (3 * i), (p / 3) % i),
            format!("coordinate {} is not finite (or overflows float32)", p % 3),
        ));
    }
    Ok(MeshSequence { rest, frames: arr.data })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::npy::{write_npy_f32, write_npy_f64};

    const TET: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n";

    #[test]
    fn directory_and_obj_path_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("rest.obj"), TET).unwrap();
        let frames: Vec<f64> = (0..2 * 4 * 3).map(|x| x as f64 * 0.5).collect();
        write_npy_f64(&dir.path().join("frames.npy"), &[2, 4, 3], &frames).unwrap();
        let s = read_sequence(dir.path()).unwrap();
        assert_eq!(s.frame_count(), 2);
        assert_eq!(s.frame(1)[0], 6.0);
        let s2 = read_sequence(&dir.path().join("rest.obj")).unwrap();
        assert_eq!(s, s2);
        // Wrong shape names the field.
        write_npy_f32(&dir.path().join("frames.npy"), &[2, 3, 4], &[0.0; 24]).unwrap();
        let e = read_sequence(dir.path()).unwrap_err().to_string();
        assert!(e.contains("frames.npy") && e.contains("shape"), "{e}");
        // NaN names the frame and vertex.
        let mut f = vec![0.0f32; 24];
        f[12 + 3 * 2 + 1] = f32::NAN;
        write_npy_f32(&dir.path().join("frames.npy"), &[2, 4, 3], &f).unwrap();
        let e = read_sequence(dir.path()).unwrap_err().to_string();
        assert!(e.contains("frame 1 vertex 2"), "{e}");
        // A second .npy makes the directory ambiguous.
        write_npy_f32(&dir.path().join("other.npy"), &[1], &[0.0]).unwrap();
        let e = read_sequence(dir.path()).unwrap_err().to_string();
        assert!(e.contains("2 .npy files"), "{e}");
        assert!(read_sequence(&dir.path().join("missing")).is_err());
    }

    #[test]
    fn a_broken_obj_reports_its_line_before_a_missing_npy() {
        let dir = tempfile::tempdir().unwrap();
        let obj = dir.path().join("bad.obj");
        std::fs::write(&obj, TET.replace("f 2 3 4", "f 2 3 9")).unwrap();
        // No .npy anywhere: the OBJ's own error comes first, naming the line and the index.
        for p in [obj.as_path(), dir.path()] {
            let e = read_sequence(p).unwrap_err().to_string();
            assert!(
                e.contains("bad.obj") && e.contains("line 8") && e.contains("face index 9"),
                "{e}"
            );
        }
    }
}
