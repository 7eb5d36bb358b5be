#!/usr/bin/env bash
# Do shard results depend on the CPU's vector features? (issue #19)
# faer picks its kernels at run time from the CPU (pulp: x86-64-v3 or scalar; dense blocks:
# AVX-512, AVX2 + FMA or portable) and cannot be told otherwise, so this script forces the
# levels the only way there is: it solves shard 1/2 of a small DragonLeg natively and under
# QEMU's user-mode emulator with CPU models that lack AVX-512 (`max`: QEMU emulates AVX2 but
# not AVX-512) and AVX altogether (`Nehalem`), checks that each run recorded the level it ran at
# (header.json's solved_by.simd), and prints, per level, how its chunks compare with the native
# ones (byte for byte; else how many floats differ and by how much). Then the test: shard 0/2
# solved natively merges with the native shard 1/2 to the bytes of one machine, and is refused,
# naming both folders and both levels, with each emulated shard 1/2. Exit 1 when a check fails.
# Installs Debian's qemu-user when missing.
# PROFILE=dev uses the debug build (default: release).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PROFILE=${PROFILE:-release}
say() { echo "test-simd: $*" >&2; }
[ "$(uname -m)" = x86_64 ] || { say "skipped: not x86_64"; exit 0; }
if ! command -v qemu-x86_64 >/dev/null; then
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  say "installing qemu-user"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends qemu-user >/dev/null
fi
flags=(--locked --bin helperbones); sub=debug
if [ "$PROFILE" = release ]; then flags+=(--release); sub=release; fi
cargo build "${flags[@]}"
BIN=$(cd "${CARGO_TARGET_DIR:-target}/$sub" && pwd)/helperbones
T=$(mktemp -d /tmp/hb-simd.XXXXXX)
trap 'rm -rf "$T"' EXIT
# data/dragonleg.toml on a coarse surface, 16 Latin-hypercube poses + 4 held out, chunks of 4.
awk -v set='surface.rings=17;surface.ring_vertices=10;sampling.mode="lhs";sampling.poses=16;sampling.validation_fraction=0.125;sampling.test_fraction=0.125;sampling.chunk=4' '
  BEGIN { n = split(set, kv, ";"); for (i = 1; i <= n; i++) { eq = index(kv[i], "="); want[substr(kv[i], 1, eq - 1)] = substr(kv[i], eq + 1) } }
  /^\[/ { sec = $0; gsub(/[][ ]/, "", sec) }
  match($0, /^[A-Za-z_]+ *=/) { k = $0; sub(/ *=.*/, "", k); if ((sec "." k) in want) { print k " = " want[sec "." k]; next } }
  { print }' "$ROOT/data/dragonleg.toml" > "$T/config.toml"
solve() { # name, shard, command prefix...
  local name=$1 shard=$2; shift 2
  local t0; t0=$(date +%s)
  "$@" "$BIN" generate --quiet --threads 1 --config "$T/config.toml" --shard "$shard" \
    --out "$T/$name" >/dev/null
  sed -n 's/.*"simd": "\(.*\)".*/\1/p' "$T/$name/header.json" > "$T/$name.level"
  say "$name (shard $shard): $(cat "$T/$name.level"), $(($(date +%s) - t0)) s"
}
die() { say "FAILED: $*"; exit 1; }
"$BIN" generate --quiet --threads 1 --config "$T/config.toml" --out "$T/single" >/dev/null
solve native0 0/2 env
solve native1 1/2 env
solve max1 1/2 qemu-x86_64 -cpu max
solve nehalem1 1/2 qemu-x86_64 -cpu Nehalem
[ "$(cat "$T"/native1.level "$T"/max1.level "$T"/nehalem1.level | sort -u | wc -l)" = 3 ] \
  || die "the runs did not reach three SIMD levels: $(cat "$T"/*1.level | tr '\n' ';')"
for run in max1 nehalem1; do
  python3 - "$T/native1" "$T/$run" "$(cat "$T/native1.level")" "$(cat "$T/$run.level")" <<'PY'
import glob, os, struct, sys
a_dir, b_dir, la, lb = sys.argv[1:]
files = same = floats = differ = 0
worst = 0.0
for fa in sorted(glob.glob(os.path.join(a_dir, "chunk-*.bin"))):
    a = open(fa, "rb").read()
    b = open(os.path.join(b_dir, os.path.basename(fa)), "rb").read()
    files += 1
    same += a == b
    p, f = struct.unpack("<II", a[44:52])
    off = 56 + 24 * p
    xa = struct.unpack("<%df" % (p * f), a[off:off + 4 * p * f])
    xb = struct.unpack("<%df" % (p * f), b[off:off + 4 * p * f])
    floats += p * f
    d = [abs(x - y) for x, y in zip(xa, xb) if x != y]
    differ += len(d)
    worst = max([worst] + d)
print("test-simd: %s vs %s: %d of %d chunk files identical; %d of %d offsets differ, by at most %.3g m"
      % (la, lb, same, files, differ, floats, worst), file=sys.stderr)
PY
done
out=$T/merged
"$BIN" merge "$T/native0" "$T/native1" --out "$out" >/dev/null || die "merge of the native shards"
for f in dataset.json bind.glb poses.csv shapes.exr; do
  cmp -s "$T/single/$f" "$out/$f" || die "$f: the merged native shards differ from one machine's"
done
rm -rf "$out"
for run in max1 nehalem1; do
  if "$BIN" merge "$T/native0" "$T/$run" --out "$out" 2> "$T/err"; then
    die "merge accepted native0 ($(cat "$T/native0.level")) with $run ($(cat "$T/$run.level"))"
  fi
  for want in "different SIMD code paths" "$T/native0" "$T/$run" "$(cat "$T/native0.level")" \
    "$(cat "$T/$run.level")"; do
    grep -qF "$want" "$T/err" || die "merge's error does not name '$want': $(cat "$T/err")"
  done
  [ ! -e "$out" ] || die "merge wrote $out"
  say "merge refuses native0 + $run: $(cut -c1-160 "$T/err")..."
done
say "passed"
