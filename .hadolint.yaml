# hadolint settings for the Dockerfile (container-smoke --lint honours this file)
ignored:
  # apt package versions: bookworm's libgomp1 moves with Debian point releases, so a pin breaks rebuilds
  - DL3008
