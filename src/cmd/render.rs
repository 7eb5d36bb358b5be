//! `helperbones render DATASET --out FILE.png`: a picture of what helper bones are for. The bind
//! pose and a few poses along one DOF (default `knee.rotateX`, the other DOFs as near their bind
//! value as the dataset has), side by side, seen from the side (+X, orthographic, one scale for
//! every panel; `--from -x`, `z` or `-z` for another side). Each panel is the example's FEM
//! shape coloured by its signed distance from the plain-LBS shape along the LBS normal (red outward: the muscle bulge; blue inward), with the
//! LBS silhouette drawn as a black outline. The LBS weights are fitted to the dataset's training
//! examples over the primary joints alone, as `helperbones eval`'s baseline (no helpers).
use helperbones::bulge::{render_bulge, BulgeOptions, View};
use std::path::PathBuf;

/// Arguments of `helperbones render`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A dataset directory (from `helperbones generate`).
    pub dataset: PathBuf,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// The DOF to sweep (`joint.rotateX` etc.).
    #[arg(long, default_value = "knee.rotateX")]
    pub dof: String,
    /// Poses besides the bind pose (1 to 32): the examples nearest to 1/N, 2/N, ..., 1 of the
    /// way from 0 to the DOF's farther limit, the other DOFs as close to 0 as possible.
    #[arg(long, default_value_t = 4)]
    pub count: usize,
    /// Show these example indices instead (comma-separated), after the bind pose.
    #[arg(long, value_delimiter = ',')]
    pub examples: Vec<usize>,
    /// Panel height in pixels (64 to 4096).
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Colour scale: the signed distance (mm) shown fully red / blue (larger ones saturate).
    /// Default: the 98th percentile of |distance| over the posed panels, rounded up to 1 mm.
    #[arg(long)]
    pub scale_mm: Option<f64>,
    /// The side the camera looks from: `x` (+X, the DragonLeg's side), `-x` (a humanoid's right
    /// side, when it faces +Z), `z` (its front) or `-z`.
    #[arg(long, value_enum, default_value = "x", allow_hyphen_values = true)]
    pub from: View,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let opts = BulgeOptions {
        dof: args.dof.clone(),
        count: args.count,
        examples: args.examples.clone(),
        height: args.height,
        scale_mm: args.scale_mm,
        from: args.from,
    };
    opts.validate()?;
    let ds = rig::io::dataset_dir::read_dataset(&args.dataset)?;
    let b = render_bulge(&ds, &args.dataset.display().to_string(), &opts)?;
    rig::io::atomic::remove_stale_temps(rig::io::atomic::parent_of(&args.out));
    rig::io::png::write_rgb8(&args.out, b.picture.width, b.picture.height, &b.picture.rgb)?;
    println!(
        "{}: bind pose + {} poses of {} ({}); colour = signed distance of the FEM shape \
         from plain LBS along the normal, +-{:.1} mm (largest {:.1} mm); black = LBS silhouette",
        args.out.display(),
        b.picks.len(),
        args.dataset.display(),
        args.from.name(),
        b.scale_mm,
        b.largest_mm
    );
    for l in b.lines {
        println!("  {l}");
    }
    Ok(())
}
