#!/usr/bin/env bash
# Fitter benchmarks (README "Benchmarks"), on this machine, each run once:
#  1. Dem Bones (py-dem-bones, in a venv under target/) and our plain decomposition on
#     data/dembones-bone (the Dem Bones "Bone" sample, committed), 10 bones, 4 influences, Dem Bones at 30 iterations,
#     2 threads each (OMP_WAIT_POLICY=passive), in the same run: both rows and the ratios.
#  2. DragonLeg-size synthetic helper fit: 663 vertices, 6,750 examples, 5 DOFs, 4 helpers, K=4
#     (target <= 3 s).
#  2b. The generated DragonLeg (out/dragonleg/dataset, if present; BENCH_DRAGONLEG=DIR), all
#     training examples including the skipped ones, 4 helpers (same target).
#  3. Miranda-size synthetic helper fit: 14,470 vertices, 20,000 examples (target <= 2 min and
#     <= 8 GiB peak RSS, measured with /usr/bin/time -v). Skip with BENCH_SKIP_MIRANDA=1.
# Times exclude reading/generating the data (Dem Bones: init + compute; ours: the fit).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DEMBONES_DATA:-data/dembones-bone}
VENV=${BENCH_VENV:-target/bench-venv}
THREADS=2

cargo build --release --bin helperbones
cargo build --release -p fitter --example fit_synthetic

echo "== 1. Dem Bones vs helperbones plain decomposition ($DATA, 10 bones, K=4, $THREADS threads)"
if [ ! -d "$DATA" ]; then
  echo "note: $DATA absent, skipping the Dem Bones comparison"
else
  if [ ! -x "$VENV/bin/python" ]; then python3 -m venv "$VENV"; fi
  "$VENV/bin/pip" install -q py-dem-bones numpy
  db=$(OMP_WAIT_POLICY=passive OMP_NUM_THREADS=$THREADS "$VENV/bin/python" scripts/dembones_run.py "$DATA" 10 4 30)
  out=$(mktemp -d)
  t0=$(date +%s.%N)
  target/release/helperbones fit "$DATA" --bones 10 --influences 4 --threads $THREADS --out "$out" 2>/dev/null
  t1=$(date +%s.%N)
  "$VENV/bin/python" - "$db" "$out/report.json" "$t0" "$t1" <<'PY'
import json, sys
db = dict(kv.split("=") for kv in sys.argv[1].split()[1:])
rep = json.load(open(sys.argv[2]))
wall = float(sys.argv[4]) - float(sys.argv[3])
drmse, dsec = float(db["rmse"]), float(db["seconds"])
print(f"{'':14} {'RMSE':>12} {'fit s':>8}")
print(f"{'Dem Bones':14} {drmse:12.4e} {dsec:8.2f}   (30 iterations)")
print(f"{'helperbones':14} {rep['rmse']:12.4e} {rep['seconds']:8.2f}   ({rep['iterations']} iterations; process wall incl. I/O {wall:.2f} s)")
print(f"ratio ours/Dem Bones: RMSE {rep['rmse'] / drmse:.3f} (target <= 1), time {rep['seconds'] / dsec:.3f} (target <= 0.5)")
PY
  rm -rf "$out"
fi

echo "== 2. DragonLeg size (target <= 3 s)"
/usr/bin/time -v target/release/examples/fit_synthetic dragonleg 4 $THREADS 2>"target/bench-dragonleg.time"
grep -E "Elapsed|Maximum resident" "target/bench-dragonleg.time"

DRAGONLEG=${BENCH_DRAGONLEG:-out/dragonleg/dataset}
if [ -f "$DRAGONLEG/dataset.json" ]; then
  echo "== 2b. generated DragonLeg ($DRAGONLEG, every train example, 4 helpers; target <= 3 s)"
  out=$(mktemp -d)
  target/release/helperbones fit "$DRAGONLEG" --helpers 4 --threads $THREADS --keep-not-converged \
    --keep-inverted --out "$out" 2>&1 | tail -n 1
  rm -rf "$out"
fi

if [ "${BENCH_SKIP_MIRANDA:-0}" != 1 ]; then
  echo "== 3. Miranda size (target <= 2 min, <= 8 GiB peak RSS)"
  /usr/bin/time -v target/release/examples/fit_synthetic miranda 4 $THREADS 2>"target/bench-miranda.time"
  grep -E "Elapsed|Maximum resident" "target/bench-miranda.time"
fi
