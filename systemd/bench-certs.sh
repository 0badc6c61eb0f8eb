#!/usr/bin/env bash
# Certificates for the bench link (configs/zenoh-bench.json5), made with the openssl CLI.
#
#   bench-certs.sh ca DIR                      the bench CA: DIR/ca.pem, DIR/ca.key
#   bench-certs.sh robot DIR ADDRESS...        DIR/robot.pem + robot.key, for the robot's
#                                              tls listener; ADDRESS: IP addresses or names
#                                              the operators connect to
#   bench-certs.sh operator DIR [CN [NAME]]    DIR/NAME.pem + NAME.key (NAME defaults to
#                                              operator), a client certificate with common
#                                              name CN (default ductd-operator: the one
#                                              zenoh-bench.json5's "operator" subject lists)
#
# The robot and operator certificates are signed by DIR/ca.key. Keep ca.key off the robot;
# copy ca.pem + robot.pem + robot.key to the robot, ca.pem + NAME.pem + NAME.key to the
# operator's machine. DAYS (default 365) sets the validity.
set -euo pipefail

usage() { sed -n '3,12p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
(($# >= 2)) || usage
what=$1 dir=$2
shift 2
days=${DAYS:-365}
mkdir -p "$dir"
umask 077

new_key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

sign() {  # sign NAME CN EXTENSIONS: DIR/NAME.key (new) and DIR/NAME.pem, signed by the CA
    local name=$1 cn=$2 extensions=$3
    [[ -f $dir/ca.pem && -f $dir/ca.key ]] || { echo "no CA in $dir: run '$0 ca $dir' first" >&2; exit 1; }
    new_key "$dir/$name.key"
    openssl req -new -key "$dir/$name.key" -subj "/CN=$cn" -out "$dir/$name.csr"
    openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" \
        -set_serial "0x$(openssl rand -hex 16)" -days "$days" -sha256 \
        -extfile <(printf '%b' "$extensions") -out "$dir/$name.pem" 2>/dev/null
    rm -f "$dir/$name.csr"
    chmod 644 "$dir/$name.pem"
    echo "$dir/$name.pem: CN=$cn, signed by $dir/ca.pem"
}

case $what in
ca)
    new_key "$dir/ca.key"
    openssl req -new -x509 -key "$dir/ca.key" -subj "/CN=ductd bench CA" -days "$days" \
        -sha256 -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" -out "$dir/ca.pem"
    chmod 644 "$dir/ca.pem"
    echo "$dir/ca.pem: the bench CA (keep $dir/ca.key off the robot)"
    ;;
robot)
    (($# >= 1)) || usage
    names=()
    for address in "$@"; do
        if [[ $address =~ ^[0-9.]+$ || $address == *:* ]]; then
            names+=("IP:$address")
        else
            names+=("DNS:$address")
        fi
    done
    san=$(IFS=,; echo "${names[*]}")
    sign robot "ductd robot" "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth\nsubjectAltName=$san\n"
    ;;
operator)
    cn=${1:-ductd-operator} name=${2:-operator}
    sign "$name" "$cn" "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=clientAuth\n"
    ;;
*)
    usage
    ;;
esac
