"""The four frequency bands, the three modes, and the dB encoding used on the bus.

The bands are the DBC's: their edges come from the energy signals' names
(``Heave_0_3Hz_dB``: 0-3 Hz) and the dB range from their scaling, both through
:mod:`hil.canbus.bus_facts`. Energies are SI units² (see ``MODE_ENERGY_UNITS``); the bus
carries ``10·log10(E)`` in dB over ``DB_MIN … DB_MAX``.
"""

from __future__ import annotations

import numpy as np

from hil.canbus.bus_facts import BAND_EDGES_HZ, DB_MAX, DB_MIN
from hil.drive import MODES

__all__ = [
    "BANDS_HZ",
    "ENERGY_FLOOR",
    "MODES",
    "MODE_ENERGY_UNITS",
    "MODE_UNITS",
    "band_index",
    "db_to_energy",
    "energy_to_db",
    "saturates_dbc",
]

#: Band edges [lo, hi) in Hz (the DBC's bands); the last band is closed at its top (20 Hz).
#: Band 0 starts at the CWT's ``f_min_hz`` in practice (nothing below it is analysed).
BANDS_HZ: tuple[tuple[float, float], ...] = BAND_EDGES_HZ

#: Signal units of each mode channel of ``DriveRecord.modes()``.
MODE_UNITS: dict[str, str] = {"heave": "m/s^2", "pitch": "rad/s", "roll": "rad/s"}
#: Units of the band energy (a mean power) of each mode.
MODE_ENERGY_UNITS: dict[str, str] = {"heave": "m^2/s^4", "pitch": "rad^2/s^2", "roll": "rad^2/s^2"}

#: Energies at or below this map to the bus's ``DB_MIN`` (10·log10(1e-10) = -100 dB).
ENERGY_FLOOR = 10.0 ** (DB_MIN / 10.0)


def band_index(freq_hz: np.ndarray | float) -> np.ndarray:
    """Index of the band containing each frequency, -1 outside 0…20 Hz.

    Bands are half-open [lo, hi) except the last, which includes 20 Hz.
    """
    f = np.asarray(freq_hz, dtype=float)
    out = np.full(f.shape, -1, dtype=int)
    for b, (lo, hi) in enumerate(BANDS_HZ):
        last = b == len(BANDS_HZ) - 1
        inside = (f >= lo) & ((f <= hi) if last else (f < hi))
        out[inside] = b
    return out


def energy_to_db(energy: np.ndarray | float) -> np.ndarray:
    """``10·log10(E)`` with E ≤ ``ENERGY_FLOOR`` (including 0) mapped to -100 dB.

    NaN stays NaN; values above the bus range are not clipped (see :func:`saturates_dbc`).
    """
    e = np.asarray(energy)
    dtype = e.dtype if np.issubdtype(e.dtype, np.floating) else np.float64
    e = e.astype(dtype, copy=False)
    with np.errstate(invalid="ignore"):
        floored = np.where(e <= ENERGY_FLOOR, dtype.type(ENERGY_FLOOR), e)
    return (10.0 * np.log10(floored)).astype(dtype, copy=False)


def db_to_energy(db: np.ndarray | float) -> np.ndarray:
    """Inverse of :func:`energy_to_db`: ``10**(dB/10)``; -100 dB reads back as 1e-10."""
    d = np.asarray(db)
    dtype = d.dtype if np.issubdtype(d.dtype, np.floating) else np.float64
    d = np.maximum(d.astype(dtype, copy=False), dtype.type(DB_MIN))
    return np.power(dtype.type(10.0), d / dtype.type(10.0))


def saturates_dbc(db: np.ndarray | float) -> np.ndarray:
    """True where a dB value sits at or beyond an end of the bus range.

    Such a value reaches the bus as the range end (the codec clamps when asked to), so
    it no longer says how large or small the energy really was. -100 dB itself
    counts: it is what every energy ≤ 1e-10 becomes. NaN is not a saturation.
    """
    d = np.asarray(db, dtype=float)
    return (d <= DB_MIN) | (d >= DB_MAX)
