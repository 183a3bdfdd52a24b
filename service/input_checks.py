"""Plausibility of input streams that pass every frame check: a sensor can keep sending
well-formed frames and still be broken.

* **Stuck** (:class:`StuckDetector`): all channels of one message (the three axes of the
  accelerometer, or of the gyro) repeating their values for longer than a limit, as a frozen
  ADC or a sender repeating its last frame does; or one channel alone for a longer one (a
  dead axis). A working MEMS IMU's noise is several LSBs of the bus resolution (the
  simulator's: 20 in acceleration, 5 in rate), so even at standstill its values change; a
  drive resampled from 100 Hz (PVS) is smoother, which is why one channel alone gets the
  longer limit.
* **Saturated** (:func:`at_full_scale`): a sample at the sensor's full scale, so the motion it
  should show is clipped.
* **Timing** (:class:`StreamTiming`): a stream whose time stamps do not advance as its alive
  counter says, over its last frames: a sensor clock at half rate (or slower), a jump of the
  time stamps, or a stream that loses more than a quarter of its frames. A clock running
  fast is not judged: on a bench its frames look like a late sender's burst.

Each check is O(frames) per cycle and keeps a fixed amount of state.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from hil.canbus.e2e import COUNTER_MODULO
from hil.node.inputs import Entries


class StuckDetector:
    """Per channel, how many consecutive samples had exactly the same value; stuck when all
    channels of a group have for ``limit_samples``, or one channel for
    ``axis_limit_samples``. Plain Python over a cycle's few samples: a numpy call per
    sample costs more than the comparisons."""

    def __init__(self, groups: tuple[tuple[int, ...], ...], limit_samples: int,
                 axis_limit_samples: int) -> None:
        self.groups = [list(g) for g in groups]
        self.limit_samples = limit_samples
        self.axis_limit_samples = axis_limit_samples
        self.channels = 1 + max(max(g) for g in groups)
        self.reset()

    def reset(self) -> None:
        self._last = [math.nan] * self.channels
        self._run = [0] * self.channels

    def feed(self, block: np.ndarray) -> bool:
        """``block``: (n, channels) new samples; True when a group or a channel reached its
        limit within it."""
        last, run = self._last, self._run
        stuck = False
        for row in block.tolist():
            for j, value in enumerate(row):
                if value == last[j]:
                    run[j] += 1
                else:
                    run[j] = 1
                    last[j] = value
            if max(run) >= self.limit_samples and not stuck:  # rare: judge this sample
                stuck = max(run) >= self.axis_limit_samples or any(
                    min(run[i] for i in g) >= self.limit_samples for g in self.groups)
        return stuck


def at_full_scale(block: np.ndarray, full_scale: np.ndarray) -> bool:
    """True when a sample of ``block`` (n, channels) is at or beyond its channel's full
    scale (``full_scale``: (channels,), positive)."""
    return bool(block.size) and bool(np.any(np.abs(block) >= full_scale))


@dataclass(frozen=True)
class TimingConfig:
    #: The stream's nominal frame period.
    period_s: float
    #: A rate is too slow when each of the last ``intervals`` intervals is stretched *and*
    #: the span of the last ``2 x intervals`` is: a sender's jitter (a stall, then a burst
    #: of its backlog) always leaves short intervals among them.
    intervals: int = 8
    #: The time stamps may advance this fraction slower than the counter says.
    tolerance: float = 0.5
    #: A time stamp that advanced this much more than the frame's arrival did is a jump of
    #: the time stamps (a realtime clock stepped forward).
    jump_s: float = 0.040
    #: Frames lost (counter steps the receiver passed as "some lost") of the last
    #: ``lost_window`` counter steps.
    max_lost_fraction: float = 0.25
    lost_window: int = 16
    #: A silence this many periods long on arrival is a gap (reported as stale input by the
    #: caller): the judgement starts again after it, as the counter cannot span it.
    gap_periods: float = 6.0


class StreamTiming:
    """Judges a stream's frames against its alive counter: the time stamps' rate (each
    interval and the span), jumps of the stamps against the arrivals, and counter steps
    lost. One frame at a time, a fixed amount of state."""

    def __init__(self, config: TimingConfig) -> None:
        self.config = config
        n = config.intervals
        self._ratios: deque[float] = deque(maxlen=n)  # each interval / its counter steps
        self._frame_s: deque[float] = deque(maxlen=2 * n + 1)
        self._count: deque[int] = deque(maxlen=2 * n + 1)  # counter, unwrapped
        self._steps: deque[int] = deque(maxlen=config.lost_window)
        self._last_rx_s: float | None = None
        self._last_counter = 0
        self.ratio: float | None = None  # the span's ratio at the last judgement
        self.lost_fraction: float | None = None
        self.jumped = False  # the last frame's stamp jumped ahead of its arrival
        self.off = False  # the last judgement (kept through cycles without a frame)

    def reset(self) -> None:
        for d in (self._ratios, self._frame_s, self._count, self._steps):
            d.clear()
        self._last_rx_s = None
        self.ratio = self.lost_fraction = None
        self.jumped = self.off = False

    def feed(self, entries: Entries) -> bool:
        """Add the stream's new frames; True when its timing was off at one of them, or,
        without a new frame, at the last judgement."""
        c = self.config
        if not len(entries):
            return self.off
        off = False
        # The arrival is judged as the moment the frame reached the kernel, on our clock
        # (receive time less its wait in the queue): a reader that stalled with the sender
        # then gets a late frame and a prompt one, which is no jump of the stamps.
        for frame_s, rx_s, counter in zip(entries.frame_time_s.tolist(),
                                          (entries.rx_time_s - entries.delay_s).tolist(),
                                          entries.counter.tolist(), strict=True):
            last_rx = self._last_rx_s
            if last_rx is not None and (rx_s - last_rx > c.gap_periods * c.period_s
                                        or frame_s < self._frame_s[-1]):
                # A gap (stale input), or a step back of the time stamps (the input store
                # has flagged it as out of order): judge afresh from here.
                self.reset()
                last_rx = None
            if last_rx is None:
                self._count.append(0)
                self.jumped = False
            else:
                step = max(1, (int(counter) - self._last_counter) % COUNTER_MODULO)
                d_frame = frame_s - self._frame_s[-1]
                self._ratios.append(d_frame / (step * c.period_s))
                self._steps.append(step)
                self._count.append(self._count[-1] + step)
                self.jumped = d_frame - (rx_s - last_rx) > c.jump_s
            self._frame_s.append(frame_s)
            self._last_rx_s, self._last_counter = rx_s, int(counter)
            off |= self._judge()
        return off

    def _judge(self) -> bool:
        c = self.config
        hi = 1.0 + c.tolerance
        rate_off = False
        if len(self._count) == self._count.maxlen:
            counted = self._count[-1] - self._count[0]
            self.ratio = (self._frame_s[-1] - self._frame_s[0]) / (counted * c.period_s)
            # Slow only: a clock running fast looks like a late sender's burst, which a
            # loaded bench produces (and a stall long enough to make one is stale input).
            rate_off = (min(self._ratios) > hi and self.ratio > hi) or not math.isfinite(
                self.ratio)
        lost_off = False
        if len(self._steps) == self._steps.maxlen:
            total = sum(self._steps)
            self.lost_fraction = (total - len(self._steps)) / total
            lost_off = self.lost_fraction > c.max_lost_fraction
        self.off = self.jumped or rate_off or lost_off
        return self.off
