"""The TOML files shipped in ``hil/sim/<folder>/``, found by name or by path."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from hil.errors import InputFileError


def builtin_names(folder: str) -> list[str]:
    """Names (without ``.toml``) of the files shipped in ``hil/sim/<folder>``."""
    root = resources.files("hil.sim") / folder
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def resolve(name_or_path: str | Path, folder: str, noun: str) -> Path:
    """A built-in name, else a path to an existing file; a one-line error otherwise."""
    text = str(name_or_path)
    builtin = builtin_names(folder)
    if text in builtin:
        return Path(str(resources.files("hil.sim") / folder / f"{text}.toml"))
    path = Path(text)
    if not path.is_file():
        raise InputFileError(
            f"{text}: no such {noun} file or built-in {noun} (built-in: {', '.join(builtin)})"
        )
    return path
