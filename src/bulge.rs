//! The bulge picture of `helperbones render DATASET --out FILE.png`: a picture of what helper bones are for. The bind
//! pose and a few poses along one DOF (default `knee.rotateX`, the other DOFs as near their bind
//! value as the dataset has), side by side, seen from the side (+X, orthographic, one scale for
//! every panel). Each panel is the example's FEM shape coloured by its signed distance from the
//! plain-LBS shape along the LBS normal (red outward: the muscle bulge; blue inward), with the
//! LBS silhouette drawn as a black outline. The LBS weights are fitted to the dataset's training
//! examples over the primary joints alone, as `helperbones eval`'s baseline (no helpers).
use anyhow::{bail, Context};
use nalgebra::Vector3;
use rig::render::{render, Camera, Image, Projection, RenderConfig};

/// What to draw.
#[derive(Clone, Debug)]
pub struct BulgeOptions {
    /// The DOF to sweep (`joint.rotateX` etc.).
    pub dof: String,
    /// Poses besides the bind pose, 1 to [`MAX_PANELS`].
    pub count: usize,
    /// These example indices instead (at most [`MAX_PANELS`]).
    pub examples: Vec<usize>,
    /// Panel height in pixels, 64 to 4096.
    pub height: u32,
    /// The signed distance (mm) shown fully red / blue; `None`: the 98th percentile.
    pub scale_mm: Option<f64>,
    /// The side the camera looks from.
    pub from: View,
}

/// The side an orthographic camera looks from (Y up): `+X` (the DragonLeg's side), `-X` (a
/// humanoid's right side when it faces +Z), `+Z` (its front) or `-Z`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum View {
    #[default]
    #[value(name = "x")]
    PosX,
    #[value(name = "-x")]
    NegX,
    #[value(name = "z")]
    PosZ,
    #[value(name = "-z")]
    NegZ,
}

impl View {
    /// The direction from the target to the eye.
    fn towards_eye(self) -> Vector3<f64> {
        match self {
            View::PosX => Vector3::x(),
            View::NegX => -Vector3::x(),
            View::PosZ => Vector3::z(),
            View::NegZ => -Vector3::z(),
        }
    }

    /// The name the picture's caption gives it.
    pub fn name(self) -> &'static str {
        match self {
            View::PosX => "side view, from +X",
            View::NegX => "side view, from -X",
            View::PosZ => "front view, from +Z",
            View::NegZ => "back view, from -Z",
        }
    }
}

/// The most posed panels.
pub const MAX_PANELS: usize = 32;

impl BulgeOptions {
    /// Checks the sizes (before any dataset is read), naming the flag.
    pub fn validate(&self) -> anyhow::Result<()> {
        if !(1..=MAX_PANELS).contains(&self.count) {
            bail!("--count {}: must be 1 to {MAX_PANELS}", self.count);
        }
        if !(64..=4096).contains(&self.height) {
            bail!("--height {}: must be 64 to 4096", self.height);
        }
        if self.examples.len() > MAX_PANELS {
            bail!("--examples: {} given, at most {MAX_PANELS}", self.examples.len());
        }
        Ok(())
    }
}

/// The picture and what it shows.
#[derive(Debug)]
pub struct Bulge {
    pub picture: Image,
    /// The examples shown after the bind pose.
    pub picks: Vec<usize>,
    /// The colour scale (mm).
    pub scale_mm: f64,
    /// The largest |signed distance| (mm).
    pub largest_mm: f64,
    /// One line per example shown.
    pub lines: Vec<String>,
}

/// Draws the bulge picture of `ds` (`name` names it in errors).
pub fn render_bulge(ds: &rig::Dataset, name: &str, opts: &BulgeOptions) -> anyhow::Result<Bulge> {
    opts.validate()?;
    let names = ds.skeleton.dof_names();
    let Some(d) = names.iter().position(|n| *n == opts.dof) else {
        bail!("--dof {}: no such DOF in {} (DOFs: {})", opts.dof, name, names.join(", "));
    };
    let n = ds.dof_count();
    let dof = &ds.skeleton.dofs[d];
    let picks = if opts.examples.is_empty() {
        if opts.count == 0 {
            bail!("--count must be at least 1");
        }
        let far = if dof.upper.abs() >= dof.lower.abs() { dof.upper } else { dof.lower };
        let targets: Vec<f64> =
            (1..=opts.count).map(|m| far * m as f64 / opts.count as f64).collect();
        let ranges: Vec<f64> = ds.skeleton.dofs.iter().map(|x| x.upper - x.lower).collect();
        pick_examples(&ds.poses, &ranges, d, &targets)
            .with_context(|| format!("{}: no examples", name))?
    } else {
        if let Some(&k) = opts.examples.iter().find(|&&k| k >= ds.example_count()) {
            bail!(
                "--examples: example {k} is out of range ({} has {} examples)",
                name,
                ds.example_count()
            );
        }
        opts.examples.clone()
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
        dynamics: Vec::new(),
    };
    let lbs = fitter::eval::lbs_baseline(&start, ds, &fitter::WeightConfig::default())
        .with_context(|| format!("{}: fitting plain LBS weights", name))?;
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
        lines.push(format!(
            "example {k} ({}): {} = {:.1} deg, other DOFs within {:.1} deg",
            ds.roles[k].as_str(),
            opts.dof,
            pose[d].to_degrees(),
            others.to_degrees()
        ));
        panels.push((String::new(), fem, plain));
    }
    let values: Vec<f64> = picks.iter().map(|&k| ds.pose(k)[d].to_degrees()).collect();
    for (panel, title) in panels[1..].iter_mut().zip(panel_titles(&opts.dof, &values, &picks)) {
        panel.0 = title;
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
    let scale = match opts.scale_mm {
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

    // Orthographic cameras from `opts.from` (Y up), one scale and height for every panel, each
    // panel as wide as its shapes.
    let bounds = |(_, f, p): &(String, Vec<Vector3<f64>>, Vec<Vector3<f64>>)| {
        rig::mesh::bounds_of(f.iter().chain(p.iter()).copied())
    };
    let boxes: Vec<_> = panels.iter().map(bounds).collect();
    let lo_y = boxes.iter().map(|b| b.0.y).fold(f64::INFINITY, f64::min);
    let hi_y = boxes.iter().map(|b| b.1.y).fold(f64::NEG_INFINITY, f64::max);
    let half = 0.54 * (hi_y - lo_y).max(1e-9);
    let height = opts.height.max(64);
    let px = height as f64 / (2.0 * half);
    let mut images = Vec::new();
    let mut widths = Vec::new();
    for (((_, fem, plain), s), (lo, hi)) in panels.iter().zip(&signed).zip(&boxes) {
        let centre = Vector3::new(0.5 * (lo.x + hi.x), 0.5 * (lo_y + hi_y), 0.5 * (lo.z + hi.z));
        let camera = Camera {
            eye: centre + opts.from.towards_eye() * 10.0 * half,
            target: centre,
            up: Vector3::y(),
            projection: Projection::Orthographic { half_height: half },
        };
        let across = match opts.from {
            View::PosX | View::NegX => hi.z - lo.z,
            View::PosZ | View::NegZ => hi.x - lo.x,
        };
        let width = ((across * px) + 0.12 * height as f64).ceil() as u32;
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
    Ok(Bulge { picture, picks, scale_mm: scale * 1000.0, largest_mm: largest * 1000.0, lines })
}

const BACKGROUND: [u8; 3] = [255, 255, 255];

/// The titles of the posed panels (`values`: the DOF's value in degrees per panel, `examples`:
/// their example indices): `dof 15°`, with the fewest decimals (0 to 2) that make every title
/// distinct; panels still equal at 2 decimals (the same value twice) get their example index,
/// `dof 15.00° (#12)`.
pub fn panel_titles(dof: &str, values: &[f64], examples: &[usize]) -> Vec<String> {
    let distinct = |t: &[String]| {
        let mut u = t.to_vec();
        u.sort();
        u.dedup();
        u.len() == t.len()
    };
    let with = |decimals: usize| -> Vec<String> {
        values.iter().map(|v| format!("{dof} {v:.decimals$}°")).collect()
    };
    for decimals in 0..=2 {
        let t = with(decimals);
        if distinct(&t) {
            return t;
        }
    }
    with(2).into_iter().zip(examples).map(|(t, k)| format!("{t} (#{k})")).collect()
}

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

/// The strip with a label above each panel and a colour bar with its scale below.
fn annotate(
    strip: &Image,
    widths: &[u32],
    labels: &[&str],
    scale_mm: f64,
) -> anyhow::Result<Image> {
    use plotters::prelude::*;
    crate::pipeline::study::register_bundled_font()?;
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
    fn panel_titles_are_distinct() {
        // `render --dof hip.rotateY --count 3` once titled two panels "15°".
        let t = panel_titles("hip.rotateY", &[15.2, 14.9, 30.0], &[3, 8, 9]);
        assert_eq!(t, ["hip.rotateY 15.2°", "hip.rotateY 14.9°", "hip.rotateY 30.0°"]);
        assert_eq!(panel_titles("k", &[10.0, 20.0], &[1, 2]), ["k 10°", "k 20°"]);
        let t = panel_titles("k", &[15.0, 15.0, 30.0], &[4, 7, 9]);
        assert_eq!(t, ["k 15.00° (#4)", "k 15.00° (#7)", "k 30.00° (#9)"]);
        for t in [t, panel_titles("k", &[1.004, 1.006], &[0, 1])] {
            let mut u = t.clone();
            u.dedup();
            assert_eq!(u.len(), t.len(), "{t:?}");
        }
    }

    #[test]
    fn diverging_map_ends_and_middle() {
        assert_eq!(diverging(0.0), [225, 225, 225]);
        assert_eq!(diverging(1.0), [200, 20, 30]);
        assert_eq!(diverging(-5.0), [30, 70, 200]);
        assert_eq!(diverging(f64::NAN), [225, 225, 225]);
    }
}
