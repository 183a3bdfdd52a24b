#!/usr/bin/env bash
# What docker/Dockerfile needs where no image registry (and no PyPI from inside a container)
# can be reached: a Debian bookworm base image made from Debian's package archive (with
# mmdebstrap, or debootstrap where that is missing), with Python 3.11 and can-utils in it,
# and the runtime's wheels made on the host.
#   scripts/docker_base.sh [--wheels-only | --base-only] [--tar FILE | --from-tar FILE] [--force]
#   then: docker build --network host --build-arg BASE=pigcnn-hil-base:bookworm \
#           -f docker/Dockerfile -t pigcnn-hil .
#   --tar FILE        write the base's root file system to FILE, import nothing (no daemon needed)
#   --from-tar FILE   import FILE (made with --tar) as the base image
#   HIL_DOCKER_BASE      the base image's name (default pigcnn-hil-base:bookworm)
#   HIL_DEBIAN_MIRROR    Debian's archive (default http://deb.debian.org/debian)
#   HIL_VENV             the host's Python 3.11 environment pip runs from (default .venv)
# An existing base image is kept unless --force; the wheelhouse (docker/wheels) is made anew.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${HIL_VENV:-$ROOT/.venv}"
BASE="${HIL_DOCKER_BASE:-pigcnn-hil-base:bookworm}"
MIRROR="${HIL_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
WHEELS="$ROOT/docker/wheels"
DO_BASE=1
DO_WHEELS=1
FORCE=0
TAR_OUT=""
TAR_IN=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --base-only) DO_WHEELS=0 ;;
    --wheels-only) DO_BASE=0 ;;
    --force) FORCE=1 ;;
    --tar) TAR_OUT="${2:?--tar needs a file}"; shift ;;
    --from-tar) TAR_IN="${2:?--from-tar needs a file}"; DO_WHEELS=0; shift ;;
    *) echo "docker_base.sh: unknown option $1 (use --base-only, --wheels-only, --tar FILE, --from-tar FILE, --force)" >&2; exit 2 ;;
  esac
  shift
done
say() { echo "docker_base: $*" >&2; }
fail() { say "$*"; exit 1; }
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
TMP="$(mktemp -d -t hil-base.XXXXXX)"
trap 'rm -rf "$TMP"' EXIT

if [[ $DO_WHEELS -eq 1 ]]; then
  t=$(now)
  PY="$VENV/bin/python"
  [[ -x "$PY" ]] || fail "no Python environment at $VENV (scripts/setup.sh makes it)"
  # The wheels are for the image's Python: bookworm's python3 is 3.11, and so must this be.
  "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' ||
    fail "$PY is not Python 3.11, the base image's: its wheels would not install there"
  find "$WHEELS" -maxdepth 1 -name '*.whl' -delete
  # The package's runtime dependencies (pyproject's, no extras), and setuptools for
  # building the package inside the image without an index. The package itself is built
  # there, from the sources the build copies.
  "$PY" -c 'import sys, tomllib; print("\n".join(tomllib.load(open(sys.argv[1], "rb"))["project"]["dependencies"]))' \
    "$ROOT/pyproject.toml" >"$TMP/requirements.txt" || fail "cannot read $ROOT/pyproject.toml"
  "$PY" -m pip wheel -q --disable-pip-version-check --wheel-dir "$WHEELS" \
    -r "$TMP/requirements.txt" 'setuptools>=68' \
    2> >(grep -v "is ignored: it is neither a file nor a directory" >&2) || fail "pip wheel failed"
  say "wheelhouse: $(find "$WHEELS" -name '*.whl' | wc -l) wheels, $(du -sm "$WHEELS" | cut -f1) MB in $(since "$t") s"
fi

# The base's root file system as a tar file at $1.
make_rootfs_tar() {
  local out="$1" log="$TMP/rootfs.log"
  [[ $(id -u) -eq 0 ]] || fail "building a root file system needs root"
  # python3-venv: the image's build makes a virtual environment (pip from ensurepip).
  local packages=python3,python3-venv,can-utils,iproute2
  if command -v mmdebstrap >/dev/null; then
    # mmdebstrap (29-33 s here, against debootstrap's 110 s on the same busy machine),
    # without documentation, manual pages and translations, and without apt's package
    # lists (apt-get update fetches them again).
    say "mmdebstrap bookworm from $MIRROR"
    mmdebstrap --variant=minbase --include="$packages" \
      --aptopt='APT::Install-Recommends "false"' \
      --hook-dir=/usr/share/mmdebstrap/hooks/merged-usr \
      --dpkgopt='path-exclude=/usr/share/doc/*' --dpkgopt='path-exclude=/usr/share/man/*' \
      --dpkgopt='path-exclude=/usr/share/info/*' --dpkgopt='path-exclude=/usr/share/locale/*' \
      bookworm "$out" "$MIRROR" >"$log" 2>&1 || { tail -n 20 "$log" >&2; fail "mmdebstrap failed"; }
  else
    command -v debootstrap >/dev/null || fail "no mmdebstrap or debootstrap (apt-get install mmdebstrap)"
    local rootfs="$TMP/rootfs"
    say "debootstrap bookworm from $MIRROR"
    debootstrap --variant=minbase --include="$packages" bookworm "$rootfs" "$MIRROR" \
      >"$log" 2>&1 || { tail -n 20 "$log" >&2; fail "debootstrap failed"; }
    # What an image does not need: package lists and caches, documentation, manual pages
    # and translations.
    rm -rf "$rootfs"/var/cache/apt/* "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/log/* \
      "$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* \
      "$rootfs"/usr/share/locale/*
    tar -C "$rootfs" -c -f "$out" . || fail "tar of the root file system failed"
    rm -rf "$rootfs"
  fi
}

if [[ $DO_BASE -eq 1 ]]; then
  t=$(now)
  if [[ -n "$TAR_OUT" ]]; then
    make_rootfs_tar "$TAR_OUT"
    say "base root file system $TAR_OUT: $(du -m "$TAR_OUT" | cut -f1) MB in $(since "$t") s"
    exit 0
  fi
  command -v docker >/dev/null || fail "no docker command"
  if [[ $FORCE -eq 0 ]] && docker image inspect "$BASE" >/dev/null 2>&1; then
    say "base image $BASE is there (--force makes it anew)"
    exit 0
  fi
  tar_file="$TAR_IN"
  if [[ -z "$tar_file" ]]; then
    tar_file="$TMP/rootfs.tar"
    make_rootfs_tar "$tar_file"
  fi
  docker import --change 'CMD ["/bin/bash"]' "$tar_file" "$BASE" >/dev/null ||
    fail "docker import $tar_file failed"
  say "base image $BASE: $(docker image inspect -f '{{.Size}}' "$BASE" | awk '{ printf "%.0f", $1 / 1e6 }') MB in $(since "$t") s"
fi
