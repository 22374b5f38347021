//! Location of the project's real reference data (`../shared/data` beside the checkout: the
//! HHA case with the original MATLAB output and real RGB-D frames), used by tests and benches.

use std::path::PathBuf;

/// `$ITERNET_SHARED_DATA` if set, else `../shared/data` relative to the workspace root.
/// Fails with a message naming the directory that was looked for.
pub fn shared_data_dir() -> Result<PathBuf, String> {
    let dir = std::env::var_os("ITERNET_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    if dir.is_dir() {
        Ok(dir)
    } else {
        Err(format!(
            "reference data not found at {} (set ITERNET_SHARED_DATA)",
            dir.display()
        ))
    }
}
