"""The centre stage: each identified luminaire's outline, undistorted, pruned and fitted with a
circle, as the pose stage takes it.

`outline_circle` is one measured region's outline and circle (the labeller's boxes too);
`outline_leds` turns `IdentifiedRegion`s into `OutlinedLed`s (outline and centre in ideal pixels,
the share of the disc in the frame, whether the border cuts it, the centre's noise), or the
reason each one is left out; `led_fixes` turns them back into the result's `LedFix`es, their
centres in image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.model.camera import CameraModel, visible_part
from rig.model.room import Led, Room
from rig.vision import centre as ctr
from rig.vision.frames import FrameView
from rig.vision.results import IdentifiedRegion, LedFix
from rig.vision.uncertainty import centre_sigma_px, outline_residual_parts


# A disc is cut when its circle reaches out of the frame this far (share of its area inside). Not
# when its lit support fills less of the circle: dark stripes that stay open and a blooming disc's
# dim rim (a real phone's bare LEDs show 74-90 %) are no cut, and a whole disc's radius is free.
IN_FRAME_WHOLE = 0.98
IN_FRAME_MARGIN = 0.05     # a circle this share of the frame inside its edges is whole, distorted or not
_CIRCLE = np.exp(2j * np.pi * np.arange(48) / 48)


@dataclass
class OutlinedLed:
    """An identified luminaire after the centre stage; the pose stage refits `centre` and
    `sigma_px` on the luminaire's plane."""
    led: Led
    index: int                 # into the room's LEDs
    score: float
    frequency_hz: float
    measurement: ctr.RegionMeasurement
    ideal: np.ndarray          # outline in ideal pixels
    centre: np.ndarray         # ideal pixels
    radius_px: float
    fraction: float            # share of the disc inside the frame
    cut: bool                  # part of the disc is outside the frame
    sigma_px: float = float("inf")   # standard deviation of each centre coordinate (ideal pixels)
    bbox: tuple = ()           # the box the result reports (the region's, or the detector's)
    glow: bool = False         # no rim to fit (centre.is_glow): the centre is its centre of light
    edge_noise_px: float = 0.0   # the outline's scatter about its ellipse (outline_residual_parts), 0 if cut

    def to_led_fix(self, centre_px) -> LedFix:
        """The LedFix of this luminaire, its centre already in image pixels (see led_fixes)."""
        return LedFix(self.led.id, (float(centre_px[0]), float(centre_px[1])), self.frequency_hz, self.score,
                      self.bbox, self.fraction, sigma_px=self.sigma_px)


def outline_leds(view: FrameView, identified: list[IdentifiedRegion], camera: CameraModel, geometry: Room,
                 min_visible_fraction: float, rejected: list[str]) -> list[OutlinedLed]:
    """Each region's outline and circle (`outline_circle`). A region whose outline is too short to
    fit, or whose disc is less than `min_visible_fraction` in the frame, is left out with its
    reason in `rejected`. `geometry`: the room the pose is solved in."""
    outlined = []
    for named in identified:
        m = named.measurement
        led = geometry.leds[named.index]
        ideal, fit = outline_circle(view, m, camera)
        if fit is None:
            rejected.append(f"{led.id}: outline too short to fit")
            continue
        cx, cy, r, rms = fit
        fraction = min(1.0, m.support_area_px / (np.pi * r * r)) if r > 0 else 0.0
        if fraction < min_visible_fraction:
            rejected.append(f"{led.id}: only {fraction:.0%} of the luminaire in the frame")
            continue
        cut = m.region.touches_border or _share_in_frame(fit, camera) < IN_FRAME_WHOLE
        sigma = centre_sigma_px(rms, len(ideal), fraction, cut)
        centre = np.array([cx, cy])
        glow = not cut and ctr.is_glow(m, rms, r)
        if glow:                               # its row edges follow the stripes, its light does not
            centre = ctr.undistort_px(ctr.centre_of_light(m, view)[None], camera.matrix, camera.distortion)[0]
        # the edge's own scatter, a perspective ellipse's shape taken out: what noise alone costs
        noise_px = 0.0 if cut else outline_residual_parts(ideal, (cx, cy), r)[0]
        outlined.append(OutlinedLed(led, named.index, named.score, named.frequency_hz, m, ideal,
                                    centre, r, fraction, cut, sigma, named.bbox or m.region.bbox, glow, noise_px))
    return outlined


def outline_circle(view: FrameView, m: ctr.RegionMeasurement, camera: CameraModel):
    """A measured region's sub-pixel outline in ideal pixels (undistorted, P = K), pruned of
    stray points unless the border cuts the disc (an ellipse fitted to a short arc is no judge),
    and its circle (cx, cy, r, rms), None when the outline is too short to fit: (outline, circle)."""
    ideal = ctr.undistort_px(ctr.find_outline(m, view), camera.matrix, camera.distortion)
    if not m.region.touches_border:
        ideal = ctr.prune_outline(ideal)
    return ideal, ctr.fit_circle(ideal)


def _share_in_frame(fit, camera: CameraModel) -> float:
    """The share of a fitted circle (ideal pixels) inside the frame, in image pixels."""
    cx, cy, r, _ = fit
    margin = r + IN_FRAME_MARGIN * max(camera.width, camera.height)      # the lens moves it less
    if margin <= cx <= camera.width - margin and margin <= cy <= camera.height - margin:
        return 1.0                             # far inside: no need to trace it (most discs)
    ring = complex(cx, cy) + r * _CIRCLE
    ideal = np.column_stack([ring.real, ring.imag])
    _, share = visible_part(ctr.distort_px(ideal, camera.matrix, camera.distortion), camera.width, camera.height)
    return share


def led_fixes(outlined: list[OutlinedLed], camera: CameraModel) -> list[LedFix]:
    """Every luminaire's LedFix, their centres distorted in one call."""
    if not outlined:
        return []
    centres = ctr.distort_px(np.array([f.centre for f in outlined]), camera.matrix, camera.distortion)
    return [f.to_led_fix(c) for f, c in zip(outlined, centres)]
