"""Sensor physics: rolling-shutter exposure of on-off keyed light, shot and read noise, the mosaic.

Row r of a rolling-shutter sensor integrates light over [t0 + r*t_row, t0 + r*t_row + t_exp].
An LED keyed on for a fraction `duty` of each period 1/f therefore lights row r by the fraction
of that window during which it was on, which has a closed form (on_fraction). The sensor then
counts photo-electrons (Poisson), adds read noise, black level, and quantises to 10 bits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Bayer channel index (0 R, 1 G, 2 B) at (row % 2, col % 2) for each pattern name.
_PATTERNS = {"RGGB": ((0, 1), (1, 2)), "BGGR": ((2, 1), (1, 0)),
             "GRBG": ((1, 0), (2, 1)), "GBRG": ((1, 2), (0, 1))}


def pattern_channels(pattern: str) -> np.ndarray:
    """2x2 array of channel indices (0 R, 1 G, 2 B) for a Bayer pattern name."""
    try:
        return np.array(_PATTERNS[pattern.upper()])
    except KeyError:
        raise ValueError(f"unknown Bayer pattern {pattern!r}; expected one of {', '.join(_PATTERNS)}") from None


def on_time_until(t: np.ndarray, freq_hz: float, duty: float, phase: float) -> np.ndarray:
    """Seconds the LED has been on between the (phase-shifted) origin and t, for an ideal OOK wave."""
    cycles = freq_hz * t + phase
    whole = np.floor(cycles)
    return (whole * duty + np.minimum(cycles - whole, duty)) / freq_hz


def on_fraction(rows: np.ndarray, row_time_s: float, exposure_s: float, freq_hz: float,
                duty: float, phase: float, t0_s: float = 0.0) -> np.ndarray:
    """Fraction of each row's exposure window during which the LED was on (exact, 0..1)."""
    start = t0_s + rows * row_time_s
    return (on_time_until(start + exposure_s, freq_hz, duty, phase)
            - on_time_until(start, freq_hz, duty, phase)) / exposure_s


@dataclass(frozen=True)
class SensorModel:
    """What turns light into numbers: defaults after the IMX219 in its 10-bit raw mode."""
    pattern: str = "BGGR"
    black_level: int = 64
    white_level: int = 1023
    conversion_gain_dn_per_e: float = 0.25   # DN per photo-electron at unity analogue gain
    read_noise_dn: float = 2.0

    @property
    def full_scale_dn(self) -> int:
        return self.white_level - self.black_level

    @property
    def full_well_e(self) -> float:
        return self.full_scale_dn / self.conversion_gain_dn_per_e

    def response_mosaic(self, rgb_response, y0: int, x0: int, h: int, w: int) -> np.ndarray:
        """Per-pixel channel response (h, w) of a light of colour `rgb_response` over a window."""
        chan = pattern_channels(self.pattern)
        tile = np.asarray(rgb_response, dtype=np.float32)[chan]          # 2x2
        tile = np.roll(tile, (-(y0 % 2), -(x0 % 2)), axis=(0, 1))
        reps = (h + 1) // 2 + 1, (w + 1) // 2 + 1
        return np.tile(tile, reps)[:h, :w]

    def expose(self, signal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Signal in fractions of full scale (H, W) -> raw 10-bit DN as uint16, with noise."""
        electrons = rng.poisson(np.maximum(signal, 0.0) * self.full_well_e)
        dn = electrons.astype(np.float32)
        dn *= self.conversion_gain_dn_per_e
        dn += self.black_level
        dn += rng.standard_normal(signal.shape, dtype=np.float32) * self.read_noise_dn
        np.rint(dn, out=dn)
        np.clip(dn, 0, self.white_level, out=dn)
        return dn.astype(np.uint16)

    def noise_variance_dn(self, mean_dn_above_black: float) -> float:
        """The model's variance of a pixel whose mean is `mean_dn_above_black` (closed form)."""
        return self.conversion_gain_dn_per_e * mean_dn_above_black + self.read_noise_dn ** 2 + 1 / 12
