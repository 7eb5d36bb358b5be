#!/usr/bin/env bash
# The README's Slurm array job on a real Slurm (issue #19), on this machine:
# - installs Debian's slurm-wlm and munge when missing;
# - starts munged, slurmctld and slurmd with their own key, socket, ports, state and logs in a
#   temporary folder (one node with this machine's cores; proctrack/linuxproc, task/none, no
#   cgroups, no accounting);
# - writes the README's generate.sbatch, exactly as the README shows it (the blocks between the
#   <!-- slurm:... --> markers), and runs its submit block for a reduced DragonLeg in 4 shards;
# - cancels array task 1 with scancel once it has finished a chunk, cancels the merge job left
#   waiting (DependencyNeverSatisfied), runs the README's resubmit block for it, and checks that
#   the resubmitted task loaded its finished chunks;
# - waits for the merge job (squeue, scontrol) and compares every dataset file byte for byte
#   with a one-machine `helperbones generate`;
# - stops the daemons it started (by their process ids) and removes its folder.
# Exits non-zero, with the daemon's log, when a daemon does not start.
# PROFILE=dev uses the debug build (default: release, as scripts/test-slow.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
SHARDS=4
PROFILE=${PROFILE:-release}
say() { echo "test-slurm: $*" >&2; }
die() { say "FAILED: $*"; exit 1; }

need=()
for c in slurmctld slurmd sbatch munged; do command -v "$c" >/dev/null || need+=("$c"); done
if [ ${#need[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  say "installing slurm-wlm munge (missing: ${need[*]})"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    slurm-wlm munge >/dev/null
fi

cargo_flags=(--locked --bin helperbones)
sub=debug
if [ "$PROFILE" = release ]; then cargo_flags+=(--release); sub=release; fi
cargo build "${cargo_flags[@]}"
BIN_DIR=$(cd "${CARGO_TARGET_DIR:-target}/$sub" && pwd)
[ -x "$BIN_DIR/helperbones" ] || die "no binary at $BIN_DIR/helperbones"
start_time=$(date +%s)

T=$(mktemp -d /tmp/hb-slurm.XXXXXX)
chmod 755 "$T"
stop_daemons() {
  # First the jobs still in our cluster (after a failure), so that no slurmstepd outlives it;
  # then only the daemons this script started, by the process ids they wrote.
  if [ -s "$T/slurmctld.pid" ] && kill -0 "$(cat "$T/slurmctld.pid")" 2>/dev/null; then
    SLURM_CONF=$T/slurm.conf scancel --partition=hbtest 2>/dev/null || true
    for _ in $(seq 50); do
      [ -z "$(SLURM_CONF=$T/slurm.conf squeue -h -o %i 2>/dev/null)" ] && break
      sleep 0.2
    done
  fi
  for name in slurmd slurmctld munged; do
    f="$T/$name.pid"
    [ -s "$f" ] || continue
    pid=$(cat "$f")
    if kill -0 "$pid" 2>/dev/null; then
      kill "$pid" 2>/dev/null || true
      for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
      kill -0 "$pid" 2>/dev/null && kill -9 "$pid" 2>/dev/null || true
    fi
  done
}
cleanup() {
  stop_daemons
  if [ -n "${KEEP:-}" ]; then say "kept $T"; else rm -rf "$T"; fi
}
trap cleanup EXIT
show_log() { say "--- $1 (last lines) ---"; tail -n 20 "$1" >&2 2>/dev/null || true; }

# munge: our own key and socket.
mkdir -m 700 "$T/munge"
dd if=/dev/urandom of="$T/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$T/munge/munge.key"
SOCK=$T/munge/munge.socket
munged --force --key-file="$T/munge/munge.key" --socket="$SOCK" \
  --pid-file="$T/munged.pid" --log-file="$T/munge/munged.log" --seed-file="$T/munge/seed" \
  || { show_log "$T/munge/munged.log"; die "munged did not start"; }
for _ in $(seq 50); do [ -S "$SOCK" ] && break; sleep 0.1; done
munge -n --socket="$SOCK" | unmunge --socket="$SOCK" >/dev/null \
  || { show_log "$T/munge/munged.log"; die "munged started but does not answer on $SOCK"; }

# slurm.conf: one node (this machine, its cores and memory), ports of our own.
HOST=$(hostname -s)
CPUS_HERE=$(nproc)
MEM_MB=$(awk '/MemTotal/ {print int($2 / 1024)}' /proc/meminfo)
PORT=$((20000 + $$ % 20000))
mkdir -p "$T/state" "$T/spool" "$T/jobs"
cat > "$T/slurm.conf" <<EOF
ClusterName=hbtest
SlurmctldHost=$HOST(127.0.0.1)
SlurmUser=root
SlurmdUser=root
SlurmctldPort=$PORT
SlurmdPort=$((PORT + 1))
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$SOCK
StateSaveLocation=$T/state
SlurmdSpoolDir=$T/spool
SlurmctldPidFile=$T/slurmctld.pid
SlurmdPidFile=$T/slurmd.pid
SlurmctldLogFile=$T/slurmctld.log
SlurmdLogFile=$T/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
ReturnToService=2
MinJobAge=3600
SlurmdParameters=config_overrides
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$CPUS_HERE RealMemory=$MEM_MB State=UNKNOWN
PartitionName=hbtest Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF=$T/slurm.conf
# Keep any cluster settings of the caller out of the submissions.
unset SBATCH_PARTITION SBATCH_ACCOUNT SLURM_JOB_ID 2>/dev/null || true

slurmctld -f "$SLURM_CONF" -i || { show_log "$T/slurmctld.log"; die "slurmctld did not start"; }
up=""
for _ in $(seq 100); do
  if scontrol ping 2>/dev/null | grep -q "is UP"; then up=1; break; fi
  sleep 0.2
done
[ -n "$up" ] || { show_log "$T/slurmctld.log"; die "slurmctld did not start (scontrol ping)"; }
slurmd -f "$SLURM_CONF" || { show_log "$T/slurmd.log"; die "slurmd did not start"; }
idle=""
for _ in $(seq 150); do
  state=$(sinfo -h -n "$HOST" -o %T 2>/dev/null || true)
  if [ "$state" = idle ]; then idle=1; break; fi
  sleep 0.2
done
[ -n "$idle" ] || { show_log "$T/slurmd.log"; show_log "$T/slurmctld.log"; \
  die "slurmd did not start: node $HOST is '${state:-unknown}', not idle"; }
say "slurm up: node $HOST, $CPUS_HERE CPUs, ${MEM_MB} MB, ports $PORT-$((PORT + 1))"

# The README's blocks, verbatim.
block() {
  awk -v m="$1" '
    $0 == "<!-- slurm:" m " -->" { on = 1; next }
    $0 == "<!-- /slurm:" m " -->" { on = 0; next }
    on && !/^```/ { print }' "$ROOT/README.md"
}
block generate.sbatch > "$T/jobs/generate.sbatch"
block submit > "$T/submit.sh"
block resubmit > "$T/resubmit.sh"
for f in "$T/jobs/generate.sbatch" "$T/submit.sh" "$T/resubmit.sh"; do
  [ -s "$f" ] || die "README.md: no block for $(basename "$f") between its slurm markers"
done

# A reduced DragonLeg: data/dragonleg.toml with 192 Latin-hypercube poses + 48 held out, in
# chunks of 12 (20 chunks, 5 a shard, a few seconds each).
awk -v set='sampling.mode="lhs";sampling.poses=192;sampling.validation_fraction=0.1;sampling.test_fraction=0.1;sampling.chunk=12' '
  BEGIN { n = split(set, kv, ";"); for (i = 1; i <= n; i++) { eq = index(kv[i], "="); want[substr(kv[i], 1, eq - 1)] = substr(kv[i], eq + 1) } }
  /^\[/ { sec = $0; gsub(/[][ ]/, "", sec) }
  match($0, /^[A-Za-z_]+ *=/) { k = $0; sub(/ *=.*/, "", k); if ((sec "." k) in want) { print k " = " want[sec "." k]; found[sec "." k] = 1; next } }
  { print }
  END { for (k in want) if (!(k in found)) { print "no key " k > "/dev/stderr"; exit 1 } }' \
  "$ROOT/data/dragonleg.toml" > "$T/config.toml"
export PATH=$BIN_DIR:$PATH
export RUN=$T/run CONFIG=$T/config.toml SHARDS CPUS=1
mkdir -p "$RUN"

say "one machine: helperbones generate"
helperbones generate --quiet --config "$CONFIG" --threads 2 --out "$T/single" >/dev/null

cd "$T/jobs"
count_chunks() { # folder: its chunk files (0 when it does not exist)
  local n=0 f
  for f in "$1"/chunk-*.bin; do [ -e "$f" ] && n=$((n + 1)); done
  echo "$n"
}
wait_gone() { # job ids...: until squeue lists none of them (or the time limit)
  for _ in $(seq 1800); do
    [ -z "$(squeue -h -j "$1" -o %i 2>/dev/null)" ] && return 0
    sleep 1
  done
  die "job $1 still queued after 30 min"
}
job_state() { scontrol -o show job "$1" 2>/dev/null | tr ' ' '\n' | sed -n 's/^JobState=//p' | sort -u | tr '\n' ' '; }

say "submit (README block slurm:submit)"
merge1=$(bash -euo pipefail "$T/submit.sh")
job=$(squeue -h -n hb-generate -o %F | head -n 1)
[ -n "$job" ] || die "no hb-generate job in the queue after the submit block"
say "array job $job, merge job $merge1"

# Cancel task 1 once it has solved at least one chunk (and not all of its 5).
part=$RUN/shard-1.partial
for _ in $(seq 1200); do
  n=$(count_chunks "$part")
  [ "$n" -ge 1 ] && break
  [ -d "$RUN/shard-1" ] && die "task 1 finished before it could be cancelled"
  sleep 0.1
done
scancel "${job}_1"
say "scancel ${job}_1 after $n finished chunk(s)"
wait_gone "${job}_1"
[ -d "$part" ] || die "task 1 left no $part"
kept=$(count_chunks "$part")
{ [ "$kept" -ge 1 ] && [ "$kept" -lt 5 ]; } || die "task 1 kept $kept chunks, expected 1 to 4"
wait_gone "$job"
# The merge job can no longer start (its afterok dependency failed): slurmctld says so at its
# next scheduling pass.
for _ in $(seq 240); do
  reason=$(squeue -h -j "$merge1" -o %r 2>/dev/null || true)
  [ "$reason" = Dependency ] || break
  sleep 0.5
done
say "merge job $merge1: ${reason:-gone}"
[ "$reason" = DependencyNeverSatisfied ] || die "merge job $merge1: expected DependencyNeverSatisfied, got '${reason:-not queued}'"
scancel "$merge1"

say "resubmit task 1 (README block slurm:resubmit)"
merge2=$(REDO=1 bash -euo pipefail "$T/resubmit.sh")
wait_gone "$merge2"
st=$(job_state "$merge2")
[ "$st" = "COMPLETED " ] || { cat "$T/jobs"/slurm-"$merge2".out >&2 2>/dev/null || true; \
  die "merge job $merge2 ended $st"; }
for f in "$T/jobs"/slurm-*.out; do say "$(basename "$f"): $(tail -n 1 "$f")"; done
grep -q "chunks: total 5, loaded $kept, solved $((5 - kept)), recomputed 0" \
  "$T/jobs"/slurm-*_1.out || die "the resubmitted task 1 did not resume from its $kept finished chunks"
grep -q "merged $SHARDS shards" "$T/jobs/slurm-$merge2.out" || die "merge job output: $(cat "$T/jobs/slurm-$merge2.out")"

for f in dataset.json bind.glb poses.csv shapes.exr; do
  cmp "$T/single/$f" "$RUN/dataset/$f" || die "$f: the merged dataset differs from one machine's"
done
say "passed: 4 shards on Slurm (task 1 cancelled after $kept chunks and resumed) merged to the bytes of one machine; $(($(date +%s) - start_time)) s after the build"
