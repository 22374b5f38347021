//! Output directories that a command writes as a whole (`iternet reconstruct`, `iternet demo`):
//! assembled in a temporary sibling `.NAME.tmp-<pid>` and renamed into place when complete, and
//! marked as this tool's output by a [`MARKER_FILE`].
//!
//! `--force` may replace only a directory that carries the marker: anything else — a user's
//! folder, a file — is refused with an error naming the path, and nothing is deleted.

use std::path::{Path, PathBuf};

use crate::atomic::{remove_stale_temporaries, write_json_atomic};
use crate::error::{CoreError, Result};

/// The file that marks a directory as written by this tool.
pub const MARKER_FILE: &str = ".iternet-output";

/// Whether `dir` is an output directory written by this tool (it holds [`MARKER_FILE`]).
pub fn is_tool_output(dir: &Path) -> bool {
    dir.is_dir() && dir.join(MARKER_FILE).is_file()
}

/// Checks, before any work, that `dir` may be written: it must not exist, or — with `force` —
/// be an output directory of this tool ([`is_tool_output`]) or an empty directory.
pub fn check_replaceable(dir: &Path, force: bool) -> Result<()> {
    if !dir.exists() && dir.symlink_metadata().is_err() {
        return Ok(());
    }
    if !force {
        return Err(CoreError::invalid(
            dir,
            "exists; pass --force to replace it or choose another --out",
        ));
    }
    if dir
        .symlink_metadata()
        .is_ok_and(|m| m.file_type().is_symlink())
        || !dir.is_dir()
    {
        return Err(CoreError::invalid(
            dir,
            "not a directory written by iternet; --force replaces only such directories \
             (nothing was deleted)",
        ));
    }
    if is_tool_output(dir) || is_empty_dir(dir)? {
        return Ok(());
    }
    Err(CoreError::invalid(
        dir,
        format!(
            "not an output directory written by iternet (it has no {MARKER_FILE} marker); \
             --force replaces only such directories, so nothing was deleted: remove it \
             yourself or choose another --out"
        ),
    ))
}

fn is_empty_dir(dir: &Path) -> Result<bool> {
    Ok(std::fs::read_dir(dir)
        .map_err(|e| CoreError::io(dir, e))?
        .next()
        .is_none())
}

/// The temporary sibling in which `dir` is assembled by this process: `.NAME.tmp-<pid>`.
pub fn temp_dir_for(dir: &Path) -> PathBuf {
    dir.with_file_name(format!(".{}.tmp-{}", dir_name(dir), std::process::id()))
}

fn dir_name(dir: &Path) -> String {
    dir.file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned())
}

/// Removes the temporaries of `dir` left beside it by killed runs (`.NAME.tmp-<pid>` and
/// `.NAME-….tmp-<pid>` of processes that are no longer alive). Returns the paths removed.
pub fn remove_stale(dir: &Path) -> Result<Vec<PathBuf>> {
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    remove_stale_temporaries(parent, Some(&dir_name(dir)))
}

/// Creates the temporary directory for `dir` (see [`temp_dir_for`]) with the marker written by
/// `command`; an old one of this process is removed first.
pub fn create_temp(dir: &Path, command: &str) -> Result<PathBuf> {
    let tmp = temp_dir_for(dir);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| CoreError::io(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| CoreError::io(&tmp, e))?;
    write_json_atomic(
        &tmp.join(MARKER_FILE),
        &serde_json::json!({
            "tool": "iternet",
            "command": command,
            "version": env!("CARGO_PKG_VERSION"),
        }),
    )?;
    Ok(tmp)
}

/// Moves the completed temporary directory `tmp` to `dir`, replacing an existing `dir` only if
/// [`check_replaceable`] allows it (checked again here, as `dir` may have changed meanwhile).
/// On refusal `tmp` is removed and `dir` left untouched.
pub fn commit(tmp: &Path, dir: &Path, force: bool) -> Result<()> {
    if let Err(e) = check_replaceable(dir, force) {
        let _ = std::fs::remove_dir_all(tmp);
        return Err(e);
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(|e| CoreError::io(dir, e))?;
    }
    std::fs::rename(tmp, dir).map_err(|e| CoreError::io(dir, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_replaces_only_marked_or_empty_directories() {
        let root = tempfile::tempdir().unwrap();
        let user = root.path().join("thesis");
        std::fs::create_dir(&user).unwrap();
        std::fs::write(user.join("chapter1.tex"), b"mine").unwrap();
        assert!(check_replaceable(&user, false).is_err());
        let err = check_replaceable(&user, true).unwrap_err().to_string();
        assert!(err.contains(&user.display().to_string()), "{err}");
        // commit refuses too, removes its temporary and leaves the user's file.
        let tmp = create_temp(&user, "test").unwrap();
        assert!(commit(&tmp, &user, true).is_err());
        assert!(!tmp.exists());
        assert_eq!(std::fs::read(user.join("chapter1.tex")).unwrap(), b"mine");
        // A file is never replaced.
        let file = root.path().join("notes.txt");
        std::fs::write(&file, b"x").unwrap();
        assert!(check_replaceable(&file, true).is_err());
        // Empty and marked directories are.
        let empty = root.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        check_replaceable(&empty, true).unwrap();
        let out = root.path().join("out");
        let tmp = create_temp(&out, "test").unwrap();
        commit(&tmp, &out, false).unwrap();
        assert!(is_tool_output(&out));
        assert!(check_replaceable(&out, false).is_err());
        let tmp = create_temp(&out, "test").unwrap();
        std::fs::write(tmp.join("new"), b"1").unwrap();
        commit(&tmp, &out, true).unwrap();
        assert!(out.join("new").exists());
    }
}
