"""Reading the hand-written TOML files (vehicles, scenarios, training configs)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from hil.errors import InputFileError


def read_toml(path: Path, what: str = "file") -> dict[str, Any]:
    """Parse a TOML file; every failure is one :class:`InputFileError` naming the file
    (and, for syntax errors, the line and column TOML reports)."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such {what}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"{path}: {exc}") from None
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise InputFileError(f"{path}: {exc.strerror}") from None
