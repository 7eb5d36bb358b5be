#!/usr/bin/env bash
# The default test suite (what CI runs): set-up, the house-style checks (rustfmt, clippy with
# warnings as errors, rustdoc with warnings as errors), then every non-ignored test of the
# workspace. Slow tests are #[ignore]d; scripts/test-slow.sh runs them in release.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked
cargo test --workspace --locked "$@"
