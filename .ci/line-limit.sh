#!/usr/bin/env bash
# Fails when a source file under src/ passes 400 lines (a module's tests may live in a
# sibling tests.rs, which the limit does not count), or when the README reaches 20 000
# characters.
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
# The README stays a user's page: later features get a page under docs/ and a line there.
readme=$(wc -c < README.md)
if [ "$readme" -ge 20000 ]; then
    echo "README.md is $readme characters; keep it under 20000 (move detail to docs/)" >&2
    exit 1
fi
