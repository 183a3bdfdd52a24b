"""The PVS (Passive Vehicular Sensors) datasets: folder layout, synthetic folders, loader."""

from hil.pvs.layout import (
    BUMP_LABELS,
    GPS_MPU_COLUMNS,
    IDENTITY,
    LABEL_COLUMNS,
    LABELS_FILE,
    SENSORS,
    SIDES,
    AxisMap,
    SyntheticBump,
    gps_mpu_file,
    write_pvs_folder,
)
from hil.pvs.loader import load_pvs

__all__ = [
    "BUMP_LABELS",
    "GPS_MPU_COLUMNS",
    "IDENTITY",
    "LABELS_FILE",
    "LABEL_COLUMNS",
    "SENSORS",
    "SIDES",
    "AxisMap",
    "SyntheticBump",
    "gps_mpu_file",
    "load_pvs",
    "write_pvs_folder",
]
