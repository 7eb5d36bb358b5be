//! Helpers shared by the end-to-end tests.
#![allow(dead_code)]
use generator::config::GeneratorConfig;

/// The rig crate's test fixtures (a small dataset, a cylinder, a two-joint skeleton).
#[path = "../../rig/tests/common/mod.rs"]
pub mod rigcommon;

/// The `helperbones` binary under test.
pub fn bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_helperbones"))
}

/// `out` of `helperbones args`, asserted to have succeeded (the panic shows both streams).
pub fn succeeded(out: std::process::Output, args: &[&str]) -> std::process::Output {
    assert!(
        out.status.success(),
        "helperbones {args:?} failed ({:?}):\n{}\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A run folder's `run.json`.
pub fn run_record(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap()
}

/// The reduced DragonLeg of the generator tests: a coarse surface (19 rings of 12 vertices),
/// sparse bone points, and a 3 x 2 x 1 x 4 x 1 grid (24 training poses, 10 % validation and
/// 10 % test: 28 poses), in chunks of `chunk` poses.
pub fn reduced_dragonleg(chunk: usize) -> GeneratorConfig {
    let mut cfg = GeneratorConfig::default();
    cfg.surface.rings = 19;
    cfg.surface.ring_vertices = 12;
    cfg.meshing.bone_point_spacing = 0.08;
    for (d, n) in cfg.dofs.iter_mut().zip([3, 2, 1, 4, 1]) {
        d.samples = n;
    }
    cfg.sampling.validation_fraction = 0.1;
    cfg.sampling.test_fraction = 0.1;
    cfg.sampling.chunk = chunk;
    cfg
}

/// The reduced manifest of the pipeline tests: a coarse surface, 24 Latin-hypercube poses (+ 6
/// validation, 6 test), 2 helpers, few iterations, a small study.
pub const REDUCED_MANIFEST: &str = r#"
# A reduced DragonLeg: a coarse surface, 24 Latin-hypercube poses (+ 6 validation, 6 test).
[generator.surface]
rings = 17
ring_vertices = 10
[generator.sampling]
mode = "lhs"
poses = 24
validation_fraction = 0.25
test_fraction = 0.25
chunk = 6
[generator.solver]
tolerance = 1e-4
[fitter]
helpers = 2
iterations = 4
[controller]
path_length = 10
[export.glb]
clip_frames = 5
[study]
enabled = true
examples = [8, 24]
helpers = [0, 1]
"#;

/// [`REDUCED_MANIFEST`] without its `[study]` table (a run of generate, fit, controller, eval and
/// export only).
pub fn reduced_manifest_without_study() -> &'static str {
    REDUCED_MANIFEST.split("[study]").next().expect("split yields a first part")
}

/// Runs `cmd` and asserts that it succeeded (the panic shows both streams); its stdout.
pub fn ok(cmd: &mut std::process::Command, what: &str) -> String {
    let o = cmd.output().unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{what} failed ({:?}):\n{out}\n{err}", o.status.code());
    out.into_owned()
}

/// `pipeline.toml` with its 6,750-pose grid replaced by 40 Latin-hypercube training poses (+ 8
/// validation, 8 test), written to `dir/dragonleg-lhs40.toml`: the default rig, quickly.
pub fn dragonleg_lhs40_manifest(dir: &std::path::Path) -> std::path::PathBuf {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut m: toml::Table =
        std::fs::read_to_string(root.join("pipeline.toml")).unwrap().parse().unwrap();
    let generator = m.entry("generator").or_insert(toml::Table::new().into());
    let sampling: toml::Table = toml::toml! {
        mode = "lhs"
        poses = 40
        validation_fraction = 0.2
        test_fraction = 0.2
        chunk = 10
    };
    generator.as_table_mut().unwrap().insert("sampling".into(), sampling.into());
    let manifest = dir.join("dragonleg-lhs40.toml");
    std::fs::write(&manifest, toml::to_string(&m).unwrap()).unwrap();
    manifest
}

/// A user's mesh through the CLI as a user runs it: `generate --mesh MESH` with `joint.rotateX`
/// within +-60 degrees (16 Latin-hypercube poses + 4 validation + 4 test, no muscles), `fit
/// --helpers 2`, `controller`, in `dir/{dataset, fit, rig}`; returns those three folders.
pub fn rig_of_user_mesh(
    dir: &std::path::Path,
    mesh: &std::path::Path,
    joint: &str,
) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    use generator::config::DofDesc;
    let mut cfg = GeneratorConfig {
        dofs: vec![DofDesc {
            joint: joint.into(),
            channel: "rotateX".into(),
            lower: -60.0,
            upper: 60.0,
            samples: 5,
        }],
        ..Default::default()
    };
    cfg.muscles.clear();
    cfg.meshing.bone_point_spacing = 0.08;
    cfg.sampling.validation_fraction = 0.25;
    cfg.sampling.test_fraction = 0.25;
    cfg.sampling.chunk = 4;
    let config = dir.join("limb.toml");
    std::fs::write(&config, toml::to_string(&cfg).unwrap()).unwrap();
    let (ds, fit, rig) = (dir.join("dataset"), dir.join("fit"), dir.join("rig"));
    let name = mesh.file_name().unwrap().to_string_lossy().into_owned();
    ok(
        bin()
            .args(["generate", "--quiet", "--poses", "16", "--config"])
            .arg(&config)
            .arg("--mesh")
            .arg(mesh)
            .arg("--out")
            .arg(&ds),
        &format!("helperbones generate --mesh {name}"),
    );
    ok(
        bin().arg("fit").arg(&ds).arg("--out").arg(&fit).args(["--helpers", "2"]),
        "helperbones fit",
    );
    ok(
        bin().arg("controller").arg(&ds).arg("--fit").arg(&fit).arg("--out").arg(&rig),
        "helperbones controller",
    );
    (ds, fit, rig)
}
