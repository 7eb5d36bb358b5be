//! One module per subcommand: `Args` (clap derive) and `run`.
pub mod controller;
pub mod eval;
pub mod export;
pub mod fit;
pub mod generate;
pub mod inspect;
pub mod merge;
pub mod render;
pub mod run;
pub mod study;
pub mod verify;

/// Runs `f` on a rayon pool of `threads` workers (all cores when `None`); `--threads 0` is an
/// error. The commands' results never depend on the count.
pub fn in_pool<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> anyhow::Result<T> + Send,
) -> anyhow::Result<T> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        if n == 0 {
            anyhow::bail!("--threads must be at least 1");
        }
        builder = builder.num_threads(n);
    }
    let pool = anyhow::Context::context(builder.build(), "building the thread pool")?;
    pool.install(f)
}
