#!/usr/bin/env bash
# The full DragonLeg reproduction (pipeline.toml: 6,750 grid poses + held-out poses, 4 helpers):
# set-up, release build, `helperbones run`, then `helperbones verify` (redo from scratch in a
# temporary folder and compare every hash) and a second `helperbones run` that must do no work.
# Writes out/dragonleg/ and docs/results/dragonleg.md. README=1 splices the table into README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-out/dragonleg}
bash scripts/setup.sh
cargo build --release --locked -p helperbones
hb=target/release/helperbones
mkdir -p docs/results
t0=$(date +%s)
$hb run pipeline.toml --out "$out" --report-md docs/results/dragonleg.md
t1=$(date +%s)
$hb run pipeline.toml --out "$out" >/dev/null
t2=$(date +%s)
echo "reproduce: run $((t1 - t0)) s; cached rerun $((t2 - t1)) s"
if [ "${VERIFY:-1}" = 1 ]; then
  $hb verify "$out/run.json"
  t3=$(date +%s)
  echo "reproduce: verify $((t3 - t2)) s"
fi
if [ "${README:-0}" = 1 ]; then bash scripts/results-to-readme.sh dragonleg docs/results/dragonleg.md; fi
