//! The dataset on disk: a directory of `dataset.json` (the manifest, see [`super::manifest`]),
//! `bind.glb` (bind mesh + skeleton, exact f64 copies in `extras.helperbones`, see
//! [`super::gltf`]), `poses.csv` (radians, bit-exact, see [`super::poses_csv`]) and
//! `shapes.exr` (float32 offsets `v_ik - u_i` in the Houdini VAT soft-body layout, see
//! [`super::vat`]).
//!
//! [`write_dataset`] builds the whole directory in an exclusive temporary folder beside it
//! ([`crate::io::staged::StagedDir`]) and renames it into place only when complete; an existing
//! dataset at `dir` is replaced only then, and only the files its manifest lists (a folder
//! holding anything else is refused, naming the entry).
//! A dataset with a [`crate::dataset::Sequence`] (motion clips) is written as version 2 (each
//! example's clip and frame, and the frame rate, in `dataset.json`); a static one as version 1,
//! byte for byte as before. [`read_dataset`] reads both.
//! [`read_dataset`] checks every file's size and sha256 against the manifest, every count,
//! shape and value, and that the files agree with each other; the error names the file and
//! the field.
use crate::dataset::{Dataset, ExampleStatus};
use crate::error::FormatError;
use crate::io::atomic::sha256_file;
use crate::io::gltf::{read_skinned, write_bind_glb_with};
use crate::io::manifest::*;
use crate::io::poses_csv::{read_poses_csv, write_poses_csv};
use crate::io::staged::StagedDir;
use crate::io::vat::{layout, read_vat_expecting, write_vat, VatAttr};
use std::collections::BTreeMap;
use std::path::Path;

/// Writes `ds` as a dataset directory at `dir` (see the module doc): staged in an exclusive
/// temporary folder and renamed into place when complete. An existing dataset at `dir` is
/// replaced (only the files its manifest lists); a folder holding anything else is refused,
/// naming the first foreign entry ([`crate::io::staged::check_output_dir`]); a dataset whose
/// files changed since they were written is replaced only with `force`.
pub fn write_dataset_with(dir: &Path, ds: &Dataset, force: bool) -> Result<(), FormatError> {
    ds.validate().map_err(|e| FormatError::model(dir, e))?;
    if ds.example_count() == 0 {
        return Err(FormatError::field(dir, "examples", "a dataset needs at least one example"));
    }
    if ds.roles.len() != ds.status.len() {
        return Err(FormatError::field(
            dir,
            "status",
            format!("{} statuses for {} examples", ds.status.len(), ds.roles.len()),
        ));
    }
    if let Some(k) = ds.status.iter().position(|s| !s.residual.is_finite()) {
        return Err(FormatError::field(dir, format!("examples[{k}].residual"), "not finite"));
    }
    let staged = StagedDir::new(dir, None, force)?;
    write_into(staged.path(), ds)?;
    staged.commit()
}

/// [`write_dataset_with`] without `force`.
pub fn write_dataset(dir: &Path, ds: &Dataset) -> Result<(), FormatError> {
    write_dataset_with(dir, ds, false)
}

fn write_into(tmp: &Path, ds: &Dataset) -> Result<(), FormatError> {
    let (k, i, d) = (ds.example_count(), ds.vertex_count(), ds.dof_count());
    write_bind_glb_with(&tmp.join(BIND_FILE), &ds.bind, &ds.skeleton, None, Some(k))?;
    let names = ds.skeleton.dof_names();
    write_poses_csv(&tmp.join(POSES_FILE), &names, k, &ds.poses)?;
    let tool = VatAttr::Text(format!("helperbones {}", crate::TOOL_VERSION));
    write_vat(
        &tmp.join(SHAPES_FILE),
        i,
        k,
        &ds.offsets,
        &[
            (
                "helperbones.content",
                VatAttr::Text("offsets from bind.glb positions, metres".into()),
            ),
            ("helperbones.tool", tool),
        ],
    )?;
    let mut files = BTreeMap::new();
    for f in [BIND_FILE, POSES_FILE, SHAPES_FILE] {
        let p = tmp.join(f);
        let bytes = std::fs::metadata(&p).map_err(|e| FormatError::io(&p, e))?.len();
        files.insert(f.to_string(), FileEntry { sha256: sha256_file(&p)?, bytes });
    }
    let (train, validation, test) = ds.role_counts();
    let (width, rows_per_frame) = layout(i);
    let manifest = Manifest {
        schema: DATASET_SCHEMA.into(),
        version: if ds.sequence.is_some() { DATASET_VERSION_CLIPS } else { DATASET_VERSION },
        counts: Counts {
            examples: k,
            vertices: i,
            triangles: ds.bind.triangle_count(),
            dofs: d,
            joints: ds.skeleton.joint_count(),
        },
        units: Units::default(),
        up_axis: "Y".into(),
        dofs: (0..d)
            .map(|n| DofEntry {
                name: names[n].clone(),
                lower_degrees: ds.skeleton.dofs[n].lower.to_degrees(),
                upper_degrees: ds.skeleton.dofs[n].upper.to_degrees(),
            })
            .collect(),
        roles: RoleCounts { train, validation, test },
        examples: ds
            .roles
            .iter()
            .zip(&ds.status)
            .enumerate()
            .map(|(k, (r, s))| {
                let at = ds.sequence.as_ref().map(|q| q.frames[k]);
                ExampleEntry {
                    role: *r,
                    converged: s.converged,
                    residual: s.residual,
                    iterations: s.iterations,
                    inverted: s.inverted,
                    clip: at.map(|a| a.clip),
                    frame: at.map(|a| a.frame),
                }
            })
            .collect(),
        shapes: ShapesInfo {
            file: SHAPES_FILE.into(),
            layout: "houdini-softbody".into(),
            content: "offsets from the bind position".into(),
            precision: "float32".into(),
            width,
            rows_per_frame,
        },
        bind: BindInfo { file: BIND_FILE.into(), exact: "extras.helperbones".into() },
        provenance: ds.provenance.clone(),
        files,
        sequence: ds.sequence.as_ref().map(|q| SequenceInfo {
            fps: q.fps,
            dt: 1.0 / q.fps,
            clips: q.clip_count(),
        }),
    };
    let p = tmp.join(MANIFEST);
    let json = serde_json::to_vec_pretty(&manifest)
        .map_err(|e| FormatError::field(&p, "json", e.to_string()))?;
    crate::io::atomic::write_atomic(&p, &json)?;
    // Make the directory entries durable before the rename.
    if let Ok(f) = std::fs::File::open(tmp) {
        let _ = f.sync_all();
    }
    Ok(())
}

/// Checks the size and sha256 of each file listed in the manifest; exactly the three data
/// files must be listed.
pub fn verify_files(dir: &Path, m: &Manifest) -> Result<(), FormatError> {
    let mpath = dir.join(MANIFEST);
    for f in [BIND_FILE, POSES_FILE, SHAPES_FILE] {
        if !m.files.contains_key(f) {
            return Err(FormatError::field(&mpath, format!("files.{f}"), "missing"));
        }
    }
    if let Some(extra) =
        m.files.keys().find(|f| ![BIND_FILE, POSES_FILE, SHAPES_FILE].contains(&f.as_str()))
    {
        return Err(FormatError::field(
            &mpath,
            format!("files.{extra}"),
            "not a file of a helperbones dataset",
        ));
    }
    for (name, entry) in &m.files {
        check_file_entry(&dir.join(name), entry)?;
    }
    Ok(())
}

/// The file at `path` has the size and sha256 its `dataset.json` entry records; else an error
/// naming the file and `bytes` or `sha256`.
pub(crate) fn check_file_entry(path: &Path, entry: &FileEntry) -> Result<(), FormatError> {
    let size = std::fs::metadata(path).map_err(|e| FormatError::io(path, e))?.len();
    if size != entry.bytes {
        return Err(FormatError::field(
            path,
            "bytes",
            format!("{size} bytes, dataset.json says {} (truncated or replaced)", entry.bytes),
        ));
    }
    let h = sha256_file(path)?;
    if h != entry.sha256 {
        return Err(FormatError::field(
            path,
            "sha256",
            format!("{h} does not match dataset.json's {} (the file was altered)", entry.sha256),
        ));
    }
    Ok(())
}

/// How far (radians) a pose value may lie outside its DOF's limits: the limits are stored in
/// degrees in `dataset.json` and in `bind.glb`, so a value the generator drew at a limit may
/// differ from the limit read back by a rounding; 1e-6 rad (0.00006 degrees) is far above that
/// and far below any real excursion.
pub const POSE_LIMIT_TOLERANCE: f64 = 1e-6;

/// Every pose value must lie within its DOF's limits (within [`POSE_LIMIT_TOLERANCE`]); the
/// error names the example, the row of `poses.csv` and the DOF.
fn check_pose_limits(
    path: &Path,
    skeleton: &crate::Skeleton,
    names: &[String],
    poses: &[f64],
) -> Result<(), FormatError> {
    let d = skeleton.dof_count();
    if d == 0 {
        return Ok(());
    }
    for (k, pose) in poses.chunks_exact(d).enumerate() {
        for (n, &v) in pose.iter().enumerate() {
            let dof = &skeleton.dofs[n];
            if !(v >= dof.lower - POSE_LIMIT_TOLERANCE && v <= dof.upper + POSE_LIMIT_TOLERANCE) {
                return Err(FormatError::field(
                    path,
                    format!("row {} (example {k}), {}", k + 2, names[n]),
                    format!(
                        "{v} rad ({:.3} degrees) is outside the DOF's limits [{}, {}] degrees",
                        v.to_degrees(),
                        dof.lower.to_degrees(),
                        dof.upper.to_degrees()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Reads and checks a dataset directory (see the module doc).
pub fn read_dataset(dir: &Path) -> Result<Dataset, FormatError> {
    let mpath = dir.join(MANIFEST);
    let m = read_manifest(&mpath)?;
    verify_files(dir, &m)?;
    let count_err = |field: &str, says: usize, file: &str, has: usize| {
        FormatError::field(
            &mpath,
            format!("counts.{field}"),
            format!("{says}, but {file} has {has}"),
        )
    };
    let bind_path = dir.join(BIND_FILE);
    let s = read_skinned(&bind_path)?;
    if !s.exact {
        return Err(FormatError::field(
            &bind_path,
            "extras.helperbones",
            "missing: not a helperbones bind.glb",
        ));
    }
    let (bind, skeleton) = (s.mesh, s.skeleton);
    if bind.vertex_count() != m.counts.vertices {
        return Err(count_err("vertices", m.counts.vertices, BIND_FILE, bind.vertex_count()));
    }
    if bind.triangle_count() != m.counts.triangles {
        return Err(count_err("triangles", m.counts.triangles, BIND_FILE, bind.triangle_count()));
    }
    if skeleton.joint_count() != m.counts.joints {
        return Err(count_err("joints", m.counts.joints, BIND_FILE, skeleton.joint_count()));
    }
    if skeleton.dof_count() != m.counts.dofs {
        return Err(count_err("dofs", m.counts.dofs, BIND_FILE, skeleton.dof_count()));
    }
    let names = skeleton.dof_names();
    for (d, e) in m.dofs.iter().enumerate() {
        let dof = &skeleton.dofs[d];
        if e.name != names[d]
            || e.lower_degrees != dof.lower.to_degrees()
            || e.upper_degrees != dof.upper.to_degrees()
        {
            return Err(FormatError::field(
                &mpath,
                format!("dofs[{d}]"),
                format!(
                    "{} [{}, {}] degrees disagrees with bind.glb's {} [{}, {}]",
                    e.name,
                    e.lower_degrees,
                    e.upper_degrees,
                    names[d],
                    dof.lower.to_degrees(),
                    dof.upper.to_degrees()
                ),
            ));
        }
    }
    let k = m.counts.examples;
    let poses = read_poses_csv(&dir.join(POSES_FILE), &names, k)?;
    check_pose_limits(&dir.join(POSES_FILE), &skeleton, &names, &poses)?;
    let shapes_path = dir.join(SHAPES_FILE);
    let (vi, vk, offsets) = read_vat_expecting(&shapes_path, m.counts.vertices, k)?;
    if vi != m.counts.vertices {
        return Err(count_err("vertices", m.counts.vertices, SHAPES_FILE, vi));
    }
    if vk != k {
        return Err(count_err("examples", k, SHAPES_FILE, vk));
    }
    let ds = Dataset {
        bind,
        skeleton,
        poses,
        offsets,
        roles: m.examples.iter().map(|e| e.role).collect(),
        status: m
            .examples
            .iter()
            .map(|e| ExampleStatus {
                converged: e.converged,
                residual: e.residual,
                iterations: e.iterations,
                inverted: e.inverted,
            })
            .collect(),
        sequence: m.clip_sequence(),
        provenance: m.provenance,
    };
    ds.validate().map_err(|e| FormatError::model(dir, e))?;
    Ok(ds)
}
