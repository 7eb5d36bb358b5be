//! Opening the files a user names: only regular files (after following symlinks) are read,
//! and never more bytes than they had when opened.
//!
//! A path that names a FIFO would block `open` for ever, `/dev/zero` would be read until the
//! memory runs out, a directory gives an unhelpful OS error: every reader in [`crate::io`]
//! opens its input through [`read_input`] (or [`open_input`] for streaming), which checks the
//! file type *before* opening (so a FIFO is never opened) and again on the opened handle (so a
//! file swapped in between is caught), and which reads at most the size the file had when it
//! was opened.
use crate::error::FormatError;
use std::io::Read;
use std::path::Path;

/// What the path is, for the error message.
fn kind(m: &std::fs::Metadata) -> &'static str {
    let t = m.file_type();
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// Fails unless `path` (symlinks followed) is a regular file; returns its metadata.
pub fn check_regular(path: &Path) -> Result<std::fs::Metadata, FormatError> {
    let m = std::fs::metadata(path).map_err(|e| FormatError::io(path, e))?;
    if !m.is_file() {
        return Err(FormatError::field(
            path,
            "path",
            format!("is {}, not a regular file: refusing to read it", kind(&m)),
        ));
    }
    Ok(m)
}

/// Opens `path` for reading if it is a regular file (checked before and after opening), and
/// returns the handle with its size at opening.
pub fn open_input(path: &Path) -> Result<(std::fs::File, u64), FormatError> {
    check_regular(path)?;
    let f = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let m = f.metadata().map_err(|e| FormatError::io(path, e))?;
    if !m.is_file() {
        return Err(FormatError::field(
            path,
            "path",
            format!("is {}, not a regular file: refusing to read it", kind(&m)),
        ));
    }
    Ok((f, m.len()))
}

/// Reads the whole regular file `path`: at most the size it had when opened, and at most
/// `max` bytes (a larger file is an error that names both sizes, before anything is read).
pub fn read_input_limited(path: &Path, max: u64, what: &str) -> Result<Vec<u8>, FormatError> {
    let (f, len) = open_input(path)?;
    if len > max {
        return Err(FormatError::field(
            path,
            "bytes",
            format!("{len} bytes is larger than the {max} bytes {what} may have"),
        ));
    }
    let mut bytes = Vec::new();
    bytes.try_reserve_exact(len as usize).map_err(|_| {
        FormatError::field(path, "bytes", format!("cannot allocate {len} bytes to read it"))
    })?;
    f.take(len).read_to_end(&mut bytes).map_err(|e| FormatError::io(path, e))?;
    Ok(bytes)
}

/// The largest input file any reader accepts (64 GiB): far above any dataset this program
/// writes, and a bound on what a hostile size can make it allocate.
pub const MAX_INPUT_BYTES: u64 = 64 << 30;

/// Reads the whole regular file `path` (see [`read_input_limited`], bound [`MAX_INPUT_BYTES`]).
pub fn read_input(path: &Path) -> Result<Vec<u8>, FormatError> {
    read_input_limited(path, MAX_INPUT_BYTES, "an input file")
}

/// Reads the regular file `path` as UTF-8 text (see [`read_input`]).
pub fn read_input_text(path: &Path) -> Result<String, FormatError> {
    let bytes = read_input(path)?;
    String::from_utf8(bytes).map_err(|e| {
        FormatError::field(
            path,
            "text",
            format!("not UTF-8 (byte {} is invalid)", e.utf8_error().valid_up_to()),
        )
    })
}

/// Fails unless `path` (symlinks followed) is a directory.
pub fn check_dir(path: &Path) -> Result<(), FormatError> {
    let m = std::fs::metadata(path).map_err(|e| FormatError::io(path, e))?;
    if !m.is_dir() {
        return Err(FormatError::field(path, "path", format!("is {}, not a directory", kind(&m))));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_regular_files_only() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        std::fs::write(&p, b"hello").unwrap();
        assert_eq!(read_input(&p).unwrap(), b"hello");
        assert_eq!(read_input_text(&p).unwrap(), "hello");
        let e = read_input(dir.path()).unwrap_err().to_string();
        assert!(e.contains("is a directory, not a regular file"), "{e}");
        let e = read_input_limited(&p, 3, "a test file").unwrap_err().to_string();
        assert!(e.contains("5 bytes is larger than the 3 bytes a test file may have"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn devices_and_fifos_are_refused_without_blocking() {
        let e = read_input(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(e.contains("/dev/zero: path: is a character device"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo");
        let ok = std::process::Command::new("mkfifo").arg(&fifo).status();
        if ok.map(|s| s.success()).unwrap_or(false) {
            let e = read_input(&fifo).unwrap_err().to_string();
            assert!(e.contains("is a FIFO (named pipe)"), "{e}");
        }
        // A symlink to /dev/zero is the device.
        let link = dir.path().join("dataset.json");
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        let e = read_input(&link).unwrap_err().to_string();
        assert!(e.contains("is a character device"), "{e}");
    }
}
