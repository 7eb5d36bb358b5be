//! The rig file `rig.json`: schema `helperbones.rig`, version 1, or version 2 for a rig with a
//! scaling helper (a controller with `log_scale`, [`crate::model`]), so that a reader that
//! predates scaling refuses it rather than drop the scale; rigid rigs are written as version 1,
//! byte for byte as before. Floats round-trip exactly
//! (serde_json's `float_roundtrip`); the rig is validated with [`Rig::validate`] on read and
//! on write.
//!
//! ```json
//! {"schema": "helperbones.rig", "version": 1, "tool_version": "0.1.0", "rig": { ...Rig... }}
//! ```
use crate::error::FormatError;
use crate::io::atomic::write_atomic;
use crate::model::Rig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Schema name of rig files.
pub const RIG_SCHEMA: &str = "helperbones.rig";
/// The version of a rigid rig.
pub const RIG_VERSION: u32 = 1;
/// The version of a rig with scaling helpers (the highest this build reads).
pub const RIG_VERSION_SCALED: u32 = 2;

#[derive(Serialize)]
struct RigFileOut<'a> {
    schema: &'a str,
    version: u32,
    tool_version: &'a str,
    rig: &'a Rig,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFileIn {
    schema: String,
    version: u32,
    #[allow(dead_code)]
    tool_version: String,
    rig: Rig,
}

/// Writes `rig` atomically after validating it.
pub fn write_rig(path: &Path, rig: &Rig) -> Result<(), FormatError> {
    rig.validate().map_err(|e| FormatError::model(path, e))?;
    let doc = RigFileOut {
        schema: RIG_SCHEMA,
        version: if rig.has_scaling_helpers() { RIG_VERSION_SCALED } else { RIG_VERSION },
        tool_version: crate::TOOL_VERSION,
        rig,
    };
    let bytes = serde_json::to_vec_pretty(&doc)
        .map_err(|e| FormatError::field(path, "rig", e.to_string()))?;
    write_atomic(path, &bytes)
}

/// Parses rig JSON text; `path` names the file in errors.
pub fn parse_rig(path: &Path, text: &[u8]) -> Result<Rig, FormatError> {
    let head: serde_json::Value = serde_json::from_slice(text)
        .map_err(|e| FormatError::field(path, "json", e.to_string()))?;
    match head.get("schema").and_then(|s| s.as_str()) {
        Some(RIG_SCHEMA) => {}
        Some(other) => {
            return Err(FormatError::field(
                path,
                "schema",
                format!("{other:?}, expected {RIG_SCHEMA:?}"),
            ))
        }
        None => return Err(FormatError::field(path, "schema", "missing")),
    }
    match head.get("version").and_then(|s| s.as_u64()) {
        Some(v) if v == RIG_VERSION as u64 || v == RIG_VERSION_SCALED as u64 => {}
        Some(v) => {
            return Err(FormatError::field(
                path,
                "version",
                format!("{v}, this tool reads versions {RIG_VERSION} and {RIG_VERSION_SCALED}"),
            ))
        }
        None => return Err(FormatError::field(path, "version", "missing")),
    }
    let doc: RigFileIn =
        serde_json::from_value(head).map_err(|e| FormatError::field(path, "rig", e.to_string()))?;
    debug_assert_eq!(doc.schema.as_str(), RIG_SCHEMA);
    doc.rig.validate().map_err(|e| FormatError::model(path, e))?;
    if doc.version == RIG_VERSION && doc.rig.has_scaling_helpers() {
        return Err(FormatError::field(
            path,
            "version",
            format!("1, but a controller has log_scale (scaling helpers are version {RIG_VERSION_SCALED})"),
        ));
    }
    Ok(doc.rig)
}

/// Reads and validates a rig file.
pub fn read_rig(path: &Path) -> Result<Rig, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    parse_rig(path, &bytes)
}
