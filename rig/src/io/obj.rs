//! Wavefront OBJ meshes: `v` and `f` records only.
//!
//! Reading: `v x y z [w | r g b]` (extra values ignored), `f` with `a`, `a/b`, `a//c` or `a/b/c`
//! corners, 1-based or negative (relative) indices; polygons are triangulated as fans around
//! their first corner. Every other record (`vn`, `vt`, `o`, `g`, `s`, `usemtl`, `mtllib`, `#`)
//! is ignored. Errors give the line number. Writing uses Rust's shortest round-trip float
//! formatting, so a written mesh reads back bit-exact.
use crate::error::FormatError;
use crate::io::atomic::write_atomic_with;
use crate::mesh::Mesh;
use nalgebra::Vector3;
use std::io::Write;
use std::path::Path;

/// Parses OBJ text; `path` names the file in errors.
pub fn parse_obj(path: &Path, text: &str) -> Result<Mesh, FormatError> {
    let mut positions: Vec<Vector3<f64>> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut corners: Vec<u32> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let line = raw.split('#').next().unwrap_or("").trim();
        let mut it = line.split_ascii_whitespace();
        let err = |msg: String| FormatError::field(path, format!("line {line_no}"), msg);
        match it.next() {
            Some("v") => {
                let mut p = [0.0f64; 3];
                for (c, slot) in p.iter_mut().enumerate() {
                    let s = it
                        .next()
                        .ok_or_else(|| err(format!("vertex has {c} coordinates, needs 3")))?;
                    *slot = s.parse::<f64>().map_err(|_| err(format!("{s:?} is not a number")))?;
                    if !slot.is_finite() {
                        return Err(err(format!(
                            "vertex {}: coordinate {s} is not finite",
                            positions.len()
                        )));
                    }
                }
                positions.push(Vector3::new(p[0], p[1], p[2]));
            }
            Some("f") => {
                corners.clear();
                for tok in it {
                    let first = tok.split('/').next().unwrap_or("");
                    let idx: i64 = first
                        .parse()
                        .map_err(|_| err(format!("face corner {tok:?} is not an index")))?;
                    let count = positions.len() as i64;
                    let zero_based = if idx > 0 {
                        idx - 1
                    } else if idx < 0 {
                        count + idx
                    } else {
                        -1
                    };
                    if zero_based < 0 || zero_based >= count || zero_based > u32::MAX as i64 {
                        return Err(err(format!(
                            "face index {idx} is out of range ({count} vertices defined so far)"
                        )));
                    }
                    corners.push(zero_based as u32);
                }
                if corners.len() < 3 {
                    return Err(err(format!(
                        "face has {} corners, needs at least 3",
                        corners.len()
                    )));
                }
                for c in 1..corners.len() - 1 {
                    triangles.push([corners[0], corners[c], corners[c + 1]]);
                }
            }
            _ => {}
        }
    }
    let mesh = Mesh { positions, triangles };
    mesh.validate().map_err(|e| FormatError::model(path, e))?;
    Ok(mesh)
}

/// Reads an OBJ mesh.
pub fn read_obj(path: &Path) -> Result<Mesh, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    let text = String::from_utf8_lossy(&bytes);
    parse_obj(path, &text)
}

/// Writes `mesh` as OBJ (`v` and `f` records) atomically; floats round-trip exactly.
pub fn write_obj(path: &Path, mesh: &Mesh) -> Result<(), FormatError> {
    mesh.validate().map_err(|e| FormatError::model(path, e))?;
    write_atomic_with(path, |w| {
        writeln!(
            w,
            "# helperbones {}: {} vertices, {} triangles",
            crate::TOOL_VERSION,
            mesh.vertex_count(),
            mesh.triangle_count()
        )?;
        for p in &mesh.positions {
            writeln!(w, "v {} {} {}", p.x, p.y, p.z)?;
        }
        for t in &mesh.triangles {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_polygons_slashes_and_negative_indices() {
        let text = "# quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1/1/1 2/2/1 3//1 4\nf -4 -2 -1\n";
        let m = parse_obj(Path::new("q.obj"), text).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 2, 3]]);
        assert_eq!(m.positions[2], Vector3::new(1.0, 1.0, 0.0));
    }

    #[test]
    fn errors_carry_line_numbers() {
        let e = parse_obj(Path::new("q.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap_err();
        assert!(e.to_string().contains("line 4"), "{e}");
        let e = parse_obj(Path::new("q.obj"), "v 0 0 0\nv 1 x 0\n").unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        let e = parse_obj(Path::new("q.obj"), "v 0 0 nan\n").unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
        let e = parse_obj(Path::new("q.obj"), "v 0 0 0\nv 1 0 0\nf 1 2\n").unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
        let e = parse_obj(Path::new("q.obj"), "v 0 0 0\nf 0 1 1\n").unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
    }

    #[test]
    fn write_read_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.obj");
        let m = Mesh {
            positions: vec![
                Vector3::new(0.1, -0.0, 1e-300),
                Vector3::new(std::f64::consts::PI, 1.0 / 3.0, -7.25e12),
                Vector3::new(f64::MIN_POSITIVE, 2.0, 5e-324),
            ],
            triangles: vec![[0, 1, 2]],
        };
        write_obj(&p, &m).unwrap();
        let back = read_obj(&p).unwrap();
        assert_eq!(back.triangles, m.triangles);
        for (a, b) in back.positions.iter().zip(&m.positions) {
            for c in 0..3 {
                assert_eq!(a[c].to_bits(), b[c].to_bits());
            }
        }
    }
}
