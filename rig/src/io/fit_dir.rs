//! The fit folder: what `helperbones fit` (helper mode) and the pipeline's `fit` stage write,
//! and what `helperbones controller` and the `controller` stage read.
//!
//! | file | content |
//! |---|---|
//! | `rig.json` | the rig without controllers ([`crate::io::rig_file`]) |
//! | `fit.json` | [`FitRecord`], schema `helperbones.fit` v1: the fit examples (dataset indices), the helper names and their fitted rest-to-pose transforms `S'_hk`, shape `(K, H)` row-major, and for a similarity fit their scales `helper_scales` (absent for a rigid fit); no timings, so it is reproducible bit for bit |
//! | `report.json` | the fitter's report (timings included) and `selection` (which training examples were fitted or skipped) |
use crate::error::FormatError;
use crate::io::atomic::write_atomic;
use crate::Rig;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The rig file of a fit folder.
pub const RIG_FILE: &str = "rig.json";
/// The record of a fit folder.
pub const FIT_FILE: &str = "fit.json";
/// The report of a fit folder.
pub const REPORT_FILE: &str = "report.json";
/// `fit.json`'s schema.
pub const FIT_SCHEMA: &str = "helperbones.fit";

/// `fit.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitRecord {
    /// [`FIT_SCHEMA`].
    pub schema: String,
    /// 1.
    pub version: u32,
    /// Fit examples (dataset indices), shape `(K,)`.
    pub examples: Vec<usize>,
    /// Helper names, shape `(H,)`, as in `rig.json`.
    pub helpers: Vec<String>,
    /// Helper rest-to-pose transforms `S'_hk`, shape `(K, H)`, row `k` for `examples[k]`.
    pub helper_transforms: Vec<Isometry3<f64>>,
    /// The helpers' uniform scales `s_hk` of a similarity fit, shape `(K, H)` like
    /// `helper_transforms` (the transform is `u -> S'_hk (s_hk u)`); absent (empty) for a
    /// rigid fit, so rigid fit folders keep their bytes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub helper_scales: Vec<f64>,
}

impl FitRecord {
    /// The record of a fit of `rig` on `examples`.
    pub fn new(rig: &Rig, examples: Vec<usize>, helper_transforms: Vec<Isometry3<f64>>) -> Self {
        FitRecord {
            schema: FIT_SCHEMA.into(),
            version: 1,
            examples,
            helpers: rig.helpers.iter().map(|h| h.name.clone()).collect(),
            helper_transforms,
            helper_scales: Vec::new(),
        }
    }

    /// [`FitRecord::new`] with the helpers' scales of a similarity fit (empty: rigid).
    pub fn with_scales(mut self, helper_scales: Vec<f64>) -> Self {
        self.helper_scales = helper_scales;
        self
    }
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), FormatError> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| FormatError::field(path, "json", e.to_string()))?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Writes a fit folder's three files into the existing folder `dir`.
pub fn write_fit_dir(
    dir: &Path,
    rig: &Rig,
    record: &FitRecord,
    report: &serde_json::Value,
) -> Result<(), FormatError> {
    crate::io::rig_file::write_rig(&dir.join(RIG_FILE), rig)?;
    write_json(&dir.join(FIT_FILE), record)?;
    write_json(&dir.join(REPORT_FILE), report)
}

/// Parses `fit.json` (schema and version checked); `path` names the file in errors.
pub fn parse_fit_record(path: &Path, bytes: &[u8]) -> Result<FitRecord, FormatError> {
    let record: FitRecord = serde_json::from_slice(bytes)
        .map_err(|e| FormatError::field(path, "json", e.to_string()))?;
    if record.schema != FIT_SCHEMA || record.version != 1 {
        return Err(FormatError::field(
            path,
            "schema",
            format!("{:?} v{}, expected {FIT_SCHEMA:?} v1", record.schema, record.version),
        ));
    }
    Ok(record)
}

/// Reads a fit folder: the rig, the record (checked against the rig: helper names, transform
/// count) and the report.
pub fn read_fit_dir(dir: &Path) -> Result<(Rig, FitRecord, serde_json::Value), FormatError> {
    crate::io::input::check_dir(dir)?;
    let rig_path = dir.join(RIG_FILE);
    if !rig_path.is_file() {
        return Err(FormatError::field(
            dir,
            "path",
            "no rig.json: expected the output folder of `helperbones fit` (helper mode) or a run's fit/",
        ));
    }
    let rig = crate::io::rig_file::read_rig(&rig_path)?;
    let p = dir.join(FIT_FILE);
    let bytes = crate::io::input::read_input(&p)?;
    let record: FitRecord = serde_json::from_slice(&bytes)
        .map_err(|e| FormatError::field(&p, "json", e.to_string()))?;
    if record.schema != FIT_SCHEMA || record.version != 1 {
        return Err(FormatError::field(
            &p,
            "schema",
            format!("{:?} v{}, expected {FIT_SCHEMA:?} v1", record.schema, record.version),
        ));
    }
    let names: Vec<&str> = rig.helpers.iter().map(|h| h.name.as_str()).collect();
    if record.helpers != names {
        return Err(FormatError::field(
            &p,
            "helpers",
            format!("{:?} do not match rig.json's {:?}", record.helpers, names),
        ));
    }
    if record.helper_transforms.len() != record.examples.len() * names.len() {
        return Err(FormatError::field(
            &p,
            "helper_transforms",
            format!(
                "{} transforms, expected {} examples x {} helpers",
                record.helper_transforms.len(),
                record.examples.len(),
                names.len()
            ),
        ));
    }
    if !record.helper_scales.is_empty() {
        if record.helper_scales.len() != record.helper_transforms.len() {
            return Err(FormatError::field(
                &p,
                "helper_scales",
                format!(
                    "{} scales, expected one per transform ({})",
                    record.helper_scales.len(),
                    record.helper_transforms.len()
                ),
            ));
        }
        if let Some(i) = record.helper_scales.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(FormatError::field(
                &p,
                "helper_scales",
                format!("entry {i}: {} is not a positive finite scale", record.helper_scales[i]),
            ));
        }
    }
    let rp = dir.join(REPORT_FILE);
    let bytes = crate::io::input::read_input(&rp)?;
    let report: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| FormatError::field(&rp, "json", e.to_string()))?;
    Ok((rig, record, report))
}
