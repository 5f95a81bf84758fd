"""Simulated photographs of a calibration checkerboard, through the same lens as the luminaires.

A planar board (rig.model.board.Checkerboard plus a white margin) in any pose is rendered the way
render.py renders luminaires: each pixel's ray is traced back through the lens (inverse
distortion, cv2.undistortPoints), intersected with the board's plane, and the board's printed
pattern is read there, box-filtered over the pixel's footprint on the board so edges are
anti-aliased and corners stay unbiased. Vignetting, optics blur, an optional rolling-shutter
skew (the board moving sideways during readout: a view no pinhole camera could take), then the
sensor's noise and mosaic (rig.sim.sensor.SensorModel) follow.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rig.model.board import Checkerboard
from rig.model.camera import CameraModel, undistort_points
from rig.sim.sensor import SensorModel

GREY_CARD_RGB = (0.62, 1.0, 0.78)    # sensor response to the paper under white light (as WHITE_LED_RGB)
_UNDISTORT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)


@dataclass(frozen=True)
class BoardScene:
    """Lighting, optics and motion of one checkerboard photograph."""
    white_level: float = 0.70        # white paper, fraction of full scale
    black_level: float = 0.06        # printed black
    background_level: float = 0.25   # the wall behind the board
    margin_squares: float = 0.8      # white border around the pattern, in squares
    blur_sigma_px: float = 0.9
    skew_px_per_row: float = 0.0     # sideways motion during the rolling-shutter readout


@dataclass
class BoardView:
    """One rendered view and its ground truth."""
    bayer: np.ndarray                # (H, W) uint16 raw mosaic
    rvec: np.ndarray                 # board -> camera rotation (Rodrigues)
    tvec: np.ndarray                 # board origin in camera coordinates, metres
    corners_px: np.ndarray           # (N, 2) true image positions of the inner corners
    sensor: SensorModel

    def grey(self) -> np.ndarray:
        """The mosaic as an 8-bit grey image (OpenCV's Bayer-to-grey), as a user's photo would be."""
        code = getattr(cv2, f"COLOR_Bayer{self.sensor.pattern}2GRAY")
        grey = cv2.cvtColor(self.bayer, code).astype(np.float32) - self.sensor.black_level
        return np.clip(grey * (255.0 / self.sensor.full_scale_dn), 0, 255).astype(np.uint8)


def board_rotation(tilt_x_deg: float, tilt_y_deg: float, roll_deg: float) -> np.ndarray:
    """Board -> camera rotation of a board facing the camera, tilted and rolled."""
    rx = cv2.Rodrigues(np.array([np.radians(tilt_x_deg), 0.0, 0.0]))[0]
    ry = cv2.Rodrigues(np.array([0.0, np.radians(tilt_y_deg), 0.0]))[0]
    rz = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(roll_deg)]))[0]
    return rx @ ry @ rz


def random_board_poses(camera: CameraModel, board: Checkerboard, count: int, seed: int = 0,
                       max_tilt_deg: float = 40.0, fill: tuple[float, float] = (0.35, 0.7)):
    """`count` varied (rvec, tvec) with the whole board in frame: tilts up to `max_tilt_deg`,
    any roll, the board spanning `fill` of the image width, centred anywhere it fits."""
    rng = np.random.default_rng(seed)
    width_m = (board.cols + 1 + 2 * BoardScene.margin_squares) * board.square_m
    centre = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_m
    poses = []
    while len(poses) < count:
        rot = board_rotation(*rng.uniform(-max_tilt_deg, max_tilt_deg, 2), rng.uniform(-180, 180))
        distance = camera.fx * width_m / (camera.width * rng.uniform(*fill))
        offset = rng.uniform(-0.5, 0.5, 2) * np.array([camera.width, camera.height]) * 0.55
        direction = np.array([offset[0] / camera.fx, offset[1] / camera.fy, 1.0])   # ray to the centre
        tvec = direction * distance - rot @ centre
        rvec = cv2.Rodrigues(rot)[0].reshape(3)
        if _board_in_frame(camera, board, rvec, tvec):
            poses.append((rvec, tvec))
    return poses


def _board_outline(board: Checkerboard, margin_squares: float, n: int = 40) -> np.ndarray:
    """Board-frame points (4n, 3) along the board's outer edge."""
    s = board.square_m
    u0, u1 = -(1 + margin_squares) * s, (board.cols + margin_squares) * s
    v0, v1 = -(1 + margin_squares) * s, (board.rows + margin_squares) * s
    t = np.linspace(0, 1, n, endpoint=False)
    edges = [np.stack([u0 + (u1 - u0) * t, np.full(n, v0)], 1), np.stack([np.full(n, u1), v0 + (v1 - v0) * t], 1),
             np.stack([u1 - (u1 - u0) * t, np.full(n, v1)], 1), np.stack([np.full(n, u0), v1 - (v1 - v0) * t], 1)]
    pts = np.concatenate(edges)
    return np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)


def _project(camera: CameraModel, rvec, tvec, points: np.ndarray) -> np.ndarray:
    pts, _ = cv2.projectPoints(np.asarray(points, np.float64).reshape(-1, 1, 3), np.asarray(rvec, np.float64),
                               np.asarray(tvec, np.float64), camera.matrix, camera.distortion)
    return pts.reshape(-1, 2)


def _board_in_frame(camera: CameraModel, board: Checkerboard, rvec, tvec, margin_px: float = 8) -> bool:
    outline = _board_outline(board, BoardScene.margin_squares)
    rot = cv2.Rodrigues(np.asarray(rvec, np.float64))[0]
    if np.any((outline @ rot.T + tvec)[:, 2] <= 0.05):
        return False
    px = _project(camera, rvec, tvec, outline)
    return bool(np.all(px >= margin_px) and np.all(px[:, 0] <= camera.width - 1 - margin_px)
                and np.all(px[:, 1] <= camera.height - 1 - margin_px))


def _square_wave_integral(x: np.ndarray, half_period: float) -> np.ndarray:
    """Running integral of a +-1 square wave that is +1 on [0, s): a triangle wave."""
    return half_period - np.abs(np.mod(x, 2 * half_period) - half_period)


def _box_filtered(x: np.ndarray, width: np.ndarray, lo: float, hi: float, half_period: float | None):
    """The average over a box of `width` centred at x of the indicator of [lo, hi], multiplied by
    the square wave when `half_period` is given (exact: a difference of the clipped integral)."""
    def integral(value):
        value = np.clip(value, lo, hi)
        return value if half_period is None else _square_wave_integral(value, half_period)
    return (integral(x + width / 2) - integral(x - width / 2)) / width


def _board_coordinates(camera: CameraModel, rot: np.ndarray, tvec: np.ndarray, window):
    """Board-plane coordinates (u, v) of the ray of every pixel in `window` (y0, y1, x0, x1)."""
    y0, y1, x0, x1 = window
    xs, ys = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
    pix = np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2)
    norm = undistort_points(pix, camera.matrix, camera.distortion, np.eye(3), np.eye(3),
                            _UNDISTORT).reshape(y1 - y0, x1 - x0, 2)
    rays = np.concatenate([norm, np.ones(norm.shape[:2] + (1,))], axis=2)
    normal = rot[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (normal @ tvec) / (rays @ normal)
        board_pts = (lam[..., None] * rays - tvec) @ rot          # rot.T applied to row vectors
    behind = ~(lam > 0)
    return np.where(behind, 1e3, board_pts[..., 0]), np.where(behind, 1e3, board_pts[..., 1])


def _vignetting(camera: CameraModel) -> np.ndarray:
    """cos^4 of each pixel's field angle (pinhole approximation: smooth, so good enough)."""
    x = (np.arange(camera.width, dtype=np.float32) - camera.cx) / camera.fx
    y = (np.arange(camera.height, dtype=np.float32) - camera.cy) / camera.fy
    return 1.0 / (1.0 + x[None, :] ** 2 + y[:, None] ** 2) ** 2


def _board_window(camera: CameraModel, board: Checkerboard, scene: BoardScene, rvec, tvec):
    """Pixel window (y0, y1, x0, x1) holding the board and its blurred edge, or None."""
    px = _project(camera, rvec, tvec, _board_outline(board, scene.margin_squares))
    pad = 3 + 4 * scene.blur_sigma_px + abs(scene.skew_px_per_row) * camera.height / 2
    x0, y0 = np.floor(px.min(axis=0) - pad).astype(int)
    x1, y1 = np.ceil(px.max(axis=0) + pad).astype(int) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, camera.width), min(y1, camera.height)
    return (y0, y1, x0, x1) if x1 > x0 and y1 > y0 else None


def _paper(board: Checkerboard, scene: BoardScene, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Reflectance-times-light seen by each pixel, box-filtered over its footprint on the board."""
    du_y, du_x = np.gradient(u)
    dv_y, dv_x = np.gradient(v)
    width_u = np.clip(np.hypot(du_x, du_y), 1e-9, 1.0)
    width_v = np.clip(np.hypot(dv_x, dv_y), 1e-9, 1.0)
    s = board.square_m
    # Box filters are separable, so each 1-D factor is filtered exactly. Square (a, b), with
    # a = floor(u / s) + 1, is black when a + b is even: the usual print, black in the corners.
    lo_u, hi_u, lo_v, hi_v = -s, board.cols * s, -s, board.rows * s
    inside = _box_filtered(u, width_u, lo_u, hi_u, None) * _box_filtered(v, width_v, lo_v, hi_v, None)
    wave = _box_filtered(u, width_u, lo_u, hi_u, s) * _box_filtered(v, width_v, lo_v, hi_v, s)
    black = 0.5 * (inside + wave)
    m = scene.margin_squares * s
    on_board = (_box_filtered(u, width_u, lo_u - m, hi_u + m, None)
                * _box_filtered(v, width_v, lo_v - m, hi_v + m, None))
    paper = on_board * scene.white_level - black * (scene.white_level - scene.black_level)
    return paper + (1 - on_board) * scene.background_level


def render_board(camera: CameraModel, board: Checkerboard, rvec, tvec, sensor: SensorModel | None = None,
                 scene: BoardScene | None = None, seed: int = 0) -> BoardView:
    """Render the board at pose (rvec, tvec) (board -> camera) as a raw frame of `camera`."""
    sensor = sensor or SensorModel()
    scene = scene or BoardScene()
    rng = np.random.default_rng(seed)
    h, w = camera.height, camera.width
    rot = cv2.Rodrigues(np.asarray(rvec, np.float64))[0]
    tvec = np.asarray(tvec, np.float64).reshape(3)
    signal = np.full((h, w), scene.background_level, np.float32)
    window = _board_window(camera, board, scene, rvec, tvec)
    if window is not None:
        y0, y1, x0, x1 = window
        u, v = _board_coordinates(camera, rot, tvec, window)
        signal[y0:y1, x0:x1] = _paper(board, scene, u, v)
    signal *= _vignetting(camera)
    if scene.skew_px_per_row:
        # Row y was read later than the centre row, when the board had moved sideways.
        shear = np.float32([[1, scene.skew_px_per_row, -scene.skew_px_per_row * h / 2], [0, 1, 0]])
        signal = cv2.warpAffine(signal, shear, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_REPLICATE)
    if scene.blur_sigma_px > 0:
        signal = cv2.GaussianBlur(signal, (0, 0), scene.blur_sigma_px, borderType=cv2.BORDER_REPLICATE)
    signal *= sensor.response_mosaic(GREY_CARD_RGB, 0, 0, h, w)
    bayer = sensor.expose(signal, rng)
    corners = _project(camera, rvec, tvec, board.object_points())
    return BoardView(bayer, np.asarray(rvec, np.float64).reshape(3), tvec, corners, sensor)


def main(argv: list[str] | None = None) -> int:
    """`python -m rig.sim.checkerboard OUT`: PNG photographs of a board for `calibrate camera`,
    with the true camera beside them (truth_camera.yaml)."""
    import argparse
    from pathlib import Path

    parser = argparse.ArgumentParser(prog="python -m rig.sim.checkerboard", description=main.__doc__)
    parser.add_argument("out", help="folder to write board_NN.png and truth_camera.yaml into")
    parser.add_argument("--count", type=int, default=20)
    parser.add_argument("--board", default="9x6", help="inner corners COLSxROWS")
    parser.add_argument("--square-mm", type=float, default=30.0)
    parser.add_argument("--binning", type=int, default=2, help="1: 3280x2464, 2: 1640x1232 (default)")
    parser.add_argument("--camera", help="camera file to render through (default: the embedded one)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    camera = CameraModel.load(args.camera)
    camera = camera.scaled_to(camera.width // args.binning, camera.height // args.binning)
    board = Checkerboard.parse(args.board, args.square_mm)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for k, (rvec, tvec) in enumerate(random_board_poses(camera, board, args.count, seed=args.seed), start=1):
        view = render_board(camera, board, rvec, tvec, seed=args.seed * 1000 + k)
        cv2.imwrite(str(out / f"board_{k:02d}.png"), view.grey())
    camera.save(out / "truth_camera.yaml")
    print(f"wrote {args.count} views ({camera.width}x{camera.height}) of a {board} board to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
