"""The positioning pipeline's detector and decoder, as the dataset tools use them.

`find_leds` runs the pipeline's ROI detection (`rig.vision.detect`) and region measurement
(`rig.vision.centre.measure_region`; a region holding two neighbouring discs is measured again
with the first masked out), then fits a circle to the left and right edges of each
region's support so the box covers the whole disc — also its top and bottom rows, which may fall
in a dark stripe — clipped to the frame, as a labelled box should. `identify` names each LED with
the frequency decoder (`rig.vision.decode`) or an ONNX classifier. All coupling to rig.vision
lives here.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from rig.learn.crops import MIN_VISIBLE, letterbox_crop
from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.vision.centre import measure_region
from rig.vision.decode import FrequencyDecoder, RowProfile
from rig.vision.detect import DetectorSettings, detect_regions
from rig.vision.frames import FrameView


@dataclass
class FoundLed:
    bbox: tuple[float, float, float, float]   # x0, y0, x1, y1 pixel edges, clipped to the frame
    circle: tuple[float, float, float]        # centre x, y (pixel centres) and radius, px
    visible_fraction: float
    profile: RowProfile
    led_id: str | None = None
    score: float = 0.0


def fit_circle(points: np.ndarray) -> tuple[float, float, float] | None:
    """Least-squares circle (Kåsa) through (n, 2) points; None when degenerate."""
    if len(points) < 5:
        return None
    x, y = points[:, 0], points[:, 1]
    a = np.stack([x, y, np.ones_like(x)], 1)
    sol, *_ = np.linalg.lstsq(a, x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r2 = sol[2] + cx * cx + cy * cy
    return (float(cx), float(cy), float(np.sqrt(r2))) if r2 > 0 else None


def visible_fraction(circle, width: int, height: int) -> float:
    """Share of the disc's area inside the frame [-0.5, W-0.5] × [-0.5, H-0.5]."""
    cx, cy, r = circle
    ang = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    rim = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], 1).astype(np.float32)
    frame = np.array([[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]],
                     np.float32)
    area, _ = cv2.intersectConvexConvex(rim, frame)
    return float(min(max(area, 0.0) / abs(cv2.contourArea(rim)), 1.0))


def _overlaps(circle, discs: list[FoundLed]) -> bool:
    """Luminaires do not overlap: a circle far inside an earlier one is not another disc."""
    return any(np.hypot(circle[0] - d.circle[0], circle[1] - d.circle[1]) < 1.6 * max(circle[2], d.circle[2])
               for d in discs)


def _leaves_region(circle, bbox, view: FrameView) -> bool:
    """True when the circle sticks out of the region's box on a side that is not the frame's edge."""
    cx, cy, r = circle
    x0, y0, x1, y1 = bbox
    slack = 0.15 * r
    return ((cx - r < x0 - slack and x0 > 0) or (cy - r < y0 - slack and y0 > 0)
            or (cx + r > x1 + slack and x1 < view.width) or (cy + r > y1 + slack and y1 < view.height))


def _edge_points(support: np.ndarray, origin, scale: int, frame_width: int, offset=(0, 0)) -> np.ndarray:
    """Left and right support edges of each row, full-resolution pixels (+ `offset`), those on
    the frame's left or right border dropped."""
    rows = np.flatnonzero(support.any(axis=1))
    left = np.argmax(support[rows], axis=1)
    right = support.shape[1] - np.argmax(support[rows][:, ::-1], axis=1)
    ys = offset[1] + origin[1] + (rows + 0.5) * scale - 0.5
    xl = offset[0] + origin[0] + left * scale - 0.5            # pixel edge left of the first lit pixel
    xr = offset[0] + origin[0] + right * scale - 0.5
    pts = np.concatenate([np.stack([xl, ys], 1), np.stack([xr, ys], 1)])
    keep = (pts[:, 0] > 0.5) & (pts[:, 0] < frame_width - 1.5)
    return pts[keep]


def find_leds(view: FrameView, room: Room, camera: CameraModel, min_visible: float = MIN_VISIBLE) -> list[FoundLed]:
    """Every luminaire at least `min_visible` in the frame, with a tight box and its row profile."""
    camera = camera.scaled_to(view.width, view.height)
    settings = DetectorSettings.for_room(room, camera)
    regions, background = detect_regions(view, settings)
    found: list[FoundLed] = []
    for region in regions:
        for led in _discs_in_region(view, region, settings, background, camera.row_time_us * 1e-6):
            # overlapping regions can see the same disc twice
            if led.visible_fraction >= min_visible and not any(_same_disc(led, other) for other in found):
                found.append(led)
    return found


def _same_disc(a: FoundLed, b: FoundLed) -> bool:
    return np.hypot(a.circle[0] - b.circle[0], a.circle[1] - b.circle[1]) < 0.5 * max(a.circle[2], b.circle[2])


def _discs_in_region(view, region, settings, background, row_time_s, max_discs: int = 4):
    """The discs of one region. The detector may group two neighbouring luminaires into one
    region; each disc found is masked out and the region measured again for another."""
    x0, y0, x1, y1 = region.bbox
    sub = np.array(view.data[y0:y1, x0:x1])           # a copy: discs get masked in it
    sub_view = FrameView(sub, pattern=view.pattern, black_level=view.black_level)
    sub_region = replace(region, bbox=(0, 0, x1 - x0, y1 - y0))
    min_area = 0.5 * MIN_VISIBLE * np.pi / 4 * settings.nominal_diameter_px ** 2
    discs = []
    for _ in range(max_discs):
        m = measure_region(sub_view, sub_region, settings, background, row_time_s)
        if m is None or m.support_area_px < min_area:
            break
        points = _edge_points(m.support, m.origin, m.scale, view.width, (x0, y0))
        circle = fit_circle(points)
        if circle is None:
            break
        cx, cy, r = circle
        if discs and (_leaves_region(circle, region.bbox, view) or _overlaps(circle, discs)
                      or m.support_area_px < MIN_VISIBLE * np.pi * r * r):
            break       # a rim left by the mask, or the rest of a disc another region holds whole
        bbox = (max(cx - r + 0.5, 0.0), max(cy - r + 0.5, 0.0),
                min(cx + r + 0.5, float(view.width)), min(cy + r + 0.5, float(view.height)))
        discs.append(FoundLed(bbox, circle, visible_fraction(circle, view.width, view.height), m.profile))
        yy, xx = np.ogrid[:sub.shape[0], :sub.shape[1]]
        inside = (xx + x0 - cx) ** 2 + (yy + y0 - cy) ** 2 <= (1.1 * r + 3) ** 2
        sub[inside] = np.asarray(background + view.black_level).astype(sub.dtype)
    return discs


def grey_image(view: FrameView) -> np.ndarray:
    """The whole frame as one grey float32 image."""
    return view.crop(0, 0, view.width, view.height, 1)


def identify(found: list[FoundLed], view: FrameView, room: Room, classifier=None) -> list[FoundLed]:
    """Name each LED with `classifier` (a LedClassifier) or, when None, the frequency decoder.
    LEDs that cannot be named (an unknown frequency, no stripes) are dropped."""
    named = []
    if classifier is not None:
        results = classifier.classify(grey_image(view), [f.bbox for f in found])
        for led, res in zip(found, results):
            led.led_id, led.score = res.led_id, res.score
            named.append(led)
        return named
    decoder = FrequencyDecoder(room)
    for led in found:
        decoded = decoder.decode(led.profile)
        if decoded.best >= 0:
            led.led_id, led.score = room.leds[decoded.best].id, decoded.score
            named.append(led)
    return named


def crops_of(found: list[FoundLed], view: FrameView, recipe=letterbox_crop) -> list[np.ndarray]:
    gray = grey_image(view)
    return [recipe(gray, led.bbox) for led in found]
