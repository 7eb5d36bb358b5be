//! The dataset on disk: a directory of `dataset.json` (the manifest, see [`super::manifest`]),
//! `bind.glb` (bind mesh + skeleton, exact f64 copies in `extras.helperbones`, see
//! [`super::gltf`]), `poses.csv` (radians, bit-exact, see [`super::poses_csv`]) and
//! `shapes.exr` (float32 offsets `v_ik - u_i` in the Houdini VAT soft-body layout, see
//! [`super::vat`]).
//!
//! [`write_dataset`] builds the whole directory under a temporary sibling name
//! (`.NAME.tmp-PID`) and renames it into place only when complete; an existing dataset at
//! `dir` is replaced only then (a non-empty directory that is not a dataset is refused).
//! [`read_dataset`] checks every file's size and sha256 against the manifest, every count,
//! shape and value, and that the files agree with each other; the error names the file and
//! the field.
use crate::dataset::{Dataset, ExampleStatus};
use crate::error::FormatError;
use crate::io::atomic::sha256_file;
use crate::io::gltf::{read_skinned, write_bind_glb};
use crate::io::manifest::*;
use crate::io::poses_csv::{read_poses_csv, write_poses_csv};
use crate::io::vat::{layout, read_vat, write_vat, VatAttr};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn sibling(dir: &Path, tag: &str) -> Result<PathBuf, FormatError> {
    let name = dir
        .file_name()
        .ok_or_else(|| FormatError::field(dir, "path", "a dataset directory needs a name"))?
        .to_string_lossy()
        .into_owned();
    Ok(dir.with_file_name(format!(".{name}.{tag}-{}", std::process::id())))
}

/// Writes `ds` as a dataset directory at `dir` (see the module doc).
pub fn write_dataset(dir: &Path, ds: &Dataset) -> Result<(), FormatError> {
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
    if dir.exists() {
        if !dir.is_dir() {
            return Err(FormatError::field(dir, "path", "exists and is not a directory"));
        }
        let is_dataset = dir.join(MANIFEST).is_file();
        let empty = std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))?.next().is_none();
        if !is_dataset && !empty {
            return Err(FormatError::field(
                dir,
                "path",
                "exists, is not empty and holds no dataset.json: refusing to replace it",
            ));
        }
    }
    let tmp = sibling(dir, "tmp")?;
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| FormatError::io(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| FormatError::io(&tmp, e))?;
    let result = write_into(&tmp, ds).and_then(|()| swap_in(&tmp, dir));
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

fn write_into(tmp: &Path, ds: &Dataset) -> Result<(), FormatError> {
    let (k, i, d) = (ds.example_count(), ds.vertex_count(), ds.dof_count());
    write_bind_glb(&tmp.join(BIND_FILE), &ds.bind, &ds.skeleton, None)?;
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
        version: DATASET_VERSION,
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
            .map(|(r, s)| ExampleEntry {
                role: *r,
                converged: s.converged,
                residual: s.residual,
                iterations: s.iterations,
                inverted: s.inverted,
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

fn swap_in(tmp: &Path, dir: &Path) -> Result<(), FormatError> {
    if dir.exists() {
        let old = sibling(dir, "old")?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| FormatError::io(&old, e))?;
        }
        std::fs::rename(dir, &old).map_err(|e| FormatError::io(dir, e))?;
        if let Err(e) = std::fs::rename(tmp, dir) {
            let _ = std::fs::rename(&old, dir);
            return Err(FormatError::io(dir, e));
        }
        std::fs::remove_dir_all(&old).map_err(|e| FormatError::io(&old, e))?;
    } else {
        std::fs::rename(tmp, dir).map_err(|e| FormatError::io(dir, e))?;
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
            "not a file of a version 1 dataset",
        ));
    }
    for (name, entry) in &m.files {
        let p = dir.join(name);
        let size = std::fs::metadata(&p).map_err(|e| FormatError::io(&p, e))?.len();
        if size != entry.bytes {
            return Err(FormatError::field(
                &p,
                "bytes",
                format!("{size} bytes, dataset.json says {} (truncated or replaced)", entry.bytes),
            ));
        }
        let h = sha256_file(&p)?;
        if h != entry.sha256 {
            return Err(FormatError::field(
                &p,
                "sha256",
                format!(
                    "{h} does not match dataset.json's {} (the file was altered)",
                    entry.sha256
                ),
            ));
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
    let shapes_path = dir.join(SHAPES_FILE);
    let (vi, vk, offsets) = read_vat(&shapes_path)?;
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
        provenance: m.provenance,
    };
    ds.validate().map_err(|e| FormatError::model(dir, e))?;
    Ok(ds)
}
