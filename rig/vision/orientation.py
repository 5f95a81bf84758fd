"""How a stored frame is turned against the calibrated sensor grid, and the way back.

A frame may be stored turned by quarter turns: a portrait JPEG of a landscape sensor, a TIFF
written rotated, a camera mounted sideways. The camera file describes the sensor's own grid, on
which rows are read one after another (the rolling shutter), so the pipeline must see that grid.
Here `quarter_turns` k means stored = np.rot90(sensor, k): k quarter turns counter-clockwise.

What tells k (`candidate_turns`):
- the size: a frame in the calibration's shape is turned 0 or 2, one in its transpose 1 or 3;
- the stripes: they run along the sensor's rows, so a frame whose stripes run along its stored
  columns is turned 1 or 3 (`stripe_axis`), whatever its size says (a square sensor);
- an EXIF orientation tag (`rig.vision.frames` reads it): it says how the stored grid is to be
  turned for display. A camera writes its sensor grid and tags it with how it was held, so on a
  frame in the calibration's shape the tag confirms the grid is the sensor's (turn 0). A tool
  that turns the pixels upright drops the tag (orientation 1): a phone held upright (tag 6)
  then gives a portrait frame turned a quarter clockwise (k = 3), the likelier odd turn.
A half turn (0 against 2, 1 against 3) is not in the stripes (an on-off wave read backwards is the
same wave) nor in the room's handedness (a turn is no mirror): where nothing else tells, both
are candidates and the pose decides (the principal point and the lens's distortion are not
symmetric), or the result says it could not.

Pure functions of arrays: no file or camera I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rig.model.turns import sensor_to_stored, stored_box, to_sensor  # noqa: F401 (the pipeline's names)

# EXIF orientation tag (274) -> quarter turns counter-clockwise that bring the stored grid upright
# for display; the mirrored tags (2, 4, 5, 7) are no camera's and are not turns.
EXIF_TURNS = {1: 0, 3: 2, 6: 3, 8: 1}
STRIPE_RATIO = 1.3       # gradient energy across the stripes over along them, to call a direction


@dataclass(frozen=True)
class TurnCandidates:
    """The quarter turns worth trying, the likeliest first, and in words why."""
    turns: tuple[int, ...]
    why: str


def candidate_turns(width: int, height: int, fits, stripes, *,
                    exif_orientation: int | None = None) -> TurnCandidates:
    """The turns that can map a stored `width` x `height` frame onto the calibrated grid.

    fits(w, h) -> bool: whether the camera file can take a sensor image of that size (a scale or
    a centred border). stripes() -> "rows", "columns" or None: where the stored frame's stripes
    run (`stripe_axis`); called only where the size leaves the axis open, so a frame in the
    calibration's shape costs nothing. An empty `turns` means no turn fits, and `why` says why."""
    upright, transposed = fits(width, height), fits(height, width)
    if upright and not transposed:
        if exif_orientation not in (None, 1) and exif_orientation in EXIF_TURNS:
            return TurnCandidates((0,), f"in the calibration's shape (EXIF orientation {exif_orientation}: "
                                        "how the camera was held)")
        return TurnCandidates((0,), "in the calibration's shape")
    if not upright and not transposed:
        return TurnCandidates((), "no quarter turn of it has the calibration's shape")
    axis = stripes()
    if upright:                                # square: only the stripes tell
        if axis == "columns":
            return TurnCandidates((3, 1), "its stripes run along the stored columns")
        return TurnCandidates((0,), "in the calibration's shape")
    if axis == "rows":
        return TurnCandidates((), "it has the calibration's shape transposed, but its stripes run along "
                                  "its stored rows (the sensor's rows would be its columns)")
    # A phone held upright writes its landscape grid tagged 6; a tool that turns the pixels upright
    # (a quarter turn clockwise) drops the tag: the likelier of the two odd turns.
    seen = "its stripes along the stored columns" if axis == "columns" else "no stripes seen to confirm it"
    return TurnCandidates((3, 1), f"the calibration's shape transposed, {seen}")


def sensor_view(view, quarter_turns: int):
    """The sensor grid of a stored FrameView turned by `quarter_turns` (the view itself for 0)."""
    from rig.vision.frames import FrameView

    if quarter_turns % 4 == 0:
        return view
    turned = FrameView(to_sensor(view.data, quarter_turns), black_level=view.black_level)
    turned.exif_orientation = view.exif_orientation
    return turned


def result_to_stored(result, quarter_turns: int, sensor_size: tuple[int, int]) -> None:
    """A LocateResult found on the sensor grid, its luminaires' centres and boxes moved onto the
    stored grid (in place), and the turn recorded (`turned_deg`, counter-clockwise)."""
    result.turned_deg = 90 * (quarter_turns % 4)
    if quarter_turns % 4 == 0:
        return
    fixes = {id(f): f for f in list(result.leds) + list(result.dropped)}     # each once
    for fix in fixes.values():
        x, y = sensor_to_stored(np.array([fix.center_px]), quarter_turns, sensor_size)[0]
        fix.center_px = (float(x), float(y))
        if fix.bbox:
            fix.bbox = stored_box(fix.bbox, quarter_turns, sensor_size)


def stripe_axis(view, factor: int) -> str | None:
    """Where the stripes of the brightest luminaires run on a stored frame (a FrameView):
    "rows", "columns" or None (no stripes seen). factor: the coarse image's reduction, as the
    detector's (a luminaire a few coarse pixels across).

    Stripes are brightness changing row by row: inside a lit disc the gradient across them
    (along the sensor's columns) carries far more energy than along them."""
    coarse = view.coarse(factor)
    blurred = cv2.GaussianBlur(coarse, (0, 0), 1.0)
    level = float(np.median(coarse))
    peak = float(blurred.max())
    if peak <= level:
        return None
    lit = (blurred > level + 0.25 * (peak - level)).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(lit)
    if count < 2:
        return None
    votes = []
    for label in 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA])[:3]:   # the three largest lit blobs
        x, y, w, h = (int(v) for v in stats[label, :4])
        pad = max(w, h) // 4 + 1
        box = (max(x - pad, 0) * factor, max(y - pad, 0) * factor,
               min((x + w + pad) * factor, view.width), min((y + h + pad) * factor, view.height))
        ratio = _gradient_ratio(view.crop(*box, 1))
        if ratio is not None:
            votes.append(ratio)
    if not votes:
        return None
    ratio = float(np.median(votes))
    if ratio >= STRIPE_RATIO:
        return "rows"
    if ratio <= 1 / STRIPE_RATIO:
        return "columns"
    return None


def _gradient_ratio(crop: np.ndarray) -> float | None:
    """Mean |d/dy| over mean |d/dx| inside the lit part of a crop (lit after an even blur, so
    that the dark stripes between lit ones count); None when nothing is lit."""
    crop = np.asarray(crop, np.float32)
    if crop.ndim != 2 or min(crop.shape) < 8:
        return None
    smooth = cv2.GaussianBlur(crop, (0, 0), 4.0)
    level = float(np.median(smooth))
    lit = smooth > level + 0.2 * (float(smooth.max()) - level)
    if lit.sum() < 32:
        return None
    dy = np.abs(np.diff(crop, axis=0))[lit[1:] & lit[:-1]]
    dx = np.abs(np.diff(crop, axis=1))[lit[:, 1:] & lit[:, :-1]]
    if dx.size == 0 or dy.size == 0 or dx.mean() <= 0:
        return None if dy.size == 0 or dy.mean() <= 0 else float("inf")
    return float(dy.mean() / dx.mean())
