"""A detector's box as a region of the ROI pipeline: the pixels inside it, measured as the Locator does.

A YOLO detector (rig.vision.yolo) says where a luminaire is and which one it is, but its box is a
coarse estimate of the disc's extent (a few pixels of the network's 0.27x input). `measure_box`
turns a box into the `RegionMeasurement` the Locator's centre stage takes (support, row profile,
and, through `find_outline`, the sub-pixel outline): the box widened by a margin, so the whole disc
and its edge are inside, clipped to the frame; widened again when the disc reaches past the crop.
A disc is cut by the border when its support reaches a crop side that is the frame's edge.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from rig.vision.centre import RegionMeasurement, measure_region
from rig.vision.detect import DetectorSettings, Region
from rig.vision.frames import FrameView

BOX_MARGIN = 0.3        # the crop is the box widened by this fraction of its longer side on every side
MAX_WIDENINGS = 2       # a disc that still reaches past the crop is measured again, twice as wide


def frame_background(view: FrameView) -> float:
    """The frame's dark level (grey, black removed): the median of ~20k pixels spread over it,
    as the ROI detector takes it from its coarse image. An odd stride samples every Bayer colour."""
    step = max(1, int(math.sqrt(view.width * view.height / 20_000))) | 1
    sample = np.asarray(view.data[::step, ::step], np.float32)
    if sample.ndim == 3:
        sample = sample.mean(axis=2)
    return float(np.median(sample)) - view.black_level


def measure_box(view: FrameView, bbox, settings: DetectorSettings, background: float,
                row_time_s: float) -> RegionMeasurement | None:
    """The luminaire inside `bbox` (x0, y0, x1, y1 image pixels) measured as a ROI region, or None
    when no disc-like support is inside it."""
    x0, y0, x1, y1 = (float(v) for v in bbox)
    margin = BOX_MARGIN * max(x1 - x0, y1 - y0, 1.0) + 2 * settings.coarse_factor
    for _ in range(MAX_WIDENINGS + 1):
        region = _region(view, (x0 - margin, y0 - margin, x1 + margin, y1 + margin))
        m = measure_region(view, region, settings, background, row_time_s) if region is not None else None
        if region is None or m is None:
            return None
        inner_sides, frame_sides = _sides_reached(m, view)
        m.region = replace(region, touches_border=frame_sides)
        if not inner_sides:
            return m
        margin *= 2
    return m


def _region(view: FrameView, box) -> Region | None:
    """A Region over `box` clipped to the frame, its origin on a 4-pixel grid (Bayer phase and
    block alignment, as the ROI detector makes them)."""
    x0 = max(int(math.floor(box[0])), 0)
    y0 = max(int(math.floor(box[1])), 0)
    x1 = min(int(math.ceil(box[2])), view.width)
    y1 = min(int(math.ceil(box[3])), view.height)
    x0, y0 = x0 - x0 % 4, y0 - y0 % 4
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    # the centre stage reads a region's box and whether it touches the border (set once measured);
    # the coarse mask and peak are the ROI detector's own bookkeeping, which a box does not have
    return Region((x0, y0, x1, y1), (x0, y0, x1, y1), np.ones((1, 1), bool), 1, False, 1.0, 0.0)


def _sides_reached(m: RegionMeasurement, view: FrameView) -> tuple[bool, bool]:
    """(the support reaches a crop side inside the frame, it reaches the frame's edge)."""
    x0, y0, x1, y1 = m.region.bbox
    s, support = m.scale, m.support
    h, w = support.shape
    sides = ((support[:, 0].any(), x0 == 0), (support[0, :].any(), y0 == 0),
             (support[:, -1].any(), x0 + w * s >= view.width - s + 1),
             (support[-1, :].any(), y0 + h * s >= view.height - s + 1))
    inner = any(reached and not edge for reached, edge in sides)
    frame = any(reached and edge for reached, edge in sides)
    return inner, frame
