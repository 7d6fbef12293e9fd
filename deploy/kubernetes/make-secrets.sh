#!/usr/bin/env bash
# Writes deploy/kubernetes/secrets.local.yaml (git-ignored) with a fresh client token, cluster secret, and a TLS CA
# and certificate for the master's and the nodes' Service DNS names (openssl), for NODES nodes
# in NAMESPACE. Keep the file private; the client needs the token and ca.pem (printed paths).
#   deploy/kubernetes/make-secrets.sh [NODES] [NAMESPACE]
set -euo pipefail
nodes=${1:-2} ns=${2:-brickray}
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
source "$here/../secrets.sh"
out=$here/secrets.local.yaml
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
umask 077
token=$(brickray_random_hex)
secret=$(brickray_random_hex)
san="DNS:brickray-master,DNS:brickray-master.$ns.svc,DNS:brickray-master.$ns.svc.cluster.local,DNS:localhost,IP:127.0.0.1"
for i in $(seq 0 $((nodes - 1))); do san+=",DNS:brickray-node-$i.brickray-nodes.$ns.svc.cluster.local"; done
brickray_make_tls "$work" 365 "brickray $ns" "$san" /dev/null
indent() { sed 's/^/    /'; }
{
  echo "# Made by make-secrets.sh for $nodes node(s) in namespace $ns. Private: do not commit."
  echo "apiVersion: v1"; echo "kind: Secret"; echo "metadata:"; echo "  name: brickray-auth"; echo "  namespace: $ns"; echo "type: Opaque"
  echo "stringData:"; echo "  token: \"$token\""; echo "  secret: \"$secret\""
  echo "---"
  echo "apiVersion: v1"; echo "kind: Secret"; echo "metadata:"; echo "  name: brickray-tls"; echo "  namespace: $ns"; echo "type: Opaque"
  echo "stringData:"
  for f in ca.pem cert.pem key.pem; do echo "  $f: |"; indent < "$work/$f"; done
} > "$out"
mkdir -p "$here/client"
echo "$token" > "$here/client/token"
cp "$work/ca.pem" "$here/client/ca.pem"
echo "wrote $out; the client's token and CA: $here/client/token, $here/client/ca.pem"
