#!/usr/bin/env bash
# The dashboard's pages, store reads and rendering included: the fleet page on USERS users
# (10 000) and the evaluation page for EVALUATED of them (200), timed from a client on the
# same machine. Each is measured against GET /healthz (the floor of any answer on this machine)
# and the evaluation page also against GET /v1/evaluation for the same users (the JSON it is
# drawn from), interleaved request by request, REQUESTS per round, ROUNDS rounds (200, 3);
# prints the medians and 99th percentiles in ms. The evaluation's matrix is cached until a
# model or demonstration changes: "cold" requests follow a new demonstration, so they compute
# that user's row again, and "full" requests alternate two orders of the same users, so each
# computes the whole matrix, every test set read from the store.
#
#   benches/load/ui.sh    # REQUESTS=100 for a shorter run
set -euo pipefail
source "$(dirname "$0")/common.sh"
ROUNDS=${ROUNDS:-3}
REQUESTS=${REQUESTS:-200}
USERS=${USERS:-10000}
EVALUATED=${EVALUATED:-200}
TOKEN="ui-admin-$(head -c 12 /dev/urandom | od -An -tx1 | tr -d ' \n')"
fixture="$load_root/target/bench/users-$USERS.db"

build_release
if [ ! -f "$fixture" ]; then
    mkdir -p "$(dirname "$fixture")"
    (cd "$load_root" && cargo build --release --locked --quiet --example fixture)
    "$load_root/target/release/examples/fixture" "$fixture" "$USERS" 36
fi
copy_database "$fixture" "$work/ui.db"
"$bin" migrate --database-url "sqlite://$work/ui.db" > /dev/null
# A fleet to look at: every user's ratio spread over [0, 1], a fifth of them gated, and 48
# demonstrations on the paper's grid for the users evaluated.
python3 - "$work/ui.db" "$EVALUATED" <<'PY'
import random, sqlite3, sys
db, evaluated = sqlite3.connect(sys.argv[1]), int(sys.argv[2])
rng = random.Random(7)
users = [r[0] for r in db.execute("SELECT user_id FROM users ORDER BY user_id")]
for i, u in enumerate(users):
    gated = i % 5 == 0
    db.execute("UPDATE user_state SET consistency_ratio = ?, verdict = ?, step = ?, "
               "active_version = CASE WHEN ? THEN NULL ELSE active_version END WHERE user_id = ?",
               (rng.random(), "gated" if gated else "passed", "consistency" if gated else "passed", gated, u))
for u in users[:evaluated]:
    for k in range(48):
        front, rear, speed = rng.choice([40, 60, 80]), rng.choice([20, 40, 60]), rng.choice([60, 80, 100])
        db.execute("INSERT INTO demonstrations (user_id, event_id, front_gap_m, rear_gap_m, rear_speed_kph, "
                   "action, occurred_at, received_at, fingerprint) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                   (u, f"d{k}", front, rear, speed, rng.choice(["lane_change", "lane_keep"]),
                    "2026-01-01T00:00:00.000Z", "2026-01-01T00:00:00.000Z", bytes(32)))
db.commit()
PY
TACTICIAN_ADMIN_TOKEN=$TOKEN DATABASE_URL="sqlite://$work/ui.db" start_server ui --ui-insecure-cookie
until curl -sf "http://$address/readyz" | grep -q '"models_loaded":true'; do sleep 0.1; done
cookie=$(curl -s -o /dev/null -D - --data-urlencode "token=$TOKEN" "http://$address/ui/login" \
    | awk -F'[:;] *' 'tolower($1) == "set-cookie" { print $2 }')
[ -n "$cookie" ] || { echo "could not sign in" >&2; exit 1; }
evaluated=$(curl -s -H "Authorization: Bearer $TOKEN" "http://$address/v1/users?limit=$EVALUATED" \
    | python3 -c 'import json, sys; print(",".join(u["user_id"] for u in json.load(sys.stdin)["users"]))')

# time_ms PATH [curl args…] — one request's time in ms; fails unless it answered 200.
time_ms() {
    local path=$1; shift
    curl -s -o /dev/null -w '%{http_code} %{time_total}\n' "$@" "http://$address$path" \
        | awk -v p="$path" '$1 != 200 { print p ": status " $1 > "/dev/stderr"; exit 1 } { printf "%.3f\n", $2 * 1000 }'
}

for name in healthz fleet evaluation evaluation_json evaluation_cold evaluation_full; do : > "$work/$name.ms"; done
for round in $(seq "$ROUNDS"); do
    for _ in $(seq "$REQUESTS"); do
        time_ms /healthz >> "$work/healthz.ms"
        time_ms /ui/ -H "Cookie: $cookie" >> "$work/fleet.ms"
        time_ms "/ui/evaluation?users=$evaluated" -H "Cookie: $cookie" >> "$work/evaluation.ms"
        time_ms "/v1/evaluation?users=$evaluated" -H "Authorization: Bearer $TOKEN" >> "$work/evaluation_json.ms"
    done
    # Cold: a new demonstration first, so the matrix is computed again.
    for k in $(seq 10); do
        curl -sf -o /dev/null -H "Authorization: Bearer $TOKEN" -H 'content-type: application/json' \
            -d "{\"event_id\": \"bench-$round-$k\", \"action\": \"lane_keep\", \"context\": {\"front_gap_m\": 40, \"rear_gap_m\": 20, \"rear_speed_kph\": 80}}" \
            "http://$address/v1/users/${evaluated%%,*}/demonstrations"
        sleep 0.05
        time_ms "/ui/evaluation?users=$evaluated" -H "Cookie: $cookie" >> "$work/evaluation_cold.ms"
    done
done
reversed=$(tr ',' '\n' <<< "$evaluated" | tac | paste -sd, -)
for _ in $(seq 10); do
    for users in "$reversed" "$evaluated"; do
        time_ms "/ui/evaluation?users=$users" -H "Cookie: $cookie" >> "$work/evaluation_full.ms"
    done
done
p99() { sort -g | awk '{ a[++n] = $1 } END { i = int(0.99 * n); if (i < 1) i = 1; print a[i] }'; }
for name in healthz fleet evaluation evaluation_json evaluation_cold evaluation_full; do
    printf '%-16s median %7.2f ms  p99 %7.2f ms  (%d requests)\n' "$name" \
        "$(median < "$work/$name.ms")" "$(p99 < "$work/$name.ms")" "$(wc -l < "$work/$name.ms")"
done
size() { curl -s -o /dev/null -w '%{size_download}' -H "Cookie: $cookie" "http://$address$1"; }
echo "pages: fleet $(size /ui/) bytes, evaluation of $EVALUATED users $(size "/ui/evaluation?users=$evaluated") bytes"
