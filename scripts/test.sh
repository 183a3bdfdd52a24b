#!/usr/bin/env bash
# The whole test suite from a fresh clone: set-up, lint, the host tests, and the vcan suite on
# a real SocketCAN, directly where this kernel has CAN, otherwise inside a VM
# (scripts/vcan_vm.py), then the container stage (scripts/docker_stage.sh: a Docker daemon
# of its own, the image built, its containers run). Prints the time split and a closing line
# with the totals.
#   HIL_VCAN=auto|host|vm|off   where to run the vcan suite (default auto; off is refused in CI)
#   HIL_DOCKER=auto|on|off      the container stage (default auto: on where apt-get can install
#                               Docker or dockerd is there; off is refused in CI)
#   HIL_TEST_WORKERS=N          pytest-xdist workers for the host tests (default 2; 1: serial)
#   extra arguments go to the host pytest run, e.g. scripts/test.sh -k codec
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${HIL_VENV:-$ROOT/.venv}"
OUT="$ROOT/.vcan-out"
mkdir -p "$OUT"
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

host_has_can() {
  python3 -c 'import socket; socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)' \
    2>/dev/null
}

MODE="${HIL_VCAN:-auto}"
if [[ "$MODE" == auto ]]; then
  if host_has_can; then MODE=host; else MODE=vm; fi
fi
case "$MODE" in
  host) SETUP_ARGS=(--host-can --browser) ;;
  vm) SETUP_ARGS=(--vm --browser) ;;
  off)
    SETUP_ARGS=(--browser)
    if [[ "${CI:-}" == true ]]; then echo "test.sh: HIL_VCAN=off is not allowed in CI" >&2; exit 2; fi ;;
  *) echo "test.sh: HIL_VCAN must be auto, host, vm or off (got $MODE)" >&2; exit 2 ;;
esac

DOCKER="${HIL_DOCKER:-auto}"
if [[ "$DOCKER" == auto ]]; then
  if command -v dockerd >/dev/null || command -v apt-get >/dev/null; then DOCKER=on; else
    DOCKER=off; echo "test.sh: no dockerd and no apt-get to install it: the container stage is skipped" >&2
  fi
fi
case "$DOCKER" in
  on) SETUP_ARGS+=(--docker) ;;
  off) if [[ "${CI:-}" == true ]]; then echo "test.sh: the container stage cannot be skipped in CI (HIL_DOCKER=off or no Docker)" >&2; exit 2; fi ;;
  *) echo "test.sh: HIL_DOCKER must be auto, on or off (got $DOCKER)" >&2; exit 2 ;;
esac

t=$(now)
"$ROOT/scripts/setup.sh" "${SETUP_ARGS[@]}" || exit 1
T_SETUP=$(since "$t")

STATUS=0
WORKERS="${HIL_TEST_WORKERS:-2}"
T_START=$(now)
t=$(now)
echo "== lint: ruff check"
"$VENV/bin/ruff" check . || STATUS=1
echo "== host tests ($WORKERS workers; a test file stays on one worker)"
XDIST=()
THREADS=()
# A worker per core, and one compute thread per worker: torch's and OpenMP's default of a
# thread per core (spinning while they wait) starved the other worker's real-time tests.
[[ "$WORKERS" -gt 1 ]] && XDIST=(-n "$WORKERS" --dist loadfile) && THREADS=(OMP_NUM_THREADS=1 MKL_NUM_THREADS=1)
env "${THREADS[@]}" HIL_REQUIRE_BROWSER=1 "$VENV/bin/python" -m pytest -m "not vcan and not docker" "${XDIST[@]}" \
  --junitxml="$OUT/host-junit.xml" -o junit_logging=system-out -q "$@" || STATUS=1
T_HOST=$(since "$t")

T_BOOT=0; T_VCAN=0; VCAN_WHERE="$MODE"
if [[ "$MODE" == host ]]; then
  echo "== vcan tests on this host's SocketCAN"
  t=$(now)
  as_root() { if [[ $(id -u) -eq 0 ]]; then "$@"; else sudo -n "$@"; fi; }
  if [[ ! -e /sys/class/net/vcan0 ]]; then
    { as_root modprobe vcan && as_root ip link add dev vcan0 type vcan; } ||
      { echo "test.sh: cannot create vcan0 (needs root or passwordless sudo)" >&2; STATUS=1; }
  fi
  as_root ip link set up vcan0 || { echo "test.sh: cannot bring vcan0 up" >&2; STATUS=1; }
  HIL_REQUIRE_VCAN=1 "$VENV/bin/python" -m pytest tests/vcan -m vcan -v \
    --junitxml="$OUT/vcan-junit.xml" || STATUS=1
  T_VCAN=$(since "$t")
elif [[ "$MODE" == vm ]]; then
  # After the host tests, not beside them: at any priority the emulation either starves
  # (nice 19: its tests time out) or loads the host's real-time tests. Nor the host tests
  # that are not real-time beside it at nice 19, though the emulation uses some 1.2 of the 2
  # cores: measured once, its tests took 694 s against 421 s alone, and the nice-19 ones
  # had not finished when it had (2026-12-25).
  # Beside it, at idle priority: the container stage's host-side preparation (the wheelhouse
  # and the base's root file system: mostly downloads and unpacking, no daemon, no
  # container), which the emulation's real-time-tolerant tests can bear.
  PREP_PID=""
  rm -f "$OUT/docker-base.tar" "$OUT/docker-prepare.json"
  if [[ "$DOCKER" == on ]]; then
    nice -n 19 "$ROOT/scripts/docker_stage.sh" --out "$OUT" --prepare >"$OUT/docker-prepare.log" 2>&1 &
    PREP_PID=$!
  fi
  echo "== vcan tests inside a VM (this kernel has no SocketCAN)"
  "$VENV/bin/python" "$ROOT/scripts/vcan_vm.py" --out "$OUT/vm" || STATUS=1
  [[ -f "$OUT/vm/vcan-junit.xml" ]] && cp "$OUT/vm/vcan-junit.xml" "$OUT/vcan-junit.xml"
  if [[ -f "$OUT/vm/vcan-timing.json" ]]; then
    read -r T_BOOT T_VCAN < <("$VENV/bin/python" -c 'import json,sys; d=json.load(open(sys.argv[1])); print(d["vm_boot_s"], d["vcan_tests_s"])' "$OUT/vm/vcan-timing.json")
    VCAN_WHERE="VM ($("$VENV/bin/python" -c 'import json,sys; print(json.load(open(sys.argv[1]))["kernel"])' "$OUT/vm/vcan-timing.json"))"
  fi
  if [[ -n "$PREP_PID" ]]; then
    t=$(now)
    wait "$PREP_PID" || { echo "test.sh: the container stage's preparation failed (the stage makes its base itself):" >&2; tail -n 5 "$OUT/docker-prepare.log" >&2; }
    echo "== container stage prepared beside the VM ($(since "$t") s waited for it after the VM)"
  fi
fi
# After the host tests, not beside them (its containers run real-time nodes, and so do the
# host tests); after the VM stage too, whose emulation takes both cores.
T_DOCKER=0
rm -f "$OUT/docker-junit.xml" "$OUT/docker-timing.json"
[[ "$MODE" == vm ]] || rm -f "$OUT/docker-base.tar" "$OUT/docker-prepare.json"
if [[ "$DOCKER" == on ]]; then
  echo "== container stage: dockerd, the image built, its containers run"
  t=$(now)
  "$ROOT/scripts/docker_stage.sh" --out "$OUT" || STATUS=1
  T_DOCKER=$(since "$t")
fi
T_TESTS=$(since "$T_START")

"$VENV/bin/python" - "$OUT" "$MODE" "$VCAN_WHERE" "$T_SETUP" "$T_HOST" "$T_BOOT" "$T_VCAN" "$STATUS" "$T_TESTS" "$DOCKER" "$T_DOCKER" <<'PY'
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

out, mode, where, t_setup, t_host, t_boot, t_vcan, status, t_tests, docker, t_docker = sys.argv[1:]

def counts(path):
    if not path.exists():
        return None
    root = ET.parse(path).getroot()
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    c = {k: sum(int(s.get(k, 0)) for s in suites) for k in ("tests", "failures", "errors", "skipped")}
    c["passed"] = c["tests"] - c["failures"] - c["errors"] - c["skipped"]
    return c

def failed_cases(path):
    """`file::test: first line of the failure` for each failed or erroring case."""
    if not path.exists():
        return []
    lines = []
    for case in ET.parse(path).getroot().iter("testcase"):
        for bad in list(case.findall("failure")) + list(case.findall("error")):
            where = case.get("classname", "").replace(".", "/") + ".py::" + case.get("name", "")
            message = (bad.get("message") or "").strip().splitlines()
            lines.append(f"  FAILED {where}: {message[0][:300] if message else bad.tag}")
    return lines

host = counts(Path(out) / "host-junit.xml") or dict(tests=0, passed=0, failures=0, errors=1, skipped=0)
vcan = counts(Path(out) / "vcan-junit.xml") if mode != "off" else None
dock = counts(Path(out) / "docker-junit.xml") if docker == "on" else None
timing_path = Path(out) / "docker-timing.json"
timing = json.loads(timing_path.read_text()) if timing_path.exists() else {}
prepare_path = Path(out) / "docker-prepare.json"
prepared = json.loads(prepare_path.read_text()) if prepare_path.exists() else {}
beside = (f"; wheelhouse + base {prepared['prepare_s']} s beside the VM, not counted"
          if prepared else "")
split = (f" (daemon {timing.get('daemon_start_s', 0)} s, base + wheelhouse "
         f"{timing.get('base_and_wheels_s', 0)} s, build {timing.get('build_s', 0)} s, "
         f"tests {timing.get('tests_s', 0)} s{beside})") if timing else ""
print()
print(f"time: set-up {t_setup} s, host tests {t_host} s, VM boot {t_boot} s, vcan tests {t_vcan} s, "
      f"containers {t_docker} s{split} ({t_tests} s from the first test to the last)")
print(f"host tests: {host['passed']} passed, {host['failures'] + host['errors']} failed, {host['skipped']} skipped")
if mode == "off":
    print("vcan tests: not run (HIL_VCAN=off)")
elif vcan is None:
    print(f"vcan tests: no report from the {where} run")
else:
    print(f"vcan tests ({where}): {vcan['tests']} ran, {vcan['passed']} passed, "
          f"{vcan['failures'] + vcan['errors']} failed, {vcan['skipped']} skipped")
if docker != "on":
    print("container tests: not run (HIL_DOCKER=off)")
elif dock is None:
    print("container tests: no report (the stage failed before its tests)")
else:
    size = f", image {timing['image_mb']} MB" if timing.get("image_mb") else ""
    print(f"container tests: {dock['tests']} ran, {dock['passed']} passed, "
          f"{dock['failures'] + dock['errors']} failed, {dock['skipped']} skipped{size}")
for name in ("host-junit.xml", "vcan-junit.xml", "docker-junit.xml"):
    for line in failed_cases(Path(out) / name):
        print(line)
all_ = [c for c in (host, vcan, dock) if c]
passed = sum(c["passed"] for c in all_)
failed = sum(c["failures"] + c["errors"] for c in all_)
skipped = sum(c["skipped"] for c in all_)
if mode != "off" and (vcan is None or vcan["tests"] == 0):
    failed += 1
if docker == "on" and (dock is None or dock["tests"] == 0 or dock["skipped"]):
    failed += 1  # a container stage that ran no test, or skipped one, has failed
print(f"total: {passed} passed, {failed} failed, {skipped} skipped")
sys.exit(1 if failed or status != "0" else 0)
PY
SUMMARY=$?
[[ $STATUS -eq 0 ]] && STATUS=$SUMMARY
exit $STATUS
