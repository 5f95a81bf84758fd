"""The positioning pipeline end to end: frame -> luminaires -> IDs -> centres -> pose.

    loc = Locator(room, camera)
    res = loc.locate_bayer(bayer, pattern="BGGR", black_level=64)   # raw mosaic, the fast path
    res = loc.locate_image(rgb_or_grey)                             # 8/16-bit grey or RGB
    res = loc.locate_file("VLP_6_1.tiff")                           # DNG, TIFF, PNG, JPEG

Stages, each timed in `res.timings` (ms): detect (coarse image, threshold, stripe grouping),
decode (row profile, frequency, ID), centre (outline, circle fit), pose (robust PnP, then the
outlines are re-fitted on each luminaire's plane with that pose and the pose solved again).
A frame of another size than the camera file is scaled when the aspect ratio agrees, used with
the principal point shifted when it differs by a centred border of a few pixels (said once in the
log and in every result's `border_px`), else refused. The row time is the frame's own: fitted as
one common frequency scale over all its luminaires with their IDs (`row_time_us` in the result; a
note when it is more than 1 % from the camera file's). Any failure is a LocateResult with ok
False and a reason; only programming errors raise. A stream's frames take a fast path where the
last fixes predict them (rig.vision.tracking's StreamLocator, what `vlp-rig track` uses).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from rig.errors import RigError
from rig.model.camera import CameraModel
from rig.model.pose import Pose
from rig.model.room import MIRROR_KEY, MIRROR_X, Room
from rig.stats import median
from rig.vision import centre as ctr
from rig.vision.boxes import frame_background, measure_box
from rig.vision.decode import FrequencyDecoder, IdClassifier, vote
from rig.vision.detect import DetectorSettings, detect_regions
from rig.vision.frames import FrameView, image_to_view, load_file
from rig.vision.kalman import ConstantVelocityFilter
from rig.vision.outline_pose import solve_from_outlines
from rig.vision.pnp import collinear, reprojection, solve_pose
from rig.vision.uncertainty import centre_sigma_px, outline_residual_parts, pose_covariance, position_sigma_m

log = logging.getLogger("rig.vision")
ROW_TIME_WARN = 0.01        # a frame's row time this far from the camera file's is worth a note
# The outline check's limit, from its cost on right and wrong poses. Right poses: at most 0.019 on
# the real thesis frame, 0.015 on realistic renders (ring/hotspot downlights, the thesis's stored
# 8-bit crops, phone JPEGs of blooming bare LEDs; P3P's right solutions 0.017), 0.035 on the
# ideal renderer's blooming 40 mm LEDs. Wrong poses (P3P's other solutions, > 10 cm away): 0.10-0.46
# in the median, 0.007-0.067 at the 5th percentile, 0.18 and more on the real frame. They overlap
# only in the wrong poses' low tail, which the 3x ratio between candidates (pnp) handles.
MAX_OUTLINE_COST = 0.05
RESOLVE_JUMP_M = 0.02         # a re-solve moving the pose farther than this has jumped
OUTLINE_MAX_SIGMA_M = 0.05     # an outline pose (two luminaires, a line) less certain than this is no pose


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
    the ROI detector and the frequency decoder (`Locator`), or from a detector's box and name
    (rig.vision.yolo_locate, through `Locator.measure_box`)."""
    measurement: ctr.RegionMeasurement
    index: int                              # into the room's LEDs
    score: float
    frequency_hz: float = float("nan")      # measured; nan when the name came without one
    bbox: tuple | None = None               # the box to report (x0, y0, x1, y1); None: the region's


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
    border_px: tuple[float, float] | None = None   # centred border against the camera file, if any
    notes: list[str] = field(default_factory=list)  # what the user should know (row time, border)
    covariance: np.ndarray | None = None    # 6x6: position (room m), rotation about room axes (rad)
    background_level: float | None = None   # the frame's background (black removed), where detected
    tracked: bool = False                   # located by the tracking fast path (rig.vision.tracking)

    @property
    def pose(self) -> Pose | None:
        if not self.ok:
            return None
        return Pose(self.rotation, np.asarray(self.position_m))

    def to_json(self, image_name: str) -> dict:
        """The `vlp-rig locate --json` line (docs/formats.md)."""
        doc = {"image": image_name, "ok": self.ok}
        if self.ok:
            doc["position_m"] = [round(v, 4) for v in self.position_m]
            doc["rpy_deg"] = [round(v, 3) for v in self.rpy_deg]
        else:
            doc["reason"] = self.reason
        doc["leds"] = [led.to_json() for led in self.leds]
        if self.ok:
            doc["reprojection_rms_px"] = round(self.reprojection_rms_px, 3)
        doc["elapsed_ms"] = round(self.elapsed_ms, 2)
        if self.row_time_us is not None:
            doc["row_time_us"] = round(self.row_time_us, 4)
        if self.border_px is not None:
            doc["border_px"] = [round(v, 3) for v in self.border_px]
        if self.notes:
            doc["notes"] = list(self.notes)
        if self.ok and self.covariance is not None:
            doc["covariance"] = [[float(f"{v:.4g}") for v in row] for row in self.covariance]
            doc["position_sigma_m"] = round(position_sigma_m(self.covariance), 6)
        return doc


class Locator:
    """Locates the camera in `room` from single frames (or a stream, with `kalman=True`).

    classifier: an IdClassifier (e.g. a learned ONNX model) that votes with the physics decoder,
    or replaces it when its `replaces_physics` is true. max_tilt_deg: how far from straight up
    the camera may look (used to choose among P3P's solutions and reject absurd poses).
    max_outline_cost: how far the outlines, back-projected under the pose onto each luminaire's
    plane, may be from circles of the room's diameters (relative): the last check on a pose.
    Set from measured costs (see MAX_OUTLINE_COST). max_position_sigma_m: refuse a fix whose
    position uncertainty (rig.vision.uncertainty) is larger; None: no limit. survey_sigma_m,
    intrinsics_sigma_px (fx, fy, cx, cy): how well the room and camera files are known, added to
    the covariance.
    """

    def __init__(self, room: Room, camera: CameraModel, *, classifier: IdClassifier | None = None,
                 kalman: bool = False, max_tilt_deg: float = 60.0, min_visible_fraction: float = 1 / 3,
                 max_outline_cost: float | None = None, consistency_rad: float = 5e-3,
                 max_position_sigma_m: float | None = None, survey_sigma_m: float = 0.0,
                 intrinsics_sigma_px=(0.0, 0.0, 0.0, 0.0)):
        max_outline_cost = MAX_OUTLINE_COST if max_outline_cost is None else max_outline_cost
        self.room = room
        self.geometry = room.right_handed()      # where the LEDs are, in a right-handed frame
        self.consistency_rad = consistency_rad
        self.camera = camera
        self.classifier = classifier
        self.decoder = FrequencyDecoder(room)
        self.max_tilt_deg = max_tilt_deg
        self.min_visible_fraction = min_visible_fraction
        self.max_outline_cost = max_outline_cost
        self.filter = ConstantVelocityFilter() if kalman else None
        self.max_position_sigma_m = max_position_sigma_m
        self.survey_sigma_m = survey_sigma_m
        self.intrinsics_sigma_px = tuple(intrinsics_sigma_px)
        self._scaled: dict[tuple[int, int], tuple[CameraModel, DetectorSettings]] = {}

    # --- entry points ------------------------------------------------------------------------

    def locate_bayer(self, bayer: np.ndarray, pattern: str = "BGGR", black_level: float = 64,
                     timestamp_s: float | None = None) -> LocateResult:
        started = time.perf_counter()
        try:
            view = FrameView(np.asarray(bayer), pattern=pattern, black_level=black_level)
        except RigError as exc:
            return _failed(str(exc), started)
        return self._locate(view, started, timestamp_s)

    def locate_image(self, image: np.ndarray, timestamp_s: float | None = None) -> LocateResult:
        started = time.perf_counter()
        try:
            view = image_to_view(image)
        except RigError as exc:
            return _failed(str(exc), started)
        return self._locate(view, started, timestamp_s)

    def locate_view(self, view: FrameView, timestamp_s: float | None = None) -> LocateResult:
        """A frame already loaded (the dataset tools read each frame once for every stage)."""
        return self._locate(view, time.perf_counter(), timestamp_s)

    def locate_file(self, path: str | Path, timestamp_s: float | None = None) -> LocateResult:
        started = time.perf_counter()
        try:
            view = load_file(path)
        except RigError as exc:
            return _failed(str(exc), started)
        except MemoryError:                    # one image too big for this machine: the batch goes on
            return _failed(f"{Path(path).name}: out of memory reading it", started)
        loaded = time.perf_counter()
        try:
            result = self._locate(view, loaded, timestamp_s)
        except MemoryError:
            return _failed(f"{Path(path).name}: out of memory locating it", started)
        result.timings = {"load": (loaded - started) * 1e3, **result.timings}
        result.elapsed_ms = (time.perf_counter() - started) * 1e3
        return result

    # --- pipeline ----------------------------------------------------------------------------

    def _for_size(self, width: int, height: int):
        key = (width, height)
        if key not in self._scaled:
            camera = self.camera.scaled_to(width, height)
            if camera.bordered:
                log.warning("%s", camera.describe_border())
            self._scaled[key] = (camera, DetectorSettings.for_room(self.room, camera, self.min_visible_fraction))
        return self._scaled[key]

    def _locate(self, view: FrameView, started: float, timestamp_s: float | None) -> LocateResult:
        lap = StageLaps()

        try:
            camera, settings = self._for_size(view.width, view.height)
        except RigError as exc:
            return _failed(str(exc), started)
        if not camera.row_time_us:
            return _failed(f"camera file {camera.source} has no row_time_us; LED IDs cannot be decoded", started)
        regions, background = detect_regions(view, settings)
        lap("detect")
        candidates, rejected, scale = self._identify(view, regions, settings, background, camera)
        lap("decode")
        result = self._centres_and_pose(view, candidates, camera, rejected, lap)
        result.timings = lap.timings
        result.background_level = background
        _describe_frame(result, camera, scale)
        if self.filter is not None:
            apply_filter(self.filter, result, timestamp_s)
        result.elapsed_ms = (time.perf_counter() - started) * 1e3
        return result

    def solve_identified(self, view: FrameView, identified: list[IdentifiedRegion]) -> LocateResult:
        """The centre and pose stages on regions named elsewhere (a detector's boxes): outlines and
        circle fits, PnP whose candidates the outlines tell apart, the outlines re-fitted on their
        planes, the outline pose for two luminaires or a line, and the covariance. Timed as
        "centre" and "pose"; no row time (nothing was decoded) and no stream filter."""
        lap = StageLaps()

        try:
            camera, _ = self._for_size(view.width, view.height)
        except RigError as exc:
            return _failed(str(exc), lap.started)
        result = self._centres_and_pose(view, identified, camera, [], lap)
        result.timings = lap.timings
        _describe_border(result, camera)
        return result

    def measure_box(self, view: FrameView, bbox, background: float | None = None) -> ctr.RegionMeasurement | None:
        """The luminaire inside a detector's box (x0, y0, x1, y1 pixels of this frame), measured
        as a ROI region (rig.vision.boxes); None when no disc is inside. `background`: the frame's
        dark level, when the caller measures several boxes of one frame (boxes.frame_background)."""
        camera, settings = self._for_size(view.width, view.height)
        if background is None:
            background = frame_background(view)
        return measure_box(view, bbox, settings, background, (camera.row_time_us or 0.0) * 1e-6)

    def _centres_and_pose(self, view, identified, camera, rejected, lap) -> LocateResult:
        """The stages after identification, shared by both sources of identified regions."""
        fixes = self._first_centres(view, identified, camera, rejected)
        lap("centre")
        result = self._solve(fixes, camera, rejected)
        lap("pose")
        result.rejected = rejected
        return result

    def _identify(self, view, regions, settings, background, camera):
        """Row profile and ID of each region; the rest are rejected with a reason."""
        row_time_s = camera.row_time_us * 1e-6
        found, rejected, measured = [], [], []
        for region in regions:
            where = f"region at {region.center_px[0]:.0f},{region.center_px[1]:.0f}"
            m = ctr.measure_region(view, region, settings, background, row_time_s)
            if m is None:
                rejected.append(f"{where}: no disc inside")
                continue
            measured.append((where, m, self.decoder.estimate(m.profile)))
        # One row time for the whole frame: fitted with the IDs over all its luminaires.
        scale = self.decoder.common_scale([est for _, _, est in measured])
        for where, m, est in measured:
            decoded = self.decoder.decode(m.profile, scale, est)
            scores = decoded.scores
            if self.classifier is not None:
                # the crop is at 1/m.scale of the sensor's rows: its rows take m.scale row times
                learned = np.asarray(self.classifier.scores(
                    m.crop, m.profile, crop_row_time_s=m.profile.row_time_s * m.scale), np.float64)
                scores = learned if getattr(self.classifier, "replaces_physics", False) else vote(decoded, learned)
                best = int(np.argmax(scores))
                ok = scores[best] >= self.decoder.min_score
            else:
                best, ok = decoded.best, decoded.best >= 0
            if not ok:
                rejected.append(f"{where}: {self._unidentified_reason(decoded, scores)}")
                continue
            freq = decoded.estimate.frequency_hz if decoded.estimate else float("nan")
            found.append(IdentifiedRegion(m, best, float(scores[best]), freq))
        # A room LED is seen once; a second region with its ID is a reflection or an error.
        # Keep the two most confident of each ID: the pose's consistency test picks between them.
        found.sort(key=lambda f: -f.score)
        count: dict[int, int] = {}
        kept = []
        for item in found:
            count[item.index] = count.get(item.index, 0) + 1
            if count[item.index] > 2:
                rejected.append(f"a third region decoded as {self.room.leds[item.index].id}; dropped")
                continue
            kept.append(item)
        return kept, rejected, scale

    def _unidentified_reason(self, decoded, scores) -> str:
        if self.classifier is None:
            return decoded.reason
        if getattr(self.classifier, "replaces_physics", False):
            return f"classifier found no LED (best score {float(np.max(scores)):.2f})"
        if decoded.abstains:
            return f"{decoded.reason}, and the classifier alone is unsure (best score {float(np.max(scores)):.2f})"
        if decoded.best < 0:
            return decoded.reason
        return f"decoder says {self.room.leds[decoded.best].id}, the classifier disagrees"

    def _first_centres(self, view, candidates: list[IdentifiedRegion], camera, rejected):
        fixes = []
        for named in candidates:
            m, best, score = named.measurement, named.index, named.score
            led = self.geometry.leds[best]
            outline = ctr.find_outline(m, view)
            ideal = ctr.undistort_px(outline, camera.matrix, camera.distortion)
            if not m.region.touches_border:    # an ellipse fitted to a short arc is no judge
                ideal = ctr.prune_outline(ideal)
            fit = ctr.fit_circle(ideal)
            if fit is None:
                rejected.append(f"{led.id}: outline too short to fit")
                continue
            cx, cy, r, rms = fit
            fraction = min(1.0, m.support_area_px / (np.pi * r * r)) if r > 0 else 0.0
            if fraction < self.min_visible_fraction:
                rejected.append(f"{led.id}: only {fraction:.0%} of the luminaire in the frame")
                continue
            cut = m.region.touches_border or fraction < 0.9
            sigma = centre_sigma_px(rms, len(ideal), fraction, cut)
            fixes.append(_Fix(led, best, score, named.frequency_hz, m, ideal, np.array([cx, cy]), r, fraction, cut,
                              sigma, named.bbox or m.region.bbox))
        return fixes

    def _solve(self, fixes, camera, rejected) -> LocateResult:
        if len(fixes) < 3 or collinear(np.array([f.led.position for f in fixes])):
            return self._solve_from_outlines(fixes, camera, rejected)
        # LEDs agree when each reprojects within this angle: room surveys and calibrations are
        # good to a few mm at ceiling distance (5 mrad ~ 12 mm at 2.5 m), a wrong ID is off by a
        # luminaire spacing (0.2 m and more).
        threshold = max(1.5, self.consistency_rad * camera.fx)

        def solve(subset, loose=False):
            obj = np.array([f.led.position for f in subset])
            img = np.array([f.centre for f in subset])
            limit = [max(threshold, 0.12 * f.radius_px) if loose and f.cut else threshold for f in subset]
            return solve_pose(obj, img, camera.matrix, max_residual_px=limit, max_tilt_deg=self.max_tilt_deg,
                              verify=lambda pose: _outline_cost(subset, pose, camera), max_cost=self.max_outline_cost)

        # A circle fitted to part of an outline is biased: discs cut by the border count with a
        # loose limit until a first pose has let their outlines be fitted on their own planes.
        sol = solve(fixes, loose=True)
        cost, detail = float("inf"), ""
        for _ in range(2 if any(f.cut for f in fixes) else 1):
            if not sol.ok:
                break
            cost, detail = self._refine_centres(fixes, sol, camera)
            checked, sol = sol.pose, solve(fixes)
            if sol.ok and np.linalg.norm(sol.pose.position - checked.position) > RESOLVE_JUMP_M:
                # refined centres move a pose by millimetres: a jump is another minimum of the
                # solve, which the outlines have not judged yet
                cost = _outline_cost([f for f, ok in zip(fixes, sol.inliers) if ok], sol.pose, camera)
                detail = (f"the re-solved pose is {100 * np.linalg.norm(sol.pose.position - checked.position):.0f} cm "
                          f"from the one the outlines fitted")
        leds_out = []
        for i, (f, fix) in enumerate(zip(fixes, _led_fixes(fixes, camera))):
            if sol.ok:
                fix.residual_px = float(sol.residuals_px[i])
                fix.used = bool(sol.inliers[i])
                if not fix.used:
                    rejected.append(f"{f.led.id}: inconsistent with the others "
                                    f"({fix.residual_px:.1f} px off), dropped")
            leds_out.append(fix)
        if not sol.ok:
            reason = self._mirror_hint(fixes, camera) or sol.reason
            if sol.candidates:
                where = " and ".join("(" + ", ".join(f"{v:.3f}" for v in _in_file_frame(p, self.room).position) + ") m"
                                     for p in sol.candidates)
                reason = f"{reason}; candidates {where}"
            return LocateResult(False, reason, leds=leds_out)
        if cost > self.max_outline_cost:
            return LocateResult(False, f"the luminaires' outlines do not fit the pose (cost {cost:.3f} > "
                                       f"{self.max_outline_cost:g}): {detail}", leds=leds_out)
        return self._pose_result(fixes, sol, camera, leds_out)

    def _pose_result(self, fixes, sol, camera, leds_out) -> LocateResult:
        """The fix of a consistent pose solution: its covariance from the inliers' centres, or
        the refusal of a pose too uncertain (also the tracking fast path's last step)."""
        used = [f for f, ok in zip(fixes, sol.inliers) if ok]
        scale = camera.width / self.camera.width          # the intrinsics' sigmas scale with the frame
        cov = pose_covariance([f.led.position for f in used], sol.pose, camera.matrix, [f.sigma_px for f in used],
                              survey_sigma_m=self.survey_sigma_m,
                              intrinsics_sigma_px=[scale * v for v in self.intrinsics_sigma_px],
                              residuals_px=sol.residuals_px[sol.inliers], shared_errors=True)
        refusal = self._uncertainty_refusal(cov)
        if refusal:
            return LocateResult(False, refusal, leds=leds_out)
        pose = _in_file_frame(sol.pose, self.room)
        return LocateResult(True, "", tuple(float(v) for v in pose.position), pose.rpy_deg,
                            pose.rotation.copy(), [x for x in leds_out if x.used], sol.rms_px,
                            dropped=[x for x in leds_out if not x.used],
                            covariance=_covariance_in_file_frame(cov, self.room))

    def _solve_from_outlines(self, fixes, camera, rejected) -> LocateResult:
        """Two luminaires, or all on one line: the outlines and the mounting fix the pose
        (rig.vision.outline_pose), or the reason they do not."""
        best: dict[str, _Fix] = {}
        for f in sorted(fixes, key=lambda f: -f.score):
            if f.led.id in best:
                rejected.append(f"a second region decoded as {f.led.id}; dropped")
            else:
                best[f.led.id] = f
        used = list(best.values())
        leds_out = _led_fixes(used, camera)
        what = f"{len(used)} identified LED(s)" if len(used) < 3 else f"the {len(used)} identified LEDs lie on one line"
        if len(used) < 2:
            return LocateResult(False, f"{what}; a pose needs 3, or 2 whose outlines fix it", leds=leds_out)
        sol = solve_from_outlines([f.led.position for f in used], [0.5 * f.led.diameter_m for f in used],
                                  [f.ideal for f in used], camera.matrix, max_tilt_deg=self.max_tilt_deg,
                                  max_rms_rel=self.max_outline_cost)
        if not sol.ok:
            return LocateResult(False, f"{what}, the pose rests on their outlines: {sol.reason}", leds=leds_out)
        refusal = self._uncertainty_refusal(sol.covariance, OUTLINE_MAX_SIGMA_M)
        if refusal:
            return LocateResult(False, f"{what}, the pose rests on their outlines: {refusal}", leds=leds_out)
        for f, fix, residual in zip(used, leds_out, sol.residuals_px):
            f.centre = ctr.project_ideal(f.led.position, camera.matrix, sol.pose)
            c = ctr.distort_px(f.centre[None], camera.matrix, camera.distortion)[0]
            fix.center_px, fix.residual_px, fix.used = (float(c[0]), float(c[1])), float(residual), True
        pose = _in_file_frame(sol.pose, self.room)
        return LocateResult(True, "", tuple(float(v) for v in pose.position), pose.rpy_deg, pose.rotation.copy(),
                            leds_out, sol.rms_px, covariance=_covariance_in_file_frame(sol.covariance, self.room))

    def _uncertainty_refusal(self, cov, undetermined_m: float | None = None) -> str:
        if cov is None:
            return "the luminaires used do not determine the pose (singular covariance)"
        sigma = position_sigma_m(cov)
        if undetermined_m is not None and sigma > undetermined_m:
            return f"the pose is not determined (position uncertainty {sigma:.3g} m)"
        if self.max_position_sigma_m is not None and sigma > self.max_position_sigma_m:
            return (f"position uncertainty {sigma:.4g} m exceeds the limit "
                    f"{self.max_position_sigma_m:g} m ([positioning] max_position_sigma_m)")
        return ""

    def _mirror_hint(self, fixes, camera) -> str:
        """When 4+ LEDs agree on no pose, but would in the mirror image of the room: say so, and
        how to fix the room file. Empty when the mirror does not help either."""
        if len(fixes) < 4 or len({f.index for f in fixes}) < 4:
            return ""
        mirror = self.geometry.mirrored()
        flipped = [replace(f, led=mirror.leds[f.index], centre=f.centre.copy()) for f in fixes]
        threshold = max(1.5, self.consistency_rad * camera.fx)
        sol = solve_pose(np.array([f.led.position for f in flipped]), np.array([f.centre for f in flipped]),
                         camera.matrix, max_residual_px=[max(threshold, 0.12 * f.radius_px) if f.cut else threshold
                                                         for f in flipped], max_tilt_deg=self.max_tilt_deg)
        if not sol.ok or sol.inliers.sum() < 4:
            return ""
        if self.room.surveyed_from_below:
            fix = f"remove `{MIRROR_KEY} = true` from it"
        else:
            fix = f"add `{MIRROR_KEY} = true` at its top (x as seen looking up at the ceiling)"
        twin = self.room.builtin_twin()
        if twin:
            fix += f", or use `--room {twin}`: the same LEDs, declared so"
        return (f"the {int(sol.inliers.sum())} LEDs fit only the mirror image (x -> -x) of the room file "
                f"{self.room.source}: it looks {'not ' if self.room.surveyed_from_below else ''}surveyed "
                f"seen from below; {fix}")

    def _refine_centres(self, fixes, sol, camera) -> tuple[float, str]:
        """Re-fit every outline on its luminaire's plane under the current pose; returns how far
        the inliers' outlines are from circles of the room's diameters (see _outline_cost), and
        in words what is farthest off."""
        planes = _back_projected(fixes, camera.matrix, sol.pose)
        free = {i: ctr.circle_on_plane(planes[i]) for i, f in enumerate(fixes) if not f.cut}
        ratios = [free[i][1] / (0.5 * fixes[i].led.diameter_m) for i in free
                  if free[i] is not None and sol.inliers[i]]
        scale = median(ratios) if ratios else 1.0
        errors, named, moved = [], [], []
        for i, f in enumerate(fixes):
            fit = free.get(i)
            if i not in free:
                fit = ctr.circle_on_plane(planes[i], scale * 0.5 * f.led.diameter_m)
            if fit is None:
                if sol.inliers[i]:
                    errors.append(float("inf"))
                    named.append(f"{f.led.id}'s outline does not meet its plane")
                continue
            (x, y), radius_m, rms = fit
            noise_m, shape_m = rms, 0.0         # a cut disc's arc cannot tell its shape from its centre
            if not f.cut:
                noise_m, shape_m = outline_residual_parts(planes[i], (x, y), radius_m)
            to_px = f.radius_px / max(radius_m, 1e-9)
            f.sigma_px = centre_sigma_px(noise_m * to_px, len(f.ideal), f.fraction, f.cut, shape_px=shape_m * to_px)
            if sol.inliers[i]:
                errors.append(rms / (0.5 * f.led.diameter_m))
                named.append(f"{f.led.id}'s outline is {100 * errors[-1]:.0f} % of its radius from a circle "
                             f"on its plane")
            moved.append((f, (x, y, f.led.position_m[2])))
        if moved:                              # the centres found on the planes, back in the image
            centres = reprojection(sol.pose, np.array([where for _, where in moved]), camera.matrix)
            for (f, _), centre in zip(moved, centres):
                f.centre = centre
        spread = float(np.std(ratios) / np.mean(ratios)) if len(ratios) >= 2 else 0.0
        cost = (float(np.mean(errors)) if errors else float("inf")) + spread
        detail = named[int(np.argmax(errors))] if errors else "no outline to check"
        if errors and spread > max(errors):
            sizes = ", ".join(f"{fixes[i].led.id} {100 * free[i][1] / (0.5 * fixes[i].led.diameter_m):.0f} %"
                              for i in free if free[i] is not None and sol.inliers[i])
            detail = f"the luminaires' sizes disagree by {100 * spread:.0f} % (radius against the room file: {sizes})"
        return cost, detail


def _back_projected(fixes, matrix: np.ndarray, pose: Pose) -> list[np.ndarray]:
    """Each fix's outline back-projected onto its luminaire's plane (ctr.back_project), all in
    one call."""
    sizes = [len(f.ideal) for f in fixes]
    points = np.concatenate([f.ideal for f in fixes]) if fixes else np.empty((0, 2))
    heights = np.repeat([float(f.led.position_m[2]) for f in fixes], sizes)
    return np.split(ctr.back_project(points, matrix, pose, heights), np.cumsum(sizes)[:-1])


def _describe_frame(result: LocateResult, camera: CameraModel, scale: float) -> None:
    """The frame's row time, border and the notes they call for, on its result."""
    result.row_time_us = camera.row_time_us * scale
    if abs(scale - 1) > ROW_TIME_WARN:
        result.notes.append(f"the stripes show {result.row_time_us:.3f} µs rows, the camera file "
                            f"{camera.source} says {camera.row_time_us:.3f} µs ({(scale - 1) * 100:+.1f} %)")
    _describe_border(result, camera)


def _describe_border(result: LocateResult, camera: CameraModel) -> None:
    """The centred border the frame has against the camera file, if any, and its note."""
    result.border_px = camera.border_px if camera.bordered else None
    if camera.bordered:
        result.notes.append(camera.describe_border())


def _outline_cost(fixes, pose, camera) -> float:
    """How far the outlines, back-projected under `pose`, are from circles of one common scale
    of the room's diameters: relative circle-fit error plus spread of the relative radii."""
    errors, ratios = [], []
    for f in fixes:
        fit = ctr.refine_on_plane(f.ideal, camera.matrix, pose, f.led.position_m[2])
        if fit is None:
            return float("inf")
        _, radius, rms = fit
        nominal = 0.5 * f.led.diameter_m
        errors.append(rms / nominal)
        if not f.cut:
            ratios.append(radius / nominal)
    spread = float(np.std(ratios) / np.mean(ratios)) if len(ratios) >= 2 else 0.0
    return float(np.mean(errors)) + spread


@dataclass
class _Fix:
    led: object
    index: int
    score: float
    frequency_hz: float
    measurement: object
    ideal: np.ndarray          # outline in ideal pixels
    centre: np.ndarray         # ideal pixels
    radius_px: float
    fraction: float
    cut: bool                  # part of the disc is outside the frame
    sigma_px: float = float("inf")   # standard deviation of each centre coordinate (ideal pixels)
    bbox: tuple = ()           # the box the result reports (the region's, or the detector's)

    def to_led_fix(self, centre_px) -> LedFix:
        """The LedFix of this fix, its centre already in image pixels (see _led_fixes)."""
        return LedFix(self.led.id, (float(centre_px[0]), float(centre_px[1])), self.frequency_hz, self.score,
                      self.bbox, self.fraction, sigma_px=self.sigma_px)


def _led_fixes(fixes, camera: CameraModel) -> list[LedFix]:
    """Every fix's LedFix, their centres distorted in one call."""
    if not fixes:
        return []
    centres = ctr.distort_px(np.array([f.centre for f in fixes]), camera.matrix, camera.distortion)
    return [f.to_led_fix(c) for f, c in zip(fixes, centres)]


def _in_file_frame(pose: Pose, room: Room) -> Pose:
    """A pose solved in the room's right-handed frame, in the file's own coordinates: for a room
    surveyed from below, position x negated, and the rotation of the mirrored camera (M R M),
    which is a rotation again (the image seen in a mirror)."""
    if not room.surveyed_from_below:
        return pose
    return Pose(MIRROR_X @ pose.rotation @ MIRROR_X, MIRROR_X @ pose.position)


def _covariance_in_file_frame(cov: np.ndarray | None, room: Room) -> np.ndarray | None:
    """The covariance of a pose solved in the right-handed frame, in the file's coordinates: x
    negated, and a turn about x stays one while turns about y and z change sign (M w, det M = -1)."""
    if cov is None or not room.surveyed_from_below:
        return cov
    flip = np.diag([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0])
    return flip @ cov @ flip


def apply_filter(stream_filter: ConstantVelocityFilter, result: LocateResult, timestamp_s: float | None) -> None:
    """Fold a fix into the stream filter: its position becomes the filtered one, or the fix is
    refused when it jumps from the track. Also used by batches and the track loop, which filter
    in frame order themselves."""
    if not result.ok:
        return
    t = timestamp_s if timestamp_s is not None else (stream_filter.time_s or 0.0) + 1.0
    filtered, accepted = stream_filter.update(result.position_m, t, result.covariance)
    if accepted:
        result.position_m = tuple(float(v) for v in filtered)
    else:
        result.ok, result.reason = False, "fix rejected by the stream filter (jump from the track)"


def _failed(reason: str, started: float) -> LocateResult:
    return LocateResult(False, reason, elapsed_ms=(time.perf_counter() - started) * 1e3)
