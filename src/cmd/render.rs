//! `helperbones render DATASET --out FILE.png`: a picture of what helper bones are for. The bind
//! pose and a few poses along one DOF (default `knee.rotateX`, the other DOFs as near their bind
//! value as the dataset has), side by side, seen from the side (+X, orthographic, one scale for
//! every panel). Each panel is the example's FEM shape coloured by its signed distance from the
//! plain-LBS shape along the LBS normal (red outward: the muscle bulge; blue inward), with the
//! LBS silhouette drawn as a black outline. The LBS weights are fitted to the dataset's training
//! examples over the primary joints alone, as `helperbones eval`'s baseline (no helpers).
use anyhow::{bail, Context};
use nalgebra::Vector3;
use rig::render::{render, Camera, Image, Projection, RenderConfig};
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
}

const BACKGROUND: [u8; 3] = [255, 255, 255];

/// The example nearest to each target value of DOF `d` (shape of `targets`: `(N,)`), the other
/// DOFs weighted by their range: argmin_k 4 ((v_kd - t) / r_d)^2 + sum_{e != d} (v_ke / r_e)^2,
/// each example picked once (fewer picks than targets when the dataset has fewer examples).
pub fn pick_examples(
    poses: &[f64],
    ranges: &[f64],
    d: usize,
    targets: &[f64],
) -> Option<Vec<usize>> {
    let n = ranges.len();
    if n == 0 || poses.is_empty() {
        return None;
    }
    let cost = |k: usize, t: f64| -> f64 {
        let p = &poses[k * n..(k + 1) * n];
        (0..n)
            .map(|e| {
                let r = ranges[e].max(1e-12);
                if e == d {
                    4.0 * ((p[e] - t) / r).powi(2)
                } else {
                    (p[e] / r).powi(2)
                }
            })
            .sum()
    };
    let count = poses.len() / n;
    let mut picked: Vec<usize> = Vec::with_capacity(targets.len());
    for &t in targets {
        let best = (0..count)
            .filter(|k| !picked.contains(k))
            .min_by(|&a, &b| cost(a, t).total_cmp(&cost(b, t)));
        picked.extend(best);
    }
    Some(picked)
}

/// Diverging colour map: `s` in [-1, 1], blue (-1) through light grey (0) to red (+1).
pub fn diverging(s: f64) -> [u8; 3] {
    let s = if s.is_finite() { s.clamp(-1.0, 1.0) } else { 0.0 };
    let grey = [225.0, 225.0, 225.0];
    let end = if s >= 0.0 { [200.0, 20.0, 30.0] } else { [30.0, 70.0, 200.0] };
    let a = s.abs();
    let mut c = [0u8; 3];
    for i in 0..3 {
        c[i] = (grey[i] + (end[i] - grey[i]) * a).round() as u8;
    }
    c
}

/// Area-weighted vertex normals (unit; zero for unused vertices), shape `(I,)`.
fn vertex_normals(positions: &[Vector3<f64>], triangles: &[[u32; 3]]) -> Vec<Vector3<f64>> {
    let mut n = vec![Vector3::zeros(); positions.len()];
    for t in triangles {
        let [a, b, c] = t.map(|v| v as usize);
        let f = (positions[b] - positions[a]).cross(&(positions[c] - positions[a]));
        for v in [a, b, c] {
            n[v] += f;
        }
    }
    n.iter().map(|v| v.try_normalize(1e-30).unwrap_or_else(Vector3::zeros)).collect()
}

/// Black where `mask` (the mesh rendered black on white) has a pixel of the mesh next to one of
/// the background.
fn draw_outline(image: &mut Image, mask: &Image) {
    let inside = |x: u32, y: u32| mask.pixel(x, y) != BACKGROUND;
    for y in 0..mask.height {
        for x in 0..mask.width {
            if !inside(x, y) {
                continue;
            }
            let edge = x == 0
                || y == 0
                || x + 1 == mask.width
                || y + 1 == mask.height
                || !inside(x - 1, y)
                || !inside(x + 1, y)
                || !inside(x, y - 1)
                || !inside(x, y + 1);
            if edge {
                image.set(x, y, [0, 0, 0]);
            }
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(1..=32).contains(&args.count) {
        bail!("--count {}: must be 1 to 32", args.count);
    }
    if !(64..=4096).contains(&args.height) {
        bail!("--height {}: must be 64 to 4096", args.height);
    }
    if args.examples.len() > 32 {
        bail!("--examples: {} given, at most 32", args.examples.len());
    }
    let ds = rig::io::dataset_dir::read_dataset(&args.dataset)?;
    let names = ds.skeleton.dof_names();
    let Some(d) = names.iter().position(|n| *n == args.dof) else {
        bail!(
            "--dof {}: no such DOF in {} (DOFs: {})",
            args.dof,
            args.dataset.display(),
            names.join(", ")
        );
    };
    let n = ds.dof_count();
    let dof = &ds.skeleton.dofs[d];
    let picks = if args.examples.is_empty() {
        if args.count == 0 {
            bail!("--count must be at least 1");
        }
        let far = if dof.upper.abs() >= dof.lower.abs() { dof.upper } else { dof.lower };
        let targets: Vec<f64> =
            (1..=args.count).map(|m| far * m as f64 / args.count as f64).collect();
        let ranges: Vec<f64> = ds.skeleton.dofs.iter().map(|x| x.upper - x.lower).collect();
        pick_examples(&ds.poses, &ranges, d, &targets)
            .with_context(|| format!("{}: no examples", args.dataset.display()))?
    } else {
        if let Some(&k) = args.examples.iter().find(|&&k| k >= ds.example_count()) {
            bail!(
                "--examples: example {k} is out of range ({} has {} examples)",
                args.dataset.display(),
                ds.example_count()
            );
        }
        args.examples.clone()
    };

    // Plain LBS on the primaries, weights fitted to the training examples.
    let start = rig::Rig {
        skeleton: ds.skeleton.clone(),
        bind: ds.bind.clone(),
        helpers: Vec::new(),
        weights: rig::model::SparseWeights {
            influences: 1,
            bones: vec![0; ds.vertex_count()],
            weights: vec![1.0; ds.vertex_count()],
        },
        controllers: Vec::new(),
    };
    let lbs = fitter::eval::lbs_baseline(&start, &ds, &fitter::WeightConfig::default())
        .with_context(|| format!("{}: fitting plain LBS weights", args.dataset.display()))?;
    let mut ws = rig::runtime::RigWorkspace::new(&lbs);

    // Panels: (label, FEM positions, LBS positions).
    let iv = ds.vertex_count();
    let mut panels =
        vec![("bind pose".to_string(), ds.bind.positions.clone(), ds.bind.positions.clone())];
    let mut lines = Vec::new();
    for &k in &picks {
        let mut fem = vec![Vector3::zeros(); iv];
        ds.positions_into(k, &mut fem);
        let mut plain = vec![Vector3::zeros(); iv];
        lbs.deform(ds.pose(k), &mut ws, &mut plain)?;
        let pose = ds.pose(k);
        let others = (0..n).filter(|&e| e != d).map(|e| pose[e].abs()).fold(0.0, f64::max);
        let label = format!("{} {:.0}°", args.dof, pose[d].to_degrees());
        lines.push(format!(
            "example {k} ({}): {} = {:.1} deg, other DOFs within {:.1} deg",
            ds.roles[k].as_str(),
            args.dof,
            pose[d].to_degrees(),
            others.to_degrees()
        ));
        panels.push((label, fem, plain));
    }

    // Signed distance from LBS along the LBS normal, per panel.
    let signed: Vec<Vec<f64>> = panels
        .iter()
        .map(|(_, fem, plain)| {
            let nl = vertex_normals(plain, &ds.bind.triangles);
            fem.iter().zip(plain).zip(&nl).map(|((f, p), nv)| (f - p).dot(nv)).collect()
        })
        .collect();
    let largest = signed.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    let scale = match args.scale_mm {
        Some(s) if s > 0.0 && s.is_finite() => s / 1000.0,
        Some(s) => bail!("--scale-mm {s}: must be a positive number"),
        // The 98th percentile of |distance| over the posed panels, rounded up to a millimetre:
        // a few vertices in the knee crease would otherwise wash out the bulge.
        None => {
            let mut a: Vec<f64> = signed[1..].iter().flatten().map(|v| v.abs()).collect();
            a.sort_by(f64::total_cmp);
            let q = a.get((a.len() as f64 * 0.98) as usize).or(a.last()).copied().unwrap_or(0.0);
            (q * 1000.0).ceil().max(1.0) / 1000.0
        }
    };

    // Orthographic side cameras (+X, Y up), one scale and height for every panel, each panel
    // as wide as its shapes.
    let bounds = |(_, f, p): &(String, Vec<Vector3<f64>>, Vec<Vector3<f64>>)| {
        rig::mesh::bounds_of(f.iter().chain(p.iter()).copied())
    };
    let boxes: Vec<_> = panels.iter().map(bounds).collect();
    let lo_y = boxes.iter().map(|b| b.0.y).fold(f64::INFINITY, f64::min);
    let hi_y = boxes.iter().map(|b| b.1.y).fold(f64::NEG_INFINITY, f64::max);
    let half = 0.54 * (hi_y - lo_y).max(1e-9);
    let height = args.height.max(64);
    let px = height as f64 / (2.0 * half);
    let mut images = Vec::new();
    let mut widths = Vec::new();
    for (((_, fem, plain), s), (lo, hi)) in panels.iter().zip(&signed).zip(&boxes) {
        let centre = Vector3::new(0.5 * (lo.x + hi.x), 0.5 * (lo_y + hi_y), 0.5 * (lo.z + hi.z));
        let camera = Camera {
            eye: centre + Vector3::x() * 10.0 * half,
            target: centre,
            up: Vector3::y(),
            projection: Projection::Orthographic { half_height: half },
        };
        let width = (((hi.z - lo.z) * px) + 0.12 * height as f64).ceil() as u32;
        let width = width.clamp(height / 3, 2 * height);
        let cfg = RenderConfig { width, height, background: BACKGROUND, ..Default::default() };
        let flat = RenderConfig { shading: rig::render::Shading::Flat, ..cfg.clone() };
        let colours: Vec<[u8; 3]> = s.iter().map(|v| diverging(v / scale)).collect();
        let mut im = render(fem, &ds.bind.triangles, &colours, &camera, &cfg)?;
        let mask = render(plain, &ds.bind.triangles, &vec![[0, 0, 0]; iv], &camera, &flat)?;
        draw_outline(&mut im, &mask);
        images.push(im);
        widths.push(width);
    }
    let strip = Image::hconcat(&images, BACKGROUND);
    let labels: Vec<&str> = panels.iter().map(|p| p.0.as_str()).collect();
    let picture = annotate(&strip, &widths, &labels, scale * 1000.0)?;
    rig::io::png::write_rgb8(&args.out, picture.width, picture.height, &picture.rgb)?;
    println!(
        "{}: bind pose + {} poses of {} (side view); colour = signed distance of the FEM shape \
         from plain LBS along the normal, +-{:.1} mm (largest {:.1} mm); black = LBS silhouette",
        args.out.display(),
        picks.len(),
        args.dataset.display(),
        scale * 1000.0,
        largest * 1000.0
    );
    for l in lines {
        println!("  {l}");
    }
    Ok(())
}

/// The strip with a label above each panel and a colour bar with its scale below.
fn annotate(
    strip: &Image,
    widths: &[u32],
    labels: &[&str],
    scale_mm: f64,
) -> anyhow::Result<Image> {
    use plotters::prelude::*;
    helperbones::pipeline::study::register_bundled_font()?;
    let (top, bottom) = (30u32, 56u32);
    let (w, h) = (strip.width, strip.height + top + bottom);
    let mut out = Image::filled(w, h, BACKGROUND);
    for y in 0..strip.height {
        for x in 0..strip.width {
            out.set(x, y + top, strip.pixel(x, y));
        }
    }
    // The colour bar: centred, half the width.
    let (bx0, bx1) = (w / 4, w - w / 4);
    let (by0, by1) = (strip.height + top + 8, strip.height + top + 22);
    for x in bx0..bx1 {
        let s = 2.0 * (x - bx0) as f64 / (bx1 - bx0 - 1).max(1) as f64 - 1.0;
        for y in by0..by1 {
            out.set(x, y, diverging(s));
        }
    }
    {
        let root = BitMapBackend::with_buffer(&mut out.rgb, (w, h)).into_drawing_area();
        let style = ("sans-serif", 17).into_font().color(&BLACK);
        let small = ("sans-serif", 14).into_font().color(&BLACK);
        let centre = |s: &str, cx: i32, y: i32, st: &TextStyle| -> anyhow::Result<()> {
            let (tw, _) = root.estimate_text_size(s, st).map_err(|e| anyhow::anyhow!("{e}"))?;
            root.draw_text(s, st, (cx - tw as i32 / 2, y)).map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(())
        };
        let mut x0 = 0;
        for (l, w) in labels.iter().zip(widths) {
            centre(l, (x0 + w / 2) as i32, 7, &style)?;
            x0 += w;
        }
        let ty = by1 as i32 + 5;
        centre(&format!("-{scale_mm:.0} mm (inward)"), bx0 as i32, ty, &small)?;
        centre("0", ((bx0 + bx1) / 2) as i32, ty, &small)?;
        centre(&format!("+{scale_mm:.0} mm (outward)"), bx1 as i32, ty, &small)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_the_nearest_pose_with_the_other_dofs_near_zero() {
        // Two DOFs with range 2: example 1 has the right value of DOF 0 but DOF 1 far off,
        // example 2 is a little short on DOF 0 with DOF 1 at 0.
        let poses = [0.0, 0.0, 1.0, 0.9, 0.9, 0.0, 0.5, 0.0];
        let p = pick_examples(&poses, &[2.0, 2.0], 0, &[1.0, 0.5]).unwrap();
        assert_eq!(p, vec![2, 3]);
        // Each example once: the second-nearest for a repeated target.
        assert_eq!(pick_examples(&poses, &[2.0, 2.0], 0, &[1.0, 1.0]).unwrap(), vec![2, 1]);
        assert!(pick_examples(&[], &[2.0], 0, &[1.0]).is_none());
    }

    #[test]
    fn diverging_map_ends_and_middle() {
        assert_eq!(diverging(0.0), [225, 225, 225]);
        assert_eq!(diverging(1.0), [200, 20, 30]);
        assert_eq!(diverging(-5.0), [30, 70, 200]);
        assert_eq!(diverging(f64::NAN), [225, 225, 225]);
    }
}
