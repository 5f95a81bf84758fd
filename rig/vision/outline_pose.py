"""A pose from the luminaires' outlines, where their centres alone do not fix it: two
luminaires, or three or more on one line (one row of the ceiling).

Every luminaire is a circle of known diameter on a horizontal ceiling. Under the right pose,
each outline point's line of sight meets the luminaire's plane at the luminaire's radius from
its surveyed centre. That ties the camera's tilt (the shape of each ellipse), its distance (the
size, up to one common scale for how large the diffuser looks) and, with two or more centres,
its position and heading. The solve minimises those distances (as pixels) over the pose and the
scale, from several starting tilts within the declared mounting (`max_tilt_deg`, the camera
looks straight up within that); a pose is refused, with the reason, when another pose within
the mounting fits about as well (the outlines cannot tell them apart) or the fit is poor.

The covariance is the Gauss-Newton one at the solution, the outline points' scatter inflated
for their correlation along an outline (neighbouring edge points share the row's stripe phase),
plus a floor for a systematic tilt error of the outline shapes (TILT_FLOOR_DEG, measured on the
bench's simulated frames: the normalised errors then average about 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.model.pose import Pose, rot_x, rot_y, rot_z
from rig.vision.uncertainty import moved

POINTS_PER_OUTLINE = 48
CORRELATION = 2.0              # outline points per independent measurement (variance inflation)
AMBIGUITY_RATIO = 1.5          # a rival fitting within this factor of the best cost is a tie
DISTINCT_M, DISTINCT_DEG = 0.02, 1.0
TILT_FLOOR_DEG = 0.07          # systematic tilt error of the outline shapes, from the bench's normalised errors
POSITION_FLOOR_M, ROTATION_FLOOR_DEG = 0.001, 0.015   # what that tilt error does not explain


@dataclass
class OutlineSolution:
    pose: Pose | None
    reason: str = ""
    rms_px: float = float("nan")
    scale: float = 1.0                       # apparent / surveyed diameter
    covariance: np.ndarray | None = None     # 6x6 (position, rotation about room axes)
    residuals_px: np.ndarray | None = None   # per luminaire, rms of its outline distances

    @property
    def ok(self) -> bool:
        return self.pose is not None


def solve_from_outlines(centres_room, radii_m, outlines_ideal, matrix, *, max_tilt_deg: float = 60.0,
                        max_rms_rel: float = 0.05) -> OutlineSolution:
    """The pose from >= 2 luminaires' outlines (ideal pixels), their room centres and radii."""
    centres = np.asarray(centres_room, np.float64)
    radii = np.asarray(radii_m, np.float64)
    if len(centres) < 2:
        return OutlineSolution(None, f"{len(centres)} luminaire(s): the heading is not determined")
    rays = [_rays(_subsample(o), matrix) for o in outlines_ideal]
    if any(len(r) < 8 for r in rays):
        return OutlineSolution(None, "an outline too short to fit")
    focal = float(np.sqrt(matrix[0, 0] * matrix[1, 1]))
    found = []
    for start in _starts(centres, rays, max_tilt_deg):
        fit = _fit(start, centres, radii, rays, focal)
        if fit is not None and _tilt_deg(fit[0]) <= max_tilt_deg and _in_front(fit[0], centres):
            found.append(fit)
    if not found:
        return OutlineSolution(None, "no pose within the mounting tilt fits the outlines")
    found.sort(key=lambda f: f[1])
    best, cost, scale, jac, res = found[0]
    rms = float(np.sqrt(np.mean(res ** 2)))
    mean_radius_px = float(np.mean([focal * r * scale / max(d, 1e-9) for r, d in
                                    zip(radii, best.to_camera(centres)[:, 2])]))
    if rms > max_rms_rel * mean_radius_px:
        return OutlineSolution(None, f"the outlines do not fit circles of the room's size ({rms:.1f} px rms)")
    for other in found[1:]:
        if other[1] <= AMBIGUITY_RATIO * cost + 1e-12 and _distinct(best, other[0]):
            return OutlineSolution(None, "two poses fit the outlines about equally "
                                         f"({_describe(best)} or {_describe(other[0])}); more luminaires "
                                         "in view, or a tighter [positioning] max_tilt_deg, would decide")
    cov = _covariance(jac, res)
    if cov is not None:
        cov = cov + _tilt_floor(best, centres)
    per_led = np.array([float(np.sqrt(np.mean(r ** 2))) for r in np.split(res, np.cumsum([len(r) for r in rays])[:-1])])
    return OutlineSolution(best, "", rms, scale, cov, per_led)


def _subsample(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, np.float64)
    if len(pts) <= POINTS_PER_OUTLINE:
        return pts
    return pts[np.linspace(0, len(pts) - 1, POINTS_PER_OUTLINE).round().astype(int)]


def _rays(points_ideal: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Lines of sight (camera frame, z = 1) of ideal pixels."""
    x = (points_ideal[:, 0] - matrix[0, 2]) / matrix[0, 0]
    y = (points_ideal[:, 1] - matrix[1, 2]) / matrix[1, 1]
    return np.column_stack([x, y, np.ones(len(x))])


def _residuals(pose: Pose, scale: float, centres, radii, rays, focal) -> np.ndarray:
    """Per outline point: (distance from the luminaire's centre on its plane - its radius), in pixels."""
    to_room = pose.rotation.T
    out = []
    for centre, radius, ray in zip(centres, radii, rays):
        d = ray @ to_room.T
        t = (centre[2] - pose.position[2]) / np.where(np.abs(d[:, 2]) > 1e-9, d[:, 2], 1e-9)
        xy = pose.position[:2] + t[:, None] * d[:, :2]
        dist = np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1])
        out.append((dist - scale * radius) * focal / np.maximum(t, 1e-6))
    return np.concatenate(out)


def _fit(start: Pose, centres, radii, rays, focal):
    from scipy.optimize import least_squares

    def fun(x):
        return _residuals(moved(start, x[3:6], x[:3]), float(np.exp(x[6])), centres, radii, rays, focal)

    try:
        sol = least_squares(fun, np.zeros(7), method="lm", x_scale=np.array([1e-2] * 3 + [1e-2] * 3 + [1e-2]))
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not np.all(np.isfinite(sol.fun)):
        return None
    pose = moved(start, sol.x[3:6], sol.x[:3])
    return pose, float(np.sum(sol.fun ** 2)), float(np.exp(sol.x[6])), sol.jac, sol.fun


def _starts(centres, rays, max_tilt_deg: float) -> list[Pose]:
    """Starting poses: level, and tilted half the mounting limit four ways; each with the heading
    and position that put the two farthest-apart luminaires' centres on their lines of sight."""
    tilt = min(max_tilt_deg, 30.0) / 2
    tilts = [(0.0, 0.0)] + [(tilt * np.cos(a), tilt * np.sin(a)) for a in np.radians([0, 90, 180, 270])]
    i, j = _farthest_pair(centres)
    mid = [r.mean(axis=0) for r in (rays[i], rays[j])]       # near the outlines' centres
    starts = []
    for tx, ty in tilts:
        pose = _level_start(rot_y(ty) @ rot_x(tx), centres[i], centres[j], mid[0], mid[1])
        if pose is not None:
            starts.append(pose)
    return starts


def _level_start(tilt, ci, cj, ri, rj) -> Pose | None:
    wi, wj = tilt @ ri, tilt @ rj
    if wi[2] <= 0 or wj[2] <= 0:
        return None
    hi, hj = wi[:2] / wi[2], wj[:2] / wj[2]
    dh, dp = hj - hi, cj[:2] - ci[:2]
    if np.linalg.norm(dh) < 1e-9:
        return None
    height = float(np.linalg.norm(dp) / np.linalg.norm(dh))
    yaw = float(np.degrees(np.arctan2(dp[1], dp[0]) - np.arctan2(dh[1], dh[0])))
    turn = rot_z(yaw)
    camera_to_room = turn @ tilt
    z = 0.5 * (ci[2] + cj[2]) - height
    xy = ci[:2] - height * (turn[:2, :2] @ hi)
    return Pose(camera_to_room.T.copy(), np.array([xy[0], xy[1], z]))


def _farthest_pair(centres) -> tuple[int, int]:
    d = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=2)
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    return int(i), int(j)


def _tilt_deg(pose: Pose) -> float:
    axis = pose.rotation.T @ np.array([0.0, 0.0, 1.0])      # optical axis in the room
    return float(np.degrees(np.arccos(np.clip(axis[2], -1.0, 1.0))))


def _in_front(pose: Pose, centres) -> bool:
    return bool(np.all(pose.to_camera(centres)[:, 2] > 0) and np.all(centres[:, 2] > pose.position[2]))


def _distinct(a: Pose, b: Pose) -> bool:
    return bool(np.linalg.norm(a.position - b.position) > DISTINCT_M) or a.angle_to(b) > DISTINCT_DEG


def _describe(pose: Pose) -> str:
    x, y, z = pose.position
    return f"x {x:.2f} y {y:.2f} z {z:.2f} m, tilt {_tilt_deg(pose):.1f}°"


def _tilt_floor(pose: Pose, centres) -> np.ndarray:
    """What a systematic tilt error of the outlines does (TILT_FLOOR_DEG about each horizontal
    room axis): the camera turns by it and moves by height x it to keep the centres in place;
    plus small independent floors, so no combination of position and tilt is held exact."""
    height = float(np.mean(centres[:, 2]) - pose.position[2])
    g = np.zeros((6, 2))
    g[:, 0] = [0.0, height, 0.0, 1.0, 0.0, 0.0]      # about room x: the camera shifts along +y
    g[:, 1] = [-height, 0.0, 0.0, 0.0, 1.0, 0.0]     # about room y: along -x
    independent = np.diag([POSITION_FLOOR_M ** 2] * 3 + [np.radians(ROTATION_FLOOR_DEG) ** 2] * 2 + [0.0])
    return np.radians(TILT_FLOOR_DEG) ** 2 * (g @ g.T) + independent


def _covariance(jac: np.ndarray, res: np.ndarray) -> np.ndarray | None:
    """6x6 (position, rotation) from the fit's Jacobian in (rotation, position, log scale)."""
    dof = max(len(res) - jac.shape[1], 1)
    sigma2 = float(res @ res) / dof * CORRELATION
    information = jac.T @ jac
    if np.linalg.cond(information) > 1e14:
        return None
    cov7 = np.linalg.inv(information) * sigma2
    order = [3, 4, 5, 0, 1, 2]
    cov = cov7[np.ix_(order, order)]
    return 0.5 * (cov + cov.T)
