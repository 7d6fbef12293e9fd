#!/usr/bin/env bash
# One Slurm task per node (started by brickray.sbatch through srun): this node's DataServer and
# workers, and on node 0 the master. Stops them on SIGTERM (scancel, the end of the job) and
# unlinks this node's shared-memory segment if a killed DataServer left it.
#   node.sh BIN RUN STORE MASTER PEERS WORKERS CACHE THREADS
set -uo pipefail
bin=$1 run=$2 store=$3 master=$4 peers=$5 workers=$6 cache=$7 threads=$8
node=${SLURM_NODEID:?node.sh runs as a Slurm task}
job=${SLURM_JOB_ID:?}
IFS=, read -r -a peer <<< "$peers"
nodes=${#peer[@]}
host=${master%:*}
port=${master##*:}
shm=/brickray-slurm-$job-node$node
local=/tmp/brickray-slurm-$job-node$node  # node-local: the Unix socket
mkdir -p "$local"
chmod 700 "$local"
socket=$local/dataserver.sock
tls=(--tls-ca "$run/tls/ca.pem")
tlsServe=(--tls-cert "$run/tls/cert.pem" --tls-key "$run/tls/key.pem" "${tls[@]}")
pids=()

stop() {
  trap - TERM INT
  for p in "${pids[@]}"; do kill -TERM "$p" 2> /dev/null; done
  for p in "${pids[@]}"; do wait "$p" 2> /dev/null; done
  rm -f "/dev/shm${shm}"
  rm -rf "$local"
  echo "node $node: stopped"
  exit 0
}
trap stop TERM INT

wait_for() {  # LOG TEXT: until LOG has TEXT (60 s)
  for _ in $(seq 600); do
    grep -q "$2" "$1" 2> /dev/null && return 0
    sleep 0.1
  done
  echo "node $node: timed out waiting for '$2' in $1:" >&2
  tail -5 "$1" >&2
  return 1
}

"$bin/brickray-dataserver" --store "$store" --socket "$socket" --cache-bytes "$cache" --node "$node" \
  --nodes "$nodes" --listen "${peer[$node]}" --peers "$peers" --shm-name "$shm" \
  --secret-file "$run/secret" "${tlsServe[@]}" > "$run/dataserver$node.log" 2>&1 &
pids+=($!)
wait_for "$run/dataserver$node.log" " ready: " || stop

if [[ $node -eq 0 ]]; then
  "$bin/brickray-master" --data "$store" --listen "$master" --worker-listen "$host:$((port + 1))" \
    --dataservers "$peers" --token-file "$run/token" --secret-file "$run/secret" "${tlsServe[@]}" \
    > "$run/master.log" 2>&1 &
  pids+=($!)
  wait_for "$run/master.log" "master ready: " || stop
fi

threadArgs=()
[[ $threads -gt 0 ]] && threadArgs=(--threads "$threads")
for w in $(seq 0 $((workers - 1))); do
  name=node$node-worker$w
  "$bin/brickray-worker" --master "$host:$((port + 1))" --dataserver "$socket" --node "$node" --name "$name" \
    --secret-file "$run/secret" "${tls[@]}" "${threadArgs[@]}" > "$run/$name.log" 2>&1 &
  pids+=($!)
done
echo "node $node ($(hostname)): dataserver ${peer[$node]}, $workers worker(s)$([[ $node -eq 0 ]] && echo ", master $master")"
# Until SIGTERM; a process that ends takes the node's task down (srun --kill-on-bad-exit).
wait -n "${pids[@]}"
echo "node $node: a process ended; stopping the node" >&2
stop
