//! Safe wrapper over TetGen (through the C++ shim in `shim/`).
//!
//! The input surface's vertices are kept as the first nodes of the output, in order (the `Y`
//! switch forbids boundary splitting, and this is checked); extra interior points (e.g. along
//! the bones) follow them. TetGen is not thread-safe: every call holds a process-wide mutex.
use nalgebra::Vector3;
use std::ffi::{c_char, c_int, CStr, CString};
use std::sync::Mutex;

/// Why meshing failed.
#[derive(Debug, thiserror::Error)]
pub enum TetError {
    #[error("TetGen switches {switches:?}: {reason}")]
    BadSwitches { switches: String, reason: String },
    #[error(
        "surface triangle {triangle}: vertex index {index} is out of range ({vertices} vertices)"
    )]
    BadIndex { triangle: usize, index: u32, vertices: usize },
    #[error("surface is not a closed manifold: {0}")]
    NotClosed(String),
    #[error("surface intersects itself: TetGen's `d` check found {count} intersecting triangles")]
    SelfIntersecting { count: usize },
    #[error("TetGen failed (code {code}): {message}")]
    Failed { code: i32, message: String },
    #[error("TetGen produced no tetrahedra (is the surface closed?)")]
    Empty,
    #[error("TetGen moved or dropped input vertex {vertex}: surface vertices must stay the first nodes (use `Y`)")]
    SurfaceChanged { vertex: usize },
    #[error("too many points or triangles for TetGen ({0})")]
    TooLarge(usize),
    #[error("the surface is flat: its extent along {axis} is {extent} (it encloses no volume)")]
    Flat { axis: char, extent: f64 },
}

/// A tetrahedral mesh: nodes (the surface vertices first) and elements.
#[derive(Clone, Debug, PartialEq)]
pub struct TetMesh {
    /// Node positions, shape `(N,)`; the first `I` are the input surface vertices.
    pub nodes: Vec<Vector3<f64>>,
    /// Tetrahedra as node indices, positively oriented (`det Dm > 0`), shape `(T,)`.
    pub tets: Vec<[u32; 4]>,
}

#[repr(C)]
struct HbTetResult {
    _private: [u8; 0],
}

extern "C" {
    fn hb_tetrahedralize(
        sw: *const c_char,
        points: *const f64,
        np: c_int,
        tris: *const c_int,
        nt: c_int,
    ) -> *mut HbTetResult;
    fn hb_tet_self_intersections(
        points: *const f64,
        np: c_int,
        tris: *const c_int,
        nt: c_int,
    ) -> c_int;
    fn hb_tet_code(r: *const HbTetResult) -> c_int;
    fn hb_tet_message(r: *const HbTetResult) -> *const c_char;
    fn hb_tet_npoints(r: *const HbTetResult) -> c_int;
    fn hb_tet_ntets(r: *const HbTetResult) -> c_int;
    fn hb_tet_points(r: *const HbTetResult) -> *const f64;
    fn hb_tet_tets(r: *const HbTetResult) -> *const c_int;
    fn hb_tet_free(r: *mut HbTetResult);
}

static TETGEN: Mutex<()> = Mutex::new(());

/// Checks a TetGen switch string: only the meshing switches below, each letter at most once,
/// numbers only after those that take one. Required: `p` (PLC input) and `Y` (keep the surface).
/// Allowed: `q` (quality, optional radius-edge ratio `q1.414` and `/` dihedral angle), `a`
/// (volume bound, `a0.001`), `A` (regions), `O` (optimisation level, `O2/7`), `T` (tolerance),
/// `S` (Steiner point limit), `M` (no merging of coplanar facets). Everything else (output,
/// verbosity, `r`, `d`, `z`, ...) is refused: the shim adds `zQ` itself.
pub fn validate_switches(switches: &str) -> Result<(), TetError> {
    let bad = |reason: String| TetError::BadSwitches { switches: switches.to_string(), reason };
    let mut seen = std::collections::HashSet::new();
    let chars: Vec<char> = switches.chars().collect();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let takes_number = matches!(c, 'q' | 'a' | 'O' | 'T' | 'S');
        if !matches!(c, 'p' | 'Y' | 'q' | 'a' | 'A' | 'O' | 'T' | 'S' | 'M') {
            return Err(bad(format!("switch `{c}` at position {i} is not allowed")));
        }
        if !seen.insert(c) {
            return Err(bad(format!("switch `{c}` appears twice")));
        }
        i += 1;
        let start = i;
        while i < chars.len()
            && (chars[i].is_ascii_digit() || matches!(chars[i], '.' | '/' | 'e' | '-'))
        {
            i += 1;
        }
        if i > start {
            if !takes_number {
                return Err(bad(format!("switch `{c}` takes no number")));
            }
            let num: String = chars[start..i].iter().collect();
            for part in num.split('/') {
                if part.parse::<f64>().map(|v| !v.is_finite() || v < 0.0).unwrap_or(true) {
                    return Err(bad(format!("`{num}` after `{c}` is not a number")));
                }
            }
        }
    }
    if !seen.contains(&'p') || !seen.contains(&'Y') {
        return Err(bad("`p` and `Y` are required (PLC input, surface kept as is)".into()));
    }
    Ok(())
}

fn to_c(points: &[Vector3<f64>], tris: &[[u32; 3]]) -> Result<(Vec<f64>, Vec<c_int>), TetError> {
    if points.len() > (i32::MAX as usize) / 4 || tris.len() > (i32::MAX as usize) / 4 {
        return Err(TetError::TooLarge(points.len().max(tris.len())));
    }
    // TetGen asserts (aborting the process) on a bounding box without volume.
    for (a, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
        let (lo, hi) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p[a]), hi.max(p[a])));
        let extent = hi - lo;
        if !(extent > 0.0 && extent.is_finite()) {
            return Err(TetError::Flat { axis, extent });
        }
    }
    for (t, tri) in tris.iter().enumerate() {
        for &v in tri {
            if v as usize >= points.len() {
                return Err(TetError::BadIndex { triangle: t, index: v, vertices: points.len() });
            }
        }
    }
    let p: Vec<f64> = points.iter().flat_map(|v| [v.x, v.y, v.z]).collect();
    let t: Vec<c_int> = tris.iter().flat_map(|t| t.map(|v| v as c_int)).collect();
    Ok((p, t))
}

/// Counts self-intersecting triangles with TetGen's `d` switch (no meshing).
pub fn self_intersections(points: &[Vector3<f64>], tris: &[[u32; 3]]) -> Result<usize, TetError> {
    let (p, t) = to_c(points, tris)?;
    let _guard = TETGEN.lock().unwrap_or_else(|e| e.into_inner());
    // SAFETY: the buffers hold 3*np doubles and 3*nt ints; the shim copies them and catches
    // every exception.
    let n = unsafe {
        hb_tet_self_intersections(
            p.as_ptr(),
            points.len() as c_int,
            t.as_ptr(),
            tris.len() as c_int,
        )
    };
    if n < 0 {
        return Err(TetError::Failed {
            code: -n,
            message: "self-intersection check failed".into(),
        });
    }
    Ok(n as usize)
}

/// Tetrahedralises the closed surface `(surface, triangles)` with the extra interior points
/// `interior` (which must lie strictly inside). Checks the switches, the closed manifold, runs
/// the `d` self-intersection check, then meshes; the output's first `surface.len()` nodes are the
/// surface vertices exactly, then the interior points, then TetGen's Steiner points.
pub fn tetrahedralize(
    surface: &[Vector3<f64>],
    triangles: &[[u32; 3]],
    interior: &[Vector3<f64>],
    switches: &str,
) -> Result<TetMesh, TetError> {
    validate_switches(switches)?;
    let mesh = rig::Mesh { positions: surface.to_vec(), triangles: triangles.to_vec() };
    mesh.check_closed_manifold().map_err(|e| TetError::NotClosed(e.to_string()))?;
    let count = self_intersections(surface, triangles)?;
    if count > 0 {
        return Err(TetError::SelfIntersecting { count });
    }
    let mut all = surface.to_vec();
    all.extend_from_slice(interior);
    let (p, t) = to_c(&all, triangles)?;
    let sw = CString::new(switches).map_err(|_| TetError::BadSwitches {
        switches: switches.into(),
        reason: "contains NUL".into(),
    })?;
    let _guard = TETGEN.lock().unwrap_or_else(|e| e.into_inner());
    // SAFETY: as above; the result is read and then freed exactly once.
    unsafe {
        let r = hb_tetrahedralize(
            sw.as_ptr(),
            p.as_ptr(),
            all.len() as c_int,
            t.as_ptr(),
            triangles.len() as c_int,
        );
        if r.is_null() {
            return Err(TetError::Failed { code: 1, message: "out of memory".into() });
        }
        let code = hb_tet_code(r);
        if code != 0 {
            let message = CStr::from_ptr(hb_tet_message(r)).to_string_lossy().into_owned();
            hb_tet_free(r);
            return Err(TetError::Failed { code, message });
        }
        let np = hb_tet_npoints(r) as usize;
        let nt = hb_tet_ntets(r) as usize;
        let pts = std::slice::from_raw_parts(hb_tet_points(r), 3 * np);
        let tts = std::slice::from_raw_parts(hb_tet_tets(r), 4 * nt);
        let nodes: Vec<Vector3<f64>> =
            pts.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
        let raw: Vec<[i32; 4]> = tts.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
        hb_tet_free(r);
        drop(_guard);
        if nt == 0 {
            return Err(TetError::Empty);
        }
        if nodes.len() < all.len() {
            return Err(TetError::SurfaceChanged { vertex: nodes.len() });
        }
        for (i, (a, b)) in all.iter().zip(&nodes).enumerate() {
            if a != b {
                return Err(TetError::SurfaceChanged { vertex: i });
            }
        }
        let mut tets = Vec::with_capacity(nt);
        for (e, t) in raw.iter().enumerate() {
            if t.iter().any(|&v| v < 0 || v as usize >= nodes.len()) {
                return Err(TetError::Failed {
                    code: 102,
                    message: format!("element {e} has an out-of-range node"),
                });
            }
            let mut t = t.map(|v| v as u32);
            let x = |k: usize| nodes[t[k] as usize];
            let det = (x(1) - x(0)).dot(&(x(2) - x(0)).cross(&(x(3) - x(0))));
            if det < 0.0 {
                t.swap(2, 3);
            }
            tets.push(t);
        }
        Ok(TetMesh { nodes, tets })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube() -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
        let p: Vec<_> = (0..8)
            .map(|i| Vector3::new((i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64))
            .collect();
        // Outward-facing triangles of the unit cube.
        let quads =
            [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let mut t = Vec::new();
        for q in quads {
            t.push([q[0], q[1], q[2]]);
            t.push([q[0], q[2], q[3]]);
        }
        (p, t)
    }

    #[test]
    fn cube_meshes_and_keeps_its_vertices_first() {
        let (p, t) = cube();
        let m = tetrahedralize(&p, &t, &[Vector3::new(0.5, 0.5, 0.5)], "pYq1.414a0.01").unwrap();
        assert!(m.tets.len() >= 6);
        assert_eq!(&m.nodes[..8], &p[..]);
        assert_eq!(m.nodes[8], Vector3::new(0.5, 0.5, 0.5));
        let vol: f64 = m
            .tets
            .iter()
            .map(|t| {
                let x = |k: usize| m.nodes[t[k] as usize];
                (x(1) - x(0)).dot(&(x(2) - x(0)).cross(&(x(3) - x(0)))) / 6.0
            })
            .sum();
        assert!((vol - 1.0).abs() < 1e-12, "{vol}");
    }

    #[test]
    fn open_surface_is_an_error() {
        let (p, mut t) = cube();
        t.pop();
        assert!(matches!(tetrahedralize(&p, &t, &[], "pYq"), Err(TetError::NotClosed(_))));
    }

    #[test]
    fn flat_surface_is_an_error_not_an_abort() {
        // A closed surface in the plane z = 0 (a flattened tetrahedron): TetGen would assert.
        let p = vec![
            Vector3::new(-0.3, -0.2, 0.0),
            Vector3::new(0.3, -0.2, 0.0),
            Vector3::new(0.0, 1.2, 0.0),
            Vector3::new(0.0, 0.4, 0.0),
        ];
        let t = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        for r in
            [self_intersections(&p, &t).map(|_| ()), tetrahedralize(&p, &t, &[], "pYq").map(|_| ())]
        {
            match r {
                Err(TetError::Flat { axis: 'z', extent }) => assert_eq!(extent, 0.0),
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn self_intersecting_surface_is_an_error_not_a_crash() {
        // Two cubes overlapping: closed and manifold each, but intersecting.
        let (p, t) = cube();
        let mut p2 = p.clone();
        p2.extend(p.iter().map(|v| v + Vector3::new(0.5, 0.3, 0.2)));
        let mut t2 = t.clone();
        t2.extend(t.iter().map(|tr| tr.map(|v| v + 8)));
        match tetrahedralize(&p2, &t2, &[], "pYq") {
            Err(TetError::SelfIntersecting { count }) => assert!(count > 0),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn self_intersecting_surface_without_precheck_is_caught() {
        // Straight to TetGen (no `d` pre-check): its throw must come back as an error.
        let (p, t) = cube();
        let mut p2 = p.clone();
        p2.extend(p.iter().map(|v| v + Vector3::new(0.5, 0.3, 0.2)));
        let mut t2 = t.clone();
        t2.extend(t.iter().map(|tr| tr.map(|v| v + 8)));
        let (pc, tc) = to_c(&p2, &t2).unwrap();
        let sw = CString::new("pY").unwrap();
        let _g = TETGEN.lock().unwrap_or_else(|e| e.into_inner());
        unsafe {
            let r = hb_tetrahedralize(sw.as_ptr(), pc.as_ptr(), 16, tc.as_ptr(), t2.len() as c_int);
            assert!(!r.is_null());
            let code = hb_tet_code(r);
            hb_tet_free(r);
            assert_eq!(code, 3, "expected TetGen's self-intersection code");
        }
    }

    #[test]
    fn switches_are_validated() {
        assert!(validate_switches("pYq1.414").is_ok());
        assert!(validate_switches("pYq1.414/10a0.001O2").is_ok());
        for bad in ["pq", "pYk", "pYqq", "pYr", "pYd", "pY1", "pYqx", "pYq1.4.4"] {
            assert!(validate_switches(bad).is_err(), "{bad}");
        }
    }
}
