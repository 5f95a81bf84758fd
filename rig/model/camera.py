"""The camera file: intrinsics, distortion and the rolling-shutter timing of one camera.

Format (fixed by the design): OpenCV FileStorage YAML as `cv2.FileStorage` writes it, with
`camera_matrix` (3x3), `distortion_coefficients` (1x5 or more), `image_width`, `image_height`
and optionally `row_time_us` (time between consecutive rows *of an image of that size*) and
`exposure_us`.

An image of another size with the same aspect ratio (2x2 binning, a resized copy) is handled by
`CameraModel.scaled_to`, which scales the intrinsics and the row time. So is one that differs by a
centred border of a few pixels (converters and camera stacks write 3264x2464 from the IMX219's
3280x2464): the principal point is shifted by half the border and `border_px` says so. Any other
size is an error.

The embedded thesis calibration describes the thesis's own 3264x2464 frames; `load()` gives it
for the IMX219's full 3280x2464 frame (the rig's sensor and the simulator), which locates both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from rig.errors import ConfigError, ImageError
from rig.model.text_files import read_text_file

_REQUIRED = ("camera_matrix", "distortion_coefficients", "image_width", "image_height")
_OPTIONAL = ("row_time_us", "exposure_us")
SENSOR_SIZE = (3280, 2464)     # the IMX219's full frame, which the rig and the simulator deliver
MAX_BORDER = 0.02              # a centred border of at most 2 % of each side is a converter's crop



def undistort_points(points: np.ndarray, matrix: np.ndarray, distortion: np.ndarray, R: np.ndarray,
                     P: np.ndarray, criteria: tuple) -> np.ndarray:
    """cv2.undistortPoints iterated to `criteria`. OpenCV 4 names that variant undistortPointsIter
    (its undistortPoints takes no criteria); OpenCV 5 folds it into undistortPoints. The Pi's
    Bookworm install gets 4.x (the last built for its numpy 1.24), a fresh one 5.x."""
    iterate = getattr(cv2, "undistortPointsIter", None)
    if iterate is not None:
        return iterate(points, matrix, distortion, R, P, criteria)
    return cv2.undistortPoints(points, matrix, distortion, R=R, P=P, criteria=criteria)

@dataclass(frozen=True)
class CameraModel:
    matrix: np.ndarray            # 3x3 intrinsic matrix, pixels
    distortion: np.ndarray        # OpenCV distortion coefficients (k1 k2 p1 p2 k3 ...)
    width: int
    height: int
    row_time_us: float | None = None
    exposure_us: float | None = None
    source: str = "<embedded thesis camera>"
    border_px: tuple[float, float] = (0.0, 0.0)   # each side: calibrated frame minus this image

    @property
    def bordered(self) -> bool:
        return self.border_px != (0.0, 0.0)

    @property
    def fx(self) -> float:
        return float(self.matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.matrix[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def with_timing(self, row_time_us: float | None = None, exposure_us: float | None = None) -> "CameraModel":
        """A copy whose timing is overridden where a value is given."""
        return replace(self,
                       row_time_us=self.row_time_us if row_time_us is None else float(row_time_us),
                       exposure_us=self.exposure_us if exposure_us is None else float(exposure_us))

    def scaled_to(self, width: int, height: int) -> "CameraModel":
        """The same camera for an image of `width` x `height` pixels.

        Allowed when the aspect ratio agrees to within one pixel (binning, resizing): the
        principal point scales about pixel centres and the row time by the row ratio. Also when,
        at one common scale, the image is the calibrated frame less (or plus) a centred border of
        at most MAX_BORDER of each side: the principal point moves by half the border and
        `border_px` records it (per side, in the image's pixels; negative: the image is larger).
        """
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        if abs(self.height * sx - height) <= 1.0 and abs(self.width * sy - width) <= 1.0:
            return self._rescaled(sx, sy, (0.0, 0.0), self.height / height)
        # Binning and resizing go by powers of two: such a scale with a border beats an odd one.
        scale = min((sx, sy), key=lambda s: (abs(math.log2(s) - round(math.log2(s))) > 1e-3,
                                             max(abs(self.width * s - width) / width,
                                                 abs(self.height * s - height) / height)))
        border = (0.5 * (self.width * scale - width), 0.5 * (self.height * scale - height))
        if 2 * abs(border[0]) > MAX_BORDER * width or 2 * abs(border[1]) > MAX_BORDER * height:
            raise ImageError(
                f"image is {width}x{height} but the camera file {self.source} is calibrated for "
                f"{self.width}x{self.height}; only a uniform scale of that size, or one less a "
                f"centred border of up to {MAX_BORDER:.0%} of each side, can be used")
        border = (round(border[0], 3), round(border[1], 3))
        return self._rescaled(scale, scale, border, 1.0 / scale)

    def _rescaled(self, sx: float, sy: float, border: tuple[float, float], row_ratio: float) -> "CameraModel":
        k = self.matrix.copy()
        k[0, 0] *= sx
        k[1, 1] *= sy
        k[0, 1] *= sx
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5 - border[0]
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5 - border[1]
        row_time = None if self.row_time_us is None else self.row_time_us * row_ratio
        width = round(self.width * sx - 2 * border[0])
        height = round(self.height * sy - 2 * border[1])
        total = (self.border_px[0] * sx + border[0], self.border_px[1] * sy + border[1])
        return replace(self, matrix=k, width=width, height=height, row_time_us=row_time,
                       border_px=(float(total[0]), float(total[1])))

    def describe_border(self) -> str:
        """One line for the user: how this image relates to the calibrated frame."""
        bx, by = self.border_px
        what = "less" if bx >= 0 and by >= 0 else "plus"
        return (f"{self.width}x{self.height} image used as the calibrated frame of {self.source} "
                f"{what} a centred border of {abs(bx):g} px left and right, {abs(by):g} px top and bottom: "
                f"principal point shifted to ({self.cx:.2f}, {self.cy:.2f})")

    # --- files -------------------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | Path | None = None) -> "CameraModel":
        """Load a camera file; None gives the embedded thesis calibration."""
        if path is None:
            return cls.thesis_frames().scaled_to(*SENSOR_SIZE).unbordered()

        path = Path(path)
        return cls.parse(read_text_file(path, "camera file"), str(path))

    @classmethod
    def thesis_frames(cls) -> "CameraModel":
        """The embedded thesis calibration as stored: the thesis's own 3264x2464 frames."""
        text = resources.files("rig.data").joinpath("thesis_camera.yaml").read_text()
        return cls.parse(text, "<embedded thesis camera>")

    def unbordered(self) -> "CameraModel":
        """This model as a calibration of its own size (what a camera file of it would say)."""
        return replace(self, border_px=(0.0, 0.0))

    @classmethod
    def parse(cls, text: str, source: str = "<camera>") -> "CameraModel":
        if not text.lstrip().startswith("%YAML"):
            text = "%YAML:1.0\n---\n" + text
        try:
            fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        except (cv2.error, SystemError) as exc:  # OpenCV's parser can surface as SystemError
            detail = getattr(exc, "msg", None) or str(exc.__cause__ or exc)
            raise ConfigError(f"{source}: not an OpenCV FileStorage YAML file: {detail.strip()}") from exc
        try:
            root = fs.root()
            if not root.isMap():
                got = "nothing" if root.empty() or root.isNone() else ("a list" if root.isSeq() else "a single value")
                raise ConfigError(f"{source}: holds {got}; a camera file is a map of "
                                  f"{', '.join(_REQUIRED)}")
            names = set(root.keys())
            missing = [k for k in _REQUIRED if k not in names]
            if missing:
                raise ConfigError(f"{source}: missing key(s) {missing}")
            unknown = names - set(_REQUIRED) - set(_OPTIONAL)
            if unknown:
                raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)}; "
                                  f"expected {list(_REQUIRED)} and optionally {list(_OPTIONAL)}")
            matrix = _matrix(fs, "camera_matrix", source)
            dist = _matrix(fs, "distortion_coefficients", source).reshape(-1)
            width = _integer(fs, "image_width", source)
            height = _integer(fs, "image_height", source)
            row_time = _optional_positive(fs, "row_time_us", source, names)
            exposure = _optional_positive(fs, "exposure_us", source, names)
        finally:
            fs.release()
        if matrix.shape != (3, 3):
            raise ConfigError(f"{source}: camera_matrix: expected 3x3, got {matrix.shape[0]}x{matrix.shape[1]}")
        if not (matrix[0, 0] > 0 and matrix[1, 1] > 0 and matrix[2, 2] == 1 and matrix[2, 0] == 0 == matrix[2, 1]):
            raise ConfigError(f"{source}: camera_matrix: expected [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0")
        if dist.size not in (4, 5, 8, 12, 14):
            raise ConfigError(f"{source}: distortion_coefficients: {dist.size} values; OpenCV takes 4, 5, 8, 12 or 14")
        if not np.all(np.isfinite(matrix)) or not np.all(np.isfinite(dist)):
            raise ConfigError(f"{source}: camera_matrix or distortion_coefficients hold non-finite values")
        return cls(matrix, dist, width, height, row_time, exposure, source)

    def dumps(self) -> str:
        fs = cv2.FileStorage("camera.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
        fs.write("camera_matrix", np.asarray(self.matrix, dtype=np.float64))
        fs.write("distortion_coefficients", np.asarray(self.distortion, dtype=np.float64).reshape(1, -1))
        fs.write("image_width", int(self.width))
        fs.write("image_height", int(self.height))
        if self.row_time_us is not None:
            fs.write("row_time_us", float(self.row_time_us))
        if self.exposure_us is not None:
            fs.write("exposure_us", float(self.exposure_us))
        return fs.releaseAndGetString()

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.dumps())


def visible_part(outline_px: np.ndarray, width: int, height: int) -> tuple[np.ndarray | None, float]:
    """The part of a convex outline (n, 2 image pixels) inside a width x height frame, whose
    pixels' centres are the integers (its edges at -0.5 and W - 0.5), and the share of the
    outline's area inside: (polygon (m, 2), share), or (None, 0.0) when none of it is. The
    simulator's truth boxes and the labeller's boxes of cut discs are both this polygon's extent."""
    poly = np.asarray(outline_px, np.float32)
    frame = np.array([[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]],
                     np.float32)
    full = abs(cv2.contourArea(poly))
    area, inside = cv2.intersectConvexConvex(poly, frame)
    if area <= 0 or inside is None or full <= 0:
        return None, 0.0
    return inside.reshape(-1, 2), float(min(area / full, 1.0))


def _matrix(fs, key: str, source: str) -> np.ndarray:
    node = fs.getNode(key)
    mat = node.mat()
    if mat is None:
        raise ConfigError(f"{source}: {key}: expected an opencv-matrix")
    return np.asarray(mat, dtype=np.float64)


def _integer(fs, key: str, source: str) -> int:
    node = fs.getNode(key)
    if not node.isInt():
        raise ConfigError(f"{source}: {key}: expected a whole number of pixels")
    value = int(node.real())
    if not (16 <= value <= 100_000):
        raise ConfigError(f"{source}: {key}: {value} px is outside [16, 100000]")
    return value


def _optional_positive(fs, key: str, source: str, names: set) -> float | None:
    if key not in names:
        return None
    node = fs.getNode(key)
    if not (node.isReal() or node.isInt()):
        raise ConfigError(f"{source}: {key}: expected a number of microseconds")
    value = node.real()
    if not (math.isfinite(value) and 0 < value < 1e6):
        raise ConfigError(f"{source}: {key}: {value} µs is outside (0, 1e6)")
    return float(value)
