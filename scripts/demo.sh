#!/usr/bin/env bash
# The README's main command: set-up, a release build, then one `helperbones run` that generates
# the leg's examples with the FEM muscle model, fits 4 helper bones, builds their controllers,
# scores the rig on held-out poses against plain LBS and exports glTF + Maya. It ends with a
# short table (examples, vertices, helpers, held-out RMSE with and without helpers, times) and
# the paths it wrote.
#
# The default manifest is pipeline.toml: the DragonLeg reproduction (6,750 grid poses). On an
# idle 2-core machine from a fresh clone: set-up + release build about 250 s, run about 195 s.
#   MANIFEST=scripts/demo.toml scripts/demo.sh   # a quicker run: 800 Latin-hypercube poses
#   README=1 scripts/demo.sh                                   # also splice the table into README.md
set -euo pipefail
cd "$(dirname "$0")/.."
manifest=${MANIFEST:-pipeline.toml}
out=${OUT:-out/demo}
t0=$(date +%s)
bash scripts/setup.sh
cargo build --release --locked -p helperbones
t1=$(date +%s)
mkdir -p docs/results
target/release/helperbones run "$manifest" --out "$out" --report-md docs/results/demo.md
t2=$(date +%s)
echo
echo "demo: set-up + build $((t1 - t0)) s, run $((t2 - t1)) s, total $((t2 - t0)) s"
echo "demo: rerun with 'target/release/helperbones run $manifest --out $out' (cached: no work);"
echo "      check with 'target/release/helperbones verify $out/run.json'"
if [ "${README:-0}" = 1 ]; then bash scripts/results-to-readme.sh demo docs/results/demo.md; fi
