"""A frame stored turned by quarter turns against the sensor's own grid: points, boxes and pixels
from one grid to the other.

`quarter_turns` k means stored = np.rot90(sensor, k): k quarter turns counter-clockwise. Pure
geometry, shared by the pipeline (which reads a turned frame on its sensor grid and reports on the
stored one) and the simulator (whose truth is given on the grid it delivers).
"""

from __future__ import annotations

import numpy as np


def to_sensor(stored: np.ndarray, quarter_turns: int) -> np.ndarray:
    """The sensor grid of a frame stored turned by `quarter_turns` (contiguous: OpenCV needs it)."""
    k = quarter_turns % 4
    return stored if k == 0 else np.ascontiguousarray(np.rot90(stored, -k))


def sensor_to_stored(points: np.ndarray, quarter_turns: int, sensor_size: tuple[int, int]) -> np.ndarray:
    """Pixel coordinates (n, 2) on the sensor grid (`sensor_size` = width, height) -> the same
    points on the stored grid, pixel centres at integers."""
    pts = np.asarray(points, np.float64).reshape(-1, 2).copy()
    w, h = sensor_size
    for _ in range(quarter_turns % 4):         # one counter-clockwise quarter turn at a time
        pts = np.column_stack([pts[:, 1], (w - 1) - pts[:, 0]])
        w, h = h, w
    return pts


def stored_box(box, quarter_turns: int, sensor_size: tuple[int, int]) -> tuple[int, int, int, int]:
    """A box (x0, y0, x1, y1, end exclusive) on the sensor grid as a box on the stored grid."""
    x0, y0, x1, y1 = (int(v) for v in box)
    corners = sensor_to_stored(np.array([[x0, y0], [x1 - 1, y1 - 1]], np.float64), quarter_turns, sensor_size)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    return int(lo[0]), int(lo[1]), int(hi[0]) + 1, int(hi[1]) + 1
