//! The generator's work folder: finished chunks of poses on disk, so that an interrupted run
//! resumes where it stopped and shards solved on several machines merge into one dataset.
//!
//! A work folder holds
//! - `header.json` ([`WorkHeader`], schema `helperbones.chunks` v1): the run key, the sha256 of
//!   [`RunInputs`] (config, mesh, seeds, plan, tool version, build identity; kept in the header
//!   so that a mismatch names what differs), the counts, the shard (`index`/`count`) when the
//!   folder is one shard of a run, the sha256 of `plan.json`, and [`BuildInfo`] (the build,
//!   SIMD level and CPU features that solved the chunks: `merge` refuses shards of two levels);
//! - `plan.json` ([`WorkPlan`]): what the dataset needs besides the solved shapes (bind mesh,
//!   skeleton, poses, roles, chunks, provenance), so that merging needs no config and no
//!   meshing;
//! - `chunk-NNNNNN.bin`, one per finished chunk `c` (six decimal digits), written to a temporary
//!   name (`.chunk-NNNNNN.bin.hbtmp.PID.HOST.RANDOM`, see [`crate::io::atomic`]), fsynced and renamed, then the folder is fsynced.
//!
//! Chunk file layout (little-endian), `P` poses of `F = 3 I` floats each:
//!
//! | offset | size | content |
//! |---|---|---|
//! | 0 | 8 | magic `HBCHUNK` + version byte 1 |
//! | 8 | 32 | run key (raw sha256, = `header.json`'s `key`) |
//! | 40 | 4 | chunk index `c` (u32) |
//! | 44 | 4 | `P` (u32) |
//! | 48 | 4 | `F` (u32) |
//! | 52 | 4 | reserved, 0 |
//! | 56 | 24 P | per pose: example index k (u32), flags (u32, bit 0 = converged), iterations (u32), inverted elements (u32), residual (f64 bits) |
//! | 56 + 24 P | 4 P F | offsets `(P, I, 3)` as f32 bits, in the chunk's solve order |
//! | end - 32 | 32 | sha256 of every byte before it |
//!
//! [`read_chunk`] trusts nothing: size, magic, checksum, key, chunk index, pose indices and
//! float count must all match what the caller expects, else it returns an error naming the file
//! and the field (a torn or corrupt file is recomputed by the caller, never used).
use crate::dataset::{ExampleStatus, Provenance, Role, SolvedPose};
use crate::error::FormatError;
use crate::io::atomic::{sha256_hex, write_atomic};
use crate::mesh::Mesh;
use crate::skeleton::Skeleton;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// `header.json`'s `schema`.
pub const CHUNKS_SCHEMA: &str = "helperbones.chunks";
/// `header.json`'s `version`.
pub const CHUNKS_VERSION: u32 = 1;
/// The header file of a work folder.
pub const HEADER_FILE: &str = "header.json";
/// The plan file of a work folder.
pub const PLAN_FILE: &str = "plan.json";
const MAGIC: &[u8; 8] = b"HBCHUNK\x01";
const FIXED: usize = 56;
const PER_POSE: usize = 24;
const TRAILER: usize = 32;

/// The file name of chunk `c`: `chunk-NNNNNN.bin`.
pub fn chunk_file_name(c: usize) -> String {
    format!("chunk-{c:06}.bin")
}

/// The chunk index of a chunk file name, if it is one.
pub fn parse_chunk_file_name(name: &str) -> Option<usize> {
    let digits = name.strip_prefix("chunk-")?.strip_suffix(".bin")?;
    if digits.len() < 6 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// What a run's chunks depend on. Two runs whose inputs are equal compute the same chunks bit
/// for bit, so their work folders can be shared (resumed, merged).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunInputs {
    /// sha256 of the generator configuration (its JSON serialisation).
    pub config_sha256: String,
    /// sha256 of the limb: bind surface, skeleton, tetrahedral mesh.
    pub mesh_sha256: String,
    /// The training-pose seed (`sampling.seed`).
    pub seed: u64,
    /// The held-out pose seed (`sampling.holdout_seed`).
    pub holdout_seed: u64,
    /// sha256 of the plan: poses (f64 bits), roles, chunks.
    pub plan_sha256: String,
    /// The tool version that solved the chunks.
    pub tool_version: String,
    /// The build identity of the binary that solved the chunks ([`BuildInfo::build`]); empty
    /// in the headers of builds that did not record one.
    #[serde(default)]
    pub build: String,
}

/// Which build and which CPU code paths made an output: recorded in a work folder's header
/// (what solved its chunks) and in a run's `run.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuildInfo {
    /// The build identity: sha256 (hex) of the sources, `Cargo.lock`, the compiler and the
    /// target the binary was built from.
    pub build: String,
    /// The SIMD code paths the numeric libraries dispatch to on this CPU (e.g.
    /// `x86_64: pulp v3, gemm avx512`): chunks solved under different levels may differ in
    /// their last bits, so they are never mixed.
    pub simd: String,
    /// The CPU's vector features that were detected (informative).
    pub cpu_features: Vec<String>,
}

impl RunInputs {
    /// The run key: sha256 (hex) of every field, in order.
    pub fn key(&self) -> String {
        let mut text = format!(
            "config {}\nmesh {}\nseed {}\nholdout_seed {}\nplan {}\ntool {}\n",
            self.config_sha256,
            self.mesh_sha256,
            self.seed,
            self.holdout_seed,
            self.plan_sha256,
            self.tool_version
        );
        // Absent from the headers of older builds, whose keys stay what they were.
        if !self.build.is_empty() {
            text.push_str(&format!("build {}\n", self.build));
        }
        sha256_hex(text.as_bytes())
    }

    /// One entry per field that differs, `field: A (this) vs B (that)`, where `this` and `that`
    /// name the two sides (e.g. "this run", "the work folder").
    pub fn differences(&self, other: &RunInputs, this: &str, that: &str) -> Vec<String> {
        let mut out = Vec::new();
        let mut cmp = |name: &str, a: String, b: String| {
            if a != b {
                out.push(format!("{name}: {a} ({this}) vs {b} ({that})"));
            }
        };
        cmp("config sha256", self.config_sha256.clone(), other.config_sha256.clone());
        cmp("mesh sha256", self.mesh_sha256.clone(), other.mesh_sha256.clone());
        cmp("seed", self.seed.to_string(), other.seed.to_string());
        cmp("holdout_seed", self.holdout_seed.to_string(), other.holdout_seed.to_string());
        cmp("plan sha256", self.plan_sha256.clone(), other.plan_sha256.clone());
        cmp("tool version", self.tool_version.clone(), other.tool_version.clone());
        let show =
            |b: &str| if b.is_empty() { "(none recorded)".to_string() } else { b.to_string() };
        cmp("build", show(&self.build), show(&other.build));
        out
    }
}

/// One shard of a run: chunk `c` belongs to shard `c % count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardSpec {
    /// This shard, `0..count`.
    pub index: usize,
    /// Number of shards, >= 1.
    pub count: usize,
}

impl ShardSpec {
    /// Whether chunk `c` is this shard's.
    pub fn owns(&self, c: usize) -> bool {
        c % self.count == self.index
    }
    /// Parses `i/n` (0 <= i < n).
    pub fn parse(text: &str) -> Result<ShardSpec, String> {
        let (i, n) = text.split_once('/').ok_or_else(|| format!("`{text}`: expected i/n"))?;
        let index: usize =
            i.trim().parse().map_err(|_| format!("`{text}`: shard index `{i}` is not a number"))?;
        let count: usize =
            n.trim().parse().map_err(|_| format!("`{text}`: shard count `{n}` is not a number"))?;
        if count == 0 || index >= count {
            return Err(format!("`{text}`: need 0 <= i < n"));
        }
        Ok(ShardSpec { index, count })
    }
}

impl std::fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// `header.json` of a work folder (see the module doc).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkHeader {
    /// [`CHUNKS_SCHEMA`].
    pub schema: String,
    /// [`CHUNKS_VERSION`].
    pub version: u32,
    /// [`RunInputs::key`] of `inputs` (hex).
    pub key: String,
    /// What the chunks depend on.
    pub inputs: RunInputs,
    /// Where the limb came from (a file name or the built-in asset); informative only.
    pub mesh_source: String,
    /// Number of chunks in the whole run.
    pub chunks: usize,
    /// Number of poses in the whole run, `K`.
    pub poses: usize,
    /// Floats per pose, `F = 3 I`.
    pub floats_per_pose: usize,
    /// The shard this folder is, or `null` for a whole run.
    pub shard: Option<ShardSpec>,
    /// sha256 of `plan.json`.
    pub plan_file_sha256: String,
    /// The build and the SIMD level that solved the chunks (absent in older headers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solved_by: Option<BuildInfo>,
}

impl WorkHeader {
    /// The raw 32-byte key (for chunk files).
    pub fn key_bytes(&self) -> Result<[u8; 32], String> {
        let v = hex::decode(&self.key).map_err(|e| e.to_string())?;
        v.try_into().map_err(|_| "not 32 bytes".to_string())
    }
}

/// `plan.json` of a work folder: everything the dataset needs besides the solved shapes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkPlan {
    /// Bind mesh `u_i`, `I` vertices.
    pub bind: Mesh,
    /// Primary skeleton.
    pub skeleton: Skeleton,
    /// Poses, shape `(K, D)` radians.
    pub poses: Vec<f64>,
    /// Example roles, shape `(K,)`.
    pub roles: Vec<Role>,
    /// The chunks: example indices in solve order; every example in exactly one chunk.
    pub chunks: Vec<Vec<usize>>,
    /// The dataset's provenance.
    pub provenance: Provenance,
    /// Clip and frame of every example, for a run of motion clips (one chunk per clip); absent
    /// otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<crate::dataset::Sequence>,
}

/// Writes `header.json` into `dir` (atomically).
pub fn write_header(dir: &Path, h: &WorkHeader) -> Result<(), FormatError> {
    let p = dir.join(HEADER_FILE);
    let json =
        serde_json::to_vec_pretty(h).map_err(|e| FormatError::field(&p, "json", e.to_string()))?;
    write_atomic(&p, &json)?;
    sync_dir(dir);
    Ok(())
}

/// Reads `dir/header.json` and checks its schema, version and key.
pub fn read_header(dir: &Path) -> Result<WorkHeader, FormatError> {
    let p = dir.join(HEADER_FILE);
    let bytes = crate::io::input::read_input(&p)?;
    let h: WorkHeader = serde_json::from_slice(&bytes)
        .map_err(|e| FormatError::field(&p, "json", e.to_string()))?;
    if h.schema != CHUNKS_SCHEMA {
        return Err(FormatError::field(
            &p,
            "schema",
            format!("`{}`, expected `{CHUNKS_SCHEMA}`", h.schema),
        ));
    }
    if h.version != CHUNKS_VERSION {
        return Err(FormatError::field(
            &p,
            "version",
            format!("{}, this tool reads {CHUNKS_VERSION}", h.version),
        ));
    }
    if h.inputs.key() != h.key {
        return Err(FormatError::field(&p, "key", "does not match the inputs (file altered)"));
    }
    if let Some(s) = h.shard {
        if s.count == 0 || s.index >= s.count {
            return Err(FormatError::field(&p, "shard", format!("{s}: need 0 <= index < count")));
        }
    }
    Ok(h)
}

/// Writes `plan.json` into `dir` (atomically); returns its sha256.
pub fn write_plan(dir: &Path, plan: &WorkPlan) -> Result<String, FormatError> {
    let p = dir.join(PLAN_FILE);
    let json =
        serde_json::to_vec(plan).map_err(|e| FormatError::field(&p, "json", e.to_string()))?;
    write_atomic(&p, &json)?;
    sync_dir(dir);
    Ok(sha256_hex(&json))
}

/// Reads `dir/plan.json`, checks it against `header` (sha256, counts, chunks cover every
/// example once) and returns it.
pub fn read_plan(dir: &Path, header: &WorkHeader) -> Result<WorkPlan, FormatError> {
    let p = dir.join(PLAN_FILE);
    let bytes = crate::io::input::read_input(&p)?;
    let h = sha256_hex(&bytes);
    if h != header.plan_file_sha256 {
        return Err(FormatError::field(
            &p,
            "sha256",
            format!("{h} does not match header.json's {} (file altered)", header.plan_file_sha256),
        ));
    }
    let plan: WorkPlan = serde_json::from_slice(&bytes)
        .map_err(|e| FormatError::field(&p, "json", e.to_string()))?;
    let k = plan.roles.len();
    if k != header.poses {
        return Err(FormatError::field(
            &p,
            "roles",
            format!("{k} examples, header.json says {}", header.poses),
        ));
    }
    if plan.chunks.len() != header.chunks {
        return Err(FormatError::field(
            &p,
            "chunks",
            format!("{} chunks, header.json says {}", plan.chunks.len(), header.chunks),
        ));
    }
    if 3 * plan.bind.vertex_count() != header.floats_per_pose {
        return Err(FormatError::field(
            &p,
            "bind.positions",
            format!(
                "{} vertices, header.json says {} floats per pose",
                plan.bind.vertex_count(),
                header.floats_per_pose
            ),
        ));
    }
    let mut seen = vec![false; k];
    for (c, chunk) in plan.chunks.iter().enumerate() {
        for &e in chunk {
            if e >= k || seen[e] {
                return Err(FormatError::field(
                    &p,
                    format!("chunks[{c}]"),
                    format!("example {e} out of range or in two chunks"),
                ));
            }
            seen[e] = true;
        }
    }
    if let Some(e) = seen.iter().position(|s| !s) {
        return Err(FormatError::field(&p, "chunks", format!("example {e} is in no chunk")));
    }
    Ok(plan)
}

/// The bytes of a chunk file (see the module doc).
pub fn encode_chunk(
    key: &[u8; 32],
    c: usize,
    floats_per_pose: usize,
    poses: &[SolvedPose],
) -> Vec<u8> {
    let p = poses.len();
    let mut b = Vec::with_capacity(FIXED + p * (PER_POSE + 4 * floats_per_pose) + TRAILER);
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(key);
    for v in [c as u32, p as u32, floats_per_pose as u32, 0] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for r in poses {
        let flags = u32::from(r.status.converged);
        for v in [r.pose as u32, flags, r.status.iterations, r.status.inverted] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&r.status.residual.to_bits().to_le_bytes());
    }
    for r in poses {
        debug_assert_eq!(r.offsets.len(), floats_per_pose);
        for v in &r.offsets {
            b.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }
    let sum = Sha256::digest(&b);
    b.extend_from_slice(&sum);
    b
}

/// Writes chunk `c` into `dir` as `chunk-NNNNNN.bin` (temporary name, fsync, rename, fsync of
/// the folder); returns the path. On failure the temporary file is removed.
pub fn write_chunk(
    dir: &Path,
    key: &[u8; 32],
    c: usize,
    floats_per_pose: usize,
    poses: &[SolvedPose],
) -> Result<PathBuf, FormatError> {
    let path = dir.join(chunk_file_name(c));
    if let Some(r) = poses.iter().find(|r| r.offsets.len() != floats_per_pose) {
        return Err(FormatError::field(
            &path,
            format!("pose {}", r.pose),
            format!("{} floats, expected {floats_per_pose}", r.offsets.len()),
        ));
    }
    write_atomic(&path, &encode_chunk(key, c, floats_per_pose, poses))?;
    sync_dir(dir);
    Ok(path)
}

/// Reads and checks the chunk file at `path`: it must be chunk `c` of the run with `key`,
/// holding exactly the examples `expected` (in order) with `floats_per_pose` floats each.
pub fn read_chunk(
    path: &Path,
    key: &[u8; 32],
    c: usize,
    expected: &[usize],
    floats_per_pose: usize,
) -> Result<Vec<SolvedPose>, FormatError> {
    let b = crate::io::input::read_input(path)?;
    let p = expected.len();
    let size = FIXED + p * (PER_POSE + 4 * floats_per_pose) + TRAILER;
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    if b.len() < 8 || &b[..8] != MAGIC {
        return Err(err("magic", "not a helperbones chunk file (v1)".into()));
    }
    if b.len() != size {
        return Err(err(
            "size",
            format!("{} bytes, expected {size} for {p} poses (torn or truncated)", b.len()),
        ));
    }
    let body = &b[..size - TRAILER];
    if Sha256::digest(body).as_slice() != &b[size - TRAILER..] {
        return Err(err("checksum", "sha256 does not match the content (corrupt)".into()));
    }
    if &b[8..40] != key {
        return Err(err("key", "written by a run with other inputs".into()));
    }
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    if u32_at(40) as usize != c {
        return Err(err("chunk", format!("{}, expected {c}", u32_at(40))));
    }
    if u32_at(44) as usize != p {
        return Err(err("poses", format!("{}, expected {p}", u32_at(44))));
    }
    if u32_at(48) as usize != floats_per_pose {
        return Err(err("floats_per_pose", format!("{}, expected {floats_per_pose}", u32_at(48))));
    }
    let mut out = Vec::with_capacity(p);
    let data = FIXED + p * PER_POSE;
    for (n, &k) in expected.iter().enumerate() {
        let o = FIXED + n * PER_POSE;
        if u32_at(o) as usize != k {
            return Err(err(
                &format!("poses[{n}]"),
                format!("example {}, expected {k}", u32_at(o)),
            ));
        }
        let flags = u32_at(o + 4);
        if flags > 1 {
            return Err(err(&format!("poses[{n}].flags"), format!("{flags}")));
        }
        let residual =
            f64::from_bits(u64::from_le_bytes(b[o + 16..o + 24].try_into().expect("8 bytes")));
        let start = data + n * 4 * floats_per_pose;
        let offsets: Vec<f32> = b[start..start + 4 * floats_per_pose]
            .chunks_exact(4)
            .map(|w| f32::from_bits(u32::from_le_bytes(w.try_into().expect("4 bytes"))))
            .collect();
        out.push(SolvedPose {
            pose: k,
            status: ExampleStatus {
                converged: flags == 1,
                residual,
                iterations: u32_at(o + 8),
                inverted: u32_at(o + 12),
            },
            offsets,
        });
    }
    Ok(out)
}

/// The chunk files in `dir`, sorted by chunk index.
pub fn list_chunks(dir: &Path) -> Result<Vec<(usize, PathBuf)>, FormatError> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))? {
        let e = e.map_err(|e| FormatError::io(dir, e))?;
        if let Some(c) = e.file_name().to_str().and_then(parse_chunk_file_name) {
            out.push((c, e.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// Removes the temporary files an interrupted writer left in the work folder `dir`
/// (`.NAME.hbtmp.*`, see [`crate::io::atomic`], and `.NAME.tmp` of earlier versions); returns
/// their paths. Only for a work folder this process holds the lock of: every temporary in it is
/// then stale, whichever process made it.
pub fn remove_temp_files(dir: &Path) -> Result<Vec<PathBuf>, FormatError> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))? {
        let e = e.map_err(|e| FormatError::io(dir, e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        let temp = name.ends_with(".tmp") || crate::io::atomic::temp_owner(&name).is_some();
        if name.starts_with('.') && temp && e.file_type().is_ok_and(|t| t.is_file()) {
            std::fs::remove_file(e.path()).map_err(|err| FormatError::io(e.path(), err))?;
            out.push(e.path());
        }
    }
    Ok(out)
}

/// fsync of a folder, so that renames into it are durable (best effort: not every file system
/// allows opening a folder).
pub fn sync_dir(dir: &Path) {
    if let Ok(f) = std::fs::File::open(dir) {
        let _ = f.sync_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poses() -> Vec<SolvedPose> {
        vec![
            SolvedPose {
                pose: 7,
                status: ExampleStatus {
                    converged: true,
                    residual: 1e-6,
                    iterations: 5,
                    inverted: 0,
                },
                offsets: vec![0.5, -0.25, 1e-30, 3.0, f32::MIN_POSITIVE, -0.0],
            },
            SolvedPose {
                pose: 3,
                status: ExampleStatus {
                    converged: false,
                    residual: f64::NAN,
                    iterations: 200,
                    inverted: 4,
                },
                offsets: vec![0.0; 6],
            },
        ]
    }

    #[test]
    fn chunk_round_trip_is_bit_exact_and_corruption_is_caught() {
        let dir = tempfile::tempdir().unwrap();
        let key = [9u8; 32];
        let p = write_chunk(dir.path(), &key, 12, 6, &poses()).unwrap();
        assert_eq!(p.file_name().unwrap(), "chunk-000012.bin");
        assert_eq!(list_chunks(dir.path()).unwrap(), vec![(12, p.clone())]);
        let back = read_chunk(&p, &key, 12, &[7, 3], 6).unwrap();
        assert_eq!(back[0], poses()[0]);
        assert_eq!(back[0].offsets[5].to_bits(), (-0.0f32).to_bits());
        assert!(back[1].status.residual.is_nan() && !back[1].status.converged);
        assert_eq!(back[1].status.inverted, 4);
        // Wrong expectations are refused, naming the field.
        let e = read_chunk(&p, &[1u8; 32], 12, &[7, 3], 6).unwrap_err().to_string();
        assert!(e.contains("key"), "{e}");
        let e = read_chunk(&p, &key, 13, &[7, 3], 6).unwrap_err().to_string();
        assert!(e.contains("chunk: 12, expected 13"), "{e}");
        let e = read_chunk(&p, &key, 12, &[7, 4], 6).unwrap_err().to_string();
        assert!(e.contains("poses[1]"), "{e}");
        // One flipped bit anywhere, and a torn (truncated) file.
        let good = std::fs::read(&p).unwrap();
        for at in [10, 50, 60, good.len() - 40, good.len() - 1] {
            let mut bad = good.clone();
            bad[at] ^= 0x10;
            std::fs::write(&p, &bad).unwrap();
            let e = read_chunk(&p, &key, 12, &[7, 3], 6).unwrap_err().to_string();
            assert!(e.contains("checksum") || e.contains("magic"), "byte {at}: {e}");
            assert!(e.contains("chunk-000012.bin"), "{e}");
        }
        std::fs::write(&p, &good[..good.len() - 7]).unwrap();
        let e = read_chunk(&p, &key, 12, &[7, 3], 6).unwrap_err().to_string();
        assert!(e.contains("torn or truncated"), "{e}");
        // Temporary leftovers are found and removed; chunk names parse strictly.
        std::fs::write(dir.path().join(".chunk-000001.bin.tmp"), b"x").unwrap();
        assert_eq!(remove_temp_files(dir.path()).unwrap().len(), 1);
        assert_eq!(parse_chunk_file_name("chunk-000001.bin"), Some(1));
        assert_eq!(parse_chunk_file_name("chunk-1.bin"), None);
        assert_eq!(parse_chunk_file_name(".chunk-000001.bin.tmp"), None);
        // A write into a missing folder fails naming the path and leaves nothing behind.
        let missing = dir.path().join("missing");
        let e = write_chunk(&missing, &key, 0, 6, &poses()).unwrap_err().to_string();
        assert!(e.contains("missing/chunk-000000.bin"), "{e}");
    }

    #[test]
    fn shard_spec_and_inputs() {
        assert_eq!(ShardSpec::parse("1/3").unwrap(), ShardSpec { index: 1, count: 3 });
        assert!(ShardSpec::parse("3/3").is_err());
        assert!(ShardSpec::parse("0/0").is_err());
        assert!(ShardSpec::parse("a/3").unwrap_err().contains("`a`"));
        let s = ShardSpec { index: 1, count: 3 };
        assert_eq!((0..7).filter(|&c| s.owns(c)).collect::<Vec<_>>(), vec![1, 4]);
        let a = RunInputs {
            config_sha256: "aa".into(),
            mesh_sha256: "bb".into(),
            seed: 1,
            holdout_seed: 7,
            plan_sha256: "cc".into(),
            tool_version: "0.1.0".into(),
            build: String::new(),
        };
        let mut b = a.clone();
        assert_eq!(a.key(), b.key());
        b.seed = 2;
        assert_ne!(a.key(), b.key());
        assert_eq!(a.differences(&b, "x", "y"), vec!["seed: 1 (x) vs 2 (y)".to_string()]);
        // The build identity is part of the key; an older header (no build) keeps its key.
        let mut c = a.clone();
        c.build = "b1".into();
        assert_ne!(a.key(), c.key());
        assert_eq!(
            c.differences(&a, "x", "y"),
            vec!["build: b1 (x) vs (none recorded) (y)".to_string()]
        );
        let old_key = sha256_hex(
            b"config aa\nmesh bb\nseed 1\nholdout_seed 7\nplan cc\ntool 0.1.0\n".as_slice(),
        );
        assert_eq!(a.key(), old_key);
    }
}
