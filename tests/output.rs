//! Readable output (issue #16, item 6): `--quiet` on every command, `run`'s stage lines with
//! their totals when standard error is not a terminal and nothing at all under `--quiet`,
//! lengths in mm, and the scripts that write their results under `out/` (never the tracked
//! `docs/results/` or README.md unless `README=1`).
mod common;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn ok(args: &[&str]) -> Output {
    common::succeeded(common::bin().args(args).output().expect("the binary runs"), args)
}

#[test]
fn every_command_accepts_quiet() {
    for cmd in [
        "inspect",
        "generate",
        "merge",
        "fit",
        "controller",
        "eval",
        "export",
        "run",
        "verify",
        "study",
        "render",
        "view",
        "compare",
        "dataset",
    ] {
        let o = ok(&[cmd, "--quiet", "--help"]);
        assert!(text(&o.stdout).contains("--quiet"), "{cmd} --help: {}", text(&o.stdout));
    }
    // Before the subcommand too (a global flag).
    ok(&["--quiet", "inspect", "--help"]);
}

#[test]
fn run_quiet_is_silent_piped_run_prints_stage_lines_and_lengths_are_in_mm() {
    let t = tempfile::tempdir().unwrap();
    let manifest = t.path().join("reduced.toml");
    std::fs::write(&manifest, common::REDUCED_MANIFEST).unwrap();
    let out = t.path().join("run");
    let (m, o) = (manifest.to_str().unwrap(), out.to_str().unwrap());
    // Every stage but the study, with --quiet: nothing on standard error.
    let stages = "generate,fit,controller,eval,export";
    let q = ok(&["run", m, "--out", o, "--stages", stages, "--quiet"]);
    assert_eq!(text(&q.stderr), "", "--quiet must leave standard error empty");
    let summary = text(&q.stdout);
    assert!(summary.contains(" mm (") && summary.contains("% of the height"), "{summary}");
    // Piped (not a terminal), not quiet: one line per stage start and end with its totals, no
    // bar (no carriage returns or escape codes).
    let p = ok(&["run", m, "--out", o, "--stages", stages]);
    let err = text(&p.stderr);
    assert!(!err.contains('\r') && !err.contains('\x1b'), "{err:?}");
    let lines: Vec<&str> = err.lines().collect();
    for (n, stage) in ["generate", "fit", "controller", "eval", "export"].iter().enumerate() {
        assert!(
            lines.iter().any(|l| l.starts_with(&format!("[{}/5] {stage}", n + 1))),
            "no start line for {stage}: {err}"
        );
        assert!(
            lines.iter().any(|l| l.trim_start().starts_with(&format!("{stage}: up to date"))),
            "no end line for {stage}: {err}"
        );
    }
    assert!(err.contains("[1/5] generate: 36 poses"), "{err}");
    assert!(err.contains("36 poses (24 train, 6 validation, 6 test)"), "{err}");
    assert!(err.contains("held-out RMSE ") && err.contains(" mm ("), "{err}");
    assert!(err.contains("rig.glb, rig.mel, rig.py, rig.controllers.json"), "{err}");
    assert!(lines.len() <= 11, "more than the stage lines: {err}");
    // eval prints mm with units, not metres in scientific notation.
    let rig = out.join("rig/rig.json");
    let e = ok(&[
        "eval",
        rig.to_str().unwrap(),
        out.join("dataset").to_str().unwrap(),
        "--out",
        t.path().join("eval").to_str().unwrap(),
        "--quiet",
    ]);
    let table = text(&e.stdout);
    assert!(table.contains(" mm ") && table.contains(" %"), "{table}");
    assert!(!table.contains("e-"), "{table}");
    assert_eq!(text(&e.stderr), "");
}

/// A copy of the repository's `scripts/` in a temporary "clone" with a README.md and
/// docs/results/, and a stand-in `helperbones` that writes the files a run would.
fn fake_clone() -> (tempfile::TempDir, PathBuf) {
    let t = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir_all(t.path().join("scripts")).unwrap();
    for f in ["demo.sh", "reproduce-dragonleg.sh", "study.sh", "results-to-readme.sh"] {
        std::fs::copy(root.join("scripts").join(f), t.path().join("scripts").join(f)).unwrap();
    }
    std::fs::create_dir_all(t.path().join("docs/results")).unwrap();
    std::fs::write(
        t.path().join("README.md"),
        "x\n<!-- results:demo -->\nold\n<!-- /results:demo -->\n<!-- results:dragonleg -->\nold\n<!-- /results:dragonleg -->\n",
    )
    .unwrap();
    let hb = t.path().join("fake-helperbones");
    std::fs::write(
        &hb,
        r#"#!/usr/bin/env bash
set -eu
out=""; md=""; cmd=$1; shift
while [ $# -gt 0 ]; do
  case "$1" in --out) out=$2; shift;; --report-md) md=$2; shift;; esac; shift
done
if [ -n "$out" ]; then mkdir -p "$out"; echo '{}' > "$out/run.json"; fi
if [ -n "$md" ]; then echo "| new table |" > "$md"; fi
if [ "$cmd" = study ]; then
  mkdir -p "$out/study"
  for f in study.csv study.md study.png study.svg; do echo x > "$out/study/$f"; done
fi
"#,
    )
    .unwrap();
    Command::new("chmod").arg("+x").arg(&hb).status().unwrap();
    (t, hb)
}

/// Every file under `dir` (relative paths, sorted), with its bytes.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn script(clone: &Path, hb: &Path, name: &str, env: &[(&str, &str)]) -> String {
    let mut c = Command::new("bash");
    c.arg(clone.join("scripts").join(name)).env("HB", hb).env("SKIP_BUILD", "1");
    for k in ["README", "OUT", "MANIFEST", "VERIFY"] {
        c.env_remove(k);
    }
    c.envs(env.iter().copied());
    let o = c.output().unwrap();
    assert!(o.status.success(), "{name}: {}{}", text(&o.stdout), text(&o.stderr));
    text(&o.stdout)
}

#[test]
fn scripts_write_under_out_unless_readme_is_set() {
    let (t, hb) = fake_clone();
    let clone = t.path();
    let before: Vec<_> = tree(clone);
    let demo = script(clone, &hb, "demo.sh", &[]);
    assert!(demo.lines().next().unwrap().contains("expected duration"), "{demo}");
    script(clone, &hb, "reproduce-dragonleg.sh", &[]);
    script(clone, &hb, "study.sh", &[]);
    // Outside out/ nothing changed (what a fresh clone's `git status` would show).
    let after: Vec<_> = tree(clone).into_iter().filter(|(p, _)| !p.starts_with("out/")).collect();
    assert_eq!(after, before, "a script wrote outside out/");
    assert!(clone.join("out/demo/demo.md").is_file());
    assert!(clone.join("out/dragonleg/dragonleg.md").is_file());
    assert!(clone.join("out/dragonleg/study/study.png").is_file());
    // README=1: the tracked results and the README's table are updated.
    script(clone, &hb, "demo.sh", &[("README", "1")]);
    script(clone, &hb, "study.sh", &[("README", "1")]);
    assert_eq!(
        std::fs::read_to_string(clone.join("docs/results/demo.md")).unwrap(),
        "| new table |\n"
    );
    assert!(clone.join("docs/results/study.png").is_file());
    let readme = std::fs::read_to_string(clone.join("README.md")).unwrap();
    assert!(
        readme.contains("<!-- results:demo -->\n| new table |\n<!-- /results:demo -->"),
        "{readme}"
    );
}
