#!/usr/bin/env bash
# The default test suite (what CI runs): set-up, then every non-ignored test of the workspace.
# Slow tests are #[ignore]d; scripts/test-slow.sh runs them in release.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo test --workspace --locked "$@"
