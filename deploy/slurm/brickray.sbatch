#!/usr/bin/env bash
# brickray on a Slurm allocation: one DataServer and W workers per allocated node, the master on
# the first node. Submit from a directory on the shared filesystem:
#
#   sbatch --nodes 4 deploy/slurm/brickray.sbatch STORE [--workers-per-node W] [--cache-bytes B]
#          [--threads T] [--port P]
#   salloc --nodes 4 deploy/slurm/brickray.sbatch STORE ...      (interactive: the same, in the
#                                                                  allocation; Ctrl-C ends it)
#
# STORE is a brickray store (Zarr v3) on a path every node reads. Once every worker is
# registered, the master's address is written to $SLURM_SUBMIT_DIR/brickray-master-$JOB.addr
# and the client token to brickray-master-$JOB.token (mode 0600), and both are printed:
#
#   brickray client --master $(cat brickray-master-$JOB.addr) --token-file brickray-master-$JOB.token \
#                   --tls-ca brickray-$JOB/tls/ca.pem SCENE.json --orbit 36
#
# Every TCP port uses TLS (a CA and one certificate naming every node's address, made here with
# openssl) and every process authenticates (the token for clients, a cluster secret for workers
# and DataServers), kept in $SLURM_SUBMIT_DIR/brickray-$JOB/ (mode 0700). The job runs until
# cancelled (scancel) or its time limit; then every process gets SIGTERM, each DataServer
# removes its shared-memory segment, and deploy/slurm/node.sh unlinks any segment left by a
# killed one.
#SBATCH --job-name=brickray
#SBATCH --ntasks-per-node=1
#SBATCH --output=brickray-%j.log
set -euo pipefail

usage() {
  sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
}
[[ $# -ge 1 && $1 != -h && $1 != --help ]] || usage
store=$1
shift
workers=1 cache=1G threads=0 port=0
while [[ $# -gt 0 ]]; do
  case $1 in
    --workers-per-node) workers=$2; shift 2 ;;
    --cache-bytes) cache=$2; shift 2 ;;
    --threads) threads=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    *) echo "brickray.sbatch: unknown option '$1'" >&2; usage ;;
  esac
done
: "${SLURM_JOB_ID:?brickray.sbatch runs inside a Slurm allocation (sbatch or salloc)}"
job=$SLURM_JOB_ID
submit=${SLURM_SUBMIT_DIR:-$PWD}
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# sbatch runs a copy of this script from the spool: find node.sh and the binaries from the
# submission directory or $BRICKRAY_HOME (the repository or install prefix).
home=${BRICKRAY_HOME:-}
for d in "$home" "$here/../.." "$submit"; do
  if [[ -n $d && -x $d/deploy/slurm/node.sh ]]; then home=$(cd "$d" && pwd); break; fi
done
[[ -x $home/deploy/slurm/node.sh ]] || { echo "brickray.sbatch: set BRICKRAY_HOME to the brickray checkout" >&2; exit 2; }
source "$home/deploy/secrets.sh"
bin=${BRICKRAY_BIN:-$home/build/bin}
[[ -d $store ]] || { echo "brickray.sbatch: STORE '$store' is not a folder every node can read" >&2; exit 2; }
store=$(cd "$store" && pwd)

# The nodes, in Slurm's order, and their addresses (NodeAddr; the name when it has none).
mapfile -t names < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
nodes=${#names[@]}
addrs=()
for n in "${names[@]}"; do
  a=$(scontrol show node "$n" -o | sed -n 's/.*NodeAddr=\([^ ]*\).*/\1/p')
  addrs+=("${a:-$n}")
done
# Ports: from --port, else derived from the job id (several jobs may share a node).
if [[ $port -eq 0 ]]; then port=$((20000 + (job % 2000) * 16)); fi
peers=""
for i in $(seq 0 $((nodes - 1))); do
  peers+="${peers:+,}${addrs[$i]}:$((port + 2 + i))"
done

run=$submit/brickray-$job
mkdir -p "$run"
chmod 700 "$run"
umask 077
brickray_random_hex > "$run/token"; echo >> "$run/token"
brickray_random_hex > "$run/secret"; echo >> "$run/secret"
# TLS: a CA for this job and one certificate for every node's address.
mkdir -p "$run/tls"
san="DNS:localhost,IP:127.0.0.1"
for a in "${addrs[@]}" "${names[@]}"; do
  if [[ $a =~ ^[0-9.]+$ ]]; then san+=",IP:$a"; else san+=",DNS:$a"; fi
done
brickray_make_tls "$run/tls" 30 "brickray job $job" "$san" "$run/tls/openssl.log"
rm -f "$run/tls/ca.key" "$run/tls/cert.csr" "$run/tls/ca.srl" "$run/tls/san.ext"
chmod 644 "$run/tls/ca.pem" "$run/tls/cert.pem"

master="${addrs[0]}:$port"
echo "brickray: job $job, $nodes node(s) (${names[*]}), $workers worker(s) per node, master $master, store $store"
# One task per node: its DataServer and workers (and on node 0 the master).
srun --nodes "$nodes" --ntasks "$nodes" --ntasks-per-node 1 --kill-on-bad-exit=1 \
  "$home/deploy/slurm/node.sh" "$bin" "$run" "$store" "$master" "$peers" "$workers" "$cache" "$threads" &
step=$!
stop() {
  trap - TERM INT
  kill -TERM "$step" 2> /dev/null || true
  wait "$step" 2> /dev/null || true
  rm -f "$submit/brickray-master-$job.addr" "$submit/brickray-master-$job.token"
  echo "brickray: job $job stopped"
}
trap stop TERM INT

if "$bin/brickray" status --master "$master" --token-file "$run/token" --tls-ca "$run/tls/ca.pem" \
  --wait-workers $((nodes * workers)) --timeout-ms 300000 > "$run/status.json"; then
  cp "$run/token" "$submit/brickray-master-$job.token.tmp"
  chmod 600 "$submit/brickray-master-$job.token.tmp"
  mv "$submit/brickray-master-$job.token.tmp" "$submit/brickray-master-$job.token"
  echo "$master" > "$submit/brickray-master-$job.addr.tmp"
  mv "$submit/brickray-master-$job.addr.tmp" "$submit/brickray-master-$job.addr"
  echo "brickray: ready: master $master (in $submit/brickray-master-$job.addr), client token in" \
    "$submit/brickray-master-$job.token, TLS CA in $run/tls/ca.pem"
else
  echo "brickray: the workers did not all register; see $run/*.log" >&2
  stop
  exit 1
fi
wait "$step" || true
stop
