#!/usr/bin/env bash
# Container smoke test: build the Dockerfile, run the image on a random loopback port, check that GET /health
# answers 200 and that the image's HEALTHCHECK passes, then remove the container (on every exit path).
#
#   bash tools/container_smoke.sh [--engine podman|docker] [--timeout SECONDS] [--remove-image]
#
# Uses podman, else docker (a docker CLI without a reachable daemon does not count). The build runs with
# --pull=never first: a base image already in local storage is used as it is; a missing one is pulled once
# (when a registry is reachable), else a python:X.Y-slim is stood in for locally (``standin_python_slim``: as
# root, Debian's minimal base and the host's pyenv CPython). Skips with a message and exit 0 when there is no
# engine, or no base image and no way to pull it or stand in for it. Lints the Dockerfile with hadolint when it
# is on PATH (the test extras install it; errors fail).
# Exit codes: 0 passed or skipped, 1 build failed, 2 usage, 3 the container did not answer 200, exited or
# failed its HEALTHCHECK, 4 hadolint errors.
set -euo pipefail
cd "$(dirname "$0")/.."

PROG=container-smoke
PORT=8000            # the port the image listens on (Dockerfile: SERVOPLAN_PORT, EXPOSE)
HPATH=/health
TIMEOUT=240
ENGINE=${SERVOPLAN_CONTAINER_ENGINE:-}
IMAGE=localhost/servoplan-smoke:latest
KEEP_IMAGE=1
CID=""
TMPD=$(mktemp -d /tmp/servoplan-smoke.XXXXXX)

log()  { echo "$PROG: $*"; }
skip() { echo "$PROG: SKIPPED: $*"; exit 0; }
fail() { local rc=$1; shift; echo "$PROG: FAIL: $*" >&2; exit "$rc"; }

while (($#)); do
  case $1 in
    --engine) ENGINE=${2:?--engine needs podman or docker}; shift 2 ;;
    --timeout) TIMEOUT=${2:?--timeout needs seconds}; shift 2 ;;
    --remove-image) KEEP_IMAGE=0; shift ;;
    -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "$PROG: unknown argument: $1" >&2; exit 2 ;;
  esac
done
[[ $TIMEOUT =~ ^[0-9]+$ ]] || { echo "$PROG: --timeout must be whole seconds" >&2; exit 2; }

E=()   # the engine command with its global options

cleanup() {
  local rc=$?
  if [[ -n $CID ]]; then
    "${E[@]}" rm -f "$CID" </dev/null >/dev/null 2>&1 || echo "$PROG: could not remove container $CID" >&2
  fi
  if ((KEEP_IMAGE == 0)) && ((${#E[@]})); then
    "${E[@]}" rmi -f "$IMAGE" </dev/null >/dev/null 2>&1 || true
  fi
  rm -rf "$TMPD"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# ------------------------------------------------------------------ the engine
engine_works() {  # engine_works CMD... : the engine answers (a docker CLI needs its daemon)
  timeout 60 "$@" info </dev/null >/dev/null 2>&1
}

pick_engine() {
  local candidates=(podman docker)
  [[ -n $ENGINE ]] && candidates=("$ENGINE")
  local c
  for c in "${candidates[@]}"; do
    command -v "$c" >/dev/null 2>&1 || continue
    E=("$c")
    if [[ $c == podman ]]; then
      # Without systemd (containers, CI runners) podman needs the cgroupfs manager and file events; without
      # the CNI plugins it needs netavark (both ship with Debian's podman, only netavark by default).
      if [[ ! -d /run/systemd/system ]]; then
        E+=(--cgroup-manager=cgroupfs --events-backend=file)
      fi
      # crun refuses a hybrid cgroup hierarchy (v1 controllers beside the unified one): runc runs there
      if [[ -d /sys/fs/cgroup/unified ]]; then
        if ! command -v runc >/dev/null 2>&1 && [[ $(id -u) == 0 ]]; then
          DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends runc </dev/null \
            >"$TMPD/apt-runc.log" 2>&1 || log "runc is not installable (see $TMPD/apt-runc.log)"
        fi
        command -v runc >/dev/null 2>&1 && E+=(--runtime=runc)
      fi
      if [[ -x /usr/lib/podman/netavark || -x /usr/libexec/podman/netavark ]] && ! ls /usr/lib/cni/bridge \
          /usr/libexec/cni/bridge /opt/cni/bin/bridge >/dev/null 2>&1; then
        E+=(--network-backend=netavark)
      fi
    fi
    engine_works "${E[@]}" && { ENGINE=$c; return 0; }
    log "$c is installed but does not answer ($c info failed)"
    E=()
  done
  return 1
}

pick_engine || skip "no container engine (podman or docker with a running daemon) on this machine"
log "engine: ${E[*]}"

# Process limits for every container: the hard limits this shell has. An engine's defaults (nofile 1048576,
# a large nproc) fail with "error setting rlimit ... operation not permitted" where root lacks
# CAP_SYS_RESOURCE (as in many CI containers); limits at or under the hard ones always work.
hard_nofile=$(ulimit -Hn); [[ $hard_nofile == unlimited ]] && hard_nofile=1048576
hard_nproc=$(ulimit -Hu);  [[ $hard_nproc == unlimited ]] && hard_nproc=4194304
pid_max=$(cat /proc/sys/kernel/pid_max 2>/dev/null || echo 32768)
((hard_nproc > pid_max)) && hard_nproc=$pid_max
ULIMITS=(--ulimit "nofile=$hard_nofile:$hard_nofile" --ulimit "nproc=$hard_nproc:$hard_nproc")

# ------------------------------------------------------------------ lint (optional)
if command -v hadolint >/dev/null 2>&1; then
  log "hadolint Dockerfile"
  hadolint --failure-threshold error Dockerfile || fail 4 "hadolint reported errors"
else
  log "hadolint not installed: Dockerfile lint skipped"
fi

# ------------------------------------------------------------------ base image
base_images() {  # the FROM images of the Dockerfile (no build stages, no scratch)
  awk 'toupper($1) == "FROM" { img = ""; for (i = 2; i <= NF; i++) if ($i !~ /^--/) { img = $i; break }
         stage = ""; for (i = 2; i < NF; i++) if (toupper($i) == "AS") stage = $(i + 1)
         if (img != "" && tolower(img) != "scratch" && !(img in stages)) print img
         if (stage != "") stages[stage] = 1 }' Dockerfile
}

# A local stand-in for python:X.Y-slim where no registry answers: Debian's minimal base of the host's release
# (debootstrap) with the runtime libraries CPython links against, and the host's pyenv CPython X.Y copied to
# /usr/local (a pyenv build finds its prefix from its own location; ldconfig finds its libpython there). Root
# only (apt, debootstrap, chroot); kept under $STANDIN_DIR, so a machine builds it once (~2-4 min).
STANDIN_DIR=${SERVOPLAN_STANDIN_DIR:-/var/cache/servoplan-standin}
standin_python_slim() {  # standin_python_slim IMAGE : 0 when IMAGE is now in local storage
  local image=$1 ver suite mirror py root
  [[ $image =~ ^(docker\.io/)?(library/)?python:([0-9]+\.[0-9]+)-slim$ ]] || return 1
  ver=${BASH_REMATCH[3]}
  [[ $(id -u) == 0 ]] || { log "stand-in for $image needs root"; return 1; }
  py=$(ls -d "${PYENV_ROOT:-/root/.pyenv}/versions/$ver".* 2>/dev/null | sort -V | tail -n 1)
  [[ -n $py && -x $py/bin/python$ver ]] || { log "no CPython $ver on this machine for a stand-in"; return 1; }
  command -v debootstrap >/dev/null 2>&1 || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      --no-install-recommends debootstrap </dev/null >"$TMPD/apt.log" 2>&1 || { log "debootstrap not installable"; return 1; }
  suite=$(. /etc/os-release && echo "$VERSION_CODENAME")
  mirror=$(awk '/^URIs:/ { print $2; exit } /^deb / { print $2; exit }' /etc/apt/sources.list.d/*.sources \
      /etc/apt/sources.list 2>/dev/null | head -n 1)
  root="$STANDIN_DIR/python-$ver-$suite/rootfs"
  log "building a stand-in for $image: debootstrap $suite from ${mirror:-deb.debian.org} + $py"
  rm -rf "$root" && mkdir -p "$root"
  timeout 900 debootstrap --variant=minbase "$suite" "$root" "${mirror:-http://deb.debian.org/debian}" \
      </dev/null >"$TMPD/debootstrap.log" 2>&1 || { tail -n 3 "$TMPD/debootstrap.log"; return 1; }
  chroot "$root" /bin/sh -c 'DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      ca-certificates netbase tzdata libssl3 libffi8 libsqlite3-0 libbz2-1.0 liblzma5 libreadline8 libncursesw6 \
      libuuid1 libgdbm6 zlib1g && apt-get clean && rm -rf /var/lib/apt/lists/*' </dev/null >"$TMPD/chroot.log" 2>&1 \
      || { tail -n 3 "$TMPD/chroot.log"; return 1; }
  cp -a "$py/." "$root/usr/local/"
  ln -sf "python$ver" "$root/usr/local/bin/python3" && ln -sf python3 "$root/usr/local/bin/python"
  local p  # the copied entry scripts name the host's interpreter: pip runs as a module instead
  for p in pip pip3 "pip$ver"; do
    rm -f "$root/usr/local/bin/$p"
    printf '#!/bin/sh\nexec /usr/local/bin/python%s -m pip "$@"\n' "$ver" >"$root/usr/local/bin/$p"
    chmod 755 "$root/usr/local/bin/$p"
  done
  chroot "$root" /sbin/ldconfig </dev/null
  chroot "$root" /bin/sh -c 'python3 -c "import ssl, sqlite3, ctypes" && pip --version' </dev/null >/dev/null \
      || { log "the stand-in's python does not run"; return 1; }
  tar -C "$root" -c . | "${E[@]}" import --change 'ENV PATH=/usr/local/bin:/usr/local/sbin:/usr/sbin:/usr/bin:/sbin:/bin' \
      --change 'ENV LANG=C.UTF-8' --change 'CMD ["python3"]' - "docker.io/library/python:$ver-slim" \
      >/dev/null || return 1
  log "stand-in docker.io/library/python:$ver-slim imported"
}

while read -r base; do
  if "${E[@]}" image inspect "$base" </dev/null >/dev/null 2>&1; then
    log "base image $base: in local storage"
  else
    log "base image $base: not in local storage, pulling"
    if ! timeout 600 "${E[@]}" pull "$base" </dev/null >"$TMPD/pull.log" 2>&1; then
      tail -n 3 "$TMPD/pull.log" | sed "s/^/$PROG:   /"
      standin_python_slim "$base" || \
        skip "base image $base is not available locally, cannot be pulled (no registry reachable) nor stood in for"
    fi
  fi
done < <(base_images)

# ------------------------------------------------------------------ build
BUILD=("${E[@]}" build --pull=never -t "$IMAGE" -f Dockerfile "${ULIMITS[@]}")
if [[ $ENGINE == podman ]]; then
  BUILD+=(--format docker)   # keeps HEALTHCHECK in the image (the OCI format drops it)
  # RUN steps trust the host's CA bundle (needed behind a TLS-inspecting proxy; harmless elsewhere)
  CA=${SERVOPLAN_BUILD_CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}
  [[ -f $CA ]] && BUILD+=(--volume "$CA:/etc/ssl/certs/ca-certificates.crt:ro")
fi
log "build: ${BUILD[*]} ."
t0=$(date +%s)
"${BUILD[@]}" . </dev/null || fail 1 "image build failed"
log "built $IMAGE in $(( $(date +%s) - t0 )) s"

# ------------------------------------------------------------------ run and probe
t0=$(date +%s)
CID=$("${E[@]}" run -d "${ULIMITS[@]}" -p "127.0.0.1::$PORT" "$IMAGE" </dev/null 2>"$TMPD/run.err") || {
  grep -v 'systemd' "$TMPD/run.err" >&2 || true; fail 3 "the container did not start"; }
hostport=$("${E[@]}" port "$CID" "$PORT/tcp" </dev/null | head -n1 | sed 's/.*://')
[[ $hostport =~ ^[0-9]+$ ]] || fail 3 "no host port published for $PORT/tcp"
url=http://127.0.0.1:$hostport$HPATH
log "container ${CID:0:12} started, polling $url (up to $TIMEOUT s)"

show_logs() {
  echo "----- container log (last 100 lines) -----" >&2
  "${E[@]}" logs "$CID" </dev/null 2>&1 | tail -n 100 >&2 || true
  echo "------------------------------------------" >&2
}

probe() {  # probe URL -> prints the HTTP status, body to $TMPD/body
  python3 - "$1" "$TMPD/body" <<'EOF'
import sys, urllib.request, urllib.error
opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
try:
    with opener.open(sys.argv[1], timeout=5) as r:
        open(sys.argv[2], "wb").write(r.read()); print(r.status)
except urllib.error.HTTPError as e:
    print(e.code)
except Exception:
    print(0)
EOF
}

deadline=$(( $(date +%s) + TIMEOUT ))
while :; do
  state=$("${E[@]}" inspect -f '{{.State.Status}}' "$CID" </dev/null 2>/dev/null || echo gone)
  if [[ $state != running ]]; then show_logs; fail 3 "the container stopped (state: $state) before $HPATH answered"; fi
  code=$(probe "$url")
  [[ $code == 200 ]] && break
  if (( $(date +%s) >= deadline )); then show_logs; fail 3 "no HTTP 200 from $url within $TIMEOUT s (last: $code)"; fi
  sleep 0.5
done
log "GET $HPATH -> 200 after $(( $(date +%s) - t0 )) s: $(head -c 300 "$TMPD/body")"

# ------------------------------------------------------------------ the image's HEALTHCHECK, once
hc=$("${E[@]}" image inspect --format '{{if .Config.Healthcheck}}{{json .Config.Healthcheck.Test}}{{end}}' \
     "$IMAGE" </dev/null 2>/dev/null || true)
if [[ -z $hc || $hc == null ]]; then
  hc=$("${E[@]}" image inspect --format '{{if .HealthCheck}}{{json .HealthCheck.Test}}{{end}}' "$IMAGE" \
       </dev/null 2>/dev/null || true)
fi
if [[ -z $hc || $hc == null || $hc == '["NONE"]' ]]; then
  fail 3 "the image has no HEALTHCHECK (the Dockerfile declares one: was it built in docker format?)"
fi
ok=0
for _ in 1 2 3 4 5; do
  if [[ $ENGINE == podman ]]; then
    "${E[@]}" healthcheck run "$CID" </dev/null >/dev/null 2>"$TMPD/hc.err" && { ok=1; break; }
  else
    # docker has no "healthcheck run": exec the same command in the container
    mapfile -t cmd < <(python3 -c 'import json, sys; t = json.loads(sys.argv[1])
print("\n".join(t[1:] if t[0] == "CMD" else ["/bin/sh", "-c", t[1]]))' "$hc")
    "${E[@]}" exec "$CID" "${cmd[@]}" </dev/null >/dev/null 2>"$TMPD/hc.err" && { ok=1; break; }
  fi
  sleep 2
done
((ok)) || { grep -v systemd "$TMPD/hc.err" >&2 || true; show_logs; fail 3 "HEALTHCHECK failed 5 times: $hc"; }
log "HEALTHCHECK passed: $hc"
log "OK ($ENGINE, image $IMAGE)"
