"""Simulated training crops: one luminaire at a time, rendered through a window of the sensor.

A window of the sensor is itself a camera: the same intrinsics with the principal point shifted
by the window's corner, the same distortion and row time. So a luminaire can be rendered in a
small window around its image (a few ms) instead of a full 3280×2464 frame, and a window clipped
by the sensor's edge cuts the luminaire exactly as the full frame would. The crop is cut at the
truth box (optionally jittered, as a detector's box would be) and made into a crop by every
recipe of crops.py: the letterbox of §4.3, the whole-disc crop and the fixed-time crop.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from rig.imaging.grey import to_grey
from rig.vision.crops import (DISC_RECIPE, MIN_VISIBLE, ROWS_RECIPE, ROWS_SPAN_US, disc_crop, keeps_region,
                             letterbox_crop, rows_crop)
from rig.model.camera import CameraModel, visible_part
from rig.model.pose import Pose
from rig.model.room import Led, Room
from rig.model.points import CAMERA_HEIGHT_M
from rig.sim.render import SceneOptions, Simulator


@dataclass(frozen=True)
class Geometry:
    """Where the rig stands while the crops are taken (defaults: the thesis's capture, §4)."""
    height_m: float = CAMERA_HEIGHT_M
    height_jitter_m: float = 0.01
    tilt_deg: float = 1.0              # the rig is levelled by hand: up to this much about X and Y
    floor_margin_m: float = 0.3        # camera positions span the room's LED footprint plus this


@dataclass
class CropSet:
    crops: np.ndarray            # (N, 150, 150) float32, 0..1: the thesis's letterbox of the box
    labels: np.ndarray           # (N,) class index into `classes`
    classes: list[str]
    visible_fraction: np.ndarray  # (N,)
    cut: np.ndarray              # (N,) bool: the luminaire is cut by the image border
    exposure_us: np.ndarray      # (N,)
    hooked: list = field(default_factory=list)
    disc_crops: np.ndarray | None = None   # (N, 150, 150): the same LEDs as crops.disc_crop makes them
    row_crops: np.ndarray | None = None    # (N, 150, 150): the same LEDs as crops.rows_crop makes them
    row_span_us: float | None = None       # the time span of row_crops' window

    def for_recipe(self, recipe: str, span_us: float | None = None) -> np.ndarray:
        """The crops made by `recipe` (for the fixed-time recipe: of the window `span_us` long)."""
        if recipe == DISC_RECIPE:
            if self.disc_crops is None:
                raise ValueError("this crop set has no disc crops")
            return self.disc_crops
        if recipe == ROWS_RECIPE:
            if self.row_crops is None:
                raise ValueError("this crop set has no fixed-time crops")
            if span_us is not None and abs(span_us - (self.row_span_us or 0.0)) > 1e-3:
                raise ValueError(f"the fixed-time crops span {self.row_span_us} µs, not {span_us}")
            return self.row_crops
        return self.crops


def window_camera(camera: CameraModel, x0: int, y0: int, x1: int, y1: int) -> CameraModel:
    """The camera that sees only pixels [x0, x1) × [y0, y1) of `camera`."""
    k = camera.matrix.copy()
    k[0, 2] -= x0
    k[1, 2] -= y0
    return replace(camera, matrix=k, width=x1 - x0, height=y1 - y0, source=f"{camera.source}[window]")


def visible_box(sim: Simulator, pose: Pose, led: Led):
    """(bbox in pixel edges, visible fraction, full diameter px) of `led` in `sim`'s full frame, or
    None: the box of its outline's part inside the frame (rig.model.camera.visible_part), as the
    simulator's truth box."""
    rim = sim.outline_px(pose, led.position, led.diameter_m)
    if rim is None:
        return None
    inside, share = visible_part(rim, sim.camera.width, sim.camera.height)
    if inside is None:
        return None
    bbox = (float(inside[:, 0].min()) + 0.5, float(inside[:, 1].min()) + 0.5,
            float(inside[:, 0].max()) + 0.5, float(inside[:, 1].max()) + 0.5)
    rim = rim.astype(np.float32)
    diameter = float(max(np.ptp(rim[:, 0]), np.ptp(rim[:, 1])))
    return bbox, share, diameter


def random_pose(room: Room, geometry: Geometry, rng: np.random.Generator) -> Pose:
    xy = room.positions[:, :2]
    lo, hi = xy.min(0) - geometry.floor_margin_m, xy.max(0) + geometry.floor_margin_m
    x, y = rng.uniform(lo, hi)
    z = geometry.height_m + rng.uniform(-1, 1) * geometry.height_jitter_m
    tx, ty = rng.uniform(-1, 1, 2) * geometry.tilt_deg
    return Pose.upward([x, y, z], rng.uniform(0, 360), tx, ty)


def render_crop(sim: Simulator, pose: Pose, led: Led, bbox, seed: int, jitter: float,
                rng: np.random.Generator, context: float = 0.0, span_us: float = ROWS_SPAN_US):
    """Render `led` alone in a window around `bbox` and cut the box, each edge moved by a
    normal error of `jitter` × the box's longer side (a detector's boxes are not exact).
    `context` widens the window by that many box sizes of dark ceiling on every side (what a
    detector needs to see a background). Returns (letterbox crop, disc crop, fixed-time crop of
    `span_us`, window RGB image, window camera)."""
    cam = sim.camera
    side = max(bbox[2] - bbox[0], bbox[3] - bbox[1])
    jitter_px = jitter * side
    margin = 8 + 3 * jitter_px + context * side
    # even corners keep the window's Bayer phase equal to the full frame's
    x0 = max(int(np.floor(bbox[0] - margin)) & ~1, 0)
    y0 = max(int(np.floor(bbox[1] - margin)) & ~1, 0)
    x1 = min(int(np.ceil(bbox[2] + margin)), cam.width)
    y1 = min(int(np.ceil(bbox[3] + margin)), cam.height)
    window = Simulator(sim.room.with_leds([led]), window_camera(cam, x0, y0, x1, y1), sim.sensor, sim.scene)
    rgb = window.render(pose, seed=seed).demosaic()
    box = np.asarray(bbox, float) - [x0, y0, x0, y0] + rng.normal(0, jitter_px, 4)
    box = np.clip(box, 0, [x1 - x0, y1 - y0, x1 - x0, y1 - y0])
    gray = to_grey(rgb)
    rows = span_us / cam.row_time_us
    return letterbox_crop(gray, box), disc_crop(gray, box), rows_crop(gray, box, rows=rows), rgb, window.camera


def random_scene(rng: np.random.Generator) -> SceneOptions:
    """Brightness, background, blur and frequency drift a real capture might show."""
    return SceneOptions(peak_level=float(rng.uniform(0.35, 0.95)), ambient_level=float(rng.uniform(0.0, 0.02)),
                        blur_sigma_px=float(rng.uniform(0.5, 1.5)), duty=float(rng.uniform(0.45, 0.55)),
                        frequency_error=float(rng.normal(0, 0.003)))


def simulate_crops(room: Room, camera: CameraModel, per_class: int, seed: int = 0,
                   geometry: Geometry = Geometry(), exposures_us=(None,), jitter: float = 0.025,
                   cut_share: float = 0.3, progress=None, window_hook=None,
                   span_us: float = ROWS_SPAN_US) -> CropSet:
    """`per_class` crops of every LED of `room`, from random poses of `geometry`.

    About `cut_share` of each class are luminaires cut by the image border (⅓ to 95 % visible);
    `exposures_us` lists the exposures to mix (None: the camera file's). `window_hook(rgb, camera)`,
    when given, is called with each rendered window (with dark context around it) and its results
    are kept in `CropSet.hooked` (e.g. what the frequency decoder makes of the same LED).
    """
    rng = np.random.default_rng(seed)
    classes = [led.id for led in room.leds]
    crops, discs, rowed, labels, fractions, cuts, exposures, hooked = [], [], [], [], [], [], [], []
    context = 1.0 if window_hook else 0.0
    for cls, led in enumerate(room.leds):
        want_cut = int(round(per_class * cut_share))
        made = made_cut = 0
        while made < per_class:
            exposure = exposures_us[int(rng.integers(len(exposures_us)))]
            cam = camera.with_timing(exposure_us=exposure)
            sim = Simulator(room, cam, scene=random_scene(rng))
            pose = random_pose(room, geometry, rng)
            seen = visible_box(sim, pose, led)
            if seen is None:
                continue
            bbox, fraction, diameter = seen
            is_cut = fraction < 0.999
            if is_cut and (made_cut >= want_cut or fraction > 0.95):
                continue
            if not is_cut and made - made_cut >= per_class - want_cut:
                continue
            # the thesis's rule on the box, and its intent (a third of the disc) on the area
            if fraction < MIN_VISIBLE or not keeps_region(bbox[2] - bbox[0], bbox[3] - bbox[1], diameter):
                continue
            crop, disc, rows, rgb, window = render_crop(sim, pose, led, bbox, int(rng.integers(2**31)), jitter,
                                                        rng, context, span_us)
            crops.append(crop)
            discs.append(disc)
            rowed.append(rows)
            if window_hook:
                hooked.append(window_hook(rgb, window))
            labels.append(cls); fractions.append(fraction); cuts.append(is_cut)
            exposures.append(cam.exposure_us)
            made += 1
            made_cut += is_cut
            if progress:
                progress(1)
    return CropSet(np.stack(crops), np.array(labels), classes, np.array(fractions), np.array(cuts),
                   np.array(exposures), hooked, np.stack(discs), np.stack(rowed), span_us)
