"""The positioning pipeline end to end: frame -> luminaires -> IDs -> centres -> pose.

    loc = Locator(room, camera)
    res = loc.locate_bayer(bayer, pattern="BGGR", black_level=64)   # raw mosaic, the fast path
    res = loc.locate_image(rgb_or_grey)                             # 8/16-bit grey or RGB
    res = loc.locate_file("VLP_6_1.tiff")                           # DNG, TIFF, PNG, JPEG

Stages, each timed in `res.timings` (ms): detect (coarse image, threshold, stripe grouping),
decode (row profile, frequency, ID: `Locator.identify`), centre (outline, circle fit:
rig.vision.centre_stage), pose (robust PnP, then the outlines are re-fitted on each luminaire's
plane with that pose and the pose solved again: rig.vision.pose_stage). The Locator wires them;
each is public, for the tools that run part of the pipeline (the stream's fast path, the
detector's boxes, the labeller). A frame of another size than the camera file is scaled when the
aspect ratio agrees, used with the principal point shifted when it differs by a centred border of
a few pixels (said once in the log and in every result's `border_px`), else refused. The row time
is the frame's own: fitted as one common frequency scale over all its luminaires with their IDs
(`row_time_us` in the result; a note when it is more than 1 % from the camera file's). Any failure
is a LocateResult with ok False and a reason; only programming errors raise. A stream's frames
take a fast path where the last fixes predict them (rig.vision.tracking's StreamLocator, what
`vlp-rig track` uses).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from rig.errors import RigError
from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.vision import centre as ctr
from rig.vision.assign import ASSIGN_TIE_NATS, assign_ids
from rig.vision.boxes import frame_background, measure_box
from rig.vision.centre_stage import OutlinedLed, outline_leds
from rig.vision.decode import Decoded, FrequencyDecoder, IdClassifier, vote
from rig.vision.detect import DetectorSettings, Region, detect_regions
from rig.vision.frames import FrameView, image_to_view, load_file
from rig.vision.kalman import ConstantVelocityFilter, apply_filter
from rig.vision.orientation import TurnCandidates, candidate_turns, result_to_stored, sensor_view, stripe_axis
from rig.vision.pose_stage import MAX_OUTLINE_COST, PoseStage
from rig.vision.results import (IdentifiedRegion, LedFix, LocateResult, MeasuredRegion, StageLaps, describe_border,
                                describe_frame, failed)

__all__ = ["IdentifiedRegion", "LedFix", "LocateResult", "Locator", "MAX_OUTLINE_COST", "apply_filter"]

log = logging.getLogger("rig.vision")


TURN_AGREE_M = 0.02      # two turns of a frame whose fixes are this close give one position
TURN_PREFERRED = 1.5     # a turn whose centres reproject this many times better is the frame's


def choose_turn(results: list[LocateResult], turns: TurnCandidates) -> LocateResult:
    """One frame's result among those of its candidate turns (the likeliest first). A half turn
    moves only the principal point and the lens's distortion, so the pose that fits better wins;
    where both fit alike at one position, that position is the fix and the note says the heading
    may be turned by 180°; at two positions, the answer is "ambiguous" with both."""
    if len(results) == 1:
        return results[0]
    ok = [r for r in results if r.ok]
    if not ok:
        first = results[0]
        first.reason = (f"turned {first.turned_deg}° ({turns.why}): {first.reason}; turned "
                        f"{results[1].turned_deg}°: {results[1].reason}")
        return first
    if len(ok) == 1:
        return ok[0]
    best, other = sorted(ok[:2], key=_rms)
    if _rms(best) * TURN_PREFERRED <= _rms(other):
        return best
    apart = float(np.linalg.norm(_position(best) - _position(other)))
    if apart <= TURN_AGREE_M:
        first = ok[0]
        first.notes.append(f"the frame fits turned {ok[0].turned_deg}° and {ok[1].turned_deg}° alike "
                           f"(reprojection {_rms(ok[0]):.2f} and {_rms(ok[1]):.2f} px, "
                           f"fixes {100 * apart:.1f} cm apart): the heading may be off by 180°")
        return first
    where = " and ".join(f"turned {r.turned_deg}°: (" + ", ".join(f"{v:.3f}" for v in _position(r)) + ") m"
                         for r in ok[:2])
    return LocateResult(False, f"ambiguous: the frame ({turns.why}) fits two turns alike, {where}",
                        leds=ok[0].leds, rejected=ok[0].rejected, turned_deg=ok[0].turned_deg,
                        exif_orientation=ok[0].exif_orientation)


def _rms(result: LocateResult) -> float:
    return float("inf") if result.reprojection_rms_px is None else result.reprojection_rms_px


def _position(result: LocateResult) -> np.ndarray:
    return np.asarray(result.position_m if result.position_m is not None else (np.nan,) * 3, np.float64)


class Locator:
    """Locates the camera in `room` from single frames (or a stream, with `kalman=True`).

    classifier: an IdClassifier (e.g. a learned ONNX model) that votes with the physics decoder,
    or replaces it when its `replaces_physics` is true. max_tilt_deg: how far from straight up
    the camera may look (used to choose among P3P's solutions and reject absurd poses).
    max_outline_cost: how far the outlines, back-projected under the pose onto each luminaire's
    plane, may be from circles of the room's diameters (relative): the last check on a pose.
    Set from measured costs (see rig.vision.pose_stage.MAX_OUTLINE_COST). max_position_sigma_m:
    refuse a fix whose position uncertainty (rig.vision.uncertainty) is larger; None: no limit.
    survey_sigma_m, intrinsics_sigma_px (fx, fy, cx, cy): how well the room and camera files are
    known, added to the covariance. consistency_rad: how far (as an angle) a luminaire may
    reproject from its centre and still agree with the others (pose_stage.residual_limit_px).
    """

    def __init__(self, room: Room, camera: CameraModel, *, classifier: IdClassifier | None = None,
                 kalman: bool = False, max_tilt_deg: float = 60.0, min_visible_fraction: float = 1 / 3,
                 max_outline_cost: float | None = None, consistency_rad: float = 5e-3,
                 max_position_sigma_m: float | None = None, survey_sigma_m: float = 0.0,
                 intrinsics_sigma_px=(0.0, 0.0, 0.0, 0.0)):
        self.room = room
        self.geometry = room.right_handed()      # where the LEDs are, in a right-handed frame
        self.camera = camera
        self.classifier = classifier
        self.decoder = FrequencyDecoder(room)
        self.min_visible_fraction = min_visible_fraction
        self.pose_stage = PoseStage(room, camera.width, max_tilt_deg=max_tilt_deg,
                                    max_outline_cost=MAX_OUTLINE_COST if max_outline_cost is None else max_outline_cost,
                                    consistency_rad=consistency_rad, max_position_sigma_m=max_position_sigma_m,
                                    survey_sigma_m=survey_sigma_m, intrinsics_sigma_px=tuple(intrinsics_sigma_px))
        self.filter = ConstantVelocityFilter() if kalman else None
        self._scaled: dict[tuple[int, int], tuple[CameraModel, DetectorSettings]] = {}

    # --- entry points ------------------------------------------------------------------------

    def locate_bayer(self, bayer: np.ndarray, pattern: str = "BGGR", black_level: float = 64,
                     timestamp_s: float | None = None) -> LocateResult:
        started = time.perf_counter()
        try:
            view = FrameView(np.asarray(bayer), pattern=pattern, black_level=black_level)
        except RigError as exc:
            return failed(str(exc), started)
        return self._locate(view, started, timestamp_s)

    def locate_image(self, image: np.ndarray, timestamp_s: float | None = None) -> LocateResult:
        started = time.perf_counter()
        try:
            view = image_to_view(image)
        except RigError as exc:
            return failed(str(exc), started)
        return self._locate(view, started, timestamp_s)

    def locate_view(self, view: FrameView, timestamp_s: float | None = None) -> LocateResult:
        """A frame already loaded (the dataset tools read each frame once for every stage)."""
        return self._locate(view, time.perf_counter(), timestamp_s)

    def locate_file(self, path: str | Path, timestamp_s: float | None = None) -> LocateResult:
        started = time.perf_counter()
        try:
            view = load_file(path)
        except RigError as exc:
            return failed(str(exc), started)
        except MemoryError:                    # one image too big for this machine: the batch goes on
            return failed(f"{Path(path).name}: out of memory reading it", started)
        loaded = time.perf_counter()
        try:
            result = self._locate(view, loaded, timestamp_s)
        except MemoryError:
            return failed(f"{Path(path).name}: out of memory locating it", started)
        result.timings = {"load": (loaded - started) * 1e3, **result.timings}
        result.elapsed_ms = (time.perf_counter() - started) * 1e3
        return result

    def solve_identified(self, view: FrameView, identified: list[IdentifiedRegion]) -> LocateResult:
        """The centre and pose stages on regions named elsewhere (a detector's boxes): outlines and
        circle fits, PnP whose candidates the outlines tell apart, the outlines re-fitted on their
        planes, the outline pose for two luminaires or a line, and the covariance. Timed as
        "centre" and "pose"; no row time (nothing was decoded) and no stream filter."""
        lap = StageLaps()

        try:
            camera, _ = self.for_size(view.width, view.height)
        except RigError as exc:
            return failed(str(exc), lap.started)
        result = self._centres_and_pose(view, identified, camera, [], lap)
        result.timings = lap.timings
        describe_border(result, camera)
        return result

    def measure_box(self, view: FrameView, bbox, background: float | None = None) -> ctr.RegionMeasurement | None:
        """The luminaire inside a detector's box (x0, y0, x1, y1 pixels of this frame), measured
        as a ROI region (rig.vision.boxes); None when no disc is inside. `background`: the frame's
        dark level, when the caller measures several boxes of one frame (boxes.frame_background)."""
        camera, settings = self.for_size(view.width, view.height)
        if background is None:
            background = frame_background(view)
        return measure_box(view, bbox, settings, background, (camera.row_time_us or 0.0) * 1e-6)

    # --- the stages --------------------------------------------------------------------------

    def for_size(self, width: int, height: int) -> tuple[CameraModel, DetectorSettings]:
        """The camera file scaled to a frame of this size (or with its centred border), and the
        detector's settings for it; raises RigError for a size the camera file cannot take."""
        key = (width, height)
        if key not in self._scaled:
            camera = self.camera.scaled_to(width, height)
            if camera.bordered:
                log.warning("%s", camera.describe_border())
            self._scaled[key] = (camera, DetectorSettings.for_room(self.room, camera, self.min_visible_fraction))
        return self._scaled[key]

    def identify(self, view: FrameView, regions: list[Region], settings: DetectorSettings, background: float,
                 camera: CameraModel) -> tuple[list[IdentifiedRegion], list[str], float, float]:
        """The decode stage: each region measured and named (`measure`, `decode`, then the
        classifier's vote). Returns the named regions, why the others were rejected, the
        frame's row time over the camera file's and that ratio's relative sigma."""
        measured, rejected = self.measure(view, regions, settings, background, camera)
        readings, scale, sigma = self.decode(measured)
        found: list[tuple[IdentifiedRegion, np.ndarray, str]] = []
        for region, decoded in zip(measured, readings):
            m = region.measurement
            scores = decoded.scores
            if self.classifier is not None:
                # the crop is at 1/m.scale of the sensor's rows: its rows take m.scale row times
                learned = np.asarray(self.classifier.scores(
                    m.crop, region.profile, crop_row_time_s=region.profile.row_time_s * m.scale), np.float64)
                scores = learned if getattr(self.classifier, "replaces_physics", False) else vote(decoded, learned)
                best = int(np.argmax(scores))
                ok = scores[best] >= self.decoder.min_score
            else:
                best, ok = decoded.best, decoded.best >= 0
            if not ok:
                rejected.append(f"{region.where}: {self._unidentified_reason(decoded, scores)}")
                continue
            freq = decoded.estimate.frequency_hz if decoded.estimate else float("nan")
            found.append((IdentifiedRegion(m, best, float(scores[best]), freq), scores, region.where))
        return self.assign(found, rejected), rejected, scale, sigma

    def measure(self, view: FrameView, regions: list[Region], settings: DetectorSettings, background: float,
                camera: CameraModel) -> tuple[list[MeasuredRegion], list[str]]:
        """Each region's support and row profile (centre.measure_region) and its blink frequency
        read; the regions with no disc inside are rejected with a reason."""
        row_time_s = camera.decoding_row_time_us() * 1e-6
        measured, rejected = [], []
        for region in regions:
            where = f"region at {region.center_px[0]:.0f},{region.center_px[1]:.0f}"
            m = ctr.measure_region(view, region, settings, background, row_time_s)
            if m is None or m.profile is None:
                rejected.append(f"{where}: no disc inside")
                continue
            measured.append(MeasuredRegion(where, m, self.decoder.estimate(m.profile)))
        return measured, rejected

    def decode(self, measured: list[MeasuredRegion]) -> tuple[list[Decoded], float, float]:
        """Every measured region's ID as the frequency decoder reads it, with one row time for the
        whole frame, fitted with the IDs over all its luminaires; that row time over the camera
        file's, and its relative sigma (scale_sigma)."""
        estimates = [region.estimate for region in measured]
        scale = self.decoder.common_scale(estimates)
        sigma = self.decoder.scale_sigma(estimates, scale)
        return [self.decoder.decode(region.profile, scale, region.estimate, sigma) for region in measured], scale, sigma

    def outline(self, view: FrameView, identified: list[IdentifiedRegion], camera: CameraModel,
                rejected: list[str]) -> list[OutlinedLed]:
        """The centre stage (rig.vision.centre_stage) with this Locator's room and visible share."""
        return outline_leds(view, identified, camera, self.geometry, self.min_visible_fraction, rejected)

    # --- wiring ------------------------------------------------------------------------------

    def turns(self, view: FrameView) -> TurnCandidates:
        """How the stored frame may be turned against the camera file's grid (rig.vision.orientation):
        from its size, the direction of its stripes where the size leaves it open, and its EXIF
        tag. A raw mosaic is the sensor's own grid."""
        if view.is_mosaic:
            return TurnCandidates((0,), "a raw mosaic")

        def fits(width, height):
            try:
                self.camera.scaled_to(width, height)
            except RigError:
                return False
            return True

        def stripes():
            factor = self.for_size(view.height, view.width)[1].coarse_factor if fits(view.height, view.width) \
                else self.for_size(view.width, view.height)[1].coarse_factor
            return stripe_axis(view, factor)

        return candidate_turns(view.width, view.height, fits, stripes, exif_orientation=view.exif_orientation)

    def _locate(self, view: FrameView, started: float, timestamp_s: float | None) -> LocateResult:
        turns = self.turns(view)
        if not turns.turns:
            try:
                self.for_size(view.width, view.height)      # the camera file's own reason, where it has one
            except RigError as exc:
                return failed(f"{exc}; turned a quarter either way it does not fit either", started)
            return failed(f"the frame cannot be the calibrated sensor's: {turns.why}", started)
        results = []
        for k in turns.turns:
            sensor = sensor_view(view, k)
            result = self._locate_grid(sensor, started)
            result_to_stored(result, k, (sensor.width, sensor.height))
            result.exif_orientation = view.exif_orientation
            results.append(result)
        result = choose_turn(results, turns)
        if self.filter is not None:
            apply_filter(self.filter, result, timestamp_s)
        result.elapsed_ms = (time.perf_counter() - started) * 1e3
        return result

    def _locate_grid(self, view: FrameView, started: float) -> LocateResult:
        """The pipeline on a frame in the camera file's grid."""
        lap = StageLaps()

        try:
            camera, settings = self.for_size(view.width, view.height)
        except RigError as exc:
            return failed(str(exc), started)
        if not camera.row_time_us:
            return failed(f"camera file {camera.source} has no row_time_us; LED IDs cannot be decoded", started)
        regions, background = detect_regions(view, settings)
        lap("detect")
        candidates, rejected, scale, sigma = self.identify(view, regions, settings, background, camera)
        lap("decode")
        result = self._centres_and_pose(view, candidates, camera, rejected, lap)
        result.timings = lap.timings
        result.background_level = background
        describe_frame(result, camera, scale, sigma)
        return result

    def _centres_and_pose(self, view, identified, camera, rejected, lap) -> LocateResult:
        """The stages after identification, shared by both sources of identified regions."""
        outlined = self.outline(view, identified, camera, rejected)
        lap("centre")
        result = self.pose_stage.solve(outlined, camera, rejected)
        lap("pose")
        result.rejected = rejected
        return result

    def assign(self, found: list[tuple[IdentifiedRegion, np.ndarray, str]],
               rejected: list[str]) -> list[IdentifiedRegion]:
        """One disc per ID over the whole frame (rig.vision.assign): the named regions that keep
        their ID, each region's scores beside it; a second disc at an ID's frequency is a reflection or a glint, in `rejected`
        with its figures, unless its likelihood ties the first's, when the pose decides."""
        kept, losers = assign_ids([scores for _, scores, _ in found], ASSIGN_TIE_NATS, self.decoder.min_score)
        for i, (holder, nats) in losers.items():
            item, _, where = found[i]
            led = self.room.leds[item.index].id
            rejected.append(f"{where}: a second disc at {led}'s frequency ({item.frequency_hz:.0f} Hz, score "
                            f"{item.score:.2f} against {found[holder][0].score:.2f}, {nats:.1f} nats less likely "
                            f"than the disc at {found[holder][0].frequency_hz:.0f} Hz): a reflection or a glint, "
                            f"unassigned")
        return [found[i][0] for i in kept]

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
