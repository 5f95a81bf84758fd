"""A check of the room survey: where the LEDs really are, from captures taken at known points.

Each capture (a "station") is a camera position on the floor grid, known to a few millimetres,
with the LEDs it saw (IDs and sub-pixel centres). A bundle adjustment moves the LED positions
and, in "free" mode, each station's rotation (and its position within its prior) until every
LED's ray passes through its centre in every image; in "fixed" mode the stations' full poses
are taken as given (simulated truth, or a separately surveyed rig).

With unknown rotations a small shift or turn of the whole ceiling looks, from every capture,
almost exactly like a small tilt of the rig (all LEDs hang in one plane), so in free mode the
captures fix the LEDs' positions relative to one another and the whole constellation is then
anchored to the room file's LEDs that agree with it (a robust rigid fit, a "free network"
datum): a single LED taped in the wrong place stands out, a ceiling that is uniformly offset
does not. Observations are compared
in undistorted normalised coordinates (scaled to pixels by the focal length), so the lens model
is applied once, exactly, by cv2.undistortPoints. A robust loss keeps a misidentified LED in one
image from dragging the fit. No I/O here.

Handedness: a room file declared `surveyed_from_below` (x as seen looking up) is adjusted in its
right-handed mirror and reported back in its own coordinates. When the captures fit poorly and
the mirror image of the room fits them far better, the result says so (`handedness`) and how to
fix the file.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from rig.errors import RigError
from rig.model.camera import CameraModel, undistort_points
from rig.model.room import MIRROR_KEY, MIRROR_X, Room

log = logging.getLogger("rig.calib")

PIXEL_SIGMA = 0.5      # px: weight of one centre, relative to the position priors
ROBUST_SCALE = 3.0     # in sigmas: beyond this a residual counts linearly (Huber)
_UNDISTORT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)   # OpenCV's default stops short
OUTLIER_PX = 3.0       # a sighting this far off after adjustment is reported (misidentified?)


class SurveyError(RigError):
    """Too few usable captures or sightings to check the survey."""


@dataclass
class Sighting:
    led_id: str
    center_px: tuple[float, float]     # image pixels, with the lens's distortion


@dataclass
class Station:
    """One capture: where the camera was, its rotation where known, and what it saw."""
    name: str
    position_m: np.ndarray                 # optical centre, room metres (the prior in free mode)
    rotation: np.ndarray | None            # 3x3 room -> camera, or None (unknown: servo, tilt)
    sightings: list[Sighting]
    image_size: tuple[int, int] | None = None   # (w, h) of the image the centres are in


@dataclass
class LedCheck:
    id: str
    room_m: np.ndarray                     # where the room file puts it
    estimate_m: np.ndarray | None          # where the captures put it; None when seen too little
    std_m: np.ndarray | None               # 1-sigma of the estimate, per axis
    stations: int                          # captures that saw it
    flagged: bool = False                  # the room file disagrees beyond the threshold

    @property
    def offset_m(self) -> np.ndarray | None:
        return None if self.estimate_m is None else self.estimate_m - self.room_m

    @property
    def distance_m(self) -> float | None:
        return None if self.estimate_m is None else float(np.linalg.norm(self.offset_m))

    def to_json(self) -> dict:
        doc = {"id": self.id, "room_m": _r(self.room_m), "stations": self.stations, "flagged": self.flagged}
        if self.estimate_m is not None:
            doc.update(estimate_m=_r(self.estimate_m), offset_cm=_r(self.offset_m * 100, 2),
                       distance_cm=round(self.distance_m * 100, 2), std_cm=_r(self.std_m * 100, 2))
        return doc


@dataclass
class SurveyResult:
    leds: list[LedCheck]
    rms_px: float                          # reprojection RMS of the sightings after adjustment
    stations_used: int
    mode: str
    rejected_sightings: int = 0            # beyond OUTLIER_PX after adjustment (misidentified?)
    station_errors: dict[str, float] = field(default_factory=dict)   # name -> position moved, m
    handedness: str = ""                   # set when the captures fit only the mirrored room
    sightings: int = 0                     # sightings of room LEDs in the captures used

    @property
    def fits_poorly(self) -> bool:
        """Many sightings left out, or a large error: a wrong room file rather than a wrong LED."""
        return self.rms_px > HANDEDNESS_RMS_PX or self.rejected_sightings > 0.2 * max(self.sightings, 1)

    @property
    def flagged(self) -> list[LedCheck]:
        return [led for led in self.leds if led.flagged]

    def corrected_room(self, room: Room, replace_all: bool = False) -> Room:
        """The room with flagged LEDs (or every LED estimated, with `replace_all`) moved."""
        moved = {led.id: led.estimate_m for led in self.leds
                 if led.estimate_m is not None and (led.flagged or replace_all)}
        return room.with_leds(replace(led, position_m=tuple(float(v) for v in moved[led.id]))
                              if led.id in moved else led for led in room.leds)


def _r(values, digits: int = 4) -> list[float]:
    return [round(float(v), digits) for v in values]


# --- geometry helpers -------------------------------------------------------------------------

def _rodrigues(vectors: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors -> (N, 3, 3) matrices."""
    theta = np.linalg.norm(vectors, axis=1)
    safe = np.where(theta > 1e-12, theta, 1.0)
    k = vectors / safe[:, None]
    kx, ky, kz = k[:, 0], k[:, 1], k[:, 2]
    zero = np.zeros_like(kx)
    cross = np.stack([np.stack([zero, -kz, ky], 1), np.stack([kz, zero, -kx], 1),
                      np.stack([-ky, kx, zero], 1)], 1)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    rot = np.eye(3) + s * cross + (1 - c) * (cross @ cross)
    rot[theta <= 1e-12] = np.eye(3)
    return rot


def rotation_from_bearings(bearings_cam: np.ndarray, directions_room: np.ndarray) -> np.ndarray:
    """The rotation R (room -> camera) best mapping room directions onto camera bearings
    (Kabsch / Wahba); needs two or more non-parallel pairs."""
    h = directions_room.T @ bearings_cam
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


# --- the adjustment ---------------------------------------------------------------------------

@dataclass
class _Problem:
    station_index: np.ndarray     # per observation
    led_index: np.ndarray         # per observation
    observed: np.ndarray          # (M, 2) normalised undistorted coordinates
    rotations0: np.ndarray        # (S, 3, 3)
    priors: np.ndarray            # (S, 3)
    leds0: np.ndarray             # (L, 3)
    free_rotation: bool
    free_position: bool
    position_sigma: float
    focal: np.ndarray             # (2,) fx, fy: normalised -> pixel residuals

    @property
    def n_stations(self) -> int:
        return len(self.priors)

    def unpack(self, x: np.ndarray):
        s, n = self.n_stations, 3 * len(self.leds0)
        leds = x[:n].reshape(-1, 3)
        if self.free_rotation:
            rotations = _rodrigues(x[n:n + 3 * s].reshape(-1, 3)) @ self.rotations0
            n += 3 * s
        else:
            rotations = self.rotations0
        positions = x[n:n + 3 * s].reshape(-1, 3) if self.free_position else self.priors
        return leds, rotations, positions

    def start(self) -> np.ndarray:
        parts = [self.leds0.ravel()]
        if self.free_rotation:
            parts.append(np.zeros(3 * self.n_stations))
        if self.free_position:
            parts.append(self.priors.ravel())
        return np.concatenate(parts)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        leds, rotations, positions = self.unpack(x)
        rel = leds[self.led_index] - positions[self.station_index]
        cam = np.einsum("nij,nj->ni", rotations[self.station_index], rel)
        z = np.where(cam[:, 2] > 1e-6, cam[:, 2], 1e-6)
        projected = cam[:, :2] / z[:, None]
        reproj = ((projected - self.observed) * self.focal / PIXEL_SIGMA).ravel()
        if not self.free_position:
            return reproj
        prior = ((positions - self.priors) / self.position_sigma).ravel()
        return np.concatenate([reproj, prior])

    def sparsity(self) -> lil_matrix:
        m = 2 * len(self.observed) + (3 * self.n_stations if self.free_position else 0)
        n = len(self.start())
        pattern = lil_matrix((m, n), dtype=int)
        n_led = 3 * len(self.leds0)
        rot0 = n_led
        pos0 = n_led + (3 * self.n_stations if self.free_rotation else 0)
        for k, (s, l) in enumerate(zip(self.station_index, self.led_index)):
            for row in (2 * k, 2 * k + 1):
                pattern[row, 3 * l:3 * l + 3] = 1
                if self.free_rotation:
                    pattern[row, rot0 + 3 * s:rot0 + 3 * s + 3] = 1
                if self.free_position:
                    pattern[row, pos0 + 3 * s:pos0 + 3 * s + 3] = 1
        if self.free_position:
            base = 2 * len(self.observed)
            for j in range(3 * self.n_stations):
                pattern[base + j, pos0 + j] = 1
        return pattern


def check_survey(room: Room, camera: CameraModel, stations: list[Station], mode: str = "free",
                 position_sigma_m: float = 0.003, flag_m: float = 0.01) -> SurveyResult:
    """Estimate every LED's position from `stations` and compare with the room file.

    mode "free": each station's rotation is unknown and its position known to `position_sigma_m`
    (0 = exactly); "fixed": each station's full pose is known. An LED is flagged when its
    estimate is more than `flag_m` and three sigma from the room file. Positions and rotations
    are in the room file's coordinates (mirrored ones too, when it declares it).
    """
    if mode not in ("free", "fixed"):
        raise ValueError(f"mode {mode!r}: expected free or fixed")
    result = _check_handed(room, camera, stations, mode, position_sigma_m, flag_m)
    if result.fits_poorly:
        try:
            other = _check_handed(room.other_handedness(), camera, stations, mode, position_sigma_m, flag_m)
        except SurveyError:
            return result
        if not other.fits_poorly and other.rejected_sightings < 0.3 * result.rejected_sightings:
            fix = (f"remove `{MIRROR_KEY} = true` from it" if room.surveyed_from_below
                   else f"add `{MIRROR_KEY} = true` at its top (x as seen looking up at the ceiling)")
            result.handedness = (f"the captures fit the mirror image (x -> -x) of {room.source} "
                                 f"({other.rejected_sightings} of {other.sightings} sightings off by more "
                                 f"than {OUTLIER_PX:g} px against {result.rejected_sightings}): it looks "
                                 f"{'not ' if room.surveyed_from_below else ''}surveyed seen from below; {fix}")
    return result


HANDEDNESS_RMS_PX = 2.0    # captures fitting worse than this are tried against the mirrored room


def _check_handed(room: Room, camera: CameraModel, stations: list[Station], mode: str,
                  position_sigma_m: float, flag_m: float) -> SurveyResult:
    """check_survey in the room's right-handed frame, reported in the file's coordinates."""
    if not room.surveyed_from_below:
        return _check(room, camera, stations, mode, position_sigma_m, flag_m)
    flipped = [replace(st, position_m=MIRROR_X @ np.asarray(st.position_m, np.float64),
                       rotation=None if st.rotation is None else MIRROR_X @ np.asarray(st.rotation) @ MIRROR_X)
               for st in stations]
    result = _check(room.right_handed(), camera, flipped, mode, position_sigma_m, flag_m)
    for led in result.leds:
        led.room_m = MIRROR_X @ led.room_m
        if led.estimate_m is not None:
            led.estimate_m = MIRROR_X @ led.estimate_m
    return result


def _check(room: Room, camera: CameraModel, stations: list[Station], mode: str,
           position_sigma_m: float, flag_m: float) -> SurveyResult:
    ids = [led.id for led in room.leds]
    usable = _usable_stations(room, camera, stations, mode)
    if len(usable) < 2:
        raise SurveyError(f"{len(usable)} usable capture(s) of {len(stations)}: at least two, at different "
                          "points, each seeing two or more LEDs of the room file, are needed")
    problem = _build(room, camera, usable, mode, position_sigma_m)
    # Robust pass (Huber), then sightings still off by OUTLIER_PX are dropped and a plain
    # least-squares pass from there converges fast and gives the covariance.
    robust = _solve(problem, problem.start(), "huber", max_nfev=150)
    err_px = _errors_px(problem, robust.x)
    inliers = err_px < OUTLIER_PX
    if inliers.sum() < len(inliers):
        log.info("%d sighting(s) off by more than %.1f px left out (misidentified?)", (~inliers).sum(), OUTLIER_PX)
    problem = replace(problem, station_index=problem.station_index[inliers], led_index=problem.led_index[inliers],
                      observed=problem.observed[inliers])
    fit = _solve(problem, robust.x, "linear", max_nfev=100)
    leds, rotations, positions = problem.unpack(fit.x)
    kept_err = _errors_px(problem, fit.x)
    cov = _led_covariance(fit, len(ids))
    stations_per_led = np.array([len(set(problem.station_index[problem.led_index == i])) for i in range(len(ids))])
    estimated = stations_per_led >= 2
    if mode == "free":
        leds, cov = anchor_to_room(leds, room.positions, estimated, cov, flag_m)
    std = np.sqrt(np.maximum(np.diag(cov), 0)).reshape(-1, 3)
    checks = []
    for i, led in enumerate(room.leds):
        if not estimated[i]:
            checks.append(LedCheck(led.id, led.position, None, None, int(stations_per_led[i])))
            continue
        offset = float(np.linalg.norm(leds[i] - led.position))
        sigma = float(np.linalg.norm(std[i]))
        checks.append(LedCheck(led.id, led.position, leds[i], std[i], int(stations_per_led[i]),
                               flagged=offset > flag_m and offset > 3 * sigma))
    moved = {st.name: float(np.linalg.norm(positions[k] - st.position_m)) for k, st in enumerate(usable)}
    rms = float(np.sqrt(np.mean(kept_err ** 2))) if kept_err.size else float("nan")
    return SurveyResult(checks, rms, len(usable), mode, int((~inliers).sum()), moved, sightings=int(inliers.size))


MOST_OUTLIERS = 0.5     # more sightings than this left out: the captures do not fit the room file


def survey_doubts(result: SurveyResult, flag_m: float) -> list[str]:
    """Why `result` cannot vouch for the room file, in words (empty when it can): an LED left
    unestimated, an uncertainty above `flag_m` (an offset that large could not be seen), or most
    sightings left out as outliers (the captures do not fit the room at all)."""
    doubts = []
    missing = [led.id for led in result.leds if led.estimate_m is None]
    if missing:
        doubts.append(f"{len(missing)} of {len(result.leds)} LEDs not estimated (seen from fewer than two "
                      f"captures): {', '.join(missing)}")
    vague = [led for led in result.leds if led.std_m is not None and float(np.linalg.norm(led.std_m)) > flag_m]
    if vague:
        worst = max(float(np.linalg.norm(led.std_m)) for led in vague)
        doubts.append(f"{len(vague)} LED(s) known only to ±{100 * worst:.1f} cm, more than the {100 * flag_m:g} cm "
                      f"checked ({', '.join(led.id for led in vague)}): take captures at more floor points")
    if result.sightings and result.rejected_sightings > MOST_OUTLIERS * result.sightings:
        doubts.append(f"{result.rejected_sightings} of {result.sightings} sightings are outliers (off by more "
                      f"than {OUTLIER_PX:g} px): the captures do not fit this room file (wrong room, points, "
                      "height or camera file?)")
    return doubts


def _solve(problem: "_Problem", start: np.ndarray, loss: str, max_nfev: int):
    # x_scale: a centimetre, or a hundredth of a radian, is a typical correction.
    return least_squares(problem.residuals, start, jac_sparsity=problem.sparsity(), method="trf", loss=loss,
                         f_scale=ROBUST_SCALE, x_scale=0.01, xtol=1e-10, ftol=1e-10, max_nfev=max_nfev)


def _errors_px(problem: "_Problem", x: np.ndarray) -> np.ndarray:
    reproj = problem.residuals(x)[: 2 * len(problem.observed)].reshape(-1, 2) * PIXEL_SIGMA
    return np.linalg.norm(reproj, axis=1)


def anchor_to_room(estimates: np.ndarray, room_positions: np.ndarray, estimated: np.ndarray,
                   cov: np.ndarray, flag_m: float, rounds: int = 4):
    """Move the estimated constellation rigidly onto the room file's LEDs that agree with it.

    A small rigid motion (translation t, rotation w about the constellation's centre) is fitted
    by least squares to the LEDs not yet found to disagree; LEDs off by more than `flag_m` (and
    three times the median offset) leave the fit, and it is repeated. Returns the moved
    estimates and their covariance (the alignment is linear in the estimates, so it propagates).
    """
    n = len(estimates)
    use = estimated.copy()
    centre = room_positions[estimated].mean(axis=0) if estimated.any() else np.zeros(3)
    design = np.zeros((3 * n, 6))
    for i, p in enumerate(estimates - centre):
        design[3 * i:3 * i + 3, :3] = np.eye(3)
        design[3 * i:3 * i + 3, 3:] = -np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
    projector = np.eye(3 * n)
    aligned = estimates
    for _ in range(rounds):
        dof = 6 if use.sum() >= 3 else 3
        if use.sum() == 0:
            break
        rows = np.repeat(use, 3)
        g = design[rows][:, :dof]
        solve = np.linalg.pinv(g)                                   # (dof, 3 * used)
        select = np.eye(3 * n)[rows]
        motion = solve @ (estimates.ravel()[rows] - room_positions.ravel()[rows])
        aligned = (estimates.ravel() - design[:, :dof] @ motion).reshape(-1, 3)
        projector = np.eye(3 * n) - design[:, :dof] @ solve @ select
        offsets = np.linalg.norm(aligned - room_positions, axis=1)
        limit = max(flag_m, 3 * float(np.median(offsets[estimated])))
        keep = estimated & (offsets <= limit)
        if np.array_equal(keep, use) or keep.sum() < 3:
            break
        use = keep
    return aligned, projector @ cov @ projector.T


def _usable_stations(room: Room, camera: CameraModel, stations: list[Station], mode: str) -> list[Station]:
    ids = {led.id for led in room.leds}
    usable = []
    for st in stations:
        known = [s for s in st.sightings if s.led_id in ids]
        if mode == "fixed" and st.rotation is None:
            raise SurveyError(f"{st.name}: fixed poses need each capture's rotation (a truth file)")
        if len(known) >= (1 if mode == "fixed" else 2):
            usable.append(replace(st, sightings=known))
        else:
            log.info("%s: skipped, %d LED(s) of the room file seen", st.name, len(known))
    return usable


def _build(room: Room, camera: CameraModel, stations: list[Station], mode: str, position_sigma: float) -> _Problem:
    index = {led.id: i for i, led in enumerate(room.leds)}
    station_index, led_index, observed, rotations = [], [], [], []
    for k, st in enumerate(stations):
        cam = camera if st.image_size in (None, camera.size) else camera.scaled_to(*st.image_size)
        px = np.array([s.center_px for s in st.sightings], np.float64).reshape(-1, 1, 2)
        norm = undistort_points(px, cam.matrix, cam.distortion, np.eye(3), np.eye(3),
                                _UNDISTORT).reshape(-1, 2)
        observed.append(norm)
        station_index += [k] * len(norm)
        led_index += [index[s.led_id] for s in st.sightings]
        if st.rotation is not None:
            rotations.append(np.asarray(st.rotation, np.float64))
        else:
            bearings = np.concatenate([norm, np.ones((len(norm), 1))], axis=1)
            bearings /= np.linalg.norm(bearings, axis=1, keepdims=True)
            dirs = room.positions[[index[s.led_id] for s in st.sightings]] - st.position_m
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            rotations.append(rotation_from_bearings(bearings, dirs))
    free = mode == "free"
    return _Problem(np.array(station_index), np.array(led_index), np.concatenate(observed), np.array(rotations),
                    np.array([st.position_m for st in stations], np.float64), room.positions.copy(),
                    free_rotation=free, free_position=free and position_sigma > 0,
                    position_sigma=max(position_sigma, 1e-9), focal=np.array([camera.fx, camera.fy]))


def _led_covariance(fit, n_leds: int) -> np.ndarray:
    """(3L, 3L) covariance of the LED positions from the Jacobian, scaled by the residual spread."""
    jac = fit.jac.toarray() if hasattr(fit.jac, "toarray") else np.asarray(fit.jac)
    dof = max(len(fit.fun) - jac.shape[1], 1)
    variance = max(float(np.sum(fit.fun ** 2) / dof), 1e-12)
    normal = jac.T @ jac
    normal += np.eye(len(normal)) * 1e-9 * np.trace(normal) / len(normal)   # LEDs seen once stay finite
    cov = np.linalg.inv(normal) * variance
    return cov[: 3 * n_leds, : 3 * n_leds]
