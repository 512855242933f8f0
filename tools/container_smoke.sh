#!/usr/bin/env bash
# Build the Dockerfile with podman, run it, check GET /health answers 200 (and the HEALTHCHECK), lint it.
# Uses the shared tool ../shared/tools/container-smoke (see its README); run from anywhere.
set -euo pipefail
cd "$(dirname "$0")/.."
TOOL="${CONTAINER_SMOKE:-../shared/tools/container-smoke}"
if [ ! -x "$TOOL" ]; then
  echo "container-smoke not found at $TOOL" >&2
  exit 1
fi
exec "$TOOL" --context . --file Dockerfile --port 8000 --path /health --timeout 240 --lint "$@"
