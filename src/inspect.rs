//! The summaries `helperbones inspect` prints: of a dataset directory, a mesh sequence (OBJ +
//! NPY), a rig (`rig.json`), a glTF file or a point cache (`.pc2`, `.mdd`). Reading is the full, checked read, so a summary
//! also verifies the input (hashes, counts, finite values).
use anyhow::{bail, Context};
use nalgebra::Vector3;
use rig::io::atomic::sha256_file;
use rig::{Mesh, Skeleton};
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `1504` -> `1,504`.
pub fn thousands(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// What was inspected, as text lines and as JSON.
pub struct Summary {
    kind: &'static str,
    path: PathBuf,
    /// `(count, singular, plural)` shown in the headline, e.g. `754 vertices`.
    headline: Vec<(usize, &'static str, &'static str)>,
    /// `(label, value)` detail lines.
    lines: Vec<(String, String)>,
    json: serde_json::Map<String, Value>,
    files: Vec<PathBuf>,
}

impl Summary {
    fn new(kind: &'static str, path: &Path) -> Self {
        Summary {
            kind,
            path: path.to_path_buf(),
            headline: Vec::new(),
            lines: Vec::new(),
            json: serde_json::Map::new(),
            files: Vec::new(),
        }
    }
    fn count(&mut self, n: usize, one: &'static str, many: &'static str, key: &str) {
        self.headline.push((n, one, many));
        self.json.insert(key.into(), n.into());
    }
    fn line(&mut self, label: impl Into<String>, value: impl Into<String>) {
        self.lines.push((label.into(), value.into()));
    }
    fn mesh(&mut self, mesh: &Mesh) {
        let (lo, hi) = mesh.bounds();
        let size = hi - lo;
        self.line("bounds", format!("min {} max {}", vec3(&lo), vec3(&hi)));
        self.line("size", format!("{} x {} x {}", num(size.x), num(size.y), num(size.z)));
        self.line("height", format!("{} (Y extent)", num(mesh.height())));
        let closed = match mesh.check_closed_manifold() {
            Ok(()) => "yes".to_string(),
            Err(e) => format!("no ({e})"),
        };
        self.line("closed manifold", closed.clone());
        self.json
            .insert("bounds".into(), json!({"min": [lo.x, lo.y, lo.z], "max": [hi.x, hi.y, hi.z]}));
        self.json.insert("height".into(), mesh.height().into());
        self.json.insert("closed_manifold".into(), Value::Bool(closed == "yes"));
    }
    fn skeleton(&mut self, s: &Skeleton) {
        let names: Vec<&str> = s.joints.iter().map(|j| j.name.as_str()).collect();
        if !names.is_empty() {
            self.line("joints", names.join(", "));
        }
        self.json.insert("joint_names".into(), json!(names));
        let mut dofs = Vec::new();
        for d in 0..s.dof_count() {
            let dof = &s.dofs[d];
            let name = s.dof_name(d);
            self.line(
                format!("  dof {d}"),
                format!(
                    "{name} [{}, {}] degrees",
                    num(dof.lower.to_degrees()),
                    num(dof.upper.to_degrees())
                ),
            );
            dofs.push(json!({"name": name, "lower_degrees": dof.lower.to_degrees(), "upper_degrees": dof.upper.to_degrees()}));
        }
        self.json.insert("dof_list".into(), Value::Array(dofs));
    }
    pub fn render(&self) -> anyhow::Result<String> {
        let mut out = String::new();
        writeln!(out, "{}: {}", self.kind, self.path.display())?;
        let head: Vec<String> = self
            .headline
            .iter()
            .map(|(n, one, many)| format!("{} {}", thousands(*n), if *n == 1 { one } else { many }))
            .collect();
        writeln!(out, "  {}", head.join(", "))?;
        let width = self
            .headline
            .iter()
            .map(|h| h.2.len())
            .chain(self.lines.iter().map(|l| l.0.len()))
            .max()
            .unwrap_or(0)
            + 1;
        for (n, _, many) in &self.headline {
            writeln!(out, "{:<width$} {}", format!("{many}:"), thousands(*n))?;
        }
        for (label, value) in &self.lines {
            writeln!(out, "{:<width$} {value}", format!("{label}:"))?;
        }
        if !self.files.is_empty() {
            writeln!(out, "files:")?;
            for f in &self.files {
                let bytes = std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
                writeln!(
                    out,
                    "  {}  {} bytes  sha256 {}",
                    f.file_name().unwrap_or_default().to_string_lossy(),
                    thousands(bytes as usize),
                    sha256_file(f)?
                )?;
            }
        }
        Ok(out)
    }
    pub fn to_json(&self) -> anyhow::Result<Value> {
        let mut j = self.json.clone();
        j.insert("kind".into(), self.kind.replace(' ', "_").into());
        j.insert("path".into(), self.path.display().to_string().into());
        let mut files = Vec::new();
        for f in &self.files {
            let bytes = std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
            files.push(json!({"name": f.file_name().unwrap_or_default().to_string_lossy(), "bytes": bytes, "sha256": sha256_file(f)?}));
        }
        j.insert("files".into(), Value::Array(files));
        Ok(Value::Object(j))
    }
}

fn num(x: f64) -> String {
    if x == 0.0 {
        "0".into()
    } else if x.abs() >= 1e-3 && x.abs() < 1e6 {
        let s = format!("{x:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    } else {
        format!("{x:.4e}")
    }
}

fn vec3(v: &Vector3<f64>) -> String {
    format!("({}, {}, {})", num(v.x), num(v.y), num(v.z))
}

pub enum Kind {
    Dataset(PathBuf),
    Sequence(PathBuf),
    Rig(PathBuf),
    Gltf(PathBuf),
    PointCache(PathBuf),
}

pub fn classify(path: &Path) -> anyhow::Result<Kind> {
    if !path.exists() {
        bail!("{}: no such file or directory", path.display());
    }
    if path.is_dir() {
        // Any entry named dataset.json makes a dataset (a FIFO or device there is then an
        // error that says so, not "no .obj file").
        if std::fs::symlink_metadata(path.join(rig::io::manifest::MANIFEST)).is_ok() {
            return Ok(Kind::Dataset(path.to_path_buf()));
        }
        if path.join("rig.json").is_file() {
            return Ok(Kind::Rig(path.join("rig.json")));
        }
        return Ok(Kind::Sequence(path.to_path_buf()));
    }
    let ext =
        path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    let parent = || {
        path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")).to_path_buf()
    };
    match ext.as_str() {
        "json" if path.file_name().is_some_and(|n| n == rig::io::manifest::MANIFEST) => {
            Ok(Kind::Dataset(parent()))
        }
        "json" => Ok(Kind::Rig(path.to_path_buf())),
        "glb" | "gltf" => Ok(Kind::Gltf(path.to_path_buf())),
        "obj" => Ok(Kind::Sequence(path.to_path_buf())),
        "npy" => Ok(Kind::Sequence(parent())),
        "pc2" | "mdd" => Ok(Kind::PointCache(path.to_path_buf())),
        _ => bail!(
            "{}: not a dataset, mesh sequence (.obj + .npy), rig (.json), glTF (.glb/.gltf) \
             or point cache (.pc2/.mdd)",
            path.display()
        ),
    }
}

fn dataset(dir: &Path) -> anyhow::Result<Summary> {
    let ds = rig::io::dataset_dir::read_dataset(dir)?;
    let m = rig::io::manifest::read_manifest(&dir.join(rig::io::manifest::MANIFEST))?;
    let mut s = Summary::new("dataset", dir);
    s.count(ds.vertex_count(), "vertex", "vertices", "vertices");
    s.count(ds.bind.triangle_count(), "triangle", "triangles", "triangles");
    s.count(ds.example_count(), "example", "examples", "examples");
    s.count(ds.dof_count(), "dof", "dofs", "dofs");
    s.count(ds.skeleton.joint_count(), "joint", "joints", "joints");
    s.mesh(&ds.bind);
    s.skeleton(&ds.skeleton);
    let (tr, va, te) = ds.role_counts();
    s.line(
        "roles",
        format!("train {}, validation {}, test {}", thousands(tr), thousands(va), thousands(te)),
    );
    s.json.insert("roles".into(), json!({"train": tr, "validation": va, "test": te}));
    let not_conv = ds.status.iter().filter(|x| !x.converged).count();
    let inverted = ds.status.iter().filter(|x| x.inverted > 0).count();
    let max_res = ds.status.iter().map(|x| x.residual).fold(0.0, f64::max);
    s.line(
        "not converged",
        format!(
            "{} of {} (max residual {}; {} with inverted elements)",
            thousands(not_conv),
            thousands(ds.example_count()),
            num(max_res),
            thousands(inverted)
        ),
    );
    s.json.insert("not_converged".into(), not_conv.into());
    s.json.insert("with_inverted_elements".into(), inverted.into());
    s.json.insert("max_residual".into(), max_res.into());
    let max_off = ds
        .offsets
        .chunks_exact(3)
        .map(|o| ((o[0] as f64).powi(2) + (o[1] as f64).powi(2) + (o[2] as f64).powi(2)).sqrt())
        .fold(0.0, f64::max);
    s.line("max offset", format!("{} (largest |v_ik - u_i|)", num(max_off)));
    s.json.insert("max_offset".into(), max_off.into());
    let p = &ds.provenance;
    s.line("provenance", format!("seed {}, tool {}", p.seed, p.tool_version));
    s.json.insert("provenance".into(), serde_json::to_value(p)?);
    s.line(
        "shapes",
        format!(
            "{} x {} pixels ({} rows per frame), float32 RGB offsets",
            m.shapes.width,
            m.shapes.rows_per_frame * ds.example_count(),
            m.shapes.rows_per_frame
        ),
    );
    s.files = m.files.keys().map(|f| dir.join(f)).collect();
    s.files.insert(0, dir.join(rig::io::manifest::MANIFEST));
    Ok(s)
}

fn sequence(path: &Path) -> anyhow::Result<Summary> {
    let (seq, obj, npy) = rig::io::sequence::read_sequence_and_files(path)?;
    let mut s = Summary::new("mesh sequence", path);
    s.count(seq.rest.vertex_count(), "vertex", "vertices", "vertices");
    s.count(seq.rest.triangle_count(), "triangle", "triangles", "triangles");
    s.count(seq.frame_count(), "frame", "frames", "frames");
    s.mesh(&seq.rest);
    let all = Mesh {
        positions: seq
            .frames
            .chunks_exact(3)
            .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
            .collect(),
        triangles: Vec::new(),
    };
    let (lo, hi) = all.bounds();
    s.line("frame bounds", format!("min {} max {}", vec3(&lo), vec3(&hi)));
    s.json.insert(
        "frame_bounds".into(),
        json!({"min": [lo.x, lo.y, lo.z], "max": [hi.x, hi.y, hi.z]}),
    );
    s.files = vec![obj, npy];
    Ok(s)
}

fn rig_summary(path: &Path) -> anyhow::Result<Summary> {
    let text = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let head: Value = serde_json::from_slice(&text)
        .map_err(|e| anyhow::anyhow!("{}: json: {e}", path.display()))?;
    if head.get("schema").and_then(Value::as_str) == Some(rig::io::manifest::DATASET_SCHEMA) {
        let dir = path.parent().unwrap_or(Path::new("."));
        return dataset(dir);
    }
    let r = rig::io::rig_file::parse_rig(path, &text)?;
    let mut s = Summary::new("rig", path);
    s.count(r.bind.vertex_count(), "vertex", "vertices", "vertices");
    s.count(r.bind.triangle_count(), "triangle", "triangles", "triangles");
    s.count(r.skeleton.joint_count(), "joint", "joints", "joints");
    s.count(r.helpers.len(), "helper", "helpers", "helpers");
    s.count(r.skeleton.dof_count(), "dof", "dofs", "dofs");
    s.mesh(&r.bind);
    s.skeleton(&r.skeleton);
    let used = (0..r.weights.vertex_count())
        .map(|i| r.weights.vertex(i).filter(|x| x.1 > 0.0).count())
        .max()
        .unwrap_or(0);
    s.line(
        "influences",
        format!("{} slots per vertex, at most {} used", r.weights.influences, used),
    );
    s.json.insert("influences".into(), r.weights.influences.into());
    for (h, helper) in r.helpers.iter().enumerate() {
        let parent = &r.skeleton.joints[helper.parent].name;
        let ctl = r
            .controllers
            .get(h)
            .map(|c| {
                format!(
                    ", controller {} terms, non-zeros per channel {:?}",
                    c.terms.len(),
                    c.nonzeros()
                )
            })
            .unwrap_or_default();
        s.line(format!("  helper {h}"), format!("{} (parent {parent}){ctl}", helper.name));
    }
    s.json.insert("controllers".into(), r.controllers.len().into());
    s.files = vec![path.to_path_buf()];
    Ok(s)
}

fn gltf_summary(path: &Path) -> anyhow::Result<Summary> {
    // A helperbones export (`helperbones export`, a run's `export/rig.glb`) carries its
    // controllers in `skins[0].extras.helperbones`: its own summary.
    let bytes = rig::io::input::read_input(path)?;
    let doc = rig::io::gltf::container::parse(path, &bytes)?;
    if doc.json.pointer("/skins/0/extras/helperbones").is_some() {
        return exported_summary(path, &bytes);
    }
    let sk = rig::io::gltf::parse_skinned(path, &bytes)?;
    let mut s = Summary::new("glTF", path);
    s.count(sk.mesh.vertex_count(), "vertex", "vertices", "vertices");
    s.count(sk.mesh.triangle_count(), "triangle", "triangles", "triangles");
    s.count(sk.skeleton.joint_count(), "joint", "joints", "joints");
    s.count(sk.skeleton.dof_count(), "dof", "dofs", "dofs");
    s.mesh(&sk.mesh);
    s.skeleton(&sk.skeleton);
    let w = match &sk.weights {
        Some(w) => format!("{} influences per vertex", w.influences),
        None => "none".into(),
    };
    s.line("weights", w);
    s.json.insert("influences".into(), sk.weights.as_ref().map_or(0, |w| w.influences).into());
    if sk.exact {
        s.line("exact data", "extras.helperbones (f64 bind positions and skeleton)");
    }
    s.files = vec![path.to_path_buf()];
    Ok(s)
}

/// An exported GLB ([`rig::io::gltf::export::parse_exported_glb`]): the primary joints and the
/// DOFs (from the controllers document in `skins[0].extras.helperbones`), the helpers (name,
/// parent), each controller's non-zero terms per channel, the weights and the clip (frames,
/// fps, duration).
fn exported_summary(path: &Path, bytes: &[u8]) -> anyhow::Result<Summary> {
    let ex = rig::io::gltf::export::parse_exported_glb(path, bytes)?;
    let sk = rig::io::gltf::parse_skinned(path, bytes)?;
    let c = &ex.controllers;
    let h = c.controllers.len();
    let frames = ex.clip_times.len();
    let mut s = Summary::new("helperbones export", path);
    s.count(ex.vertex_count, "vertex", "vertices", "vertices");
    s.count(sk.mesh.triangle_count(), "triangle", "triangles", "triangles");
    s.count(ex.primary_count, "primary joint", "primary joints", "joints");
    s.count(h, "helper", "helpers", "helpers");
    s.count(ex.doc.dofs.len(), "dof", "dofs", "dofs");
    s.count(frames, "clip frame", "clip frames", "clip_frames");
    s.mesh(&sk.mesh);
    let primaries = &ex.bone_names[..ex.primary_count];
    s.line("primary joints", primaries.join(", "));
    s.json.insert("joint_names".into(), json!(primaries));
    let mut dofs = Vec::new();
    for (d, dof) in ex.doc.dofs.iter().enumerate() {
        let deg = |x: f64| if dof.unit.starts_with("radian") { x.to_degrees() } else { x };
        let unit = if dof.unit.starts_with("radian") { "degrees" } else { dof.unit.as_str() };
        s.line(
            format!("  dof {d}"),
            format!("{} [{}, {}] {unit}", dof.name, num(deg(dof.lower)), num(deg(dof.upper))),
        );
        dofs.push(json!({"name": dof.name, "joint": dof.joint, "channel": dof.channel,
            "lower_degrees": deg(dof.lower), "upper_degrees": deg(dof.upper)}));
    }
    s.json.insert("dof_list".into(), Value::Array(dofs));
    let mut helpers = Vec::new();
    for (k, ctl) in c.controllers.iter().enumerate() {
        let nz = ctl.nonzeros();
        let per_channel: Vec<String> =
            ex.doc.channels.iter().zip(nz).map(|(ch, n)| format!("{ch} {n}")).collect();
        s.line(
            format!("  helper {k}"),
            format!(
                "{} (parent {}): {} non-zero terms of {} ({})",
                c.helper_names[k],
                c.helper_parents[k],
                nz.iter().sum::<usize>(),
                6 * ctl.terms.len(),
                per_channel.join(", ")
            ),
        );
        helpers.push(json!({"name": c.helper_names[k], "parent": c.helper_parents[k],
            "terms": ctl.terms.len(), "nonzeros_per_channel": nz,
            "channels": ex.doc.channels}));
    }
    s.json.insert("helper_list".into(), Value::Array(helpers));
    s.line(
        "controllers",
        format!(
            "{} v{} in skins[0].extras.helperbones (lengths in {}, angles in {})",
            ex.doc.schema, ex.doc.version, ex.doc.units.length, ex.doc.units.angle
        ),
    );
    let mut hist = [0usize; 5];
    for i in 0..ex.vertex_count {
        hist[ex.weights.vertex(i).filter(|x| x.1 > 0.0).count().min(4)] += 1;
    }
    s.line(
        "weights",
        format!(
            "4 slots per vertex; vertices with 1/2/3/4 influences: {}/{}/{}/{}",
            hist[1], hist[2], hist[3], hist[4]
        ),
    );
    s.json.insert("influences".into(), 4.into());
    match (ex.clip_times.first(), ex.clip_times.last()) {
        (Some(&a), Some(&b)) if frames > 1 && b > a => {
            let duration = (b - a) as f64;
            let fps = (frames - 1) as f64 / duration;
            s.line(
                "clip",
                format!(
                    "{}: {frames} frames at {} fps, {} s",
                    rig::io::gltf::export::CLIP_NAME,
                    num(fps),
                    num(duration)
                ),
            );
            s.json.insert(
                "clip".into(),
                json!({"name": rig::io::gltf::export::CLIP_NAME, "frames": frames, "fps": fps, "duration_seconds": duration}),
            );
        }
        (Some(_), _) => {
            s.line("clip", format!("{}: {frames} frame", rig::io::gltf::export::CLIP_NAME));
            s.json.insert("clip".into(), json!({"frames": frames}));
        }
        _ => {
            s.line("clip", "none");
            s.json.insert("clip".into(), Value::Null);
        }
    }
    s.files = vec![path.to_path_buf()];
    Ok(s)
}

fn point_cache_summary(path: &Path) -> anyhow::Result<Summary> {
    let c = rig::io::pointcache::read_point_cache(path)?;
    let mut s = Summary::new("point cache", path);
    s.count(c.points, "point", "points", "points");
    s.count(c.frames, "frame", "frames", "frames");
    let (first, last) = (c.times[0] as f64, c.times[c.frames - 1] as f64);
    let range = format!("{} to {}", num(first), num(last));
    match c.pc2 {
        Some(t) => {
            s.line("format", "PC2 (little-endian)");
            let every = match t.sample_rate {
                1.0 => "every frame".to_string(),
                r => format!("every {} frames", num(r as f64)),
            };
            s.line("samples", format!("frames {range}, {every}"));
            s.json.insert("format".into(), "pc2".into());
            s.json.insert("sample_rate".into(), t.sample_rate.into());
        }
        None => {
            s.line("format", "MDD (big-endian)");
            s.line("times", format!("{range} (as stored; Blender writes seconds)"));
            s.json.insert("format".into(), "mdd".into());
        }
    }
    s.json.insert("times".into(), json!({"first": first, "last": last}));
    if let Some((lo, hi)) = c.bounds() {
        let v = |p: [f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        s.line("bounds", format!("min {} max {}", vec3(&v(lo)), vec3(&v(hi))));
        s.json.insert("bounds".into(), json!({"min": lo, "max": hi}));
    }
    s.files = vec![path.to_path_buf()];
    Ok(s)
}

/// The summary of whatever `path` is (see [`classify`]).
pub fn summarize(path: &Path) -> anyhow::Result<Summary> {
    match classify(path)? {
        Kind::Dataset(d) => dataset(&d),
        Kind::Sequence(p) => sequence(&p),
        Kind::Rig(p) => rig_summary(&p),
        Kind::Gltf(p) => gltf_summary(&p),
        Kind::PointCache(p) => point_cache_summary(&p),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn separators() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(754), "754");
        assert_eq!(thousands(1504), "1,504");
        assert_eq!(thousands(1234567), "1,234,567");
        assert_eq!(num(0.5), "0.5");
        assert_eq!(num(3.70001), "3.7");
    }
}
