#!/usr/bin/env bash
# Run host tests several times in a row beside one busy loop pinned to a core: the check that
# a real-time test tolerates what it does not test (a loaded machine). Stops at the first
# failing run and says which.
#   scripts/beside_busy_loop.sh [-n RUNS] [-c CPU] [-- PYTEST_ARGS]
#   default: 10 runs, the loop on CPU 1, the tests marked realtime (-m realtime)
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${HIL_VENV:-$ROOT/.venv}"
RUNS=10
CPU=1
while [[ $# -gt 0 ]]; do
  case "$1" in
    -n) RUNS="$2"; shift 2 ;;
    -c) CPU="$2"; shift 2 ;;
    --) shift; break ;;
    *) echo "beside_busy_loop.sh: unknown option $1 (use -n RUNS, -c CPU, -- PYTEST_ARGS)" >&2; exit 2 ;;
  esac
done
ARGS=("$@")
[[ ${#ARGS[@]} -eq 0 ]] && ARGS=(-m "realtime and not vcan")
cd "$ROOT"
taskset -c "$CPU" bash -c 'while :; do :; done' &
BUSY=$!
trap 'kill "$BUSY" 2>/dev/null' EXIT
echo "busy loop: pid $BUSY on CPU $CPU; $RUNS runs of: pytest ${ARGS[*]}"
for ((i = 1; i <= RUNS; i++)); do
  start=$(date +%s)
  if ! "$VENV/bin/python" -m pytest -q -p no:cacheprovider "${ARGS[@]}"; then
    echo "beside_busy_loop.sh: run $i of $RUNS failed" >&2
    exit 1
  fi
  echo "run $i of $RUNS passed in $(( $(date +%s) - start )) s"
done
echo "all $RUNS runs passed beside the busy loop"
