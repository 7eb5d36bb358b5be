//! `helperbones export RIG --gltf out.glb --maya out.mel [--blender out.py] [--sidecar out.json]
//! [--clip-frames N]`: the rig as glTF 2.0 (helper joints, weights, a baked range-of-motion clip,
//! the controllers in `extras`), as a Maya MEL script (mesh, joints, skinCluster with the fitted
//! weights, one exact expression per helper: [`rig::io::maya`]), as a Blender Python script (the
//! rig with a driver on every helper channel: [`rig::io::blender`]) and as a controller JSON
//! sidecar (schema `helperbones.controllers` v1). `--dress-from INPUT.glb` dresses the GLB from
//! the mesh the rig was fitted on ([`rig::dress`]): its vertices, triangles, UVs, normals and
//! tangents. `--bake-clip DATASET[:CLIP]` or `--bake-clip POSES.csv` adds a baked motion to the
//! GLB ([`rig::io::gltf::export::BakedMotion`]): a held-out clip of a dataset of motion clips (the
//! first test clip unless CLIP is given) or the frames of a poses CSV, with the helpers' keys
//! from `Rig::step` when the rig has dynamic controllers (the jiggle, playable without the
//! runtime). The Maya and Blender scripts carry only the static controllers: for a rig with
//! dynamic ones the export says so on stderr ([`rig::io::maya::dynamics_warning`]).
use anyhow::Context;
use rig::io::blender::{self, BlenderConfig};
use rig::io::controller_json;
use rig::io::gltf::export::{self as gltf_export, GltfExportConfig};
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
    /// Dress the GLB from the user's glTF the rig was fitted on (the file given to `generate
    /// --mesh`; only read): the GLB's mesh is then that file's vertex list and triangles, with
    /// its TEXCOORD_0, NORMAL and TANGENT where it has them; the copies of a vertex along a UV
    /// seam (one position, several vertices) each get the position and weights of the one
    /// welded vertex the rig has there. Refused, naming the vertex, when the file's vertices
    /// are not the rig's. Default: none (the rig's welded mesh, computed normals, no UVs).
    #[arg(long, value_name = "INPUT.glb", requires = "gltf")]
    pub dress_from: Option<PathBuf>,
    /// Write the Maya MEL script here: run once in an empty scene, it builds the mesh, the
    /// joints, the skinCluster and the helper expressions.
    #[arg(long)]
    pub maya: Option<PathBuf>,
    /// Write the Blender Python script here: run in Blender (`blender --python FILE` or the Text
    /// Editor) it builds the armature and the skinned mesh, with a driver on every helper
    /// channel (simple expressions). Self-contained: it does not read the GLB.
    #[arg(long)]
    pub blender: Option<PathBuf>,
    /// Write the controller JSON sidecar here.
    #[arg(long)]
    pub sidecar: Option<PathBuf>,
    /// Frames of the baked range-of-motion clip in the GLB (0: no clip; at most 100,000).
    #[arg(long, default_value_t = GltfExportConfig::default().clip_frames)]
    pub clip_frames: usize,
    /// Frames per second of the clip.
    #[arg(long, default_value_t = GltfExportConfig::default().fps)]
    pub fps: f64,
    /// Bake a motion into the GLB as one more animation: `DATASET` (a dataset folder of motion
    /// clips: its first test clip), `DATASET:CLIP` (clip number CLIP) or `POSES.csv` (header =
    /// DOF names, one row per frame, radians). For a rig with dynamic controllers the helpers'
    /// keys are `Rig::step`'s (the jiggle) and the frames are at the models' rate (a dataset's
    /// fps must be it); a CSV's frames are taken at that rate (a static rig: at --fps).
    #[arg(long, value_name = "DATASET[:CLIP]|POSES.csv", requires = "gltf")]
    pub bake_clip: Option<String>,
    /// Write a PNG preview here: the bind pose and the clip's most bent frame side by side,
    /// coloured by the helpers' share of each vertex's weight (dark blue 0, red the largest).
    #[arg(long)]
    pub preview: Option<PathBuf>,
}

/// The most frames `--clip-frames` takes.
pub const MAX_CLIP_FRAMES: usize = 100_000;

/// `RIG` as given, or `RIG/rig.json` when it is a directory.
pub fn rig_path(rig: &Path) -> PathBuf {
    if rig.is_dir() {
        rig.join("rig.json")
    } else {
        rig.to_path_buf()
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.gltf.is_none()
        && args.maya.is_none()
        && args.blender.is_none()
        && args.sidecar.is_none()
        && args.preview.is_none()
    {
        anyhow::bail!(
            "nothing to export: give --gltf, --maya, --blender, --sidecar and/or --preview"
        );
    }
    if args.clip_frames > MAX_CLIP_FRAMES {
        anyhow::bail!("--clip-frames {}: must be 0 to {MAX_CLIP_FRAMES}", args.clip_frames);
    }
    if !(args.fps > 0.0 && args.fps <= 1000.0) {
        anyhow::bail!("--fps {}: must be above 0 and at most 1000", args.fps);
    }
    let path = rig_path(&args.rig);
    let rig = rig::io::rig_file::read_rig(&path)?;
    // Every output is built (and the GLB read back) before any file is written, so that a bad
    // rig leaves nothing behind; then each file is written atomically, and if one write fails
    // the files this run created are removed.
    let mut files: Vec<(PathBuf, Output)> = Vec::new();
    let mut said: Vec<String> = Vec::new();
    let mut warnings: Vec<String> = Vec::new();
    if let Some(out) = &args.gltf {
        let dress = match &args.dress_from {
            None => None,
            Some(p) => {
                let (sm, attributes) = rig::io::gltf::read_skinned_dressing(p)?;
                let d = rig::dress::Dressing::new(p, sm.mesh, attributes)
                    .map_err(|e| rig::FormatError::field(p, "mesh", e.to_string()))?;
                Some(std::sync::Arc::new(d))
            }
        };
        let dressed = dress.as_ref().map(|d| {
            let a = &d.attributes;
            let carried: Vec<&str> = [
                ("TEXCOORD_0", a.texcoords.is_some()),
                ("NORMAL", a.normals.is_some()),
                ("TANGENT", a.tangents.is_some()),
            ]
            .iter()
            .filter(|x| x.1)
            .map(|x| x.0)
            .collect();
            format!(
                " (dressed from {}: its {} vertices on the rig's {} welded ones{})",
                d.source.display(),
                d.mesh.vertex_count(),
                rig.bind.vertex_count(),
                if carried.is_empty() {
                    String::new()
                } else {
                    format!(", with its {}", carried.join(", "))
                }
            )
        });
        let config = GltfExportConfig { clip_frames: args.clip_frames, fps: args.fps, dress };
        let bake = match &args.bake_clip {
            None => None,
            Some(spec) => Some(rig::io::clip_poses::baked_motion(&rig, spec, args.fps)?),
        };
        let bytes = gltf_export::export_glb_with(&rig, &config, bake.as_ref(), out)?;
        let back = gltf_export::parse_exported_glb(out, &bytes)
            .context("reading the exported GLB back")?;
        let baked = back.baked.as_ref().map_or(String::new(), |c| {
            format!(
                "; baked clip {:?} ({}): {} frames at {} fps, helpers {}",
                c.name,
                c.source,
                c.times.len(),
                bake.as_ref().map_or(0.0, |m| m.fps),
                if c.dynamic { "from Rig::step (static + dynamic controllers)" } else { "static" }
            )
        });
        said.push(format!(
            "{}: {} joints + {} helpers, {} vertices{}, clip {} frames at {} fps{baked}",
            out.display(),
            back.primary_count,
            back.bone_names.len() - back.primary_count,
            back.vertex_count,
            dressed.unwrap_or_default(),
            back.clip_times.len(),
            args.fps
        ));
        files.push((out.clone(), Output::Bytes(bytes)));
    }
    if let Some(out) = &args.maya {
        let text = maya::mel_script(&rig, &MayaConfig::default()).map_err(|e| match e {
            maya::MayaError::Model(m) => rig::FormatError::model(out, m),
            other => rig::FormatError::field(out, "rig", other.to_string()),
        })?;
        said.push(format!(
            "{}: mesh of {} vertices, {} joints + {} helper joints, skinCluster ({} weights per \
             vertex at most), {} exact helper expressions; {} bytes (cm, degrees; 1 m = 100 cm)",
            out.display(),
            rig.bind.vertex_count(),
            rig.skeleton.joint_count(),
            rig.helpers.len(),
            rig.weights.influences,
            rig.helpers.len(),
            text.len()
        ));
        files.push((out.clone(), Output::Bytes(text.into_bytes())));
        warnings.extend(maya::dynamics_warning(&rig, &format!("{}", out.display())));
    }
    if let Some(out) = &args.blender {
        let config = BlenderConfig::default();
        let text =
            blender::blender_script(&rig, &config).map_err(|e| blender::script_error(out, e))?;
        said.push(format!(
            "{}: Blender script: {} joints + {} helpers, {} vertices, {} drivers (simple expressions; run: blender --python {})",
            out.display(),
            rig.skeleton.joint_count(),
            rig.helpers.len(),
            rig.bind.vertex_count(),
            blender::driver_count(&rig, &config),
            out.display()
        ));
        files.push((out.clone(), Output::Bytes(text.into_bytes())));
        warnings.extend(maya::dynamics_warning(&rig, &format!("{}", out.display())));
    }
    if let Some(out) = &args.sidecar {
        let doc = controller_json::controller_doc(&rig);
        let text = controller_json::to_json_string(&doc);
        let nnz: usize = rig.controllers.iter().map(|c| c.nonzeros().iter().sum::<usize>()).sum();
        let dynamics = if rig.dynamics.is_empty() {
            String::new()
        } else {
            format!(", {} dynamic controllers", rig.dynamics.len())
        };
        said.push(format!(
            "{}: schema {} v{}, {} helpers, {nnz} non-zero coefficients{dynamics}",
            out.display(),
            controller_json::SCHEMA_NAME,
            doc.version,
            rig.helpers.len()
        ));
        files.push((out.clone(), Output::Bytes(text.into_bytes())));
    }
    if let Some(out) = &args.preview {
        let (frame, img) = preview(&rig, args.clip_frames.max(2))?;
        said.push(format!("{}: bind pose and clip frame {frame} (the most bent)", out.display()));
        files.push((out.clone(), Output::Png(img)));
    }
    // Temporaries a killed earlier export left beside the outputs (once per folder).
    let mut folders: Vec<&Path> =
        files.iter().map(|(p, _)| rig::io::atomic::parent_of(p)).collect();
    folders.sort();
    folders.dedup();
    for f in folders {
        rig::io::atomic::remove_stale_temps(f);
    }
    let mut created: Vec<&Path> = Vec::new();
    for (out, what) in &files {
        let existed = out.exists();
        let written = match what {
            Output::Bytes(b) => rig::io::atomic::write_atomic(out, b),
            Output::Png(img) => rig::io::png::write_rgb8(out, img.width, img.height, &img.rgb),
        };
        if let Err(e) = written {
            for p in created {
                let _ = std::fs::remove_file(p);
            }
            return Err(e.into());
        }
        if !existed {
            created.push(out);
        }
    }
    for line in said {
        println!("{line}");
    }
    for line in warnings {
        eprintln!("warning: {line}");
    }
    Ok(())
}

/// One output file's content.
enum Output {
    Bytes(Vec<u8>),
    Png(rig::render::Image),
}

/// Renders the preview picture; returns the frame shown and the picture.
fn preview(rig: &rig::Rig, frames: usize) -> anyhow::Result<(usize, rig::render::Image)> {
    use rig::render::{render, Camera, RenderConfig};
    let d = rig.skeleton.dof_count();
    let poses = gltf_export::range_of_motion(&rig.skeleton, frames);
    let mut ws = rig::runtime::RigWorkspace::new(rig);
    let mut pos = vec![nalgebra::Vector3::zeros(); rig.bind.vertex_count()];
    let (mut best, mut best_move) = (0, -1.0);
    for f in 0..frames {
        rig.deform(&poses[f * d..(f + 1) * d], &mut ws, &mut pos)?;
        let m =
            pos.iter().zip(&rig.bind.positions).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        if m > best_move {
            (best, best_move) = (f, m);
        }
    }
    rig.deform(&poses[best * d..(best + 1) * d], &mut ws, &mut pos)?;
    let j = rig.skeleton.joint_count() as u32;
    let share: Vec<f64> = (0..rig.bind.vertex_count())
        .map(|i| rig.weights.vertex(i).filter(|s| s.0 >= j).map(|s| s.1).sum())
        .collect();
    let top = share.iter().cloned().fold(0.0, f64::max);
    let colours = rig::render::heat_colours(&share, top);
    // One scale for both pictures (framing both shapes), each centred on its own shape.
    let mut both = rig.bind.positions.clone();
    both.extend_from_slice(&pos);
    let cam = Camera::framing(&both, nalgebra::Vector3::new(0.6, 0.25, 1.0), false);
    let centred = |p: &[nalgebra::Vector3<f64>]| {
        let (lo, hi) = rig::mesh::bounds_of(p.iter().copied());
        let shift = (lo + hi) * 0.5 - cam.target;
        Camera { eye: cam.eye + shift, target: cam.target + shift, ..cam }
    };
    let cfg = RenderConfig::default();
    let a = render(
        &rig.bind.positions,
        &rig.bind.triangles,
        &colours,
        &centred(&rig.bind.positions),
        &cfg,
    )?;
    let b = render(&pos, &rig.bind.triangles, &colours, &centred(&pos), &cfg)?;
    let img = rig::render::Image::hconcat(&[a, b], cfg.background);
    Ok((best, img))
}
