//! `helperbones`: build helper bone rigs from examples (Mukai 2015). A thin CLI over the `rig`,
//! `generator` and `fitter` crates; each subcommand lives in `src/cmd/NAME.rs`.
use clap::{Parser, Subcommand};

mod cmd;

/// `--version`: the tool version and the build identity of the sources (see
/// `helperbones::build_info`).
const VERSION: &str =
    concat!(env!("CARGO_PKG_VERSION"), " (build ", env!("HELPERBONES_SOURCE_ID"), ")");

/// Build helper bone rigs from examples.
///
/// Every command that takes --threads follows one rule: absent or 0 means all cores, more than
/// the machine has is clamped (with a warning); results never depend on it. Outputs are written
/// to exclusive temporary names and renamed when complete; an output folder holding files this
/// program did not write is refused.
#[derive(Parser, Debug)]
#[command(name = "helperbones", version = VERSION, about, long_about = None)]
struct Cli {
    /// No progress bars or progress lines on standard error (every command; warnings and the
    /// error line still print, results still go to standard output).
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print the summary of a dataset, a mesh sequence (OBJ + NPY), a rig or a point cache.
    Inspect(cmd::inspect::Args),
    /// Generate examples: sample the DOFs and solve the FEM muscle model per pose.
    Generate(cmd::generate::Args),
    /// A dataset from your own examples: a skinned glTF, poses.csv and a point cache (PC2/MDD/NPY).
    Dataset(cmd::dataset::Args),
    /// Join the shard folders of `generate --shard i/n` into the dataset.
    Merge(cmd::merge::Args),
    /// Fit skinning weights and helper bones to a dataset, or decompose a mesh sequence.
    Fit(cmd::fit::Args),
    /// Build the helper bone controllers (sparse quadratic, LASSO) of a `fit` result.
    Controller(cmd::controller::Args),
    /// Evaluate a rig on the held-out test examples of a dataset.
    Eval(cmd::eval::Args),
    /// Distance between the shapes of two datasets of the same poses (RMSE, p95, max).
    Compare(cmd::compare::Args),
    /// Export a rig as glTF 2.0 and/or Maya MEL.
    Export(cmd::export::Args),
    /// Run the pipeline (pipeline.toml): every stage, cached by the hash of its config and inputs.
    Run(cmd::run::Args),
    /// Redo a recorded run (run.json) in a temporary folder and check every hash.
    Verify(cmd::verify::Args),
    /// Error against the number of training examples, per helper count: CSV + PNG + SVG.
    Study(cmd::study::Args),
    /// Picture of the bulge: bind pose + poses along a DOF, FEM shape vs plain LBS (PNG).
    Render(cmd::render::Args),
    /// Write a browser viewer of a rig (sliders, helpers live, nearest example, error colours).
    View(cmd::view::Args),
}

fn main() {
    let cli = Cli::parse();
    helperbones::output::set_quiet(cli.quiet);
    let result = match cli.command {
        Command::Inspect(a) => cmd::inspect::run(a),
        Command::Generate(a) => cmd::generate::run(a),
        Command::Merge(a) => cmd::merge::run(a),
        Command::Dataset(a) => cmd::dataset::run(a),
        Command::Fit(a) => cmd::fit::run(a),
        Command::Controller(a) => cmd::controller::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Compare(a) => cmd::compare::run(a),
        Command::Export(a) => cmd::export::run(a),
        Command::Run(a) => cmd::run::run(a),
        Command::Verify(a) => cmd::verify::run(a),
        Command::Study(a) => cmd::study::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::View(a) => cmd::view::run(a),
    };
    if let Err(e) = result {
        eprintln!("error: {}", error_line(&e));
        std::process::exit(2);
    }
}

/// The error and its causes on one line, each cause once: a cause whose text the message already
/// ends with (errors that print their source in their own Display) is not repeated.
fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.ends_with(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}
