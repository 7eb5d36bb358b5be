//! External buffers: what a `buffers[i].uri` may name, and how much of it is read.
//!
//! - `data:` URIs (`data:[<media type>];base64,<data>`) are decoded, never to more bytes than
//!   the buffer may have: the decoded size is known from the text's length and checked (see
//!   below) before anything is allocated.
//! - Any other URI must be a relative reference (RFC 3986 §4.2), resolved against the folder of
//!   the glTF file, as glTF 2.0 (§3.3.3, "URIs") says: percent-decoded, `../` allowed (assets
//!   that share a folder of buffers are normal). Absolute paths (also once decoded, such as
//!   `%2Fetc%2Fpasswd`), network paths (`//host/...`), `file:` and every other scheme, queries
//!   and fragments are refused with an error naming the file and `buffers[i].uri`.
//! - What it names must be a regular file once symlinks are followed (a symlink is followed
//!   wherever it points: whoever made it meant it). FIFOs, devices and directories are refused
//!   before they are opened ([`crate::io::input::open_input`]), so nothing blocks or reads for
//!   ever.
//! - Size: `byteLength` is the buffer's length. The only slack the glTF spec gives is the GLB
//!   BIN chunk's padding ("up to 3 bytes bigger than the JSON-defined `buffer.byteLength` to
//!   satisfy GLB padding requirements"); an external file or a `data:` URI must have exactly
//!   `byteLength` bytes, or at most `byteLength` rounded up to a multiple of 4 (that same
//!   padding, which some exporters write). Any other size is an error naming both sizes, and no
//!   more than that is ever read.
//!
//! Images are never read, nor their URIs looked at: this program has no use for them.
use crate::error::FormatError;
use crate::io::input::open_input;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The most bytes a buffer of `byte_length` may have in its file: `byteLength` rounded up to a
/// multiple of 4 (see the module doc).
pub fn max_buffer_bytes(byte_length: usize) -> usize {
    byte_length.checked_next_multiple_of(4).unwrap_or(usize::MAX)
}

/// Loads `buffers[index]` of the glTF file `gltf` from its `uri`: `byte_length` bytes (plus at
/// most the padding to a multiple of 4), see the module doc.
pub fn load_buffer(
    gltf: &Path,
    index: usize,
    uri: &str,
    byte_length: usize,
) -> Result<Vec<u8>, FormatError> {
    let uri_err = |msg: String| FormatError::field(gltf, format!("buffers[{index}].uri"), msg);
    let size_err = |what: String, size: usize| {
        FormatError::field(
            gltf,
            format!("buffers[{index}].byteLength"),
            format!(
                "{byte_length} bytes, but {what} has {size} bytes (it must have {byte_length}, \
                 or at most {} with padding to a multiple of 4)",
                max_buffer_bytes(byte_length)
            ),
        )
    };
    if uri.get(..5).is_some_and(|s| s.eq_ignore_ascii_case("data:")) {
        return decode_data_uri(&uri[5..], byte_length).map_err(|e| match e {
            DataError::Uri(m) => uri_err(m),
            DataError::Size(size) => size_err("its data: URI".into(), size),
        });
    }
    let resolved = resolve(gltf, uri).map_err(uri_err)?;
    let shown = format!("{uri:?} (resolved to {})", resolved.display());
    let (file, size) =
        open_input(&resolved).map_err(|e| uri_err(format!("{shown}: {}", reason(e))))?;
    let max = max_buffer_bytes(byte_length);
    if size < byte_length as u64 || size > max as u64 {
        return Err(size_err(shown, usize::try_from(size).unwrap_or(usize::MAX)));
    }
    let size = size as usize; // at most `max`
    let mut out = Vec::new();
    out.try_reserve_exact(size)
        .map_err(|_| uri_err(format!("{shown}: cannot allocate {size} bytes to read it")))?;
    file.take(size as u64).read_to_end(&mut out).map_err(|e| uri_err(format!("{shown}: {e}")))?;
    if out.len() < byte_length {
        return Err(size_err(format!("{shown} (shrunk while being read)"), out.len()));
    }
    Ok(out)
}

/// What a [`FormatError`] of opening a file says, without the path (the caller names it).
fn reason(e: FormatError) -> String {
    match e {
        FormatError::Io { source, .. } => source.to_string(),
        FormatError::Field { message, .. } => message,
        other => other.to_string(),
    }
}

/// The file a relative URI names: percent-decoded and joined to the glTF file's folder.
/// Everything but a relative reference to a file is refused (see the module doc).
pub fn resolve(gltf: &Path, uri: &str) -> Result<PathBuf, String> {
    const ONLY: &str = "only relative URIs (resolved against the glTF file's folder) and \
                        data: URIs are allowed";
    if uri.is_empty() {
        return Err(format!("empty: {ONLY}"));
    }
    let first_segment = uri.split(['/', '?', '#']).next().unwrap_or("");
    if let Some(colon) = first_segment.find(':') {
        let scheme = &first_segment[..colon];
        let is_scheme = scheme.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
            && scheme.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'));
        return Err(if is_scheme {
            format!("{uri:?} is a {scheme}: URI: {ONLY}")
        } else {
            format!("{uri:?}: a ':' in the first segment of a relative URI (write ./{first_segment}): {ONLY}")
        });
    }
    if uri.starts_with('/') || uri.starts_with('\\') {
        return Err(format!("{uri:?} is an absolute path: {ONLY}"));
    }
    if uri.contains(['?', '#']) {
        return Err(format!("{uri:?} has a query or fragment, which names no file: {ONLY}"));
    }
    let decoded = percent_decode(uri).map_err(|at| {
        format!("{uri:?}: byte {at} starts an invalid percent-escape (expected %XX)")
    })?;
    let decoded = String::from_utf8(decoded)
        .map_err(|_| format!("{uri:?}: percent-decodes to bytes that are not UTF-8"))?;
    if decoded.contains('\0') {
        return Err(format!("{uri:?}: percent-decodes to a name with a NUL byte"));
    }
    if decoded.starts_with('/') || decoded.starts_with('\\') || Path::new(&decoded).is_absolute() {
        return Err(format!("{uri:?} percent-decodes to an absolute path: {ONLY}"));
    }
    let base = match gltf.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    Ok(base.join(decoded))
}

/// `%XX` escapes decoded; the error is the byte offset of a malformed escape.
fn percent_decode(s: &str) -> Result<Vec<u8>, usize> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = |c: u8| (c as char).to_digit(16);
            match (b.get(i + 1).and_then(|&c| hex(c)), b.get(i + 2).and_then(|&c| hex(c))) {
                (Some(h), Some(l)) => out.push((h * 16 + l) as u8),
                _ => return Err(i),
            }
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    Ok(out)
}

enum DataError {
    Uri(String),
    /// The decoded size, out of bounds.
    Size(usize),
}

/// Decodes the part of a `data:` URI after `data:`; the decoded size is checked against
/// `byte_length` before decoding.
fn decode_data_uri(rest: &str, byte_length: usize) -> Result<Vec<u8>, DataError> {
    let comma = rest
        .find(',')
        .ok_or_else(|| DataError::Uri("a data: URI without ',' before its data".into()))?;
    let (meta, payload) = (&rest[..comma], &rest.as_bytes()[comma + 1..]);
    if !meta.to_ascii_lowercase().ends_with(";base64") {
        return Err(DataError::Uri(format!(
            "data:{meta},...: only base64 data: URIs are supported (data:...;base64,...)"
        )));
    }
    let mut p = payload;
    for _ in 0..2 {
        if let [head @ .., b'='] = p {
            p = head;
        }
    }
    let rem = p.len() % 4;
    if rem == 1 {
        return Err(DataError::Uri(format!(
            "its base64 data has {} characters, which no byte count gives",
            p.len()
        )));
    }
    let decoded = p.len() / 4 * 3 + [0, 0, 1, 2][rem];
    if decoded < byte_length || decoded > max_buffer_bytes(byte_length) {
        return Err(DataError::Size(decoded));
    }
    let mut out = Vec::new();
    out.try_reserve_exact(decoded)
        .map_err(|_| DataError::Uri(format!("cannot allocate {decoded} bytes to decode it")))?;
    let value = |at: usize| -> Result<u32, DataError> {
        let c = p[at];
        Ok(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => {
                return Err(DataError::Uri(format!(
                    "character {at} of its base64 data ({:?}) is not base64",
                    c as char
                )))
            }
        } as u32)
    };
    for start in (0..p.len()).step_by(4) {
        let n = (p.len() - start).min(4);
        let mut v = 0u32;
        for k in 0..4 {
            v = (v << 6) | if k < n { value(start + k)? } else { 0 };
        }
        let bytes = [(v >> 16) as u8, (v >> 8) as u8, v as u8];
        out.extend_from_slice(&bytes[..n - 1]);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_decodes_and_is_bounded() {
        let d = |s: &str, n: usize| {
            decode_data_uri(s, n).map_err(|e| match e {
                DataError::Uri(m) => m,
                DataError::Size(s) => format!("size {s}"),
            })
        };
        assert_eq!(d("application/octet-stream;base64,AAECAw==", 4).unwrap(), vec![0, 1, 2, 3]);
        assert_eq!(d(";base64,TWFu", 3).unwrap(), b"Man");
        assert_eq!(d(";BASE64,TWE", 2).unwrap(), b"Ma");
        assert_eq!(d(";base64,TQ==", 1).unwrap(), b"M");
        // Padding to a multiple of 4 is allowed, more is not; less never is.
        assert_eq!(d(";base64,AAAAAA==", 3).unwrap(), vec![0; 4]);
        assert_eq!(d(";base64,AAAAAAAA", 3).unwrap_err(), "size 6");
        assert_eq!(d(";base64,AAAA", 4).unwrap_err(), "size 3");
        assert!(d(";base64,AA*A", 3).unwrap_err().contains("character 2"));
        assert!(d("text/plain,abc", 3).unwrap_err().contains("only base64"));
        assert!(d(";base64,A", 0).unwrap_err().contains("no byte count"));
    }

    #[test]
    fn only_relative_references_resolve() {
        let g = Path::new("/data/assets/model.gltf");
        let ok = |u: &str| resolve(g, u).unwrap();
        assert_eq!(ok("mesh.bin"), Path::new("/data/assets/mesh.bin"));
        assert_eq!(ok("../shared/a%20b.bin"), Path::new("/data/assets/../shared/a b.bin"));
        assert_eq!(ok("./c:d.bin"), Path::new("/data/assets/./c:d.bin"));
        assert_eq!(resolve(Path::new("model.gltf"), "m.bin").unwrap(), Path::new("./m.bin"));
        for (u, why) in [
            ("/etc/passwd", "absolute path"),
            ("//host/share/m.bin", "absolute path"),
            ("%2Fetc%2Fpasswd", "decodes to an absolute path"),
            ("file:///etc/passwd", "file: URI"),
            ("file:m.bin", "file: URI"),
            ("FILE:m.bin", "FILE: URI"),
            ("http://example.com/m.bin", "http: URI"),
            ("C:m.bin", "C: URI"),
            ("m.bin?x=1", "query or fragment"),
            ("m.bin#x", "query or fragment"),
            ("m%2.bin", "invalid percent-escape"),
            ("m%00.bin", "NUL"),
            ("", "empty"),
        ] {
            let e = resolve(g, u).unwrap_err();
            assert!(e.contains(why), "{u}: {e}");
        }
    }
}
