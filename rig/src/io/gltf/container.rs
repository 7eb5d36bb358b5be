//! The glTF 2.0 container, both ways: the one reader of GLB and `.gltf` files that every glTF
//! reader of this crate goes through ([`parse`], [`Container`]: the JSON, the BIN chunk, the
//! buffers, buffer views and accessors, every offset and count checked), and a builder that
//! packs typed arrays into one binary buffer (4-byte aligned buffer views, accessors with
//! min/max) next to a raw `serde_json` document ([`GlbBuilder`]).
//!
//! Neither knows about meshes or skins: the builder's callers add nodes, meshes, skins,
//! animations and `extras` as JSON through [`GlbBuilder::push`] and [`GlbBuilder::json_mut`],
//! referring to the accessor indices that the typed pushes return; the readers
//! ([`super::skinned`], [`super::export`]) walk [`Container::json`] and read accessors.
//! External buffers are resolved by [`super::uri`]; images are never read.
//!
//! ```
//! use rig::io::gltf::container::{parse_glb, AccessorType, GlbBuilder, Target};
//! let mut b = GlbBuilder::new();
//! let pos = b.push_f32(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], AccessorType::Vec3, Some(Target::ArrayBuffer), true);
//! let idx = b.push_u16(&[0, 1, 2], AccessorType::Scalar, Some(Target::ElementArrayBuffer), false);
//! let mesh = b.push("meshes", serde_json::json!({"primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]}));
//! let node = b.push("nodes", serde_json::json!({"mesh": mesh}));
//! b.push("scenes", serde_json::json!({"nodes": [node]}));
//! b.json_mut().insert("scene".into(), 0.into());
//! let bytes = b.to_bytes(std::path::Path::new("tri.glb")).unwrap();
//! let glb = parse_glb(std::path::Path::new("tri.glb"), &bytes).unwrap();
//! assert_eq!(glb.accessor_f32(pos).unwrap().1.len(), 9);
//! ```
use crate::error::FormatError;
use crate::io::atomic::write_atomic;
use serde_json::{json, Map, Value};
use std::path::{Path, PathBuf};

/// `glTF` magic.
pub const GLB_MAGIC: u32 = 0x4654_6C67;
/// Chunk type `JSON`.
pub const CHUNK_JSON: u32 = 0x4E4F_534A;
/// Chunk type `BIN\0`.
pub const CHUNK_BIN: u32 = 0x004E_4942;

/// glTF accessor component types.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ComponentType {
    I8 = 5120,
    U8 = 5121,
    I16 = 5122,
    U16 = 5123,
    U32 = 5125,
    F32 = 5126,
}

impl ComponentType {
    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            ComponentType::I8 | ComponentType::U8 => 1,
            ComponentType::I16 | ComponentType::U16 => 2,
            ComponentType::U32 | ComponentType::F32 => 4,
        }
    }
    /// From the glTF code.
    pub fn from_code(code: u64) -> Option<Self> {
        Some(match code {
            5120 => ComponentType::I8,
            5121 => ComponentType::U8,
            5122 => ComponentType::I16,
            5123 => ComponentType::U16,
            5125 => ComponentType::U32,
            5126 => ComponentType::F32,
            _ => return None,
        })
    }
}

/// glTF accessor element types.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AccessorType {
    Scalar,
    Vec2,
    Vec3,
    Vec4,
    Mat4,
}

impl AccessorType {
    /// Components per element.
    pub fn components(self) -> usize {
        match self {
            AccessorType::Scalar => 1,
            AccessorType::Vec2 => 2,
            AccessorType::Vec3 => 3,
            AccessorType::Vec4 => 4,
            AccessorType::Mat4 => 16,
        }
    }
    /// The glTF name (`SCALAR`, `VEC3`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            AccessorType::Scalar => "SCALAR",
            AccessorType::Vec2 => "VEC2",
            AccessorType::Vec3 => "VEC3",
            AccessorType::Vec4 => "VEC4",
            AccessorType::Mat4 => "MAT4",
        }
    }
    /// From the glTF name (`MAT2`/`MAT3` are not supported).
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "SCALAR" => AccessorType::Scalar,
            "VEC2" => AccessorType::Vec2,
            "VEC3" => AccessorType::Vec3,
            "VEC4" => AccessorType::Vec4,
            "MAT4" => AccessorType::Mat4,
            _ => return None,
        })
    }
}

/// Buffer view targets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// Vertex attributes (34962).
    ArrayBuffer = 34962,
    /// Triangle indices (34963).
    ElementArrayBuffer = 34963,
}

/// Builds a GLB: a JSON document (`asset` filled in) and one binary buffer.
#[derive(Clone, Debug)]
pub struct GlbBuilder {
    json: Map<String, Value>,
    bin: Vec<u8>,
    /// First accessor that received a non-finite float, if any (reported by `to_bytes`).
    nonfinite: Option<usize>,
}

impl Default for GlbBuilder {
    fn default() -> Self {
        Self::new()
    }
}

impl GlbBuilder {
    /// An empty document with `asset.version = "2.0"` and `asset.generator = "helperbones X.Y.Z"`.
    pub fn new() -> Self {
        let mut json = Map::new();
        json.insert(
            "asset".into(),
            json!({"version": "2.0", "generator": format!("helperbones {}", crate::TOOL_VERSION)}),
        );
        GlbBuilder { json, bin: Vec::new(), nonfinite: None }
    }

    /// The root JSON object, to add `scene`, `extras`, `extensionsUsed`, ... directly.
    pub fn json_mut(&mut self) -> &mut Map<String, Value> {
        &mut self.json
    }

    /// The root JSON object.
    pub fn json(&self) -> &Map<String, Value> {
        &self.json
    }

    /// Appends `item` to the top-level array `key` (`nodes`, `meshes`, `skins`, `animations`,
    /// ...), creating it if needed, and returns its index.
    pub fn push(&mut self, key: &str, item: Value) -> usize {
        let arr = self.json.entry(key.to_string()).or_insert_with(|| Value::Array(Vec::new()));
        if !arr.is_array() {
            *arr = Value::Array(Vec::new());
        }
        let arr = arr.as_array_mut().expect("just made an array");
        arr.push(item);
        arr.len() - 1
    }

    /// Mutable access to element `index` of the top-level array `key`, if present.
    pub fn item_mut(&mut self, key: &str, index: usize) -> Option<&mut Value> {
        self.json.get_mut(key)?.as_array_mut()?.get_mut(index)
    }

    /// Appends raw bytes as a buffer view starting at a 4-byte aligned offset; returns the
    /// buffer view index.
    pub fn push_view(&mut self, bytes: &[u8], target: Option<Target>) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        let mut view = json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes.len()});
        if let Some(t) = target {
            view["target"] = (t as u32).into();
        }
        self.push("bufferViews", view)
    }

    fn push_accessor(
        &mut self,
        bytes: &[u8],
        component: ComponentType,
        ty: AccessorType,
        count: usize,
        target: Option<Target>,
        normalized: bool,
        min_max: Option<(Vec<Value>, Vec<Value>)>,
    ) -> usize {
        let view = self.push_view(bytes, target);
        let mut acc = json!({"bufferView": view, "componentType": component as u32, "count": count, "type": ty.as_str()});
        if normalized {
            acc["normalized"] = true.into();
        }
        if let Some((lo, hi)) = min_max {
            acc["min"] = Value::Array(lo);
            acc["max"] = Value::Array(hi);
        }
        self.push("accessors", acc)
    }

    /// Pushes float data (`data.len()` a multiple of the type's components) as an accessor in
    /// its own buffer view; `min_max` adds per-component `min`/`max` (required for `POSITION`
    /// and animation inputs). Returns the accessor index. A non-finite value makes
    /// [`GlbBuilder::to_bytes`] fail.
    pub fn push_f32(
        &mut self,
        data: &[f32],
        ty: AccessorType,
        target: Option<Target>,
        min_max: bool,
    ) -> usize {
        let n = ty.components();
        assert_eq!(
            data.len() % n,
            0,
            "push_f32: {} values do not make whole {} elements",
            data.len(),
            ty.as_str()
        );
        let next_index =
            self.json.get("accessors").and_then(|a| a.as_array()).map_or(0, |a| a.len());
        if self.nonfinite.is_none() && data.iter().any(|x| !x.is_finite()) {
            self.nonfinite = Some(next_index);
        }
        let mm = min_max.then(|| {
            let mut lo = vec![f32::INFINITY; n];
            let mut hi = vec![f32::NEG_INFINITY; n];
            for e in data.chunks_exact(n) {
                for c in 0..n {
                    lo[c] = lo[c].min(e[c]);
                    hi[c] = hi[c].max(e[c]);
                }
            }
            let v = |x: Vec<f32>| {
                x.into_iter().map(|f| json!(if f.is_finite() { f as f64 } else { 0.0 })).collect()
            };
            (v(lo), v(hi))
        });
        self.push_accessor(
            bytemuck::cast_slice(data),
            ComponentType::F32,
            ty,
            data.len() / n,
            target,
            false,
            mm,
        )
    }

    /// Pushes column-major 4x4 matrices (e.g. `inverseBindMatrices`); returns the accessor index.
    pub fn push_mat4(&mut self, mats: &[[f32; 16]]) -> usize {
        let flat: Vec<f32> = mats.iter().flatten().copied().collect();
        self.push_f32(&flat, AccessorType::Mat4, None, false)
    }

    /// Pushes u16 data (indices, `JOINTS_0`, normalized weights); returns the accessor index.
    pub fn push_u16(
        &mut self,
        data: &[u16],
        ty: AccessorType,
        target: Option<Target>,
        normalized: bool,
    ) -> usize {
        self.push_int(
            bytemuck::cast_slice(data),
            data.iter().map(|&x| x as u64),
            ComponentType::U16,
            ty,
            target,
            normalized,
        )
    }

    /// Pushes u8 data; returns the accessor index.
    pub fn push_u8(
        &mut self,
        data: &[u8],
        ty: AccessorType,
        target: Option<Target>,
        normalized: bool,
    ) -> usize {
        self.push_int(
            data,
            data.iter().map(|&x| x as u64),
            ComponentType::U8,
            ty,
            target,
            normalized,
        )
    }

    /// Pushes u32 data (indices of large meshes); returns the accessor index.
    pub fn push_u32(&mut self, data: &[u32], ty: AccessorType, target: Option<Target>) -> usize {
        self.push_int(
            bytemuck::cast_slice(data),
            data.iter().map(|&x| x as u64),
            ComponentType::U32,
            ty,
            target,
            false,
        )
    }

    fn push_int(
        &mut self,
        bytes: &[u8],
        values: impl Iterator<Item = u64>,
        component: ComponentType,
        ty: AccessorType,
        target: Option<Target>,
        normalized: bool,
    ) -> usize {
        let n = ty.components();
        let len = bytes.len() / component.size();
        assert_eq!(len % n, 0, "push: {len} values do not make whole {} elements", ty.as_str());
        // min/max on integer accessors are optional except for indices, where viewers like them.
        let mm = (target == Some(Target::ElementArrayBuffer) && len > 0).then(|| {
            let (mut lo, mut hi) = (u64::MAX, 0u64);
            for v in values {
                lo = lo.min(v);
                hi = hi.max(v);
            }
            (vec![json!(lo)], vec![json!(hi)])
        });
        self.push_accessor(bytes, component, ty, len / n, target, normalized, mm)
    }

    /// The binary buffer so far.
    pub fn bin(&self) -> &[u8] {
        &self.bin
    }

    /// Serialises the GLB (header, JSON chunk padded with spaces, BIN chunk padded with zeros).
    /// `path` only names the file in errors.
    pub fn to_bytes(&self, path: &Path) -> Result<Vec<u8>, FormatError> {
        if let Some(a) = self.nonfinite {
            return Err(FormatError::field(path, format!("accessors[{a}]"), "value is not finite"));
        }
        let mut json = self.json.clone();
        let mut bin = self.bin.clone();
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        if !bin.is_empty() {
            json.insert("buffers".into(), json!([{"byteLength": bin.len()}]));
        }
        let mut text = serde_json::to_vec(&Value::Object(json))
            .map_err(|e| FormatError::field(path, "json", e.to_string()))?;
        while text.len() % 4 != 0 {
            text.push(b' ');
        }
        let total = 12 + 8 + text.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
        let total32 = u32::try_from(total).map_err(|_| {
            FormatError::field(
                path,
                "length",
                format!("{total} bytes exceed the GLB limit of 4 GiB"),
            )
        })?;
        let mut out = Vec::with_capacity(total);
        out.extend_from_slice(&GLB_MAGIC.to_le_bytes());
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&total32.to_le_bytes());
        out.extend_from_slice(&(text.len() as u32).to_le_bytes());
        out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
        out.extend_from_slice(&text);
        if !bin.is_empty() {
            out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
            out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
            out.extend_from_slice(&bin);
        }
        Ok(out)
    }

    /// Writes the GLB to `path` atomically.
    pub fn write(&self, path: &Path) -> Result<(), FormatError> {
        let bytes = self.to_bytes(path)?;
        write_atomic(path, &bytes)
    }
}

/// Where the bytes of one `buffers[i]` are.
#[derive(Clone, Debug)]
enum BufferData {
    /// The GLB's BIN chunk (`buffers[0]` of a GLB, without a `uri`).
    Bin,
    /// Read from the file its `uri` names, or decoded from a `data:` URI.
    Loaded(Vec<u8>),
}

#[derive(Clone, Debug)]
struct Buffer {
    data: BufferData,
    /// `byteLength`: the bytes past it (padding) are never read.
    len: usize,
}

/// A parsed glTF document (a GLB or a `.gltf` JSON file): the JSON, the GLB's BIN chunk and the
/// bytes of every buffer. Every reader of this crate reads glTF through it: the buffers are
/// loaded and every buffer view is checked against its buffer when it is parsed, and the
/// accessors are checked (type, component type, counts, strides, offsets, all overflow-safe)
/// when they are read.
#[derive(Clone, Debug)]
pub struct Container {
    /// The file, for error messages (external buffers are resolved against its folder).
    pub path: PathBuf,
    /// The document; a JSON object.
    pub json: Value,
    /// The GLB's BIN chunk (empty when absent, and for a `.gltf`).
    pub bin: Vec<u8>,
    buffers: Vec<Buffer>,
}

/// The packed values of one accessor (see [`Container::accessor`]).
#[derive(Clone, Debug, PartialEq)]
pub struct AccessorData {
    pub ty: AccessorType,
    pub component: ComponentType,
    /// The accessor's `normalized` flag.
    pub normalized: bool,
    /// Elements.
    pub count: usize,
    /// `count * components` little-endian values, packed (byteStride removed).
    pub bytes: Vec<u8>,
}

impl AccessorData {
    /// The values as floats: FLOAT as is; integers mapped to [0, 1] (unsigned) or [-1, 1]
    /// (signed) when the accessor is normalized or `normalize_integers` is set (glTF's
    /// `WEIGHTS_n` are normalized by definition), else converted. Non-finite values are kept.
    pub fn floats(&self, normalize_integers: bool) -> Vec<f32> {
        let norm = self.normalized || normalize_integers;
        let b = &self.bytes;
        match self.component {
            ComponentType::F32 => {
                b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
            }
            ComponentType::U8 => {
                b.iter().map(|&x| if norm { x as f32 * 255f32.recip() } else { x as f32 }).collect()
            }
            ComponentType::I8 => b
                .iter()
                .map(|&x| {
                    let x = x as i8 as f32;
                    if norm {
                        (x * 127f32.recip()).max(-1.0)
                    } else {
                        x
                    }
                })
                .collect(),
            ComponentType::U16 => b
                .chunks_exact(2)
                .map(|c| {
                    let x = u16::from_le_bytes([c[0], c[1]]) as f32;
                    if norm {
                        x * 65535f32.recip()
                    } else {
                        x
                    }
                })
                .collect(),
            ComponentType::I16 => b
                .chunks_exact(2)
                .map(|c| {
                    let x = i16::from_le_bytes([c[0], c[1]]) as f32;
                    if norm {
                        (x * 32767f32.recip()).max(-1.0)
                    } else {
                        x
                    }
                })
                .collect(),
            ComponentType::U32 => b
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32)
                .collect(),
        }
    }

    /// The values of an unsigned integer accessor (U8, U16, U32) as u32; `None` for other
    /// component types.
    pub fn unsigned(&self) -> Option<Vec<u32>> {
        let b = &self.bytes;
        Some(match self.component {
            ComponentType::U8 => b.iter().map(|&x| x as u32).collect(),
            ComponentType::U16 => {
                b.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]]) as u32).collect()
            }
            ComponentType::U32 => {
                b.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
            }
            _ => return None,
        })
    }
}

/// One buffer view's bytes and stride.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    /// `[byteOffset, byteOffset + byteLength)` of its buffer.
    pub bytes: &'a [u8],
    pub stride: Option<usize>,
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Splits and checks a GLB: magic, version 2, total length, JSON chunk first, optional BIN
/// chunk, every chunk inside the file. Returns the JSON and the BIN chunk (empty when absent).
fn glb_chunks(path: &Path, bytes: &[u8]) -> Result<(Value, Vec<u8>), FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    if bytes.len() < 20 {
        return Err(err("header", format!("{} bytes is too short for a GLB", bytes.len())));
    }
    if u32_at(bytes, 0) != GLB_MAGIC {
        return Err(err("header.magic", "not a GLB file (magic is not \"glTF\")".into()));
    }
    let version = u32_at(bytes, 4);
    if version != 2 {
        return Err(err("header.version", format!("version {version}, expected 2")));
    }
    let length = u32_at(bytes, 8) as usize;
    if length != bytes.len() {
        return Err(err(
            "header.length",
            format!("header says {length} bytes, file has {} (truncated?)", bytes.len()),
        ));
    }
    let mut at = 12;
    let mut json = None;
    let mut bin = Vec::new();
    let mut chunk = 0;
    while at < length {
        if at + 8 > length {
            return Err(err(
                &format!("chunk {chunk}"),
                "chunk header runs past the end of the file".into(),
            ));
        }
        let len = u32_at(bytes, at) as usize;
        let ty = u32_at(bytes, at + 4);
        let start = at + 8;
        let end = start.checked_add(len).filter(|&e| e <= length).ok_or_else(|| {
            err(
                &format!("chunk {chunk}"),
                format!("chunk of {len} bytes runs past the end of the file"),
            )
        })?;
        let data = &bytes[start..end];
        match (chunk, ty) {
            (0, CHUNK_JSON) => {
                json = Some(serde_json::from_slice(data).map_err(|e| err("json", e.to_string()))?)
            }
            (0, _) => return Err(err("chunk 0", "the first chunk must be JSON".into())),
            (1, CHUNK_BIN) => bin = data.to_vec(),
            _ => {} // unknown chunks are ignored, as the spec says
        }
        at = end;
        chunk += 1;
    }
    let json = json.ok_or_else(|| err("chunk 0", "no JSON chunk".into()))?;
    Ok((json, bin))
}

/// Parses a GLB or a `.gltf` (JSON) file, told apart by the GLB magic; see [`Container`].
/// `path` names the file in errors, and external buffers are resolved against its folder.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<Container, FormatError> {
    if bytes.starts_with(b"glTF") {
        return parse_glb(path, bytes);
    }
    let json: Value = serde_json::from_slice(bytes).map_err(|e| {
        FormatError::field(path, "json", format!("neither a GLB nor glTF JSON: {e}"))
    })?;
    Container::new(path, json, None)
}

/// Parses a GLB (see [`parse`]); anything else is an error.
pub fn parse_glb(path: &Path, bytes: &[u8]) -> Result<Container, FormatError> {
    let (json, bin) = glb_chunks(path, bytes)?;
    Container::new(path, json, Some(bin))
}

/// Reads and parses the GLB or `.gltf` file at `path` (see [`parse`]).
pub fn read(path: &Path) -> Result<Container, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    parse(path, &bytes)
}

/// Reads and parses the GLB at `path` (see [`parse_glb`]).
pub fn read_glb(path: &Path) -> Result<Container, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    parse_glb(path, &bytes)
}

/// A non-negative integer that fits `usize`.
fn as_index(v: &Value) -> Option<usize> {
    v.as_u64().and_then(|x| usize::try_from(x).ok())
}

impl Container {
    /// Checks the document (`asset.version` 2.x), loads every buffer (`bin` is the GLB's BIN
    /// chunk, `None` for a `.gltf`) and checks every buffer view.
    fn new(path: &Path, json: Value, bin: Option<Vec<u8>>) -> Result<Self, FormatError> {
        let err = |field: String, msg: String| FormatError::field(path, field, msg);
        if !json.is_object() {
            return Err(err("json".into(), "the document is not a JSON object".into()));
        }
        let version = json
            .pointer("/asset/version")
            .and_then(Value::as_str)
            .ok_or_else(|| err("asset.version".into(), "missing: not a glTF document".into()))?;
        if version.split('.').next() != Some("2") {
            return Err(err(
                "asset.version".into(),
                format!("{version:?}: only glTF 2.x is supported"),
            ));
        }
        let is_glb = bin.is_some();
        let bin = bin.unwrap_or_default();
        let mut buffers = Vec::new();
        let list = match json.get("buffers") {
            None => &[][..],
            Some(v) => v.as_array().ok_or_else(|| err("buffers".into(), "not an array".into()))?,
        };
        for (i, b) in list.iter().enumerate() {
            let len = b.get("byteLength").and_then(as_index).ok_or_else(|| {
                err(format!("buffers[{i}].byteLength"), "missing or not a byte count".into())
            })?;
            let data = match b.get("uri") {
                None if i == 0 && is_glb => {
                    if len > bin.len() {
                        return Err(err(
                            "buffers[0].byteLength".into(),
                            format!("{len} bytes, but the BIN chunk has {}", bin.len()),
                        ));
                    }
                    BufferData::Bin
                }
                None => {
                    return Err(err(
                        format!("buffers[{i}].uri"),
                        "missing (only buffers[0] of a GLB may refer to its BIN chunk)".into(),
                    ))
                }
                Some(Value::String(uri)) => {
                    BufferData::Loaded(super::uri::load_buffer(path, i, uri, len)?)
                }
                Some(_) => return Err(err(format!("buffers[{i}].uri"), "not a string".into())),
            };
            buffers.push(Buffer { data, len });
        }
        let c = Container { path: path.to_path_buf(), json, bin, buffers };
        for v in 0..c.items("bufferViews")?.len() {
            c.view(v)?;
        }
        Ok(c)
    }

    fn err(&self, field: String, msg: impl Into<String>) -> FormatError {
        FormatError::field(&self.path, field, msg)
    }

    /// The top-level array `key` (empty when absent).
    pub fn items(&self, key: &str) -> Result<&[Value], FormatError> {
        match self.json.get(key) {
            None => Ok(&[]),
            Some(v) => {
                v.as_array().map(Vec::as_slice).ok_or_else(|| self.err(key.into(), "not an array"))
            }
        }
    }

    /// Element `index` of the top-level array `key`.
    pub fn item(&self, key: &str, index: usize) -> Result<&Value, FormatError> {
        self.json
            .get(key)
            .and_then(|a| a.get(index))
            .ok_or_else(|| self.err(format!("{key}[{index}]"), "missing"))
    }

    /// The bytes of `buffers[index]` (its `byteLength` of them), if it exists.
    pub fn buffer(&self, index: usize) -> Option<&[u8]> {
        let b = self.buffers.get(index)?;
        match &b.data {
            BufferData::Bin => self.bin.get(..b.len),
            BufferData::Loaded(v) => v.get(..b.len),
        }
    }

    /// Buffer view `index`, checked against its buffer.
    pub fn view(&self, index: usize) -> Result<View<'_>, FormatError> {
        let f = |s: &str| format!("bufferViews[{index}].{s}");
        let v = self.item("bufferViews", index)?;
        let b = v
            .get("buffer")
            .and_then(as_index)
            .ok_or_else(|| self.err(f("buffer"), "missing or not an index"))?;
        let data = self
            .buffer(b)
            .ok_or_else(|| self.err(f("buffer"), format!("buffers[{b}] does not exist")))?;
        let off = match v.get("byteOffset") {
            None => 0,
            Some(x) => as_index(x).ok_or_else(|| self.err(f("byteOffset"), "not a byte count"))?,
        };
        let len = v
            .get("byteLength")
            .and_then(as_index)
            .ok_or_else(|| self.err(f("byteLength"), "missing or not a byte count"))?;
        let end = off.checked_add(len).filter(|&e| e <= data.len()).ok_or_else(|| {
            self.err(
                format!("bufferViews[{index}]"),
                format!(
                    "[{off}, +{len}) runs past its buffer (buffers[{b}], {} bytes)",
                    data.len()
                ),
            )
        })?;
        let stride = match v.get("byteStride") {
            None => None,
            Some(x) => {
                Some(as_index(x).ok_or_else(|| self.err(f("byteStride"), "not a byte count"))?)
            }
        };
        Ok(View { bytes: &data[off..end], stride })
    }

    /// Accessor `index`: its type, component type, normalized flag, count and the `count *
    /// components` values' bytes, packed (byteStride removed). Sparse accessors are errors; an
    /// accessor without a buffer view is zeros (as the spec says), at most as many bytes as
    /// the buffers have (or 1 MiB).
    pub fn accessor(&self, index: usize) -> Result<AccessorData, FormatError> {
        let f = |s: &str| format!("accessors[{index}].{s}");
        let acc = self.item("accessors", index)?;
        let ty_s = acc
            .get("type")
            .and_then(Value::as_str)
            .ok_or_else(|| self.err(f("type"), "missing"))?;
        let ty = AccessorType::parse(ty_s)
            .ok_or_else(|| self.err(f("type"), format!("unsupported type {ty_s}")))?;
        let code = acc
            .get("componentType")
            .and_then(Value::as_u64)
            .ok_or_else(|| self.err(f("componentType"), "missing"))?;
        let ct = ComponentType::from_code(code)
            .ok_or_else(|| self.err(f("componentType"), format!("unknown code {code}")))?;
        let count = acc
            .get("count")
            .and_then(as_index)
            .ok_or_else(|| self.err(f("count"), "missing or not a count"))?;
        let normalized = acc.get("normalized").and_then(Value::as_bool).unwrap_or(false);
        if acc.get("sparse").is_some() {
            return Err(self.err(f("sparse"), "sparse accessors are not supported"));
        }
        let elem = ty.components() * ct.size();
        let total = count.checked_mul(elem).ok_or_else(|| self.err(f("count"), "too large"))?;
        let data = |bytes| AccessorData { ty, component: ct, normalized, count, bytes };
        let Some(view_v) = acc.get("bufferView") else {
            // All zeros, as the spec says; but the count is unchecked input, so a huge one
            // must not become a huge allocation: no more zeros than the file has bytes.
            let have: usize =
                (0..self.buffers.len()).filter_map(|b| self.buffer(b)).map(<[u8]>::len).sum();
            if total > have.max(1 << 20) {
                return Err(self.err(
                    f("count"),
                    format!("{count} elements without a bufferView: implausibly many"),
                ));
            }
            return Ok(data(vec![0; total]));
        };
        let view_i = as_index(view_v).ok_or_else(|| self.err(f("bufferView"), "not an index"))?;
        let view = self.view(view_i)?;
        let a_off = match acc.get("byteOffset") {
            None => 0,
            Some(x) => as_index(x).ok_or_else(|| self.err(f("byteOffset"), "not a byte count"))?,
        };
        let stride = view.stride.unwrap_or(elem);
        if stride < elem {
            return Err(self.err(
                format!("bufferViews[{view_i}].byteStride"),
                format!("stride {stride} is smaller than the element ({elem} bytes)"),
            ));
        }
        if count > 0 {
            // Checked: offset, stride and count are unchecked input.
            let need = stride
                .checked_mul(count - 1)
                .and_then(|n| n.checked_add(a_off))
                .and_then(|n| n.checked_add(elem))
                .unwrap_or(usize::MAX);
            if need > view.bytes.len() {
                return Err(self.err(
                    f("count"),
                    format!(
                        "{count} elements need {need} bytes, bufferViews[{view_i}] has {}",
                        view.bytes.len()
                    ),
                ));
            }
        }
        let mut out = Vec::with_capacity(total);
        for e in 0..count {
            let s = a_off + e * stride;
            out.extend_from_slice(&view.bytes[s..s + elem]);
        }
        Ok(data(out))
    }

    /// Accessor `index` as floats (see [`AccessorData::floats`], integers normalized only when
    /// the accessor says so). Returns the type and `count * components` values; a non-finite
    /// value is an error.
    pub fn accessor_f32(&self, index: usize) -> Result<(AccessorType, Vec<f32>), FormatError> {
        let a = self.accessor(index)?;
        let out = a.floats(false);
        if let Some(p) = out.iter().position(|x| !x.is_finite()) {
            return Err(self.err(format!("accessors[{index}]"), format!("value {p} is not finite")));
        }
        Ok((a.ty, out))
    }

    /// Accessor `index` of unsigned integers (U8, U16, U32) as u32. Returns the type and values.
    pub fn accessor_u32(&self, index: usize) -> Result<(AccessorType, Vec<u32>), FormatError> {
        let a = self.accessor(index)?;
        let out = a.unsigned().ok_or_else(|| {
            self.err(
                format!("accessors[{index}].componentType"),
                format!("{:?} is not an unsigned integer type", a.component),
            )
        })?;
        Ok((a.ty, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn triangle() -> (GlbBuilder, usize, usize, usize) {
        let mut b = GlbBuilder::new();
        let pos = b.push_f32(
            &[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.5],
            AccessorType::Vec3,
            Some(Target::ArrayBuffer),
            true,
        );
        let j = b.push_u8(
            &[0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0],
            AccessorType::Vec4,
            Some(Target::ArrayBuffer),
            false,
        );
        let idx =
            b.push_u16(&[0, 1, 2], AccessorType::Scalar, Some(Target::ElementArrayBuffer), false);
        let m = b.push_mat4(&[[
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 1.0,
        ]]);
        let mesh = b.push("meshes", json!({"primitives": [{"attributes": {"POSITION": pos, "JOINTS_0": j}, "indices": idx}]}));
        let node = b.push("nodes", json!({"mesh": mesh}));
        b.push("scenes", json!({"nodes": [node]}));
        b.json_mut().insert("scene".into(), 0.into());
        b.json_mut().insert("extras".into(), json!({"x": 0.1}));
        (b, pos, idx, m)
    }

    #[test]
    fn builds_and_parses_back() {
        let (b, pos, idx, m) = triangle();
        let p = Path::new("t.glb");
        let bytes = b.to_bytes(p).unwrap();
        assert_eq!(bytes.len() % 4, 0);
        let g = parse_glb(p, &bytes).unwrap();
        for v in g.json["bufferViews"].as_array().unwrap() {
            assert_eq!(v["byteOffset"].as_u64().unwrap() % 4, 0);
        }
        assert_eq!(g.json["accessors"][pos]["max"], json!([1.0, 1.0, 0.5]));
        assert_eq!(
            g.accessor_f32(pos).unwrap().1,
            vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.5]
        );
        assert_eq!(g.accessor_u32(idx).unwrap().1, vec![0, 1, 2]);
        assert_eq!(g.accessor_f32(m).unwrap().1[13], -1.0);
        assert_eq!(g.json["extras"]["x"], json!(0.1));
        // The gltf crate accepts it too.
        let doc = gltf::Gltf::from_slice(&bytes).unwrap();
        assert_eq!(doc.meshes().count(), 1);
    }

    #[test]
    fn broken_files_are_errors() {
        let (b, ..) = triangle();
        let p = Path::new("t.glb");
        let bytes = b.to_bytes(p).unwrap();
        let msg = |r: Result<Container, FormatError>| r.unwrap_err().to_string();
        assert!(msg(parse_glb(p, &bytes[..bytes.len() - 4])).contains("header.length"));
        let mut bad = bytes.clone();
        bad[0] = b'x';
        assert!(msg(parse_glb(p, &bad)).contains("magic"));
        let mut bad = bytes.clone();
        bad[12] = 0xff; // JSON chunk length runs past the end
        bad[13] = 0xff;
        assert!(msg(parse_glb(p, &bad)).contains("chunk 0"));
        let mut nb = triangle().0;
        nb.push_f32(&[f32::NAN], AccessorType::Scalar, None, true);
        assert!(nb.to_bytes(p).unwrap_err().to_string().contains("accessors[4]"));
        // An accessor that claims more elements than its view holds.
        let mut g = parse_glb(p, &bytes).unwrap();
        g.json["accessors"][0]["count"] = 100.into();
        assert!(g.accessor_f32(0).unwrap_err().to_string().contains("accessors[0].count"));
        // Counts, strides and offsets so large that the byte range overflows: an error, not a
        // panic (the sum used to wrap, pass the check and slice out of range).
        for (key, at, value) in [
            ("accessors", "count", u64::MAX / 2),
            ("accessors", "byteOffset", u64::MAX - 3),
            ("bufferViews", "byteStride", u64::MAX / 3),
        ] {
            let mut g = parse_glb(p, &bytes).unwrap();
            g.json[key][0][at] = value.into();
            g.json["accessors"][0]["count"] = 3.into();
            if at == "count" {
                g.json["accessors"][0]["count"] = value.into();
            }
            let e = g.accessor_f32(0).unwrap_err().to_string();
            assert!(e.contains("accessors[0]") || e.contains("bufferViews[0]"), "{e}");
        }
        // Without a bufferView the values are zeros, but not 2^60 of them.
        let mut g = parse_glb(p, &bytes).unwrap();
        g.json["accessors"][0].as_object_mut().unwrap().remove("bufferView");
        g.json["accessors"][0]["count"] = (1u64 << 60).into();
        assert!(g.accessor_f32(0).unwrap_err().to_string().contains("accessors[0].count"));
    }
}
