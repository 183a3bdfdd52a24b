"""The bus contract: the DBC, AUTOSAR E2E protection, the frame codec, the bus factory, bus load."""

from hil.canbus.codec import Codec, Decoded, Encoded, Packer, Rejected, RejectKind
from hil.canbus.contract import BusContract, MessageSpec, load_contract
from hil.canbus.factory import kernel_filters, make_bus
from hil.canbus.receiver import FrameReceiver

__all__ = [
    "BusContract",
    "Codec",
    "Decoded",
    "Encoded",
    "FrameReceiver",
    "MessageSpec",
    "Packer",
    "RejectKind",
    "Rejected",
    "kernel_filters",
    "load_contract",
    "make_bus",
]
