"""Pose from identified luminaires: SQPnP, Levenberg-Marquardt refinement, consistency testing.

Points are ideal pinhole pixels (distortion already removed), so every solve is distortion-free.
With 4 or more LEDs the largest subset whose every reprojection error is below the threshold
wins, searched exhaustively from the full set down (a room shows few LEDs); a misidentified or
badly centred LED falls out that way. With exactly 3 LEDs P3P has up to four exact solutions and
none can be checked: the one physically plausible solution (LEDs in front, camera below them,
camera axis within `max_tilt_deg` of straight up) is taken, or none. Whenever the result is not
unique or not consistent, the answer is a reason, never a pose.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np

from rig.model.pose import Pose

_LM = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10)


@dataclass(frozen=True)
class PoseSolution:
    pose: Pose | None
    inliers: np.ndarray          # bool per input point
    residuals_px: np.ndarray     # per input point, under the pose (nan when no pose)
    rms_px: float
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.pose is not None


def reprojection(pose: Pose, object_points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    cam = pose.to_camera(object_points)
    uvw = cam @ matrix.T
    return uvw[:, :2] / uvw[:, 2:3]


def solve_pose(object_points: np.ndarray, image_points: np.ndarray, matrix: np.ndarray, *,
               max_residual_px: float, max_tilt_deg: float = 60.0, agree_m: float = 0.02) -> PoseSolution:
    """Camera pose from 2-D/3-D correspondences (ideal pixels), robust to one bad LED in five."""
    obj = np.asarray(object_points, np.float64).reshape(-1, 3)
    img = np.asarray(image_points, np.float64).reshape(-1, 2)
    n = len(obj)
    none = np.zeros(n, bool)
    nan = np.full(n, np.nan)
    if n < 3:
        return PoseSolution(None, none, nan, float("nan"), f"{n} identified LED(s); a pose needs 3")
    if n == 3:
        return _three_points(obj, img, matrix, max_tilt_deg)
    for size in range(n, 3, -1):
        found = []
        for subset in itertools.combinations(range(n), size):
            idx = np.array(subset)
            pose = _sqpnp(obj[idx], img[idx], matrix)
            if pose is None or not _plausible(pose, obj[idx], max_tilt_deg):
                continue
            res = np.linalg.norm(reprojection(pose, obj, matrix) - img, axis=1)
            if res[idx].max() <= max_residual_px:
                found.append((float(np.sqrt(np.mean(res[idx] ** 2))), idx, pose, res))
        if found:
            found.sort(key=lambda f: f[0])
            best_pose = found[0][2]
            for other in found[1:]:
                if np.linalg.norm(other[2].position - best_pose.position) > agree_m:
                    return PoseSolution(None, none, nan, float("nan"),
                                        f"ambiguous: two different consistent poses from {size} of {n} LEDs")
            res = found[0][3]
            inliers = res <= max_residual_px
            pose = _sqpnp(obj[inliers], img[inliers], matrix) or best_pose
            res = np.linalg.norm(reprojection(pose, obj, matrix) - img, axis=1)
            inliers = res <= max_residual_px
            return PoseSolution(pose, inliers, res, float(np.sqrt(np.mean(res[inliers] ** 2))))
    return PoseSolution(None, none, nan, float("nan"),
                        f"no consistent pose: no 4 of the {n} identified LEDs agree within {max_residual_px:.1f} px")


def _sqpnp(obj: np.ndarray, img: np.ndarray, matrix: np.ndarray) -> Pose | None:
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, matrix, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, matrix, None, rvec, tvec, criteria=_LM)
    except cv2.error:
        return None
    return Pose.from_opencv(rvec, tvec)


def _three_points(obj, img, matrix, max_tilt_deg) -> PoseSolution:
    n = len(obj)
    try:
        count, rvecs, tvecs = cv2.solveP3P(obj, img, matrix, None, flags=cv2.SOLVEPNP_P3P)
    except cv2.error:
        count, rvecs, tvecs = 0, [], []
    poses = []
    for rvec, tvec in zip(rvecs[:count], tvecs[:count]):
        pose = Pose.from_opencv(rvec, tvec)
        if _plausible(pose, obj, max_tilt_deg):
            if all(np.linalg.norm(pose.position - p.position) > 0.02 for p in poses):
                poses.append(pose)
    if len(poses) != 1:
        why = "no plausible pose" if not poses else f"{len(poses)} plausible poses"
        return PoseSolution(None, np.zeros(n, bool), np.full(n, np.nan), float("nan"),
                            f"3 identified LEDs give {why}; cannot check consistency")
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
