#!/usr/bin/env bash
# The whole suite, as `make test` runs it: ruff, pytest (real OMPL, Pinocchio/coal, uvicorn, headless
# Chromium, the import contracts), then the container smoke test (tools/container_smoke.sh: build and run the
# Dockerfile with podman or docker, GET /health, HEALTHCHECK; it skips with a message when it cannot run).
# As root, installs the system pieces the tests need when missing (Debian chromium, redis-server, postgresql,
# podman).
set -uo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
if [ ! -x /usr/lib/chromium/chromium ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing Debian chromium for the viewer's browser tests..." >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium) \
      >/tmp/servoplan-apt.log 2>&1 || { echo "could not install chromium (see /tmp/servoplan-apt.log)" >&2; exit 1; }
  else
    echo "chromium missing and not root: the viewer's browser tests will fail" >&2
  fi
fi

# the scale-out tests run real Redis and PostgreSQL servers on loopback ports (tests/service/test_queue.py)
if [ ! -x /usr/bin/redis-server ] || ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing Debian redis-server and postgresql for the scale-out tests..." >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        redis-server postgresql) >/tmp/servoplan-apt-scale.log 2>&1 \
      || { echo "could not install redis-server/postgresql (see /tmp/servoplan-apt-scale.log)" >&2; exit 1; }
  else
    echo "redis-server/postgresql missing and not root: the scale-out tests will skip (fail with CI=true)" >&2
  fi
fi

$BIN/ruff check . || exit 1

$BIN/python -m pytest "$@"
rc=$?
# pytest exit 5 = no tests collected
if [ $rc -eq 5 ]; then echo "pytest collected no tests"; rc=0; fi
[ $rc -eq 0 ] || exit $rc

if [ "${SERVOPLAN_SKIP_CONTAINER:-0}" = 1 ]; then
  echo "container smoke test skipped (SERVOPLAN_SKIP_CONTAINER=1)"
else
  if ! command -v podman >/dev/null 2>&1 && ! docker info >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "installing Debian podman for the container smoke test..." >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        podman netavark aardvark-dns iptables uidmap) >/tmp/servoplan-apt-podman.log 2>&1 \
      || echo "could not install podman (see /tmp/servoplan-apt-podman.log)" >&2
  fi
  PATH="$PWD/$BIN:$PATH" bash tools/container_smoke.sh > /tmp/servoplan-container-smoke.log 2>&1
  crc=$?
  tail -n 5 /tmp/servoplan-container-smoke.log
  [ $crc -eq 0 ] || { echo "container smoke test failed (exit $crc), log: /tmp/servoplan-container-smoke.log"; exit $crc; }
fi
exit 0
