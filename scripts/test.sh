#!/usr/bin/env bash
# The project's test command (README "Run the tests"; .ci/run calls exactly this):
# formatting check, clippy with warnings as errors, then the whole test suite.
# Tests use ../shared/data (reference data beside the checkout); set ITERNET_SHARED_DATA to
# point elsewhere.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo test --workspace --locked
