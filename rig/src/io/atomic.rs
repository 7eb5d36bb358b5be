//! Atomic writes (exclusive temporary name, fsync, rename) and sha256 hashing.
//!
//! Every file this program writes is first written to a temporary file created *exclusively*
//! (`O_CREAT | O_EXCL`, so a planted file or symlink of that name is never opened, let alone
//! followed) in the target's folder, under an unpredictable name of the form
//! `.NAME.hbtmp.PID.HOST.RANDOM`; it is fsynced and renamed over the target only when complete
//! (a rename replaces a symlink at the target, it never writes through it). On failure the
//! temporary file is removed and the target is untouched. The process id and host in the name
//! let a later run tell a temporary of a dead process (SIGKILL, power loss) from one still being
//! written: [`remove_stale_temps`] removes the former, and only those. It is called once per
//! output folder by the command writing there (`StagedDir::new`, `export`, `render`), not per
//! file: a work folder's chunk writes would list the folder a hundred times.
use crate::error::FormatError;
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The tag that marks this program's temporary files and folders.
pub const TEMP_TAG: &str = "hbtmp";

/// This machine's host name as it appears in temporary names (`.` and `/` replaced by `_`).
pub fn host_name() -> String {
    #[cfg(unix)]
    let host = rustix::system::uname().nodename().to_string_lossy().into_owned();
    #[cfg(not(unix))]
    let host = std::env::var("COMPUTERNAME").unwrap_or_else(|_| "localhost".into());
    host.chars().map(|c| if c == '.' || c == '/' || c == '\\' { '_' } else { c }).collect()
}

/// The prefix of this process's temporaries for the target name `name`:
/// `.NAME.hbtmp.PID.HOST.` (a random suffix follows).
pub fn temp_prefix(name: &str) -> String {
    format!(".{name}.{TEMP_TAG}.{}.{}.", std::process::id(), host_name())
}

/// The folder `path` is written in (`.` for a bare file name).
pub fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

fn file_name_of(path: &Path) -> Result<String, FormatError> {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| FormatError::field(path, "path", "names no file"))
}

/// The owner of a temporary named by [`temp_prefix`]: `(pid, host)`, or `None` for any other
/// name.
pub fn temp_owner(name: &str) -> Option<(u32, String)> {
    let at = name.find(&format!(".{TEMP_TAG}."))?;
    if !name.starts_with('.') {
        return None;
    }
    let rest = &name[at + TEMP_TAG.len() + 2..];
    let (pid, rest) = rest.split_once('.')?;
    let pid: u32 = pid.parse().ok()?;
    let (host, random) = rest.rsplit_once('.')?;
    if host.is_empty() || random.is_empty() {
        return None;
    }
    Some((pid, host.to_string()))
}

/// True if the process `pid` of this machine is alive (or cannot be told: then it counts as
/// alive, so its files are kept).
pub fn process_alive(pid: u32) -> bool {
    #[cfg(unix)]
    {
        let Some(p) = rustix::process::Pid::from_raw(pid as i32) else { return true };
        match rustix::process::test_kill_process(p) {
            Ok(()) => true,
            Err(e) => e != rustix::io::Errno::SRCH,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
        true
    }
}

/// Removes, from the folder `dir`, the temporaries (files or folders named by [`temp_prefix`])
/// that a process of this host left behind and that is no longer running; returns what was
/// removed. Temporaries of live processes, of other hosts (a shared file system) and every other
/// entry are left alone. A folder that cannot be listed removes nothing.
pub fn remove_stale_temps(dir: &Path) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else { return removed };
    let host = host_name();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some((pid, h)) = temp_owner(&name) else { continue };
        if h != host || pid == std::process::id() || process_alive(pid) {
            continue;
        }
        let p = e.path();
        let gone = match e.file_type() {
            Ok(t) if t.is_dir() => std::fs::remove_dir_all(&p),
            _ => std::fs::remove_file(&p),
        };
        if gone.is_ok() {
            removed.push(p);
        }
    }
    removed
}

/// A builder of exclusive temporary files or folders whose final permissions are what
/// `File::create` and `create_dir` give (`0o666` and `0o777` less the umask), instead of
/// tempfile's owner-only `0o600`/`0o700`: outputs are as readable as any file the user makes.
/// Creation stays exclusive (`O_EXCL`).
pub fn plain_temp_builder(name_prefix: &str, dir: bool) -> tempfile::Builder<'_, 'static> {
    let mut b = tempfile::Builder::new();
    b.prefix(name_prefix).rand_bytes(8);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        b.permissions(std::fs::Permissions::from_mode(if dir { 0o777 } else { 0o666 }));
    }
    #[cfg(not(unix))]
    let _ = dir;
    b
}

/// Writes `bytes` to `path` through an exclusive temporary file that is renamed when complete;
/// on failure the temporary file is removed and `path` is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    write_atomic_with(path, |f| f.write_all(bytes))
}

/// Like [`write_atomic`], with a closure that streams into the file.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> Result<(), FormatError> {
    let name = file_name_of(path)?;
    let dir = parent_of(path);
    let prefix = temp_prefix(&name);
    let tmp = plain_temp_builder(&prefix, false)
        .tempfile_in(dir)
        .map_err(|e| FormatError::io(path, e))?;
    let (file, tmp_path) = tmp.into_parts();
    let result = (|| {
        let mut w = std::io::BufWriter::new(file);
        fill(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        tmp_path.persist(path).map_err(|e| e.error)
    })();
    // `tmp_path` removes the temporary file on drop if it was not persisted.
    result.map_err(|e| FormatError::io(path, e))
}

/// True if `rel` (a path read from a record: `/`-separated) is relative and made only of normal
/// components, so `dir.join(rel)` stays inside `dir`: no root, drive or prefix, no `..`, no
/// `.`, no empty component, no backslash.
pub fn is_safe_relative(rel: &str) -> bool {
    !rel.is_empty()
        && !rel.contains('\\')
        && !rel.contains(':')
        && rel.split('/').all(|c| !c.is_empty() && c != "." && c != "..")
        && Path::new(rel).components().all(|c| matches!(c, std::path::Component::Normal(_)))
}

/// Lower-case hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Lower-case hex sha256 of the regular file at `path`.
pub fn sha256_file(path: &Path) -> Result<String, FormatError> {
    use std::io::Read;
    let (f, len) = crate::io::input::open_input(path)?;
    let mut h = Sha256::new();
    std::io::copy(&mut f.take(len), &mut h).map_err(|e| FormatError::io(path, e))?;
    Ok(hex::encode(h.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[cfg(unix)]
    #[test]
    fn atomic_writes_get_the_umask_permissions_of_a_plain_file() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let plain = dir.path().join("plain");
        std::fs::File::create(&plain).unwrap();
        let ours = dir.path().join("ours");
        write_atomic(&ours, b"x").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(
            mode(&ours),
            mode(&plain),
            "written {:o}, File::create {:o}",
            mode(&ours),
            mode(&plain)
        );
        let sub = plain_temp_builder("d", true).tempdir_in(dir.path()).unwrap();
        std::fs::create_dir(dir.path().join("plain_dir")).unwrap();
        assert_eq!(mode(sub.path()), mode(&dir.path().join("plain_dir")));
    }

    #[test]
    fn atomic_write_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        write_atomic(&p, b"hello").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"hello");
        assert_eq!(entries(dir.path()), ["a.bin"]);
        let bad = dir.path().join("missing").join("b.bin");
        assert!(write_atomic(&bad, b"x").is_err());
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
    }

    #[cfg(unix)]
    #[test]
    fn planted_symlinks_are_never_followed() {
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim.txt");
        std::fs::write(&victim, b"precious").unwrap();
        // The predictable temporary name of earlier versions, and the target itself.
        std::os::unix::fs::symlink(&victim, dir.path().join(".rig.glb.tmp")).unwrap();
        let target = dir.path().join("rig.glb");
        std::os::unix::fs::symlink(&victim, &target).unwrap();
        write_atomic(&target, b"new").unwrap();
        assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
        assert!(!std::fs::symlink_metadata(&target).unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
    }

    #[test]
    fn only_plain_relative_paths_are_safe() {
        for ok in ["a", "fit/rig.json", ".cache/x.json", "a..b"] {
            assert!(is_safe_relative(ok), "{ok}");
        }
        for bad in
            ["", "/etc/passwd", "../x", "a/../../b", "a//b", "./a", "a/", "C:\\x", "a\\..\\b"]
        {
            assert!(!is_safe_relative(bad), "{bad}");
        }
    }

    #[test]
    fn temp_names_carry_their_owner() {
        let name = format!("{}Ab12Cd34", temp_prefix("shapes.exr"));
        assert_eq!(temp_owner(&name), Some((std::process::id(), host_name())));
        assert_eq!(temp_owner(".shapes.exr.tmp"), None);
        assert_eq!(temp_owner("shapes.exr"), None);
        assert_eq!(temp_owner(".x.hbtmp.notapid.host.r"), None);
    }

    #[cfg(unix)]
    #[test]
    fn stale_temps_of_dead_processes_are_removed_and_only_those() {
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let host = host_name();
        let stale_file = format!(".a.bin.{TEMP_TAG}.{dead}.{host}.r1");
        let stale_dir = format!(".ds.{TEMP_TAG}.{dead}.{host}.r2");
        let live = format!(".b.bin.{TEMP_TAG}.{}.{host}.r3", std::process::id());
        let other_host = format!(".c.bin.{TEMP_TAG}.{dead}.elsewhere.r4");
        std::fs::write(dir.path().join(&stale_file), b"x").unwrap();
        std::fs::create_dir(dir.path().join(&stale_dir)).unwrap();
        std::fs::write(dir.path().join(&stale_dir).join("f"), b"x").unwrap();
        std::fs::write(dir.path().join(&live), b"x").unwrap();
        std::fs::write(dir.path().join(&other_host), b"x").unwrap();
        std::fs::write(dir.path().join("user.txt"), b"x").unwrap();
        std::fs::write(dir.path().join(".user.tmp"), b"x").unwrap();
        let removed = remove_stale_temps(dir.path());
        assert_eq!(removed.len(), 2, "{removed:?}");
        let mut want = vec![live, other_host, ".user.tmp".to_string(), "user.txt".to_string()];
        want.sort();
        assert_eq!(entries(dir.path()), want);
    }
}
