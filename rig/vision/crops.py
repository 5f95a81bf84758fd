"""LED crops as the thesis makes them (§4.3): the ⅓-visible rule and the 150×150 letterbox.

A region is kept when its box is at least a third of a full luminaire's image in both width and
height; its pixels are cut from the grey image, scaled so the longer side is 150 px (keeping the
aspect ratio), centred on a black square and normalised to 0..1. Two other recipes keep the
stripe period fixed in crop pixels: the whole-disc crop (scaled by the fitted disc) and the
fixed-time crop (a window of a fixed number of sensor rows, i.e. a fixed time span of the rolling
shutter). Pure functions, no I/O: the LED-ID classifier's preprocessing at run time, and the
crops `vlp-rig crops` writes for training (rig.learn).
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

CROP_SIZE = 150
MIN_VISIBLE = 1.0 / 3.0


def keeps_region(box_w: float, box_h: float, full_diameter_px: float) -> bool:
    """The thesis's rejection rule: both sides at least ⅓ of a full luminaire's image."""
    limit = MIN_VISIBLE * full_diameter_px
    return box_w >= limit and box_h >= limit


def normalise(patch: np.ndarray) -> np.ndarray:
    """Background to 0 and the bright stripes to about 1, so exposure and gain do not matter."""
    lo = float(np.percentile(patch, 2))
    hi = float(np.percentile(patch, 99.5))
    if hi - lo < 0.05 * abs(hi):        # no background inside the box (a saturated disc filling it)
        lo = 0.0
    return np.clip((patch - lo) / max(hi - lo, 1e-6), 0.0, 1.0).astype(np.float32)


def box_pixels(gray: np.ndarray, bbox) -> tuple[int, int, int, int]:
    """The whole pixels (x0, y0, x1, y1) covered by `bbox` (pixel edges), clipped to the image."""
    h, w = gray.shape[:2]
    x0, y0 = max(int(np.floor(bbox[0])), 0), max(int(np.floor(bbox[1])), 0)
    x1, y1 = min(int(np.ceil(bbox[2])), w), min(int(np.ceil(bbox[3])), h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise ValueError(f"box {tuple(bbox)} holds no pixels of a {w}x{h} image")
    return x0, y0, x1, y1


def letterbox_crop(gray: np.ndarray, bbox, size: int = CROP_SIZE) -> np.ndarray:
    """The region `bbox` = (x0, y0, x1, y1) (pixel edges) of `gray`, as a size×size float32 crop."""
    x0, y0, x1, y1 = box_pixels(gray, bbox)
    patch = normalise(np.asarray(gray[y0:y1, x0:x1], dtype=np.float32))
    scale = size / max(x1 - x0, y1 - y0)
    new_w = min(size, max(1, round((x1 - x0) * scale)))
    new_h = min(size, max(1, round((y1 - y0) * scale)))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    resized = cv2.resize(patch, (new_w, new_h), interpolation=interp)
    out = np.zeros((size, size), np.float32)
    top, left = (size - new_h) // 2, (size - new_w) // 2
    out[top:top + new_h, left:left + new_w] = resized
    return out


def _row_chords(patch: np.ndarray, peak: float) -> np.ndarray:
    """Points (n, 2) x, y where well-lit rows cross half their own level, sub-pixel; crossings
    at the patch's left or right edge are left out (there the disc is cut, not outlined)."""
    top = patch.max(axis=1).astype(np.float64)
    rows = np.flatnonzero(top >= 0.3 * peak)             # dark stripes have no outline
    if len(rows) == 0:
        return np.zeros((0, 2))
    p = patch[rows].astype(np.float64)
    half = 0.5 * top[rows]
    above = p >= half[:, None]
    w = p.shape[1]
    i = np.argmax(above, axis=1)
    j = w - 1 - np.argmax(above[:, ::-1], axis=1)
    r = np.arange(len(rows))
    inner_i, inner_j = i > 0, j < w - 1
    im1, jp1 = np.maximum(i - 1, 0), np.minimum(j + 1, w - 1)
    left = i - (p[r, i] - half) / np.maximum(p[r, i] - p[r, im1], 1e-6)
    right = j + (p[r, j] - half) / np.maximum(p[r, j] - p[r, jp1], 1e-6)
    return np.concatenate([np.stack([left[inner_i], rows[inner_i]], 1),
                           np.stack([right[inner_j], rows[inner_j]], 1)])


def disc_circle(patch: np.ndarray):
    """The disc's circle (cx, cy, r) in patch pixel coordinates, from the ends of its lit chords."""
    peak = float(np.percentile(patch, 99.5))
    if peak <= 0:
        return None
    pts = _row_chords(patch, peak)
    if len(pts) < 6:
        return None
    a = np.stack([pts[:, 0], pts[:, 1], np.ones(len(pts))], 1)
    sol, *_ = np.linalg.lstsq(a, (pts ** 2).sum(1), rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r2 = sol[2] + cx * cx + cy * cy
    if r2 <= 4:
        return None
    return float(cx), float(cy), float(np.sqrt(r2))


def disc_crop(gray: np.ndarray, bbox, size: int = CROP_SIZE) -> np.ndarray:
    """The region as a size×size crop scaled so the *whole disc* spans it, its centre in the middle.

    Unlike the letterbox, a disc cut by the image border keeps the scale of a whole one (the part
    outside the frame stays black), so the stripe period in crop pixels depends on the LED alone.
    Falls back to the letterbox when no circle can be fitted.
    """
    x0, y0, x1, y1 = box_pixels(gray, bbox)
    patch = normalise(np.asarray(gray[y0:y1, x0:x1], dtype=np.float32))
    circle = disc_circle(patch)
    if circle is None or circle[2] > 2 * max(x1 - x0, y1 - y0):
        return letterbox_crop(gray, bbox, size)
    cx, cy, r = circle
    s = size / (2 * r)
    affine = np.array([[s, 0, size / 2 - 0.5 - s * (cx + 0.5) + 0.5 * s], [0, s, size / 2 - 0.5 - s * (cy + 0.5) + 0.5 * s]])
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    return cv2.warpAffine(patch, affine, (size, size), flags=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


# the fixed-time crop's default span: 180 rows of the thesis camera (18.904 µs), a little more than
# a disc at the thesis's geometry (about 160 rows), so the disc fills ~90 % of the crop
ROWS_SPAN_US = 3400.0


def rows_crop(gray: np.ndarray, bbox, size: int = CROP_SIZE, rows: float = ROWS_SPAN_US / 18.904) -> np.ndarray:
    """The region as a size×size crop of a window `rows` image rows tall (and as many columns
    wide), centred on the box; pixels outside the box stay black.

    The window spans a fixed time of the rolling shutter (rows = span / row time), so a stripe of
    f Hz is size / (rows · f · row time) crop pixels long whatever the disc's size, distance or
    cut: the period alone names the LED, with no disc fit that a cut disc could spoil.
    """
    x0, y0, x1, y1 = box_pixels(gray, bbox)
    if not rows > 1:
        raise ValueError(f"a crop window of {rows} rows")
    patch = normalise(np.asarray(gray[y0:y1, x0:x1], dtype=np.float32))
    side = max(2, int(round(rows)))
    window = np.zeros((side, side), np.float32)
    # the box's centre to the window's centre; what does not fit is cut off
    top, left = (side - (y1 - y0)) // 2, (side - (x1 - x0)) // 2
    sy, sx = max(-top, 0), max(-left, 0)
    ty, tx = max(top, 0), max(left, 0)
    ny, nx = min(y1 - y0 - sy, side - ty), min(x1 - x0 - sx, side - tx)
    window[ty:ty + ny, tx:tx + nx] = patch[sy:sy + ny, sx:sx + nx]
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(window, (size, size), interpolation=interp)


LETTERBOX_RECIPE = "gray-letterbox-minmax-v1"
DISC_RECIPE = "gray-disc-minmax-v1"
ROWS_RECIPE = "gray-rows-minmax-v1"     # rows_crop; a model made with it states `crop_span_us`
RECIPES: dict[str, Callable[..., np.ndarray]] = {LETTERBOX_RECIPE: letterbox_crop, DISC_RECIPE: disc_crop, ROWS_RECIPE: rows_crop}

