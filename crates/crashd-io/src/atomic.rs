//! Atomic writes: every file this crate writes goes to a temporary sibling first and is renamed into place,
//! so a crash never leaves a half-written label, point cloud or pickle behind.

use std::io::Write;
use std::path::Path;

use crate::IoError;

/// Writes `bytes` to `path` atomically (temp file in the same directory, fsync, rename). Creates parent folders.
///
/// # Errors
/// [`IoError::Os`] when the folder cannot be created or the file cannot be written or renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(|e| IoError::os(&dir, e))?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    // pid + counter keeps concurrent writers (threads or processes) from sharing a temp name.
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{name}.tmp.{}.{n}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(IoError::os(path, e));
    }
    Ok(())
}

/// Whether `name` is the name of a temporary file of [`write_atomic`] (`.<name>.tmp.<pid>.<n>`): what a writer
/// killed between the write and the rename leaves behind.
#[must_use]
pub fn is_temp_name(name: &str) -> bool {
    let Some(rest) = name.strip_prefix('.') else { return false };
    let mut parts = rest.rsplitn(3, '.');
    let (Some(n), Some(pid), Some(head)) = (parts.next(), parts.next(), parts.next()) else { return false };
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    digits(n) && digits(pid) && head.len() > ".tmp".len() && head.ends_with(".tmp")
}

/// Entries a walk of [`find_temp_files`] looks at, at most (a bound on the time spent in a huge tree).
pub const TEMP_WALK_MAX_ENTRIES: usize = 4_000_000;

/// The temporary files of [`write_atomic`] ([`is_temp_name`]) under `root`, down to `max_depth` folder levels
/// (`0`: `root` itself only), sorted. Symbolic links are not followed; folders that cannot be listed are skipped,
/// and the walk stops after [`TEMP_WALK_MAX_ENTRIES`] entries.
#[must_use]
pub fn find_temp_files(root: &Path, max_depth: usize) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut seen = 0usize;
    let mut stack = vec![(root.to_path_buf(), 0usize)];
    while let Some((dir, depth)) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&dir) else { continue };
        for entry in rd.flatten() {
            seen += 1;
            if seen > TEMP_WALK_MAX_ENTRIES {
                out.sort();
                return out;
            }
            let Ok(kind) = entry.file_type() else { continue };
            if kind.is_dir() {
                if depth < max_depth {
                    stack.push((entry.path(), depth + 1));
                }
            } else if kind.is_file() && entry.file_name().to_str().is_some_and(is_temp_name) {
                out.push(entry.path());
            }
        }
    }
    out.sort();
    out
}

/// Removes the temporary files of interrupted [`write_atomic`]s under `root` ([`find_temp_files`]); returns how
/// many were removed.
///
/// # Errors
/// [`IoError::Os`] naming the first file that could not be removed.
pub fn remove_temp_files(root: &Path, max_depth: usize) -> Result<usize, IoError> {
    let found = find_temp_files(root, max_depth);
    for p in &found {
        match std::fs::remove_file(p) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(IoError::Os { path: p.clone(), source: e }),
        }
    }
    Ok(found.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn check(name: &str, temp: bool) {
        assert_eq!(is_temp_name(name), temp, "{name}");
    }

    #[test]
    fn temp_names_are_recognised() {
        check(".000001.bin.tmp.4242.17", true);
        check(".vfield-manifest.json.tmp.1.0", true);
        check("000001.bin", false);
        check(".000001.bin.tmp.4242", false);
        check(".000001.bin.tmp.x.1", false);
        check(".tmp.1.2", false);
        check("000001.bin.tmp.1.2", false);
        check(".hidden", false);
    }

    #[test]
    fn a_killed_write_leaves_a_temp_file_that_is_found_and_removed() {
        let dir = tempfile::tempdir().unwrap();
        let deep = dir.path().join("a/b");
        write_atomic(&deep.join("x.txt"), b"x").unwrap();
        // what a writer killed before its rename leaves
        std::fs::write(deep.join(".y.txt.tmp.99.3"), b"half").unwrap();
        std::fs::write(dir.path().join(".z.bin.tmp.1.0"), b"half").unwrap();
        assert_eq!(find_temp_files(dir.path(), 0), [dir.path().join(".z.bin.tmp.1.0")]);
        assert_eq!(find_temp_files(dir.path(), 2).len(), 2);
        assert_eq!(remove_temp_files(dir.path(), 2).unwrap(), 2);
        assert!(find_temp_files(dir.path(), 5).is_empty());
        assert_eq!(std::fs::read(deep.join("x.txt")).unwrap(), b"x", "the finished file stays");
    }
}
