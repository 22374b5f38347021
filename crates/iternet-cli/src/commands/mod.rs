//! One module per subcommand.

pub mod bench;
pub mod cloud;
pub mod demo;
pub mod eval;
pub mod hha;
pub mod netio;
pub mod predict;
pub mod reconstruct;
pub mod register;
pub mod show;
pub mod synth;
pub mod train;

use anyhow::{Context, Result};
use iternet_core::Intrinsics;
use std::path::Path;

/// Parses `--intrinsics fx,fy,cx,cy` for an image of the given size.
pub fn parse_intrinsics(text: &str, width: usize, height: usize) -> Result<Intrinsics> {
    Intrinsics::parse(text, width, height).map_err(anyhow::Error::msg)
}

/// Writes a JSON value atomically, naming the file on failure.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    iternet_core::atomic::write_json_atomic(path, value)
        .with_context(|| format!("writing {}", path.display()))
}

/// Fails unless `path` ends with one of `extensions` (case-insensitive).
pub fn require_extension(path: &Path, extensions: &[&str], what: &str) -> Result<()> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if !extensions.contains(&ext.as_str()) {
        anyhow::bail!(
            "{what} {} must end in .{}",
            path.display(),
            extensions.join(" or .")
        );
    }
    Ok(())
}

/// Sets the size of the global worker pool (`--threads`); `None` keeps one thread per core.
pub fn set_threads(threads: Option<usize>) {
    if let Some(t) = threads {
        // Fails only if the pool was already built, in which case it keeps its size.
        rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build_global()
            .ok();
    }
}
