#!/usr/bin/env bash
# The error-versus-examples study of pipelines/study-dragonleg.toml on the full 6,750-pose default
# dataset: nested training subsets of 25, 50, 100, 200, 400, 800, 1600, 3200 and 6,750 examples,
# helper counts 0 to 8, random subsets for seeds 1, 2, 3 (the plot's min-max band) and the
# selected subsets (farthest-point order on the primaries-only LBS residual, seed-independent),
# all scored on the same held-out test poses.
# Runs in OUT (default out/dragonleg, reusing the dataset of scripts/reproduce-dragonleg.sh when
# it is there, cached) and writes its record to study-run.json there, and OUT/study/
# {study.csv, study.md, study.png, study.svg}: nothing outside out/. README=1 also copies the
# four files to docs/results/ for the README.
#   MANIFEST=scripts/demo.toml OUT=out/demo scripts/study.sh   # the quicker study on the demo dataset
# HB=path/to/helperbones SKIP_BUILD=1 use a built binary and skip set-up and build.
set -euo pipefail
cd "$(dirname "$0")/.."
manifest=${MANIFEST:-pipelines/study-dragonleg.toml}
out=${OUT:-out/dragonleg}
hb=${HB:-${CARGO_TARGET_DIR:-target}/release/helperbones}
echo "study: expected duration on an idle 2-core machine: set-up + build about 250 s (once), then the dataset (about 110 s unless cached) and the study (324 cells, release: 8 insertion candidates chosen on validation 49:43 wall and 36 min of CPU while CI shared the machine; 3 candidates 748 s; one 190 s)"
if [ "${SKIP_BUILD:-0}" != 1 ]; then
  bash scripts/setup.sh
  cargo build --release --locked -p helperbones
fi
t0=$(date +%s)
"$hb" study "$manifest" --out "$out"
t1=$(date +%s)
echo "study: $((t1 - t0)) s; results in $out/study/"
if [ "${README:-0}" = 1 ]; then
  mkdir -p docs/results
  cp "$out/study/study.csv" "$out/study/study.md" "$out/study/study.png" "$out/study/study.svg" docs/results/
  echo "study: copied study.csv, study.md, study.png, study.svg to docs/results/"
fi
