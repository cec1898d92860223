#!/bin/sh
# Make a demo CA and the router/client certificates for zfleet's mutual-TLS Zenoh links.
#
#   docker/make-certs.sh [OUT_DIR] [EXTRA_SAN ...]
#
# OUT_DIR defaults to ./certs next to this script (what `zfleet compose --tls` mounts on
# /etc/zfleet/certs). The router certificate is valid for DNS:router (its compose service
# name), DNS:localhost and IP:127.0.0.1; give every other name or address the clients dial as
# EXTRA_SAN, e.g. `DNS:fleet-a.example.org IP:192.168.1.20`, when the fleet spans machines.
# Files: ca.pem ca-key.pem router.pem router-key.pem client.pem client-key.pem.
# Keys are left readable (0644) so the image's non-root user can read a bind mount: this is
# a demo CA. Keep ca-key.pem off the fleet machines; re-run to rotate everything.
set -eu

here=$(cd "$(dirname "$0")" && pwd)
out=${1:-"$here/certs"}
[ "$#" -gt 0 ] && shift
days=${DAYS:-365}
command -v openssl >/dev/null 2>&1 || { echo "make-certs.sh: openssl not found" >&2; exit 2; }

sans="DNS:router,DNS:localhost,IP:127.0.0.1"
for san in "$@"; do
    case "$san" in
        DNS:*|IP:*) sans="$sans,$san" ;;
        *) echo "make-certs.sh: SAN '$san' must start with DNS: or IP:" >&2; exit 2 ;;
    esac
done

mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# CA
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 -days "$days" \
    -subj "/CN=zfleet demo CA" -keyout "$out/ca-key.pem" -out "$out/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null

# issue NAME CN EXT_USAGE SAN
issue() {
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 -subj "/CN=$2" \
        -keyout "$out/$1-key.pem" -out "$tmp/$1.csr" 2>/dev/null
    printf '%s\n' "basicConstraints=critical,CA:FALSE" \
        "keyUsage=critical,digitalSignature" \
        "extendedKeyUsage=$3" "subjectAltName=$4" > "$tmp/$1.ext"
    openssl x509 -req -sha256 -days "$days" -in "$tmp/$1.csr" -CA "$out/ca.pem" \
        -CAkey "$out/ca-key.pem" -CAcreateserial -CAserial "$tmp/ca.srl" \
        -extfile "$tmp/$1.ext" -out "$out/$1.pem" 2>/dev/null
}
issue router router "serverAuth,clientAuth" "$sans"
issue client zfleet-client "clientAuth" "DNS:zfleet-client"

chmod 0644 "$out"/*.pem
chmod 0600 "$out/ca-key.pem"
openssl verify -CAfile "$out/ca.pem" "$out/router.pem" "$out/client.pem" >/dev/null
echo "make-certs.sh: wrote CA, router ($sans) and client certificates to $out"
