#!/usr/bin/env bash
# The README's main command: set-up, a release build, then one `helperbones run` that generates
# the leg's examples with the FEM muscle model, fits 4 helper bones, builds their controllers,
# scores the rig on held-out poses against plain LBS and exports glTF + Maya. It ends with a
# short table (examples, vertices, helpers, held-out RMSE with and without helpers, times) and
# the paths it wrote.
#
# Everything goes under out/ (a fresh clone stays clean): the run folder OUT (default out/demo)
# and the table OUT/demo.md. README=1 also copies the table to docs/results/demo.md and splices
# it into README.md (the maintainers' step when the results change).
#
# The default manifest is pipeline.toml: the DragonLeg reproduction (6,750 grid poses). On an
# idle 2-core machine from a fresh clone: set-up + release build about 250 s, run about 111 s (README, Results).
#   MANIFEST=scripts/demo.toml scripts/demo.sh   # a quicker run: 800 Latin-hypercube poses
#   README=1 scripts/demo.sh                     # also docs/results/demo.md + README.md
# HB=path/to/helperbones SKIP_BUILD=1 use a built binary and skip set-up and build.
set -euo pipefail
cd "$(dirname "$0")/.."
manifest=${MANIFEST:-pipeline.toml}
out=${OUT:-out/demo}
hb=${HB:-${CARGO_TARGET_DIR:-target}/release/helperbones}
if [ "$manifest" = pipeline.toml ]; then
  echo "demo: expected duration on an idle 2-core machine: set-up + build about 250 s (once), run about 110 s (README, Results: 249 s and 111 s)"
else
  echo "demo: expected duration: set-up + build about 250 s (once), then the run of $manifest (scripts/demo.toml: about 32 s, docs/results/demo.md)"
fi
t0=$(date +%s)
if [ "${SKIP_BUILD:-0}" != 1 ]; then
  bash scripts/setup.sh
  cargo build --release --locked -p helperbones
fi
t1=$(date +%s)
mkdir -p "$out"
"$hb" run "$manifest" --out "$out" --report-md "$out/demo.md"
t2=$(date +%s)
echo
echo "demo: set-up + build $((t1 - t0)) s, run $((t2 - t1)) s, total $((t2 - t0)) s"
echo "demo: table in $out/demo.md; rerun with '$hb run $manifest --out $out' (cached: no work);"
echo "      check with '$hb verify $out/run.json'"
if [ "${README:-0}" = 1 ]; then
  mkdir -p docs/results
  cp "$out/demo.md" docs/results/demo.md
  bash scripts/results-to-readme.sh demo docs/results/demo.md
fi
