#!/usr/bin/env bash
# Fails when a source file under src/ passes 400 lines. A module's tests may live in a
# sibling tests.rs, which the limit does not count.
set -euo pipefail
cd "$(dirname "$0")/.."
limit=400
over=$(find src -name '*.rs' ! -name tests.rs -print0 \
    | xargs -0 wc -l \
    | awk -v limit="$limit" '$2 != "total" && $1 > limit { print "  " $2 ": " $1 " lines" }')
if [ -n "$over" ]; then
    echo "source files over $limit lines (move tests to a sibling tests.rs, or split the module):" >&2
    echo "$over" >&2
    exit 1
fi
