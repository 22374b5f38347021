//! Helpers shared by the CLI integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn shared_data() -> PathBuf {
    iternet_core::reference::shared_data_dir().unwrap()
}

/// Runs the `iternet` binary with `args`.
pub fn iternet(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_iternet"))
        .args(args)
        .output()
        .expect("run iternet")
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The command failed and its stderr names `needle`.
pub fn assert_fails(out: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "expected failure, got success; stderr: {stderr}"
    );
    assert!(stderr.contains(needle), "stderr lacks '{needle}': {stderr}");
}
