"""Model cards (``model.json``): reading one, and the files it names, checked by hash."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from hil.errors import InputFileError


def read_card(path: str | Path) -> dict[str, Any]:
    """The card as a dict; a missing or unreadable card is a one-line error."""
    path = Path(path)
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such model card (a model.json written by "
                             "hil train)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(f"{path}: not a model card ({exc})") from None
    if not isinstance(card, dict):
        raise InputFileError(f"{path}: not a model card (not a JSON object)")
    return card


def checked_file(card_path: str | Path, name: str, sha256: str) -> Path:
    """The file ``name`` beside the card, refused unless it exists and hashes to
    ``sha256``."""
    card_path = Path(card_path)
    path = card_path.parent / name
    if not path.is_file():
        raise InputFileError(f"{path}: named by {card_path.name} but missing")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if digest != sha256:
        raise InputFileError(f"{path}: SHA-256 {digest[:12]}… does not match its card")
    return path


def refuse_non_causal(card: dict[str, Any], card_path: str | Path, what: str) -> None:
    """One-line error when the card's features read data after t (the paper's right-hand
    buffer): such a model is for ``hil eval --protocol paper`` only, never a live bus.
    ``what`` names the refusing step (e.g. "hil export")."""
    from hil.model.features import FeatureConfig

    try:
        features = FeatureConfig.from_dict(card["features"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputFileError(f"{card_path}: the card's features do not read ({exc})") from None
    if not features.causal or card.get("causal") is False:
        reason = features.non_causal_reason() or "its card says it is not causal"
        raise InputFileError(f"{card_path}: {what} refuses a NON-CAUSAL model: {reason}")
