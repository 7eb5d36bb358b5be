//! `helperbones view RUN_OR_RIG --out DIR [--dataset DATASET] [--examples N] [--serve]`: a static
//! folder that shows the rig live in the browser (three.js r187, vendored in `web/vendor/three`,
//! MIT): a slider per DOF within its limits, the helper bones driven by `web/helperbones.js`
//! (the controllers of the GLB's `skins[0].extras.helperbones`), a switch between LBS alone
//! (helpers at rest), LBS + helpers and the nearest generated example, and the per-vertex error
//! against that example as colour.
//!
//! `RUN_OR_RIG` is a run folder of `helperbones run` (or its `run.json`): the rig is
//! `rig/rig.json` and the dataset `dataset/`, the stage folders of `helperbones::pipeline::run`;
//! or a rig (`rig.json` or a folder holding one), with `--dataset` for the nearest-example mode
//! (without a dataset that mode is off).
//!
//! The folder (written whole into a temporary sibling and renamed, like every output folder):
//! - `index.html`, `viewer.js`, `helperbones.js`, `vendor/three/` (three.js r187's module
//!   build, `GLTFLoader`, `OrbitControls` and the two utils `GLTFLoader` imports, unmodified,
//!   with three.js's MIT `LICENSE`): all compiled into this binary, so it needs neither the
//!   repository nor the internet;
//! - `rig.glb`: the rig exported as by `helperbones export` (no clip: the sliders pose it);
//! - `viewer.json`: schema `helperbones.viewer` v1: `name`, `rig`, `vertex_count`, `height`
//!   (metres), `error_scale` (metres: red in the error colours; the largest per-vertex error of
//!   the rig, LBS + helpers, over the shipped examples), `error_scale_note`, `examples` (`null`, or `file`,
//!   `count`, `dataset_count`, `indices` (example indices in the dataset), `roles`, `poses`
//!   (radians, shortest round-trip floats), `layout`);
//! - `examples.bin` (with a dataset): float32 little-endian positions (metres) of the shipped
//!   examples, shape `(N, I, 3)`, in the rig's vertex order. `N = min(--examples, K)` examples
//!   are chosen by farthest-point sampling of the poses in the DOF space scaled by each DOF's
//!   range (`d(a, b)^2 = sum_d ((a_d - b_d) / (upper_d - lower_d))^2`, the page's nearest-example
//!   metric too), starting from the example nearest to the bind pose: the shipped set covers
//!   the pose space evenly, whatever the dataset's size.
//!
//! Browsers do not load ES modules from `file://` URLs: serve the folder
//! (`python3 -m http.server -d DIR`, then open http://localhost:8000/) or pass `--serve`, which
//! serves it on 127.0.0.1 (`--port`, 0 = any free port) after writing it, until interrupted.
use anyhow::{bail, Context};
use rig::io::gltf::export::{self as gltf_export, GltfExportConfig};
use rig::io::staged::StagedDir;
use rig::runtime::RigWorkspace;
use rig::{Dataset, Rig};
use serde_json::json;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};

/// Arguments of `helperbones view`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A run folder of `helperbones run` (or its run.json), a rig.json, or a folder holding one.
    pub input: PathBuf,
    /// The viewer folder to write (created; replaced only if an earlier `view` wrote it).
    #[arg(long)]
    pub out: PathBuf,
    /// The dataset for the nearest-example mode when INPUT is a rig (a run folder's is found).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// How many of the dataset's examples to ship (farthest-point sample of the poses), 1 to
    /// 4096; each costs 12 bytes per vertex.
    #[arg(long, default_value_t = 128)]
    pub examples: usize,
    /// Replace earlier viewer files even if they were edited since.
    #[arg(long)]
    pub force: bool,
    /// After writing, serve the folder on 127.0.0.1 until interrupted.
    #[arg(long)]
    pub serve: bool,
    /// The port of --serve (0: any free port; the URL is printed).
    #[arg(long, default_value_t = 8000)]
    pub port: u16,
}

/// The most examples `--examples` takes.
pub const MAX_EXAMPLES: usize = 4096;

/// The viewer's static files, compiled in: (path in the folder, bytes).
const STATIC_FILES: [(&str, &[u8]); 10] = [
    ("index.html", include_bytes!("../../web/index.html")),
    ("viewer.js", include_bytes!("../../web/viewer.js")),
    ("helperbones.js", include_bytes!("../../web/helperbones.js")),
    ("vendor/three/LICENSE", include_bytes!("../../web/vendor/three/LICENSE")),
    (
        "vendor/three/build/three.module.js",
        include_bytes!("../../web/vendor/three/build/three.module.js"),
    ),
    (
        "vendor/three/build/three.core.js",
        include_bytes!("../../web/vendor/three/build/three.core.js"),
    ),
    (
        "vendor/three/examples/jsm/loaders/GLTFLoader.js",
        include_bytes!("../../web/vendor/three/examples/jsm/loaders/GLTFLoader.js"),
    ),
    (
        "vendor/three/examples/jsm/controls/OrbitControls.js",
        include_bytes!("../../web/vendor/three/examples/jsm/controls/OrbitControls.js"),
    ),
    (
        "vendor/three/examples/jsm/utils/BufferGeometryUtils.js",
        include_bytes!("../../web/vendor/three/examples/jsm/utils/BufferGeometryUtils.js"),
    ),
    (
        "vendor/three/examples/jsm/utils/SkeletonUtils.js",
        include_bytes!("../../web/vendor/three/examples/jsm/utils/SkeletonUtils.js"),
    ),
];

/// Whether `input` names a run folder or its `run.json`.
fn is_run(input: &Path) -> bool {
    (input.is_dir() && input.join("run.json").is_file())
        || (input.is_file() && input.file_name().is_some_and(|n| n == "run.json"))
}

/// Where the rig and the dataset of `input` are.
fn locate(input: &Path, dataset: Option<&Path>) -> anyhow::Result<(PathBuf, Option<PathBuf>)> {
    let run_dir = if input.is_dir() && input.join("run.json").is_file() {
        Some(input.to_path_buf())
    } else if input.is_file() && input.file_name().is_some_and(|n| n == "run.json") {
        Some(rig::io::atomic::parent_of(input).to_path_buf())
    } else {
        None
    };
    let Some(run) = run_dir else {
        return Ok((super::export::rig_path(input), dataset.map(Path::to_path_buf)));
    };
    use helperbones::pipeline::run::{RunRecord, Stage};
    RunRecord::load(&run.join("run.json"))?;
    let rig = run.join(Stage::Controller.folder()).join("rig.json");
    if !rig.is_file() {
        bail!(
            "{}: the run has no {} (run its controller stage: helperbones run --stages controller)",
            run.display(),
            rig.display()
        );
    }
    let ds = match dataset {
        Some(d) => Some(d.to_path_buf()),
        None => {
            let d = run.join(Stage::Generate.folder());
            d.join(rig::io::manifest::MANIFEST).is_file().then_some(d)
        }
    };
    Ok((rig, ds))
}

/// `N` example indices by farthest-point sampling of the poses in the range-scaled DOF space,
/// starting from the one nearest to the bind pose (ties: the lowest index).
pub fn farthest_point_examples(ds: &Dataset, n: usize) -> Vec<usize> {
    let k_count = ds.example_count();
    let scale: Vec<f64> = ds
        .skeleton
        .dofs
        .iter()
        .map(|d| if d.upper > d.lower { 1.0 / (d.upper - d.lower) } else { 1.0 })
        .collect();
    let dist2 = |a: &[f64], b: &[f64]| -> f64 {
        a.iter().zip(b).zip(&scale).map(|((x, y), s)| ((x - y) * s).powi(2)).sum()
    };
    let rest: Vec<f64> = ds.skeleton.dofs.iter().map(|d| 0.0f64.clamp(d.lower, d.upper)).collect();
    let mut first = 0;
    for k in 1..k_count {
        if dist2(ds.pose(k), &rest) < dist2(ds.pose(first), &rest) {
            first = k;
        }
    }
    let mut chosen = vec![first];
    let mut near: Vec<f64> = (0..k_count).map(|k| dist2(ds.pose(k), ds.pose(first))).collect();
    while chosen.len() < n.min(k_count) {
        let mut best = 0;
        for k in 1..k_count {
            if near[k] > near[best] {
                best = k;
            }
        }
        chosen.push(best);
        for (k, d) in near.iter_mut().enumerate() {
            *d = d.min(dist2(ds.pose(k), ds.pose(best)));
        }
    }
    chosen
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(1..=MAX_EXAMPLES).contains(&args.examples) {
        bail!("--examples {}: must be 1 to {MAX_EXAMPLES}", args.examples);
    }
    let (rig_path, ds_path) = locate(&args.input, args.dataset.as_deref())?;
    // Checked before any work: only an earlier viewer folder (or a new or empty one) is replaced.
    let staged = StagedDir::new(&args.out, Some("view"), args.force)?;
    let rig = rig::io::rig_file::read_rig(&rig_path)?;
    if let Some((g, c)) = rig.dynamics.iter().enumerate().find(|(_, c)| !c.input.in_browser()) {
        bail!(
            "{}: dynamic controller {g} has input {:?}, which the browser runtime \
             (web/helperbones.js) does not compute; it runs \"pose_velocity\" and \"velocity\" only: identify with \
             [controller.dynamic] input = \"pose_velocity\", or bake a clip into a GLB \
             (helperbones export --gltf OUT.glb --bake-clip ...)",
            rig_path.display(),
            c.input.name()
        );
    }
    let dataset = match &ds_path {
        Some(p) => Some((p.clone(), rig::io::dataset_dir::read_dataset(p)?)),
        None => None,
    };
    let dir = staged.path().to_path_buf();
    let mut total = 0u64;
    let mut write = |rel: &str, bytes: &[u8]| -> anyhow::Result<()> {
        let p = dir.join(rel);
        let parent = rig::io::atomic::parent_of(&p);
        std::fs::create_dir_all(parent).with_context(|| parent.display().to_string())?;
        rig::io::atomic::write_atomic(&p, bytes)?;
        total += bytes.len() as u64;
        Ok(())
    };
    for (rel, bytes) in STATIC_FILES {
        write(rel, bytes)?;
    }
    let glb_name = args.out.join("rig.glb");
    let config = GltfExportConfig { clip_frames: 0, ..GltfExportConfig::default() };
    let glb = gltf_export::export_glb(&rig, &config, &glb_name)?;
    write("rig.glb", &glb)?;

    let n = rig.bind.vertex_count();
    let height = rig.bind.height();
    let (examples, scale, note, shipped) = match &dataset {
        None => (
            serde_json::Value::Null,
            0.01 * height,
            "1 % of the mesh height (no dataset)".to_string(),
            None,
        ),
        Some((p, ds)) => {
            let (bytes, value, worst) = examples_of(&rig, ds, p, args.examples)?;
            write("examples.bin", &bytes)?;
            let count = value["count"].as_u64().unwrap_or(0);
            let (scale, note) = if worst > 0.0 {
                (
                    worst,
                    format!("the largest error of LBS + helpers over the {count} shipped examples"),
                )
            } else {
                (0.01 * height, "1 % of the mesh height".to_string())
            };
            (value, scale, note, Some((p.clone(), count, ds.example_count())))
        }
    };
    // The page's title: the run folder's name, or the rig file.
    let name = match (is_run(&args.input), args.input.canonicalize()) {
        (true, Ok(p)) => {
            let dir = if p.is_file() { rig::io::atomic::parent_of(&p).to_path_buf() } else { p };
            dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        }
        _ => rig_path.display().to_string(),
    };
    let meta = json!({
        "schema": "helperbones.viewer",
        "version": 1,
        "name": name,
        "rig": "rig.glb",
        "vertex_count": n,
        "height": height,
        "error_scale": scale,
        "error_scale_note": note,
        "examples": examples,
    });
    let text = serde_json::to_string_pretty(&meta).context("viewer.json")?;
    write("viewer.json", text.as_bytes())?;
    staged.commit()?;
    println!(
        "{}: viewer of {} ({} vertices, {} DOFs, {} helpers), {:.2} MB",
        args.out.display(),
        rig_path.display(),
        n,
        rig.skeleton.dof_count(),
        rig.helpers.len(),
        total as f64 / 1e6
    );
    match shipped {
        Some((p, count, all)) => {
            println!("examples: {count} of {all} from {} (examples.bin)", p.display())
        }
        None => println!("examples: none (no dataset: the nearest-example mode is off)"),
    }
    if args.serve {
        serve(&args.out, args.port)
    } else {
        println!(
            "open it through a web server: python3 -m http.server -d {} (then http://localhost:8000/), or pass --serve",
            args.out.display()
        );
        Ok(())
    }
}

/// `examples.bin`, the `examples` object of `viewer.json`, and the largest per-vertex error of
/// `rig` (with its helpers) over the shipped examples.
fn examples_of(
    rig: &Rig,
    ds: &Dataset,
    path: &Path,
    n: usize,
) -> anyhow::Result<(Vec<u8>, serde_json::Value, f64)> {
    if ds.vertex_count() != rig.bind.vertex_count() {
        bail!(
            "{}: {} vertices, the rig has {}: not the rig's dataset",
            path.display(),
            ds.vertex_count(),
            rig.bind.vertex_count()
        );
    }
    if ds.skeleton.dof_names() != rig.skeleton.dof_names() {
        bail!(
            "{}: DOFs {:?}, the rig has {:?}: not the rig's dataset",
            path.display(),
            ds.skeleton.dof_names(),
            rig.skeleton.dof_names()
        );
    }
    let picked = farthest_point_examples(ds, n);
    let i_count = ds.vertex_count();
    let mut bytes = Vec::with_capacity(picked.len() * i_count * 12);
    let mut ws = RigWorkspace::new(rig);
    let mut ours = vec![nalgebra::Vector3::zeros(); i_count];
    let mut worst = 0.0f64;
    for &k in &picked {
        rig.deform(ds.pose(k), &mut ws, &mut ours)?;
        for (i, l) in ours.iter().enumerate() {
            let p = ds.position(k, i);
            worst = worst.max((p - l).norm());
            for c in 0..3 {
                bytes.extend_from_slice(&(p[c] as f32).to_le_bytes());
            }
        }
    }
    let value = json!({
        "file": "examples.bin",
        "count": picked.len(),
        "dataset_count": ds.example_count(),
        "indices": picked,
        "roles": picked.iter().map(|&k| ds.roles[k].as_str()).collect::<Vec<_>>(),
        "poses": picked.iter().map(|&k| ds.pose(k).to_vec()).collect::<Vec<_>>(),
        "layout": "float32 little-endian positions (metres), shape (count, vertex_count, 3), the rig's vertex order",
    });
    Ok((bytes, value, worst))
}

/// Serves `dir` on 127.0.0.1:`port` (GET only, files below `dir` only, one thread per
/// connection) until the process is interrupted.
fn serve(dir: &Path, port: u16) -> anyhow::Result<()> {
    let root = dir.canonicalize().with_context(|| dir.display().to_string())?;
    let listener = std::net::TcpListener::bind(("127.0.0.1", port))
        .with_context(|| format!("--serve: cannot listen on 127.0.0.1:{port}"))?;
    let port = listener.local_addr()?.port();
    println!("serving {} at http://127.0.0.1:{port}/ (Ctrl-C stops)", dir.display());
    std::io::stdout().flush()?;
    for stream in listener.incoming() {
        let Ok(stream) = stream else { continue };
        let root = root.clone();
        std::thread::spawn(move || {
            let _ = respond(stream, &root);
        });
    }
    Ok(())
}

fn respond(mut stream: std::net::TcpStream, root: &Path) -> std::io::Result<()> {
    stream.set_read_timeout(Some(std::time::Duration::from_secs(10)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    reader.by_ref().take(8192).read_line(&mut line)?;
    // Skip the headers.
    loop {
        let mut h = String::new();
        if reader.by_ref().take(8192).read_line(&mut h)? == 0 || h.trim().is_empty() {
            break;
        }
    }
    let mut parts = line.split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let rel = target.split(['?', '#']).next().unwrap_or("").trim_start_matches('/');
    let rel = if rel.is_empty() { "index.html" } else { rel };
    let safe = rel.split('/').all(|s| !s.is_empty() && !s.starts_with('.') && !s.contains('\\'));
    let file = root.join(rel);
    let body = if method == "GET" && safe {
        file.canonicalize()
            .ok()
            .filter(|p| p.starts_with(root) && p.is_file())
            .and_then(|p| std::fs::read(p).ok())
    } else {
        None
    };
    match body {
        Some(b) => {
            let mime = match rel.rsplit('.').next() {
                Some("html") => "text/html; charset=utf-8",
                Some("js") => "text/javascript; charset=utf-8",
                Some("json") => "application/json",
                Some("glb") => "model/gltf-binary",
                _ => "application/octet-stream",
            };
            write!(
                stream,
                "HTTP/1.1 200 OK\r\nContent-Type: {mime}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
                b.len()
            )?;
            stream.write_all(&b)?;
        }
        None => {
            let msg = b"not found\n";
            write!(
                stream,
                "HTTP/1.1 404 Not Found\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                msg.len()
            )?;
            stream.write_all(msg)?;
        }
    }
    stream.flush()
}
