#!/usr/bin/env bash
# Makes test certificates for the robot's TLS links: a CA, and a certificate and key for each
# identity (its common name is the identity the router's access control knows it by).
#
#   deploy/tls/make-certs.sh DIR [NAME...]
#
# Default names: router plant sensing leg_control planner logger. Each certificate is valid for
# localhost and 127.0.0.1, plus the addresses in HWLV_TLS_SAN (e.g.
# HWLV_TLS_SAN="IP:10.0.0.1,DNS:robot-a"), for TLS server and client use. An existing CA in DIR
# is kept (so more names can be added later). Test certificates: keep real keys off the repo.
set -euo pipefail
dir=${1:?usage: make-certs.sh DIR [NAME...]}
shift
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(router plant sensing leg_control planner logger)
command -v openssl >/dev/null || { echo "make-certs.sh: needs openssl" >&2; exit 1; }
mkdir -p "$dir"
cd "$dir"
if [ ! -f ca.pem ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
    -keyout ca-key.pem -out ca.pem -subj "/CN=hwlv test CA" 2>/dev/null
fi
san="DNS:localhost,IP:127.0.0.1${HWLV_TLS_SAN:+,$HWLV_TLS_SAN}"
for n in "${names[@]}"; do
  case "$n" in
    *[!A-Za-z0-9_-]*|"") echo "make-certs.sh: bad name '$n' (only A-Za-z0-9_-)" >&2; exit 2 ;;
  esac
  ext=$(mktemp)
  printf 'basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s,DNS:%s\n' \
    "$san" "$n" > "$ext"
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
    -keyout "$n-key.pem" -out "$n.csr" -subj "/CN=$n" 2>/dev/null
  openssl x509 -req -in "$n.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 825 \
    -extfile "$ext" -out "$n.pem" 2>/dev/null
  rm -f "$n.csr" "$ext"
  chmod 600 "$n-key.pem"
done
chmod 600 ca-key.pem
echo "certificates for ${names[*]} in $dir (CA: $dir/ca.pem)"
