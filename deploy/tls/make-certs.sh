#!/usr/bin/env bash
# Makes a certificate authority and one certificate per pipeline node for mutual TLS, with the
# openssl CLI. Private keys are written here and nowhere else: never commit them (this folder's
# .gitignore keeps certs/ out of git).
#
#   deploy/tls/make-certs.sh [OUT_DIR] [NAME ...]
#
# OUT_DIR defaults to deploy/tls/certs. NAMEs default to the pipeline's nodes and the router:
#   router sim-bridge corrupt-node crt-node vla-node
# Each NAME gets NAME.pem (certificate, CN=NAME) and NAME-key.pem (PKCS#8 EC P-256 key), signed by
# OUT_DIR/ca.pem; the CA is created on the first run and reused afterwards, so more nodes (or a
# read-only monitor, CN=crt-monitor) can be added later. The CN is what the router's access
# control matches (deploy/zenoh/tls-router.json5); the subjectAltNames are localhost and
# 127.0.0.1, plus whatever CRT_TLS_SAN adds (e.g. CRT_TLS_SAN="DNS:robot1.lan,IP:10.0.0.5")
# for the router's certificate on a real network.
set -euo pipefail
OUT=${1:-"$(dirname "$0")/certs"}
shift || true
NAMES=("$@")
((${#NAMES[@]})) || NAMES=(router sim-bridge corrupt-node crt-node vla-node)
DAYS=${CRT_TLS_DAYS:-365}
SAN="DNS:localhost,IP:127.0.0.1${CRT_TLS_SAN:+,$CRT_TLS_SAN}"

command -v openssl >/dev/null || { echo "make-certs: needs the openssl CLI (apt-get install openssl)" >&2; exit 1; }
mkdir -p "$OUT"
umask 077

if [[ ! -f "$OUT/ca.pem" ]]; then
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$OUT/ca-key.pem" 2>/dev/null
  openssl req -x509 -new -key "$OUT/ca-key.pem" -sha256 -days "$DAYS" -subj "/CN=crt-pipeline-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$OUT/ca.pem"
fi

for name in "${NAMES[@]}"; do
  [[ $name =~ ^[A-Za-z0-9._-]+$ ]] || { echo "make-certs: bad name $name" >&2; exit 1; }
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$OUT/$name-key.pem" 2>/dev/null
  openssl req -new -key "$OUT/$name-key.pem" -subj "/CN=$name" -out "$OUT/$name.csr"
  # Every node both listens and connects (peers, routers, clients), so both usages.
  openssl x509 -req -in "$OUT/$name.csr" -CA "$OUT/ca.pem" -CAkey "$OUT/ca-key.pem" -CAcreateserial \
    -sha256 -days "$DAYS" -out "$OUT/$name.pem" -extfile <(printf '%s\n' \
      "basicConstraints=critical,CA:FALSE" \
      "keyUsage=critical,digitalSignature,keyEncipherment" \
      "extendedKeyUsage=serverAuth,clientAuth" \
      "subjectAltName=$SAN") 2>/dev/null
  rm -f "$OUT/$name.csr"
done
chmod 644 "$OUT"/*.pem
chmod 600 "$OUT"/*-key.pem
echo "make-certs: CA $OUT/ca.pem; certificates for ${NAMES[*]} in $OUT"
