//! `dataset.json`: the manifest of a dataset directory (schema `helperbones.dataset`, version 1).
//!
//! ```json
//! {
//!   "schema": "helperbones.dataset", "version": 1,
//!   "counts": {"examples": 6750, "vertices": 663, "triangles": 1322, "dofs": 5, "joints": 4},
//!   "units": {"length": "metres", "poses": "radians", "dof_limits": "degrees"},
//!   "up_axis": "Y",
//!   "dofs": [{"name": "hip.rotateX", "lower_degrees": -90.0, "upper_degrees": 30.0}, ...],
//!   "roles": {"train": 5400, "validation": 675, "test": 675},
//!   "examples": [{"role": "train", "converged": true, "residual": 1e-7, "iterations": 4, "inverted": 0}, ...],
//!   "shapes": {"file": "shapes.exr", "layout": "houdini-softbody", "content": "offsets from the bind position",
//!              "precision": "float32", "width": 663, "rows_per_frame": 1},
//!   "bind": {"file": "bind.glb", "exact": "extras.helperbones"},
//!   "provenance": {"generator": {...}, "seed": 1, "tool_version": "0.1.0"},
//!   "files": {"bind.glb": {"sha256": "...", "bytes": 1234}, "poses.csv": {...}, "shapes.exr": {...}}
//! }
//! ```
//! DOF limits are in degrees here (for people); the exact radians are in `bind.glb`'s skeleton
//! and the reader checks that the two agree.
//!
//! Version 2 is a dataset of motion clips (`generate` with `sampling.mode = "clips"`): the same
//! files and fields, plus `"sequence": {"fps": 60.0, "dt": 0.0166..., "clips": 20}` after
//! `"files"` and `"clip"`, `"frame"` in every example
//! (`{"role": "train", ..., "inverted": 0, "clip": 0, "frame": 0}`). Every clip has one role and
//! its examples, in order, are its frames `0, 1, 2, ...` (else the reader refuses the file,
//! naming the clip). A static dataset is written as version 1, without these fields; the reader
//! reads both versions.
use crate::dataset::{Provenance, Role};
use crate::error::FormatError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Schema name.
pub const DATASET_SCHEMA: &str = "helperbones.dataset";
/// The version of a static dataset (no clips).
pub const DATASET_VERSION: u32 = 1;
/// The version of a dataset of motion clips (examples with `clip` and `frame`, `sequence`).
pub const DATASET_VERSION_CLIPS: u32 = 2;
/// The manifest's file name.
pub const MANIFEST: &str = "dataset.json";
/// The bind mesh + skeleton.
pub const BIND_FILE: &str = "bind.glb";
/// The poses.
pub const POSES_FILE: &str = "poses.csv";
/// The shapes (offsets), VAT layout.
pub const SHAPES_FILE: &str = "shapes.exr";

/// Counts of everything in the dataset.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    /// `K`.
    pub examples: usize,
    /// `I`.
    pub vertices: usize,
    /// `T`.
    pub triangles: usize,
    /// `D`.
    pub dofs: usize,
    /// `J`.
    pub joints: usize,
}

/// Units of the stored numbers.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Units {
    /// Always `metres`.
    pub length: String,
    /// Units of `poses.csv`: always `radians`.
    pub poses: String,
    /// Units of `dofs[].lower_degrees/upper_degrees`: always `degrees`.
    pub dof_limits: String,
}

impl Default for Units {
    fn default() -> Self {
        Units { length: "metres".into(), poses: "radians".into(), dof_limits: "degrees".into() }
    }
}

/// One DOF channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DofEntry {
    /// `joint.rotateX`.
    pub name: String,
    pub lower_degrees: f64,
    pub upper_degrees: f64,
}

/// Counts per role.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoleCounts {
    pub train: usize,
    pub validation: usize,
    pub test: usize,
}

/// Role and solver status of one example.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExampleEntry {
    pub role: Role,
    pub converged: bool,
    pub residual: f64,
    pub iterations: u32,
    pub inverted: u32,
    /// The example's clip (version 2 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip: Option<u32>,
    /// The example's frame in its clip (version 2 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<u32>,
}

/// The time base of a dataset of motion clips (version 2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceInfo {
    /// Frames per second.
    pub fps: f64,
    /// Seconds between frames, `1 / fps` (informative).
    pub dt: f64,
    /// Number of clips.
    pub clips: usize,
}

/// How `shapes.exr` is laid out.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapesInfo {
    pub file: String,
    pub layout: String,
    pub content: String,
    pub precision: String,
    pub width: usize,
    pub rows_per_frame: usize,
}

/// Where the bind data are.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BindInfo {
    pub file: String,
    /// Where the exact f64 positions and skeleton are: `extras.helperbones`.
    pub exact: String,
}

/// Size and hash of one file.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileEntry {
    pub sha256: String,
    pub bytes: u64,
}

/// The whole manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub schema: String,
    pub version: u32,
    pub counts: Counts,
    pub units: Units,
    /// Always `Y`.
    pub up_axis: String,
    pub dofs: Vec<DofEntry>,
    pub roles: RoleCounts,
    /// Shape `(K,)`.
    pub examples: Vec<ExampleEntry>,
    pub shapes: ShapesInfo,
    pub bind: BindInfo,
    pub provenance: Provenance,
    /// sha256 and size of every other file, by name.
    pub files: BTreeMap<String, FileEntry>,
    /// The time base of a dataset of motion clips (version 2 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<SequenceInfo>,
}

impl Manifest {
    /// The examples' clips and frames of a version-2 manifest, `None` for version 1.
    pub fn clip_sequence(&self) -> Option<crate::dataset::Sequence> {
        let info = self.sequence.as_ref()?;
        Some(crate::dataset::Sequence {
            fps: info.fps,
            frames: self
                .examples
                .iter()
                .map(|e| crate::dataset::ClipRef {
                    clip: e.clip.unwrap_or(0),
                    frame: e.frame.unwrap_or(0),
                })
                .collect(),
        })
    }
}

/// Parses `dataset.json` and checks the schema, version, units, up axis and that the lists
/// agree with the counts. The error names the field.
pub fn parse_manifest(path: &Path, text: &[u8]) -> Result<Manifest, FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    let v: serde_json::Value =
        serde_json::from_slice(text).map_err(|e| err("json", e.to_string()))?;
    match v.get("schema").and_then(|s| s.as_str()) {
        Some(DATASET_SCHEMA) => {}
        other => return Err(err("schema", format!("{other:?}, expected {DATASET_SCHEMA:?}"))),
    }
    let (v1, v2) = (DATASET_VERSION as u64, DATASET_VERSION_CLIPS as u64);
    match v.get("version").and_then(|s| s.as_u64()) {
        Some(x) if x == v1 || x == v2 => {}
        other => {
            return Err(err(
                "version",
                format!("{other:?}, this tool reads versions {v1} and {v2}"),
            ))
        }
    }
    let m: Manifest = serde_json::from_value(v).map_err(|e| err("json", e.to_string()))?;
    if m.units != Units::default() {
        return Err(err("units", format!("{:?}, expected {:?}", m.units, Units::default())));
    }
    if m.up_axis != "Y" {
        return Err(err("up_axis", format!("{:?}, expected \"Y\"", m.up_axis)));
    }
    if m.examples.len() != m.counts.examples {
        return Err(err(
            "counts.examples",
            format!("{}, but \"examples\" lists {}", m.counts.examples, m.examples.len()),
        ));
    }
    if m.dofs.len() != m.counts.dofs {
        return Err(err(
            "counts.dofs",
            format!("{}, but \"dofs\" lists {}", m.counts.dofs, m.dofs.len()),
        ));
    }
    let c = |r: Role| m.examples.iter().filter(|e| e.role == r).count();
    let found =
        RoleCounts { train: c(Role::Train), validation: c(Role::Validation), test: c(Role::Test) };
    if found != m.roles {
        return Err(err("roles", format!("{:?}, but the examples have {found:?}", m.roles)));
    }
    for (k, e) in m.examples.iter().enumerate() {
        if !e.residual.is_finite() {
            return Err(err(&format!("examples[{k}].residual"), "not finite".into()));
        }
    }
    check_sequence(path, &m)?;
    for (d, e) in m.dofs.iter().enumerate() {
        if !(e.lower_degrees.is_finite() && e.upper_degrees.is_finite())
            || e.lower_degrees > e.upper_degrees
        {
            return Err(err(
                &format!("dofs[{d}]"),
                format!(
                    "{}: limits [{}, {}] are not finite or reversed",
                    e.name, e.lower_degrees, e.upper_degrees
                ),
            ));
        }
    }
    Ok(m)
}

/// Version 1: no `sequence`, no example with `clip` or `frame`. Version 2: `sequence` with
/// `dt = 1 / fps` and the clip count, every example with `clip` and `frame`, every clip in one
/// role with its frames consecutive from 0 ([`crate::dataset::Sequence::check`]).
fn check_sequence(path: &Path, m: &Manifest) -> Result<(), FormatError> {
    let err = |field: &str, msg: String| FormatError::field(path, field, msg);
    let tagged = |e: &ExampleEntry| e.clip.is_some() || e.frame.is_some();
    if m.version == DATASET_VERSION {
        if m.sequence.is_some() {
            return Err(err("sequence", "not a field of a version 1 dataset".into()));
        }
        if let Some(k) = m.examples.iter().position(tagged) {
            return Err(err(
                &format!("examples[{k}]"),
                "has a clip or frame, which a version 1 dataset has not".into(),
            ));
        }
        return Ok(());
    }
    let Some(info) = &m.sequence else {
        return Err(err("sequence", "missing: a version 2 dataset is one of motion clips".into()));
    };
    if let Some(k) = m.examples.iter().position(|e| e.clip.is_none() || e.frame.is_none()) {
        return Err(err(&format!("examples[{k}]"), "needs `clip` and `frame` in version 2".into()));
    }
    let seq = m.clip_sequence().expect("sequence checked above");
    let roles: Vec<Role> = m.examples.iter().map(|e| e.role).collect();
    seq.check(&roles).map_err(|e| err("examples", e))?;
    if (info.dt * info.fps - 1.0).abs() > 1e-9 {
        return Err(err("sequence.dt", format!("{}, but 1 / fps is {}", info.dt, 1.0 / info.fps)));
    }
    if info.clips != seq.clip_count() {
        return Err(err(
            "sequence.clips",
            format!("{}, but the examples have {}", info.clips, seq.clip_count()),
        ));
    }
    Ok(())
}

/// Reads `dataset.json` (see [`parse_manifest`]).
pub fn read_manifest(path: &Path) -> Result<Manifest, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    parse_manifest(path, &bytes)
}
