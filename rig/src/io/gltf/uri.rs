//! External buffers: the bytes a `buffers[i].uri` names.
use crate::error::FormatError;
use std::path::Path;

/// Loads `buffers[index]` of the glTF file `gltf` from its `uri`, `len` (`byteLength`) bytes.
pub fn load_buffer(
    gltf: &Path,
    index: usize,
    uri: &str,
    len: usize,
) -> Result<Vec<u8>, FormatError> {
    if uri.starts_with("data:") {
        return Err(FormatError::field(
            gltf,
            format!("buffers[{index}].uri"),
            "data URIs are not supported; use a .glb",
        ));
    }
    let base = gltf.parent().unwrap_or(Path::new("."));
    let p = base.join(uri);
    let data = std::fs::read(&p).map_err(|e| FormatError::io(p, e))?;
    if data.len() < len {
        return Err(FormatError::field(
            gltf,
            format!("buffers[{index}].byteLength"),
            format!("{len} bytes, the data has {}", data.len()),
        ));
    }
    Ok(data)
}
