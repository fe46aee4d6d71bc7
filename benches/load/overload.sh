#!/usr/bin/env bash
# Drives the service well past its concurrency limit and reports what overload does: accepted
# requests/s, requests shed with 503, p99 of the accepted ones (server-side histogram), and
# the server's resident memory before, at peak and after; then checks it answers normally.
# The default workload is durable feedback, whose requests wait for the disk and so pile up;
# decisions finish in microseconds and rarely fill the limit on two cores.
#
#   benches/load/overload.sh      # MODE=feedback CAPACITY=32 CONNECTIONS=1024 DURATION=15
set -euo pipefail
source "$(dirname "$0")/common.sh"
CAPACITY=${CAPACITY:-32}
CONNECTIONS=${CONNECTIONS:-1024}
DURATION=${DURATION:-15}
export TOKEN="load-admin-$(head -c 12 /dev/urandom | od -An -tx1 | tr -d ' \n')"
export USERS=${USERS:-100000}
export MODE=${MODE:-feedback}

build_release
ensure_wrk
TACTICIAN_ADMIN_TOKEN=$TOKEN start_server overload --max-concurrent-requests "$CAPACITY"
ulimit -n 65536 2>/dev/null || true
before=$(rss_kib "$server_pid")
wrk -t2 -c16 -d3s -s "$load_root/benches/load/requests.lua" "http://$address" > /dev/null
result=$(wrk -t2 -c"$CONNECTIONS" -d"${DURATION}s" --timeout 10s -s "$load_root/benches/load/requests.lua" "http://$address" | grep '^RESULT')
peak=$(hwm_kib "$server_pid")
after=$(rss_kib "$server_pid")
ok=$(sed -E 's/.* ok=([0-9]+).*/\1/' <<< "$result")
shed=$(sed -E 's/.* shed=([0-9]+).*/\1/' <<< "$result")
other=$(sed -E 's/.* other=([0-9]+).*/\1/' <<< "$result")
duration=$(sed -E 's/.* duration_us=([0-9]+).*/\1/' <<< "$result")
if [ "$MODE" = feedback ]; then accepted_status=201; else accepted_status=200; fi
p99=$(p99_ms "/v1/users/{user_id}/$MODE" "$accepted_status")
status=$(curl -s -o /dev/null -w '%{http_code}' -H "Authorization: Bearer $TOKEN" -H 'content-type: application/json' \
    -d '{"context":{"front_gap_m":50,"rear_gap_m":30,"rear_speed_kph":90}}' "http://$address/v1/users/after/decisions")

echo "overload ($MODE): capacity $CAPACITY concurrent requests, $CONNECTIONS connections, ${DURATION}s, auth on"
awk -v ok="$ok" -v shed="$shed" -v other="$other" -v d="$duration" -v p99="$p99" -v b="$before" -v pk="$peak" -v a="$after" -v st="$status" 'BEGIN {
    printf "accepted %.0f req/s (%d), shed %d (%.1f%%), other %d, p99 accepted %s ms\n", ok / (d / 1e6), ok, shed, 100 * shed / (ok + shed), other, p99
    printf "RSS before %.1f MiB, peak %.1f MiB, after %.1f MiB; first request after the burst: %s\n", b / 1024, pk / 1024, a / 1024, st }'
