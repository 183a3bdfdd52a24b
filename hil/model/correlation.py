"""Pearson R per channel, in numpy alone: the offline scores need it without importing the
training code (and torch with it: 200 MB of a streamed trace evaluation's memory)."""

from __future__ import annotations

import numpy as np


def pearson_per_channel(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Pearson R of each of the 12 channels (columns)."""
    p = pred - pred.mean(axis=0)
    t = target - target.mean(axis=0)
    denom = np.sqrt((p**2).sum(axis=0) * (t**2).sum(axis=0))
    return np.where(denom > 0, (p * t).sum(axis=0) / np.maximum(denom, 1e-30), np.nan)
