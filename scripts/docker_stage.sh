#!/usr/bin/env bash
# The container stage of scripts/test.sh: a Docker daemon of its own (started here, stopped
# at the end, its data in a temporary folder, no bridge: every container on the host
# network), the base image and the wheelhouse (scripts/docker_base.sh), one build of
# docker/Dockerfile, and the tests marked `docker` against that image.
#   scripts/docker_stage.sh [--out DIR] [--prepare] [pytest arguments]
#   --prepare: only what needs no daemon, the wheelhouse and the base's root file system as
#     DIR/docker-base.tar (scripts/test.sh runs it beside the VM stage); a later run without
#     it imports that file instead of making the base again.
#   DOCKER_HOST set and answering: that daemon is used (and left running) instead.
# Writes DIR/docker-junit.xml and DIR/docker-timing.json (seconds per step, image size).
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${HIL_VENV:-$ROOT/.venv}"
OUT="$ROOT/.vcan-out"
PREPARE=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --out) OUT="$2"; shift 2 ;;
    --prepare) PREPARE=1; shift ;;
    *) break ;;
  esac
done
mkdir -p "$OUT"
BASE_TAR="$OUT/docker-base.tar"
IMAGE="${HIL_DOCKER_IMAGE:-pigcnn-hil}"
BASE="${HIL_DOCKER_BASE:-pigcnn-hil-base:bookworm}"
export HIL_DOCKER_IMAGE="$IMAGE" HIL_DOCKER_BASE="$BASE" HIL_VENV="$VENV"
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
say() { echo "docker_stage: $*" >&2; }

if [[ $PREPARE -eq 1 ]]; then
  t=$(now)
  rm -f "$BASE_TAR" "$OUT/docker-prepare.json"
  "$ROOT/scripts/docker_base.sh" --tar "$BASE_TAR" || { rm -f "$BASE_TAR"; exit 1; }
  echo "{\"prepare_s\": $(since "$t")}" >"$OUT/docker-prepare.json"
  exit 0
fi

T_DAEMON=0; T_PREP=0; T_BUILD=0; T_TESTS=0; SIZE_MB=0; STATUS=0
DOCKERD_PID=""
DATA=""
TMPFS=0
running() {  # alive and not a zombie
  local state
  state="$(awk '{ print $3 }' "/proc/$1/stat" 2>/dev/null)" || return 1
  [[ -n "$state" && "$state" != Z ]]
}
stop_daemon() {
  [[ -n "$DOCKERD_PID" ]] || return 0
  # Containers a failed test left behind, then the daemon itself (SIGTERM: it stops them
  # and unmounts its layers).
  local t0
  t0=$(now)
  docker ps -aq 2>/dev/null | xargs -r docker rm -f >/dev/null 2>&1
  kill -TERM "$DOCKERD_PID" 2>/dev/null
  # Until it has exited (a zombie, as our child, until waited for), 30 s at most.
  for _ in $(seq 1 300); do running "$DOCKERD_PID" || break; sleep 0.1; done
  running "$DOCKERD_PID" && { say "dockerd did not stop within 30 s: SIGKILL"; kill -KILL "$DOCKERD_PID"; }
  wait "$DOCKERD_PID" 2>/dev/null
  DOCKERD_PID=""
  local stopped_s
  stopped_s=$(since "$t0")
  t0=$(now)
  if [[ -n "$DATA" ]]; then
    grep -o " $DATA/[^ ]*" /proc/mounts | sort -r | xargs -r -n1 umount -l 2>/dev/null
    if [[ $TMPFS -eq 1 ]] && umount "$DATA"; then rmdir "$DATA"; else rm -rf "$DATA"; fi
  fi
  say "dockerd stopped in $stopped_s s, its data removed in $(since "$t0") s"
}
trap stop_daemon EXIT

t=$(now)
if [[ -n "${DOCKER_HOST:-}" ]] && docker info >/dev/null 2>&1; then
  say "using the daemon at $DOCKER_HOST"
else
  command -v dockerd >/dev/null || { say "no dockerd (scripts/setup.sh --docker installs docker.io)"; exit 1; }
  [[ $(id -u) -eq 0 ]] || { say "starting dockerd needs root"; exit 1; }
  # A short path: containerd's sockets live under the exec root (108 bytes at most).
  DATA="$(mktemp -d /tmp/hil-dk.XXXXXX)"
  # Its layers in memory (1-2 GB of the machine's 24): on this disk (ext4 with online
  # discard) removing them afterwards took 50 s; unmounting takes none.
  if mount -t tmpfs -o size=8g,mode=0711 hil-docker "$DATA"; then TMPFS=1; else
    say "no tmpfs for the daemon's data: on disk, in $DATA"
  fi
  export DOCKER_HOST="unix://$DATA/docker.sock"
  dockerd --data-root "$DATA/root" --exec-root "$DATA/exec" --pidfile "$DATA/docker.pid" \
    -H "$DOCKER_HOST" --bridge=none --iptables=false --ip6tables=false \
    >"$OUT/dockerd.log" 2>&1 &
  DOCKERD_PID=$!
  for _ in $(seq 1 120); do
    docker info >/dev/null 2>&1 && break
    kill -0 "$DOCKERD_PID" 2>/dev/null || break
    sleep 0.5
  done
  if ! docker info >/dev/null 2>&1; then
    say "dockerd did not start ($OUT/dockerd.log):"; tail -n 5 "$OUT/dockerd.log" >&2; exit 1
  fi
  say "dockerd $(docker info --format '{{.ServerVersion}}, {{.Driver}}') at $DOCKER_HOST"
fi
T_DAEMON=$(since "$t")

t=$(now)
if [[ -s "$BASE_TAR" ]]; then  # prepared (--prepare): the wheelhouse is there too
  "$ROOT/scripts/docker_base.sh" --from-tar "$BASE_TAR" || STATUS=1
else
  "$ROOT/scripts/docker_base.sh" || STATUS=1
fi
rm -f "$BASE_TAR"
T_PREP=$(since "$t")

if [[ $STATUS -eq 0 ]]; then
  t=$(now)
  say "docker build -f docker/Dockerfile -t $IMAGE (BASE=$BASE)"
  # The legacy builder (no buildx here): the same Dockerfile either way.
  DOCKER_BUILDKIT=0 docker build --network host --build-arg "BASE=$BASE" \
    -f docker/Dockerfile -t "$IMAGE" . >"$OUT/docker-build.log" 2>&1 ||
    { say "docker build failed ($OUT/docker-build.log):"; tail -n 30 "$OUT/docker-build.log" >&2; STATUS=1; }
  T_BUILD=$(since "$t")
  SIZE_MB=$(docker image inspect -f '{{.Size}}' "$IMAGE" 2>/dev/null | awk '{ printf "%.0f", $1 / 1e6 }')
  say "image $IMAGE: ${SIZE_MB:-?} MB, built in $T_BUILD s"
fi

if [[ $STATUS -eq 0 ]]; then
  t=$(now)
  HIL_REQUIRE_DOCKER=1 "$VENV/bin/python" -m pytest tests/test_docker_run.py -m docker -v \
    -p no:cacheprovider --junitxml="$OUT/docker-junit.xml" "$@" || STATUS=1
  T_TESTS=$(since "$t")
fi

t=$(now)
stop_daemon
T_STOP=$(since "$t")
cat >"$OUT/docker-timing.json" <<EOF
{"daemon_start_s": $T_DAEMON, "base_and_wheels_s": $T_PREP, "build_s": $T_BUILD,
 "tests_s": $T_TESTS, "daemon_stop_s": $T_STOP, "image_mb": ${SIZE_MB:-0}}
EOF
say "dockerd start $T_DAEMON s, base + wheelhouse $T_PREP s, build $T_BUILD s, tests $T_TESTS s, stop $T_STOP s"
exit $STATUS
