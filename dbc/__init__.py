"""The CAN database: ``pigcnn_bus.dbc`` is the single source of truth for every frame on the bus."""

from pathlib import Path

DEFAULT_DBC_PATH = Path(__file__).with_name("pigcnn_bus.dbc")
