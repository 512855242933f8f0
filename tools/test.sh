#!/usr/bin/env bash
# The whole suite: lint, then pytest. Installs the system pieces tests need (headless Chromium) when missing.
set -uo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
if [ ! -x /usr/lib/chromium/chromium ] && [ "$(id -u)" = 0 ]; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium) \
    >/tmp/servoplan-apt.log 2>&1 || echo "warning: could not install chromium (viewer browser tests will fail)" >&2
fi
$BIN/ruff check . || exit 1
$BIN/python -m pytest "$@"
rc=$?
# pytest exit 5 = no tests collected: not a failure of the code, but say so.
if [ $rc -eq 5 ]; then echo "no tests collected"; exit 0; fi
exit $rc
