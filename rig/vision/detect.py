"""Luminaire detection: the thesis's ROI algorithm, run on a small image so it costs little.

Thesis (section 4, Fig. 4.18): grey, median blur, threshold, erosion/dilation, contours, group the
stripes of one luminaire, keep boxes of at least 1/3 of a full luminaire. Here the same steps run
on a grey image reduced by a power of two chosen from the geometry (the nominal luminaire stays
>= ~9 px across), the threshold adapts to the frame's background and noise, and stripes are
grouped explicitly: two blobs belong to one luminaire when their columns overlap, the dark gap
between them is no longer than the longest off-time of the room's slowest LED, and their chords
are centred on one line. A group is never allowed to grow much taller than wide, which keeps two
luminaires stacked in the image apart.

Everything scale-dependent comes from the room and camera files (`DetectorSettings.for_room`),
nothing from the simulator. Regions are coarse: `rig.vision.centre` does the fine work inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.stats import median
from rig.vision.frames import FrameView


@dataclass(frozen=True)
class DetectorSettings:
    coarse_factor: int            # full-resolution pixels per coarse pixel (even)
    gap_rows: float               # longest dark gap inside one luminaire, sensor rows
    nominal_diameter_px: float    # a luminaire straight overhead with the camera on the floor
    min_visible_fraction: float = 1 / 3
    max_regions: int = 64

    @classmethod
    def for_room(cls, room: Room, camera: CameraModel, min_visible_fraction: float = 1 / 3) -> "DetectorSettings":
        """Scales from geometry: luminaire size in pixels and stripe period in rows."""
        nominal = nominal_diameter_px(room, camera)
        factor = 2
        while factor * 2 <= 16 and nominal / (factor * 2) >= 9:
            factor *= 2
        gap = 0.0
        if camera.row_time_us:
            period_rows = 1e6 / (float(room.frequencies.min()) * camera.row_time_us)
            exposure_rows = (camera.exposure_us or 0.0) / camera.row_time_us
            gap = 0.5 * period_rows + exposure_rows + 1
        return cls(factor, gap, nominal, min_visible_fraction)


def nominal_diameter_px(room: Room, camera: CameraModel) -> float:
    """Smallest luminaire of the room seen from the floor straight below, in pixels."""
    sizes = [camera.fx * led.diameter_m / max(led.position_m[2], 0.1) for led in room.leds]
    return float(min(sizes))


@dataclass(frozen=True)
class Region:
    """A candidate luminaire: where it is, its coarse mask, how much of it is in the frame."""
    bbox: tuple[int, int, int, int]       # x0, y0, x1, y1 full-resolution pixels, end exclusive
    coarse_bbox: tuple[int, int, int, int]
    mask: np.ndarray                      # bool, coarse pixels of the group within coarse_bbox
    factor: int                           # full-resolution pixels per mask pixel
    touches_border: bool
    visible_fraction: float               # estimate; the centre fit refines it
    peak: float                           # brightest coarse value above background

    @property
    def center_px(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.bbox
        return (0.5 * (x0 + x1 - 1), 0.5 * (y0 + y1 - 1))


def detect_regions(view: FrameView, settings: DetectorSettings) -> tuple[list[Region], float]:
    """Candidate luminaires of a frame, brightest first, and the frame's background level."""
    factor = settings.coarse_factor
    coarse = view.coarse(factor)
    step = max(1, int(round(math.sqrt(coarse.size / 20_000))))
    sample = coarse[::step, ::step]            # ~20k pixels are plenty for two medians
    background = median(sample)
    noise = max(1.4826 * median(np.abs(sample - background)), _noise_floor(view))
    smooth = cv2.medianBlur(coarse, 3)
    peak = float(smooth.max()) - background
    if peak < 20 * noise:
        return [], background
    threshold = background + max(8 * noise, 0.05 * peak)
    mask: np.ndarray = (smooth > threshold).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    # BBDT labels and measures exactly as the default (Spaghetti) does, at a third of its cost
    # with statistics on this OpenCV
    count, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_BBDT)
    boxes = [tuple(int(v) for v in stats[i, :4]) for i in range(1, count) if stats[i, 4] >= 2]
    ids = [i for i in range(1, count) if stats[i, 4] >= 2]
    groups = _group_stripes(boxes, settings.gap_rows / factor + 1, coarse.shape)
    regions = []
    for members in groups:
        region = _make_region([ids[m] for m in members], labels, stats, coarse, background, view, settings)
        if region is not None:
            regions.append(region)
    regions.sort(key=lambda r: -r.peak * r.mask.sum())
    return regions[: settings.max_regions], background


def _noise_floor(view: FrameView) -> float:
    return 0.5 if view.data.dtype != np.float32 else 1e-4


def _group_stripes(boxes, gap: float, shape) -> list[list[int]]:
    """Union of stripe boxes (x, y, w, h) into luminaires, closest gaps first.

    Two groups join when their columns overlap, the dark gap between them is short enough, the
    union is not much taller than wide (two luminaires stacked), and their chords share a
    midpoint: the horizontal chords of one disc (or near-circular ellipse) are centred on one
    line, a diagonal neighbour's are not. Chords cut by the frame's side are not compared.
    """
    height, width = shape
    parent = list(range(len(boxes)))
    extent = [list(b) for b in boxes]          # group box: x, y, w, h
    # per group: sum of (chord midpoint * weight) and weight, over chords not cut by a side
    mids = [[(b[0] + b[2] / 2) * b[3], float(b[3])] if b[0] > 0 and b[0] + b[2] < width else [0.0, 0.0]
            for b in boxes]

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    pairs = []
    for i, a in enumerate(boxes):
        for j in range(i + 1, len(boxes)):
            b = boxes[j]
            overlap = min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0])
            vgap = max(b[1] - (a[1] + a[3]), a[1] - (b[1] + b[3]))
            if overlap > 0 and vgap <= gap:
                pairs.append((max(vgap, 0), i, j))
    pairs.sort()
    for _, i, j in pairs:
        ri, rj = find(i), find(j)
        if ri == rj:
            continue
        a, b = extent[ri], extent[rj]
        overlap = min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0])
        if overlap < 0.4 * min(a[2], b[2]):
            continue
        x0, y0 = min(a[0], b[0]), min(a[1], b[1])
        x1, y1 = max(a[0] + a[2], b[0] + b[2]), max(a[1] + a[3], b[1] + b[3])
        at_border = x0 == 0 or x1 >= width or y0 == 0 or y1 >= height
        if (y1 - y0) > 1.5 * (x1 - x0) + 2 and not at_border:
            continue                           # two luminaires stacked, not one
        ma, mb = mids[ri], mids[rj]
        if ma[1] > 0 and mb[1] > 0 and abs(ma[0] / ma[1] - mb[0] / mb[1]) > 0.3 * max(a[2], b[2]) + 1:
            continue                           # chords centred apart: two luminaires side by side
        parent[rj] = ri
        extent[ri] = [x0, y0, x1 - x0, y1 - y0]
        mids[ri] = [ma[0] + mb[0], ma[1] + mb[1]]
    groups: dict[int, list[int]] = {}
    for i in range(len(boxes)):
        groups.setdefault(find(i), []).append(i)
    return list(groups.values())


def _make_region(labels_in_group, labels, stats, coarse, background, view, settings) -> Region | None:
    factor = settings.coarse_factor
    xs = [stats[i, 0] for i in labels_in_group]
    ys = [stats[i, 1] for i in labels_in_group]
    xe = [stats[i, 0] + stats[i, 2] for i in labels_in_group]
    ye = [stats[i, 1] + stats[i, 3] for i in labels_in_group]
    cx0, cy0, cx1, cy1 = min(xs), min(ys), max(xe), max(ye)
    member = np.zeros(stats.shape[0], bool)   # a lookup per label: cheaper than np.isin
    member[labels_in_group] = True
    mask = member[labels[cy0:cy1, cx0:cx1]]
    ch, cw = coarse.shape
    touches = cx0 == 0 or cy0 == 0 or cx1 >= cw or cy1 >= ch
    extent_px = max(cx1 - cx0, cy1 - cy0) * factor
    if extent_px < 0.25 * settings.nominal_diameter_px:
        return None
    fraction = 1.0
    if touches:
        diameter = max(extent_px, 0.6 * settings.nominal_diameter_px)
        fraction = min(1.0, _filled_area(mask) * factor ** 2 / (math.pi / 4 * diameter ** 2))
        if fraction < 0.8 * settings.min_visible_fraction:
            return None
    margin = 2 * factor
    x0 = max(cx0 * factor - margin, 0)
    y0 = max(cy0 * factor - margin, 0)
    x1 = view.width if cx1 >= cw else min(cx1 * factor + margin, view.width)
    y1 = view.height if cy1 >= ch else min(cy1 * factor + margin, view.height)
    x0, y0 = x0 - x0 % 4, y0 - y0 % 4          # keeps the Bayer phase and block alignment
    peak = float(coarse[cy0:cy1, cx0:cx1][mask].max()) - background
    return Region((x0, y0, x1, y1), (cx0, cy0, cx1, cy1), mask, factor, touches, fraction, peak)


def _filled_area(mask: np.ndarray) -> float:
    """Area of a striped blob with its dark stripes filled: mean chord of lit rows x row span."""
    lit = np.flatnonzero(mask.any(axis=1))
    if lit.size == 0:
        return 0.0
    first = np.argmax(mask[lit], axis=1)
    last = mask.shape[1] - np.argmax(mask[lit][:, ::-1], axis=1)
    return float(np.mean(last - first)) * (lit[-1] - lit[0] + 1)
