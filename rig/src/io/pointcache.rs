//! Point caches: MDD and PC2 files of vertex positions per frame, as Blender, Houdini, Maya
//! and 3ds Max export simulated or sculpted examples.
//!
//! Both formats store, for F frames (samples) of P points, F × P × 3 `f32` positions (x, y, z,
//! frame by frame, point by point) and no topology: the points are the vertices of a mesh in
//! its own order. A [`PointCache`] holds them as read, in the file's axes and units; nothing
//! is converted.
//!
//! # PC2 (3ds Max Point Cache 2, Blender's `io_export_pc2`)
//!
//! Little-endian. A 32-byte header: the 12 bytes `POINTCACHE2\0`, `i32` file version (1),
//! `i32` number of points, `f32` start frame, `f32` sample rate (frames *between* samples, not
//! samples per second), `i32` number of samples; then samples × points × 3 `f32`. Sample `i`
//! is at frame `start + i × sample rate`: that is [`PointCache::times`] (frame numbers).
//!
//! Blender 3.4's exporter (`io_export_pc2.py`, add-on version 1.1.2) writes the start frame of
//! its range as a float, its "Sampling" option (0.01 to 10 frames, default 1) as the sample
//! rate and `int((end - start) / sampling) + 1` samples, setting sub-frames for fractional
//! samples. The positions are the evaluated mesh ("Apply Modifiers", on by default: shape keys
//! and modifiers applied), in **object space** unless "Export into Worldspace" (off by default)
//! applies the object's world matrix, and then, with "Convert to Y-up" (**on** by default),
//! turned −90° about X: Blender's `(x, y, z)` is written as `(x, z, −y)`.
//!
//! # MDD (LightWave MotionDesigner, Blender's `io_shape_mdd`)
//!
//! Big-endian. `i32` frame count, `i32` point count, frame count × `f32` frame times, then
//! frame count × point count × 3 `f32`. The times are what the file stores
//! ([`PointCache::times`]); LightWave and Blender write seconds.
//!
//! Blender 3.4's exporter (`io_shape_mdd/export_mdd.py`) writes `end - start + 1` frames, the
//! times `i / fps` for `i = 0, 1, ...` (seconds from 0, whatever the start frame; its fps option
//! defaults to 25, the menu sets it to the scene's), and the evaluated mesh (shape keys and
//! modifiers applied) in **world space** with Blender's own **Z-up** axes: the Y/Z flip matrix
//! in its source is commented out and replaced by the identity. Its "Rest Frame" option (off
//! by default) writes one extra *first* frame, which is the evaluated mesh at the start frame
//! again (not the undeformed mesh), so that frames 0 and 1 are the same; it counts in the
//! header and has a time like any other. Blender's importer reads the same layout.
//!
//! # Checks
//!
//! The readers check the signature and version (PC2), that the counts are positive, that the
//! file is exactly as long as the counts say (with checked arithmetic, before allocating
//! anything: a huge count is a size mismatch, not an allocation), the PC2 start frame and
//! sample rate and the MDD times (finite), and every coordinate (finite; the error names the
//! frame and the point). A file of the other byte order fails on its version (PC2) or its size
//! (MDD) and the message says so when the swapped reading would fit.
use crate::error::FormatError;
use crate::io::atomic::write_atomic;
use std::path::Path;

/// The 12-byte signature a PC2 file starts with.
pub const PC2_SIGNATURE: &[u8; 12] = b"POINTCACHE2\0";
/// The PC2 header's length in bytes.
pub const PC2_HEADER: usize = 32;

/// A PC2 file's timing: sample `i` is at frame `start_frame + i × sample_rate`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pc2Timing {
    /// The frame of the first sample.
    pub start_frame: f32,
    /// Frames between two samples (Blender's "Sampling"; 1 = one sample per frame).
    pub sample_rate: f32,
}

/// Vertex positions per frame, as an MDD or PC2 file stores them.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCache {
    /// Number of frames (PC2: samples).
    pub frames: usize,
    /// Number of points (mesh vertices) per frame.
    pub points: usize,
    /// `frames × points × 3` values, shape (F, P, 3), C order, in the file's axes.
    pub positions: Vec<f32>,
    /// One time per frame, as the format stores it: MDD, the stored times (Blender writes
    /// seconds from 0); PC2, the frame numbers `start_frame + i × sample_rate`.
    pub times: Vec<f32>,
    /// The PC2 header's timing (`None` for a cache read from MDD).
    pub pc2: Option<Pc2Timing>,
}

impl PointCache {
    /// The position of `point` at `frame`.
    pub fn position(&self, frame: usize, point: usize) -> [f32; 3] {
        let i = (frame * self.points + point) * 3;
        [self.positions[i], self.positions[i + 1], self.positions[i + 2]]
    }

    /// The smallest and largest coordinates over all frames and points (`None` if empty).
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let mut it = self.positions.chunks_exact(3);
        let first = it.next()?;
        let (mut lo, mut hi) = ([first[0], first[1], first[2]], [first[0], first[1], first[2]]);
        for p in it {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        Some((lo, hi))
    }
}

fn le_i32(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn be_i32(b: &[u8], at: usize) -> i32 {
    i32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn le_f32(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// A count from the header: positive, as usize.
fn count(path: &Path, field: &str, v: i32) -> Result<usize, FormatError> {
    if v < 0 {
        return Err(FormatError::field(path, field, format!("{v} is negative")));
    }
    if v == 0 {
        return Err(FormatError::field(path, field, "is 0 (an empty cache)"));
    }
    Ok(v as usize)
}

/// `header + extra + frames × points × 12`, or `None` on overflow.
fn needed(header: usize, extra: usize, frames: usize, points: usize) -> Option<usize> {
    frames.checked_mul(points)?.checked_mul(12)?.checked_add(extra)?.checked_add(header)
}

fn size_error(path: &Path, what: String, need: Option<usize>, len: usize) -> FormatError {
    let message = match need {
        None => format!("{what}: too large (the size overflows), the file has {len} bytes"),
        Some(n) if len < n => {
            format!("{what} need {n} bytes, the file has {len} (truncated or wrong counts)")
        }
        Some(n) => {
            format!("{what} need {n} bytes, the file has {len} ({} bytes too many)", len - n)
        }
    };
    FormatError::field(path, "size", message)
}

/// Decodes `frames × points × 3` floats from `body` (whose length was checked) and checks
/// each one is finite, naming the frame and point of the first that is not.
fn positions(
    path: &Path,
    body: &[u8],
    points: usize,
    read: fn([u8; 4]) -> f32,
) -> Result<Vec<f32>, FormatError> {
    let values: Vec<f32> = body.chunks_exact(4).map(|c| read([c[0], c[1], c[2], c[3]])).collect();
    check_finite(path, &values, points)?;
    Ok(values)
}

fn check_finite(path: &Path, values: &[f32], points: usize) -> Result<(), FormatError> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        let (frame, point, axis) = (i / 3 / points.max(1), i / 3 % points.max(1), i % 3);
        return Err(FormatError::field(
            path,
            format!("frame {frame}, point {point}"),
            format!("{} coordinate is {}", ["x", "y", "z"][axis], values[i]),
        ));
    }
    Ok(())
}

/// Parses the bytes of a PC2 file; `path` names the file in errors.
pub fn parse_pc2(path: &Path, bytes: &[u8]) -> Result<PointCache, FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    if bytes.len() < 12 || &bytes[..12] != PC2_SIGNATURE {
        let shown = String::from_utf8_lossy(&bytes[..bytes.len().min(12)]).into_owned();
        return Err(err(
            "signature",
            format!("not a PC2 file (expected \"POINTCACHE2\\0\", found {shown:?})"),
        ));
    }
    if bytes.len() < PC2_HEADER {
        return Err(err(
            "header",
            format!("truncated: the header is {PC2_HEADER} bytes, the file has {}", bytes.len()),
        ));
    }
    let version = le_i32(bytes, 12);
    if version != 1 {
        let hint = if be_i32(bytes, 12) == 1 {
            " (it reads 1 big-endian: PC2 is little-endian)"
        } else {
            ""
        };
        return Err(err(
            "version",
            format!("file version {version} is not supported (1 is){hint}"),
        ));
    }
    let points = count(path, "points", le_i32(bytes, 16))?;
    let start_frame = le_f32(bytes, 20);
    let sample_rate = le_f32(bytes, 24);
    let samples = count(path, "samples", le_i32(bytes, 28))?;
    if !start_frame.is_finite() {
        return Err(err("start frame", format!("{start_frame} is not finite")));
    }
    if !(sample_rate.is_finite() && sample_rate > 0.0) {
        return Err(err("sample rate", format!("{sample_rate} is not a positive number")));
    }
    let need = needed(PC2_HEADER, 0, samples, points);
    if need != Some(bytes.len()) {
        let what = format!("{points} points × {samples} samples");
        return Err(size_error(path, what, need, bytes.len()));
    }
    let positions = positions(path, &bytes[PC2_HEADER..], points, f32::from_le_bytes)?;
    let times =
        (0..samples).map(|i| (start_frame as f64 + i as f64 * sample_rate as f64) as f32).collect();
    Ok(PointCache {
        frames: samples,
        points,
        positions,
        times,
        pc2: Some(Pc2Timing { start_frame, sample_rate }),
    })
}

/// Parses the bytes of an MDD file; `path` names the file in errors.
pub fn parse_mdd(path: &Path, bytes: &[u8]) -> Result<PointCache, FormatError> {
    if bytes.len() < 8 {
        return Err(FormatError::field(
            path,
            "header",
            format!("truncated: the header is 8 bytes, the file has {}", bytes.len()),
        ));
    }
    let (raw_frames, raw_points) = (be_i32(bytes, 0), be_i32(bytes, 4));
    // What the counts would be little-endian, for the hint when they do not fit.
    let swapped = (le_i32(bytes, 0), le_i32(bytes, 4));
    let fits_swapped = || {
        swapped.0 > 0
            && swapped.1 > 0
            && needed(8, swapped.0 as usize * 4, swapped.0 as usize, swapped.1 as usize)
                == Some(bytes.len())
    };
    let hint = |e: FormatError| match e {
        FormatError::Field { path, field, message } if fits_swapped() => FormatError::Field {
            path,
            field,
            message: format!(
                "{message}; read little-endian the counts ({} frames, {} points) would fit: \
                 MDD is big-endian",
                swapped.0, swapped.1
            ),
        },
        e => e,
    };
    let frames = count(path, "frames", raw_frames).map_err(hint)?;
    let points = count(path, "points", raw_points).map_err(hint)?;
    // frames ≤ i32::MAX, so frames × 4 does not overflow a 64-bit usize; checked anyway.
    let need = frames.checked_mul(4).and_then(|t| needed(8, t, frames, points));
    if need != Some(bytes.len()) {
        let what = format!("{frames} frames × {points} points");
        return Err(hint(size_error(path, what, need, bytes.len())));
    }
    let times: Vec<f32> = bytes[8..8 + frames * 4]
        .chunks_exact(4)
        .map(|c| f32::from_be_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if let Some(f) = times.iter().position(|t| !t.is_finite()) {
        return Err(FormatError::field(
            path,
            "times",
            format!("frame {f}: time {} is not finite", times[f]),
        ));
    }
    let positions = positions(path, &bytes[8 + frames * 4..], points, f32::from_be_bytes)?;
    Ok(PointCache { frames, points, positions, times, pc2: None })
}

/// Reads a `.pc2` or `.mdd` file (by its extension, any case).
pub fn read_point_cache(path: &Path) -> Result<PointCache, FormatError> {
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    let parse = match ext.as_deref() {
        Some("pc2") => parse_pc2,
        Some("mdd") => parse_mdd,
        _ => {
            return Err(FormatError::field(
                path,
                "extension",
                "not a point cache: expected .pc2 (Point Cache 2) or .mdd (MDD)",
            ))
        }
    };
    parse(path, &crate::io::input::read_input(path)?)
}

/// Checks a cache before writing: positive counts that fit an `i32`, the lengths, finite
/// values. Returns the counts as `i32`.
fn check_for_writing(path: &Path, c: &PointCache) -> Result<(i32, i32), FormatError> {
    let small = |field: &str, n: usize| -> Result<i32, FormatError> {
        match i32::try_from(n) {
            Ok(v) if v > 0 => Ok(v),
            _ => Err(FormatError::field(path, field, format!("{n} is not in 1..=2^31-1"))),
        }
    };
    let frames = small("frames", c.frames)?;
    let points = small("points", c.points)?;
    let n = c.frames.checked_mul(c.points).and_then(|n| n.checked_mul(3));
    if n != Some(c.positions.len()) {
        return Err(FormatError::field(
            path,
            "positions",
            format!(
                "{} values for {} frames × {} points × 3 ({n:?})",
                c.positions.len(),
                c.frames,
                c.points
            ),
        ));
    }
    check_finite(path, &c.positions, c.points)?;
    Ok((frames, points))
}

/// Encodes a cache as PC2 bytes (its [`PointCache::pc2`] timing; `times` is not written).
pub fn encode_pc2(path: &Path, c: &PointCache) -> Result<Vec<u8>, FormatError> {
    let (frames, points) = check_for_writing(path, c)?;
    let t = c.pc2.ok_or_else(|| {
        FormatError::field(
            path,
            "sample rate",
            "the cache has no PC2 start frame and sample rate (`pc2` is None)",
        )
    })?;
    if !(t.start_frame.is_finite() && t.sample_rate.is_finite() && t.sample_rate > 0.0) {
        return Err(FormatError::field(
            path,
            "sample rate",
            format!(
                "start frame {} and sample rate {} must be finite, the rate > 0",
                t.start_frame, t.sample_rate
            ),
        ));
    }
    let mut out = Vec::with_capacity(PC2_HEADER + c.positions.len() * 4);
    out.extend_from_slice(PC2_SIGNATURE);
    out.extend_from_slice(&1i32.to_le_bytes());
    out.extend_from_slice(&points.to_le_bytes());
    out.extend_from_slice(&t.start_frame.to_le_bytes());
    out.extend_from_slice(&t.sample_rate.to_le_bytes());
    out.extend_from_slice(&frames.to_le_bytes());
    out.extend(c.positions.iter().flat_map(|v| v.to_le_bytes()));
    Ok(out)
}

/// Encodes a cache as MDD bytes (its `times` as the frame times).
pub fn encode_mdd(path: &Path, c: &PointCache) -> Result<Vec<u8>, FormatError> {
    let (frames, points) = check_for_writing(path, c)?;
    if c.times.len() != c.frames {
        return Err(FormatError::field(
            path,
            "times",
            format!("{} times for {} frames", c.times.len(), c.frames),
        ));
    }
    if let Some(f) = c.times.iter().position(|t| !t.is_finite()) {
        return Err(FormatError::field(
            path,
            "times",
            format!("frame {f}: time {} is not finite", c.times[f]),
        ));
    }
    let mut out = Vec::with_capacity(8 + (c.times.len() + c.positions.len()) * 4);
    out.extend_from_slice(&frames.to_be_bytes());
    out.extend_from_slice(&points.to_be_bytes());
    out.extend(c.times.iter().flat_map(|v| v.to_be_bytes()));
    out.extend(c.positions.iter().flat_map(|v| v.to_be_bytes()));
    Ok(out)
}

/// Writes a PC2 file atomically (see [`encode_pc2`]).
pub fn write_pc2(path: &Path, c: &PointCache) -> Result<(), FormatError> {
    write_atomic(path, &encode_pc2(path, c)?)
}

/// Writes an MDD file atomically (see [`encode_mdd`]).
pub fn write_mdd(path: &Path, c: &PointCache) -> Result<(), FormatError> {
    write_atomic(path, &encode_mdd(path, c)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2 frames of 2 points: (frame + 1) × (point + 1) × (1, 2, 3).
    fn two_by_two() -> Vec<f32> {
        let mut v = Vec::new();
        for f in 0..2 {
            for p in 0..2 {
                let s = ((f + 1) * (p + 1)) as f32;
                v.extend([s, 2.0 * s, 3.0 * s]);
            }
        }
        v
    }

    fn floats_le(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn floats_be(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_be_bytes()).collect()
    }

    /// A hand-written PC2 file: 2 points, 2 samples from frame 10 every 0.5 frames.
    fn pc2_bytes() -> Vec<u8> {
        let mut b = b"POINTCACHE2\0".to_vec();
        b.extend([1, 0, 0, 0]); // version 1, little-endian
        b.extend([2, 0, 0, 0]); // 2 points
        b.extend([0x00, 0x00, 0x20, 0x41]); // start frame 10.0
        b.extend([0x00, 0x00, 0x00, 0x3f]); // sample rate 0.5
        b.extend([2, 0, 0, 0]); // 2 samples
        b.extend(floats_le(&two_by_two()));
        b
    }

    /// A hand-written MDD file: 2 frames at 0 s and 0.04 s, 2 points.
    fn mdd_bytes() -> Vec<u8> {
        let mut b = vec![0, 0, 0, 2, 0, 0, 0, 2]; // 2 frames, 2 points, big-endian
        b.extend(floats_be(&[0.0, 0.04]));
        b.extend(floats_be(&two_by_two()));
        b
    }

    fn pc2_err(bytes: &[u8]) -> String {
        parse_pc2(Path::new("in.pc2"), bytes).unwrap_err().to_string()
    }

    fn mdd_err(bytes: &[u8]) -> String {
        parse_mdd(Path::new("in.mdd"), bytes).unwrap_err().to_string()
    }

    #[test]
    fn pointcache_pc2_hand_written_little_endian() {
        let c = parse_pc2(Path::new("in.pc2"), &pc2_bytes()).unwrap();
        assert_eq!((c.frames, c.points), (2, 2));
        assert_eq!(c.positions, two_by_two());
        assert_eq!(c.position(1, 1), [4.0, 8.0, 12.0]);
        assert_eq!(c.times, vec![10.0, 10.5]);
        assert_eq!(c.pc2, Some(Pc2Timing { start_frame: 10.0, sample_rate: 0.5 }));
        assert_eq!(c.bounds(), Some(([1.0, 2.0, 3.0], [4.0, 8.0, 12.0])));
        assert_eq!(encode_pc2(Path::new("out.pc2"), &c).unwrap(), pc2_bytes());
    }

    #[test]
    fn pointcache_pc2_big_endian_fails() {
        // The same file with every 4-byte field after the signature in big-endian order.
        let mut b = pc2_bytes();
        for w in b[12..].chunks_exact_mut(4) {
            w.reverse();
        }
        let e = pc2_err(&b);
        assert!(e.starts_with("in.pc2: version: file version 16777216 is not supported"), "{e}");
        assert!(e.contains("it reads 1 big-endian: PC2 is little-endian"), "{e}");
    }

    #[test]
    fn pointcache_mdd_hand_written_big_endian() {
        let c = parse_mdd(Path::new("in.mdd"), &mdd_bytes()).unwrap();
        assert_eq!((c.frames, c.points), (2, 2));
        assert_eq!(c.positions, two_by_two());
        assert_eq!(c.times, vec![0.0, 0.04]);
        assert_eq!(c.pc2, None);
        assert_eq!(encode_mdd(Path::new("out.mdd"), &c).unwrap(), mdd_bytes());
    }

    #[test]
    fn pointcache_mdd_little_endian_fails() {
        let mut b = mdd_bytes();
        for w in b.chunks_exact_mut(4) {
            w.reverse();
        }
        let e = mdd_err(&b);
        assert!(e.starts_with("in.mdd: size: 33554432 frames × 33554432 points need "), "{e}");
        assert!(e.contains("the file has 64 (truncated or wrong counts)"), "{e}");
        assert!(e.contains("read little-endian the counts (2 frames, 2 points) would fit"), "{e}");
    }

    #[test]
    fn pointcache_round_trips_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        // Values whose bits matter: negative zero, subnormals, the extremes.
        let mut positions: Vec<f32> =
            (0..3 * 7 * 3).map(|i| (i as f32 * 0.37).sin() * 1e3).collect();
        positions[0] = -0.0;
        positions[1] = f32::MIN_POSITIVE / 8.0;
        positions[2] = f32::MAX;
        positions[3] = f32::MIN;
        let c = PointCache {
            frames: 3,
            points: 7,
            positions,
            times: vec![0.0, 1.0 / 24.0, 2.0 / 24.0],
            pc2: None,
        };
        let mdd = dir.path().join("a.MDD");
        write_mdd(&mdd, &c).unwrap();
        let back = read_point_cache(&mdd).unwrap();
        assert_eq!(
            back.positions.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            c.positions.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(back, c);
        let bytes = std::fs::read(&mdd).unwrap();
        let again = dir.path().join("b.mdd");
        write_mdd(&again, &back).unwrap();
        assert_eq!(std::fs::read(&again).unwrap(), bytes);
        // Without PC2 timing a cache cannot be written as PC2; with it, it round-trips.
        let pc2 = dir.path().join("a.pc2");
        let e = write_pc2(&pc2, &c).unwrap_err().to_string();
        assert!(e.contains("a.pc2: sample rate: the cache has no PC2 start frame"), "{e}");
        let c2 = PointCache {
            times: vec![-3.0, -0.5, 2.0],
            pc2: Some(Pc2Timing { start_frame: -3.0, sample_rate: 2.5 }),
            ..c
        };
        write_pc2(&pc2, &c2).unwrap();
        assert_eq!(std::fs::metadata(&pc2).unwrap().len(), 32 + 3 * 7 * 12);
        let back = read_point_cache(&pc2).unwrap();
        assert_eq!(back, c2);
        let bytes = std::fs::read(&pc2).unwrap();
        write_pc2(&again.with_extension("pc2"), &back).unwrap();
        assert_eq!(std::fs::read(again.with_extension("pc2")).unwrap(), bytes);
    }

    #[test]
    fn pointcache_pc2_errors() {
        let good = pc2_bytes();
        assert!(pc2_err(b"").contains("in.pc2: signature: not a PC2 file"));
        let e = pc2_err(b"POINTCACHE3\0aaaaaaaaaaaaaaaaaaaa");
        assert!(
            e.contains(
                "signature: not a PC2 file (expected \"POINTCACHE2\\0\", found \"POINTCACHE3\\0\")"
            ),
            "{e}"
        );
        let e = pc2_err(&good[..20]);
        assert_eq!(e, "in.pc2: header: truncated: the header is 32 bytes, the file has 20");
        let mut b = good.clone();
        b[12] = 2;
        assert_eq!(pc2_err(&b), "in.pc2: version: file version 2 is not supported (1 is)");
        let mut b = good.clone();
        b[16..20].copy_from_slice(&(-2i32).to_le_bytes());
        assert_eq!(pc2_err(&b), "in.pc2: points: -2 is negative");
        let mut b = good.clone();
        b[28..32].copy_from_slice(&0i32.to_le_bytes());
        assert_eq!(pc2_err(&b), "in.pc2: samples: is 0 (an empty cache)");
        // Huge counts: no allocation, a size mismatch.
        let mut b = good.clone();
        b[16..20].copy_from_slice(&i32::MAX.to_le_bytes());
        b[28..32].copy_from_slice(&i32::MAX.to_le_bytes());
        let e = pc2_err(&b);
        assert!(e.starts_with("in.pc2: size: 2147483647 points × 2147483647 samples"), "{e}");
        let mut b = good.clone();
        b[16..20].copy_from_slice(&1_000_000i32.to_le_bytes());
        assert_eq!(
            pc2_err(&b),
            "in.pc2: size: 1000000 points × 2 samples need 24000032 bytes, the file has 80 \
             (truncated or wrong counts)"
        );
        // Truncated data and trailing bytes.
        assert_eq!(
            pc2_err(&good[..good.len() - 1]),
            "in.pc2: size: 2 points × 2 samples need 80 bytes, the file has 79 \
             (truncated or wrong counts)"
        );
        let mut b = good.clone();
        b.extend([0; 5]);
        assert_eq!(
            pc2_err(&b),
            "in.pc2: size: 2 points × 2 samples need 80 bytes, the file has 85 (5 bytes too many)"
        );
        // Timing.
        let mut b = good.clone();
        b[20..24].copy_from_slice(&f32::NAN.to_le_bytes());
        assert_eq!(pc2_err(&b), "in.pc2: start frame: NaN is not finite");
        let mut b = good.clone();
        b[24..28].copy_from_slice(&0f32.to_le_bytes());
        assert_eq!(pc2_err(&b), "in.pc2: sample rate: 0 is not a positive number");
        // A non-finite coordinate: frame 1, point 0, y.
        let mut b = good.clone();
        let at = 32 + (2 * 3 + 1) * 4;
        b[at..at + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
        assert_eq!(pc2_err(&b), "in.pc2: frame 1, point 0: y coordinate is inf");
    }

    #[test]
    fn pointcache_mdd_errors() {
        let good = mdd_bytes();
        assert_eq!(
            mdd_err(&good[..5]),
            "in.mdd: header: truncated: the header is 8 bytes, the file has 5"
        );
        let mut b = good.clone();
        b[0..4].copy_from_slice(&(-1i32).to_be_bytes());
        assert_eq!(mdd_err(&b), "in.mdd: frames: -1 is negative");
        let mut b = good.clone();
        b[4..8].copy_from_slice(&0i32.to_be_bytes());
        assert_eq!(mdd_err(&b), "in.mdd: points: is 0 (an empty cache)");
        let mut b = good.clone();
        b[0..8].copy_from_slice(&[0x7f, 0xff, 0xff, 0xff, 0x7f, 0xff, 0xff, 0xff]);
        let e = mdd_err(&b);
        assert!(e.starts_with("in.mdd: size: 2147483647 frames × 2147483647 points"), "{e}");
        assert_eq!(
            mdd_err(&good[..good.len() - 4]),
            "in.mdd: size: 2 frames × 2 points need 64 bytes, the file has 60 \
             (truncated or wrong counts)"
        );
        let mut b = good.clone();
        b.push(0);
        assert_eq!(
            mdd_err(&b),
            "in.mdd: size: 2 frames × 2 points need 64 bytes, the file has 65 (1 bytes too many)"
        );
        let mut b = good.clone();
        b[12..16].copy_from_slice(&f32::NAN.to_be_bytes());
        assert_eq!(mdd_err(&b), "in.mdd: times: frame 1: time NaN is not finite");
        let mut b = good.clone();
        let at = 16 + (2 * 3 + 3 + 2) * 4; // frame 1, point 1, z
        b[at..at + 4].copy_from_slice(&f32::NEG_INFINITY.to_be_bytes());
        assert_eq!(mdd_err(&b), "in.mdd: frame 1, point 1: z coordinate is -inf");
    }

    #[test]
    fn pointcache_read_by_extension_and_writer_checks() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cache.abc");
        std::fs::write(&p, pc2_bytes()).unwrap();
        let e = read_point_cache(&p).unwrap_err().to_string();
        assert!(e.ends_with("cache.abc: extension: not a point cache: expected .pc2 (Point Cache 2) or .mdd (MDD)"), "{e}");
        let e = read_point_cache(&dir.path().join("missing.pc2")).unwrap_err();
        assert!(crate::error_chain(&e).contains("missing.pc2"));
        let p = dir.path().join("cache.Pc2");
        std::fs::write(&p, pc2_bytes()).unwrap();
        assert_eq!(read_point_cache(&p).unwrap().frames, 2);
        // A PC2 file named .mdd fails on its size, naming the file.
        let p = dir.path().join("wrong.mdd");
        std::fs::write(&p, pc2_bytes()).unwrap();
        assert!(read_point_cache(&p).unwrap_err().to_string().contains("wrong.mdd: size:"));

        let c = parse_mdd(Path::new("in.mdd"), &mdd_bytes()).unwrap();
        let out = dir.path().join("out.mdd");
        let bad = PointCache { positions: vec![0.0; 11], ..c.clone() };
        assert!(write_mdd(&out, &bad)
            .unwrap_err()
            .to_string()
            .contains("out.mdd: positions: 11 values for 2 frames × 2 points × 3"));
        let bad = PointCache { times: vec![0.0], ..c.clone() };
        assert!(write_mdd(&out, &bad)
            .unwrap_err()
            .to_string()
            .contains("out.mdd: times: 1 times for 2 frames"));
        let mut bad = c.clone();
        bad.positions[4] = f32::NAN;
        assert_eq!(
            write_mdd(&out, &bad).unwrap_err().to_string(),
            format!("{}: frame 0, point 1: y coordinate is NaN", out.display())
        );
        let bad = PointCache { frames: 0, positions: vec![], times: vec![], ..c.clone() };
        assert!(write_mdd(&out, &bad)
            .unwrap_err()
            .to_string()
            .contains("frames: 0 is not in 1..=2^31-1"));
        assert!(!out.exists());
    }
}
