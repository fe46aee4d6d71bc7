#!/usr/bin/env bash
# Two builds of the service compared on one load: both servers run, but wrk drives one at a
# time, the order reversed every round (whichever runs first after a pause runs slower, so a
# fixed order flatters the second). Prints every round and the medians of requests/s and of
# CPU per request, the server's and wrk's (CPU time over requests answered), which moves less
# with the shared machine's state than throughput does.
#
#   cargo build --release && cp target/release/tactician /tmp/tactician-a
#   … change, rebuild, cp target/release/tactician /tmp/tactician-b …
#   benches/load/ab.sh /tmp/tactician-a /tmp/tactician-b
#
# Settings: ROUNDS (6), DURATION seconds per run (5), CONNECTIONS (64), USERS (100000),
# MODE (decisions; any mode of requests.lua). Servers run on copies of the fixture.
set -euo pipefail
source "$(dirname "$0")/common.sh"
[ $# -eq 2 ] || { echo "usage: $0 BINARY_A BINARY_B" >&2; exit 2; }
ROUNDS=${ROUNDS:-6}
DURATION=${DURATION:-5}
CONNECTIONS=${CONNECTIONS:-64}
export USERS=${USERS:-100000}
export MODE=${MODE:-decisions}
export TOKEN="ab-admin-$(head -c 12 /dev/urandom | od -An -tx1 | tr -d ' \n')"
fixture="$load_root/target/bench/users-$USERS.db"
[ -f "$fixture" ] || { echo "no fixture: run benches/load/perf.sh decisions once to write it" >&2; exit 2; }
ensure_wrk

binaries=("$1" "$2")
declare -a addresses server_pids
for i in 0 1; do
    bin=${binaries[$i]}   # what start_server runs
    copy_database "$fixture" "$work/s$i.db"
    "$bin" migrate --database-url "sqlite://$work/s$i.db" > /dev/null
    TACTICIAN_ADMIN_TOKEN=$TOKEN start_server "s$i"
    until curl -sf "http://$address/readyz" | grep -q '"models_loaded":true'; do sleep 0.1; done
    addresses[$i]=$address; server_pids[$i]=$server_pid
done

cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }

# run I — prints "<answers/s> <server µs/request> <wrk µs/request>" for server I.
run() {
    local before after out wrk_cpu
    before=$(cpu_ticks "${server_pids[$1]}")
    out=$( { TIMEFORMAT='WRKCPU %U %S'; time wrk -t2 -c"$CONNECTIONS" -d"${DURATION}s" \
        -s "$load_root/benches/load/requests.lua" "http://${addresses[$1]}"; } 2>&1 )
    after=$(cpu_ticks "${server_pids[$1]}")
    awk -v ticks=$((after - before)) -v hz="$(getconf CLK_TCK)" '
        /^RESULT/ { for (i = 2; i <= NF; i++) { split($i, kv, "="); r[kv[1]] = kv[2] } }
        /^WRKCPU/ { wrk = $2 + $3 }
        END {
            if (r["shed"] + r["other"] + r["errors"] > 0) print "WARNING: answers other than 200/201" > "/dev/stderr"
            printf "%.0f %.2f %.2f\n", r["ok"] / (r["duration_us"] / 1e6), ticks / hz * 1e6 / r["ok"], wrk * 1e6 / r["ok"] }' <<< "$out"
}

run 0 > /dev/null; run 1 > /dev/null   # warm-up
declare -a rps cpu wrkcpu
for round in $(seq "$ROUNDS"); do
    order="0 1"; [ $((round % 2)) -eq 0 ] && order="1 0"
    line="round $round:"
    for i in $order; do
        read -r r s w < <(run "$i")
        rps[$i]+=" $r"; cpu[$i]+=" $s"; wrkcpu[$i]+=" $w"
        line+=" | $([ "$i" = 0 ] && echo A || echo B) $r req/s, server $s µs, wrk $w µs"
    done
    echo "$line"
done
for i in 0 1; do
    printf '%s (%s): %s req/s, server %s µs/request, wrk %s µs/request (medians)\n' \
        "$([ "$i" = 0 ] && echo A || echo B)" "${binaries[$i]}" \
        "$(tr ' ' '\n' <<< "${rps[$i]}" | median)" "$(tr ' ' '\n' <<< "${cpu[$i]}" | median)" \
        "$(tr ' ' '\n' <<< "${wrkcpu[$i]}" | median)"
done
