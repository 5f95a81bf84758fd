"""Pose from identified luminaires: SQPnP, Levenberg-Marquardt refinement, consistency testing.

Points are ideal pinhole pixels (distortion already removed), so every solve is distortion-free.
With 4 or more LEDs the largest subset whose every reprojection error is below the threshold
wins, searched exhaustively from the full set down (a room shows few LEDs); a misidentified or
badly centred LED falls out that way, and so does one of two regions given the same LED (a
reflection): no subset holds an LED twice. With exactly 3 LEDs P3P has up to four exact solutions that reprojection cannot tell apart: the
physically plausible ones (LEDs in front, camera below them, camera axis within `max_tilt_deg`
of straight up) are ranked by `verify(pose) -> cost` when given (the Locator checks that each
luminaire's outline, back-projected onto its plane, is a circle of the room's size), and one is
taken only when it alone passes and beats the others threefold, or beats them by half again and
looks nearer straight up than each by 5° (the mount's prior). Coplanar LEDs (a ceiling) seen in a narrow view have two
poses that both fit within the centres' noise (IPPE's two solutions, tilted either way of the
line of sight): both are kept, refined and checked, and the outlines (and the tilt the rig
allows, and the same prior: the nearer-level one where the outlines lean its way) choose; when they cannot, the answer is "ambiguous" with both candidates
(`PoseSolution.candidates`). Whenever the result is not unique or not consistent, the answer is
a reason, never a pose.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from rig.model.pose import Pose

NEARLY_PLANAR = 0.02     # height spread / extent below which LEDs count as one ceiling plane
# Between two poses that fit the centres alike, outlines that favour one this many times decide
# alone; PRIOR_RATIO of it decides where the mount agrees: the favoured pose looks at least
# TILT_MARGIN_DEG nearer straight up (a rig's camera looks up, a phone lies on the floor or is
# held up; a real frame's glows carry little shape, so their outlines rarely reach 3x).
OUTLINE_RATIO = 3.0
PRIOR_RATIO = 1.5
TILT_MARGIN_DEG = 5.0
_LM = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-8)   # ~1 µm: far below any survey


@dataclass(frozen=True)
class PoseSolution:
    pose: Pose | None
    inliers: np.ndarray          # bool per input point
    residuals_px: np.ndarray     # per input point, under the pose (nan when no pose)
    rms_px: float
    reason: str = ""
    candidates: tuple = ()       # the rival poses behind an "ambiguous" reason

    @property
    def ok(self) -> bool:
        return self.pose is not None

    def found_pose(self) -> Pose:
        """The pose of a solution that found one; a clear error for one that did not."""
        if self.pose is None:
            raise ValueError(f"the solve found no pose: {self.reason}")
        return self.pose


def reprojection(pose: Pose, object_points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    cam = pose.to_camera(object_points)
    uvw = cam @ matrix.T
    return uvw[:, :2] / uvw[:, 2:3]


def solve_pose(object_points: np.ndarray, image_points: np.ndarray, matrix: np.ndarray, *,
               max_residual_px: float | Sequence[float], max_tilt_deg: float = 60.0, agree_m: float = 0.02,
               verify=None, max_cost: float = 0.05, height_band: tuple[float, float] | None = None) -> PoseSolution:
    """Camera pose from 2-D/3-D correspondences (ideal pixels), robust to one bad LED in five.

    max_residual_px: the consistency limit, one for all points or one per point.
    height_band: the heights (lo, hi) the camera is mounted within (the room file's): a candidate
    outside loses to one inside, and a pose with none inside is refused.
    """
    obj = np.asarray(object_points, np.float64).reshape(-1, 3)
    img = np.asarray(image_points, np.float64).reshape(-1, 2)
    n = len(obj)
    limit = np.broadcast_to(np.asarray(max_residual_px, np.float64), (n,))
    none = np.zeros(n, bool)
    nan = np.full(n, np.nan)
    if n < 3:
        return PoseSolution(None, none, nan, float("nan"), f"{n} identified LED(s); a pose needs 3")
    if collinear(obj):
        return PoseSolution(None, none, nan, float("nan"),
                            f"the {n} identified LEDs lie nearly on one line; the pose is not determined")
    if n == 3:
        if _repeats(obj):
            return PoseSolution(None, none, nan, float("nan"), "3 regions but only 2 different LEDs")
        return _three_points(obj, img, matrix, max_tilt_deg, verify, max_cost, height_band)
    for size in range(n, 3, -1):
        found = []
        for subset in itertools.combinations(range(n), size):
            idx = np.array(subset)
            if collinear(obj[idx]) or _repeats(obj[idx]):
                continue
            pose = _sqpnp(obj[idx], img[idx], matrix, max_tilt_deg)
            if pose is None:
                continue
            res = np.linalg.norm(reprojection(pose, obj, matrix) - img, axis=1)
            if np.all(res[idx] <= limit[idx]):
                found.append((float(np.sqrt(np.mean(res[idx] ** 2))), idx, pose, res))
        if found:
            found.sort(key=lambda f: f[0])
            best_rms, best_pose = found[0][0], found[0][2]
            for other in found[1:]:
                # Another subset is a rival only if it fits about as well: one that keeps a badly
                # centred LED also passes a tolerant limit, but with a far larger error.
                rival = other[0] <= 2.0 * best_rms + 0.5
                if rival and np.linalg.norm(other[2].position - best_pose.position) > agree_m:
                    return PoseSolution(None, none, nan, float("nan"),
                                        f"ambiguous: two different consistent poses from {size} of {n} LEDs",
                                        (best_pose, other[2]))
            res = found[0][3]
            inliers = res <= limit
            if np.array_equal(np.flatnonzero(inliers), found[0][1]):
                pose = best_pose                   # the same points: that solve again would be this one
            else:
                pose = _sqpnp(obj[inliers], img[inliers], matrix, max_tilt_deg) or best_pose
            twin = _planar_twin(pose, obj[inliers], img[inliers], matrix, limit[inliers], max_tilt_deg, agree_m)
            if twin is not None and in_band(pose, height_band) != in_band(twin, height_band):
                pose, twin = (pose if in_band(pose, height_band) else twin), None
            if twin is not None:
                pose, why = _choose_by_outlines(pose, twin, verify, max_cost)
                if pose is None:
                    return PoseSolution(None, none, nan, float("nan"), f"ambiguous: {why}", (found[0][2], twin))
            if not in_band(pose, height_band):
                return PoseSolution(None, none, nan, float("nan"), _band_refusal([pose] + [twin] * (twin is not None),
                                                                                height_band), (pose,))
            res = np.linalg.norm(reprojection(pose, obj, matrix) - img, axis=1)
            inliers = res <= limit
            return PoseSolution(pose, inliers, res, float(np.sqrt(np.mean(res[inliers] ** 2))))
    return PoseSolution(None, none, nan, float("nan"),
                        f"no consistent pose: no 4 of the {n} identified LEDs agree within {limit.min():.1f} px")


def _planar_twin(pose: Pose, obj, img, matrix, limit, max_tilt_deg: float, agree_m: float) -> Pose | None:
    """The other planar solution when it too fits every LED within its limit (IPPE's second
    pose, refined), is physically plausible and is elsewhere; None when there is no such rival."""
    seeds = [(rvec, tvec, True) for rvec, tvec in _ippe_candidates(obj, img, matrix)]
    seeds += [(rvec, tvec, False) for rvec, tvec in _level_candidates(obj, img, matrix)]
    for rvec, tvec, screened in seeds:
        raw = Pose.from_opencv(rvec, tvec)
        if screened and (np.linalg.norm(raw.position - pose.position) <= agree_m
                         or np.any(np.linalg.norm(reprojection(raw, obj, matrix) - img, axis=1) > 4 * limit)):
            continue                           # the pose itself, or a twin far outside the noise
        try:
            if not screened:   # OpenCV 4's LM stalls at a level seed where OpenCV 5's walks on
                _, rvec, tvec = cv2.solvePnP(obj, img, matrix, None, rvec.copy(), tvec.copy(),
                                             useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, matrix, None, rvec.copy(), tvec.copy(), criteria=_LM)
        except cv2.error:
            continue
        other = Pose.from_opencv(rvec, tvec)
        if np.linalg.norm(other.position - pose.position) <= agree_m or not _plausible(other, obj, max_tilt_deg):
            continue
        if np.all(np.linalg.norm(reprojection(other, obj, matrix) - img, axis=1) <= limit):
            return other
    return None


def _choose_by_outlines(pose: Pose, twin: Pose, verify, max_cost: float):
    """Between two poses that fit the centres alike: the one whose outlines alone pass the check
    and fit three times better; (None, why) when the evidence cannot decide."""
    if verify is None:
        return None, "two poses fit the coplanar LEDs alike and no outlines were given to choose"
    costs = (verify(pose), verify(twin))
    best = int(np.argmin(costs))
    if costs[best] <= max_cost and _decisive(costs[best], costs[1 - best], (pose, twin)[best], (pose, twin)[1 - best]):
        return (pose, twin)[best], ""
    return None, (f"two poses fit the coplanar LEDs alike (outline costs {costs[0]:.3f} and {costs[1]:.3f}, "
                  f"tilts {tilt_deg(pose):.0f}° and {tilt_deg(twin):.0f}°); a tighter [positioning] max_tilt_deg "
                  "or more LEDs in view would decide")


def tilt_deg(pose: Pose) -> float:
    """How far the camera's optical axis is from straight up."""
    return float(np.degrees(np.arccos(np.clip(pose.rotation[2][2], -1.0, 1.0))))


def _decisive(best_cost: float, other_cost: float, best: Pose, other: Pose) -> bool:
    """Whether outlines costing `best_cost` against `other_cost` choose `best`: by OUTLINE_RATIO
    alone, or by PRIOR_RATIO where `best` also looks nearer straight up (the mount's prior)."""
    ratio = other_cost / max(best_cost, 1e-9)
    return ratio >= OUTLINE_RATIO or (ratio >= PRIOR_RATIO and tilt_deg(best) + TILT_MARGIN_DEG <= tilt_deg(other))


def refine_from(start: Pose, object_points: np.ndarray, image_points: np.ndarray, matrix: np.ndarray, *,
                max_residual_px: float, max_tilt_deg: float = 60.0,
                height_band: tuple[float, float] | None = None) -> PoseSolution | None:
    """Levenberg-Marquardt from `start` on every point (ideal pixels), in place of the search over
    subsets and solvers: the solution, or None unless each point fits within `max_residual_px`
    and the pose is physically plausible and within `height_band` (a stream's fast path, rig.vision.pose_stage)."""
    obj = np.asarray(object_points, np.float64).reshape(-1, 3)
    img = np.asarray(image_points, np.float64).reshape(-1, 2)
    try:
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, matrix, None, start.rvec.reshape(3, 1).copy(),
                                          start.tvec.reshape(3, 1).copy(), criteria=_LM)
    except cv2.error:
        return None
    pose = Pose.from_opencv(rvec, tvec)
    res = np.linalg.norm(reprojection(pose, obj, matrix) - img, axis=1)
    if not np.all(res <= max_residual_px) or not _plausible(pose, obj, max_tilt_deg) or not in_band(pose, height_band):
        return None
    return PoseSolution(pose, np.ones(len(obj), bool), res, float(np.sqrt(np.mean(res ** 2))))


def collinear(obj: np.ndarray, min_ratio: float = 0.08) -> bool:
    """True when the points' second principal extent is under `min_ratio` of the first."""
    centred = obj - obj.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    return sv[1] < min_ratio * sv[0]


def _repeats(obj: np.ndarray) -> bool:
    """True when one LED appears twice (a reflection decoded with the LED's own ID)."""
    rounded = np.round(obj, 6)
    same = (rounded[:, None, :] == rounded[None, :, :]).all(axis=2)   # a few points: all pairs at once
    return bool(np.triu(same, 1).any())


def _sqpnp(obj: np.ndarray, img: np.ndarray, matrix: np.ndarray, max_tilt_deg: float = 90.0) -> Pose | None:
    """Best refined pose among SQPnP's and, for coplanar LEDs, IPPE's two solutions.

    SQPnP alone can settle in a wrong minimum when most LEDs are nearly collinear; a ceiling is
    a plane, and IPPE gives both planar solutions, so taking the best of all is cheap insurance.
    """
    best, best_err = None, float("inf")
    for solver in (_sqpnp_candidates, _ippe_candidates, _level_candidates):
        for rvec, tvec in solver(obj, img, matrix):
            try:
                rvec, tvec = cv2.solvePnPRefineLM(obj, img, matrix, None, rvec.copy(), tvec.copy(), criteria=_LM)
            except cv2.error:
                continue
            pose = Pose.from_opencv(rvec, tvec)
            if not _plausible(pose, obj, max_tilt_deg):
                continue
            err = float(np.sum((reprojection(pose, obj, matrix) - img) ** 2))
            if err < best_err:
                best, best_err = pose, err
        if best is not None and best_err <= 2.25 * len(obj):
            break                              # SQPnP's answer fits to 1.5 px rms (real centres do
            #                                    no better): a wrong minimum fits far worse
    return best


def _sqpnp_candidates(obj, img, matrix):
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, matrix, None, flags=cv2.SOLVEPNP_SQPNP)
    except cv2.error:
        return []
    return [(rvec, tvec)] if ok else []


def _ippe_candidates(obj, img, matrix):
    """IPPE's two planar poses, as starting points. A surveyed ceiling is a plane to within its
    survey (a few mm over metres): such points are flattened onto their mean height for IPPE,
    and the refinement that follows uses the surveyed heights."""
    extent = max(np.ptp(obj[:, 0]), np.ptp(obj[:, 1]), 1e-6)
    if np.ptp(obj[:, 2]) >= NEARLY_PLANAR * extent:
        return []                              # IPPE is for coplanar points
    flat = obj.copy()
    flat[:, 2] = obj[:, 2].mean()
    try:
        count, rvecs, tvecs, _ = cv2.solvePnPGeneric(flat, img, matrix, None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return []
    return list(zip(rvecs[:count], tvecs[:count]))


def _level_candidates(obj, img, matrix):
    """The pose of a camera looking straight up that best maps the LEDs' plan onto the image: a
    2-D similarity between room x, y and the image's ray directions (scale = 1 / height, angle =
    heading). A seed for the refinement where SQPnP settles in a steep wrong minimum that fits
    the centres about as well (four LEDs, two of them close, a few mm of survey error)."""
    rays = np.linalg.solve(matrix, np.column_stack([img, np.ones(len(img))]).T).T
    w = rays[:, 0] / rays[:, 2] + 1j * rays[:, 1] / rays[:, 2]
    z = obj[:, 0] + 1j * obj[:, 1]
    dz = z - z.mean()
    if np.sum(np.abs(dz) ** 2) < 1e-12:
        return []
    a = np.sum((w - w.mean()) * np.conj(dz)) / np.sum(np.abs(dz) ** 2)
    if abs(a) < 1e-9:
        return []
    b = w.mean() - a * z.mean()
    centre = -b / a
    height = 1.0 / abs(a)
    pose = Pose.upward([centre.real, centre.imag, float(obj[:, 2].mean()) - height], -np.degrees(np.angle(a)))
    return [(pose.rvec.reshape(3, 1), pose.tvec.reshape(3, 1))]


def in_band(pose: Pose, band: tuple[float, float] | None) -> bool:
    """Whether the camera is within the mounting heights `band` (always, where none is stated)."""
    return band is None or band[0] <= float(pose.position[2]) <= band[1]


def _band_refusal(poses: list[Pose], band: tuple[float, float] | None) -> str:
    """Why candidate poses all outside the mounting band are no fix: the band and their heights."""
    assert band is not None
    heights = ", ".join(f"{float(p.position[2]):.2f}" for p in poses)
    return (f"the camera would be at {heights} m, outside the room's camera_height_m "
            f"[{band[0]:g}, {band[1]:g}] m")


def _three_points(obj, img, matrix, max_tilt_deg, verify, max_cost, height_band=None) -> PoseSolution:
    n = len(obj)
    try:
        count, rvecs, tvecs = cv2.solveP3P(obj, img, matrix, None, flags=cv2.SOLVEPNP_P3P)
    except cv2.error:
        count, rvecs, tvecs = 0, [], []
    poses: list[Pose] = []
    for rvec, tvec in zip(rvecs[:count], tvecs[:count]):
        pose = Pose.from_opencv(rvec, tvec)
        if _plausible(pose, obj, max_tilt_deg):
            if all(np.linalg.norm(pose.position - p.position) > 0.02 for p in poses):
                poses.append(pose)
    if poses and not any(in_band(p, height_band) for p in poses):
        return PoseSolution(None, np.zeros(n, bool), np.full(n, np.nan), float("nan"),
                            f"3 identified LEDs: {_band_refusal(poses, height_band)}", tuple(poses))
    poses = [p for p in poses if in_band(p, height_band)]
    if len(poses) > 1 and verify is not None:
        ranked = sorted((verify(p), k) for k, p in enumerate(poses))
        passing = [k for cost, k in ranked if cost <= max_cost]
        (cost, first), (second_cost, _) = ranked[0], ranked[1]
        alone = len(passing) == 1 and second_cost >= OUTLINE_RATIO * cost
        with_prior = (cost <= max_cost and second_cost >= PRIOR_RATIO * cost
                      and all(tilt_deg(poses[first]) + TILT_MARGIN_DEG <= tilt_deg(poses[k]) for _, k in ranked[1:]))
        if alone or with_prior:
            poses = [poses[first]]
    if len(poses) != 1:
        why = "no plausible pose" if not poses else f"{len(poses)} plausible poses"
        return PoseSolution(None, np.zeros(n, bool), np.full(n, np.nan), float("nan"),
                            f"3 identified LEDs give {why}; cannot check consistency", tuple(poses))
    pose = poses[0]
    res = np.linalg.norm(reprojection(pose, obj, matrix) - img, axis=1)
    return PoseSolution(pose, np.ones(n, bool), res, float(np.sqrt(np.mean(res ** 2))))


def _plausible(pose: Pose, obj: np.ndarray, max_tilt_deg: float) -> bool:
    """LEDs in front of the camera, camera below them, optical axis near straight up."""
    if np.any(pose.to_camera(obj)[:, 2] <= 0):
        return False
    if np.any(obj[:, 2] <= pose.position[2]):
        return False
    axis_room = pose.rotation[2]             # camera z axis in room coordinates
    return axis_room[2] >= np.cos(np.radians(max_tilt_deg))
