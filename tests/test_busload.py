"""Classic-CAN frame lengths (worst case and exact bit stuffing) and the DBC's nominal bus load."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.canbus.busload import exact_frame_bits, nominal_load, worst_case_frame_bits

TAIL_BITS = 13  # CRC delimiter, ACK slot + delimiter, EOF 7, intermission 3: never stuffed


# ------------------------------------------------------------- independent reference model
def _bits(value: int, width: int) -> list[int]:
    return [int(c) for c in format(value, f"0{width}b")]


def crc15_by_division(bits: list[int]) -> int:
    """CAN CRC-15 as the remainder of M(x) * x^15 divided by x^15+x^14+x^10+x^8+x^7+x^4+x^3+1
    (0x4599 without the x^15 term): plain polynomial long division, no shift register."""
    generator = [1] + _bits(0x4599, 15)  # 16 coefficients, x^15 first
    work = list(bits) + [0] * 15
    for i in range(len(bits)):
        if work[i]:
            for j, g in enumerate(generator):
                work[i + j] ^= g
    return int("".join(map(str, work[-15:])), 2)


def stuffed_stream(bits: list[int]) -> list[int]:
    """Insert a complementary bit after every 5 equal bits; stuff bits count in the next run."""
    out: list[int] = []
    for bit in bits:
        out.append(bit)
        if len(out) >= 5 and len(set(out[-5:])) == 1:
            out.append(1 - bit)
    return out


def reference_frame(arbitration_id: int, data: bytes, extended: bool) -> list[int]:
    """SOF up to the last data bit (the part the CRC covers)."""
    dlc = _bits(len(data), 4)
    if extended:
        head = ([0] + _bits(arbitration_id >> 18, 11) + [1, 1]  # SOF, base ID, SRR, IDE
                + _bits(arbitration_id & 0x3FFFF, 18) + [0, 0, 0] + dlc)  # ext ID, RTR, r1, r0
    else:
        head = [0] + _bits(arbitration_id, 11) + [0, 0, 0] + dlc  # SOF, ID, RTR, IDE, r0
    return head + [b for byte in data for b in _bits(byte, 8)]


def reference_exact_bits(arbitration_id: int, data: bytes, extended: bool) -> int:
    body = reference_frame(arbitration_id, data, extended)
    stuffable = body + _bits(crc15_by_division(body), 15)
    return len(stuffed_stream(stuffable)) + TAIL_BITS


def test_reference_stuffing_never_leaves_six_equal_bits() -> None:
    stream = stuffed_stream([0] * 40 + [1] * 40)
    assert all(len(set(stream[i:i + 6])) == 2 for i in range(len(stream) - 5))
    # 40 zeros: each stuff bit is a 1, so every zero run restarts: stuff after each 5 -> 8.
    assert len(stuffed_stream([0] * 40)) == 40 + 8
    # A stuff bit counts in the run that follows it: 0 0 0 0 0 [1] 1 1 1 1 -> stuff again.
    assert stuffed_stream([0] * 5 + [1] * 4) == [0] * 5 + [1] * 5 + [0]
    # 40 zeros then 40 ones: 8 stuff bits in the zeros; the last (a 1) starts the ones' run,
    # so the ones need stuffing after 4, then every 5th position again: 1 + (40 - 4) // 5 = 8.
    assert len(stream) == 80 + 8 + 8
    assert len(stuffed_stream([0] * 5)) == 6
    assert len(stuffed_stream([0] * 4)) == 4


def test_reference_crc15_matches_shift_register_on_known_message() -> None:
    # The division above against a textbook shift register (independent of hil.canbus.busload).
    def shift_register(bits: list[int]) -> int:
        crc = 0
        for bit in bits:
            feedback = bit ^ (crc >> 14)
            crc = (crc << 1) & 0x7FFF
            if feedback:
                crc ^= 0x4599
        return crc

    for n in range(1, 120, 7):
        bits = [(i * 7 + n) % 3 == 0 for i in range(n)]
        bits_i = [int(b) for b in bits]
        assert crc15_by_division(bits_i) == shift_register(bits_i)


# ----------------------------------------------------------------------------- worst case
@pytest.mark.parametrize(("n", "bits"), [(0, 55), (1, 65), (2, 75), (3, 85), (4, 95),
                                         (5, 105), (6, 115), (7, 125), (8, 135)])
def test_worst_case_standard(n: int, bits: int) -> None:
    assert worst_case_frame_bits(n) == bits
    assert worst_case_frame_bits(n) == 47 + 8 * n + (34 + 8 * n - 1) // 4


def test_worst_case_zero_bytes_formula() -> None:
    assert worst_case_frame_bits(0) == 47 + 33 // 4 == 55


def test_worst_case_extended() -> None:
    assert worst_case_frame_bits(8, extended=True) == 54 + 64 + 13 + 117 // 4 == 160
    assert worst_case_frame_bits(0, extended=True) == 54 + 13 + 53 // 4 == 80


@pytest.mark.parametrize("n", [-1, 9, 64])
def test_worst_case_invalid_sizes(n: int) -> None:
    with pytest.raises(ValueError):
        worst_case_frame_bits(n)
    with pytest.raises(ValueError):
        worst_case_frame_bits(n, extended=True)


# ---------------------------------------------------------------------------------- exact
@settings(max_examples=300, deadline=None)
@given(arbitration_id=st.integers(0, 0x7FF), data=st.binary(min_size=0, max_size=8))
def test_exact_standard_within_bounds(arbitration_id: int, data: bytes) -> None:
    bits = exact_frame_bits(arbitration_id, data)
    assert 47 + 8 * len(data) <= bits <= worst_case_frame_bits(len(data))
    assert bits == reference_exact_bits(arbitration_id, data, extended=False)


@settings(max_examples=300, deadline=None)
@given(arbitration_id=st.integers(0, 0x1FFFFFFF), data=st.binary(min_size=0, max_size=8))
def test_exact_extended_within_bounds(arbitration_id: int, data: bytes) -> None:
    bits = exact_frame_bits(arbitration_id, data, extended=True)
    assert 67 + 8 * len(data) <= bits <= worst_case_frame_bits(len(data), extended=True)
    assert bits == reference_exact_bits(arbitration_id, data, extended=True)


def test_exact_all_zero_frame_needs_many_stuff_bits() -> None:
    # ID 0, DLC 8, data 00*8. Unstuffed SOF..data:
    #   0 | 00000000000 | 0 0 0 | 1000 | 64 x 0
    # = 15 zeros, a 1, then 3 + 64 = 67 zeros.
    #   15 zeros -> stuff bits after zeros 5, 10, 15: 3 (the third one is a 1, so the DLC's
    #   1 joins it: a run of two ones, no stuffing).
    #   67 zeros -> stuff after every 5: 13, leaving a run of 2 zeros open.
    # Then CRC-15 = 0x145B = 001010001011011: its leading 00 extends the open run of 2 zeros to
    # 4, and it has no run of 5, so no further stuff bits: 16 in all, 47 + 64 + 16 = 127 bits.
    body = [0] * 15 + [1] + [0] * 67
    assert body == reference_frame(0, bytes(8), extended=False)
    crc = crc15_by_division(body)
    assert crc == 0x145B
    stream = stuffed_stream(body + _bits(crc, 15))
    head_stuff = len(stuffed_stream(body)) - len(body)
    assert head_stuff == 3 + 13
    expected = len(stream) + TAIL_BITS
    assert exact_frame_bits(0, bytes(8)) == expected
    assert expected == 127
    assert exact_frame_bits(0, bytes(8)) - (47 + 64) == 16
    assert exact_frame_bits(0, bytes(8)) > exact_frame_bits(0x555, bytes([0x55] * 8))


def test_exact_alternating_frame_needs_few_stuff_bits() -> None:
    bits = exact_frame_bits(0x555, bytes([0x55] * 8))
    assert bits == reference_exact_bits(0x555, bytes([0x55] * 8), extended=False)
    assert bits - (47 + 64) <= 3


def test_exact_extended_id_fields_matter() -> None:
    # Base-ID bits and extended-ID bits sit in different places: ids differing only in the
    # 11 high or 18 low bits give different (reference-checked) frames.
    for fid in (0x1FFFFFFF, 0x1FFC0000, 0x0003FFFF, 0):
        assert exact_frame_bits(fid, bytes(8), extended=True) == reference_exact_bits(
            fid, bytes(8), extended=True)


# ----------------------------------------------------------------------------- nominal load
def test_nominal_load_total(contract) -> None:
    report = nominal_load(contract, 500_000)
    expected_fraction = 0.0
    for name in contract.messages:
        cycle_ms = contract.cantools_message(name).cycle_time  # straight from the DBC, in ms
        n = contract.message(name).length_bytes
        worst = 47 + 8 * n + (34 + 8 * n - 1) // 4
        expected_fraction += (1000.0 / cycle_ms) * worst / 500_000
    assert report.bitrate_bps == 500_000
    assert report.load_pct == pytest.approx(100.0 * expected_fraction, rel=1e-12)
    # Above 50 % worst case since SuspensionTravel (8 bytes every 5 ms, 5.40 %) joined the bus;
    # docs/bus-contract.md states the headroom. A further message must raise this on purpose
    # (PredStatus grew from 6 to 8 bytes in contract 1.1: +0.40 %).
    assert report.load_pct < 55.0
    assert report.load_pct == pytest.approx(52.44, abs=0.01)


def test_nominal_load_default_bitrate_and_scaling(contract) -> None:
    assert contract.bitrate_bps == 500_000
    default = nominal_load(contract)
    assert default.bitrate_bps == 500_000
    assert default.load_pct == pytest.approx(nominal_load(contract, 500_000).load_pct)
    fast = nominal_load(contract, 1_000_000)
    assert fast.load_pct == pytest.approx(default.load_pct / 2)
    assert fast.bits_per_s == pytest.approx(default.bits_per_s)


def test_nominal_load_rows_match_dbc(contract) -> None:
    report = nominal_load(contract, 500_000)
    assert sorted(r.name for r in report.rows) == sorted(contract.messages)
    assert [r.frame_id for r in report.rows] == sorted(r.frame_id for r in report.rows)
    for row in report.rows:
        spec = contract.message(row.name)
        assert row.frame_id == spec.frame_id
        assert row.data_bytes == spec.length_bytes
        assert row.cycle_time_ms == pytest.approx(spec.cycle_time_s * 1000.0)
        assert row.cycle_time_ms == pytest.approx(contract.cantools_message(row.name).cycle_time)
        assert row.frames_per_s == pytest.approx(1.0 / spec.cycle_time_s)
        assert row.worst_case_bits == worst_case_frame_bits(spec.length_bytes)
        assert row.bits_per_s == pytest.approx(row.frames_per_s * row.worst_case_bits)
        assert row.load_pct == pytest.approx(100.0 * row.bits_per_s / 500_000)
    assert report.frames_per_s == pytest.approx(sum(1.0 / m.cycle_time_s
                                                    for m in contract.messages.values()))
    assert sum(r.load_pct for r in report.rows) == pytest.approx(report.load_pct)


def test_nominal_load_known_rows(contract) -> None:
    rows = {r.name: r for r in nominal_load(contract, 500_000).rows}
    # ImuAccel: 8 bytes every 2 ms -> 500 frames/s x 135 bits = 67.5 kbit/s = 13.5 %
    assert rows["ImuAccel"].cycle_time_ms == pytest.approx(2.0)
    assert rows["ImuAccel"].load_pct == pytest.approx(13.5)
    assert rows["DamperCmd"].cycle_time_ms == pytest.approx(5.0)
    assert rows["DamperCmd"].load_pct == pytest.approx(5.4)
