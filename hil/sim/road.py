"""Road profiles for the ride simulator: ISO 8608 random tracks, left/right coherence, obstacles.

Everything lives in the distance domain on the grid ``x_k = k * dx_m``. The simulator samples the
left and right wheel tracks with :meth:`RoadProfile.height_m` at the front-axle position s(t) and
at s(t) - wheelbase for the rear axle. See docs/roads.md for the model, formulas and validation.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

#: ISO 8608 geometric-mean displacement PSD Gd(n0) [m^3 = m^2/(cycles/m)] at n0 = 0.1 cycles/m.
#: Each class spans [Gd/2, 2*Gd) (a factor 4, i.e. 6 dB, per class).
ISO8608_GD_N0_M3: dict[str, float] = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}
ISO8608_N0_CPM = 0.1
ISO8608_WAVINESS = 2.0

#: Default coherence decay constant a in gamma^2(n) = exp(-2 a n B). Our own choice (see docs).
DEFAULT_COHERENCE_A = 1.0
DEFAULT_TRACK_WIDTH_M = 1.5
DEFAULT_DX_M = 0.05

OBSTACLE_KINDS = ("bump", "pothole", "step")
OBSTACLE_SIDES = ("both", "left", "right")
OBSTACLE_SHAPES = ("haversine", "trapezoid", "rect", "block")


# --------------------------------------------------------------------------- ISO 8608 spectrum


def iso8608_gd_m3(n_cpm: np.ndarray | float, road_class: str) -> np.ndarray:
    """Displacement PSD Gd(n) = Gd(n0) * (n/n0)^-w of an ISO 8608 class (w = 2), one-sided."""
    gd_n0 = _class_gd_n0(road_class)
    n = np.asarray(n_cpm, dtype=float)
    return gd_n0 * (n / ISO8608_N0_CPM) ** -ISO8608_WAVINESS


def iso8608_class(gd_n0_m3: float) -> str:
    """The ISO 8608 class whose bounds [Gd/2, 2*Gd) contain ``gd_n0_m3`` (A below, H above)."""
    if not gd_n0_m3 > 0:
        raise ValueError(f"gd_n0_m3 must be > 0 (got {gd_n0_m3!r})")
    for name, gd in ISO8608_GD_N0_M3.items():
        if gd_n0_m3 < 2.0 * gd:
            return name
    return "H"


def _class_gd_n0(road_class: str) -> float:
    try:
        return ISO8608_GD_N0_M3[road_class]
    except KeyError:
        raise ValueError(
            f"road_class must be one of {sorted(ISO8608_GD_N0_M3)} (got {road_class!r})"
        ) from None


def coherence_model(
    n_cpm: np.ndarray | float,
    track_width_m: float = DEFAULT_TRACK_WIDTH_M,
    a: float = DEFAULT_COHERENCE_A,
) -> np.ndarray:
    """Magnitude-squared coherence gamma^2(n) = exp(-2 a n B) between tracks B apart.

    1 at long wavelengths (n*B -> 0), -> 0 at short ones. ``a`` is dimensionless.
    """
    _check_nonneg("track_width_m", track_width_m)
    _check_nonneg("coherence a", a)
    n = np.asarray(n_cpm, dtype=float)
    return np.exp(-2.0 * a * np.abs(n) * track_width_m)


def iso8608_tracks(
    length_m: float,
    *,
    road_class: str,
    seed: int | None,
    dx_m: float = DEFAULT_DX_M,
    n_min_cpm: float = 0.01,
    n_max_cpm: float | None = None,
    track_width_m: float = DEFAULT_TRACK_WIDTH_M,
    coherence_a: float = DEFAULT_COHERENCE_A,
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right ISO 8608 tracks [m] on x_k = k*dx_m, k = 0..floor(length_m/dx_m).

    Spectral synthesis by inverse real FFT: every bin n_k = k*dn in [n_min, n_max] gets the
    deterministic amplitude sqrt(2*Gd(n_k)*dn) and a uniform random phase, so every realisation
    has exactly the class PSD (no chi^2 scatter in the line spectrum). The right track has the
    same amplitudes and the left phase plus a Gaussian jitter of variance -ln gamma^2(n), which
    gives E[exp(i*jitter)] = gamma(n): coherence gamma^2(n) with both PSDs exact.
    ``n_max_cpm`` defaults to 0.8 * Nyquist and must stay below Nyquist 1/(2*dx_m).
    Same arguments and seed give identical arrays.
    """
    n_points = _grid_points(length_m, dx_m)
    gd_n0 = _class_gd_n0(road_class)
    nyquist_cpm = 0.5 / dx_m
    if n_max_cpm is None:
        n_max_cpm = 0.8 * nyquist_cpm
    if not 0 < n_min_cpm < n_max_cpm < nyquist_cpm:
        raise ValueError(
            "need 0 < n_min_cpm < n_max_cpm < Nyquist 1/(2*dx_m) = "
            f"{nyquist_cpm:g} (got n_min_cpm={n_min_cpm!r}, n_max_cpm={n_max_cpm!r})"
        )
    _check_nonneg("track_width_m", track_width_m)
    _check_nonneg("coherence_a", coherence_a)

    n_fft = _synthesis_length(n_points, dx_m, n_min_cpm)
    dn_cpm = 1.0 / (n_fft * dx_m)
    n_cpm = np.arange(n_fft // 2 + 1) * dn_cpm
    band = (n_cpm >= n_min_cpm) & (n_cpm <= n_max_cpm)
    amp_m = np.zeros_like(n_cpm)
    amp_m[band] = np.sqrt(
        2.0 * gd_n0 * (n_cpm[band] / ISO8608_N0_CPM) ** -ISO8608_WAVINESS * dn_cpm
    )

    rng = np.random.default_rng(seed)
    phase_left = rng.uniform(0.0, 2.0 * np.pi, n_cpm.size)
    jitter_var = 2.0 * coherence_a * n_cpm * track_width_m  # = -ln gamma^2(n)
    phase_right = phase_left + np.sqrt(jitter_var) * rng.standard_normal(n_cpm.size)

    left = _irfft_cosines(amp_m, phase_left, n_fft)[:n_points]
    right = _irfft_cosines(amp_m, phase_right, n_fft)[:n_points]
    return left, right


def _irfft_cosines(amp_m: np.ndarray, phase: np.ndarray, n_fft: int) -> np.ndarray:
    """sum_k amp_k * cos(2 pi k j / n_fft + phase_k) for j = 0..n_fft-1."""
    spectrum = 0.5 * n_fft * amp_m * np.exp(1j * phase)
    return np.fft.irfft(spectrum, n=n_fft)  # pocketfft, as scipy.fft: the same to the bit


def _synthesis_length(n_points: int, dx_m: float, n_min_cpm: float) -> int:
    """Even FFT length >= the grid and >= one period of n_min, so short roads keep long waves."""
    need = max(n_points, math.ceil(1.0 / (n_min_cpm * dx_m)))
    return 2 * next_5_smooth(math.ceil(need / 2))


def next_5_smooth(n: int) -> int:
    """The smallest integer >= ``n`` with no prime factor above 5
    (``scipy.fft.next_fast_len(n, real=True)``, without importing SciPy)."""
    if n <= 1:
        return 1
    best = 1 << (n - 1).bit_length()  # a power of two is 5-smooth
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            # the smallest power of two taking p35 to n or beyond
            q = p35
            while q < n:
                q *= 2
            best = min(best, q)
            p35 *= 3
        p5 *= 5
    return best


def fit_iso8608(
    profile_m: np.ndarray,
    dx_m: float,
    *,
    n_lo_cpm: float = 0.05,
    n_hi_cpm: float = 2.0,
    nperseg: int = 4096,
) -> tuple[float, float]:
    """Fit log Gd = log Gd(n0) + slope * log(n/n0) to the Welch PSD; returns (Gd(n0) [m^3], slope).

    Welch (Hann, 50 % overlap, one-sided, fs = 1/dx_m) gives m^2/(cycles/m) directly; the
    least-squares fit uses every Welch bin in [n_lo_cpm, n_hi_cpm].
    """
    from scipy import signal

    n_cpm, psd_m3 = signal.welch(profile_m, fs=1.0 / dx_m, nperseg=min(nperseg, len(profile_m)))
    sel = (n_cpm >= n_lo_cpm) & (n_cpm <= n_hi_cpm) & (psd_m3 > 0)
    if sel.sum() < 3:
        raise ValueError("too few PSD bins in the fit range; use a longer profile or nperseg")
    slope, intercept = np.polyfit(np.log(n_cpm[sel] / ISO8608_N0_CPM), np.log(psd_m3[sel]), 1)
    return float(np.exp(intercept)), float(slope)


# --------------------------------------------------------------------------- obstacles


@dataclass(frozen=True)
class Obstacle:
    """A discrete obstacle on one or both wheel tracks.

    ``position_m`` is where the obstacle starts; it covers [position_m, position_m + length_m).
    ``height_m`` is a positive magnitude for bumps and potholes (a pothole's depth: it lowers the
    road) and signed for steps (+ up, - down), which keep the new level from the end of their
    ramp on. Shapes: "haversine" (1-cos), "trapezoid" (linear ramps of ``ramp_fraction`` of the
    length each side), "rect" / "block" (sharp edges). For a step, "haversine" is a half-cosine
    ramp, "trapezoid" a linear ramp over length_m, "rect" a sharp edge (length_m must be 0).
    ``stagger_m`` (side "both" only): the right track's copy lies stagger_m further along.
    """

    kind: str
    position_m: float
    height_m: float
    length_m: float
    side: str = "both"
    shape: str = "haversine"
    stagger_m: float = 0.0
    ramp_fraction: float = 0.25

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the bad field and value (obstacles come from scenario files)."""
        _check_choice("kind", self.kind, OBSTACLE_KINDS)
        _check_choice("side", self.side, OBSTACLE_SIDES)
        _check_choice("shape", self.shape, OBSTACLE_SHAPES)
        for name in ("position_m", "height_m", "length_m", "stagger_m", "ramp_fraction"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"Obstacle.{name} must be a number (got {value!r})")
            if not math.isfinite(value):
                raise ValueError(f"Obstacle.{name} must be finite (got {value!r})")
        if self.length_m < 0:
            raise ValueError(f"Obstacle.length_m must be >= 0 (got {self.length_m!r})")
        if self.kind == "step":
            self._validate_step()
        else:
            if self.height_m <= 0:
                what = "depth" if self.kind == "pothole" else "height"
                raise ValueError(
                    f"Obstacle.height_m must be > 0 for a {self.kind} (its {what}; "
                    f"got {self.height_m!r})"
                )
            if self.length_m == 0:
                raise ValueError(
                    f"Obstacle.length_m must be > 0 for a {self.kind} (got {self.length_m!r})"
                )
        if self.shape == "trapezoid" and not 0 < self.ramp_fraction <= 0.5:
            raise ValueError(
                f"Obstacle.ramp_fraction must be in (0, 0.5] (got {self.ramp_fraction!r})"
            )
        if self.stagger_m != 0 and self.side != "both":
            raise ValueError(
                f"Obstacle.stagger_m needs side 'both' (got stagger_m={self.stagger_m!r}, "
                f"side={self.side!r})"
            )

    def _validate_step(self) -> None:
        if self.height_m == 0:
            raise ValueError(
                f"Obstacle.height_m must be non-zero for a step (got {self.height_m!r})"
            )
        sharp = self.shape in ("rect", "block")
        if sharp and self.length_m != 0:
            raise ValueError(
                f"Obstacle.length_m must be 0 for a step with shape {self.shape!r} (a sharp "
                f"edge; got {self.length_m!r})"
            )
        if not sharp and self.length_m == 0:
            raise ValueError(
                f"Obstacle.length_m must be > 0 for a step with shape {self.shape!r} (its ramp; "
                f"use shape 'rect' for a sharp edge; got {self.length_m!r})"
            )

    @property
    def end_m(self) -> float:
        """Where the obstacle ends on the track that lies furthest along."""
        return self.position_m + max(self.stagger_m, 0.0) + self.length_m

    def profile_m(self, x_m: np.ndarray, start_m: float) -> np.ndarray:
        """Height this obstacle adds [m] on one track if it starts at ``start_m``."""
        x = np.asarray(x_m, dtype=float)
        if self.kind == "step":
            return self.height_m * _step_unit(x, start_m, self.length_m, self.shape)
        sign = -1.0 if self.kind == "pothole" else 1.0
        u = (x - start_m) / self.length_m
        return sign * self.height_m * _bump_unit(u, self.shape, self.ramp_fraction)


def _bump_unit(u: np.ndarray, shape: str, ramp_fraction: float) -> np.ndarray:
    """Unit-height pulse on u in [0, 1), zero outside."""
    inside = (u >= 0) & (u < 1)
    if shape == "haversine":
        pulse = 0.5 * (1.0 - np.cos(2.0 * np.pi * u))
    elif shape == "trapezoid":
        pulse = np.minimum(1.0, np.minimum(u, 1.0 - u) / ramp_fraction)
    else:  # rect / block
        pulse = np.ones_like(u)
    return np.where(inside, pulse, 0.0)


def _step_unit(x: np.ndarray, start_m: float, ramp_m: float, shape: str) -> np.ndarray:
    """0 before start_m, 1 from start_m + ramp_m on, with the shape's ramp in between."""
    if shape in ("rect", "block"):
        return np.where(x >= start_m, 1.0, 0.0)
    u = np.clip((x - start_m) / ramp_m, 0.0, 1.0)
    if shape == "haversine":
        return 0.5 * (1.0 - np.cos(np.pi * u))
    return u  # trapezoid: linear ramp


def obstacle_profile(
    obstacles: Iterable[Obstacle], x_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sum of the obstacles' heights [m] on the left and right tracks at positions ``x_m``."""
    x = np.asarray(x_m, dtype=float)
    left = np.zeros_like(x)
    right = np.zeros_like(x)
    # On an ascending grid each obstacle only touches its own stretch (a step: from its
    # start on), so the cost is the obstacles' length, not obstacles × road length.
    ascending = x.ndim == 1 and bool(np.all(np.diff(x) >= 0))
    for ob in obstacles:
        for track, start, wanted in ((left, ob.position_m, ("both", "left")),
                                     (right, ob.position_m + ob.stagger_m, ("both", "right"))):
            if ob.side not in wanted:
                continue
            if ascending:
                lo = int(np.searchsorted(x, start, side="left"))
                hi = len(x) if ob.kind == "step" else int(
                    np.searchsorted(x, start + ob.length_m, side="right"))
                track[lo:hi] += ob.profile_m(x[lo:hi], start)
            else:
                track += ob.profile_m(x, start)
    return left, right


# --------------------------------------------------------------------------- road profile


@dataclass(frozen=True, eq=False)
class RoadProfile:
    """Left/right track heights on a uniform grid, sampled by linear interpolation."""

    x_m: np.ndarray
    left_m: np.ndarray
    right_m: np.ndarray
    dx_m: float
    track_width_m: float
    road_class: str | None
    seed: int | None
    contact_length_m: float = 0.0
    obstacle_list: tuple[Obstacle, ...] = field(default_factory=tuple)

    @classmethod
    def build(
        cls,
        length_m: float,
        *,
        road_class: str | None = None,
        seed: int | None = 0,
        obstacles: Sequence[Obstacle] = (),
        dx_m: float = DEFAULT_DX_M,
        track_width_m: float = DEFAULT_TRACK_WIDTH_M,
        coherence_a: float = DEFAULT_COHERENCE_A,
        contact_length_m: float = 0.0,
    ) -> RoadProfile:
        """Random ISO 8608 tracks (or a flat road when ``road_class`` is None) plus obstacles.

        ``contact_length_m`` > 0 applies a centred moving average of that length to both tracks:
        a first-order stand-in for tyre enveloping (point contact when 0).
        """
        n_points = _grid_points(length_m, dx_m)
        _check_nonneg("contact_length_m", contact_length_m)
        obstacles = tuple(obstacles)
        for ob in obstacles:
            if not isinstance(ob, Obstacle):
                raise ValueError(f"obstacles must be Obstacle instances (got {ob!r})")
            if ob.position_m > length_m:
                raise ValueError(
                    f"Obstacle at position_m={ob.position_m!r} lies beyond the road end "
                    f"length_m={length_m!r}"
                )
        x = np.arange(n_points) * dx_m
        if road_class is None:
            left, right = np.zeros(n_points), np.zeros(n_points)
        else:
            left, right = iso8608_tracks(
                length_m,
                road_class=road_class,
                seed=seed,
                dx_m=dx_m,
                track_width_m=track_width_m,
                coherence_a=coherence_a,
            )
        ob_left, ob_right = obstacle_profile(obstacles, x)
        left = moving_average(left + ob_left, contact_length_m, dx_m)
        right = moving_average(right + ob_right, contact_length_m, dx_m)
        return cls(
            x_m=x,
            left_m=left,
            right_m=right,
            dx_m=dx_m,
            track_width_m=track_width_m,
            road_class=road_class,
            seed=seed,
            contact_length_m=contact_length_m,
            obstacle_list=obstacles,
        )

    @property
    def length_m(self) -> float:
        return float(self.x_m[-1])

    def height_m(self, x_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) heights [m] at ``x_m``; the edge value (flat) before 0 and past the end."""
        x = np.asarray(x_m, dtype=float)
        return np.interp(x, self.x_m, self.left_m), np.interp(x, self.x_m, self.right_m)


def moving_average(z_m: np.ndarray, window_m: float, dx_m: float) -> np.ndarray:
    """Centred moving average over an odd number of samples ~ window_m/dx_m; edges held flat.

    Direct convolution (not cumsum or FFT) so that runs of exact zeros stay exactly zero.
    """
    half = round(window_m / dx_m / 2)
    if half == 0:
        return z_m
    width = 2 * half + 1
    padded = np.pad(z_m, half, mode="edge")
    return np.convolve(padded, np.full(width, 1.0 / width), mode="valid")


# --------------------------------------------------------------------------- helpers


def _grid_points(length_m: float, dx_m: float) -> int:
    if not (math.isfinite(dx_m) and dx_m > 0):
        raise ValueError(f"dx_m must be > 0 (got {dx_m!r})")
    if not (math.isfinite(length_m) and length_m >= dx_m):
        raise ValueError(f"length_m must be >= dx_m={dx_m!r} (got {length_m!r})")
    # The small epsilon keeps e.g. 1000 m / 0.05 m at 20001 points despite rounding.
    return math.floor(length_m / dx_m + 1e-9) + 1


def _check_nonneg(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be finite and >= 0 (got {value!r})")


def _check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"Obstacle.{name} must be one of {list(choices)} (got {value!r})")
