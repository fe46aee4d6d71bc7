#!/usr/bin/env bash
# Fuzzes the running server from its committed OpenAPI document with a pinned schemathesis.
# Three runs: the conformance checks on every operation, then every check (`--checks all`)
# with what remains excluded named below, each with its reason. Token and erasure
# operations are left out (tested on their own); rate limits are off and the concurrency
# limit is raised for the run. Usage: .ci/schemathesis.sh [MAX_EXAMPLES]
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
examples=${1:-100}
# The binary to fuzz: TACTICIAN_BIN (CI's is the tests' build), else the release build.
bin=${TACTICIAN_BIN:-$root/target/release/tactician}
# Outside the checkout, so that a fresh clone on the same machine reuses it (one venv per
# pinned version); a machine without it makes it once.
venv="${XDG_CACHE_HOME:-$HOME/.cache}/tactician/schemathesis-4.32.5"
# A venv whose scripts no longer run (its target dir copied or moved, the system Python
# replaced) is made again: its scripts name the interpreter by absolute path.
if ! "$venv/bin/schemathesis" --version > /dev/null 2>&1; then
    rm -rf "$venv"
    mkdir -p "$(dirname "$venv")"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check schemathesis==4.32.5
fi

work=$(mktemp -d)
token="st-admin-$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')"
TACTICIAN_ADMIN_TOKEN="$token" "$bin" serve \
    --listen 127.0.0.1:0 --database-url "sqlite://$work/st.db" --log-format json \
    --max-concurrent-requests 4096 --rate-limit-per-second 0 2> "$work/server.log" &
server=$!
trap 'kill $server 2>/dev/null; wait $server 2>/dev/null; rm -rf "$work"' EXIT
for _ in $(seq 100); do
    address=$(grep -o '"address":"[^"]*"' "$work/server.log" | head -n 1 | cut -d'"' -f4 || true)
    [ -n "$address" ] && break
    sleep 0.1
done
[ -n "$address" ] || { cat "$work/server.log"; echo "server did not start" >&2; exit 1; }

st() {
    "$venv/bin/schemathesis" run "$root/openapi/openapi.json" \
        --url "http://$address" \
        --header "Authorization: Bearer $token" \
        --exclude-method DELETE \
        --max-examples "$examples" \
        --seed 20261213 \
        --workers 1 \
        --no-color \
        "$@"
}

# The checks the API has always passed, on every operation but the token routes.
st --checks not_a_server_error,status_code_conformance,content_type_conformance,response_headers_conformance,response_schema_conformance,negative_data_rejection \
    --exclude-path-regex '^/v1/tokens' \
    --report junit --report-junit-path "$root/target/schemathesis-junit.xml"

# Every check, on the same operations but two.
st --checks all --exclude-path-regex '^/v1/tokens|/feedback$|^/v1/evaluation$'

# Those two, with every check but positive_data_acceptance ("a schema-valid request is
# accepted"), which they cannot pass: a decision_id is accepted only with a valid MAC, which
# no schema can describe, and a user listed twice in ?users= is refused, which a pattern for
# a list cannot say.
st --checks all --exclude-checks positive_data_acceptance \
    --include-path-regex '/feedback$|^/v1/evaluation$'
