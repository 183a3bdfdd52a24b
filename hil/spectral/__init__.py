"""CWT features and the band-energy targets they predict (see docs/energy.md)."""

from hil.spectral.bands import (
    BANDS_HZ,
    ENERGY_FLOOR,
    MODE_ENERGY_UNITS,
    MODE_UNITS,
    MODES,
    band_index,
    db_to_energy,
    energy_to_db,
    saturates_dbc,
)
from hil.spectral.cwt import CwtConfig, band_power, cwt, signal_band_power, wavelet_admissibility
from hil.spectral.targets import (
    TargetEnergy,
    current_band_power,
    future_band_energy,
    modes_band_power,
    past_band_energy,
    trusted_samples,
    window_samples,
)

__all__ = [
    "BANDS_HZ",
    "ENERGY_FLOOR",
    "MODES",
    "MODE_ENERGY_UNITS",
    "MODE_UNITS",
    "CwtConfig",
    "TargetEnergy",
    "band_index",
    "band_power",
    "current_band_power",
    "cwt",
    "db_to_energy",
    "energy_to_db",
    "future_band_energy",
    "modes_band_power",
    "past_band_energy",
    "saturates_dbc",
    "signal_band_power",
    "trusted_samples",
    "wavelet_admissibility",
    "window_samples",
]
