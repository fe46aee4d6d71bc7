#!/usr/bin/env bash
# The PostgreSQL figures (docs/scaling.md), each against a baseline measured in the same run,
# ROUNDS times (default 3), printing medians and ratios. Needs a PostgreSQL server:
# PG_URL (default postgres://postgres@127.0.0.1:5432/postgres); every database it makes is
# dropped on exit (its servers stopped first).
#
#   benches/load/postgres.sh feedback   # the service on PostgreSQL vs one row per transaction, and vs the service on SQLite
#   benches/load/postgres.sh decisions  # decisions per API replica on PostgreSQL vs the bare-axum ceiling
#   benches/load/postgres.sh retrain    # retrains/s of 1 000 users × 180 events with 1 worker and with 2
#   benches/load/postgres.sh all
#
# Settings: ROUNDS (3), DURATION seconds per run (10), CONNECTIONS (64).
set -euo pipefail
source "$(dirname "$0")/common.sh"
ROUNDS=${ROUNDS:-3}
DURATION=${DURATION:-10}
CONNECTIONS=${CONNECTIONS:-64}
export USERS=${USERS:-100000}
export TOKEN="perf-admin-$(head -c 12 /dev/urandom | od -An -tx1 | tr -d ' \n')"
PG_URL=${PG_URL:-postgres://postgres@127.0.0.1:5432/postgres}
lua="$load_root/benches/load"
# Every database this run made ends in its pid; pg_database is called in command
# substitutions (subshells), so they are found by name, not kept in a list.
drop_databases() {
    cleanup
    psql -X -At "$PG_URL" -c "SELECT datname FROM pg_database WHERE datname LIKE 'tactician\_perf\_%\_$$'" 2> /dev/null |
        while read -r d; do psql -X -q "$PG_URL" -c "DROP DATABASE IF EXISTS $d WITH (FORCE)" > /dev/null 2>&1 || true; done
}
trap drop_databases EXIT

# pg_database NAME [TEMPLATE] — a fresh database (a copy of TEMPLATE when given); prints its URL.
pg_database() {
    local name="tactician_perf_$1_$$"
    psql -X -q "$PG_URL" -c "DROP DATABASE IF EXISTS $name WITH (FORCE)" > /dev/null
    psql -X -q "$PG_URL" -c "CREATE DATABASE $name${2:+ TEMPLATE tactician_perf_$2_$$}" > /dev/null
    echo "${PG_URL%/*}/$name"
}

bench_feedback() {
    local base="" pg="" lite="" cpu=""
    for round in $(seq "$ROUNDS"); do
        base+=" $("$load_root/target/release/examples/durable_baseline" "$(pg_database "baseline$round")" "$DURATION" | awk '{print $2}')"
        DATABASE_URL=$(pg_database "feedback$round") TACTICIAN_ADMIN_TOKEN=$TOKEN start_server "pg-$round"
        local busy_before; busy_before=$(busy_jiffies)
        read -r r _ < <(MODE=feedback wrk_run "http://$address" "$lua/requests.lua"); pg+=" $r"
        cpu+=" $(awk -v j="$(( $(busy_jiffies) - busy_before ))" -v hz="$(getconf CLK_TCK)" -v r="$r" -v d="$DURATION" 'BEGIN { printf "%.0f", j / hz * 1e6 / (r * d) }')"
        kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
        TACTICIAN_ADMIN_TOKEN=$TOKEN start_server "sqlite-$round"
        read -r r _ < <(MODE=feedback wrk_run "http://$address" "$lua/requests.lua"); lite+=" $r"
        kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
    done
    echo "feedback   rounds: one row a transaction$base | service on PostgreSQL$pg | service on SQLite$lite | machine CPU µs an event on PostgreSQL$cpu"
    awk -v b="$(tr ' ' '\n' <<< "$base" | median)" -v p="$(tr ' ' '\n' <<< "$pg" | median)" -v s="$(tr ' ' '\n' <<< "$lite" | median)" -v u="$(tr ' ' '\n' <<< "$cpu" | median)" 'BEGIN {
        printf "feedback   PostgreSQL: one row a transaction %.0f rows/s | service %.0f events/s, %.2fx that | service on SQLite %.0f events/s (PostgreSQL %.2fx it) | %.0f µs of machine CPU an event\n", b, p, p / b, s, p / s, u }'
}

bench_decisions() {
    start_ceiling
    DATABASE_URL=$(pg_database decisions) TACTICIAN_ADMIN_TOKEN=$TOKEN start_server decisions --role api
    until curl -sf "http://$address/readyz" | grep -q '"models_loaded":true'; do sleep 0.05; done
    local subject="" cl=""
    for _ in $(seq "$ROUNDS"); do
        read -r r _ < <(MODE=decisions wrk_run "http://$ceiling" "$lua/requests.lua"); cl+=" $r"
        read -r r _ < <(MODE=decisions wrk_run "http://$address" "$lua/requests.lua"); subject+=" $r"
    done
    echo "decisions  rounds: ceiling$cl | API replica on PostgreSQL$subject"
    awk -v c="$(tr ' ' '\n' <<< "$cl" | median)" -v s="$(tr ' ' '\n' <<< "$subject" | median)" 'BEGIN {
        printf "decisions  API replica on PostgreSQL %.0f/s vs the ceiling %.0f/s: %.2fx (served from memory; users without a model)\n", s, c, s / c }'
    kill "$server_pid" "$ceiling_pid"; wait "$server_pid" "$ceiling_pid" 2>/dev/null || true
}

# time_workers NAME USERS N URL — sets $elapsed to the seconds N worker-only processes (one
# training thread each) on URL take until USERS retrains are logged between them.
time_workers() {
    local name=$1 users=$2 n=$3 url=$4
    local started; started=$(date +%s.%N)
    local workers=()
    for i in $(seq "$n"); do
        "$bin" serve --role worker --listen 127.0.0.1:0 --log-format json --training-threads 1 \
            --database-url "$url" 2> "$work/$name-$i.log" &
        workers+=("$!"); pids+=("$!")
    done
    until [ "$(cat "$work/$name"-*.log | grep -c '"message":"retrained"' || true)" -ge "$users" ]; do sleep 0.2; done
    local ended; ended=$(date +%s.%N)
    kill "${workers[@]}"; wait "${workers[@]}" 2>/dev/null || true
    elapsed=$(awk -v s="$started" -v e="$ended" 'BEGIN { printf "%.2f", e - s }')
}

bench_retrain() {
    local users=1000
    (cd "$load_root" && cargo build --release --locked --quiet --example post_sessions)
    DATABASE_URL=$(pg_database posted) TACTICIAN_ADMIN_TOKEN=$TOKEN start_server posted --role api
    "$load_root/target/release/examples/post_sessions" "http://$address" "$TOKEN" "$users"
    kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
    local one="" two=""
    for round in $(seq "$ROUNDS"); do
        time_workers "one$round" "$users" 1 "$(pg_database "one$round" posted)"; one+=" $elapsed"
        time_workers "two$round" "$users" 2 "$(pg_database "two$round" posted)"; two+=" $elapsed"
    done
    echo "retrain    rounds (s): 1 worker$one | 2 workers$two"
    awk -v o="$(tr ' ' '\n' <<< "$one" | median)" -v t="$(tr ' ' '\n' <<< "$two" | median)" -v n="$users" 'BEGIN {
        printf "retrain    %d users × 180 events on PostgreSQL: 1 worker %.1f s (%.1f retrains/s) | 2 workers %.1f s (%.1f retrains/s, %.2fx)\n", n, o, n / o, t, n / t, o / t }'
}

build_release
(cd "$load_root" && cargo build --release --locked --quiet --examples)
ensure_wrk
ulimit -n 65536 2>/dev/null || true
case "${1:-all}" in
    feedback|decisions|retrain) with_machine_share "$1" "bench_$1" ;;
    all) for figure in feedback decisions retrain; do with_machine_share "$figure" "bench_$figure"; done ;;
    *) echo "unknown figure ${1}" >&2; exit 2 ;;
esac
