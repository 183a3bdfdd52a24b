"""The model the daemon loads by default (``model.json`` + ``model.pt`` + ``model.onnx``).

Reproduce it with ``hil dataset --out data/train-quiet --steady-keep 0.2 --quiet-runs 24``
and ``hil train configs/pigcnn-level.toml``
(docs/model.md has the figures of the shipped one); its reference run is
:mod:`hil.model.reference`, outside the daemon's import path.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from hil.errors import HilError


def default_model_card() -> Path:
    card = Path(str(resources.files("hil.model.bundled") / "model.json"))
    if not card.is_file():
        raise HilError(f"no bundled model at {card} (train one: hil train "
                       "configs/pigcnn-level.toml)")
    return card


def default_ridge() -> Path:
    """The bundled ridge baseline (hil.model.ridge), fitted on development roads only."""
    path = Path(str(resources.files("hil.model.bundled") / "ridge.json"))
    if not path.is_file():
        raise HilError(f"no bundled ridge baseline at {path} (fit one: hil eval --fit-ridge "
                       "FILE)")
    return path


def default_paper_ridge() -> Path:
    """The bundled NON-CAUSAL ridge of ``hil eval --protocol paper``: the ridge on the
    paper's 0.5 s right-hand-buffer features, fitted on development roads only."""
    path = Path(str(resources.files("hil.model.bundled") / "ridge-paper.json"))
    if not path.is_file():
        raise HilError(f"no bundled non-causal ridge at {path} (fit one: hil eval --protocol "
                       "paper --fit-paper-ridge FILE)")
    return path
