//! `helperbones dataset --bind CHAR.glb --poses poses.csv --shapes CACHE --out DIR`: a dataset
//! folder from the user's own examples (see [`helperbones::assemble`] for the rules): the bind
//! mesh and skeleton of a skinned glTF, the poses as `poses.csv` (DOF names `joint.rotateX`,
//! radians), the shapes as a point cache (`.pc2`, `.mdd`) or an NPY array `(K, I, 3)`.
use helperbones::assemble::{assemble, AssembleConfig, Shapes, Up};
use std::path::PathBuf;

/// Arguments of `helperbones dataset`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The skinned glTF/GLB: bind mesh (its vertex order is the cache's) and skeleton.
    #[arg(long)]
    pub bind: PathBuf,
    /// `poses.csv`: a header of DOF names (`joint.rotateX|Y|Z`), one row per example (radians).
    #[arg(long)]
    pub poses: PathBuf,
    /// The shapes, one frame per row of the poses: `.pc2`, `.mdd` or `.npy` (float32/64,
    /// shape (K, I, 3)).
    #[arg(long)]
    pub shapes: PathBuf,
    /// The cache's up axis: `y` (as glTF; positions as stored) or `z` (Blender's MDD export:
    /// world space, Z up, turned to Y up). Default: y.
    #[arg(long, value_enum, default_value_t = Up::Y)]
    pub up: Up,
    /// Fraction of the examples made validation examples. Default: 0.1.
    #[arg(long, default_value_t = 0.1)]
    pub validation_fraction: f64,
    /// Fraction of the examples made test examples. Default: 0.1.
    #[arg(long, default_value_t = 0.1)]
    pub test_fraction: f64,
    /// Seed of the train/validation/test split. Default: 1.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The dataset folder to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an earlier dataset there even if its files were edited since.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // Refused before anything is read: bad fractions, a folder holding files helperbones did
    // not write.
    for (flag, f) in [
        ("--validation-fraction", args.validation_fraction),
        ("--test-fraction", args.test_fraction),
    ] {
        if !(0.0..1.0).contains(&f) {
            anyhow::bail!("{flag} {f}: must be at least 0 and below 1");
        }
    }
    if !(args.validation_fraction + args.test_fraction < 1.0) {
        anyhow::bail!(
            "--validation-fraction {} + --test-fraction {}: no training examples would be left",
            args.validation_fraction,
            args.test_fraction
        );
    }
    rig::io::staged::check_output_dir(&args.out)?;
    let bind = rig::io::gltf::skinned::read_skinned(&args.bind)?;
    let text = rig::io::input::read_input_text(&args.poses)?;
    let (names, poses, _) = rig::io::poses_csv::parse_poses_csv(&args.poses, &text)?;
    let ext = args.shapes.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    let (frames, points, positions) = if ext.as_deref() == Some("npy") {
        let (shape, data) = rig::io::npy::read_npy_f32(&args.shapes)?;
        match shape[..] {
            [k, i, 3] => (k, i, data),
            _ => anyhow::bail!(
                "{}: shape {shape:?}: expected (frames, vertices, 3)",
                args.shapes.display()
            ),
        }
    } else {
        let c = rig::io::pointcache::read_point_cache(&args.shapes)?;
        (c.frames, c.points, c.positions)
    };
    let cfg = AssembleConfig {
        up: args.up,
        validation_fraction: args.validation_fraction,
        test_fraction: args.test_fraction,
        seed: args.seed,
    };
    let provenance = serde_json::json!({
        "source": "helperbones dataset",
        "bind": args.bind.display().to_string(),
        "bind_sha256": rig::io::atomic::sha256_file(&args.bind)?,
        "poses": args.poses.display().to_string(),
        "poses_sha256": rig::io::atomic::sha256_file(&args.poses)?,
        "shapes": args.shapes.display().to_string(),
        "shapes_sha256": rig::io::atomic::sha256_file(&args.shapes)?,
        "options": cfg,
    });
    let shapes = Shapes { frames, points, positions: &positions };
    // Each error names the input it is about.
    let ds = assemble(&bind, &names, &poses, &shapes, &cfg, provenance).map_err(|e| {
        use helperbones::assemble::AssembleError as E;
        let file = match &e {
            E::Dof { .. } | E::Count { what: "poses", .. } => args.poses.display().to_string(),
            E::Count { .. } | E::NotFinite { .. } => args.shapes.display().to_string(),
            E::Config { .. } => "options".to_string(),
            E::Model(_) => format!("{} + {}", args.bind.display(), args.poses.display()),
        };
        anyhow::anyhow!("{file}: {e}")
    })?;
    rig::io::dataset_dir::write_dataset_with(&args.out, &ds, args.force)?;
    let (train, val, test) = ds.role_counts();
    println!(
        "{}: {} examples ({train} train, {val} validation, {test} test), {} vertices, {} DOFs ({})",
        args.out.display(),
        ds.example_count(),
        ds.vertex_count(),
        ds.dof_count(),
        names.join(", ")
    );
    Ok(())
}
