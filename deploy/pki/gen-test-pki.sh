#!/usr/bin/env bash
# Generates a TEST PKI for fleetdiag with openssl: a CA, the router's server
# certificate, and client certificates whose common name is the Zenoh
# identity the router's access control matches (cert_common_names):
#   fleetdiag (the service), consumer, scorer, operator, and one per vehicle.
#
#   deploy/pki/gen-test-pki.sh OUT_DIR [VEHICLE ...]     (default vehicles: auv-1 auv-2)
#
# Output, all PEM: ca.pem ca-key.pem router.pem router-key.pem and
# <name>.pem <name>-key.pem per client. Keys are ECDSA P-256 in PKCS#8.
# For production use your own CA and keep ca-key.pem offline.
set -euo pipefail
out=${1:?usage: gen-test-pki.sh OUT_DIR [VEHICLE ...]}
shift || true
vehicles=("$@")
[ ${#vehicles[@]} -gt 0 ] || vehicles=(auv-1 auv-2)
days=${PKI_DAYS:-30}
router_names=${ROUTER_SANS:-DNS:localhost,DNS:router.example,IP:127.0.0.1}
mkdir -p "$out"
cd "$out"

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

key ca-key.pem
openssl req -x509 -new -key ca-key.pem -sha256 -days "$days" -subj "/CN=fleetdiag test CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -out ca.pem

sign() { # name extfile-lines...
  local name=$1 ext=$2
  key "$name-key.pem"
  openssl req -new -key "$name-key.pem" -subj "/CN=$name" -out "$name.csr"
  printf '%b' "$ext" > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -sha256 \
    -days "$days" -extfile "$name.ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
}

sign router "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth\nsubjectAltName=$router_names\n"
for client in fleetdiag consumer scorer operator "${vehicles[@]}"; do
  sign "$client" "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=clientAuth\nsubjectAltName=DNS:$client\n"
done
rm -f ca.srl
chmod 600 ./*-key.pem
echo "test PKI in $out: CA, router, fleetdiag, consumer, scorer, operator, ${vehicles[*]}"
