#!/usr/bin/env bash
# The main job, from a fresh clone: set up, then run `hil demo` (extra arguments go to it).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup.sh"
exec "${HIL_VENV:-$ROOT/.venv}/bin/hil" demo "$@"
