//! Vertex animation textures (VAT) in OpenEXR, Houdini's "soft body" layout.
//!
//! Layout: one pixel per vertex and frame; width `W = min(I, 8192)` (vertex count wrapped at
//! [`MAX_WIDTH`] columns), `R = ceil(I / W)` rows per frame, the `F` frames one after another
//! down the image (height `F * R`, frame 0 at the top). Vertex `i` of frame `k` is the pixel
//! `(x, y) = (i % W, k * R + i / W)`; pixels after the last vertex of a frame are 0. Channels
//! are float32 `R`, `G`, `B` (offset xyz from the bind position, object space) or `R` alone
//! (a scalar per vertex, e.g. an error map); scanline blocks, ZIP compression (16 lines), no
//! layer name, so any OpenEXR reader (`exrheader`, Python's `OpenEXR`, three.js) opens it.
//!
//! Header attributes: `vat.vertexCount`, `vat.frameCount`, `vat.rowsPerFrame` (int),
//! `vat.boundsMin`, `vat.boundsMax` (v3f, per-channel bounds of all values; for a scalar
//! texture the same value thrice) and `vat.layout = "houdini-softbody"`, plus any
//! caller-supplied attributes.
use crate::error::FormatError;
use crate::io::atomic::write_atomic_with;
use exr::meta::attribute::{AttributeValue, Text};
use exr::prelude::{
    read, Blocks, Compression, Encoding, FlatSamples, Image, Layer, LayerAttributes, LineOrder,
    ReadChannels, ReadLayers, SpecificChannels, Vec2, WritableImage,
};
use std::path::Path;

/// Column count at which vertices wrap to the next row.
pub const MAX_WIDTH: usize = 8192;

/// Channels of a VAT.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VatChannels {
    /// `R`, `G`, `B`: a 3-vector per vertex.
    Rgb,
    /// `R` only: a scalar per vertex.
    R,
    /// A scalar per vertex replicated to `R`, `G`, `B` (viewable as grey in any tool).
    Grey,
}

/// An extra header attribute.
#[derive(Clone, Debug, PartialEq)]
pub enum VatAttr {
    I32(i32),
    F32(f32),
    F64(f64),
    Text(String),
    Vec3([f32; 3]),
}

/// `(width, rows_per_frame)` of a texture for `vertex_count` vertices.
pub fn layout(vertex_count: usize) -> (usize, usize) {
    let w = vertex_count.clamp(1, MAX_WIDTH);
    (w, vertex_count.div_ceil(w).max(1))
}

fn to_exr_attr(a: &VatAttr) -> AttributeValue {
    match a {
        VatAttr::I32(x) => AttributeValue::I32(*x),
        VatAttr::F32(x) => AttributeValue::F32(*x),
        VatAttr::F64(x) => AttributeValue::F64(*x),
        VatAttr::Text(s) => AttributeValue::Text(Text::from(s.as_str())),
        VatAttr::Vec3(v) => AttributeValue::FloatVec3((v[0], v[1], v[2])),
    }
}

/// Writes a 3-vector VAT (`Rgb`): `offsets` has shape `(F, I, 3)`.
pub fn write_vat(
    path: &Path,
    vertex_count: usize,
    frames: usize,
    offsets: &[f32],
    extra_attrs: &[(&str, VatAttr)],
) -> Result<(), FormatError> {
    write_vat_channels(path, vertex_count, frames, offsets, VatChannels::Rgb, extra_attrs)
}

/// Writes a VAT. `values` has shape `(F, I, 3)` for [`VatChannels::Rgb`] and `(F, I)` for the
/// scalar kinds. Non-finite values, empty textures and counts over `i32::MAX` are errors.
pub fn write_vat_channels(
    path: &Path,
    vertex_count: usize,
    frames: usize,
    values: &[f32],
    channels: VatChannels,
    extra_attrs: &[(&str, VatAttr)],
) -> Result<(), FormatError> {
    let (w, h, rows, attrs) =
        vat_header(path, vertex_count, frames, values, channels, extra_attrs)?;
    let comps = if channels == VatChannels::Rgb { 3 } else { 1 };
    // The pixels are read from `values` as the encoder asks for them (one scanline block at a
    // time): the texture is never laid out in memory beside the values.
    let at = |x: usize, y: usize, c: usize| -> f32 {
        let (k, i) = (y / rows, (y % rows) * w + x);
        if i < vertex_count {
            values[(k * vertex_count + i) * comps + c]
        } else {
            0.0
        }
    };
    // Encoded straight into the temporary file (no copy of the file in memory); then its
    // header is rewritten in place with the attributes sorted: the exr crate keeps custom
    // attributes in a HashMap whose order changes per process, and the same content must
    // always give the same bytes.
    macro_rules! write_with {
        ($channels:expr) => {{
            let image = Image::from_layer(Layer::new((w, h), attrs, ENCODING, $channels));
            write_atomic_with(path, |out| {
                image
                    .write()
                    .to_buffered(&mut *out)
                    .map_err(|e| std::io::Error::other(format!("image: {e}")))?;
                std::io::Write::flush(out)?;
                sort_header_in_place(out.get_mut())
            })
        }};
    }
    match channels {
        VatChannels::Rgb => write_with!(SpecificChannels::rgb(|p: Vec2<usize>| (
            at(p.0, p.1, 0),
            at(p.0, p.1, 1),
            at(p.0, p.1, 2)
        ))),
        VatChannels::Grey => write_with!(SpecificChannels::rgb(|p: Vec2<usize>| {
            let v = at(p.0, p.1, 0);
            (v, v, v)
        })),
        VatChannels::R => write_with!(SpecificChannels::build()
            .with_channel("R")
            .with_pixel_fn(|p: Vec2<usize>| (at(p.0, p.1, 0),))),
    }
}

/// Scanline blocks of 16 lines, ZIP, increasing line order.
const ENCODING: Encoding = Encoding {
    compression: Compression::ZIP16,
    blocks: Blocks::ScanLines,
    line_order: LineOrder::Increasing,
};

/// The checks of [`write_vat_channels`] and the texture's width, height, rows per frame and
/// header attributes.
fn vat_header(
    path: &Path,
    vertex_count: usize,
    frames: usize,
    values: &[f32],
    channels: VatChannels,
    extra_attrs: &[(&str, VatAttr)],
) -> Result<(usize, usize, usize, LayerAttributes), FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    let comps = if channels == VatChannels::Rgb { 3 } else { 1 };
    if vertex_count == 0 || frames == 0 {
        return Err(err(
            "size",
            format!("{vertex_count} vertices x {frames} frames: nothing to write"),
        ));
    }
    if values.len() != frames * vertex_count * comps {
        return Err(err(
            "data",
            format!(
                "{} values, expected frames x vertices x {comps} = {}",
                values.len(),
                frames * vertex_count * comps
            ),
        ));
    }
    if let Some(p) = values.iter().position(|x| !x.is_finite()) {
        let (k, i) = (p / (vertex_count * comps), (p / comps) % vertex_count);
        return Err(err(&format!("frame {k} vertex {i}"), "value is not finite".into()));
    }
    let (w, rows) = layout(vertex_count);
    let h = frames * rows;
    let (Ok(vc), Ok(fc), Ok(_), Ok(_)) =
        (i32::try_from(vertex_count), i32::try_from(frames), i32::try_from(h), i32::try_from(w))
    else {
        return Err(err("size", "counts exceed the EXR limits".into()));
    };
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for v in values.chunks_exact(comps) {
        for c in 0..comps {
            lo[c] = lo[c].min(v[c]);
            hi[c] = hi[c].max(v[c]);
        }
    }
    if comps == 1 {
        (lo[1], lo[2], hi[1], hi[2]) = (lo[0], lo[0], hi[0], hi[0]);
    }
    let mut attrs = LayerAttributes::default();
    let mut put = |name: &str, v: AttributeValue| {
        attrs.other.insert(Text::from(name), v);
    };
    put("vat.layout", AttributeValue::Text(Text::from("houdini-softbody")));
    put("vat.vertexCount", AttributeValue::I32(vc));
    put("vat.frameCount", AttributeValue::I32(fc));
    put("vat.rowsPerFrame", AttributeValue::I32(rows as i32));
    put("vat.boundsMin", AttributeValue::FloatVec3((lo[0], lo[1], lo[2])));
    put("vat.boundsMax", AttributeValue::FloatVec3((hi[0], hi[1], hi[2])));
    for (name, a) in extra_attrs {
        put(name, to_exr_attr(a));
    }
    attrs.software_name = Some(Text::from(format!("helperbones {}", crate::TOOL_VERSION).as_str()));
    Ok((w, h, rows, attrs))
}

/// Rewrites the header of the single-part EXR in `file` with its attributes sorted by name
/// ([`sorted_exr_header`]; the same length, so nothing else moves); a file that is not one is
/// left as it is.
fn sort_header_in_place(file: &mut std::fs::File) -> std::io::Result<()> {
    use std::io::{Read, Seek, SeekFrom, Write};
    let len = file.seek(SeekFrom::End(0))?;
    let mut want = 64 * 1024u64;
    loop {
        let n = want.min(len);
        let mut head = vec![0u8; n as usize];
        file.seek(SeekFrom::Start(0))?;
        file.read_exact(&mut head)?;
        if let Some(sorted) = sorted_exr_header(&head) {
            file.seek(SeekFrom::Start(0))?;
            file.write_all(&sorted)?;
            file.seek(SeekFrom::End(0))?;
            return Ok(());
        }
        if n == len {
            file.seek(SeekFrom::End(0))?;
            return Ok(());
        }
        want *= 16;
    }
}

/// The bytes of a single-part EXR with its header attributes sorted by name; `None` if the file
/// is not a single-part EXR whose header parses.
fn sorted_exr_header(bytes: &[u8]) -> Option<Vec<u8>> {
    if bytes.len() < 8 || bytes[..4] != [0x76, 0x2f, 0x31, 0x01] {
        return None;
    }
    let flags = u32::from_le_bytes(bytes[4..8].try_into().ok()?);
    if flags & 0x1000 != 0 {
        return None; // multi-part
    }
    let cstr =
        |at: usize| -> Option<usize> { bytes[at..].iter().position(|&b| b == 0).map(|n| at + n) };
    let mut at = 8;
    let mut attrs: Vec<(&[u8], &[u8])> = Vec::new(); // (name, whole attribute bytes)
    loop {
        if *bytes.get(at)? == 0 {
            break;
        }
        let start = at;
        let name_end = cstr(at)?;
        let type_end = cstr(name_end + 1)?;
        let size_at = type_end + 1;
        let size = i32::from_le_bytes(bytes.get(size_at..size_at + 4)?.try_into().ok()?);
        if size < 0 {
            return None;
        }
        let end = size_at + 4 + size as usize;
        if end > bytes.len() {
            return None;
        }
        attrs.push((&bytes[start..name_end], &bytes[start..end]));
        at = end;
    }
    attrs.sort_by(|a, b| a.0.cmp(b.0));
    let mut out = Vec::with_capacity(bytes.len());
    out.extend_from_slice(&bytes[..8]);
    for (_, a) in &attrs {
        out.extend_from_slice(a);
    }
    out.extend_from_slice(&bytes[at..]);
    debug_assert_eq!(out.len(), bytes.len());
    Some(out)
}

/// A VAT read back: counts, channels, values and the header's extra attributes.
#[derive(Clone, Debug, PartialEq)]
pub struct Vat {
    /// `I`.
    pub vertex_count: usize,
    /// `F`.
    pub frames: usize,
    /// 3 for `R`, `G`, `B`; 1 for `R` alone.
    pub components: usize,
    /// Shape `(F, I, components)`.
    pub values: Vec<f32>,
    /// Every non-standard header attribute (`vat.*` and the caller's), by name, as text.
    pub attributes: Vec<(String, String)>,
}

/// The VAT attributes checked against the image's `iw x ih` pixels (both readers):
/// `vat.vertexCount` and `vat.frameCount` (neither 0), the data window they need in the
/// [`layout`], and `vat.rowsPerFrame` when present. Returns `(vertex_count, frame_count)`.
fn check_vat_attributes(
    path: &Path,
    attrs: &LayerAttributes,
    iw: usize,
    ih: usize,
) -> Result<(usize, usize), FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    let vertex_count = attr_i32(path, attrs, "vat.vertexCount")?;
    let frames = attr_i32(path, attrs, "vat.frameCount")?;
    if vertex_count == 0 || frames == 0 {
        return Err(err(
            "vat.vertexCount",
            format!("{vertex_count} vertices x {frames} frames is empty"),
        ));
    }
    let (w, rows) = layout(vertex_count);
    if iw != w || frames.checked_mul(rows) != Some(ih) {
        return Err(err(
            "dataWindow",
            format!(
                "{iw} x {ih} pixels, but {vertex_count} vertices x {frames} frames need {w} x {}",
                frames.saturating_mul(rows)
            ),
        ));
    }
    if let Ok(r) = attr_i32(path, attrs, "vat.rowsPerFrame") {
        if r != rows {
            return Err(err(
                "vat.rowsPerFrame",
                format!("{r}, expected {rows} for {vertex_count} vertices"),
            ));
        }
    }
    Ok((vertex_count, frames))
}

fn attr_i32(path: &Path, attrs: &LayerAttributes, name: &str) -> Result<usize, FormatError> {
    match attrs.other.get(&Text::from(name)) {
        Some(AttributeValue::I32(v)) if *v >= 0 => Ok(*v as usize),
        Some(other) => Err(FormatError::field(
            path,
            name,
            format!("expected a non-negative int, found {other:?}"),
        )),
        None => Err(FormatError::field(path, name, "missing header attribute")),
    }
}

fn attr_text(v: &AttributeValue) -> String {
    match v {
        AttributeValue::I32(x) => x.to_string(),
        AttributeValue::F32(x) => x.to_string(),
        AttributeValue::F64(x) => x.to_string(),
        AttributeValue::Text(t) => t.to_string(),
        AttributeValue::FloatVec3((a, b, c)) => format!("{a} {b} {c}"),
        other => format!("{other:?}"),
    }
}

/// Reads a VAT written by [`write_vat_channels`] (or any EXR in the same layout with the
/// `vat.vertexCount` / `vat.frameCount` attributes) and checks its size against them, the
/// channel set, the sample type (float32) and that every value is finite.
pub fn read_vat_full(path: &Path) -> Result<Vat, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    parse_vat(path, &bytes)
}

/// Parses the bytes of a VAT EXR (see [`read_vat_full`]); `path` names the file in errors.
pub fn parse_vat(path: &Path, bytes: &[u8]) -> Result<Vat, FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    check_claimed_size(path, bytes)?;
    // The decoder is third-party code fed untrusted bytes: a panic in it becomes an error.
    let decoded = std::panic::catch_unwind(|| {
        read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_buffered(std::io::Cursor::new(bytes))
    });
    let image = match decoded {
        Ok(Ok(img)) => img,
        Ok(Err(e)) => return Err(err("exr", format!("not a readable OpenEXR file: {e}"))),
        Err(_) => {
            return Err(err("exr", "the OpenEXR decoder failed on this file (corrupt?)".into()))
        }
    };
    let layer = image.layer_data;
    let attrs = &layer.attributes;
    let (iw, ih) = (layer.size.width(), layer.size.height());
    let (vertex_count, frames) = check_vat_attributes(path, attrs, iw, ih)?;
    let (w, rows) = layout(vertex_count);
    let names: Vec<String> = layer.channel_data.list.iter().map(|c| c.name.to_string()).collect();
    let pick = |n: &str| layer.channel_data.list.iter().find(|c| c.name.to_string() == n);
    let chans: Vec<_> = if names.iter().any(|n| n == "G") {
        ["R", "G", "B"]
            .iter()
            .map(|n| pick(n))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| err("channels", format!("{names:?}: expected R, G, B or R")))?
    } else {
        vec![pick("R")
            .ok_or_else(|| err("channels", format!("{names:?}: expected R, G, B or R")))?]
    };
    let comps = chans.len();
    let mut planes = Vec::with_capacity(comps);
    for c in &chans {
        match &c.sample_data {
            FlatSamples::F32(v) if v.len() == iw * ih => planes.push(v),
            FlatSamples::F32(_) => {
                return Err(err(&format!("channel {}", c.name), "wrong sample count".into()))
            }
            _ => return Err(err(&format!("channel {}", c.name), "samples are not float32".into())),
        }
    }
    let mut values = vec![0.0f32; frames * vertex_count * comps];
    for k in 0..frames {
        for i in 0..vertex_count {
            let px = (k * rows + i / w) * w + i % w;
            for c in 0..comps {
                let v = planes[c][px];
                if !v.is_finite() {
                    return Err(err(
                        &format!("frame {k} vertex {i}"),
                        format!("channel {} is not finite", ["R", "G", "B"][c]),
                    ));
                }
                values[(k * vertex_count + i) * comps + c] = v;
            }
        }
    }
    let mut attributes: Vec<(String, String)> =
        attrs.other.iter().map(|(k, v)| (k.to_string(), attr_text(v))).collect();
    attributes.sort();
    Ok(Vat { vertex_count, frames, components: comps, values, attributes })
}

/// Decompressed pixel bytes per file byte that a header may claim: deflate (ZIP, PXR24) expands
/// at most about 1,032 to 1, RLE 64 to 1, the other codecs less.
const MAX_EXPANSION: usize = 1100;

/// The headers of an EXR file, read without decoding any pixel (a panic in the third-party
/// reader becomes an error).
fn read_meta(path: &Path, bytes: &[u8]) -> Result<exr::meta::MetaData, FormatError> {
    let err = |msg: String| FormatError::field(path, "exr", msg);
    let meta = std::panic::catch_unwind(|| {
        exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
    });
    match meta {
        Ok(Ok(m)) => Ok(m),
        Ok(Err(e)) => Err(err(format!("not a readable OpenEXR file: {e}"))),
        Err(_) => Err(err("the OpenEXR decoder failed on this file (corrupt?)".into())),
    }
}

/// A corrupt header can claim a huge image, which the decoder allocates before it reads a pixel
/// (and an allocation failure aborts the process). So the headers are read first and each
/// layer's `width x height x bytes per pixel` is checked against what the file can hold.
fn check_claimed_size(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    let meta = read_meta(path, bytes)?;
    let limit = MAX_EXPANSION.saturating_mul(bytes.len());
    for h in &meta.headers {
        let (w, hgt) = (h.layer_size.0, h.layer_size.1);
        let need = w.checked_mul(hgt).and_then(|n| n.checked_mul(h.channels.bytes_per_pixel));
        if need.is_none_or(|n| n > limit) {
            return Err(err(
                "dataWindow",
                format!(
                    "{w} x {hgt} pixels of {} bytes: more than a file of {} bytes can hold (corrupt header?)",
                    h.channels.bytes_per_pixel,
                    bytes.len()
                ),
            ));
        }
    }
    Ok(())
}

/// Reads a 3-vector VAT that must hold `frames` frames of `vertices` vertices (what a
/// dataset's manifest declares): the header's data window and channels are checked against
/// that *before* any pixel is decoded, so a small file that claims (or decompresses to) a huge
/// image costs nothing: a dataset's `shapes.exr` is never decoded beyond what `dataset.json`
/// declares.
///
/// The file is streamed: its pixel blocks are decompressed one by one (in parallel) straight
/// into the `(F, I, 3)` result, so the memory this takes is the result's `12 F I` bytes and a
/// few blocks, not a copy of the file plus the decoded image (three more copies of the data).
/// The values are the same bits [`read_vat`] gives.
pub fn read_vat_expecting(
    path: &Path,
    vertices: usize,
    frames: usize,
) -> Result<(usize, usize, Vec<f32>), FormatError> {
    let (f, len) = crate::io::input::open_input(path)?;
    let max = crate::io::input::MAX_INPUT_BYTES;
    if len > max {
        return Err(FormatError::field(
            path,
            "bytes",
            format!("{len} bytes is larger than the {max} bytes an input file may have"),
        ));
    }
    let reader = std::io::BufReader::with_capacity(1 << 20, Bounded { file: f, len, pos: 0 });
    decode_expecting(path, reader, len, vertices, frames)
}

/// [`read_vat_expecting`] on the file's bytes; `path` names the file in errors.
pub fn parse_vat_expecting(
    path: &Path,
    bytes: &[u8],
    vertices: usize,
    frames: usize,
) -> Result<(usize, usize, Vec<f32>), FormatError> {
    decode_expecting(path, std::io::Cursor::new(bytes), bytes.len() as u64, vertices, frames)
}

/// A regular file read as `Read + Seek` no further than the `len` bytes it had when opened
/// (see [`crate::io::input`]).
struct Bounded {
    file: std::fs::File,
    len: u64,
    pos: u64,
}

impl std::io::Read for Bounded {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let left = self.len.saturating_sub(self.pos);
        let n = (buf.len() as u64).min(left) as usize;
        if n == 0 {
            return Ok(0);
        }
        let got = std::io::Read::read(&mut self.file, &mut buf[..n])?;
        self.pos += got as u64;
        Ok(got)
    }
}

impl std::io::Seek for Bounded {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        let target = match to {
            std::io::SeekFrom::Start(p) => Some(p),
            std::io::SeekFrom::End(d) => self.len.checked_add_signed(d),
            std::io::SeekFrom::Current(d) => self.pos.checked_add_signed(d),
        };
        let Some(target) = target else {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "seek before the start of the file",
            ));
        };
        self.pos = std::io::Seek::seek(&mut self.file, std::io::SeekFrom::Start(target))?;
        Ok(self.pos)
    }
}

/// The streaming decoder behind [`read_vat_expecting`] and [`parse_vat_expecting`]: every check
/// of the header first (layers, data window against the declared counts and against what
/// `file_len` bytes can hold, channels `R`, `G`, `B` float32, the `vat.*` attributes), then the
/// blocks, each written into its place in the `(F, I, 3)` result; a non-finite value is
/// reported at the first `(frame, vertex, channel)`, whatever the order the blocks arrive in.
fn decode_expecting<R: std::io::Read + std::io::Seek>(
    path: &Path,
    reader: R,
    file_len: u64,
    vertices: usize,
    frames: usize,
) -> Result<(usize, usize, Vec<f32>), FormatError> {
    use exr::block::chunk::TileCoordinates;
    use exr::block::reader::ChunksReader;
    use exr::meta::attribute::SampleType;
    use std::panic::{catch_unwind, AssertUnwindSafe};
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    let unreadable = |e: exr::error::Error| err("exr", format!("not a readable OpenEXR file: {e}"));
    let crashed = || err("exr", "the OpenEXR decoder failed on this file (corrupt?)".into());
    // The decoder is third-party code fed untrusted bytes: a panic in it becomes an error.
    let blocks = match catch_unwind(AssertUnwindSafe(|| exr::block::read(reader, false))) {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => return Err(unreadable(e)),
        Err(_) => return Err(crashed()),
    };
    let meta = blocks.meta_data();
    let (w, rows) = layout(vertices);
    let want_h = frames.checked_mul(rows).ok_or_else(|| err("dataWindow", "too large".into()))?;
    if meta.headers.len() != 1 {
        return Err(err("layers", format!("{} layers, expected 1", meta.headers.len())));
    }
    let h = &meta.headers[0];
    let (iw, ih) = (h.layer_size.0, h.layer_size.1);
    if (iw, ih) != (w, want_h) {
        return Err(err(
            "dataWindow",
            format!(
                "{iw} x {ih} pixels, but dataset.json declares {vertices} vertices x {frames} examples ({w} x {want_h} in the VAT layout)"
            ),
        ));
    }
    if h.channels.bytes_per_pixel != 12 {
        return Err(err(
            "channels",
            format!(
                "{} bytes per pixel, expected R, G, B float32 (12)",
                h.channels.bytes_per_pixel
            ),
        ));
    }
    // What the file can hold (see `check_claimed_size`).
    let limit = (MAX_EXPANSION as u64).saturating_mul(file_len);
    if (iw as u64).saturating_mul(ih as u64).saturating_mul(12) > limit {
        return Err(err(
            "dataWindow",
            format!(
                "{iw} x {ih} pixels of 12 bytes: more than a file of {file_len} bytes can hold (corrupt header?)"
            ),
        ));
    }
    if h.deep {
        return Err(err("exr", "deep data: expected flat float32 R, G, B samples".into()));
    }
    let names: Vec<String> = h.channels.list.iter().map(|c| c.name.to_string()).collect();
    // Channel index in the file (sorted by name) -> component (R, G, B = 0, 1, 2).
    let mut comp_of = Vec::with_capacity(names.len());
    for c in &h.channels.list {
        let comp = ["R", "G", "B"].iter().position(|n| c.name.to_string() == *n);
        match comp {
            Some(comp) if !comp_of.contains(&comp) => comp_of.push(comp),
            _ => {
                return Err(err(
                    "channels",
                    format!("{names:?}: expected R, G, B (a 3-vector per vertex)"),
                ))
            }
        }
        if c.sample_type != SampleType::F32 {
            return Err(err(&format!("channel {}", c.name), "samples are not float32".into()));
        }
        if c.sampling != exr::math::Vec2(1, 1) {
            return Err(err(
                &format!("channel {}", c.name),
                "subsampled: expected one sample per pixel".into(),
            ));
        }
    }
    let attrs = &h.own_attributes;
    let (vertex_count, frame_count) = check_vat_attributes(path, attrs, iw, ih)?;
    if (vertex_count, frame_count) != (vertices, frames) {
        return Err(err(
            "vat.vertexCount",
            format!(
                "{vertex_count} vertices x {frame_count} frames, but dataset.json declares {vertices} vertices x {frames} examples"
            ),
        ));
    }
    let channels = h.channels.clone();
    let mut values = Vec::new();
    let n = frames * vertices * 3;
    values.try_reserve_exact(n).map_err(|_| {
        err("dataWindow", format!("cannot allocate {n} float32 values for the shapes"))
    })?;
    values.resize(n, 0.0f32);
    // Samples received per (row, channel): each must end at the width exactly once.
    let mut seen = vec![0usize; ih * 3];
    let mut first_bad: Option<(usize, usize, usize)> = None;
    let mut bad_line: Option<String> = None;
    let decoded = catch_unwind(AssertUnwindSafe(|| {
        let chunks = blocks.filter_chunks(false, |_, tile: TileCoordinates, _| {
            tile.level_index == exr::math::Vec2(0, 0)
        })?;
        chunks.decompress_parallel(false, |_, block| {
            for line in block.lines(&channels) {
                let loc = line.location;
                let (x0, y, count) = (loc.position.x(), loc.position.y(), loc.sample_count);
                if loc.channel >= 3 || y >= ih || x0 + count > iw || line.value.len() != 4 * count {
                    bad_line.get_or_insert_with(|| {
                        format!("a pixel line at row {y}, column {x0} lies outside the image")
                    });
                    continue;
                }
                seen[y * 3 + loc.channel] += count;
                let comp = comp_of[loc.channel];
                let (k, first) = (y / rows, (y % rows) * w + x0);
                for (j, b) in line.value.chunks_exact(4).enumerate() {
                    let i = first + j;
                    if i >= vertices {
                        break; // padding after the last vertex of the frame
                    }
                    let v = f32::from_ne_bytes([b[0], b[1], b[2], b[3]]);
                    if !v.is_finite() && first_bad.is_none_or(|f| (k, i, comp) < f) {
                        first_bad = Some((k, i, comp));
                    }
                    values[(k * vertices + i) * 3 + comp] = v;
                }
            }
            Ok(())
        })
    }));
    match decoded {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(unreadable(e)),
        Err(_) => return Err(crashed()),
    }
    if let Some(m) = bad_line {
        return Err(err("exr", m));
    }
    if let Some(row) = seen.chunks(3).position(|s| s.iter().any(|&c| c != iw)) {
        return Err(err(
            "exr",
            format!(
                "pixel row {row}: missing or repeated in the file's blocks (truncated or corrupt?)"
            ),
        ));
    }
    if let Some((k, i, c)) = first_bad {
        return Err(err(
            &format!("frame {k} vertex {i}"),
            format!("channel {} is not finite", ["R", "G", "B"][c]),
        ));
    }
    Ok((vertex_count, frame_count, values))
}

/// Reads a 3-vector VAT: `(vertex_count, frames, values (F, I, 3))`.
pub fn read_vat(path: &Path) -> Result<(usize, usize, Vec<f32>), FormatError> {
    let v = read_vat_full(path)?;
    if v.components != 3 {
        return Err(FormatError::field(
            path,
            "channels",
            "expected R, G, B (a 3-vector per vertex), found R only",
        ));
    }
    Ok((v.vertex_count, v.frames, v.values))
}

#[cfg(test)]
mod tests {
    use super::*;
    use exr::prelude::{AnyChannel, AnyChannels, SmallVec};

    #[test]
    fn wraps_and_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.exr");
        let (i, f) = (MAX_WIDTH + 5, 2);
        let data: Vec<f32> = (0..i * f * 3).map(|x| (x as f32 * 0.37).sin()).collect();
        write_vat(&p, i, f, &data, &[("hb.note", VatAttr::Text("hi".into()))]).unwrap();
        let v = read_vat_full(&p).unwrap();
        assert_eq!((v.vertex_count, v.frames, v.components), (i, f, 3));
        assert!(v.values.iter().zip(&data).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert!(v.attributes.contains(&("hb.note".into(), "hi".into())));
        assert!(v.attributes.contains(&("vat.rowsPerFrame".into(), "2".into())));
        assert_eq!(layout(MAX_WIDTH + 5), (MAX_WIDTH, 2));
        assert_eq!(layout(754), (754, 1));
    }

    #[test]
    fn the_streaming_reader_gives_the_bits_of_the_whole_file_reader() {
        // Two texture rows per frame (padding after the last vertex), several ZIP blocks.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.exr");
        let (i, f) = (MAX_WIDTH + 37, 11);
        let data: Vec<f32> =
            (0..i * f * 3).map(|x| (x as f32 * 0.731).sin() * 1e-2 + x as f32 * 1e-7).collect();
        write_vat(&p, i, f, &data, &[]).unwrap();
        let (vi, vk, streamed) = read_vat_expecting(&p, i, f).unwrap();
        let (_, _, whole) = read_vat(&p).unwrap();
        assert_eq!((vi, vk), (i, f));
        assert_eq!(streamed.len(), data.len());
        assert!(streamed.iter().zip(&data).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert!(streamed.iter().zip(&whole).all(|(a, b)| a.to_bits() == b.to_bits()));
        let bytes = std::fs::read(&p).unwrap();
        let (_, _, parsed) = parse_vat_expecting(&p, &bytes, i, f).unwrap();
        assert!(parsed.iter().zip(&data).all(|(a, b)| a.to_bits() == b.to_bits()));
        // Counts other than the file's are refused before decoding.
        let e = read_vat_expecting(&p, i, f + 1).unwrap_err().to_string();
        assert!(e.contains("dataWindow") && e.contains("dataset.json declares"), "{e}");
        // A truncated file is an error naming the file, not a panic nor zeros.
        let cut = dir.path().join("cut.exr");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let e = read_vat_expecting(&cut, i, f).unwrap_err().to_string();
        assert!(e.contains("cut.exr"), "{e}");
    }

    #[test]
    fn the_streaming_reader_names_the_first_non_finite_value() {
        // Blocks decompress in parallel and arrive in any order: the error must still name the
        // first (frame, vertex, channel) in reading order.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("n.exr");
        let (i, f) = (9, 40);
        let mut data: Vec<f32> = (0..i * f * 3).map(|x| x as f32 * 0.5).collect();
        data[(31 * i + 2) * 3 + 1] = f32::NAN;
        data[(7 * i + 5) * 3 + 2] = f32::INFINITY;
        let v = data.clone();
        // write_vat refuses non-finite values: the image is built with the exr crate itself.
        let (w, rows) = layout(i);
        let h = f * rows;
        let mut planes = vec![vec![0.0f32; w * h]; 3];
        for k in 0..f {
            for vi in 0..i {
                for c in 0..3 {
                    planes[c][(k * rows + vi / w) * w + vi % w] = v[(k * i + vi) * 3 + c];
                }
            }
        }
        let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = ["R", "G", "B"]
            .iter()
            .zip(planes)
            .map(|(n, pl)| AnyChannel::new(*n, FlatSamples::F32(pl)))
            .collect();
        let mut attrs = LayerAttributes::default();
        attrs.other.insert(Text::from("vat.vertexCount"), AttributeValue::I32(i as i32));
        attrs.other.insert(Text::from("vat.frameCount"), AttributeValue::I32(f as i32));
        let enc = Encoding {
            compression: Compression::ZIP16,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        };
        let layer = Layer::new((w, h), attrs, enc, AnyChannels::sort(list));
        Image::from_layer(layer).write().to_file(&p).unwrap();
        let e = read_vat_expecting(&p, i, f).unwrap_err().to_string();
        assert!(e.contains("frame 7 vertex 5") && e.contains("channel B is not finite"), "{e}");
    }

    /// The writer's earlier way, the reference the streamed writer must match byte for byte:
    /// the texture laid out as planes in memory (vertex `i` of frame `k` at pixel
    /// `(k * R + i / W) * W + i % W`, the rest 0), then encoded.
    fn vat_image(
        path: &Path,
        vertex_count: usize,
        frames: usize,
        values: &[f32],
        channels: VatChannels,
        extra_attrs: &[(&str, VatAttr)],
    ) -> Result<Image<Layer<AnyChannels<FlatSamples>>>, FormatError> {
        let (w, h, rows, attrs) =
            vat_header(path, vertex_count, frames, values, channels, extra_attrs)?;
        let comps = if channels == VatChannels::Rgb { 3 } else { 1 };
        let mut planes = vec![vec![0.0f32; w * h]; comps];
        for k in 0..frames {
            for i in 0..vertex_count {
                let px = (k * rows + i / w) * w + i % w;
                for (c, plane) in planes.iter_mut().enumerate() {
                    plane[px] = values[(k * vertex_count + i) * comps + c];
                }
            }
        }
        let names: &[&str] = match channels {
            VatChannels::Rgb | VatChannels::Grey => &["R", "G", "B"],
            VatChannels::R => &["R"],
        };
        let mut list: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
        for (c, n) in names.iter().enumerate() {
            let plane = planes[if comps == 1 { 0 } else { c }].clone();
            list.push(AnyChannel::new(*n, FlatSamples::F32(plane)));
        }
        let layer = Layer::new((w, h), attrs, ENCODING, AnyChannels::sort(list));
        Ok(Image::from_layer(layer))
    }

    #[test]
    fn the_file_is_the_in_memory_encoding_with_its_header_sorted() {
        // The writer streams into the file, reads each pixel from the values as the encoder
        // asks for it and sorts the header in the file: the bytes must be those of encoding the
        // texture laid out in memory and sorting the header of the copy (the earlier way).
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.exr");
        let (i, f) = (MAX_WIDTH + 3, 7);
        let data: Vec<f32> = (0..i * f * 3).map(|x| (x as f32 * 0.11).cos()).collect();
        let attrs: Vec<(String, VatAttr)> =
            (0..9).map(|n| (format!("hb.a{n}"), VatAttr::Text(format!("{n}")))).collect();
        let attrs: Vec<(&str, VatAttr)> =
            attrs.iter().map(|(k, v)| (k.as_str(), v.clone())).collect();
        for ch in [VatChannels::Rgb, VatChannels::Grey, VatChannels::R] {
            let n = if ch == VatChannels::Rgb { data.len() } else { i * f };
            write_vat_channels(&p, i, f, &data[..n], ch, &attrs).unwrap();
            let file = std::fs::read(&p).unwrap();
            let image = vat_image(&p, i, f, &data[..n], ch, &attrs).unwrap();
            let mut mem = std::io::Cursor::new(Vec::new());
            image.write().to_buffered(&mut mem).unwrap();
            let mem = mem.into_inner();
            let sorted = sorted_exr_header(&mem).unwrap();
            assert_eq!(file.len(), sorted.len(), "{ch:?}");
            assert!(file == sorted, "{ch:?}: the streamed file differs from the in-memory bytes");
        }
    }

    #[test]
    fn same_content_gives_the_same_bytes() {
        // Custom attributes live in a HashMap inside the exr crate; the writer must sort them.
        let dir = tempfile::tempdir().unwrap();
        let data: Vec<f32> = (0..4 * 3 * 2).map(|x| x as f32 * 0.25).collect();
        let attrs: Vec<(String, VatAttr)> =
            (0..12).map(|n| (format!("hb.attr{n}"), VatAttr::Text(format!("{n}")))).collect();
        let attrs: Vec<(&str, VatAttr)> =
            attrs.iter().map(|(k, v)| (k.as_str(), v.clone())).collect();
        let mut seen = Vec::new();
        for run in 0..6 {
            let p = dir.path().join(format!("v{run}.exr"));
            write_vat(&p, 4, 2, &data, &attrs).unwrap();
            seen.push(std::fs::read(&p).unwrap());
        }
        assert!(seen.iter().all(|b| b == &seen[0]));
    }

    #[test]
    fn a_header_claiming_a_huge_image_is_an_error_not_an_abort() {
        // Fuzzer find (fuzz/ target `vat`): a bit flip in dataWindow.ymax made the decoder
        // allocate 134 million rows up front, and the failed allocation aborted the process.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("e.exr");
        let data: Vec<f32> = (0..12).map(|x| x as f32).collect();
        write_vat_channels(&p, 4, 3, &data, VatChannels::R, &[]).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        let key = b"dataWindow\0box2i\0";
        let at = bytes.windows(key.len()).position(|w| w == key).unwrap() + key.len() + 4;
        bytes[at + 12..at + 16].copy_from_slice(&0x0800_0001i32.to_le_bytes()); // ymax
        let e = parse_vat(&p, &bytes).unwrap_err().to_string();
        assert!(e.contains("e.exr") && e.contains("dataWindow"), "{e}");
        assert!(e.contains("134217730 pixels") || e.contains("x 134217730"), "{e}");
    }

    #[test]
    fn scalar_variants() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("e.exr");
        let data: Vec<f32> = (0..12).map(|x| x as f32).collect();
        write_vat_channels(&p, 4, 3, &data, VatChannels::R, &[]).unwrap();
        let v = read_vat_full(&p).unwrap();
        assert_eq!((v.components, v.values.clone()), (1, data.clone()));
        assert!(read_vat(&p).is_err());
        write_vat_channels(&p, 4, 3, &data, VatChannels::Grey, &[]).unwrap();
        let (_, _, rgb) = read_vat(&p).unwrap();
        assert_eq!(rgb[3 * 5..3 * 6], [5.0, 5.0, 5.0]);
        let mut bad = data.clone();
        bad[7] = f32::INFINITY;
        let e = write_vat_channels(&p, 4, 3, &bad, VatChannels::R, &[]).unwrap_err().to_string();
        assert!(e.contains("frame 1 vertex 3"), "{e}");
        // A truncated file is an error, not a panic.
        write_vat_channels(&p, 4, 3, &data, VatChannels::R, &[]).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        assert!(read_vat_full(&p).is_err());
    }
}
