"""How sure a fix is: the measurement noise of each luminaire's centre, propagated through the
pose solve to a 6x6 covariance of position and rotation.

Each centre is the centre of a circle fitted to its outline: with N outline points scattered by
rms r about the circle, each coordinate of the centre has a standard deviation of about
r * sqrt(2 / N) (a full outline); an outline cut by the frame border constrains the centre less,
in proportion to the share of the disc seen. A small floor stands for what the fit cannot see.

Only the outline's pixel noise averages down with N. A real luminaire's outline is not a perfect
circle (a ring, a hotspot, a diffuser that glows unevenly): its residual has a smooth part, the
low harmonics of the angle (2nd to 4th), that is the same in every frame and does not average
down. Its first harmonic would move the centre and cannot be seen in the residual (the fit
absorbs it), so the smooth part the fit leaves is taken as the measure of that unseen shift: a
per-luminaire floor from its own residual. Not all of the smooth part is shape: a sharp disc
shows some from the pixel grid (SHAPE_SHARP_PX), and the outline's own noise leaves some in the
low harmonics too, more than white noise would, because neighbouring edge points share a row's
stripe phase (NOISE_SHAPE_POINTS: the outline points one noise sample spans); both are taken off
in quadrature. A disc cut by the border has no full turn to tell its shape from its centre; its
own factor stands for it.

The covariance is the Gauss-Newton one at the solution, (J^T W J)^-1, J the Jacobian of the
ideal-pixel reprojection of the luminaires used with respect to the camera's position (room x,
y, z) and a small rotation of the camera about the room's x, y, z axes, W the inverse centre
variances: the order and meaning of ROS's PoseWithCovariance. Two things widen it:
- the residuals: where the centres reproject farther off than their variances say, the
  variances grow by the posterior estimate of their scale (a scaled inverse chi-square with
  POSTERIOR_PRIOR_DOF degrees of freedom of prior on the variances' own value);
- errors shared by all centres of a frame, which no residual shows because the pose absorbs
  them: one shift of every centre (the stripes' shading of the edges, a blur that is the same
  everywhere) and one radial scale about the image centre (recessed parts of a luminaire seen
  in parallax, the lens), of the order of the centres' own noise. They move the centres as the
  principal point and the focal length do, and are propagated the same way.
The constants are set from the bench's simulated scenarios (`vlp-rig bench`, normalised errors
per scenario; docs/benchmarks.md).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from rig.model.pose import Pose

CENTRE_FLOOR_PX = 0.01          # below this the outline fit's scatter says nothing about the centre
SHAPE_HARMONICS = 4            # the outline's residual up to this harmonic of the angle is its shape
SHAPE_SHARE = 1.0              # unseen centre shift per coordinate / rms of the smooth residual
SHAPE_SHARP_PX = 0.10          # the smooth residual a sharp disc shows from the pixel grid: no shift
NOISE_SHAPE_POINTS = 20        # outline points one noise sample spans (stripe-correlated edges)
POSTERIOR_PRIOR_DOF = 4        # how much the centres' own variances count against the residuals
COMMON_SHIFT_FLOOR_PX = 0.05   # a shift of every centre of a frame together, at least this
COMMON_SHIFT_SHARE = 0.6       # ... plus this share of the centres' mean variance
COMMON_SCALE_SHARE = 0.65      # a radial scale of the centres: this times their rms sigma at their
                               # median distance from the image centre
CUT_FACTOR = 1.5               # a cut disc's centre rests on the room's diameter, not on its whole outline
STEP_M, STEP_RAD = 1e-6, 1e-6   # central differences of the reprojection


def centre_sigma_px(rms_px: float, points: int, visible_fraction: float = 1.0, cut: bool = False,
                    floor_px: float = CENTRE_FLOOR_PX, shape_px: float = 0.0) -> float:
    """Standard deviation of one coordinate of a circle-fit centre (pixels). rms_px: the outline's
    pixel noise (the part that averages down); shape_px: rms of its smooth, systematic part."""
    if points < 5 or not np.isfinite(rms_px):
        return float("inf")
    random = rms_px ** 2 * 2.0 / points
    from_noise = 3.0 * NOISE_SHAPE_POINTS * random          # 6 coefficients, correlated points
    systematic = SHAPE_SHARE * max(shape_px ** 2 - SHAPE_SHARP_PX ** 2 - from_noise, 0.0) \
        if np.isfinite(shape_px) else 0.0
    sigma = float(np.sqrt(random + systematic + floor_px ** 2))
    return sigma * CUT_FACTOR / max(min(visible_fraction, 1.0), 0.2) if cut else sigma


def outline_residual_parts(points, centre, radius: float, harmonics: int = SHAPE_HARMONICS):
    """(noise rms, shape rms) of an outline's distances from the circle (centre, radius): the
    shape is the part of the residual in the angle's harmonics 2..`harmonics` (0 and 1 are the
    fit's radius and centre), the noise what is left."""
    d = np.asarray(points, np.float64) - np.asarray(centre, np.float64)
    distance = np.hypot(d[:, 0], d[:, 1])
    residual = distance - radius
    if len(residual) < 2 * (2 * harmonics + 1):
        return float(np.sqrt(np.mean(residual ** 2))), 0.0
    # cos(k angle), sin(k angle) as the powers of the unit phasor e^(i angle): one division and
    # a few products instead of an arctan and 2 * harmonics trigonometric functions
    phasor = (d[:, 0] + 1j * d[:, 1]) / np.maximum(distance, 1e-300)
    powers = np.cumprod(np.broadcast_to(phasor, (harmonics, len(phasor))), axis=0)
    design = np.empty((len(residual), 2 * harmonics + 1))
    design[:, 0] = 1.0
    design[:, 1::2] = powers.real.T
    design[:, 2::2] = powers.imag.T
    gram = design.T @ design
    spread = np.linalg.eigvalsh(gram)
    if spread[0] > 1e-6 * spread[-1]:          # a well-spread outline: the normal equations are exact enough
        coef = np.linalg.solve(gram, design.T @ residual)
    else:                                      # a short arc: the harmonics nearly alike
        coef = np.linalg.lstsq(design, residual, rcond=None)[0]
    low = design[:, :3] @ coef[:3]
    shape = design[:, 3:] @ coef[3:]
    noise = residual - low - shape
    count = len(residual)
    total = math.sqrt(float(residual @ residual) / count)
    return math.sqrt(float(noise @ noise) / count), min(math.sqrt(float(shape @ shape) / count), total)


def moved(pose: Pose, delta_position, delta_rotation) -> Pose:
    """`pose` moved by delta_position (room m) and turned by delta_rotation (rad about room axes)."""
    camera_to_room = rotation_matrix(delta_rotation) @ pose.rotation.T
    return Pose(camera_to_room.T, np.asarray(pose.position, np.float64) + np.asarray(delta_position, np.float64))


def rotation_matrix(rotation_vector) -> np.ndarray:
    """Rodrigues' formula (cv2.Rodrigues without the call overhead of a tiny array)."""
    w = np.asarray(rotation_vector, np.float64)
    angle = float(np.sqrt(w @ w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-12:
        return np.eye(3) + k
    k /= angle
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def reprojection_jacobian(points_room: np.ndarray, pose: Pose, matrix: np.ndarray) -> np.ndarray:
    """(2N, 6): d(ideal pixels) / d(position x y z, rotation about room x y z)."""
    points_room = np.asarray(points_room, np.float64)
    steps = np.array([STEP_M] * 3 + [STEP_RAD] * 3)
    # the twelve moved poses (each parameter stepped either way) projected at once
    # (as `moved` moves them: a step of position keeps the rotation, a turn keeps the position)
    camera_to_room = pose.rotation.T
    position = np.asarray(pose.position, np.float64)
    to_room, positions = [], []
    for sign in (1.0, -1.0):
        for k in range(6):
            delta = np.zeros(3)
            delta[k % 3] = sign * steps[k]
            to_room.append(camera_to_room if k < 3 else _step_turn(sign * steps[k], k - 3) @ camera_to_room)
            positions.append(position + delta if k < 3 else position)
    # x_cam = (X - position) @ rotation.T, rotation = to_room.T
    cam = np.einsum("mnj,mji->mni", points_room[None] - np.array(positions)[:, None], np.array(to_room))
    uv = cam[..., :2] / cam[..., 2:3]
    pixels = np.stack([matrix[0, 0] * uv[..., 0] + matrix[0, 2], matrix[1, 1] * uv[..., 1] + matrix[1, 2]], -1)
    plus, minus = pixels[:6].reshape(6, -1), pixels[6:].reshape(6, -1)
    return ((plus - minus) / (2 * steps[:, None])).T


@lru_cache(maxsize=16)
def _step_turn(angle: float, axis: int) -> np.ndarray:
    """rotation_matrix of a turn by `angle` about one room axis: the Jacobian's six steps, the
    same every time."""
    delta = np.zeros(3)
    delta[axis] = angle
    turn = rotation_matrix(delta)
    turn.flags.writeable = False
    return turn


def pose_covariance(points_room, pose: Pose, matrix: np.ndarray, sigmas_px, *, survey_sigma_m: float = 0.0,
                    intrinsics_sigma_px=(0.0, 0.0, 0.0, 0.0), residuals_px=None,
                    shared_errors: bool = False) -> np.ndarray | None:
    """6x6 covariance of (position, rotation) from the centres' standard deviations; None when
    the luminaires do not determine the pose (a singular information matrix).

    survey_sigma_m: how well the room file knows each LED's position (per axis), seen as more
    noise on its centre. intrinsics_sigma_px: (fx, fy, cx, cy) of the camera file, errors that
    move every centre together; propagated through the solve (the implicit function theorem).
    residuals_px: each centre's distance from its reprojection under the pose; where they are
    too large for the variances (see posterior_scale), the variances grow by as much.
    shared_errors: add the shift and scale common to all centres of a frame (shared_sigmas)."""
    points_room = np.asarray(points_room, np.float64)
    depth = pose.to_camera(points_room)[:, 2]
    survey_px = survey_sigma_m * float(np.sqrt(matrix[0, 0] * matrix[1, 1])) / np.maximum(depth, 1e-6)
    centre_var = np.square(np.asarray(sigmas_px, np.float64))
    if residuals_px is not None:
        centre_var = centre_var * posterior_scale(residuals_px, centre_var + np.square(survey_px))
    variances = centre_var + np.square(survey_px)
    weights = np.repeat(1.0 / variances, 2)
    jac = reprojection_jacobian(points_room, pose, matrix)
    information = jac.T @ (jac * weights[:, None])
    if not np.all(np.isfinite(information)) or np.linalg.cond(information) > 1e14:
        return None
    cov = np.linalg.inv(information)
    intrinsics = np.asarray(intrinsics_sigma_px, np.float64)
    if shared_errors:
        intrinsics = np.hypot(intrinsics, shared_sigmas(points_room, pose, matrix, centre_var))
    if np.any(intrinsics > 0):
        gain = -cov @ (jac.T * weights) @ _intrinsics_jacobian(points_room, pose, matrix)
        cov = cov + gain @ np.diag(intrinsics ** 2) @ gain.T
    return 0.5 * (cov + cov.T)


def posterior_scale(residuals_px, variances_px2, parameters: int = 6,
                    prior_dof: float = POSTERIOR_PRIOR_DOF) -> float:
    """How much larger the centres' variances are than they claim, as the residuals tell it: the
    posterior mean of their common scale, (prior_dof + chi-square) / (prior_dof + dof), never
    below 1 (a few luminaires' residuals are too few to narrow what each outline shows). Errors
    the noise model leaves out (a survey, a calibration, a luminaire's shape worse than its
    outline shows) appear here as residuals larger than the centres' noise."""
    residuals = np.asarray(residuals_px, np.float64)
    dof = 2 * len(residuals) - parameters
    if dof <= 0 or not np.all(np.isfinite(residuals)):
        return 1.0
    statistic = float(np.sum(residuals ** 2 / np.asarray(variances_px2, np.float64)))
    return max(1.0, (prior_dof + statistic) / (prior_dof + dof))


def shared_sigmas(points_room, pose: Pose, matrix: np.ndarray, centre_variances) -> np.ndarray:
    """(fx, fy, cx, cy) sigmas that stand for the errors every centre of a frame shares: one shift
    (COMMON_SHIFT_*), and one radial scale about the principal point (COMMON_SCALE_SHARE of the
    centres' rms sigma at their median distance from it), which moves them as the focal length does."""
    variances = np.asarray(centre_variances, np.float64)
    variances = variances[np.isfinite(variances)]
    mean_var = float(np.mean(variances)) if len(variances) else 0.0
    shift = np.sqrt(COMMON_SHIFT_FLOOR_PX ** 2 + COMMON_SHIFT_SHARE * mean_var)
    cam = pose.to_camera(np.asarray(points_room, np.float64))
    off_axis = np.hypot(matrix[0, 0] * cam[:, 0] / cam[:, 2], matrix[1, 1] * cam[:, 1] / cam[:, 2])
    scale = COMMON_SCALE_SHARE * np.sqrt(mean_var) / max(float(np.median(off_axis)), 1.0)
    return np.array([matrix[0, 0] * scale, matrix[1, 1] * scale, shift, shift])


def _intrinsics_jacobian(points_room, pose: Pose, matrix: np.ndarray) -> np.ndarray:
    """(2N, 4): d(ideal pixels) / d(fx, fy, cx, cy)."""
    cam = pose.to_camera(points_room)
    u, v = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    jac = np.zeros((2 * len(points_room), 4))
    jac[0::2, 0], jac[1::2, 1] = u, v
    jac[0::2, 2], jac[1::2, 3] = 1.0, 1.0
    return jac


def position_sigma_m(cov: np.ndarray) -> float:
    """The expected 3D position error (root of the position variances' sum)."""
    return float(np.sqrt(max(np.trace(np.asarray(cov)[:3, :3]), 0.0)))


def pose_error(estimate: Pose, truth: Pose) -> np.ndarray:
    """(position error, rotation error about the room axes) of `estimate` against `truth`."""
    import cv2

    turn = estimate.rotation.T @ truth.rotation      # camera-to-room(est) . room-to-camera(true)
    rvec, _ = cv2.Rodrigues(turn)
    return np.concatenate([np.asarray(estimate.position) - np.asarray(truth.position), rvec.reshape(3)])


def normalised_errors(cov: np.ndarray, estimate: Pose, truth: Pose) -> dict:
    """error^T cov^-1 error per degree of freedom: all six, and the position's three (mean 1 when
    the covariance is honest)."""
    err = pose_error(estimate, truth)
    pos = np.asarray(cov)[:3, :3]
    return {"nees": float(err @ np.linalg.solve(cov, err)) / 6,
            "nees_position": float(err[:3] @ np.linalg.solve(pos, err[:3])) / 3}
