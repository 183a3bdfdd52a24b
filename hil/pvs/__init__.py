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


def __getattr__(name: str):  # type: ignore[no-untyped-def]
    # The loader pulls in scipy (about 0.5 s); import it only when it is asked for, so the
    # CLI's start-up and the layout constants stay light.
    if name == "load_pvs":
        from hil.pvs.loader import load_pvs

        return load_pvs
    raise AttributeError(f"module 'hil.pvs' has no attribute {name!r}")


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
