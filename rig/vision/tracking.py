"""The tracking fast path: a stream's frame located from the pose its predecessors predict.

    stream = StreamLocator(Locator(room, camera))
    result = stream.locate_bayer(bayer, "BGGR", 64, timestamp_s=t)   # result.tracked: which path

A live stream (`vlp-rig track`) knows where the camera was a frame ago and how it moved. The
pose at the next frame is predicted (constant velocity and turn rate from the last two fixes)
and the frame is located with what that prediction spares, in place of the full pipeline:
- regions: every room luminaire's disc projected under the predicted pose, with a margin, in
  place of detecting luminaires over the whole frame;
- IDs: each region's blink frequency read by the decoder's own Hann reading (its sinusoid fit
  where that does not settle it) with the stream's row time (the factor the last full locate
  fitted, in place of fitting it again, within that fit's sigma as the full pipeline's tolerance
  has it), and required to name the luminaire predicted there;
  ID_READS luminaires a frame in turn (every one within a few frames, each new one at once, all
  of them when the motion is not known): the pose cannot leave the last fix by more than
  max_jump_m, so a wrong name can only come from a prediction shifted as a whole, which any one
  read catches;
- pose: the outlines re-fitted on their luminaires' planes under the predicted pose (the full
  pipeline fits them first under a pose solved from the plain circle centres, twice where a disc
  is cut by the border), then Levenberg-Marquardt from the prediction on all luminaires in place
  of the search over subsets and solvers; every luminaire must fit within the full pipeline's
  consistency limit, and the outline check and the covariance are the full pipeline's.
Whatever the fast path cannot vouch for goes to the full pipeline, so a wrong ID or a lost track
never becomes a pose: a region decoded as another luminaire than predicted, a luminaire
predicted inside the frame and not found or not named there, a disc that reaches the edge of its
predicted region, fewer than 4 luminaires, one off the pose, a failed outline check, a pose
farther than `max_jump_m` from the prediction. Every `refresh_every` frames the full pipeline
runs anyway: it refreshes the background level and the row time, and it sees what a prediction
cannot (a light that is not in the room file, a luminaire the prediction left out).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from rig.errors import RigError
from rig.model.pose import Pose
from rig.vision import centre as ctr
from rig.vision.decode import hann_frequency
from rig.vision.detect import Region
from rig.vision.frames import FrameView
from rig.vision.kalman import apply_filter
from rig.vision.locator import Locator
from rig.vision.pose_stage import in_file_frame
from rig.vision.results import IdentifiedRegion, LocateResult, StageLaps, describe_frame

DISC_SAMPLES = 16            # points on each luminaire's rim projected to find its region
MUST_FIND = 0.95             # a luminaire predicted this much inside the frame must be found there
MIN_PREDICTED = 0.25         # less than this inside the frame: not looked for (a third is the least a fix uses)
MAX_TURN_RAD = np.radians(5.0)   # a faster turn between two frames is not extrapolated (a jump)
MAX_SPEED_M_S = 3.0              # nor a faster move
ID_READS = 2                 # luminaires whose IDs the fast path reads in a frame, in turn (all when
                             # the motion is not known or a luminaire is new to the stream)
_ANGLES = np.linspace(0.0, 2 * np.pi, DISC_SAMPLES, endpoint=False)
_RIM = np.stack([np.cos(_ANGLES), np.sin(_ANGLES), np.zeros_like(_ANGLES)], 1)   # a unit circle, flat


@dataclass(frozen=True)
class Prior:
    """What the stream knows before it looks at a frame."""
    pose: Pose                 # the predicted pose, in the room's right-handed frame
    scale: float               # the stream's row time over the camera file's
    background: float          # the frames' background level (black removed)
    moving: bool = True        # extrapolated from two fixes; False: the last fix held (one fix, or a jump)
    known: dict = field(default_factory=dict)   # LED index -> (frequency Hz, score) last read in the stream
    turn: int = 0              # which of the predicted luminaires have their IDs read this frame
    scale_sigma: float = 0.0   # its relative sigma, as the full locate that fitted it found


@dataclass(frozen=True)
class _Predicted:
    index: int                 # into the room's LEDs
    region: Region
    inside: float              # share of the predicted disc inside the frame


class StreamLocator:
    """A Locator for a stream of frames: the fast path where the previous fixes predict the
    frame, the full pipeline where they do not (see the module). `counts` says how many frames
    took which path, `fallbacks` why the fast path handed frames on.

    max_jump_m: the farthest a fast-path pose may be from its prediction; max_gap_s: the oldest
    fix a prediction may rest on; margin_fraction, margin_px: a predicted region's margin around
    the projected disc (its size times the fraction, plus the pixels), doubled when the last
    motion is not known (one fix, or a jump)."""

    def __init__(self, locator: Locator, *, refresh_every: int = 30, max_jump_m: float = 0.05,
                 max_gap_s: float = 0.5, margin_fraction: float = 0.04, margin_px: float = 4.0):
        self.locator = locator
        self.refresh_every = refresh_every
        self.max_jump_m = max_jump_m
        self.max_gap_s = max_gap_s
        self.margin_fraction = margin_fraction
        self.margin_px = margin_px
        self.counts = Counter({"fast": 0, "full": 0})
        self.fallbacks: Counter = Counter()
        self._history: list[tuple[float, Pose]] = []     # the last two fixes (time, right-handed pose)
        self._scale = 1.0
        self._scale_sigma = 0.0
        self._background: float | None = None
        self._since_full = 0
        self._frames = 0
        self._index = {led.id: i for i, led in enumerate(locator.room.leds)}
        self._known: dict[int, tuple[float, float]] = {}   # the last fix's luminaires: (Hz, score)

    def reset(self) -> None:
        """Forget the track: the next frame goes through the full pipeline."""
        self._history.clear()
        self._background = None
        self._known = {}

    def locate_bayer(self, bayer: np.ndarray, pattern: str = "BGGR", black_level: float = 64,
                     timestamp_s: float | None = None) -> LocateResult:
        started = time.perf_counter()
        self._frames += 1
        t = float(timestamp_s) if timestamp_s is not None else float(self._frames)
        try:
            view = FrameView(np.asarray(bayer), pattern=pattern, black_level=black_level)
        except RigError:
            return self.locator.locate_bayer(bayer, pattern, black_level, timestamp_s)
        prior = self._prior(t)
        if prior is not None and self._since_full < self.refresh_every and self.locator.classifier is None:
            result = locate_predicted(self.locator, view, prior, margin_fraction=self.margin_fraction,
                                      margin_px=self.margin_px, max_jump_m=self.max_jump_m)
            if isinstance(result, LocateResult):
                self.counts["fast"] += 1
                self._since_full += 1
                self._remember(t, result)
                if self.locator.filter is not None:
                    apply_filter(self.locator.filter, result, timestamp_s)
                result.elapsed_ms = (time.perf_counter() - started) * 1e3
                return result
            self.fallbacks[result] += 1
        result = self.locator.locate_view(view, timestamp_s)
        self.counts["full"] += 1
        self._since_full = 0
        if result.row_time_us is not None and result.ok:
            camera = self.locator.for_size(view.width, view.height)[0]
            self._scale = result.row_time_us / camera.decoding_row_time_us()
            self._scale_sigma = result.row_time_sigma
        if result.background_level is not None:
            self._background = result.background_level
        self._remember(t, result)
        result.elapsed_ms = (time.perf_counter() - started) * 1e3
        return result

    def _remember(self, t: float, result: LocateResult) -> None:
        if not result.ok:
            return
        self._known = {self._index[led.id]: (led.frequency_hz, led.score) for led in result.leds}
        pose = in_file_frame(Pose(np.asarray(result.rotation), np.asarray(result.position_m)), self.locator.room)
        self._history = (self._history + [(t, pose)])[-2:]

    def _prior(self, t: float) -> Prior | None:
        """The pose predicted at time t from the last two fixes; None when there is no recent one."""
        if not self._history or self._background is None:
            return None
        t1, last = self._history[-1]
        if not 0 <= t - t1 <= self.max_gap_s:
            return None
        held = Prior(last, self._scale, self._background, moving=False, known=self._known, turn=self._frames,
                     scale_sigma=self._scale_sigma)
        if len(self._history) < 2:
            return held
        t0, before = self._history[0]
        if t1 <= t0:
            return held
        ahead = (t - t1) / (t1 - t0)
        velocity = (last.position - before.position) / (t1 - t0)
        # the turn from the fix before to the last, in room axes (camera-to-room C1 = D C0)
        turn, _ = cv2.Rodrigues(last.rotation.T @ before.rotation)
        if np.linalg.norm(velocity) > MAX_SPEED_M_S or np.linalg.norm(turn) > MAX_TURN_RAD:
            return held                        # a jump: no rate to go on
        ahead_turn, _ = cv2.Rodrigues(turn * ahead)
        pose = Pose((ahead_turn @ last.rotation.T).T, last.position + velocity * (t - t1))
        return replace(held, pose=pose, moving=True)


def locate_predicted(locator: Locator, view: FrameView, prior: Prior, *, margin_fraction: float = 0.04,
                     margin_px: float = 4.0, max_jump_m: float = 0.05) -> LocateResult | str:
    """The frame located from `prior` (see the module): a LocateResult, or why the full pipeline
    must locate it instead."""
    lap = StageLaps()

    try:
        camera, settings = locator.for_size(view.width, view.height)
    except RigError as exc:
        return str(exc)
    if not camera.row_time_us:
        return "no row time"
    widen = 1.0 if prior.moving else 2.0        # a pose held still is off by a frame's motion
    predicted = predict_regions(locator, camera, prior.pose, view.width, view.height, settings.coarse_factor,
                                widen * margin_fraction, widen * margin_px)
    lap("detect")
    row_time_s = camera.row_time_us * 1e-6
    candidates, rejected = [], []
    read = _ids_to_read(predicted, prior)
    for p in predicted:
        led = locator.geometry.leds[p.index]
        m = ctr.measure_region(view, p.region, settings, prior.background, row_time_s,
                               with_profile=p.index in read)
        if m is not None:
            bordered = _with_border(p.region, m, view, settings.coarse_factor)
            if bordered is None:
                return f"{led.id} reaches the edge of its predicted region"
            m.region = bordered
        if m is None:
            if p.inside >= MUST_FIND:
                return f"{led.id} predicted in the frame, not found there"
            rejected.append(f"{led.id}: predicted at the border, no disc there")
            continue
        if p.index not in read:
            candidates.append(_as_last_read(m, p.index, prior, len(locator.room.leds)))
            continue
        decoded = _decode_expecting(locator.decoder, m.profile, prior.scale, prior.scale_sigma, p.index)
        if decoded.best >= 0 and decoded.best != p.index:
            return f"{led.id} predicted, {locator.room.leds[decoded.best].id} decoded"
        if decoded.best < 0:
            if p.inside >= MUST_FIND:
                return f"{led.id} predicted in the frame, not identified there ({decoded.reason})"
            rejected.append(f"{led.id}: {decoded.reason}")
            continue
        freq = decoded.estimate.frequency_hz if decoded.estimate else float("nan")
        candidates.append(IdentifiedRegion(m, p.index, decoded.score, freq))
    lap("decode")
    fixes = locator.outline(view, candidates, camera, rejected)
    for f in fixes:
        if f.index not in read:                # its stripes were not read in this frame
            f.frequency_hz = prior.known[f.index][0]
    lap("centre")
    result = locator.pose_stage.solve_from_prior(fixes, camera, prior.pose, max_jump_m)
    if isinstance(result, str):
        return result
    lap("pose")
    result.timings = lap.timings
    result.rejected = rejected
    result.tracked = True
    result.background_level = prior.background
    describe_frame(result, camera, prior.scale, prior.scale_sigma)
    return result


def _ids_to_read(predicted: list, prior: Prior) -> set[int]:
    """The luminaires whose blink the fast path reads in this frame: ID_READS of them in turn
    (every luminaire within a few frames), and every one the stream has not read yet. All of
    them when the motion is not known. The pose is tied to the last fix within max_jump_m, so a
    luminaire named wrongly can only come from a prediction shifted as a whole (a ceiling's
    lattice), which any one read catches."""
    indices = [p.index for p in predicted]
    if not prior.moving or len(indices) <= ID_READS:
        return set(indices)
    start = (prior.turn * ID_READS) % len(indices)
    chosen = {indices[(start + k) % len(indices)] for k in range(ID_READS)}
    return chosen | {i for i in indices if i not in prior.known}


def _as_last_read(m, index: int, prior: Prior, leds: int) -> IdentifiedRegion:
    """A candidate for a luminaire whose ID is not read in this frame: the one predicted there,
    with the score and frequency it was last read at."""
    frequency_hz, score = prior.known[index][0], prior.known[index][1]
    return IdentifiedRegion(m, index, float(score), float(frequency_hz))


def _decode_expecting(decoder, profile, scale: float, scale_sigma: float, expected: int):
    """The region's ID as the frequency decoder reads it, the cheap way first: the plain Hann
    spectrum's peak (hann_frequency, the decoder's own second reading), which settles it when it
    names the LED predicted there. Otherwise the sinusoid fit on the spectrum's highest peak
    decides, as the full pipeline's would: a luminaire whose strongest stripes are not the
    predicted LED's is refused by the caller, whatever its weaker peaks say. The tolerance is the
    full pipeline's: the row time `scale` within its `scale_sigma`."""
    quick = hann_frequency(profile, *decoder.band)
    if quick is not None:
        decoded = decoder.decode(profile, scale, quick, scale_sigma)
        if decoded.best == expected:
            return decoded
    return decoder.decode(profile, scale, decoder.estimate(profile, candidates=1), scale_sigma)


def predict_regions(locator: Locator, camera, pose: Pose, width: int, height: int, factor: int,
                    margin_fraction: float, margin_px: float) -> list[_Predicted]:
    """Every room luminaire whose disc, projected under `pose`, is enough inside the frame: its
    region (the projected disc's box with a margin for the prediction's error)."""
    leds = locator.geometry.leds
    rim = _RIM
    centres = np.array([led.position for led in leds], np.float64)
    radii = np.array([0.5 * led.diameter_m for led in leds])
    points = (centres[:, None, :] + radii[:, None, None] * rim[None]).reshape(-1, 3)
    cam = pose.to_camera(points)
    if np.any(cam[:, 2] <= 1e-6):
        in_front = (cam[:, 2] > 1e-6).reshape(len(leds), DISC_SAMPLES).all(axis=1)
    else:
        in_front = np.ones(len(leds), bool)
    cam[:, 2] = np.maximum(cam[:, 2], 1e-6)
    pixels = cv2.projectPoints(cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.matrix,
                               camera.distortion)[0].reshape(len(leds), DISC_SAMPLES, 2)
    # every luminaire's projected box at once, then a region for each one enough inside
    lo, hi = pixels.min(axis=1), pixels.max(axis=1)
    size = hi - lo
    frame = np.array([width, height], np.float64)
    clipped = np.minimum(np.maximum(hi, 0), frame) - np.minimum(np.maximum(lo, 0), frame)
    inside = np.prod(np.maximum(clipped, 0), axis=1) / np.maximum(np.prod(size, axis=1), 1e-9)
    margin = margin_fraction * size.max(axis=1) + margin_px
    start = np.maximum(np.floor(lo - margin[:, None]), 0).astype(int)
    start -= start % 4                         # the Bayer phase and block alignment, as detect's
    end = np.minimum(np.ceil(hi + margin[:, None]), frame).astype(int)
    keep = in_front & (inside >= MIN_PREDICTED) & np.all(end - start >= 8, axis=1)
    out = []
    f = factor
    for i in np.flatnonzero(keep):
        (x0, y0), (x1, y1) = start[i].tolist(), end[i].tolist()
        region = Region((x0, y0, x1, y1), (x0 // f, y0 // f, -(-x1 // f), -(-y1 // f)),
                        np.ones((-(-(y1 - y0) // f), -(-(x1 - x0) // f)), bool), f, False, float(inside[i]), 0.0)
        out.append(_Predicted(int(i), region, float(inside[i])))
    return out


def _with_border(region: Region, m, view: FrameView, factor: int) -> Region | None:
    """The region with `touches_border` as the detector would set it (the disc within a coarse
    pixel of the frame's edge); None when the disc reaches a side of its region that is not the
    frame's edge: the prediction cut it, and its outline would be read wrong. Rows are read from
    the lit pixels, not the support: closing the stripes vertically fills a support out to the
    crop's top and bottom whenever a stripe is near them."""
    rows = np.flatnonzero(m.crop.max(axis=1) > m.lit_threshold)
    if rows.size == 0 or m.chord_left is None or m.chord_left.size == 0:
        return None
    first_col, last_col = int(m.chord_left.min()), int(m.chord_right.max())
    s = m.scale
    h, w = m.support.shape
    x0, y0, _, _ = region.bbox
    cut_by_region = ((first_col == 0 and x0 > 0) or (rows[0] == 0 and y0 > 0)
                     or (last_col == w - 1 and x0 + w * s < view.width)
                     or (rows[-1] == h - 1 and y0 + h * s < view.height))
    if cut_by_region:
        return None
    top, bottom = y0 + rows[0] * s, y0 + (rows[-1] + 1) * s
    left, right = x0 + first_col * s, x0 + (last_col + 1) * s
    touches = left < factor or top < factor or right > view.width - factor or bottom > view.height - factor
    return replace(region, touches_border=bool(touches))
