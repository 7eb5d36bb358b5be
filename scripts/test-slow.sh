#!/usr/bin/env bash
# The slow tests (#[ignore]d in the default run), in release; then the README's Slurm array job
# on a one-node Slurm started on this machine (scripts/test-slurm.sh); shards solved at each
# SIMD level this machine can force (scripts/test-simd.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo test --workspace --release --locked -- --ignored "$@"
bash scripts/test-slurm.sh
bash scripts/test-simd.sh
