#!/usr/bin/env bash
# The error-versus-examples study of pipeline.toml's [study] table (nested training subsets of
# 50 ... 6,750 examples, helper counts 0 to 8, all scored on the same held-out test poses).
# Runs in out/dragonleg (reusing the dataset of scripts/reproduce-dragonleg.sh when it is there,
# cached) and writes its record to study-run.json there. Writes out/dragonleg/study/
# {study.csv, study.md, study.png, study.svg} and copies them to docs/results/ for the README.
#   MANIFEST=scripts/demo.toml OUT=out/demo scripts/study.sh   # the quicker study on the demo dataset
set -euo pipefail
cd "$(dirname "$0")/.."
manifest=${MANIFEST:-pipeline.toml}
out=${OUT:-out/dragonleg}
bash scripts/setup.sh
cargo build --release --locked -p helperbones
t0=$(date +%s)
target/release/helperbones study "$manifest" --out "$out"
t1=$(date +%s)
mkdir -p docs/results
cp "$out/study/study.csv" "$out/study/study.md" "$out/study/study.png" "$out/study/study.svg" docs/results/
echo "study: $((t1 - t0)) s; copied study.csv, study.md, study.png, study.svg to docs/results/"
