//! `helperbones export RIG --gltf out.glb --maya out.mel [--sidecar out.json] [--clip-frames N]`:
//! the rig as glTF 2.0 (helper joints, weights, a baked range-of-motion clip, the controllers in
//! `extras`), as a Maya MEL script (helper joints and one expression per helper channel) and as a
//! controller JSON sidecar (schema `helperbones.controllers` v1).
use anyhow::Context;
use rig::io::controller_json;
use rig::io::gltf_export::{self, GltfExportConfig};
use rig::io::maya::{self, MayaConfig};
use std::path::{Path, PathBuf};

/// Arguments of `helperbones export`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The rig: a rig.json file or a directory that contains one.
    pub rig: PathBuf,
    /// Write the glTF 2.0 binary (GLB) here.
    #[arg(long)]
    pub gltf: Option<PathBuf>,
    /// Write the Maya MEL script here.
    #[arg(long)]
    pub maya: Option<PathBuf>,
    /// Write the controller JSON sidecar here.
    #[arg(long)]
    pub sidecar: Option<PathBuf>,
    /// Frames of the baked range-of-motion clip in the GLB (0: no clip).
    #[arg(long, default_value_t = GltfExportConfig::default().clip_frames)]
    pub clip_frames: usize,
    /// Frames per second of the clip.
    #[arg(long, default_value_t = GltfExportConfig::default().fps)]
    pub fps: f64,
}

/// `RIG` as given, or `RIG/rig.json` when it is a directory.
pub fn rig_path(rig: &Path) -> PathBuf {
    if rig.is_dir() {
        rig.join("rig.json")
    } else {
        rig.to_path_buf()
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.gltf.is_none() && args.maya.is_none() && args.sidecar.is_none() {
        anyhow::bail!("nothing to export: give --gltf, --maya and/or --sidecar");
    }
    let path = rig_path(&args.rig);
    let rig = rig::io::rig_file::read_rig(&path)?;
    if let Some(out) = &args.gltf {
        let config = GltfExportConfig { clip_frames: args.clip_frames, fps: args.fps };
        gltf_export::write_glb(out, &rig, &config)?;
        let back = gltf_export::read_exported_glb(out).context("reading the exported GLB back")?;
        println!(
            "{}: {} joints + {} helpers, {} vertices, clip {} frames at {} fps",
            out.display(),
            back.primary_count,
            back.bone_names.len() - back.primary_count,
            back.vertex_count,
            back.clip_times.len(),
            args.fps
        );
    }
    if let Some(out) = &args.maya {
        maya::write_mel(out, &rig, &MayaConfig::default())?;
        println!(
            "{}: {} helper joints, {} expressions (cm, degrees; 1 m = 100 cm)",
            out.display(),
            rig.helpers.len(),
            6 * rig.helpers.len()
        );
    }
    if let Some(out) = &args.sidecar {
        controller_json::write_sidecar(out, &rig)?;
        let nnz: usize = rig.controllers.iter().map(|c| c.nonzeros().iter().sum::<usize>()).sum();
        println!(
            "{}: schema {} v{}, {} helpers, {nnz} non-zero coefficients",
            out.display(),
            controller_json::SCHEMA_NAME,
            controller_json::SCHEMA_VERSION,
            rig.helpers.len()
        );
    }
    Ok(())
}
