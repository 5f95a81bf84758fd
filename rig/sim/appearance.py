"""What a luminaire looks like from below: its radiance over the face, its outline, its bloom.

The renderer traces each pixel's ray to the luminaire and asks its appearance for the radiance
there. A `DiscView` gives the ray's hit point on planes at any depth above the aperture
(recessed parts shift towards the image centre when seen off-axis: parallax), so an appearance
can stack layers. Radiance is relative: 1 is the scene's `peak_level`; values above the sensor's
full scale clip, which is how a saturated core arises.

Models:
    IdealDiffuser   a flat opal diffuser whose radiance falls off towards the rim (the default,
                    and what the simulator always drew before)
    RingLuminaire   a recessed downlight like the thesis's Tridonic DLA G2, measured on the real
                    thesis frame VLP_11_8.tiff (see its parameters)
    BareLed         a small bare LED: a very bright emitter, saturated in any short exposure, with
                    a bloom halo from lens glare
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np


class DiscView:
    """The rays of a pixel window against one horizontal luminaire facing down."""

    def __init__(self, camera_position: np.ndarray, rays: np.ndarray, centre: np.ndarray):
        self._cam = camera_position
        self._rays = rays
        self._centre = centre

    def hit(self, depth_m: float = 0.0) -> np.ndarray:
        """(h, w, 2) room-frame x, y offsets from the luminaire axis where each ray meets the plane
        `depth_m` above the aperture (recessed into the ceiling); NaN where it never does."""
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (self._centre[2] + depth_m - self._cam[2]) / self._rays[..., 2]
            hit = self._cam[:2] + lam[..., None] * self._rays[..., :2] - self._centre[:2]
        hit[~(lam > 0)] = np.nan
        return hit

    def rho(self, depth_m: float = 0.0) -> np.ndarray:
        """Distance (m) of each ray's hit from the luminaire axis at `depth_m`; inf if never hit."""
        r = np.linalg.norm(self.hit(depth_m), axis=2)
        r[~np.isfinite(r)] = np.inf
        return r


@dataclass(frozen=True)
class IdealDiffuser:
    """An even opal diffuser filling the whole housing: radiance 1 - falloff * (r/R)^2."""
    falloff: float = 0.25
    lit_area_fraction: float = 1.0
    rim_softness: float = 0.0
    bloom_fraction: float = 0.0
    bloom_sigma_px: float = 0.0

    def radiance(self, view: DiscView, radius_m: float, led_id: str) -> np.ndarray:
        rho = view.rho(0.0)
        return 1.0 - self.falloff * np.minimum(rho / radius_m, 1.0) ** 2


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


@dataclass(frozen=True)
class RingLuminaire:
    """A recessed LED downlight seen from below, after the thesis's Tridonic DLA G2 (150 mm).

    Measured on the real thesis frame VLP_11_8.tiff with measure.disc_stats (8-bit, through the
    Pi's ISP; discs LED7, LED8, LED14; green channel; radii in fractions of the lit radius), and
    what this model gives rendered at the same image points with the centred-crop scenario's
    camera, sensor and ISP (real -> rendered):
    - lit disc 143-149 px across (threshold 30 of 255) -> 148-149. This renderer draws the 150 mm
      housing 161-162 px across there, so the lit outline is 0.79-0.85 of the housing's area
      (lit_area_fraction 0.82; the issue's independent renderer assumed 0.93).
    - a flat clipped hotspot at 183-194 (pixels up to 214) -> 184-185, covering 15-18 % of the
      lit pixels of the on stripes -> 15-17 % (hotspot_radius 0.37, soft edge 0.06). It sits
      ~17 px towards the image centre at 894 px off-axis (LED7), i.e. r * d / H: recessed
      d ~ 0.045 m (hotspot_depth_m). Clipped, so its radiance is only bounded below: linear
      face / hotspot <= ~0.13 (hotspot_gain 12).
    - a dim grey face, 0.40-0.44 of the plateau -> 0.34-0.41 (the reflector, inner_level 1).
    - a bright thin ring near the rim: the 90th percentile of the outer band (0.75-0.95) is
      1.18-1.42x the face -> 1.21-1.31 (ring_radius 0.86, ring_gain 0.8). It is eccentric like
      the hotspot, so recessed too (ring_depth_m), with a dimmer flange outside (flange_level).
    - faint concentric rings of the LED board over the face (board_ring_*) and an uneven face
      (unevenness: a smooth random +-10 % gain fixed per luminaire).
    - rim: 4-7.5 px from 50 % to 10 % of the outer band's level -> 4-5.5 (rim_softness 0.07 of
      the radius as a linear ramp, then the optics blur).
    - stripes: off rows at 0-1 of 255, contrast 1.0 -> 1.0; face noise 4.6-5.8 -> 4.4-4.8
      (the sensor's gain, not this model).
    """
    lit_area_fraction: float = 0.82
    hotspot_radius: float = 0.37
    hotspot_edge: float = 0.06
    hotspot_gain: float = 12.0          # hotspot radiance / face radiance (clips: see above)
    hotspot_depth_m: float = 0.045
    inner_level: float = 1.0
    flange_level: float = 0.8
    ring_radius: float = 0.86
    ring_width: float = 0.025
    ring_gain: float = 0.8
    ring_depth_m: float = 0.02
    board_ring_period: float = 0.14
    board_ring_amplitude: float = 0.06
    unevenness: float = 0.10
    rim_softness: float = 0.07
    bloom_fraction: float = 0.0
    bloom_sigma_px: float = 0.0

    def radiance(self, view: DiscView, radius_m: float, led_id: str) -> np.ndarray:
        rho_ring = view.rho(self.ring_depth_m) / radius_m
        rho_hot = view.rho(self.hotspot_depth_m) / radius_m
        board = 1 + self.board_ring_amplitude * np.cos(2 * np.pi * rho_ring / self.board_ring_period)
        face = np.where(rho_ring < self.ring_radius, self.inner_level * board, self.flange_level)
        ring = self.ring_gain * np.exp(-0.5 * ((rho_ring - self.ring_radius) / self.ring_width) ** 2)
        hot = self.hotspot_gain * _smoothstep((self.hotspot_radius - rho_hot) / self.hotspot_edge + 0.5)
        return (face + ring) * _uneven(view.hit(0.0) / radius_m, self.unevenness, led_id) + hot


@dataclass(frozen=True)
class BareLed:
    """A small bare LED (a chip-on-board emitter or an LED behind a clear lens).

    The emitter is far brighter than any diffuser. A phone at ISO 100, f/2.2 saturates near
    L * t ~ 5 cd s/m^2, i.e. ~80 000 cd/m^2 at 60 µs, while a bare power LED is 10^6-10^7 cd/m^2:
    its core clips 10-100x over, so only rows whose exposure holds a small share of the on time
    fall below white, and the dark stripes shrink to thin lines. core_gain 40 at the phone
    scenario's peak level 0.5 puts the core at 20x full scale (12x at the rim: dome_falloff).
    Lens glare spreads a halo (bloom_fraction of the light in a Gaussian of bloom_sigma_px), which
    also carries the stripes; with 2 % at 6 px a 5 cm LED 2.46 m up that is 110 px across in
    geometry reads 115-120 px wide at half level, the ~115 px the issue measured on the phone's
    frames.

    With `core_scale_m` the face is no dome but peaked, as the real Lumia frames show their bare
    LEDs (measure.glow_stats, green, 8-bit): a clipped core 23-34 px across, 39-47 px at half
    level, 72-90 px at 32 and 119-130 px at 8 of 255 (2.46 m up, 5620 px focal length: the light
    falls off over the whole 5 cm). Through a gamma-2.2 tone curve that is core_gain
    exp(-rho / core_scale_m) + tail_gain exp(-rho / tail_scale_m): a steep core (2.5 mm) clipping
    to ~5.5 mm, and a faint tail (7 mm) out to the LED's rim.
    """
    core_gain: float = 40.0
    dome_falloff: float = 0.4
    lit_area_fraction: float = 1.0
    rim_softness: float = 0.05
    bloom_fraction: float = 0.02
    bloom_sigma_px: float = 6.0
    core_scale_m: float | None = None   # a peaked face: the core's exponential scale (None: a dome)
    tail_gain: float = 0.0
    tail_scale_m: float = 0.007

    def radiance(self, view: DiscView, radius_m: float, led_id: str) -> np.ndarray:
        if self.core_scale_m is not None:
            rho = view.rho(0.0)
            return (self.core_gain * np.exp(-rho / self.core_scale_m)
                    + self.tail_gain * np.exp(-rho / self.tail_scale_m))
        rho = np.minimum(view.rho(0.0) / radius_m, 1.0)
        return self.core_gain * (1.0 - self.dome_falloff * rho ** 2)


def _uneven(p: np.ndarray, amplitude: float, led_id: str) -> np.ndarray:
    """A smooth random gain field over the face (a diffuser is never even), fixed per luminaire."""
    if amplitude <= 0:
        return np.ones(p.shape[:2])
    rng = np.random.default_rng(zlib.crc32(led_id.encode()))
    field = np.zeros(p.shape[:2])
    for _ in range(6):
        k = rng.normal(0, 4.0, 2)                       # ~1/4 of the radius per wave, any direction
        field += np.cos(np.nan_to_num(p @ k) + rng.uniform(0, 2 * np.pi))
    return 1 + amplitude * field / np.sqrt(3)           # sqrt(6/2): unit std before scaling
