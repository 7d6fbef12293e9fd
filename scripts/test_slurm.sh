#!/usr/bin/env bash
# deploy/slurm/brickray.sbatch, tested for real on this machine: installs Debian's slurm-wlm
# (22.05) if needed, writes a temporary slurm.conf with two nodes n1 and n2 on 127.0.0.1 (two
# slurmd on one host; auth/none, which 22.05 accepts for a local test), starts slurmctld and
# both slurmd, submits the job on both nodes, streams an orbit from it with `brickray client`,
# checks every frame equals the single-process render, cancels the job and checks that no
# brickray process and no shared-memory segment is left, then stops the daemons.
# Needs root (slurmd runs jobs as any user); without it, it says so and exits 77 (skipped).
#   scripts/test_slurm.sh [BUILD_DIR]
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${1:-${BRICKRAY_BUILD_DIR:-$root/build}}"
bin=$build/bin
skip() { echo "test_slurm: SKIPPED: $*"; exit 77; }
fail() { echo "test_slurm: FAILED: $*" >&2; exit 1; }
[[ $(id -u) -eq 0 ]] || skip "needs root to run slurmctld and slurmd"
if ! command -v slurmctld > /dev/null || ! command -v slurmd > /dev/null; then
  echo "test_slurm: installing slurm-wlm (Debian's Slurm 22.05)"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm > /tmp/test_slurm_apt.log 2>&1 ||
    skip "cannot install slurm-wlm (see /tmp/test_slurm_apt.log)"
fi
[[ -x $bin/brickray ]] || fail "no $bin/brickray: build first (scripts/build.sh)"

dir=$(mktemp -d /tmp/brickray-slurm-test.XXXXXX)
conf=$dir/slurm.conf
ctld_port=$((16800 + RANDOM % 100 * 2))
base=$((17000 + RANDOM % 400 * 2))
host=$(hostname -s)
cat > "$conf" << CONF
ClusterName=brickraytest
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$base
AuthType=auth/none
CredType=cred/none
ProctrackType=proctrack/pgid
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool-%n
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd-%n.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd-%n.log
MpiDefault=none
ReturnToService=2
KillWait=10
NodeName=n1 NodeHostname=$host NodeAddr=127.0.0.1 Port=$((base + 1)) CPUs=2 RealMemory=1000 State=UNKNOWN
NodeName=n2 NodeHostname=$host NodeAddr=127.0.0.1 Port=$((base + 2)) CPUs=2 RealMemory=1000 State=UNKNOWN
PartitionName=brickray Nodes=n1,n2 Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE
CONF
mkdir -p "$dir/state" "$dir/submit"
export SLURM_CONF=$conf
daemons=()
cleanup() {
  [[ -n ${job:-} ]] && scancel "$job" 2> /dev/null
  for p in "${daemons[@]}"; do kill -TERM "$p" 2> /dev/null; done
  for p in "${daemons[@]}"; do wait "$p" 2> /dev/null; done
  rm -rf "$dir"
}
trap cleanup EXIT
slurmctld -D -f "$conf" > "$dir/slurmctld.out" 2>&1 & daemons+=($!)
for n in n1 n2; do slurmd -D -N "$n" -f "$conf" > "$dir/slurmd-$n.out" 2>&1 & daemons+=($!); done
ok=0
for _ in $(seq 300); do
  if [[ $(sinfo -h -N -o '%N %t' 2> /dev/null | grep -c 'idle') -eq 2 ]]; then ok=1; break; fi
  sleep 0.2
done
[[ $ok -eq 1 ]] || { tail -5 "$dir"/slurm*.log "$dir"/*.out >&2; skip "slurmctld and two slurmd did not come up here (logs above)"; }
echo "test_slurm: slurmctld and slurmd n1, n2 up: $(sinfo -h -N -o '%N:%t' | tr '\n' ' ')"

# The store: a built-in 96³ field in 32³ bricks (27 chunks: both nodes own some), so that the
# test needs nothing from ../shared.
store=$dir/submit/vol.zarr
"$bin/brickray" ingest procedural:sphere:96 -o "$store" --brick 32 > "$dir/ingest.log" 2>&1 ||
  fail "ingest (see $dir/ingest.log)"
cat > "$dir/submit/scene.json" << SCENE
{"volume": {"path": "$store"}, "camera": {"eye": [3, 2.5, 2], "lookAt": [0, 0, 0], "up": [0, 0, 1]},
 "image": {"width": 96, "height": 72}, "render": {"mode": "xray", "xray": {"muScale": 0.02}}}
SCENE

cd "$dir/submit"
job=$(BRICKRAY_HOME=$root BRICKRAY_BIN=$bin sbatch --parsable -N 2 -D "$dir/submit" \
  "$root/deploy/slurm/brickray.sbatch" "$store" --workers-per-node 1 --threads 1 --cache-bytes 32M) ||
  fail "sbatch refused the job"
echo "test_slurm: submitted job $job"
for _ in $(seq 600); do [[ -f brickray-master-$job.addr ]] && break; sleep 0.2; done
[[ -f brickray-master-$job.addr ]] || { cat brickray-$job.log brickray-$job/*.log 2> /dev/null | tail -30 >&2; fail "no brickray-master-$job.addr after 120 s"; }
master=$(cat "brickray-master-$job.addr")
[[ $(stat -c %a "brickray-master-$job.token") == 600 ]] || fail "the token file is not mode 0600"
echo "test_slurm: master $master: $(grep -o 'ready: .*' brickray-$job.log | head -1)"
"$bin/brickray" client --master "$master" --token-file "brickray-master-$job.token" \
  --tls-ca "brickray-$job/tls/ca.pem" scene.json --orbit 4 -o frames > client.log 2>&1 ||
  { cat client.log >&2; fail "brickray client"; }
"$bin/brickray" render scene.json --orbit 4 -o ref.png > render.log 2>&1 || fail "brickray render"
for i in 000 001 002 003; do
  cmp -s "frames/orbit_$i.png" "ref_$i.png" || fail "orbit frame $i differs from the single-process render"
done
nodes=$(python3 -c "import json; print(sorted({w['node'] for w in json.load(open('brickray-$job/status.json'))['workers']}))")
echo "test_slurm: 4 orbit frames equal the single-process render; workers on nodes $nodes"

scancel "$job"
for _ in $(seq 300); do [[ -z $(squeue -h -j "$job" 2> /dev/null) ]] && break; sleep 0.2; done
[[ -z $(squeue -h -j "$job" 2> /dev/null) ]] || fail "job $job still in the queue 60 s after scancel"
left=$(ls /dev/shm | grep "brickray-slurm-$job-" || true)
[[ -z $left ]] || fail "shared-memory segments left: $left"
procs=$(pgrep -f "brickray-slurm-$job-node|brickray-$job/" || true)
[[ -z $procs ]] || fail "processes left: $procs"
[[ ! -f brickray-master-$job.addr ]] || fail "the address file outlived the job"
job=""
echo "test_slurm: PASSED: job cancelled, no process or segment left"
