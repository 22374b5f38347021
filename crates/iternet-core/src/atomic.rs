//! Atomic file output: write to a temporary file beside the target, then rename.
//!
//! A killed process or a failed writer therefore never leaves a partial file under the final
//! name, and a rerun that checks for the final name can safely skip finished work.

use crate::error::{CoreError, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The temporary path used while `path` is being written (same directory, hidden, unique per
/// process so that concurrent shards never share one).
pub fn temp_path_for(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = format!(".{name}.{}.tmp", std::process::id());
    path.with_file_name(tmp)
}

/// Writes `path` atomically: `write` receives a buffered writer on a temporary file; on
/// success the file is flushed, synced and renamed to `path`; on any error the temporary file
/// is removed and `path` is left untouched. Parent directories are created.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<()>,
{
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| CoreError::io(parent, e))?;
    }
    let tmp = temp_path_for(path);
    let result = (|| {
        let file = File::create(&tmp).map_err(|e| CoreError::io(&tmp, e))?;
        let mut writer = BufWriter::new(file);
        write(&mut writer)?;
        writer.flush().map_err(|e| CoreError::io(&tmp, e))?;
        let file = writer
            .into_inner()
            .map_err(|e| CoreError::io(&tmp, e.into_error()))?;
        file.sync_all().map_err(|e| CoreError::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| CoreError::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes bytes atomically (see [`write_atomic`]).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| {
        w.write_all(bytes).map_err(|e| CoreError::io(path, e))
    })
}

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json_atomic<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|e| CoreError::Json {
        path: path.to_path_buf(),
        cause: e,
    })?;
    write_bytes_atomic(path, &bytes)
}

/// Reads and parses a JSON file, naming the file in any error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).map_err(|e| CoreError::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| CoreError::Json {
        path: path.to_path_buf(),
        cause: e,
    })
}

/// Whether process `pid` is alive: `/proc/<pid>` exists. Where `/proc` is not mounted (not
/// Linux), every process counts as alive, so nothing is ever removed as stale.
pub fn process_alive(pid: u32) -> bool {
    !Path::new("/proc/self").exists() || Path::new("/proc").join(pid.to_string()).exists()
}

/// The name and owning process of a temporary written by this project: `.NAME.<pid>.tmp` (a
/// file being written by [`write_atomic`]) or `.NAME.tmp-<pid>` (an output directory being
/// assembled). `None` for any other file name.
pub fn parse_temporary(file_name: &str) -> Option<(&str, u32)> {
    let rest = file_name.strip_prefix('.')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if let Some(body) = rest.strip_suffix(".tmp")
        && let Some((name, pid)) = body.rsplit_once('.')
        && digits(pid)
        && !name.is_empty()
    {
        return Some((name, pid.parse().ok()?));
    }
    let (name, pid) = rest.rsplit_once(".tmp-")?;
    (digits(pid) && !name.is_empty()).then_some(())?;
    Some((name, pid.parse().ok()?))
}

/// Removes the stale temporaries in `dir` (not recursive): files and directories named as in
/// [`parse_temporary`] whose process is no longer alive ([`process_alive`]) — left behind by
/// a killed run. A live process's temporaries, this process's own and every other file are
/// kept. With `name`, only temporaries of that name (or of `name-…`) are considered. Returns
/// the paths removed; a missing `dir` is not an error.
pub fn remove_stale_temporaries(dir: &Path, name: Option<&str>) -> Result<Vec<PathBuf>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(CoreError::io(dir, e)),
    };
    let own = std::process::id();
    let mut removed = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| CoreError::io(dir, e))?;
        let file_name = entry.file_name().to_string_lossy().into_owned();
        let Some((tmp_name, pid)) = parse_temporary(&file_name) else {
            continue;
        };
        if let Some(n) = name
            && tmp_name != n
            && !tmp_name.starts_with(&format!("{n}-"))
        {
            continue;
        }
        if pid == own || process_alive(pid) {
            continue;
        }
        let path = entry.path();
        let kind = entry.file_type().map_err(|e| CoreError::io(&path, e))?;
        let result = if kind.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        match result {
            Ok(()) => removed.push(path),
            // Removed concurrently by another rerun.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(CoreError::io(&path, e)),
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pid that is not running: above the kernel's maximum.
    const DEAD_PID: u32 = 4_194_305;

    #[test]
    fn temporary_names_are_parsed() {
        assert_eq!(
            parse_temporary(".gt_points.ply.123.tmp"),
            Some(("gt_points.ply", 123))
        );
        assert_eq!(parse_temporary(".room.tmp-77"), Some(("room", 77)));
        assert_eq!(
            parse_temporary(".room-dataset.tmp-77"),
            Some(("room-dataset", 77))
        );
        assert_eq!(parse_temporary("gt_points.ply"), None);
        assert_eq!(parse_temporary(".notes.tmp"), None);
        assert_eq!(parse_temporary(".x.tmp-abc"), None);
    }

    #[test]
    fn stale_temporaries_are_removed_live_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let stale_file = d.join(format!(".a.png.{DEAD_PID}.tmp"));
        let stale_dir = d.join(format!(".out.tmp-{DEAD_PID}"));
        let live_file = d.join(format!(".b.png.{}.tmp", std::process::id()));
        // pid 1 is always alive (init of the namespace).
        let live_dir = d.join(".out.tmp-1");
        let other = d.join(".user.tmp");
        let other_name = d.join(format!(".other.tmp-{DEAD_PID}"));
        std::fs::write(&stale_file, b"x").unwrap();
        std::fs::create_dir_all(stale_dir.join("views")).unwrap();
        std::fs::write(&live_file, b"x").unwrap();
        std::fs::create_dir(&live_dir).unwrap();
        std::fs::write(&other, b"x").unwrap();
        std::fs::create_dir(&other_name).unwrap();
        let removed = remove_stale_temporaries(d, Some("out")).unwrap();
        assert_eq!(removed, vec![stale_dir.clone()]);
        assert!(other_name.exists() && live_dir.exists());
        let mut removed = remove_stale_temporaries(d, None).unwrap();
        removed.sort();
        let mut expected = vec![stale_file, other_name];
        expected.sort();
        assert_eq!(removed, expected);
        assert!(live_file.exists() && live_dir.exists() && other.exists());
    }

    #[test]
    fn failed_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("a.bin");
        let err = write_atomic(&target, |_| Err(CoreError::format(&target, "boom")));
        assert!(err.is_err());
        assert!(!target.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn successful_write_replaces_target() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("sub/a.txt");
        write_bytes_atomic(&target, b"one").unwrap();
        write_bytes_atomic(&target, b"two").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"two");
        assert_eq!(
            std::fs::read_dir(target.parent().unwrap()).unwrap().count(),
            1
        );
    }
}
