"""The positioning pipeline's own stages, as the dataset tools use them: no second pipeline.

`find_leds` runs the `Locator`'s public stages in its order: ROI detection
(`rig.vision.detect`), region measurement and the frequency reading (`Locator.measure`), the IDs
with the frame's one common row time (`Locator.decode`), and the centre stage's outline and
circle (`rig.vision.centre_stage.outline_circle`: sub-pixel outline, undistorted, pruned of stray
points unless the border cuts the disc). A label's box is that circle back in image pixels (its
rim distorted through the lens), so it is the disc the Locator fits, also over its top and bottom
rows, which may fall in a dark stripe, clipped to the frame as a labelled box should be.
`identify` names each LED with that decoding or an ONNX classifier; `name_by_pose` then checks
those names against the pose the Locator solves from the same frame (a disc cut to a few rows by
the border can decode as its neighbour: the pose knows better). When such a wrong name leaves the
frame without a pose, the whole discs alone are solved (two of them fix a pose from their
outlines) and the pose is confirmed with every disc renamed. Under that pose a disc cut by the
border is boxed as the simulator's truth box is defined: the visible part of its projected
outline, clipped to the frame (scaled by how large this frame's lit discs are against their
projections, as every box the pose makes).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rig.vision.crops import MIN_VISIBLE, letterbox_crop
from rig.model.camera import CameraModel, visible_part
from rig.model.room import Room
from rig.vision.centre import RegionMeasurement, distort_px
from rig.vision.centre_stage import outline_circle
from rig.vision.decode import Decoded, RowProfile
from rig.vision.detect import detect_regions
from rig.vision.frames import FrameView
from rig.vision.locator import Locator
from rig.vision.results import IdentifiedRegion

_RIM_ANGLES = np.linspace(0, 2 * np.pi, 180, endpoint=False)   # points on a disc's rim, for its box


@dataclass
class FoundLed:
    bbox: tuple[float, float, float, float]   # x0, y0, x1, y1 pixel edges, clipped to the frame
    circle: tuple[float, float, float]        # centre x, y (pixel centres) and radius, px
    visible_fraction: float
    profile: RowProfile
    led_id: str | None = None
    score: float = 0.0
    measurement: RegionMeasurement | None = None   # the region as measured (rig.vision.centre), if found
    decoded: Decoded | None = None            # the decoder's reading (Locator.decode), if measured

    @property
    def cut(self) -> bool:
        return self.visible_fraction < 0.999 or (self.measurement is not None
                                                 and self.measurement.region.touches_border)


def find_leds(view: FrameView, room: Room, camera: CameraModel, min_visible: float = MIN_VISIBLE) -> list[FoundLed]:
    """Every luminaire at least `min_visible` in the frame, with a tight box, its row profile and
    the decoder's reading of it (see the module)."""
    locator = Locator(room, camera)
    camera, settings = locator.for_size(view.width, view.height)
    regions, background = detect_regions(view, settings)
    measured, _ = locator.measure(view, regions, settings, background, camera)
    readings, *_ = locator.decode(measured)
    found: list[FoundLed] = []
    for region, decoded in zip(measured, readings):
        led = _disc_of(view, region.measurement, decoded, camera)
        # overlapping regions can see the same disc twice
        if led is not None and led.visible_fraction >= min_visible and not any(_same_disc(led, o) for o in found):
            found.append(led)
    return found


def _disc_of(view: FrameView, m, decoded: Decoded, camera: CameraModel) -> FoundLed | None:
    """The disc of one measured region, outlined and fitted as the Locator does, in image pixels:
    the circle's rim distorted back through the lens, its box and its mean radius about the
    distorted centre."""
    _, fit = outline_circle(view, m, camera)
    if fit is None:
        return None
    cx, cy, r, _rms = fit
    ideal_rim = np.stack([cx + r * np.cos(_RIM_ANGLES), cy + r * np.sin(_RIM_ANGLES)], 1)
    rim = distort_px(np.vstack([ideal_rim, [[cx, cy]]]), camera.matrix, camera.distortion)
    rim, centre = rim[:-1], rim[-1]
    radius = float(np.mean(np.hypot(*(rim - centre).T)))
    bbox = (max(float(rim[:, 0].min()) + 0.5, 0.0), max(float(rim[:, 1].min()) + 0.5, 0.0),
            min(float(rim[:, 0].max()) + 0.5, float(view.width)), min(float(rim[:, 1].max()) + 0.5, float(view.height)))
    circle = (float(centre[0]), float(centre[1]), radius)
    return FoundLed(bbox, circle, visible_part(rim, view.width, view.height)[1], m.profile,
                    measurement=m, decoded=decoded)


def _same_disc(a: FoundLed, b: FoundLed) -> bool:
    return np.hypot(a.circle[0] - b.circle[0], a.circle[1] - b.circle[1]) < 0.5 * max(a.circle[2], b.circle[2])


def grey_image(view: FrameView) -> np.ndarray:
    """The whole frame as one grey float32 image."""
    return view.crop(0, 0, view.width, view.height, 1)


def identify(found: list[FoundLed], view: FrameView, room: Room, classifier=None) -> list[FoundLed]:
    """Name each LED with `classifier` (a LedClassifier) or, when None, the frequency decoder's
    reading of it (`find_leds`: the Locator's, with the frame's common row time). LEDs that
    cannot be named (an unknown frequency, no stripes) are dropped."""
    named = []
    if classifier is not None:
        results = classifier.classify(grey_image(view), [f.bbox for f in found])
        for led, res in zip(found, results):
            led.led_id, led.score = res.led_id, res.score
            named.append(led)
        return named
    for led in found:
        if led.decoded is not None and led.decoded.best >= 0:
            led.led_id, led.score = room.leds[led.decoded.best].id, led.decoded.score
            named.append(led)
    return named


def crops_of(found: list[FoundLed], view: FrameView, recipe=letterbox_crop) -> list[np.ndarray]:
    gray = grey_image(view)
    return [recipe(gray, led.bbox) for led in found]


def name_by_pose(found: list[FoundLed], view: FrameView, room: Room, camera: CameraModel,
                 min_visible: float = MIN_VISIBLE) -> tuple[list[FoundLed], list[FoundLed]]:
    """(found, missed) checked against the pose the Locator solves from this frame, where that
    pose rests on at least three luminaires (otherwise `found` as it is and nothing missed).

    Each found disc is renamed after the room LED whose centre the pose projects inside it (within
    a third of its radius). `missed` are the room LEDs the pose puts at least `min_visible` in the
    frame where no disc was found (mostly discs cut by the border). Those, and the found discs cut
    by the border, are boxed as the visible part of their projected outline, scaled by how large
    the found discs of this frame are against their projections (a lit face smaller than the
    housing), clipped to the frame; the missed carry no row profile."""
    camera = camera.scaled_to(view.width, view.height)
    result = _frame_pose(found, view, room, camera)
    if result is None:
        return found, []
    rims = _projected_rims(result, room, camera)
    matched = _rename(found, rims)
    ratios = [led.circle[2] / _radius(rims[led_id]) for led, led_id in matched]
    scale = float(np.median(ratios)) if ratios else 1.0
    for led, led_id in matched:
        if led.cut:
            box, fraction = _visible_box(rims[led_id], scale, view.width, view.height)
            if box is not None:
                led.bbox, led.visible_fraction = box, fraction
    missed = []
    centres = {led_id: rim.mean(0) for led_id, rim in rims.items()}
    for led_id, rim in rims.items():
        c, r = centres[led_id], _radius(rim) * scale
        if any(np.hypot(*(c - f.circle[:2])) < max(r, f.circle[2]) for f in found):
            continue
        box, fraction = _visible_box(rim, scale, view.width, view.height)
        if box is not None and fraction >= min_visible:
            missed.append(FoundLed(box, (float(c[0]), float(c[1]), r), fraction, None, led_id, 0.0))
    return found, missed


def _frame_pose(found: list[FoundLed], view: FrameView, room: Room, camera: CameraModel):
    """The Locator's pose of the frame, resting on three luminaires or more, or None. When the
    Locator finds none, a wrong name on a cut disc may be why: the whole discs alone give a first
    pose (from their outlines when there are two), every disc is renamed under it, and the pose is
    kept only if all of them, so renamed, solve to one resting on three or more."""
    locator = Locator(room, camera)
    result = locator.locate_view(view)
    if result.ok and sum(f.used for f in result.leds) >= 3:
        return result
    index = {led.id: n for n, led in enumerate(room.leds)}
    usable = [f for f in found if f.measurement is not None and f.led_id in index]
    whole = [f for f in usable if not f.cut]
    if len(whole) < 2 or len(whole) == len(usable):
        return None
    first = locator.solve_identified(view, [_as_identified(f, index) for f in whole])
    if not first.ok:
        return None
    names = dict((id(led), led_id) for led, led_id in _rename(usable, _projected_rims(first, room, camera),
                                                              apply=False))
    if len(set(names.values())) < len(names):
        return None                                  # two discs where one LED should be
    renamed = [_as_identified(f, index, names[id(f)]) for f in usable if id(f) in names]
    confirmed = locator.solve_identified(view, renamed)
    if not confirmed.ok or sum(f.used for f in confirmed.leds) < 3:
        return None
    _rename(usable, _projected_rims(confirmed, room, camera))
    return confirmed


def _as_identified(found: FoundLed, index: dict[str, int], led_id: str | None = None) -> IdentifiedRegion:
    """A measured disc as the Locator's input, named `led_id` (default: its own name)."""
    name = led_id or found.led_id
    if found.measurement is None or name is None:
        raise ValueError("only a measured, named disc can be handed to the Locator")
    return IdentifiedRegion(found.measurement, index[name], found.score)


def _rename(found: list[FoundLed], rims: dict[str, np.ndarray], apply: bool = True) -> list[tuple[FoundLed, str]]:
    """(disc, room LED) for each disc whose centre lies within a third of its radius of where
    `rims` (projected outlines) put a room LED's centre; the discs are renamed unless `apply` is false."""
    centres = {led_id: rim.mean(0) for led_id, rim in rims.items()}
    matched = []
    for led in found:
        cx, cy, r = led.circle
        dist = {led_id: float(np.hypot(*(c - (cx, cy)))) for led_id, c in centres.items()}
        nearest = min(dist, key=lambda led_id: dist[led_id], default=None)
        if nearest is not None and dist[nearest] < r / 3:
            if apply:
                led.led_id = nearest
            matched.append((led, nearest))
    return matched


def _visible_box(rim: np.ndarray, scale: float, width: int, height: int):
    """(box, visible fraction) of a projected outline scaled about its centre by `scale`: its part
    inside the frame [-0.5, W-0.5] x [-0.5, H-0.5], as the simulator's truth box (bench IoU), in
    pixel edges (+0.5, as every label box); (None, 0) when none of it is inside."""
    centre = rim.mean(0)
    inside, share = visible_part(centre + scale * (rim - centre), width, height)
    if inside is None:
        return None, 0.0
    inside = inside.astype(np.float64) + 0.5
    box = (max(float(inside[:, 0].min()), 0.0), max(float(inside[:, 1].min()), 0.0),
           min(float(inside[:, 0].max()), float(width)), min(float(inside[:, 1].max()), float(height)))
    return box, share


def _radius(rim: np.ndarray) -> float:
    return float(np.mean(np.hypot(*(rim - rim.mean(0)).T)))


def _projected_rims(result, room: Room, camera: CameraModel) -> dict[str, np.ndarray]:
    """Every room LED's outline (120 points) in image pixels under the result's pose, for those in
    front of the camera, in the handedness (the file's or its mirror) under which the pose's own
    LEDs land where they were measured."""
    pose = result.pose
    ang = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    best, best_err = {}, np.inf
    for geometry in (room, room.mirrored()):
        rims = {}
        for led in geometry.leds:
            r = led.diameter_m / 2
            pts = np.asarray(led.position_m, np.float64) + np.stack([r * np.cos(ang), r * np.sin(ang), 0 * ang], 1)
            cam = pose.to_camera(pts)
            if np.all(cam[:, 2] > 1e-3):
                img, _ = cv2.projectPoints(cam, np.zeros(3), np.zeros(3), camera.matrix, camera.distortion)
                rims[led.id] = img.reshape(-1, 2)
        used = [f for f in result.leds if f.used and f.id in rims]
        err = np.mean([np.hypot(*(rims[f.id].mean(0) - f.center_px)) for f in used]) if used else np.inf
        if err < best_err:
            best, best_err = rims, err
    return best
