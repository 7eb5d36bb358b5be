//! The poses of one motion clip, for baking: from a dataset of motion clips (a dataset folder
//! of version 2, [`super::dataset_dir`]) or from a poses CSV ([`super::poses_csv`]: header = DOF
//! names, one row per frame, radians). Only `dataset.json` and `poses.csv` are read (their size
//! and sha256 checked against the manifest); the shapes are not needed to bake a clip.
use crate::dataset::Role;
use crate::error::FormatError;
use crate::io::dataset_dir::check_file_entry;
use crate::io::gltf::export::{write_glb_with, BakedMotion, GltfExportConfig};
use crate::io::manifest::{read_manifest, MANIFEST, POSES_FILE};
use crate::io::poses_csv::{parse_poses_csv, read_poses_csv};
use crate::model::Rig;
use std::path::{Path, PathBuf};

/// One clip's poses.
#[derive(Clone, Debug, PartialEq)]
pub struct ClipPoses {
    /// The clip's number in the dataset (0 for a CSV).
    pub clip: u32,
    /// Its role in the dataset (`None` for a CSV).
    pub role: Option<Role>,
    /// Frames per second (the dataset's; `None` for a CSV: the caller decides).
    pub fps: Option<f64>,
    /// DOF names, shape `(D,)`.
    pub dof_names: Vec<String>,
    /// Poses (radians), shape `(F, D)`, in frame order.
    pub poses: Vec<f64>,
}

impl ClipPoses {
    /// `F`.
    pub fn frame_count(&self) -> usize {
        self.poses.len().checked_div(self.dof_names.len()).unwrap_or(0)
    }

    /// Checks the DOF names against the rig's `names` (same names, same order); `path` names
    /// the source in the error.
    pub fn check_dofs(&self, names: &[String], path: &Path) -> Result<(), FormatError> {
        if self.dof_names != names {
            return Err(FormatError::field(
                path,
                "dofs",
                format!("DOFs {:?} are not the rig's {:?}", self.dof_names, names),
            ));
        }
        Ok(())
    }
}

/// Clip `clip` (`None`: the first test clip, in example order) of the dataset of motion clips
/// at `dir`. Errors name the file and field: a static dataset (no clips), no test clip, a clip
/// number the dataset does not have, a `poses.csv` that does not match the manifest.
pub fn read_dataset_clip(dir: &Path, clip: Option<u32>) -> Result<ClipPoses, FormatError> {
    let mpath = dir.join(MANIFEST);
    let m = read_manifest(&mpath)?;
    let Some(seq) = m.clip_sequence() else {
        return Err(FormatError::field(
            &mpath,
            "sequence",
            "not a dataset of motion clips (a static dataset has no clip to bake)",
        ));
    };
    let roles: Vec<Role> = m.examples.iter().map(|e| e.role).collect();
    seq.check(&roles).map_err(|e| FormatError::field(&mpath, "examples", e))?;
    let ppath = dir.join(POSES_FILE);
    if let Some(entry) = m.files.get(POSES_FILE) {
        check_file_entry(&ppath, entry)?;
    } else {
        return Err(FormatError::field(&mpath, format!("files.{POSES_FILE}"), "missing"));
    }
    let names: Vec<String> = m.dofs.iter().map(|d| d.name.clone()).collect();
    let all = read_poses_csv(&ppath, &names, m.counts.examples)?;
    let want = match clip {
        Some(c) => {
            if !seq.frames.iter().any(|f| f.clip == c) {
                let mut have: Vec<u32> = seq.frames.iter().map(|f| f.clip).collect();
                have.sort_unstable();
                have.dedup();
                return Err(FormatError::field(
                    &mpath,
                    "examples",
                    format!("no clip {c} (the dataset's clips: {have:?})"),
                ));
            }
            c
        }
        None => match seq.frames.iter().zip(&roles).find(|(_, r)| **r == Role::Test) {
            Some((f, _)) => f.clip,
            None => {
                return Err(FormatError::field(&mpath, "examples", "the dataset has no test clip"))
            }
        },
    };
    let d = names.len();
    let mut poses = Vec::new();
    let mut role = None;
    for (k, (f, r)) in seq.frames.iter().zip(&roles).enumerate() {
        if f.clip == want {
            poses.extend_from_slice(&all[k * d..(k + 1) * d]);
            role = Some(*r);
        }
    }
    Ok(ClipPoses { clip: want, role, fps: Some(seq.fps), dof_names: names, poses })
}

/// A poses CSV as one clip: header = DOF names, one row per frame (radians).
pub fn read_csv_clip(path: &Path) -> Result<ClipPoses, FormatError> {
    let bytes = crate::io::input::read_input(path)?;
    let text =
        std::str::from_utf8(&bytes).map_err(|_| FormatError::field(path, "text", "not UTF-8"))?;
    let (dof_names, poses, rows) = parse_poses_csv(path, text)?;
    if rows == 0 {
        return Err(FormatError::field(path, "rows", "no frames"));
    }
    Ok(ClipPoses { clip: 0, role: None, fps: None, dof_names, poses })
}

/// The motion of `helperbones export --bake-clip SPEC`: `SPEC` a poses CSV file
/// ([`read_csv_clip`], animation named after the file), a dataset folder (its first test clip)
/// or `DATASET:CLIP` (clip number `CLIP`) ([`read_dataset_clip`], animation `clip_N`). The DOFs
/// must be the rig's. Frame rate: the dataset's; for a CSV the first dynamic controller's
/// `1 / dt`, or `fps` for a rig without dynamic controllers.
pub fn baked_motion(rig: &Rig, spec: &str, fps: f64) -> Result<BakedMotion, FormatError> {
    let whole = Path::new(spec);
    let (clip, source_path, name, source) = if whole.is_file() {
        let c = read_csv_clip(whole)?;
        let stem = whole.file_stem().map_or("clip".into(), |s| s.to_string_lossy().into_owned());
        (c, whole.to_path_buf(), stem, whole.display().to_string())
    } else {
        let (dir, number) = if whole.is_dir() {
            (whole.to_path_buf(), None)
        } else {
            match spec.rsplit_once(':') {
                Some((d, n)) if Path::new(d).is_dir() => {
                    let n: u32 = n.parse().map_err(|_| {
                        FormatError::field(d, "clip", format!("{n:?} is not a clip number"))
                    })?;
                    (PathBuf::from(d), Some(n))
                }
                _ => {
                    return Err(FormatError::field(
                        whole,
                        "bake clip",
                        "neither a poses CSV file, a dataset folder nor DATASET:CLIP",
                    ))
                }
            }
        };
        let c = read_dataset_clip(&dir, number)?;
        let role = c.role.map_or("", |r| r.as_str());
        let source = format!("{} clip {} ({role})", dir.display(), c.clip);
        let name = format!("clip_{}", c.clip);
        (c, dir, name, source)
    };
    clip.check_dofs(&rig.skeleton.dof_names(), &source_path)?;
    let fps = match (clip.fps, rig.dynamics.first()) {
        (Some(f), _) => f,
        (None, Some(g)) => 1.0 / g.dt,
        (None, None) => fps,
    };
    Ok(BakedMotion { name, poses: clip.poses, fps, source })
}

/// The baked test clip's file in the pipeline's `export/`.
pub const BAKED_FILE: &str = "rig.test_clip.glb";

/// The pipeline's export stage: for a rig with dynamic controllers and a dataset of motion
/// clips with a test clip, writes [`BAKED_FILE`] into `out` (the GLB of `glb`'s settings with
/// no range-of-motion clip and the first test clip baked by `Rig::step`, its source
/// `"dataset clip N (test)"` whatever the folder) and returns its name; otherwise writes nothing
/// and returns `None`.
pub fn write_baked_test_clip(
    rig: &Rig,
    dataset: &Path,
    glb: &GltfExportConfig,
    out: &Path,
) -> Result<Option<&'static str>, FormatError> {
    if rig.dynamics.is_empty() {
        return Ok(None);
    }
    let m = read_manifest(&dataset.join(MANIFEST))?;
    if m.sequence.is_none() || !m.examples.iter().any(|e| e.role == Role::Test) {
        return Ok(None);
    }
    let c = read_dataset_clip(dataset, None)?;
    c.check_dofs(&rig.skeleton.dof_names(), dataset)?;
    // The source names the run's own `dataset/`, not where the run folder is, so the file's
    // bytes are the same in any folder (and `helperbones verify`'s redo matches).
    let motion = BakedMotion {
        name: format!("clip_{}", c.clip),
        fps: c.fps.unwrap_or(glb.fps),
        source: format!("dataset clip {} (test)", c.clip),
        poses: c.poses,
    };
    let config = GltfExportConfig { clip_frames: 0, ..glb.clone() };
    write_glb_with(&out.join(BAKED_FILE), rig, &config, Some(&motion))?;
    Ok(Some(BAKED_FILE))
}
