#!/usr/bin/env bash
# The paper's table, ours: runs each asset's manifest from scratch (release build, all cores)
# and prints one row per asset on Mukai 2015's columns (vertices, examples, build time, control
# time per helper bone, held-out RMSE with helpers and with LBS alone, in mm and % of the height)
# plus what the issue's bars measure (generate and fit seconds, peak memory of the run, poses with
# inverted elements). Build is the paper's: generate + fit + controller, the three stages'
# seconds. Control is `rig/examples/control_time.rs` on the run's rig.json: evaluating every
# helper for a pose, less the skeleton's forward kinematics, per helper (best of 7).
# Run on an otherwise idle machine: the three runs take about 3 min, 5 min and 30 min.
#   scripts/bench-table.sh [MANIFEST...]     # default: the three assets
# On the three assets it writes docs/results/paper-table.md, and README=1 splices that into
# README.md; on manifests of your naming it only prints the table. KEEP=DIR keeps each run's
# output folder as DIR/NAME (a folder of your naming, created; by default they are removed).
set -euo pipefail
cd "$(dirname "$0")/.."
manifests=("$@")
paper=0
if [ ${#manifests[@]} -eq 0 ]; then
  manifests=(pipeline.toml pipelines/stylized-dragonleg.toml pipelines/miranda-arm.toml)
  paper=1
elif [ "${README:-0}" = 1 ]; then
  echo "bench-table: README=1 is for the paper's three assets (run without MANIFEST arguments)" >&2
  exit 2
fi
cargo build --release --locked --quiet -p helperbones
cargo build --release --locked --quiet -p rig --example control_time
hb="${CARGO_TARGET_DIR:-target}/release/helperbones"
control_time="${CARGO_TARGET_DIR:-target}/release/examples/control_time"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
table=$tmp/table.md
{
  echo "| asset | vertices | examples (train / val / test) | build | control per helper | held-out RMSE, helpers | held-out RMSE, LBS only | generate | fit, 4 helpers | peak memory | poses with inverted elements |"
  echo "|---|---|---|---|---|---|---|---|---|---|---|"
} > "$table"
for m in "${manifests[@]}"; do
  name=$(basename "$m" .toml)
  out=$tmp/$name
  if [ -n "${KEEP:-}" ]; then mkdir -p "$KEEP"; out=$KEEP/$name; fi
  echo "bench-table: $m ..." >&2
  if ! /usr/bin/time -v "$hb" run "$m" --out "$out" > "$tmp/$name.log" 2> "$tmp/$name.time"; then
    grep -v -e '^\s' -e '^Command exited' "$tmp/$name.time" >&2 || true
    echo "bench-table: $m: the run failed (above)" >&2
    exit 2
  fi
  rss_kb=$(awk -F: '/Maximum resident set size/ {gsub(/ /,"",$2); print $2}' "$tmp/$name.time")
  "$control_time" "$out/rig/rig.json" > "$tmp/$name.control"
  python3 - "$m" "$out" "$rss_kb" "$tmp/$name.control" >> "$table" <<'EOF'
import json, sys
manifest, out, rss_kb, control = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
ctl = json.load(open(control))
run = json.load(open(f"{out}/run.json"))
ds = json.load(open(f"{out}/dataset/dataset.json"))
f = run["figures"]
g, fit, ctrl, ev = f["generate"], f["fit"], f["controller"], f["eval"]
build = g["generate_seconds"] + fit["fit_seconds"] + ctrl["controller_seconds"]
ex = ds["examples"]
inv = sum(1 for e in ex if e["inverted"] > 0)
h = ev["height"]
def mm(x):
    return f"{x * 1e3:.2f} mm ({100 * x / h:.2f} %)"
print(f"| `{manifest}` | {g['vertices']:,} | {g['examples']:,} ({g['train']:,} / {g['validation']:,} / {g['test']:,}) "
      f"| {build:.0f} s | {ctl['control_ns_per_helper']:.0f} ns | {mm(ev['rmse'])} | {mm(ev['rmse_lbs'])} "
      f"| {g['generate_seconds']:.0f} s | {fit['fit_seconds']:.1f} s | {rss_kb / 1048576:.2f} GiB "
      f"| {inv:,} ({100 * inv / len(ex):.1f} %) |")
EOF
done
{
  echo "Measured by \`scripts/bench-table.sh\` on $(nproc) cores, $(date -u +%Y-%m-%d); height: the bind mesh's."
  echo
  cat "$table"
} > "$tmp/paper-table.md"
cat "$tmp/paper-table.md"
if [ "$paper" = 1 ]; then
  mkdir -p docs/results
  part=$(mktemp docs/results/.paper-table.md.XXXXXX)
  cat "$tmp/paper-table.md" > "$part"
  chmod 644 "$part"
  mv "$part" docs/results/paper-table.md
  if [ "${README:-0}" = 1 ]; then bash scripts/results-to-readme.sh paper-table docs/results/paper-table.md; fi
fi
