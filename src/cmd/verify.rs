//! `helperbones verify run.json`: redo a recorded run from scratch in a temporary folder and check
//! every hash. Exits 0 when everything matches, 1 when something differs, 2 on an error.
use helperbones::pipeline::verify::verify;
use std::path::PathBuf;

/// Arguments of `helperbones verify`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The run record written by `helperbones run`.
    pub run_json: PathBuf,
    /// Worker threads for the redo: absent or 0 = all cores; more than the machine has is
    /// clamped.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Redo into this folder and keep it (default: a temporary folder, removed afterwards).
    #[arg(long)]
    pub keep: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let report = verify(&args.run_json, args.threads, args.keep.as_deref(), true)?;
    for (path, problem) in &report.changed_inputs {
        println!("input changed: {path}: {problem}");
    }
    for (path, problem) in &report.on_disk {
        println!("output changed on disk: {path}: {problem}");
    }
    for (path, recorded, redone) in &report.mismatches {
        println!("output differs: {path}: recorded {recorded}, redone {redone}");
    }
    for path in &report.volatile {
        println!("not compared (carries timings): {path}");
    }
    if !report.mismatches.is_empty() {
        // Outputs made by other code or other SIMD kernels differ for that reason alone.
        let show = |b: &Option<rig::io::chunks::BuildInfo>| {
            b.as_ref()
                .map_or("not recorded (an older build)".into(), helperbones::build_info::describe)
        };
        println!("recorded run: {}", show(&report.recorded_build));
        println!("this redo:    {}", show(&report.this_build));
    }
    if report.passed() {
        println!("verify: passed: {} outputs identical ({:.1} s)", report.matched, report.seconds);
        Ok(())
    } else {
        println!(
            "verify: FAILED: {} inputs changed, {} outputs changed on disk, {} outputs differ, {} identical",
            report.changed_inputs.len(),
            report.on_disk.len(),
            report.mismatches.len(),
            report.matched
        );
        std::process::exit(1);
    }
}
