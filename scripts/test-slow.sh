#!/usr/bin/env bash
# The slow tests (#[ignore]d in the default run), in release.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo test --workspace --release --locked -- --ignored "$@"
