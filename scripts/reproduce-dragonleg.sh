#!/usr/bin/env bash
# The full DragonLeg reproduction (pipeline.toml: 6,750 grid poses + held-out poses, 4 helpers):
# set-up, release build, `helperbones run`, then `helperbones verify` (redo from scratch in a
# temporary folder and compare every hash) and a second `helperbones run` that must do no work.
# Writes OUT (default out/dragonleg/) and its table OUT/dragonleg.md, nothing outside out/;
# README=1 also copies the table to docs/results/dragonleg.md and splices it into README.md.
# HB=path/to/helperbones SKIP_BUILD=1 use a built binary and skip set-up and build.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-out/dragonleg}
hb=${HB:-${CARGO_TARGET_DIR:-target}/release/helperbones}
echo "reproduce: expected duration on an idle 2-core machine: set-up + build about 250 s (once), run about 110 s, then verify redoes the run (about as long again)"
if [ "${SKIP_BUILD:-0}" != 1 ]; then
  bash scripts/setup.sh
  cargo build --release --locked -p helperbones
fi
mkdir -p "$out"
t0=$(date +%s)
"$hb" run pipeline.toml --out "$out" --report-md "$out/dragonleg.md"
t1=$(date +%s)
"$hb" run pipeline.toml --out "$out" >/dev/null
t2=$(date +%s)
echo "reproduce: run $((t1 - t0)) s; cached rerun $((t2 - t1)) s; table in $out/dragonleg.md"
if [ "${VERIFY:-1}" = 1 ]; then
  "$hb" verify "$out/run.json"
  t3=$(date +%s)
  echo "reproduce: verify $((t3 - t2)) s"
fi
if [ "${README:-0}" = 1 ]; then
  mkdir -p docs/results
  cp "$out/dragonleg.md" docs/results/dragonleg.md
  bash scripts/results-to-readme.sh dragonleg docs/results/dragonleg.md
fi
