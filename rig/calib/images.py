"""Images for the calibration tools, as grey float32 arrays: files (DNG, TIFF, PNG, JPEG) and
raw frames from a camera backend.

Grey is the mean of the colour channels; a DNG is demosaiced with rawpy first, a raw Bayer
frame with OpenCV (both linear). Levels are kept as stored (no black-level or gamma change
for files), which is all that corner detection and stripe fits need.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rig.devices.base import RawFrame
from rig.errors import ImageError
from rig.imaging.raw import demosaic_dng


def load_grey(path: str | Path) -> np.ndarray:
    """(H, W) float32 grey image of a file, in the file's own units."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageError(f"{path}: cannot read image: {exc.strerror}") from exc
    if path.suffix.lower() == ".dng":
        return to_grey(demosaic_dng(data, str(path)))
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(f"{path}: not a readable image (expected DNG, TIFF, PNG or JPEG)")
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]
    return to_grey(image)


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 from a grey or colour (H, W, 3) image."""
    image = np.asarray(image)
    if image.ndim == 3:
        return image.astype(np.float32).mean(axis=2)
    if image.ndim == 2:
        return image.astype(np.float32)
    raise ImageError(f"image of shape {image.shape}: expected (H, W) or (H, W, 3)")


def grey_from_raw(frame: RawFrame) -> np.ndarray:
    """(H, W) float32 grey of a raw Bayer frame, black level removed."""
    code = getattr(cv2, f"COLOR_Bayer{frame.pattern.upper()}2GRAY", None)
    if code is None:
        raise ImageError(f"raw frame: unknown Bayer pattern {frame.pattern!r}")
    grey = cv2.cvtColor(np.ascontiguousarray(frame.bayer), code).astype(np.float32)
    return np.maximum(grey - frame.black_level, 0)


def to_uint8(grey: np.ndarray) -> np.ndarray:
    """Stretch a grey image to 8 bits between its 0.1 and 99.9 percentiles (for detectors)."""
    if grey.dtype == np.uint8:
        return grey
    lo, hi = np.percentile(grey[::4, ::4], (0.1, 99.9))
    scale = 255.0 / max(float(hi - lo), 1e-6)
    return np.clip((grey - lo) * scale, 0, 255).astype(np.uint8)

