//! A tiny software rasteriser for pictures of meshes (error heatmaps, previews): orthographic or
//! perspective view of a triangle mesh with per-vertex colours, a z-buffer, flat (unlit) or
//! Lambert (per-face normal, two-sided) shading, into an 8-bit RGB buffer; and a heatmap colour
//! map. No I/O here: write the [`Image`] with [`crate::io::png::write_rgb8`].
use crate::error::ModelError;
use nalgebra::Vector3;

/// An 8-bit RGB image, row-major, top row first: `rgb` has shape `(height, width, 3)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Image {
    /// A `width x height` image filled with `colour`.
    pub fn filled(width: u32, height: u32, colour: [u8; 3]) -> Image {
        let n = width as usize * height as usize;
        let mut rgb = Vec::with_capacity(n * 3);
        for _ in 0..n {
            rgb.extend_from_slice(&colour);
        }
        Image { width, height, rgb }
    }
    /// The pixel at column `x`, row `y`.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let o = (y as usize * self.width as usize + x as usize) * 3;
        [self.rgb[o], self.rgb[o + 1], self.rgb[o + 2]]
    }
    /// Sets the pixel at column `x`, row `y`.
    pub fn set(&mut self, x: u32, y: u32, c: [u8; 3]) {
        let o = (y as usize * self.width as usize + x as usize) * 3;
        self.rgb[o..o + 3].copy_from_slice(&c);
    }
    /// The images side by side (left to right), top-aligned, the gaps filled with `background`.
    pub fn hconcat(images: &[Image], background: [u8; 3]) -> Image {
        let width = images.iter().map(|i| i.width).sum();
        let height = images.iter().map(|i| i.height).max().unwrap_or(0);
        let mut out = Image::filled(width, height, background);
        let mut x0 = 0;
        for im in images {
            for y in 0..im.height {
                for x in 0..im.width {
                    out.set(x0 + x, y, im.pixel(x, y));
                }
            }
            x0 += im.width;
        }
        out
    }
    /// Appends a colour bar of the [`heatmap`] (0 on the left, 1 on the right), `rows` high.
    pub fn with_colour_bar(&self, rows: u32) -> Image {
        let mut out = Image::filled(self.width, self.height + rows, [255, 255, 255]);
        out.rgb[..self.rgb.len()].copy_from_slice(&self.rgb);
        for x in 0..self.width {
            let c = heatmap(x as f64 / (self.width.max(2) - 1) as f64);
            for y in self.height..self.height + rows {
                out.set(x, y, c);
            }
        }
        out
    }
}

/// How the camera projects.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// Parallel projection; `half_height` is half the visible height in world units.
    Orthographic { half_height: f64 },
    /// Pinhole projection with vertical field of view `fov_y` (radians).
    Perspective { fov_y: f64 },
}

/// A camera looking from `eye` at `target`, `up` roughly up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye: Vector3<f64>,
    pub target: Vector3<f64>,
    pub up: Vector3<f64>,
    pub projection: Projection,
}

impl Camera {
    /// A camera that frames `positions`, looking at their bounding-box centre along `-direction`
    /// (`direction` points from the centre towards the eye), Y up. `perspective`: a 30 degree
    /// field of view, else orthographic.
    pub fn framing(
        positions: &[Vector3<f64>],
        direction: Vector3<f64>,
        perspective: bool,
    ) -> Camera {
        let (lo, hi) = crate::mesh::bounds_of(positions.iter().copied());
        let centre = (lo + hi) * 0.5;
        let radius = ((hi - lo).norm() * 0.5).max(1e-9);
        let dir = if direction.norm() > 0.0 { direction.normalize() } else { Vector3::z() };
        let up = if dir.cross(&Vector3::y()).norm() < 1e-6 { Vector3::z() } else { Vector3::y() };
        if perspective {
            let fov_y = 30f64.to_radians();
            let dist = radius / (fov_y * 0.5).sin() * 1.05;
            Camera {
                eye: centre + dir * dist,
                target: centre,
                up,
                projection: Projection::Perspective { fov_y },
            }
        } else {
            Camera {
                eye: centre + dir * radius * 3.0,
                target: centre,
                up,
                projection: Projection::Orthographic { half_height: radius * 1.05 },
            }
        }
    }
}

/// How triangles are lit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shading {
    /// The interpolated vertex colours, unlit.
    Flat,
    /// Colours times `ambient + (1 - ambient) |n . l|` with the face normal `n` (two-sided).
    Lambert,
}

/// Picture settings.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderConfig {
    /// Image width in pixels. Default 512.
    pub width: u32,
    /// Image height in pixels. Default 512.
    pub height: u32,
    /// Background colour. Default white `[255, 255, 255]`.
    pub background: [u8; 3],
    /// Shading. Default [`Shading::Lambert`].
    pub shading: Shading,
    /// Ambient fraction of the Lambert shading. Default 0.35.
    pub ambient: f64,
    /// Direction towards the light in world space; `None` is a head light from the camera,
    /// raised a little. Default `None`.
    pub light: Option<Vector3<f64>>,
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            width: 512,
            height: 512,
            background: [255, 255, 255],
            shading: Shading::Lambert,
            ambient: 0.35,
            light: None,
        }
    }
}

/// Renders the triangles over `positions` (shape `(I,)`) with per-vertex `colours` (shape
/// `(I,)`) seen by `camera`. Triangles behind a perspective camera are skipped; out-of-range
/// indices and count mismatches are errors.
pub fn render(
    positions: &[Vector3<f64>],
    triangles: &[[u32; 3]],
    colours: &[[u8; 3]],
    camera: &Camera,
    cfg: &RenderConfig,
) -> Result<Image, ModelError> {
    if colours.len() != positions.len() {
        return Err(ModelError::Count {
            what: "vertex colours".into(),
            expected: positions.len(),
            found: colours.len(),
        });
    }
    for (t, tri) in triangles.iter().enumerate() {
        if let Some(&v) = tri.iter().find(|&&v| v as usize >= positions.len()) {
            return Err(ModelError::TriangleIndex {
                triangle: t,
                index: v,
                vertices: positions.len(),
            });
        }
    }
    let (w, h) = (cfg.width, cfg.height);
    let mut image = Image::filled(w, h, cfg.background);
    if w == 0 || h == 0 {
        return Ok(image);
    }
    let forward = (camera.target - camera.eye).try_normalize(1e-12).unwrap_or(-Vector3::z());
    let right = forward.cross(&camera.up).try_normalize(1e-12).unwrap_or(Vector3::x());
    let up = right.cross(&forward);
    let light = cfg
        .light
        .and_then(|l| l.try_normalize(1e-12))
        .unwrap_or_else(|| (up * 0.4 - forward).normalize());
    let (wf, hf) = (w as f64, h as f64);
    // Screen position (x right, y down, pixels) and depth key (smaller is nearer).
    let project = |p: &Vector3<f64>| -> Option<(f64, f64, f64)> {
        let q = p - camera.eye;
        let (x, y, z) = (q.dot(&right), q.dot(&up), q.dot(&forward));
        match camera.projection {
            Projection::Orthographic { half_height } => {
                let s = hf / (2.0 * half_height.max(1e-12));
                Some((wf * 0.5 + x * s, hf * 0.5 - y * s, z))
            }
            Projection::Perspective { fov_y } => {
                if z <= 1e-9 {
                    return None;
                }
                let s = hf / (2.0 * (fov_y * 0.5).tan());
                Some((wf * 0.5 + x / z * s, hf * 0.5 - y / z * s, -1.0 / z))
            }
        }
    };
    let mut depth = vec![f64::INFINITY; w as usize * h as usize];
    for tri in triangles {
        let p =
            [positions[tri[0] as usize], positions[tri[1] as usize], positions[tri[2] as usize]];
        let (Some(a), Some(b), Some(c)) = (project(&p[0]), project(&p[1]), project(&p[2])) else {
            continue;
        };
        let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        if area.abs() < 1e-12 || !area.is_finite() {
            continue;
        }
        let light_factor = match cfg.shading {
            Shading::Flat => 1.0,
            Shading::Lambert => {
                let n = (p[1] - p[0]).cross(&(p[2] - p[0])).try_normalize(1e-30).unwrap_or(forward);
                cfg.ambient + (1.0 - cfg.ambient) * n.dot(&light).abs()
            }
        };
        let cols = [colours[tri[0] as usize], colours[tri[1] as usize], colours[tri[2] as usize]];
        let x0 = a.0.min(b.0).min(c.0).floor().max(0.0) as u32;
        let x1 = (a.0.max(b.0).max(c.0).ceil().min(wf - 1.0)).max(-1.0);
        let y0 = a.1.min(b.1).min(c.1).floor().max(0.0) as u32;
        let y1 = (a.1.max(b.1).max(c.1).ceil().min(hf - 1.0)).max(-1.0);
        if x1 < 0.0 || y1 < 0.0 {
            continue;
        }
        for y in y0..=y1 as u32 {
            for x in x0..=x1 as u32 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let l0 = ((b.0 - px) * (c.1 - py) - (b.1 - py) * (c.0 - px)) / area;
                let l1 = ((c.0 - px) * (a.1 - py) - (c.1 - py) * (a.0 - px)) / area;
                let l2 = 1.0 - l0 - l1;
                if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
                    continue;
                }
                let z = l0 * a.2 + l1 * b.2 + l2 * c.2;
                let o = y as usize * w as usize + x as usize;
                if z >= depth[o] {
                    continue;
                }
                depth[o] = z;
                let mut rgb = [0u8; 3];
                for ch in 0..3 {
                    let v = (l0 * cols[0][ch] as f64
                        + l1 * cols[1][ch] as f64
                        + l2 * cols[2][ch] as f64)
                        * light_factor;
                    rgb[ch] = v.round().clamp(0.0, 255.0) as u8;
                }
                image.set(x, y, rgb);
            }
        }
    }
    Ok(image)
}

/// The heatmap colour of `t` in `[0, 1]` (clamped): dark blue, blue, teal, yellow, red.
/// NaN is mid grey.
pub fn heatmap(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] = [
        [0.10, 0.10, 0.35],
        [0.20, 0.35, 0.85],
        [0.15, 0.75, 0.65],
        [0.98, 0.85, 0.20],
        [0.85, 0.08, 0.08],
    ];
    if t.is_nan() {
        return [128, 128, 128];
    }
    let s = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let k = (s.floor() as usize).min(STOPS.len() - 2);
    let f = s - k as f64;
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = ((STOPS[k][c] * (1.0 - f) + STOPS[k + 1][c] * f) * 255.0).round() as u8;
    }
    out
}

/// Heatmap colours of `values / max` (shape `(I,)`); `max <= 0` maps everything to 0.
pub fn heat_colours(values: &[f64], max: f64) -> Vec<[u8; 3]> {
    values.iter().map(|&v| heatmap(if max > 0.0 { v / max } else { 0.0 })).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
        (
            vec![
                Vector3::new(-1.0, -1.0, 0.0),
                Vector3::new(1.0, -1.0, 0.0),
                Vector3::new(1.0, 1.0, 0.0),
                Vector3::new(-1.0, 1.0, 0.0),
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        )
    }

    #[test]
    fn quad_covers_the_middle_and_z_buffer_keeps_the_nearer() {
        let (mut p, mut t) = quad();
        let cfg =
            RenderConfig { width: 40, height: 40, shading: Shading::Flat, ..Default::default() };
        let cam = Camera {
            eye: Vector3::new(0.0, 0.0, 5.0),
            target: Vector3::zeros(),
            up: Vector3::y(),
            projection: Projection::Orthographic { half_height: 2.0 },
        };
        let red = vec![[255, 0, 0]; 4];
        let img = render(&p, &t, &red, &cam, &cfg).unwrap();
        assert_eq!(img.pixel(20, 20), [255, 0, 0]);
        assert_eq!(img.pixel(1, 1), [255, 255, 255]);
        // A smaller green quad in front (z = 0.5) wins in the middle, whatever the order.
        let n = p.len() as u32;
        for q in quad().0 {
            p.push(q * 0.5 + Vector3::new(0.0, 0.0, 0.5));
        }
        t.insert(0, [n, n + 1, n + 2]);
        t.insert(0, [n, n + 2, n + 3]);
        let mut cols = red.clone();
        cols.extend([[0, 255, 0]; 4]);
        let img = render(&p, &t, &cols, &cam, &cfg).unwrap();
        assert_eq!(img.pixel(20, 20), [0, 255, 0]);
        assert_eq!(img.pixel(20, 12), [255, 0, 0]);
        let persp = Camera { projection: Projection::Perspective { fov_y: 1.0 }, ..cam };
        let img = render(&p, &t, &cols, &persp, &RenderConfig { shading: Shading::Lambert, ..cfg })
            .unwrap();
        let c = img.pixel(20, 20);
        assert!(c[1] > 100 && c[0] == 0, "{c:?}");
        assert!(render(&p, &[[0, 1, 99]], &cols, &cam, &RenderConfig::default()).is_err());
    }

    #[test]
    fn heatmap_ends_and_monotone_red() {
        assert_eq!(heatmap(-1.0), heatmap(0.0));
        assert_eq!(heatmap(2.0), heatmap(1.0));
        assert!(heatmap(1.0)[0] > heatmap(0.0)[0]);
        assert_eq!(heatmap(f64::NAN), [128, 128, 128]);
    }
}
