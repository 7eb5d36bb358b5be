#!/usr/bin/env bash
# Fuzzes every reader: runs each target of fuzz/ (its own workspace, not built by CI) for
# SECONDS (default 600) and prints per target the executions, the wall time and the crashes.
#
#   scripts/fuzz.sh [SECONDS]                  every target, one after another
#   TARGETS="vat npy" scripts/fuzz.sh 60       some of them
#   JOBS=2 scripts/fuzz.sh                     two targets at a time
#
# Stable Rust: cargo-fuzz (libFuzzer through libfuzzer-sys, coverage-guided) with
# RUSTC_BOOTSTRAP=1 and no sanitizer (-s none), debug assertions on (-a: overflow checks).
# cargo-fuzz is installed with `cargo install` when missing. The committed seeds are in
# fuzz/corpus/TARGET (read only); what libFuzzer finds goes to fuzz/corpus-work/TARGET and
# crashing inputs to fuzz/artifacts/TARGET (both git-ignored). Reproduce a crash with
# `cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run -s none -a TARGET artifacts/TARGET/crash-...`
# (pipeline_toml also needs `--features pipeline`).
# Exit status 1 if any target crashed.
set -euo pipefail
secs=${1:-600}
jobs=${JOBS:-1}
cd "$(dirname "$0")/../fuzz"
export RUSTC_BOOTSTRAP=1
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "installing cargo-fuzz (cargo install cargo-fuzz --locked)" >&2
  cargo install cargo-fuzz --locked
fi
all=$(sed -n 's/^name = "\(.*\)"$/\1/p' Cargo.toml | grep -v '^helperbones-fuzz$')
targets=${TARGETS:-$all}
flags=(-s none -a)
triple=$(rustc -vV | sed -n 's/^host: //p')
mkdir -p logs

run_one() {
  local t=$1 features=()
  # pipeline_toml fuzzes the helperbones library (feature pipeline).
  [ "$t" = pipeline_toml ] && features=(--features pipeline)
  mkdir -p "corpus-work/$t" "artifacts/$t"
  local before start end
  before=$(find "artifacts/$t" -type f | wc -l)
  # Build first, so that the wall time is the fuzzing alone.
  if ! cargo fuzz build "${flags[@]}" "${features[@]}" "$t" >"logs/$t.log" 2>&1; then
    echo "$t: build failed, see fuzz/logs/$t.log" >&2
    printf '%-14s %12s %8s %8s\n' "$t" "build" "failed" "-" >"logs/$t.row"
    return
  fi
  start=$(date +%s)
  # -timeout: an input taking more than 10 s counts as a crash (a hang); -rss_limit_mb: so
  # does one using more than 2 GiB.
  # The binary itself, not `cargo fuzz run` (whose build step would wait for the lock while
  # another target builds).
  "target/$triple/release/$t" -artifact_prefix="$PWD/artifacts/$t/" \
    -max_total_time="$secs" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
    "corpus-work/$t" "corpus/$t" >>"logs/$t.log" 2>&1 || true
  end=$(date +%s)
  local execs crashes
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "logs/$t.log" | tail -1)
  crashes=$(($(find "artifacts/$t" -type f | wc -l) - before))
  printf '%-14s %12s %8s %8s\n' "$t" "${execs:-?}" "$((end - start))" "$crashes" >"logs/$t.row"
  if [ "$crashes" -gt 0 ]; then
    echo "$t: crash, see fuzz/logs/$t.log and fuzz/artifacts/$t/" >&2
  fi
}

running=0
for t in $targets; do
  run_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then
    wait -n || true
    running=$((running - 1))
  fi
done
wait

printf '%-14s %12s %8s %8s\n' target executions seconds crashes
status=0
for t in $targets; do
  cat "logs/$t.row"
  [ "$(awk '{print $4}' "logs/$t.row")" = 0 ] || status=1
done
exit $status
