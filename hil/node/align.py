"""Input alignment: IMU frames onto the model's sample grid, wheel speeds to a vehicle speed.

The IMU sends an ImuAccel and an ImuRate frame per sample with the same alive counter. The
model's grid is the IMU's own sample clock (the model's sample rate must equal the IMU
frame rate), so a sample is placed by its alive counter, not by its arrival time: arrival
jitter and a drift between the IMU's clock and ours move nothing. A lost sample that the
alive counter allows (one the receiver passed as "some lost") is filled by linear
interpolation between its neighbours; a longer discontinuity is reported, and the caller
starts a new window.

Wheel speeds arrive at 100 Hz; the vehicle speed at the newest IMU sample is the mean of
the available wheel speeds of the newest WheelSpeeds frame (zero-order hold onto the grid),
as the training data's speed is the mean of the four.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.canbus.e2e import COUNTER_MODULO
from hil.node.inputs import Entries
from hil.units import DEG_PER_RAD


@dataclass(frozen=True, slots=True)
class ImuSamples:
    """New samples on the grid, oldest first."""

    accel_mps2: np.ndarray  # (n, 3) specific force, vehicle axes
    rate_radps: np.ndarray  # (n, 3)
    filled: int  # of the n, how many were interpolated
    discontinuity: bool  # a gap the counter cannot bridge came before these samples
    newest_rx_s: float | None  # daemon-clock reception of the newest sample's later half
    newest_delay_s: float  # its kernel -> listener delay

    @property
    def newest_frame_s(self) -> float | None:
        """When the newest sample's frame reached the kernel, on the daemon clock."""
        return None if self.newest_rx_s is None else self.newest_rx_s - self.newest_delay_s


def _empty(discontinuity: bool = False) -> ImuSamples:
    return ImuSamples(np.zeros((0, 3)), np.zeros((0, 3)), 0, discontinuity, None, 0.0)


class ImuAligner:
    def __init__(self, max_fill: int) -> None:
        self.max_fill = max_fill
        self.reset()

    def reset(self) -> None:
        self._last_counter: int | None = None
        self._last_sample: list[float] | None = None  # accel | rate of the last sample
        # Halves waiting for their partner, by counter: (values, rx time, delay).
        self._pending: dict[str, dict[int, tuple[list[float], float, float]]] = {
            "accel": {}, "rate": {}}
        self.halves_dropped = 0

    def feed(self, accel: Entries, rate: Entries) -> ImuSamples:
        # The entries as Python lists, the samples as lists of floats: a cycle aligns a few
        # samples, where numpy's per-element indexing and per-sample calls cost more than
        # the arithmetic (the same operations in the same order: the same samples).
        events = [("accel", t, c, v, rx, d) for t, c, v, rx, d in zip(
            accel.rx_time_s.tolist(), accel.counter.tolist(), accel.values.tolist(),
            accel.rx_time_s.tolist(), accel.delay_s.tolist(), strict=True)]
        events += [("rate", t, c, [x / DEG_PER_RAD for x in v], rx, d)
                   for t, c, v, rx, d in zip(
                       rate.rx_time_s.tolist(), rate.counter.tolist(), rate.values.tolist(),
                       rate.rx_time_s.tolist(), rate.delay_s.tolist(), strict=True)]
        if not events:
            return _empty()
        events.sort(key=lambda e: (e[1], e[0] == "rate"))
        out: list[list[float]] = []
        filled, discontinuity = 0, False
        newest_rx, newest_delay = None, 0.0
        for half, _, counter, values, rx_s, delay_s in events:
            other = "rate" if half == "accel" else "accel"
            self._pending[half][counter] = (values, rx_s, delay_s)
            partner = self._pending[other].get(counter)
            if partner is None:
                continue
            a = self._pending["accel"].pop(counter)[0]
            r = self._pending["rate"].pop(counter)[0]
            sample = a + r
            last = self._last_counter
            gap = 1 if last is None else (counter - last) % COUNTER_MODULO
            if gap == 0:
                continue  # a repeat the receiver let through cannot happen; be safe
            self._drop_older(counter)
            if gap - 1 > self.max_fill or self._last_sample is None:
                discontinuity = discontinuity or self._last_sample is not None
                if discontinuity:
                    out.clear()  # samples before a discontinuity belong to the old window
                    filled = 0
            else:
                prev = self._last_sample
                for k in range(1, gap):  # the samples the counter says were lost
                    out.append([p + (x - p) * k / gap for p, x in zip(prev, sample,
                                                                       strict=True)])
                    filled += 1
            out.append(sample)
            self._last_counter, self._last_sample = counter, sample
            newest_rx, newest_delay = rx_s, delay_s
        if not out:
            return _empty(discontinuity)
        block = np.array(out, dtype=float)
        return ImuSamples(block[:, :3], block[:, 3:], filled, discontinuity, newest_rx,
                          newest_delay)

    @property
    def last_counter(self) -> int | None:
        """The alive counter of the newest sample fed out (None before the first)."""
        return self._last_counter

    def _drop_older(self, counter: int) -> None:
        """Forget halves older than ``counter`` (their partner was lost)."""
        if self._last_counter is None:
            older = {c for p in self._pending.values() for c in p}
        else:
            span = (counter - self._last_counter) % COUNTER_MODULO
            older = {(self._last_counter + d) % COUNTER_MODULO for d in range(1, span)}
        for pending in self._pending.values():
            for c in older & pending.keys():
                del pending[c]
                self.halves_dropped += 1


def vehicle_speed_mps(wheel_speeds_mps: np.ndarray) -> float:
    """Mean of the available (non-SNA) wheel speeds; NaN when none is available."""
    valid = wheel_speeds_mps[np.isfinite(wheel_speeds_mps)]
    return float(valid.mean()) if valid.size else float("nan")
