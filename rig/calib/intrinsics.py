"""Camera intrinsics and lens distortion from photographs of a checkerboard.

Corners are found with OpenCV's detector (on a reduced copy of large images), refined to
sub-pixel on the full-resolution grey image, and fed to cv2.calibrateCameraExtended. Views that
do not fit the pinhole-plus-distortion model (motion blur, a rolling-shutter skew, a misdetected
grid) show as a per-view reprojection error far above the others': the worst such view is
dropped and the camera recalibrated, until every remaining view agrees with the median.
No I/O here; frames come in as arrays or from an injected capture callable.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Sequence

import cv2
import numpy as np

from rig.model.board import Checkerboard
from rig.calib.images import grey_from_raw
from rig.imaging.grey import stretch_to_uint8, to_grey
from rig.devices.base import RawFrame
from rig.errors import ConfigError, ImageError, RigError
from rig.model.camera import CameraModel

log = logging.getLogger("rig.calib")

DETECT_MAX_SIDE = 1800   # larger images are searched for the board on a reduced copy
_SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-4)
_CALIB = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-12)
GIVE_UP_AFTER = 3        # images in a row without the board, from the first, before the likely slips are tried


class CalibrationError(RigError):
    """Not enough usable views to calibrate."""


class BoardSizeError(CalibrationError, ConfigError):
    """The views show a board of another size than the one given (a slip in --board)."""


@dataclass
class View:
    """The inner corners found in one image, or None where the board was not found."""
    name: str
    corners: np.ndarray | None      # (N, 2) float32, pixels
    image_size: tuple[int, int]     # (width, height)


@dataclass
class ViewReport:
    name: str
    rms_px: float | None            # reprojection RMS against the final calibration
    used: bool
    reason: str = ""


@dataclass
class CalibrationResult:
    camera: CameraModel
    rms_px: float                   # overall reprojection RMS of the views used
    views: list[ViewReport]
    std: dict[str, float] = field(default_factory=dict)   # 1-sigma of fx, fy, cx, cy (px)

    @property
    def used(self) -> list[ViewReport]:
        return [v for v in self.views if v.used]

    @property
    def rejected(self) -> list[ViewReport]:
        return [v for v in self.views if not v.used]


def detect_corners(grey: np.ndarray, board: Checkerboard) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) of `board` in a grey image, or None if it is not found."""
    grey = to_grey(grey)
    img8 = stretch_to_uint8(grey)
    h, w = img8.shape
    scale = max(1.0, max(h, w) / DETECT_MAX_SIDE)
    small = img8 if scale == 1.0 else cv2.resize(img8, (round(w / scale), round(h / scale)),
                                                 interpolation=cv2.INTER_AREA)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(small, board.pattern_size, flags=flags)
    if not found:
        found, corners = cv2.findChessboardCornersSB(small, board.pattern_size, flags=cv2.CALIB_CB_EXHAUSTIVE)
    if not found or corners is None:
        return None
    corners = corners.reshape(-1, 2).astype(np.float64)
    if scale != 1.0:                    # pixel centres, not edges, scale
        corners = (corners + 0.5) * scale - 0.5
    half = _refine_window(corners, board)
    refined = cv2.cornerSubPix(grey, corners.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), _SUBPIX)
    return refined.reshape(-1, 2)


def _refine_window(corners: np.ndarray, board: Checkerboard) -> int:
    """Half-size of the sub-pixel search window: a third of the smallest square seen, 2..20 px."""
    grid = corners.reshape(board.rows, board.cols, 2)
    steps = np.concatenate([np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                            np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()])
    return int(np.clip(np.min(steps) / 3.0, 2, 20))


def view_from_image(name: str, image: np.ndarray, board: Checkerboard) -> View:
    grey = to_grey(image)
    return View(name, detect_corners(grey, board), (grey.shape[1], grey.shape[0]))


def likely_slips(board: Checkerboard) -> list[Checkerboard]:
    """The sizes a person means when the board is not found at the one given: squares counted
    instead of inner corners (one less each way), columns and rows swapped, or both."""
    sizes = [(board.cols - 1, board.rows - 1), (board.rows, board.cols), (board.rows - 1, board.cols - 1)]
    slips = []
    for cols, rows in dict.fromkeys(sizes):
        if min(cols, rows) >= 3 and cols != rows:
            slips.append(Checkerboard(cols, rows, board.square_m))
    return slips


def find_views(images: Sequence[tuple[str, Callable[[], np.ndarray]]], board: Checkerboard,
               give_up_after: int = GIVE_UP_AFTER, on_view: Callable[[View], None] | None = None) -> list[View]:
    """The corners in each (name, load) image, in order; `on_view` hears of each as it is done.

    When none of the first `give_up_after` images shows the board, the rest are not searched
    (a failed search is the slow one): the likely slips are tried on those images, and the error
    names the size that shows, or says that none did.
    """
    views: list[View] = []
    misses: list[np.ndarray] = []
    for name, load in images:
        grey = to_grey(load())
        view = View(name, detect_corners(grey, board), (grey.shape[1], grey.shape[0]))
        views.append(view)
        if on_view is not None:
            on_view(view)
        if view.corners is None and len(misses) == len(views) - 1:
            misses.append(grey)
            if len(misses) == give_up_after:
                _refuse_board_size(board, misses, len(images))
    if misses and len(misses) == len(views):     # fewer images than it gives up after, none with the board
        _refuse_board_size(board, misses, len(images))
    return views


def _refuse_board_size(board: Checkerboard, greys: list[np.ndarray], n_images: int) -> None:
    """Raise naming the board size the first images show (BoardSizeError), or that none did."""
    first = f"the first {len(greys)} of {n_images} images" if len(greys) < n_images else f"the {n_images} image(s)"
    for slip in likely_slips(board):
        if any(detect_corners(grey, slip) is not None for grey in greys):
            raise BoardSizeError(f"--board {board.cols}x{board.rows}: no board of {board.cols}x{board.rows} inner "
                                 f"corners in {first}, but one of {slip.cols}x{slip.rows}: --board counts inner "
                                 f"corners (squares less one each way), COLSxROWS; give --board {slip.cols}x{slip.rows}")
    tried = ", ".join(f"{s.cols}x{s.rows}" for s in likely_slips(board))
    raise CalibrationError(f"no board of {board.cols}x{board.rows} inner corners (nor {tried}) in {first}; "
                           "stopped there: check --board (inner corners, COLSxROWS) and that the images show "
                           "the whole board")


def calibrate(views: Sequence[View], board: Checkerboard, fix_k3: bool = False,
              reject_factor: float = 3.0, reject_margin_px: float = 0.1, min_views: int = 6) -> CalibrationResult:
    """Calibrate from the views that show the board, dropping views that disagree.

    A view is dropped while its RMS error exceeds both `reject_factor` x the median view's and
    the median + `reject_margin_px`; the worst goes first, and at least `min_views` stay.
    """
    sizes = {v.image_size for v in views}
    if len(sizes) > 1:
        raise ImageError(f"calibration images differ in size: {sorted(sizes)}; use one camera mode")
    reports = {v.name: ViewReport(v.name, None, False, "board not found") for v in views if v.corners is None}
    active = [v for v in views if v.corners is not None]
    if len(active) < min_views:
        raise CalibrationError(f"the board was found in {len(active)} of {len(views)} image(s); "
                               f"at least {min_views} are needed")
    size = sizes.pop()
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    while True:
        fit = _calibrate_once(active, board, size, flags)
        errors = fit["per_view"]
        median = float(np.median(errors))
        worst = int(np.argmax(errors))
        limit = max(reject_factor * median, median + reject_margin_px)
        if errors[worst] <= limit or len(active) <= min_views:
            break
        log.info("dropping %s: reprojection RMS %.3f px vs median %.3f px", active[worst].name, errors[worst], median)
        dropped = active.pop(worst)
        reports[dropped.name] = ViewReport(dropped.name, float(errors[worst]), False,
                                           f"reprojection RMS {errors[worst]:.2f} px > {limit:.2f} px "
                                           f"(median {median:.2f} px)")
    for view, err in zip(active, errors):
        reports[view.name] = ViewReport(view.name, float(err), True)
    camera = CameraModel(fit["matrix"], fit["distortion"].reshape(-1), size[0], size[1], source="<calibration>")
    std = dict(zip(("fx", "fy", "cx", "cy"), (float(s) for s in fit["std"][:4])))
    return CalibrationResult(camera, fit["rms"], [reports[v.name] for v in views], std)


def _calibrate_once(views: list[View], board: Checkerboard, size: tuple[int, int], flags: int) -> dict:
    obj = board.object_points()
    object_points = [obj] * len(views)
    image_points = [v.corners.astype(np.float32).reshape(-1, 1, 2) for v in views]
    try:
        rms, matrix, dist, _, _, std_int, _, per_view = cv2.calibrateCameraExtended(
            object_points, image_points, size, None, None, flags=flags, criteria=_CALIB)
    except cv2.error as exc:
        raise CalibrationError(f"OpenCV calibration failed: {exc.msg.strip()}") from exc
    return {"rms": float(rms), "matrix": matrix, "distortion": dist, "std": std_int.reshape(-1),
            "per_view": per_view.reshape(-1)}


def carry_timing(camera: CameraModel, previous: CameraModel | None) -> CameraModel:
    """`camera` with the row time and exposure of a previous camera file, rescaled to its size."""
    if previous is None or (previous.row_time_us is None and previous.exposure_us is None):
        return camera
    try:
        previous = previous.scaled_to(camera.width, camera.height)
    except RigError:
        log.warning("not keeping the timing of %s: it is for %dx%d images", previous.source,
                    previous.width, previous.height)
        return camera
    return camera.with_timing(previous.row_time_us, previous.exposure_us)

