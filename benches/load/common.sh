# Shared helpers of the load scripts: build, install wrk, start a server, read its metrics.
# Sourced, not run. Every server listens on 127.0.0.1 only and is stopped on exit.

load_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
# TACTICIAN_BIN runs another build (say, a copy of an earlier one) in the same scripts.
bin="${TACTICIAN_BIN:-$load_root/target/release/tactician}"
work=$(mktemp -d)
pids=()
# A server already stopped by its benchmark is not an error: kill and wait may fail.
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; wait "$p" 2>/dev/null || true; done; rm -rf "$work"; }
trap cleanup EXIT

# copy_database SRC DEST — a SQLite database and its write-ahead log, if it has one (a writer
# that exited without the last close leaves committed pages there); a log left beside DEST by
# an earlier copy would otherwise be read with it.
copy_database() {
    rm -f "$2-wal" "$2-shm"
    cp "$1" "$2"
    if [ -f "$1-wal" ]; then cp "$1-wal" "$2-wal"; fi
}

build_release() {
    (cd "$load_root" && cargo build --release --locked --quiet)
}

ensure_wrk() {
    if ! command -v wrk > /dev/null; then
        apt-get update -qq && apt-get install -y -qq wrk > /dev/null
    fi
}

# start_server NAME ARGS… — starts `tactician serve` on port 0; sets $address and $server_pid.
# Its database is `$work/NAME.db`, or DATABASE_URL when set.
start_server() {
    local name=$1; shift
    "$bin" serve --listen 127.0.0.1:0 --log-format json --database-url "${DATABASE_URL:-sqlite://$work/$name.db}" "$@" \
        2> "$work/$name.log" &
    server_pid=$!
    pids+=("$server_pid")
    address=""
    for _ in $(seq 200); do
        address=$(grep -o '"address":"[^"]*"' "$work/$name.log" | head -n 1 | cut -d'"' -f4 || true)
        [ -n "$address" ] && break
        sleep 0.05
    done
    [ -n "$address" ] || { cat "$work/$name.log" >&2; echo "server $name did not start" >&2; exit 1; }
}

# median — of the numbers on stdin, one a line. Blank lines do not count: the lists the
# scripts build start with a space, and counting the empty first entry made "the median of
# three" the mean of the two smallest.
median() { sort -g | awk 'NF { a[++n] = $1 } END { print (n % 2) ? a[(n + 1) / 2] : (a[n / 2] + a[n / 2 + 1]) / 2 }'; }

# cpu_times — the machine's CPU time so far as "busy idle stolen", in clock ticks (`getconf
# CLK_TCK` a second), all CPUs together: busy is user, nice, system and interrupts; idle
# counts I/O wait; stolen is the hypervisor's. busy_jiffies — the first of them. cpu_count —
# how many CPUs that sums over.
cpu_times() { awk '/^cpu / { print $2 + $3 + $4 + $7 + $8, $5 + $6, $9 }' /proc/stat; }
busy_jiffies() { cpu_times | cut -d' ' -f1; }
cpu_count() { grep -c '^cpu[0-9]' /proc/stat; }

# with_machine_share NAME COMMAND… — runs COMMAND, then prints how the machine's CPU time went
# while it ran: the share the hypervisor stole (the machines are shared VMs; in a contended
# hour a third of the time can go to other guests) and the share left idle. A figure is only
# comparable with another one taken at a similar steal.
with_machine_share() {
    local name=$1; shift
    local before after
    before=$(cpu_times)
    "$@"
    after=$(cpu_times)
    awk -v n="$name" -v b="$before" -v a="$after" 'BEGIN {
        split(b, x, " "); split(a, y, " ")
        busy = y[1] - x[1]; idle = y[2] - x[2]; steal = y[3] - x[3]; all = busy + idle + steal
        if (all > 0) printf "%-10s machine while it ran: %.0f %% of CPU time stolen by the hypervisor, %.0f %% idle\n", n, 100 * steal / all, 100 * idle / all }'
}

rss_kib() { awk '/^VmRSS/ {print $2}' "/proc/$1/status"; }
hwm_kib() { awk '/^VmHWM/ {print $2}' "/proc/$1/status"; }

# p99_ms ROUTE STATUS — the 99th percentile, in ms, of the server's own latency histogram for
# ROUTE answered with STATUS (bucket upper bound).
p99_ms() {
    local route=$1 status=$2
    curl -s -H "Authorization: Bearer $TOKEN" "http://$address/metrics" | awk -v r="route=\"$route\"" -v s="status=\"$status\"" '
        index($0, "tactician_http_request_duration_seconds_bucket{") == 1 && index($0, r) && index($0, s) {
            match($0, /le="[^"]*"/); le = substr($0, RSTART + 4, RLENGTH - 5); n[++k] = $NF; b[k] = le }
        END { total = n[k]; for (i = 1; i <= k; i++) if (n[i] >= 0.99 * total) { printf "%.2f", b[i] * 1000; exit } }'
}

# wrk_run URL SCRIPT [wrk args…] — prints "<successful answers/s> <p99 ms>". Only 200 and 201
# count: a run that got any other answer says so on stderr, so an error cannot pass for speed.
wrk_run() {
    local url=$1 script=$2; shift 2
    wrk -t2 -c"$CONNECTIONS" -d"${DURATION}s" --latency -s "$script" "$@" "$url" | awk '
        /^ +99%/ { v = $2; if (v ~ /us$/) { sub(/us/, "", v); v /= 1000 } else if (v ~ /ms$/) { sub(/ms/, "", v) } else if (v ~ /s$/) { sub(/s/, "", v); v *= 1000 }; p99 = v }
        /^RESULT/ { for (i = 2; i <= NF; i++) { split($i, kv, "="); r[kv[1]] = kv[2] } }
        END {
            if (!("ok" in r)) { print "wrk_run: wrk printed no RESULT line" > "/dev/stderr"; exit 1 }
            if (r["shed"] + r["other"] + r["errors"] > 0)
                printf "WARNING: %d shed, %d other statuses, %d socket errors besides %d successes\n", r["shed"], r["other"], r["errors"], r["ok"] > "/dev/stderr"
            printf "%.2f %s\n", r["ok"] / (r["duration_us"] / 1e6), p99 }'
}

# start_ceiling — the bare-axum ceiling (examples/ceiling.rs) on port 0; sets $ceiling and
# $ceiling_pid.
start_ceiling() {
    "$load_root/target/release/examples/ceiling" 127.0.0.1:0 > "$work/ceiling.out" &
    pids+=("$!"); ceiling_pid=$!
    for _ in $(seq 100); do grep -q listening "$work/ceiling.out" && break; sleep 0.05; done
    ceiling=$(awk '/listening/ {print $2}' "$work/ceiling.out")
}
