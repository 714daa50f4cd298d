#!/usr/bin/env bash
# Render farm test (docs/pipeline.md): a 5-frame sequence rendered as chunks
# of a Slurm job array on a one-node cluster started here on localhost, compared
# bit for bit with one local run; a re-run frame must be bit-identical on both
# paths; every chunk's log must be self-contained.
#
#   tests/farm/slurm_chunk_test.sh BOKEH_EXE [WORKDIR]
#
# Installs slurmctld slurmd slurm-client munge with apt-get when missing (root
# only).  When Slurm cannot be installed or started, it runs the documented
# stand-in instead (the same chunk script, sequentially, with
# SLURM_ARRAY_TASK_ID set) and says so: "MODE: stand-in (why)".  With
# BOKEH_FARM_REQUIRE_SLURM=1 the stand-in counts as a failure; with
# BOKEH_FARM_STANDIN=1 the stand-in runs without trying Slurm.  Exit 0 = pass,
# 1 = fail, 77 = skipped (no oiiotool to make the input).
set -u
BOKEH=${1:?usage: slurm_chunk_test.sh BOKEH_EXE [WORKDIR]}
BOKEH=$(readlink -f "$BOKEH")
W=${2:-$(mktemp -d /tmp/bokeh_farm_XXXXXX)}
mkdir -p "$W"
W=$(readlink -f "$W")
rm -rf "$W/in" "$W/local" "$W/farm" "$W/rerun_local" "$W/rerun_farm" "$W/logs" "$W/slurm" "$W/chunk.sh"
FRAMES=1001-1005
CHUNK=2
NTASKS=3  # ceil(5 / 2)
FLAGS="--focus-depth 2 --max-radius 8 --cpu --threads 1"
say() { echo "farm: $*"; }
fail() { echo "farm: FAIL: $*"; cleanup; exit 1; }

CTLD_PID=""; SLURMD_PID=""; MUNGED_STARTED=""
cleanup() {
  for p in $SLURMD_PID $CTLD_PID; do
    if [ -n "$p" ] && kill -0 "$p" 2>/dev/null; then
      kill "$p" 2>/dev/null
      for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
      kill -9 "$p" 2>/dev/null
    fi
  done
  SLURMD_PID=""; CTLD_PID=""
  if [ -n "$MUNGED_STARTED" ] && [ -f "$MUNGED_STARTED" ]; then
    mp=$(cat "$MUNGED_STARTED" 2>/dev/null)
    [ -n "$mp" ] && kill "$mp" 2>/dev/null
    MUNGED_STARTED=""
  fi
}
trap cleanup EXIT

command -v oiiotool >/dev/null || { say "SKIP: oiiotool (openimageio-tools) is needed to make the input"; exit 77; }

# ---- the input: 5 frames, a checker that changes per frame over a depth ramp ----
mkdir -p "$W/in" "$W/local" "$W/farm" "$W/rerun_local" "$W/rerun_farm" "$W/logs"
for f in 1001 1002 1003 1004 1005; do
  w=$((3 + f % 7))
  oiiotool --pattern checker:width=$w:height=$w:color1=0.1,0.2,0.3,1:color2=3,2,1,1 64x48 4 --chnames R,G,B,A \
    --pattern fill:top=1:bottom=6 64x48 1 --chnames Z --chappend -d float --attrib DateTime "2026:01:01 00:00:00" \
    -o "$W/in/shot.$f.exr" || fail "oiiotool could not write the input"
done

# ---- one local run: the reference ----
"$BOKEH" render "$W/in/shot.####.exr" -o "$W/local/out.####.exr" --frames $FRAMES $FLAGS >"$W/logs/local.log" 2>&1 ||
  { cat "$W/logs/local.log"; fail "the local run failed"; }
"$BOKEH" render "$W/in/shot.####.exr" -o "$W/rerun_local/out.####.exr" --frames 1003 $FLAGS >"$W/logs/rerun_local.log" 2>&1 ||
  fail "the local re-run failed"

# ---- the chunk script, as a job array runs it ----
cat >"$W/chunk.sh" <<CHUNK
#!/usr/bin/env bash
# one chunk of the shot: SLURM_ARRAY_TASK_ID picks the frames
exec "$BOKEH" render "$W/in/shot.####.exr" -o "\${OUT_DIR:-$W/farm}/out.####.exr" --frames \${FRAMES:-$FRAMES} \\
  --chunk-size $CHUNK --chunk-index "\${SLURM_ARRAY_TASK_ID:?not in a job array}" --skip-existing $FLAGS
CHUNK
chmod +x "$W/chunk.sh"

# ---- try a real one-node Slurm cluster ----
MODE=""
why=""
start_slurm() {
  if [ "${BOKEH_FARM_STANDIN:-0}" = 1 ]; then why="BOKEH_FARM_STANDIN=1"; return 1; fi
  if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
    if [ "$(id -u)" != 0 ]; then why="Slurm is not installed and we are not root"; return 1; fi
    say "installing slurmctld slurmd slurm-client munge (apt-get)"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurmctld slurmd slurm-client munge >"$W/logs/apt.log" 2>&1 ||
      { DEBIAN_FRONTEND=noninteractive apt-get update -q >>"$W/logs/apt.log" 2>&1 &&
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurmctld slurmd slurm-client munge >>"$W/logs/apt.log" 2>&1; } ||
      { why="apt-get install failed (logs/apt.log)"; return 1; }
  fi
  [ "$(id -u)" = 0 ] || { why="starting munge and slurmd needs root"; return 1; }
  # munge: the package made the key; run our own daemon unless one answers already
  if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    install -d -o munge -g munge /run/munge 2>/dev/null || install -d /run/munge
    runuser -u munge -- /usr/sbin/munged --pid-file=/run/munge/bokeh_farm_munged.pid >"$W/logs/munged.log" 2>&1 ||
      { why="munged did not start (logs/munged.log)"; return 1; }
    MUNGED_STARTED=/run/munge/bokeh_farm_munged.pid
    for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.1; done
    munge -n 2>/dev/null | unmunge >/dev/null 2>&1 || { why="munge does not answer"; return 1; }
  fi
  local S="$W/slurm" host node port
  mkdir -p "$S/state" "$S/spool"
  host=$(hostname)
  node=$(slurmd -C 2>/dev/null | head -1)
  case "$node" in NodeName=*) ;; *) why="slurmd -C printed no node line"; return 1 ;; esac
  port=$((20000 + $$ % 20000))
  cat >"$S/slurm.conf" <<CONF
ClusterName=bokehfarm
SlurmctldHost=$host
SlurmctldPort=$port
SlurmdPort=$((port + 1))
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$S/state
SlurmdSpoolDir=$S/spool
SlurmctldPidFile=$S/slurmctld.pid
SlurmdPidFile=$S/slurmd.pid
SlurmctldLogFile=$S/slurmctld.log
SlurmdLogFile=$S/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MailProg=/bin/true
ReturnToService=2
SchedulerParameters=batch_sched_delay=0,sched_min_interval=0
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
$node
PartitionName=farm Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
  export SLURM_CONF="$S/slurm.conf"
  setsid slurmctld -D -f "$SLURM_CONF" >"$S/slurmctld.out" 2>&1 &
  CTLD_PID=$!
  setsid slurmd -D -f "$SLURM_CONF" >"$S/slurmd.out" 2>&1 &
  SLURMD_PID=$!
  for _ in $(seq 150); do
    st=$(sinfo -h -o %t 2>/dev/null | head -1)
    [ "$st" = idle ] && return 0
    kill -0 "$CTLD_PID" 2>/dev/null && kill -0 "$SLURMD_PID" 2>/dev/null || break
    sleep 0.2
  done
  why="the cluster did not come up (sinfo: '${st:-}'; see $S/slurmctld.log, $S/slurmd.log)"
  return 1
}

wait_job() {  # JOBID: poll squeue until the job has left the queue (at most 180 s)
  for _ in $(seq 900); do
    [ -z "$(squeue -h -j "$1" 2>/dev/null)" ] && return 0
    sleep 0.2
  done
  return 1
}

if start_slurm; then
  MODE=slurm
  say "MODE: slurm (one-node cluster on $(hostname), $(sinfo -V 2>/dev/null))"
  jid=$(sbatch --parsable --array=0-$((NTASKS - 1)) --cpus-per-task=1 -J bokeh_chunks \
        -o "$W/logs/chunk_%a.log" -e "$W/logs/chunk_%a.log" "$W/chunk.sh") || fail "sbatch failed"
  say "submitted job array $jid (tasks 0-$((NTASKS - 1)), chunks of $CHUNK frames)"
  wait_job "$jid" || fail "job array $jid did not finish in 180 s"
  scontrol show job "$jid" 2>/dev/null | grep -E "JobId=|JobState=|ExitCode=" | sed 's/^/farm:   /' | head -20
  # re-run frame 1003's chunk (task 1) as a new job into another directory
  jid2=$(sbatch --parsable --array=1 --cpus-per-task=1 -J bokeh_rerun --export=ALL,OUT_DIR="$W/rerun_farm",FRAMES=$FRAMES \
         -o "$W/logs/rerun_%a.log" -e "$W/logs/rerun_%a.log" "$W/chunk.sh") || fail "sbatch (re-run) failed"
  wait_job "$jid2" || fail "re-run job $jid2 did not finish"
  cleanup
else
  MODE="stand-in"
  say "MODE: stand-in ($why): the chunk script runs sequentially with SLURM_ARRAY_TASK_ID set"
  cleanup
  for t in $(seq 0 $((NTASKS - 1))); do
    SLURM_ARRAY_TASK_ID=$t "$W/chunk.sh" >"$W/logs/chunk_$t.log" 2>&1
  done
  SLURM_ARRAY_TASK_ID=1 OUT_DIR="$W/rerun_farm" "$W/chunk.sh" >"$W/logs/rerun_1.log" 2>&1
fi

# ---- checks ----
ok=1
for t in $(seq 0 $((NTASKS - 1))); do
  L="$W/logs/chunk_$t.log"
  [ -f "$L" ] || { say "chunk $t wrote no log"; ok=0; continue; }
  for want in "sequence: host" "command: " "frames: " "bokeh render: summary: "; do
    grep -q "$want" "$L" || { say "chunk $t log lacks \"$want\""; ok=0; }
  done
  grep -q "array task $t" "$L" || { say "chunk $t log does not name its array task"; ok=0; }
  grep -q " 0 failed, 0 missing" "$L" || { say "chunk $t had failures:"; cat "$L"; ok=0; }
done
for f in 1001 1002 1003 1004 1005; do
  a="$W/local/out.$f.exr"; b="$W/farm/out.$f.exr"
  if [ ! -s "$a" ] || [ ! -s "$b" ]; then say "frame $f: output missing (local $a, farm $b)"; ok=0; continue; fi
  if cmp -s "$a" "$b"; then say "frame $f: farm == local (bit-identical, $(stat -c %s "$a") bytes)"
  else say "frame $f: farm and local outputs DIFFER"; ok=0; fi
done
# re-runs: frame 1003 again, on each path
cmp -s "$W/local/out.1003.exr" "$W/rerun_local/out.1003.exr" && say "re-run frame 1003, local: bit-identical" ||
  { say "re-run frame 1003, local: DIFFERS"; ok=0; }
for f in 1003 1004; do
  cmp -s "$W/farm/out.$f.exr" "$W/rerun_farm/out.$f.exr" && say "re-run frame $f, $MODE: bit-identical" ||
    { say "re-run frame $f, $MODE: DIFFERS or missing"; ok=0; }
done
say "logs in $W/logs (chunk_0.log ...)"
sed 's/^/farm: chunk_0.log | /' "$W/logs/chunk_0.log"
[ $ok = 1 ] || fail "see above"
if [ "$MODE" != slurm ] && [ "${BOKEH_FARM_REQUIRE_SLURM:-0}" = 1 ]; then fail "Slurm was required (BOKEH_FARM_REQUIRE_SLURM=1)"; fi
say "PASS ($MODE)"
exit 0
