//! NumPy `.npy` arrays (format versions 1, 2 and 3) of float32 or float64, C order.
//!
//! Reading accepts `<f4`, `>f4`, `<f8` and `>f8` in C order and rejects Fortran order, other
//! dtypes, a shape whose product disagrees with the data length, and a truncated file, each
//! with the header field named (`descr`, `fortran_order`, `shape`, `data`). Values are not
//! checked for finiteness here: callers name the element (frame, vertex) when they do.
use crate::error::FormatError;
use crate::io::atomic::write_atomic;
use std::path::Path;

const MAGIC: &[u8] = b"\x93NUMPY";

/// The element type of an array as stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NpyDtype {
    F32,
    F64,
}

/// A parsed array: shape and values (as stored, converted to the requested float type).
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray<T> {
    /// The array's shape, C order.
    pub shape: Vec<usize>,
    /// The dtype in the file.
    pub dtype: NpyDtype,
    /// `shape.iter().product()` values, C order.
    pub data: Vec<T>,
}

struct Header {
    dtype: NpyDtype,
    big_endian: bool,
    shape: Vec<usize>,
    data_start: usize,
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header, FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(err("magic", "not a .npy file (no \\x93NUMPY magic)".into()));
    }
    let major = bytes[6];
    let (len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(err("header", "truncated header".into()));
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(err("version", format!("format version {v} is not supported"))),
    };
    let end = start + len;
    if end > bytes.len() {
        return Err(err("header", format!("header of {len} bytes runs past the end of the file")));
    }
    let text = std::str::from_utf8(&bytes[start..end])
        .map_err(|_| err("header", "header is not ASCII/UTF-8".into()))?;
    let value_of = |key: &str| -> Result<&str, FormatError> {
        let pat = format!("'{key}'");
        let at = text.find(&pat).ok_or_else(|| err(key, "missing from the header".into()))?;
        let rest = text[at + pat.len()..].trim_start();
        let rest = rest
            .strip_prefix(':')
            .ok_or_else(|| err(key, "no ':' after the key".into()))?
            .trim_start();
        Ok(rest)
    };
    let descr = value_of("descr")?;
    let descr = descr
        .strip_prefix('\'')
        .and_then(|s| s.split('\'').next())
        .ok_or_else(|| err("descr", "not a quoted string".into()))?;
    let (dtype, big_endian) = match descr {
        "<f4" | "=f4" => (NpyDtype::F32, false),
        ">f4" => (NpyDtype::F32, true),
        "<f8" | "=f8" => (NpyDtype::F64, false),
        ">f8" => (NpyDtype::F64, true),
        other => return Err(err("descr", format!("dtype {other:?} is not float32 or float64"))),
    };
    let fortran = value_of("fortran_order")?;
    if fortran.starts_with("True") {
        return Err(err(
            "fortran_order",
            "Fortran-order arrays are not supported (save with C order)".into(),
        ));
    } else if !fortran.starts_with("False") {
        return Err(err("fortran_order", "not True or False".into()));
    }
    let shape_s = value_of("shape")?;
    let inner = shape_s
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| err("shape", "not a tuple".into()))?;
    let mut shape = Vec::new();
    for part in inner.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let n = part
            .trim_end_matches('L')
            .parse::<usize>()
            .map_err(|_| err("shape", format!("{part:?} is not a size")))?;
        shape.push(n);
    }
    Ok(Header { dtype, big_endian, shape, data_start: end })
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, FormatError> {
    crate::io::input::read_input(path)
}

fn decode<T>(
    path: &Path,
    bytes: &[u8],
    from32: impl Fn(f32) -> T,
    from64: impl Fn(f64) -> T,
) -> Result<NpyArray<T>, FormatError> {
    let h = parse_header(path, bytes)?;
    let count = h
        .shape
        .iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b))
        .ok_or_else(|| FormatError::field(path, "shape", "too large"))?;
    let size = match h.dtype {
        NpyDtype::F32 => 4,
        NpyDtype::F64 => 8,
    };
    let body = &bytes[h.data_start..];
    let need =
        count.checked_mul(size).ok_or_else(|| FormatError::field(path, "shape", "too large"))?;
    if body.len() != need {
        return Err(FormatError::field(
            path,
            "data",
            format!(
                "shape {:?} needs {need} bytes of data, the file has {} (truncated or wrong shape)",
                h.shape,
                body.len()
            ),
        ));
    }
    let data = match h.dtype {
        NpyDtype::F32 => body
            .chunks_exact(4)
            .map(|c| {
                let b = [c[0], c[1], c[2], c[3]];
                from32(if h.big_endian { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) })
            })
            .collect(),
        NpyDtype::F64 => body
            .chunks_exact(8)
            .map(|c| {
                let b = [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]];
                from64(if h.big_endian { f64::from_be_bytes(b) } else { f64::from_le_bytes(b) })
            })
            .collect(),
    };
    Ok(NpyArray { shape: h.shape, dtype: h.dtype, data })
}

/// Reads a float32 or float64 array as f32 (float64 values are rounded to the nearest f32).
pub fn read_npy_array_f32(path: &Path) -> Result<NpyArray<f32>, FormatError> {
    parse_npy_array_f32(path, &read_bytes(path)?)
}

/// Parses the bytes of an `.npy` file as f32 (see [`read_npy_array_f32`]); `path` names the
/// file in errors.
pub fn parse_npy_array_f32(path: &Path, bytes: &[u8]) -> Result<NpyArray<f32>, FormatError> {
    decode(path, bytes, |x| x, |x| x as f32)
}

/// Reads a float32 or float64 array as f64 (exactly).
pub fn read_npy_array_f64(path: &Path) -> Result<NpyArray<f64>, FormatError> {
    decode(path, &read_bytes(path)?, |x| x as f64, |x| x)
}

/// Reads a float32 or float64 array: `(shape, values as f32)`.
pub fn read_npy_f32(path: &Path) -> Result<(Vec<usize>, Vec<f32>), FormatError> {
    let a = read_npy_array_f32(path)?;
    Ok((a.shape, a.data))
}

/// Reads a float32 or float64 array: `(shape, values as f64)`.
pub fn read_npy_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>), FormatError> {
    let a = read_npy_array_f64(path)?;
    Ok((a.shape, a.data))
}

fn encode(shape: &[usize], descr: &str, body: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_s =
        if shape.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    // Pad so that the data starts at a multiple of 64 bytes; the header ends with '\n'.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + body.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(body);
    out
}

fn check_len(path: &Path, shape: &[usize], len: usize) -> Result<(), FormatError> {
    let n: usize = shape.iter().product();
    if n != len {
        return Err(FormatError::field(
            path,
            "shape",
            format!("shape {shape:?} holds {n} values, got {len}"),
        ));
    }
    Ok(())
}

/// Writes a little-endian float32 C-order array atomically (format version 1).
pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<(), FormatError> {
    check_len(path, shape, data.len())?;
    let body: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    write_atomic(path, &encode(shape, "<f4", &body))
}

/// Writes a little-endian float64 C-order array atomically (format version 1).
pub fn write_npy_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<(), FormatError> {
    check_len(path, shape, data.len())?;
    let body: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    write_atomic(path, &encode(shape, "<f8", &body))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let data: Vec<f32> = (0..24).map(|x| x as f32 * 0.1 - 1.0).collect();
        write_npy_f32(&p, &[2, 4, 3], &data).unwrap();
        assert_eq!(std::fs::read(&p).unwrap().len() % 64, (24 * 4) % 64);
        let (shape, back) = read_npy_f32(&p).unwrap();
        assert_eq!(shape, vec![2, 4, 3]);
        assert_eq!(back, data);
        let d64: Vec<f64> = (0..6).map(|x| x as f64 / 3.0).collect();
        write_npy_f64(&p, &[6], &d64).unwrap();
        assert_eq!(read_npy_f64(&p).unwrap(), (vec![6], d64.clone()));
        assert_eq!(read_npy_f32(&p).unwrap().1[1], (1.0f64 / 3.0) as f32);
        // Truncated.
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
        assert!(read_npy_f32(&p).unwrap_err().to_string().contains("data"));
        // Fortran order and other dtypes.
        let mut fb = bytes.clone();
        let at = bytes.windows(5).position(|w| w == b"False").unwrap();
        fb[at..at + 5].copy_from_slice(b"True ");
        std::fs::write(&p, &fb).unwrap();
        assert!(read_npy_f32(&p).unwrap_err().to_string().contains("fortran_order"));
        let mut ib = bytes.clone();
        let at = bytes.windows(3).position(|w| w == b"<f8").unwrap();
        ib[at..at + 3].copy_from_slice(b"<i8");
        std::fs::write(&p, &ib).unwrap();
        assert!(read_npy_f32(&p).unwrap_err().to_string().contains("descr"));
        std::fs::write(&p, b"hello").unwrap();
        assert!(read_npy_f32(&p).unwrap_err().to_string().contains("magic"));
        assert!(write_npy_f32(&p, &[2, 2], &[1.0]).is_err());
    }
}
