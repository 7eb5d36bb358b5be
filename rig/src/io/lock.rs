//! Exclusive locks on the folders a run writes (portable: `fs4`, flock on Unix, LockFileEx on
//! Windows), so two processes never write one output.
//!
//! The lock is a file `NAME` inside the folder it guards (a work folder's `.lock`, a run
//! folder's `.cache/lock`); the holder writes its process id and host into it, so the second
//! process can say who holds it. The OS releases the lock when the holder ends, also by
//! SIGKILL; the file itself stays (it is the folder's own, and holds no data).
use crate::error::FormatError;
use fs4::{FileExt, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// A held lock; released on drop.
#[derive(Debug)]
pub struct DirLock {
    file: std::fs::File,
    path: PathBuf,
}

impl DirLock {
    /// Takes the lock file `path` (created if missing) without waiting. `what` names the
    /// guarded folder in the error, e.g. "run folder out/demo".
    pub fn acquire(path: &Path, what: &str) -> Result<DirLock, FormatError> {
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(|e| FormatError::io(path, e))?;
        match FileExt::try_lock(&file) {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let who = if holder.is_empty() {
                    "another helperbones process".to_string()
                } else {
                    format!("another helperbones process ({holder})")
                };
                return Err(FormatError::field(
                    path,
                    "lock",
                    format!("the {what} is in use by {who}; wait for it to finish"),
                ));
            }
            Err(TryLockError::Error(e)) => return Err(FormatError::io(path, e)),
        }
        let me = format!("pid {} on {}", std::process::id(), crate::io::atomic::host_name());
        let _ = file.set_len(0);
        let _ = file.rewind();
        let _ = file.write_all(me.as_bytes());
        let _ = file.flush();
        Ok(DirLock { file, path: path.to_path_buf() })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = self.file.set_len(0);
        let _ = FileExt::unlock(&self.file);
    }
}

/// Bytes available to this user on the file system that holds `path`.
pub fn free_bytes(path: &Path) -> Result<u64, FormatError> {
    fs4::available_space(path).map_err(|e| FormatError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_names_the_holder() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(".lock");
        let held = DirLock::acquire(&p, "work folder x").unwrap();
        let e = DirLock::acquire(&p, "work folder x").unwrap_err().to_string();
        assert!(
            e.contains("the work folder x is in use by another helperbones process (pid "),
            "{e}"
        );
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        drop(held);
        DirLock::acquire(&p, "work folder x").unwrap();
        assert!(free_bytes(dir.path()).unwrap() > 0);
    }
}
