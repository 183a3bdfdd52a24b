"""Another ``hil`` subcommand as a child process, running this very ``hil``.

``python -m hil`` puts the working folder first on the import path, so a folder named
``hil`` there (``hil export --out hil/model/bundled`` outside the repository makes one)
would shadow the package. Children run with ``-P`` (no such entry) and find the package
that the parent imported through ``PYTHONPATH`` instead.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path

import hil

PACKAGE_ROOT = str(Path(hil.__file__).resolve().parents[1])


def hil_argv(*args: str) -> list[str]:
    return [sys.executable, "-P", "-m", "hil", *args]


def hil_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) with the package first on the path."""
    env = dict(os.environ if base is None else base)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (PACKAGE_ROOT, env.get("PYTHONPATH")) if p)
    return env
