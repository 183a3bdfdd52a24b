"""Open a dataset built by :func:`hil.dataset.build.build_dataset`, memory-mapped."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import InputFileError

_ARRAYS = ("signals", "truth", "targets", "valid", "transient", "run_offsets",
           "train_index", "val_index")


@dataclass
class Dataset:
    path: Path
    manifest: dict[str, Any]
    signals: np.ndarray
    truth: np.ndarray
    targets: np.ndarray
    valid: np.ndarray
    transient: np.ndarray
    run_offsets: np.ndarray
    train_index: np.ndarray
    val_index: np.ndarray

    @classmethod
    def open(cls, path: str | Path) -> Dataset:
        from hil.dataset.build import FORMAT_VERSION

        folder = Path(path)
        manifest_path = folder / "manifest.json"
        if not manifest_path.is_file():
            raise InputFileError(f"{folder}: not a dataset (no manifest.json)")
        try:
            manifest = json.loads(manifest_path.read_text())
        except json.JSONDecodeError as exc:
            raise InputFileError(f"{manifest_path}: {exc}") from None
        if manifest.get("format_version") != FORMAT_VERSION:
            raise InputFileError(f"{manifest_path}: dataset format "
                                 f"{manifest.get('format_version')}, expected {FORMAT_VERSION}")
        arrays = {}
        for name in _ARRAYS:
            file = folder / f"{name}.npy"
            if not file.is_file():
                raise InputFileError(f"{folder}: dataset lacks {file.name}")
            arrays[name] = np.load(file, mmap_mode="r")
        return cls(path=folder, manifest=manifest, **arrays)

    @property
    def n_runs(self) -> int:
        return len(self.run_offsets) - 1

    def run_of(self, rows: np.ndarray) -> np.ndarray:
        """Run number of each global row."""
        return np.searchsorted(self.run_offsets, rows, side="right") - 1

    def split_runs(self, split: str) -> list[int]:
        return [r["index"] for r in self.manifest["runs"] if r["split"] == split]

    def all_valid_rows(self, split: str) -> np.ndarray:
        """Every valid row of a split's runs, unbalanced. ``val_index`` keeps all transient
        rows but only a tenth of the steady ones, which biases metrics towards shocks;
        evaluate on these rows when the whole drive should count."""
        rows = [np.arange(self.run_offsets[r], self.run_offsets[r + 1])
                for r in self.split_runs(split)]
        all_rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        return all_rows[self.valid[all_rows]]

    def run_slice(self, run: int) -> slice:
        return slice(int(self.run_offsets[run]), int(self.run_offsets[run + 1]))
