#!/usr/bin/env bash
# The project's test command (README "Run the tests"; .ci/run calls exactly this):
# formatting check, clippy with warnings as errors, then the whole test suite.
# Tests use ../shared/data (reference data beside the checkout); set ITERNET_SHARED_DATA to
# point elsewhere.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
# Release profile throughout: the tests reuse the artifacts of `cargo run --release -- demo`
# instead of building every crate again in another profile.
cargo clippy --workspace --all-targets --release --locked -- -D warnings
cargo test --workspace --release --locked
