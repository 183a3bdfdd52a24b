"""Classic-CAN bus load: worst-case bit stuffing from the DBC, exact stuffing of real frames.

Worst case (Davis, Burns, Bril, Lukkien 2007, eq. 2): a frame with ``n`` data bytes takes
``g + 8n + 13 + floor((g + 8n - 1) / 4)`` bits, with ``g = 34`` for 11-bit and ``54`` for 29-bit
identifiers counting the bits exposed to stuffing (SOF to the end of the CRC), plus the 13 bits
that are not stuffed (CRC delimiter, ACK slot and delimiter, 7-bit EOF, 3-bit intermission).
For an 8-byte standard frame: 64 + 47 + 24 = 135 bits.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.canbus.contract import BusContract

_UNSTUFFED_TAIL_BITS = 13  # CRC delimiter 1, ACK 2, EOF 7, intermission 3


def worst_case_frame_bits(data_bytes: int, extended: bool = False) -> int:
    if not 0 <= data_bytes <= 8:
        raise ValueError("classic CAN carries 0..8 data bytes")
    g = 54 if extended else 34
    stuffable = g + 8 * data_bytes
    return stuffable + _UNSTUFFED_TAIL_BITS + (stuffable - 1) // 4


def _crc15(bits: list[int]) -> int:
    crc = 0
    for bit in bits:
        crc_next = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if crc_next:
            crc ^= 0x4599
    return crc


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def exact_frame_bits(arbitration_id: int, data: bytes, extended: bool = False) -> int:
    """On-the-wire length of one data frame, with the stuff bits it really needs."""
    dlc = len(data)
    if extended:
        head = ([0] + _bits(arbitration_id >> 18, 11) + [1, 1] + _bits(arbitration_id, 18)
                + [0, 0, 0] + _bits(dlc, 4))  # SOF, base ID, SRR, IDE, ext ID, RTR, r1, r0, DLC
    else:
        head = [0] + _bits(arbitration_id, 11) + [0, 0, 0] + _bits(dlc, 4)  # SOF ID RTR IDE r0
    body = head + [b for byte in data for b in _bits(byte, 8)]
    stuffed = body + _bits(_crc15(body), 15)
    stuff_bits, run, last = 0, 0, None
    for bit in stuffed:
        if bit == last:
            run += 1
        else:
            run, last = 1, bit
        if run == 5:  # insert the complement; it starts a new run of length 1
            stuff_bits += 1
            last, run = 1 - bit, 1
    return len(stuffed) + stuff_bits + _UNSTUFFED_TAIL_BITS


@dataclass(frozen=True, slots=True)
class LoadRow:
    name: str
    frame_id: int
    data_bytes: int
    cycle_time_ms: float
    frames_per_s: float
    worst_case_bits: int
    bits_per_s: float
    load_pct: float


@dataclass(frozen=True, slots=True)
class LoadReport:
    bitrate_bps: int
    rows: tuple[LoadRow, ...]

    @property
    def frames_per_s(self) -> float:
        return sum(r.frames_per_s for r in self.rows)

    @property
    def bits_per_s(self) -> float:
        return sum(r.bits_per_s for r in self.rows)

    @property
    def load_pct(self) -> float:
        return 100.0 * self.bits_per_s / self.bitrate_bps


def nominal_load(contract: BusContract, bitrate_bps: int | None = None) -> LoadReport:
    """Worst-case bus load of every message at its DBC cycle time."""
    bitrate = bitrate_bps or contract.bitrate_bps
    rows = []
    for spec in sorted(contract.messages.values(), key=lambda m: m.frame_id):
        bits = worst_case_frame_bits(spec.length_bytes)
        rate = 1.0 / spec.cycle_time_s
        rows.append(LoadRow(spec.name, spec.frame_id, spec.length_bytes,
                            spec.cycle_time_s * 1000.0, rate, bits, rate * bits,
                            100.0 * rate * bits / bitrate))
    return LoadReport(bitrate, tuple(rows))
