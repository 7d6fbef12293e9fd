# Sourced by the launchers' scripts (deploy/slurm/brickray.sbatch,
# deploy/kubernetes/make-secrets.sh, scripts/netns_cluster.sh): the tokens and TLS certificates
# they make, made one way. Needs openssl.

# 32 random bytes as 64 hex digits (a client token or a cluster secret).
brickray_random_hex() { head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n'; }

# brickray_make_tls DIR DAYS NAME SAN LOG: a CA (DIR/ca.pem, DIR/ca.key) and a certificate it
# signs (DIR/cert.pem, DIR/key.pem; EC P-256) for subjectAltName SAN ("DNS:a,IP:1.2.3.4"),
# valid DAYS days, named "NAME CA" and "NAME"; openssl's messages go to LOG. Leaves
# DIR/cert.csr, DIR/ca.srl and DIR/san.ext for the caller to remove. Fails when openssl does.
brickray_make_tls() {
  local dir=$1 days=$2 name=$3 san=$4 log=$5
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$dir/ca.key" \
    -out "$dir/ca.pem" -days "$days" -subj "/CN=$name CA" 2> "$log" &&
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$dir/key.pem" \
      -out "$dir/cert.csr" -subj "/CN=$name" 2>> "$log" &&
    printf 'subjectAltName=%s\n' "$san" > "$dir/san.ext" &&
    openssl x509 -req -in "$dir/cert.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
      -out "$dir/cert.pem" -days "$days" -extfile "$dir/san.ext" 2>> "$log"
}
