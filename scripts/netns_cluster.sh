#!/usr/bin/env bash
# The cluster across emulated hosts: the master, the client and each node (its DataServer and
# workers) in a network namespace of their own, joined by veth pairs through a bridge in a
# further namespace, every link shaped with tc netem (rate and delay). Nothing crosses loopback
# between them: every byte goes over a shaped link, with TLS and the cluster's secrets as beyond
# one machine. For each profile and fetch mode it streams a cold orbit and reports fps, latency
# seen by the client, brick bytes moved between nodes and the time loads waited for them.
# With --link-cut it also cuts node 1's link for 2 s mid-orbit and checks every frame against
# the single-process render.
#
#   scripts/netns_cluster.sh SCENE.json STORE [--nodes N] [--frames F] [--profiles "gbe tengbe wan"]
#                            [--fetch "peer store"] [--cache-bytes B] [--link-cut] [-o OUT]
#
# Profiles (one-way latency between two hosts, each link's rate): gbe 1 Gb/s 0.1 ms (DeMarle et
# al.'s cluster), tengbe 10 Gb/s 0.05 ms, wan 100 Mb/s 10 ms. The delay needs the kernel's netem
# qdisc; where it is missing the links are rate-shaped with tbf only, and the script says so
# (column delay_emulated). Needs root (ip netns, tc); exits 77 without it. Writes OUT/netns.tsv and OUT/<profile>-<fetch>/ (logs, summary.json).
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/deploy/secrets.sh"
bin=${BRICKRAY_BIN:-$root/build/bin}
[[ $(id -u) -eq 0 ]] || { echo "netns_cluster: SKIPPED: needs root (ip netns, tc)"; exit 77; }
[[ $# -ge 2 ]] || { sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
scene=$(realpath "$1") store=$(realpath "$2")
shift 2
nodes=2 frames=24 profiles="gbe tengbe wan" fetches="peer store" cache=256M linkcut=0 out=out/netns
while [[ $# -gt 0 ]]; do
  case $1 in
    --nodes) nodes=$2; shift 2 ;;
    --frames) frames=$2; shift 2 ;;
    --profiles) profiles=$2; shift 2 ;;
    --fetch) fetches=$2; shift 2 ;;
    --cache-bytes) cache=$2; shift 2 ;;
    --link-cut) linkcut=1; shift ;;
    -o) out=$2; shift 2 ;;
    *) echo "netns_cluster: unknown option '$1'" >&2; exit 2 ;;
  esac
done
mkdir -p "$out"
out=$(realpath "$out")
tag=brn$$  # namespace and interface prefix of this run
sw=$tag-sw

profile() {  # NAME -> "RATE DELAY BURST" (per link; a host-to-host path crosses two links)
  case $1 in
    gbe) echo "1gbit 0.05ms 1mb" ;;
    tengbe) echo "10gbit 0.025ms 8mb" ;;
    wan) echo "100mbit 5ms 256kb" ;;
    *) echo "netns_cluster: unknown profile '$1' (gbe, tengbe, wan)" >&2; exit 2 ;;
  esac
}

hosts=(m c)
for i in $(seq 0 $((nodes - 1))); do hosts+=("n$i"); done
addr() {  # host -> IP
  case $1 in m) echo 10.77.0.2 ;; c) echo 10.77.0.3 ;; n*) echo "10.77.0.$((10 + ${1#n}))" ;; esac
}

teardown() {
  for h in "${hosts[@]}"; do ip netns del "$tag-$h" 2> /dev/null; done
  ip netns del "$sw" 2> /dev/null
}
pids=()
stopAll() {
  local pid
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2> /dev/null; done
  for pid in "${pids[@]}"; do wait "$pid" 2> /dev/null; done
  pids=()
}
cleanup() {
  stopAll
  teardown
  rm -f /dev/shm/brickray-$tag-* 2> /dev/null
}
trap cleanup EXIT

# netem (delay) is a kernel module some kernels lack; tbf (rate) is nearly always there.
netem=0
ip netns add "$tag-probe"
ip -n "$tag-probe" link add p0 type veth peer name p1
ip netns exec "$tag-probe" tc qdisc add dev p0 root netem delay 1ms 2> /dev/null && netem=1
ip netns del "$tag-probe"
[[ $netem -eq 1 ]] || echo "netns_cluster: this kernel has no netem qdisc: links are rate-shaped (tbf) but add no delay" >&2

setup() {  # RATE DELAY BURST
  local rate=$1 delay=$2 burst=$3
  ip netns add "$sw"
  ip -n "$sw" link add br0 type bridge
  ip -n "$sw" link set br0 up
  for h in "${hosts[@]}"; do
    ip netns add "$tag-$h"
    ip link add "$tag-$h-a" type veth peer name "$tag-$h-b"
    ip link set "$tag-$h-a" netns "$tag-$h"
    ip link set "$tag-$h-b" netns "$sw"
    ip -n "$tag-$h" link set "$tag-$h-a" name eth0
    ip -n "$tag-$h" addr add "$(addr "$h")/24" dev eth0
    ip -n "$tag-$h" link set eth0 up
    ip -n "$tag-$h" link set lo up
    ip -n "$sw" link set "$tag-$h-b" master br0
    ip -n "$sw" link set "$tag-$h-b" up
    # Both directions of the link: the host's egress and the switch's egress towards it.
    for side in "$tag-$h eth0" "$sw $tag-$h-b"; do
      read -r ns dev <<< "$side"
      if [[ $netem -eq 1 ]]; then
        ip netns exec "$ns" tc qdisc add dev "$dev" root netem rate "$rate" delay "$delay" limit 100000
      else
        ip netns exec "$ns" tc qdisc add dev "$dev" root tbf rate "$rate" burst "$burst" latency 100ms
      fi
    done
  done
}

run=$out/run
mkdir -p "$run"
chmod 700 "$run"
umask 077
for f in token secret; do brickray_random_hex > "$run/$f"; echo >> "$run/$f"; done
san="IP:127.0.0.1"
for h in "${hosts[@]}"; do san+=",IP:$(addr "$h")"; done
brickray_make_tls "$run" 2 "brickray netns" "$san" /dev/null
umask 022
tlsServe=(--tls-cert "$run/cert.pem" --tls-key "$run/key.pem" --tls-ca "$run/ca.pem")

waitFor() {  # LOG TEXT
  for _ in $(seq 600); do grep -q "$2" "$1" 2> /dev/null && return 0; sleep 0.1; done
  echo "netns_cluster: timed out waiting for '$2' in $1" >&2; tail -5 "$1" >&2; return 1
}

startCluster() {  # FETCH DIR
  local fetch=$1 dir=$2 peers=""
  for i in $(seq 0 $((nodes - 1))); do peers+="${peers:+,}$(addr "n$i"):7010"; done
  for i in $(seq 0 $((nodes - 1))); do
    ip netns exec "$tag-n$i" "$bin/brickray-dataserver" --store "$store" --socket "$run/n$i.sock" \
      --cache-bytes "$cache" --node "$i" --nodes "$nodes" --listen "$(addr "n$i"):7010" --peers "$peers" \
      --fetch "$fetch" --shm-name "/brickray-$tag-n$i" --secret-file "$run/secret" "${tlsServe[@]}" \
      > "$dir/dataserver$i.log" 2>&1 &
    pids+=($!)
  done
  for i in $(seq 0 $((nodes - 1))); do waitFor "$dir/dataserver$i.log" " ready: " || return 1; done
  ip netns exec "$tag-m" "$bin/brickray-master" --data "$store" --listen "$(addr m):7000" \
    --worker-listen "$(addr m):7001" --dataservers "$peers" --token-file "$run/token" --secret-file "$run/secret" \
    "${tlsServe[@]}" > "$dir/master.log" 2>&1 &
  pids+=($!)
  waitFor "$dir/master.log" "master ready: " || return 1
  for i in $(seq 0 $((nodes - 1))); do
    ip netns exec "$tag-n$i" "$bin/brickray-worker" --master "$(addr m):7001" --dataserver "$run/n$i.sock" \
      --name "n$i" --threads 1 --secret-file "$run/secret" --tls-ca "$run/ca.pem" > "$dir/worker$i.log" 2>&1 &
    pids+=($!)
  done
  ip netns exec "$tag-c" "$bin/brickray" status --master "$(addr m):7000" --token-file "$run/token" \
    --tls-ca "$run/ca.pem" --wait-workers "$nodes" --timeout-ms 60000 > "$dir/status.json"
}

client() {  # DIR EXTRA...
  local dir=$1
  shift
  ip netns exec "$tag-c" "$bin/brickray" client --master "$(addr m):7000" --token-file "$run/token" \
    --tls-ca "$run/ca.pem" "$scene" --orbit "$frames" --pipeline 2 "$@" > "$dir/client.log" 2>&1
}

summarize() {  # PROFILE FETCH DIR -> a TSV line
  python3 - "$@" << 'PY'
import json, sys, re, statistics
profile, fetch, d = sys.argv[1:4]
s = json.load(open(f"{d}/frames/summary.json"))
fr = [f for f in s["frames"] if f.get("sequence") == "orbit"] or s["frames"]
lat = [f["latencyMs"] for f in fr]
log = open(f"{d}/client.log").read()
m = re.search(r"orbit: \d+ frame\(s\) in ([0-9.]+) s, ([0-9.]+) fps", log)
fps = float(m.group(2)) if m else float("nan")
peer = sum(f["peerBytes"] for f in fr) / len(fr) / 1e6
wait = sum(f.get("peerWaitMs", 0) for f in fr) / len(fr)
store = sum(f["storeBytes"] for f in fr) / len(fr) / 1e6
print(f"{profile}\t{fetch}\t{len(fr)}\t{fps:.2f}\t{statistics.median(lat):.1f}\t{max(lat):.1f}\t{peer:.2f}\t{wait:.1f}\t{store:.2f}")
PY
}

# The store's files in the page cache first: the first profile must not pay for the disk.
find "$store" -type f -exec cat {} + > /dev/null
printf 'profile\tdelay_emulated\tfetch\tframes\tfps\tlatency_median_ms\tlatency_max_ms\tpeer_MB_per_frame\tpeer_wait_ms_per_frame\tstore_MB_per_frame\n' > "$out/netns.tsv"
for p in $profiles; do
  read -r rate delay burst <<< "$(profile "$p")"
  for fetch in $fetches; do
    dir=$out/$p-$fetch
    rm -rf "$dir"
    mkdir -p "$dir"
    setup "$rate" "$delay" "$burst"
    # Every host reaches the others only over its shaped link (a ping shows the latency).
    ip netns exec "$tag-c" ping -c 3 -q "$(addr n0)" > "$dir/ping.log" 2>&1
    if startCluster "$fetch" "$dir"; then
      cp "$scene" "$dir/scene.json"
      if client "$dir" -o "$dir/frames" --discard; then
        # CPU seconds over the orbit (and start-up) of the master and of the workers together.
        python3 - "$dir/cpu.txt" "${pids[@]}" << 'PY'
import os, sys
out, pids = sys.argv[1], sys.argv[2:]
tick = os.sysconf("SC_CLK_TCK")
def cpu(pid):
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / tick
def name(pid):
    return open(f"/proc/{pid}/cmdline").read().split("\0")[0].rsplit("/", 1)[-1]
tot = {}
for p in pids:
    try:
        n = {"brickray-master": "master", "brickray-worker": "workers", "brickray-dataserver": "dataservers"}[name(p)]
        tot[n] = tot.get(n, 0.0) + cpu(p)
    except (OSError, KeyError):
        pass
open(out, "w").write("".join(f"{k} {v:.3f}\n" for k, v in tot.items()))
PY
        summarize "$p" "$fetch" "$dir" | sed "s/^\([^\t]*\)\t/\1\t$([[ $netem -eq 1 ]] && echo yes || echo no)\t/" |
          tee -a "$out/netns.tsv"
      else
        echo "netns_cluster: the client failed under $p/$fetch: $(tail -2 "$dir/client.log")" >&2
      fi
    fi
    stopAll
    teardown
  done
done

if [[ $linkcut -eq 1 ]]; then
  read -r rate delay burst <<< "$(profile gbe)"
  dir=$out/linkcut
  rm -rf "$dir"
  mkdir -p "$dir"
  setup "$rate" "$delay" "$burst"
  startCluster peer "$dir" || exit 1
  client "$dir" -o "$dir/frames" &
  cpid=$!
  # Cut node 1's link for 2 s once a third of the orbit has arrived.
  for _ in $(seq 600); do
    [[ $(grep -c "orbit frame" "$dir/client.log" 2> /dev/null) -ge $((frames / 3)) ]] && break
    sleep 0.05
  done
  cut=$(grep -c "orbit frame" "$dir/client.log")
  ip -n "$tag-n1" link set eth0 down
  sleep 2
  ip -n "$tag-n1" link set eth0 up
  wait "$cpid"
  rc=$?
  echo "netns_cluster: link of node 1 cut for 2 s after frame $cut; client exit $rc"
  "$bin/brickray" render "$scene" --orbit "$frames" -o "$dir/ref.png" > "$dir/render.log" 2>&1
  same=0
  for i in $(seq 0 $((frames - 1))); do
    n=$(printf %03d "$i")
    cmp -s "$dir/frames/orbit_$n.png" "$dir/ref_$n.png" && same=$((same + 1))
  done
  echo "netns_cluster: link cut: $same of $frames frames equal the single-process render"
  grep "orbit frame" "$dir/client.log" | sort -t: -k2 -n -r | head -3 | sed 's/^/  slowest: /'
  grep -h "disconnected\|went away\|unreachable" "$dir"/*.log | head -5 | sed 's/^/  log: /'
  stopAll
  teardown
  [[ $rc -eq 0 && $same -eq $frames ]] || exit 1
fi
echo "netns_cluster: results in $out/netns.tsv"
column -t "$out/netns.tsv"
