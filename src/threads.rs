//! The worker-thread rule of every command: `--threads` absent or 0 means all cores; more than
//! the machine has is clamped to its core count, with a warning. Results never depend on it.

/// Cores of this machine (1 if it cannot be told).
pub fn available() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// The thread count `--threads` asks for under the rule above, and the warning to print when
/// it was clamped.
pub fn resolve(threads: Option<usize>) -> (usize, Option<String>) {
    let cores = available();
    match threads {
        None | Some(0) => (cores, None),
        Some(n) if n > cores => {
            (cores, Some(format!("--threads {n}: this machine has {cores} cores; using {cores}")))
        }
        Some(n) => (n, None),
    }
}

/// Builds the rayon pool for `threads` (see the module doc), printing the clamp warning.
pub fn pool(threads: Option<usize>) -> anyhow::Result<rayon::ThreadPool> {
    let (n, warning) = resolve(threads);
    if let Some(w) = warning {
        eprintln!("warning: {w}");
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .map_err(|e| anyhow::anyhow!("starting {n} worker threads: {e}"))
}

/// Runs `f` on the pool of [`pool`].
pub fn in_pool<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> anyhow::Result<T> + Send,
) -> anyhow::Result<T> {
    pool(threads)?.install(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_and_absent_mean_all_cores_and_too_many_is_clamped() {
        let cores = available();
        assert_eq!(resolve(None), (cores, None));
        assert_eq!(resolve(Some(0)), (cores, None));
        assert_eq!(resolve(Some(1)), (1, None));
        let (n, w) = resolve(Some(100_000));
        assert_eq!(n, cores);
        assert!(w.unwrap().contains("--threads 100000: this machine has"));
    }
}
