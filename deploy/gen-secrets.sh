#!/usr/bin/env bash
# Makes the secrets the deployments in deploy/ expect, into DIR (default deploy/secrets):
#   token             a random bearer token (--auth-token-file)
#   ca.crt, ca.key    a private CA (ca.key is only needed to sign more certificates;
#                     no deployment mounts it)
#   tls.crt, tls.key  one certificate for the coordinator and the workers, signed by the CA,
#                     usable as server and as client certificate (mTLS), valid for the names
#                     the deployments use:
#                       rpgpe-coordinator  workers and the CLI pass --tls-server-name rpgpe-coordinator
#                       rpgpe-worker       (kept for certificates shared with older set-ups;
#                                          workers dial out, nothing checks it)
#                       rpgpe-coordinator.rpgpe.svc.cluster.local and shorter forms, coordinator,
#                       localhost, 127.0.0.1 (port-forward, docker compose exec)
#                     plus every extra DNS name or IP address given after DIR.
#   deploy/gen-secrets.sh [DIR [NAME_OR_IP...]]
# Files that exist are kept; delete them to make new ones. Needs openssl.
set -euo pipefail
cd "$(dirname "$0")/.."
dir=${1:-deploy/secrets}
shift || true
command -v openssl >/dev/null || { echo "gen-secrets: openssl is needed" >&2; exit 1; }
mkdir -p "$dir"
chmod 0700 "$dir"
cd "$dir"

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:prime256v1 -out "$1" 2>/dev/null; }

if [ ! -s token ]; then
  (umask 077 && openssl rand -hex 32 > token)
  echo "gen-secrets: wrote $dir/token"
fi

if [ ! -s ca.crt ] || [ ! -s ca.key ]; then
  (umask 077 && key ca.key)
  openssl req -x509 -new -key ca.key -out ca.crt -days 3650 -subj "/CN=rpgpe CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"
  rm -f tls.crt  # a new CA needs a new certificate
  echo "gen-secrets: wrote $dir/ca.crt and $dir/ca.key"
fi

if [ ! -s tls.crt ] || [ ! -s tls.key ]; then
  san="DNS:rpgpe-coordinator,DNS:rpgpe-coordinator.rpgpe,DNS:rpgpe-coordinator.rpgpe.svc"
  san+=",DNS:rpgpe-coordinator.rpgpe.svc.cluster.local,DNS:coordinator,DNS:rpgpe-worker"
  san+=",DNS:localhost,IP:127.0.0.1,IP:::1"
  for name in "$@"; do
    if [[ $name =~ ^[0-9.]+$ || $name == *:* ]]; then san+=",IP:$name"; else san+=",DNS:$name"; fi
  done
  (umask 077 && key tls.key)
  openssl req -new -key tls.key -out tls.csr -subj "/CN=rpgpe"
  printf '%s\n' "subjectAltName=$san" "extendedKeyUsage=serverAuth,clientAuth" \
    "keyUsage=critical,digitalSignature" "basicConstraints=critical,CA:FALSE" > tls.ext
  openssl x509 -req -in tls.csr -CA ca.crt -CAkey ca.key -set_serial "0x$(openssl rand -hex 16)" \
    -days 825 -extfile tls.ext -out tls.crt 2>/dev/null
  rm -f tls.csr tls.ext
  echo "gen-secrets: wrote $dir/tls.crt and $dir/tls.key for $san"
fi

# docker compose bind-mounts these files as they are, and the containers run as uid 10001:
# make the mounted ones readable (the directory itself stays 0700, so other local users
# cannot reach them). ca.key stays 0600.
chmod 0644 token ca.crt tls.crt tls.key
chmod 0600 ca.key
