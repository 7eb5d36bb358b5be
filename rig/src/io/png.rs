//! PNG output: 8-bit RGB images, written atomically.
use crate::error::FormatError;
use crate::io::atomic::write_atomic_with;
use std::path::Path;

/// Writes `rgb` (row-major, top row first, shape `(height, width, 3)`) as an 8-bit RGB PNG at
/// `path`, through a temporary file that is renamed when complete.
pub fn write_rgb8(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), FormatError> {
    let expected = width as usize * height as usize * 3;
    if width == 0 || height == 0 {
        return Err(FormatError::field(path, "size", format!("image is {width} x {height}")));
    }
    if rgb.len() != expected {
        return Err(FormatError::field(
            path,
            "pixels",
            format!("{} bytes for a {width} x {height} RGB image (expected {expected})", rgb.len()),
        ));
    }
    write_atomic_with(path, |w| {
        let mut enc = png::Encoder::new(w, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(std::io::Error::other)?;
        writer.write_image_data(rgb).map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_readable_png_and_rejects_bad_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|x| (x * 7) as u8).collect();
        write_rgb8(&p, 4, 3, &rgb).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (4, 3));
        assert_eq!(&buf[..info.buffer_size()], &rgb[..]);
        let q = dir.path().join("b.png");
        assert!(matches!(write_rgb8(&q, 4, 4, &rgb), Err(FormatError::Field { .. })));
        assert!(!q.exists());
    }
}
