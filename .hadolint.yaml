# hadolint settings for the Dockerfile (tools/container_smoke.sh runs hadolint from the project folder)
ignored:
  # apt package versions: bookworm's libgomp1 moves with Debian point releases, so a pin breaks rebuilds
  - DL3008
