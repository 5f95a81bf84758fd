"""What the pipeline hands on and hands back: the records between its stages and the result.

`MeasuredRegion` is a luminaire region measured and its frequency read; `IdentifiedRegion` the
same named as a room LED (the decode stage's output, or a
detector's box and name), the input of the centre and pose stages. `LocateResult` is one frame's
answer, with a `LedFix` per identified luminaire; `StageLaps` times the stages into its
`timings`, and `describe_frame` adds the frame's row time, border and the notes they call for.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rig.model.camera import CameraModel
from rig.model.pose import Pose
from rig.vision import centre as ctr
from rig.vision.decode import FrequencyEstimate, RowProfile
from rig.vision.uncertainty import position_sigma_m

ROW_TIME_WARN = 0.01        # a frame's row time this far from the camera file's is worth a note


class StageLaps:
    """The time of each pipeline stage (LocateResult.timings, ms): call it with a stage's name as
    the stage ends."""

    def __init__(self):
        self.timings: dict[str, float] = {}
        self.started = self._last = time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = (now - self._last) * 1e3
        self._last = now


@dataclass
class LedFix:
    """One identified luminaire in the frame."""
    id: str
    center_px: tuple[float, float]          # image pixels (with the lens's distortion)
    frequency_hz: float
    score: float
    bbox: tuple[int, int, int, int]         # x0, y0, x1, y1 of its region, end exclusive
    visible_fraction: float = 1.0
    residual_px: float = float("nan")       # reprojection error under the final pose
    used: bool = False                      # part of the consistent set the pose rests on
    sigma_px: float = float("nan")          # standard deviation of each centre coordinate

    def to_json(self) -> dict:
        return {"id": self.id, "center_px": [round(self.center_px[0], 2), round(self.center_px[1], 2)],
                "frequency_hz": round(self.frequency_hz, 1), "score": round(self.score, 3)}


@dataclass
class IdentifiedRegion:
    """A luminaire region and the room LED it is, the input of the centre and pose stages: from
    the ROI detector and the frequency decoder (`Locator.identify`), or from a detector's box and
    name (rig.vision.yolo_locate, through `Locator.measure_box`)."""
    measurement: ctr.RegionMeasurement
    index: int                              # into the room's LEDs
    score: float
    frequency_hz: float = float("nan")      # measured; nan when the name came without one
    bbox: tuple | None = None               # the box to report (x0, y0, x1, y1); None: the region's


@dataclass
class MeasuredRegion:
    """A luminaire region measured (support, row profile) with its blink frequency read, before
    the frame's common row time names it (`Locator.measure`)."""
    where: str                              # "region at x,y", for the reasons a region is rejected
    measurement: ctr.RegionMeasurement
    estimate: FrequencyEstimate | None      # None without stripes

    @property
    def profile(self) -> RowProfile:
        """The row profile the frequency was read from (`Locator.measure` measures with one)."""
        if self.measurement.profile is None:
            raise ValueError(f"{self.where}: measured without its row profile")
        return self.measurement.profile


@dataclass
class LocateResult:
    ok: bool
    reason: str = ""
    position_m: tuple[float, float, float] | None = None
    rpy_deg: tuple[float, float, float] | None = None
    rotation: np.ndarray | None = None      # 3x3, room -> camera
    leds: list[LedFix] = field(default_factory=list)
    reprojection_rms_px: float | None = None
    elapsed_ms: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    dropped: list[LedFix] = field(default_factory=list)  # identified, but left out of the pose
    rejected: list[str] = field(default_factory=list)   # why candidate regions were dropped
    row_time_us: float | None = None        # the row time the frame's stripes show (this image)
    row_time_sigma: float = 0.0             # its relative 1-sigma (decode's scale_sigma; 0: the file's stands)
    border_px: tuple[float, float] | None = None   # centred border against the camera file, if any
    notes: list[str] = field(default_factory=list)  # what the user should know (row time, border)
    covariance: np.ndarray | None = None    # 6x6: position (room m), rotation about room axes (rad)
    background_level: float | None = None   # the frame's background (black removed), where detected
    tracked: bool = False                   # located by the tracking fast path (rig.vision.tracking)
    turned_deg: int = 0                     # the stored frame is the sensor's grid turned this far (rig.vision.orientation)
    exif_orientation: int | None = None     # the file's EXIF orientation tag, where it has one

    @property
    def pose(self) -> Pose | None:
        if not self.ok or self.rotation is None or self.position_m is None:
            return None
        return Pose(self.rotation, np.asarray(self.position_m))

    def _fix(self) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
        """Position, angles and reprojection rms of a located frame; an error for one marked ok
        without them."""
        if self.position_m is None or self.rpy_deg is None or self.reprojection_rms_px is None:
            raise ValueError("a result marked ok lacks its position, angles or reprojection rms")
        return self.position_m, self.rpy_deg, self.reprojection_rms_px

    def to_json(self, image_name: str) -> dict:
        """The `vlp-rig locate --json` line (docs/formats.md)."""
        doc = {"image": image_name, "ok": self.ok}
        if self.ok:
            position, rpy, rms = self._fix()
            doc["position_m"] = [round(v, 4) for v in position]
            doc["rpy_deg"] = [round(v, 3) for v in rpy]
        else:
            doc["reason"] = self.reason
        doc["leds"] = [led.to_json() for led in self.leds]
        if self.ok:
            doc["reprojection_rms_px"] = round(rms, 3)
        doc["elapsed_ms"] = round(self.elapsed_ms, 2)
        if self.row_time_us is not None:
            doc["row_time_us"] = round(self.row_time_us, 4)
        if self.border_px is not None:
            doc["border_px"] = [round(v, 3) for v in self.border_px]
        if self.rejected:
            doc["rejected"] = list(self.rejected)
        if self.turned_deg:
            doc["turned_deg"] = self.turned_deg
        if self.exif_orientation is not None:
            doc["exif_orientation"] = self.exif_orientation
        if self.notes:
            doc["notes"] = list(self.notes)
        if self.ok and self.covariance is not None:
            doc["covariance"] = [[float(f"{v:.4g}") for v in row] for row in self.covariance]
            doc["position_sigma_m"] = round(position_sigma_m(self.covariance), 6)
        return doc


def failed(reason: str, started: float) -> LocateResult:
    """A frame that could not be located, timed from `started` (time.perf_counter)."""
    return LocateResult(False, reason, elapsed_ms=(time.perf_counter() - started) * 1e3)


def describe_frame(result: LocateResult, camera: CameraModel, scale: float, scale_sigma: float = 0.0) -> None:
    """The frame's row time (`scale` times the camera file's, `scale_sigma` its relative
    sigma), border and the notes they call for, on its result."""
    result.row_time_us = camera.decoding_row_time_us() * scale
    result.row_time_sigma = scale_sigma
    if abs(scale - 1) > ROW_TIME_WARN:
        result.notes.append(f"the stripes show {result.row_time_us:.3f} µs rows, the camera file "
                            f"{camera.source} says {camera.row_time_us:.3f} µs ({(scale - 1) * 100:+.1f} %)")
    describe_border(result, camera)


def describe_border(result: LocateResult, camera: CameraModel) -> None:
    """The centred border the frame has against the camera file, if any, and its note."""
    result.border_px = camera.border_px if camera.bordered else None
    if camera.bordered:
        result.notes.append(camera.describe_border())
