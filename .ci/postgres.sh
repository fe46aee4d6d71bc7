#!/usr/bin/env bash
# Makes the local PostgreSQL 15 reachable for the tests and prints its URL: installs the
# Debian package when it is missing, starts the cluster when it is down, turns TLS on when it
# is off, and fails (the PostgreSQL tests must run in CI, not be skipped) when the server
# still does not answer.
set -euo pipefail
url=${TACTICIAN_TEST_POSTGRES_URL:-postgres://postgres@127.0.0.1:5432/postgres}
answers() { pg_isready -q -h 127.0.0.1 -p 5432 2> /dev/null; }
if ! command -v pg_ctlcluster > /dev/null || ! command -v pg_isready > /dev/null; then
    echo "installing postgresql-15" >&2
    apt-get update -qq > /dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql-15 > /dev/null
fi
if ! answers; then
    echo "starting PostgreSQL 15" >&2
    pg_ctlcluster 15 main start || true
    for _ in $(seq 50); do answers && break; sleep 0.2; done
fi
if ! answers; then
    echo "PostgreSQL at 127.0.0.1:5432 does not answer; the PostgreSQL tests cannot run" >&2
    exit 1
fi
# Trust authentication is how the development and CI machines are set up; a password
# prompt here would hang CI, so fail instead.
if ! PGCONNECT_TIMEOUT=5 psql -X -q -w "$url" -c 'SELECT 1' > /dev/null; then
    echo "cannot connect to $url" >&2
    exit 1
fi
# The TLS test needs the server's TLS on, as Debian's package sets it up (the ssl-cert
# package's self-signed certificate for localhost); a cluster with it off gets that one.
if [ "$(psql -X -A -t -w "$url" -c 'SHOW ssl')" != on ]; then
    echo "turning on TLS in PostgreSQL with the ssl-cert package's certificate" >&2
    if [ ! -f /etc/ssl/certs/ssl-cert-snakeoil.pem ]; then
        command -v make-ssl-cert > /dev/null || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq ssl-cert > /dev/null
        make-ssl-cert generate-default-snakeoil
    fi
    psql -X -q -w "$url" \
        -c "ALTER SYSTEM SET ssl_cert_file = '/etc/ssl/certs/ssl-cert-snakeoil.pem'" \
        -c "ALTER SYSTEM SET ssl_key_file = '/etc/ssl/private/ssl-cert-snakeoil.key'" \
        -c "ALTER SYSTEM SET ssl = on" -c "SELECT pg_reload_conf()" > /dev/null
    sleep 0.5
    [ "$(psql -X -A -t -w "$url" -c 'SHOW ssl')" = on ] || { echo "PostgreSQL's TLS stays off" >&2; exit 1; }
fi
echo "$url"
