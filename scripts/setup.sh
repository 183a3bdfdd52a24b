#!/usr/bin/env bash
# Idempotent set-up on a Debian/Ubuntu machine with Python 3.11: the virtual environment in
# .venv with the package and its dev tools, and with --vm the packages the vcan VM harness
# needs (QEMU, a stock kernel with the vcan module, can-utils, virtme-ng), and with --browser
# Debian's Chromium for the dashboard's browser test (driven by Playwright, from the dev extra),
# and with --docker the Docker daemon, docker-compose and mmdebstrap of the container stage
# (scripts/docker_stage.sh).
#   scripts/setup.sh [--vm] [--host-can] [--browser] [--docker]
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${HIL_VENV:-$ROOT/.venv}"
WITH_VM=0
HOST_CAN=0
BROWSER=0
DOCKER=0
for arg in "$@"; do
  case "$arg" in
    --vm) WITH_VM=1 ;;
    --host-can) HOST_CAN=1 ;;
    --browser) BROWSER=1 ;;
    --docker) DOCKER=1 ;;
    *) echo "setup.sh: unknown option $arg (use --vm, --host-can, --browser, --docker)" >&2; exit 2 ;;
  esac
done
LOG="$(mktemp -t hil-setup.XXXXXX.log)"
trap 'rm -f "$LOG"' EXIT

say() { echo "setup: $*" >&2; }
fail() { say "$*"; [[ -s "$LOG" ]] && tail -n 40 "$LOG" >&2; exit 1; }

as_root() {
  if [[ $(id -u) -eq 0 ]]; then "$@"
  elif command -v sudo >/dev/null; then sudo -n "$@"  # never prompt: CI has no terminal
  else fail "need root (or sudo) for: $*"; fi
}

APT_UPDATED=0
apt_install() {
  local missing=() pkg
  for pkg in "$@"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
  done
  [[ ${#missing[@]} -eq 0 ]] && return 0
  command -v apt-get >/dev/null || fail "missing system packages ${missing[*]} and no apt-get to install them"
  if [[ $APT_UPDATED -eq 0 ]]; then
    say "apt-get update"
    as_root apt-get update -q >>"$LOG" 2>&1 || fail "apt-get update failed"
    APT_UPDATED=1
  fi
  say "apt-get install ${missing[*]}"
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
    "${missing[@]}" >>"$LOG" 2>&1 || fail "apt-get install ${missing[*]} failed"
}

# --- Python 3.11+ -----------------------------------------------------------------------
find_python() {
  local cand
  for cand in "${PYTHON:-}" python3.11 python3.12 python3.13 python3; do
    [[ -n "$cand" ]] && command -v "$cand" >/dev/null || continue
    if "$cand" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
      echo "$cand"; return 0
    fi
  done
  return 1
}
PY="$(find_python)" || { apt_install python3.11 python3.11-venv; PY="$(find_python)"; } ||
  fail "no Python >= 3.11 found (set PYTHON=/path/to/python3.11)"

if [[ ! -x "$VENV/bin/python" ]]; then
  say "creating $VENV with $PY"
  if ! "$PY" -m venv "$VENV" >>"$LOG" 2>&1; then
    rm -rf "$VENV"
    apt_install "python$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')-venv"
    "$PY" -m venv "$VENV" >>"$LOG" 2>&1 || fail "cannot create a virtual environment with $PY"
  fi
fi

# --- the package ------------------------------------------------------------------------
# pip's configured sources and constraints (its config files and PIP_* variables, as `pip
# config list` merges them) as uv options, one a line: uv reads neither.
uv_source_args() {
  "$VENV/bin/python" -m pip config list 2>/dev/null | "$VENV/bin/python" -c '
import os, re, sys
keys = ("index-url", "extra-index-url", "find-links", "constraint")
seen = {}
for line in sys.stdin:
    m = re.fullmatch(r"(?:global|install|:env:)\.([\w-]+)=(.*)", line.strip())
    if m and m[1] in keys:
        seen[m[1]] = m[2].strip("\x27\x22")
for key in keys:
    for item in seen.get(key, "").split():
        local = "://" not in item
        if local and not os.path.exists(item):
            continue
        print(f"--{key}")
        print(item)
'
}
install_with_uv() {
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check uv >>"$LOG" 2>&1 || return 1
  [[ -x "$VENV/bin/uv" ]] || return 1
  local args=()
  mapfile -t args < <(uv_source_args)
  "$VENV/bin/uv" pip install --python "$VENV/bin/python" --compile-bytecode -q \
    --index-strategy unsafe-best-match "${args[@]}" \
    -e "$ROOT[$EXTRAS]" >>"$LOG" 2>&1 && return 0
  say "uv could not install (see below); pip installs instead"
  tail -n 5 "$LOG" >&2
  return 1
}

EXTRAS="train,mf4,ray,dev"
[[ $WITH_VM -eq 1 ]] && EXTRAS="train,mf4,ray,dev,vm"
STAMP="$VENV/.hil-installed-$EXTRAS"
if [[ ! -f "$STAMP" || "$ROOT/pyproject.toml" -nt "$STAMP" ]]; then
  say "install -e .[$EXTRAS] (uv, or pip; torch==2.13.0 is pinned; the first run takes minutes)"
  # The installer byte-compiles what it installs: keep it (PYTHONDONTWRITEBYTECODE=1 on these
  # machines stops Python from writing its own .pyc files, and without them every process
  # compiles every module it imports, again; measured: the host tests 1.5-2x slower).
  # uv where it installs: the same resolution as pip's (checked: the same versions), its
  # downloads, unpacking and byte-compiling in parallel (the whole set-up 96 s with pip,
  # 27-36 s with uv's cache warm, 74-77 s with it cold on a loaded machine). It reads no pip
  # configuration, so it is given this machine's (local wheel folders, extra indexes,
  # constraints), and like pip it takes the best match over all the indexes. pip, as
  # before, where uv is not to be had or fails.
  if install_with_uv; then :; else
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check -e "$ROOT[$EXTRAS]" \
      >>"$LOG" 2>&1 || fail "pip install failed"
  fi
  touch "$STAMP"
fi
# The project's own modules too (an editable install leaves them to Python, which here
# writes no .pyc): each hil process otherwise compiles what it imports, 0.2-0.4 s on this
# host and seconds per process in the vcan suite's emulated VM. A module edited later is
# recompiled in memory until this runs again (the stale .pyc is never used).
"$VENV/bin/python" -m compileall -q -j 0 "$ROOT/hil" "$ROOT/service" "$ROOT/sim_ecu" \
  "$ROOT/tests" "$ROOT/scripts" >>"$LOG" 2>&1 || say "warning: compileall failed (start-up stays slow)"

# --- the plant's compiled kernel ---------------------------------------------------------
# hil/sim/_plant_kernel.c as a shared library, loaded with ctypes (hil/sim/kernel.py): the
# closed-loop plant and the simulator run many times faster on it. Built again only when
# its source changed; without a C compiler the plant runs on numpy, and says so.
if ! command -v gcc >/dev/null && ! command -v cc >/dev/null; then
  ( apt_install gcc libc6-dev ) || say "warning: no C compiler: the plant runs on numpy"
fi
"$VENV/bin/python" -m hil.sim.kernel build --if-needed >>"$LOG" 2>&1 ||
  say "warning: the plant kernel did not build ($("$VENV/bin/python" -m hil.sim.kernel status 2>&1)): the plant runs on numpy"

# --- system packages for the vcan suite -------------------------------------------------
if [[ $HOST_CAN -eq 1 ]]; then
  apt_install can-utils iproute2 kmod
fi
if [[ $WITH_VM -eq 1 ]]; then
  kernel_pkg=linux-image-amd64
  if ! apt-cache show "$kernel_pkg" >/dev/null 2>&1; then
    [[ $APT_UPDATED -eq 1 ]] || { as_root apt-get update -q >>"$LOG" 2>&1; APT_UPDATED=1; }
    apt-cache show "$kernel_pkg" >/dev/null 2>&1 || kernel_pkg=linux-image-generic  # Ubuntu
  fi
  apt_install qemu-system-x86 "$kernel_pkg" kmod can-utils iproute2 busybox-static
fi
if [[ $BROWSER -eq 1 ]]; then
  # Playwright's own browser download cannot work offline: it drives this one instead.
  apt_install chromium
fi
if [[ $DOCKER -eq 1 ]]; then
  # Debian's Docker engine (dockerd, containerd, runc, docker-init) and the docker CLI;
  # compose v1 (no compose plugin is packaged for bookworm); mmdebstrap for the base image
  # where no image registry is reachable. Installing starts no daemon: the stage does.
  apt_install docker.io docker-compose mmdebstrap
fi
say "ready: $VENV"
