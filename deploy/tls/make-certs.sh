#!/usr/bin/env bash
# A private CA and a router certificate for deploy/router-tls.json5 (lab use).
# Usage: deploy/tls/make-certs.sh ROUTER_HOSTNAME
set -euo pipefail
cd "$(dirname "$0")"
host=${1:-localhost}
openssl req -x509 -newkey rsa:2048 -nodes -days 3650 -subj "/CN=mimics-ca" \
  -keyout ca-key.pem -out ca.pem
openssl req -newkey rsa:2048 -nodes -subj "/CN=$host" -keyout router-key.pem -out router.csr
printf "subjectAltName=DNS:%s,DNS:localhost,IP:127.0.0.1\n" "$host" > router.ext
openssl x509 -req -in router.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 825 \
  -extfile router.ext -out router.pem
rm -f router.csr router.ext
[ -f users.txt ] || { echo "station:$(openssl rand -hex 12)" > users.txt; chmod 600 users.txt; }
echo "wrote ca.pem, router.pem, router-key.pem; users in users.txt"
