#!/usr/bin/env bash
# Performance figures, each against a baseline measured in the same run, alternating baseline
# and subject ROUNDS times (default 3) and printing medians and ratios. Authentication, limits
# and load shedding are on, as users run the service. Everything listens on 127.0.0.1.
#
#   benches/load/perf.sh decisions   # vs the bare-axum ceiling (examples/ceiling.rs), 100 000 users
#   benches/load/perf.sh batch       # 100-query batches vs single decisions
#   benches/load/perf.sh feedback    # durable feedback vs a plain sqlx loop (examples/durable_baseline.rs)
#   benches/load/perf.sh mixed       # decisions while 2 000 feedback events/s retrain 200 users
#   benches/load/perf.sh retrain     # worker throughput, 1 000 users × 180 events: defaults vs the paper method
#   benches/load/perf.sh startup     # ready time and memory on 100 000 users vs an empty database
#   benches/load/perf.sh population  # peak memory and time of a population retrain on 1 000 000 pooled events
#   benches/load/perf.sh all
#
# Settings: ROUNDS (3), DURATION seconds per run (10), CONNECTIONS (64), USERS (100000),
# MODELS (paper): the fixture's models, `paper` (each user's own paper network) or `selected`
# (the default settings' shape: a blend with the population prior and 8 bootstrap members).
set -euo pipefail
source "$(dirname "$0")/common.sh"
ROUNDS=${ROUNDS:-3}
DURATION=${DURATION:-10}
CONNECTIONS=${CONNECTIONS:-64}
export USERS=${USERS:-100000}
export TOKEN="perf-admin-$(head -c 12 /dev/urandom | od -An -tx1 | tr -d ' \n')"
lua="$load_root/benches/load"
MODELS=${MODELS:-paper}
case "$MODELS" in
    paper) fixture="$load_root/target/bench/users-$USERS.db" ;;
    selected) fixture="$load_root/target/bench/users-$USERS-selected.db" ;;
    *) echo "MODELS=$MODELS: paper or selected" >&2; exit 2 ;;
esac


ensure_fixture() {
    if [ ! -f "$fixture" ]; then
        mkdir -p "$(dirname "$fixture")"
        (cd "$load_root" && cargo build --release --locked --quiet --example fixture)
        "$load_root/target/release/examples/fixture" "$fixture" "$USERS" 36 "$MODELS"
    fi
    copy_database "$fixture" "$work/subject.db"
    # On disk before anything is timed: the first fsync of a server opening it would
    # otherwise wait for the whole copy to reach the disk.
    sync "$work/subject.db"
    # A fixture written before the newest migration is brought up to date here, so start-up
    # figures measure start-up, not a one-off migration.
    "$bin" migrate --database-url "sqlite://$work/subject.db" > /dev/null
}

start_subject() {
    ensure_fixture
    TACTICIAN_ADMIN_TOKEN=$TOKEN "$bin" serve --listen 127.0.0.1:0 --log-format json \
        --database-url "sqlite://$work/subject.db" "$@" 2> "$work/subject.log" &
    pids+=("$!"); server_pid=$!
    address=""
    for _ in $(seq 400); do
        address=$(grep -o '"address":"[^"]*"' "$work/subject.log" | head -n 1 | cut -d'"' -f4 || true)
        [ -n "$address" ] && break; sleep 0.05
    done
    until curl -sf "http://$address/readyz" | grep -q '"models_loaded":true'; do sleep 0.1; done
}

report() { # NAME BASE_RPS_LIST SUBJECT_RPS_LIST BASE_P99_LIST SUBJECT_P99_LIST
    printf '%-10s rounds: baseline%s | subject%s | p99 ms: baseline%s | subject%s\n' "$1" "$2" "$3" "$4" "$5"
    local b s bp sp
    b=$(tr ' ' '\n' <<< "$2" | median); s=$(tr ' ' '\n' <<< "$3" | median)
    bp=$(tr ' ' '\n' <<< "$4" | median); sp=$(tr ' ' '\n' <<< "$5" | median)
    awk -v n="$1" -v b="$b" -v s="$s" -v bp="$bp" -v sp="$sp" 'BEGIN {
        printf "%-10s baseline %9.0f req/s p99 %7.2f ms | subject %9.0f req/s p99 %7.2f ms | throughput %.2fx, p99 %.2fx\n", n, b, bp, s, sp, s / b, sp / bp }'
}

bench_decisions() {
    start_ceiling; start_subject
    local brps="" srps="" bp99="" sp99=""
    wrk_run "http://$ceiling" "$lua/requests.lua" > /dev/null; wrk_run "http://$address" "$lua/requests.lua" > /dev/null
    for _ in $(seq "$ROUNDS"); do
        read -r r p < <(MODE=decisions wrk_run "http://$ceiling" "$lua/requests.lua"); brps+=" $r"; bp99+=" $p"
        read -r r p < <(MODE=decisions wrk_run "http://$address" "$lua/requests.lua"); srps+=" $r"; sp99+=" $p"
    done
    report decisions "$brps" "$srps" "$bp99" "$sp99"
    echo "decisions  RSS with $USERS models loaded: $(awk '{printf "%.1f MiB", $1 / 1024}' <<< "$(rss_kib "$server_pid")")"
    kill "$ceiling_pid" "$server_pid"; wait "$ceiling_pid" "$server_pid" 2>/dev/null || true
}

bench_batch() {
    start_subject
    local single="" batched="" sp="" bp=""
    for _ in $(seq "$ROUNDS"); do
        read -r r p < <(MODE=decisions wrk_run "http://$address" "$lua/requests.lua"); single+=" $r"; sp+=" $p"
        read -r r p < <(MODE=batch QUERIES=100 wrk_run "http://$address" "$lua/requests.lua"); batched+=" $(awk -v r="$r" 'BEGIN {print r * 100}')"; bp+=" $p"
    done
    report batch "$single" "$batched" "$sp" "$bp"
    echo "batch      (subject figures are decisions/s: 100 per request)"
    kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
}

bench_feedback() {
    start_ceiling
    local base="" fb="" fp="" cl="" cpu=""
    for round in $(seq "$ROUNDS"); do
        base+=" $("$load_root/target/release/examples/durable_baseline" "$work/baseline-$round.db" "$DURATION" | awk '{print $2}')"
        # A fresh server each round: the retrains a round leaves behind would otherwise
        # commit beside the next baseline and slow its fsyncs.
        TACTICIAN_ADMIN_TOKEN=$TOKEN start_server "feedback-$round"
        local busy_before; busy_before=$(busy_jiffies)
        read -r r p < <(MODE=feedback wrk_run "http://$address" "$lua/requests.lua"); fb+=" $r"; fp+=" $p"
        cpu+=" $(awk -v j="$(( $(busy_jiffies) - busy_before ))" -v hz="$(getconf CLK_TCK)" -v r="$r" -v d="$DURATION" 'BEGIN { printf "%.0f", j / hz * 1e6 / (r * d) }')"
        kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
        read -r r p < <(MODE=decisions wrk_run "http://$ceiling" "$lua/requests.lua"); cl+=" $r"
    done
    echo "feedback   rounds: baseline$base | feedback$fb | ceiling$cl | machine CPU µs an event$cpu"
    local b f c
    b=$(tr ' ' '\n' <<< "$base" | median); f=$(tr ' ' '\n' <<< "$fb" | median); c=$(tr ' ' '\n' <<< "$cl" | median)
    awk -v b="$b" -v f="$f" -v c="$c" -v p="$(tr ' ' '\n' <<< "$fp" | median)" 'BEGIN {
        printf "feedback   durable baseline %6.0f rows/s | feedback %6.0f req/s p99 %.2f ms | %.2fx the baseline, %.2fx the ceiling (%.0f req/s)\n", b, f, p, f / b, f / c, c }'
    # The machine's busy time over the feedback runs (server, wrk and kernel together) per
    # event answered: what the rate would be at this cost with every core busy.
    awk -v u="$(tr ' ' '\n' <<< "$cpu" | median)" -v n="$(cpu_count)" 'BEGIN {
        printf "feedback   machine CPU %.0f µs an event (median): %.0f events/s at that cost with all %d cores busy\n", u, n * 1e6 / u, n }'
    kill "$ceiling_pid"; wait "$ceiling_pid" 2>/dev/null || true
}

bench_mixed() {
    start_subject
    local alone="" mixed="" ap="" mp=""
    for _ in $(seq "$ROUNDS"); do
        read -r r p < <(MODE=decisions wrk_run "http://$address" "$lua/requests.lua"); alone+=" $r"; ap+=" $p"
        # 2 000 feedback events/s over 200 users, paced on a schedule (requests.lua's RATE), so
        # the rate does not depend on how fast the answers come; 64 connections carry it while
        # answers take under 32 ms. The rate reached is printed.
        MODE=feedback USERS=200 RATE=2000 wrk -t1 -c64 -d"$((DURATION + 2))s" -s "$lua/requests.lua" "http://$address" > "$work/writer.out" &
        local writer=$!
        sleep 1
        read -r r p < <(MODE=decisions wrk_run "http://$address" "$lua/requests.lua"); mixed+=" $r"; mp+=" $p"
        wait "$writer"
    done
    report mixed "$alone" "$mixed" "$ap" "$mp"
    awk '/^RESULT/ { split($2, ok, "="); split($6, d, "="); printf "mixed      feedback side: %.0f events/s accepted (last round)\n", ok[2] / (d[2] / 1e6) }' "$work/writer.out"
    kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
}

bench_retrain() {
    # Post 1 000 users × 180 protocol trials with the worker off, then time worker-only
    # processes on copies of that database until every user's gate has run: the paper's method
    # on one training thread (the baseline), the default settings on one, and on every core.
    local users=1000
    (cd "$load_root" && cargo build --release --locked --quiet --example post_sessions)
    TACTICIAN_ADMIN_TOKEN=$TOKEN start_server retrain --role api
    "$load_root/target/release/examples/post_sessions" "http://$address" "$TOKEN" "$users"
    kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
    local paper defaults cores
    time_worker paper "$users" 1 --learners paper --model-selection split --population-prior off --history-window 0 --promotion-check off --answer-bias-check off --exploration uniform
    paper=$elapsed
    time_worker defaults "$users" 1; defaults=$elapsed
    time_worker cores "$users" "$(cpu_count)"; cores=$elapsed
    awk -v p="$paper" -v d="$defaults" -v c="$cores" -v n="$users" -v t="$(cpu_count)" 'BEGIN {
        printf "retrain    %d users × 180 events published: paper method %.1f s (%.1f users/s) | defaults %.1f s (%.1f users/s, %.2fx the paper method) on one training thread | defaults on %d threads %.1f s (%.1f users/s)\n", n, p, n / p, d, n / d, p / d, t, c, n / c }'
}

# time_worker NAME USERS THREADS ARGS… — sets $elapsed to the seconds a worker-only process on a
# copy of the posted database takes until USERS retrains are logged.
time_worker() {
    local name=$1 users=$2 threads=$3; shift 3
    for suffix in "" -wal -shm; do
        if [ -f "$work/retrain.db$suffix" ]; then cp "$work/retrain.db$suffix" "$work/$name.db$suffix"; fi
    done
    local started; started=$(date +%s.%N)
    "$bin" serve --role worker --log-format json --training-threads "$threads" \
        --database-url "sqlite://$work/$name.db" "$@" 2> "$work/$name.log" &
    local worker=$!; pids+=("$worker")
    until [ "$(grep -c '"message":"retrained"' "$work/$name.log" || true)" -ge "$users" ]; do sleep 0.2; done
    local ended; ended=$(date +%s.%N)
    kill "$worker"; wait "$worker" 2>/dev/null || true
    elapsed=$(awk -v s="$started" -v e="$ended" 'BEGIN { printf "%.2f", e - s }')
}

bench_startup() {
    local empty_ms full_ms
    local t0; t0=$(date +%s%N)
    TACTICIAN_ADMIN_TOKEN=$TOKEN start_server empty
    until curl -sf "http://$address/readyz" > /dev/null; do sleep 0.01; done
    empty_ms=$(( ($(date +%s%N) - t0) / 1000000 ))
    local empty_rss; empty_rss=$(rss_kib "$server_pid")
    kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
    ensure_fixture
    t0=$(date +%s%N)
    TACTICIAN_ADMIN_TOKEN=$TOKEN "$bin" serve --listen 127.0.0.1:0 --log-format json --database-url "sqlite://$work/subject.db" 2> "$work/startup.log" &
    pids+=("$!"); server_pid=$!
    address=""
    until [ -n "$address" ]; do address=$(grep -o '"address":"[^"]*"' "$work/startup.log" | head -n 1 | cut -d'"' -f4 || true); sleep 0.01; done
    until curl -sf "http://$address/readyz" > /dev/null; do sleep 0.01; done
    full_ms=$(( ($(date +%s%N) - t0) / 1000000 ))
    until curl -sf "http://$address/readyz" | grep -q '"models_loaded":true'; do sleep 0.05; done
    local loaded_ms=$(( ($(date +%s%N) - t0) / 1000000 ))
    local full_rss; full_rss=$(rss_kib "$server_pid")
    awk -v e="$empty_ms" -v f="$full_ms" -v l="$loaded_ms" -v er="$empty_rss" -v fr="$full_rss" -v n="$USERS" 'BEGIN {
        printf "startup    ready in %d ms on an empty database, %d ms on %d users (all models loaded after %d ms)\n", e, f, n, l
        printf "memory     RSS %.1f MiB empty, %.1f MiB with %d models loaded: %.0f bytes per user\n", er / 1024, fr / 1024, n, (fr - er) * 1024 / n }'
    kill "$server_pid"; wait "$server_pid" 2>/dev/null || true
}

bench_population() {
    # 5 556 contributing users × 180 events: 1 000 080 pooled events. The fixture publishes
    # every user's model; marking them contributors is what their gate runs would do.
    local users=5556 db="$work/population.db"
    "$load_root/target/release/examples/fixture" "$db" "$users" 180 > /dev/null
    python3 -c 'import sqlite3, sys; c = sqlite3.connect(sys.argv[1]); c.execute("UPDATE user_state SET contributes = 1"); c.commit()' "$db"
    local t0; t0=$(date +%s%N)
    "$bin" serve --role worker --population-interval-secs 0 --log-format json \
        --database-url "sqlite://$db" 2> "$work/population.log" &
    local worker=$!; pids+=("$worker")
    until grep -q '"population model retrained"\|population model not trained' "$work/population.log"; do sleep 0.05; done
    local took_ms=$(( ($(date +%s%N) - t0) / 1000000 ))
    local peak; peak=$(awk '/^VmHWM/ {print $2}' "/proc/$worker/status")
    sleep 2
    local after; after=$(rss_kib "$worker")
    kill "$worker"; wait "$worker" 2>/dev/null || true
    # The baseline: the same worker on the same database, whose population model is now up
    # to date, so nothing is read for it.
    "$bin" serve --role worker --population-interval-secs 0 --log-format json \
        --database-url "sqlite://$db" 2> "$work/population-idle.log" &
    worker=$!; pids+=("$worker")
    sleep "$(awk -v t="$took_ms" 'BEGIN { print t / 1000 + 2 }')"
    local idle; idle=$(rss_kib "$worker")
    local idle_peak; idle_peak=$(awk '/^VmHWM/ {print $2}' "/proc/$worker/status")
    kill "$worker"; wait "$worker" 2>/dev/null || true
    awk -v t="$took_ms" -v p="$peak" -v a="$after" -v i="$idle" -v ip="$idle_peak" 'BEGIN {
        printf "population 1 000 080 pooled events: retrained %.1f s after start; peak RSS %.1f MiB, %.1f MiB 2 s later\n", t / 1000, p / 1024, a / 1024
        printf "population baseline, the same worker with nothing to retrain: RSS %.1f MiB, peak %.1f MiB\n", i / 1024, ip / 1024 }'
}

build_release
(cd "$load_root" && cargo build --release --locked --quiet --examples)
ensure_wrk
ulimit -n 65536 2>/dev/null || true
case "${1:-all}" in
    decisions|batch|feedback|mixed|retrain|startup|population) with_machine_share "$1" "bench_$1" ;;
    all) for figure in decisions batch feedback mixed retrain startup population; do with_machine_share "$figure" "bench_$figure"; done ;;
    *) echo "unknown figure ${1}" >&2; exit 2 ;;
esac
