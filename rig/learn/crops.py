"""LED crops as the thesis makes them (§4.3): the ⅓-visible rule and the 150×150 letterbox.

A region is kept when its box is at least a third of a full luminaire's image in both width and
height; its pixels are cut from the grey image, scaled so the longer side is 150 px (keeping the
aspect ratio), centred on a black square and normalised to 0..1. Pure functions, no I/O.
"""

from __future__ import annotations

import cv2
import numpy as np

CROP_SIZE = 150
MIN_VISIBLE = 1.0 / 3.0


def to_gray(image: np.ndarray) -> np.ndarray:
    """A float32 grey image from grey or RGB input of any integer or float type."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img.astype(np.float32), cv2.COLOR_RGB2GRAY)
    return img.astype(np.float32, copy=False)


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


def letterbox_crop(gray: np.ndarray, bbox, size: int = CROP_SIZE) -> np.ndarray:
    """The region `bbox` = (x0, y0, x1, y1) (pixel edges) of `gray`, as a size×size float32 crop."""
    h, w = gray.shape[:2]
    x0, y0 = max(int(np.floor(bbox[0])), 0), max(int(np.floor(bbox[1])), 0)
    x1, y1 = min(int(np.ceil(bbox[2])), w), min(int(np.ceil(bbox[3])), h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise ValueError(f"box {tuple(bbox)} holds no pixels of a {w}x{h} image")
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


def to_uint8(crop: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(crop * 255.0), 0, 255).astype(np.uint8)


def from_uint8(crop: np.ndarray) -> np.ndarray:
    return crop.astype(np.float32) / 255.0


def balanced_split(labels, test_fraction: float = 0.2, seed: int = 0):
    """Indices (train, test): every class cut to the smallest class's count, then split per class."""
    labels = np.asarray(labels)
    rng = np.random.default_rng(seed)
    classes, counts = np.unique(labels, return_counts=True)
    if len(classes) == 0:
        return np.array([], int), np.array([], int)
    keep = int(counts.min())
    n_test = int(round(keep * test_fraction))
    train, test = [], []
    for cls in classes:
        idx = rng.permutation(np.flatnonzero(labels == cls))[:keep]
        test.extend(idx[:n_test])
        train.extend(idx[n_test:])
    return np.sort(np.array(train, int)), np.sort(np.array(test, int))
