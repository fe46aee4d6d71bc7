#!/usr/bin/env bash
# Makes Chromium and its WebDriver available for the dashboard's browser test: installs
# Debian's chromium and chromium-driver when either is missing, and fails (the browser test
# must run in CI, not be skipped) when they still do not start.
set -euo pipefail
if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then
    echo "installing chromium and chromium-driver" >&2
    apt-get update -qq > /dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver > /dev/null
fi
/usr/bin/chromedriver --version > /dev/null
/usr/bin/chromium --headless=new --no-sandbox --disable-gpu --dump-dom about:blank > /dev/null 2>&1 \
    || { echo "chromium does not start headless" >&2; exit 1; }
