"""Positioning from a YOLO detector's boxes: the detector boxes and names the LEDs, then a pose.

An alternative to the Locator's ROI + frequency decoder (rig.vision.locator): `YoloLocator` takes
the detections of a `YoloDetector` and keeps the most confident box per LED id (the other
detections of a room LED go to the result's `dropped`). Two ways to turn boxes into a pose:

- centres="outline" (the default): the pixels inside each box are measured as the ROI path
  measures a region (rig.vision.boxes) and handed, with the detector's name, to the Locator's
  own centre and pose stages (`Locator.solve_identified`): sub-pixel outline, circle fit, PnP
  whose ambiguous P3P candidates the outlines tell apart, outlines re-fitted on their planes
  (cut discs too), the outline pose for two luminaires or a line, and the covariance;
- centres="box": the box centre is the luminaire's image (the thesis's choice; it is biased for
  discs cut by the border, so those are left out when enough whole ones remain), undistorted and
  solved with the pipeline's robust PnP, nothing more: "detector + PnP (the thesis's way)".

The result is the pipeline's LocateResult, so `locate --json` output and `vlp-rig eval` treat both
paths alike; each luminaire reports the detector's box. It has the Locator's entry points
(`locate_image`, `locate_bayer` for the capture session, `locate_file` for `vlp-rig locate
--yolo`); the network sees 8-bit RGB (a mosaic is demosaiced for it), the outlines are measured
on the frame as given (a raw mosaic stays raw).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from rig.errors import RigError
from rig.vision.yolo import Detection, YoloDetector
from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.vision.boxes import frame_background
from rig.vision.frames import FrameView, image_to_view, load_file
from rig.vision.locator import Locator
from rig.vision.results import IdentifiedRegion, LedFix, LocateResult
from rig.vision.pnp import collinear, solve_pose

_BAYER_TO_RGB = {"BGGR": cv2.COLOR_BayerBGGR2RGB, "RGGB": cv2.COLOR_BayerRGGB2RGB,
                 "GRBG": cv2.COLOR_BayerGRBG2RGB, "GBRG": cv2.COLOR_BayerGBRG2RGB}


CENTRES = ("outline", "box")


class YoloLocator:
    """Locates the camera from a YOLO detector's boxes and names (module docstring). centres:
    "outline" (the Locator's centre and pose stages on the pixels in each box) or "box" (the box
    centres to PnP, the thesis's way); locator_options go to that Locator (max_position_sigma_m,
    survey_sigma_m, intrinsics_sigma_px: its covariance and refusals)."""

    def __init__(self, detector: YoloDetector, room: Room, camera: CameraModel, max_tilt_deg: float = 60.0,
                 *, centres: str = "outline", **locator_options):
        if centres not in CENTRES:
            raise ValueError(f"centres {centres!r}: one of {', '.join(CENTRES)}")
        self.detector, self.room, self.camera, self.max_tilt_deg = detector, room, camera, max_tilt_deg
        self.centres = centres
        self.ids = {led.id: led for led in room.leds}
        self.index = {led.id: n for n, led in enumerate(room.leds)}
        # the ROI path's centre and pose stages, with its options (outline check, uncertainty)
        self.locator = Locator(room, camera, max_tilt_deg=max_tilt_deg, **locator_options)

    def locate_bayer(self, bayer: np.ndarray, pattern: str = "BGGR", black_level: float = 64,
                     timestamp_s: float | None = None, white_level: float | None = None) -> LocateResult:
        started = time.perf_counter()
        try:
            view = FrameView(np.asarray(bayer), pattern=pattern, black_level=black_level)
            image = mosaic_to_rgb(view, white_level)
        except RigError as exc:
            return LocateResult(False, str(exc), elapsed_ms=(time.perf_counter() - started) * 1e3)
        return _with_stage(self._locate(image, view), "demosaic", started)

    def locate_file(self, path, timestamp_s: float | None = None) -> LocateResult:
        started = time.perf_counter()
        try:
            view = load_file(path)
            image = mosaic_to_rgb(view) if view.is_mosaic else np.asarray(view.data)
        except RigError as exc:
            return LocateResult(False, str(exc), elapsed_ms=(time.perf_counter() - started) * 1e3)
        return _with_stage(self._locate(image, view), "load", started)

    def locate_image(self, image: np.ndarray, timestamp_s: float | None = None) -> LocateResult:
        try:
            view = image_to_view(image)
        except RigError as exc:
            return LocateResult(False, str(exc))
        return self._locate(np.asarray(image), view)

    def _locate(self, image: np.ndarray, view: FrameView) -> LocateResult:
        """The detector on `image` (what the network reads), the centres on `view` (the same frame)."""
        started = time.perf_counter()
        try:
            camera = self.camera.scaled_to(image.shape[1], image.shape[0])
        except RigError as exc:
            return LocateResult(False, str(exc), elapsed_ms=(time.perf_counter() - started) * 1e3)
        detections = [d for d in self.detector.detect(image) if d.led_id in self.ids]
        detected = time.perf_counter()
        best: dict[str, Detection] = {}
        for det in detections:
            if det.led_id not in best or det.score > best[det.led_id].score:
                best[det.led_id] = det
        if self.centres == "box":
            result = self._from_box_centres(list(best.values()), detections, camera, image.shape)
        else:
            result = self._from_outlines(view, list(best.values()), detections)
        result.timings = {"detect": (detected - started) * 1e3, **result.timings}
        result.elapsed_ms = (time.perf_counter() - started) * 1e3
        return result

    def _from_outlines(self, view: FrameView, chosen: list[Detection], detections: list[Detection]) -> LocateResult:
        """Each chosen box measured as a ROI region and solved by the Locator's own stages."""
        started = time.perf_counter()
        background = frame_background(view)
        identified, unmeasured = [], []
        for det in sorted(chosen, key=lambda d: -d.score):
            m = self.locator.measure_box(view, det.bbox, background)
            if m is None:
                unmeasured.append(det)
                continue
            identified.append(IdentifiedRegion(m, self.index[det.led_id], det.score, bbox=_int_box(det)))
        measured = (time.perf_counter() - started) * 1e3
        result = self.locator.solve_identified(view, identified)
        result.timings = {"measure": measured, **result.timings}
        result.rejected = [f"{d.led_id}: no disc inside its box" for d in unmeasured] + result.rejected
        # every detection stays in the result with its box: the other boxes of an LED, and the
        # chosen ones the centre stage could not use (no disc, too little of it in the frame)
        kept = {f.id for f in result.leds + result.dropped}
        result.dropped += [self._fix(d) for d in detections
                           if not any(d is c for c in chosen) or d.led_id not in kept]
        return result

    def _from_box_centres(self, chosen: list[Detection], detections: list[Detection], camera: CameraModel,
                          shape) -> LocateResult:
        """The thesis's way: box centres, undistorted, robust PnP."""
        h, w = shape[:2]
        started = time.perf_counter()
        chosen = _prefer_whole(chosen, w, h, lambda d: self.ids[d.led_id].position)
        fixes = [self._fix(d) for d in chosen]
        dropped = [self._fix(d) for d in detections if not any(d is c for c in chosen)]
        if len(fixes) < 3:
            return LocateResult(False, f"{len(fixes)} identified LED(s); a pose needs 3", leds=fixes, dropped=dropped)
        obj = np.array([self.ids[f.id].position for f in fixes])
        pix = np.array([f.center_px for f in fixes], np.float64).reshape(-1, 1, 2)
        ideal = cv2.undistortPoints(pix, camera.matrix, camera.distortion, P=camera.matrix).reshape(-1, 2)
        sol = solve_pose(obj, ideal, camera.matrix, max_residual_px=max(3.0, 2e-3 * camera.fx),
                         max_tilt_deg=self.max_tilt_deg)
        timings = {"pose": (time.perf_counter() - started) * 1e3}
        if not sol.ok:
            return LocateResult(False, sol.reason, leds=fixes, timings=timings, dropped=dropped)
        for fix, used, res in zip(fixes, sol.inliers, sol.residuals_px):
            fix.used, fix.residual_px = bool(used), float(res)
        rpy = cv2.RQDecomp3x3(sol.pose.rotation)[0]
        return LocateResult(True, position_m=tuple(float(v) for v in sol.pose.position),
                            rpy_deg=tuple(float(v) for v in rpy), rotation=sol.pose.rotation, leds=fixes,
                            reprojection_rms_px=sol.rms_px, timings=timings, dropped=dropped)

    def _fix(self, d: Detection) -> LedFix:
        return LedFix(d.led_id, ((d.bbox[0] + d.bbox[2]) / 2 - 0.5, (d.bbox[1] + d.bbox[3]) / 2 - 0.5),
                      self.ids[d.led_id].frequency_hz, d.score, _int_box(d))


def _int_box(d: Detection) -> tuple[int, int, int, int]:
    return tuple(int(round(v)) for v in d.bbox)


def _prefer_whole(dets: list[Detection], width: int, height: int, position=None,
                  margin: float = 1.0) -> list[Detection]:
    """Boxes that touch the frame's edge have a biased centre: drop them if three others remain
    that are not all on one line in the room (`position(det)`: the LED's room position)."""
    whole = [d for d in dets if d.bbox[0] > margin and d.bbox[1] > margin
             and d.bbox[2] < width - margin and d.bbox[3] < height - margin]
    if len(whole) < 3 or (position is not None and collinear(np.array([position(d) for d in whole]))):
        return dets
    return whole


def mosaic_to_rgb(view: FrameView, white_level: float | None = None) -> np.ndarray:
    """8-bit RGB of a Bayer mosaic, black removed; full scale is `white_level` or, unknown, the
    smallest bit depth (8..16) that holds the data's maximum. 8 bits is what the network reads
    (rig.vision.yolo.to_rgb8); OpenCV's saturating scale does it in one pass over the frame."""
    rgb = cv2.cvtColor(np.asarray(view.data, np.uint16), _BAYER_TO_RGB[view.pattern])
    if white_level is None:
        white_level = float(2 ** max(8, int(rgb.max()).bit_length()) - 1)
    gain = 255.0 / max(white_level - view.black_level, 1.0)
    return cv2.convertScaleAbs(rgb, alpha=gain, beta=-view.black_level * gain)


def _with_stage(result: LocateResult, stage: str, started: float) -> LocateResult:
    """Put the time before locate_image (reading, demosaicing) in front of its timings."""
    total = (time.perf_counter() - started) * 1e3
    result.timings = {stage: total - result.elapsed_ms, **result.timings}
    result.elapsed_ms = total
    return result
