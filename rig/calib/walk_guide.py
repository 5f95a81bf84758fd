"""Where the rig should stand next on a commissioning walk (no I/O).

From what the frames so far tell (each luminaire's position and how well it is known, the floor
positions the frames were taken from), `next_spot` picks a floor position and heading for the next
frame: one that sees the least-pinned luminaire together with a well-pinned neighbour (so the new
frame links to what is known), as many other loose luminaires as fit, from a spot the walk has not
stood on yet (a new viewpoint narrows a luminaire's uncertainty more than a repeat of an old one).

Candidates are a grid of floor positions around the pair's midpoint, at headings every 15°; each
is judged by projecting the luminaires through the camera model at the camera height, so the
camera's field of view, its distortion and the ceiling height all count.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rig.model.camera import CameraModel
from rig.model.pose import Pose

HEADING_STEP_DEG = 15.0
GRID_STEPS = 4             # candidate positions each side of the midpoint, per axis
EDGE_MARGIN_PX = 8.0       # a luminaire this near the border might be cut by it on the real rig
DOUBT_CAP_M = 0.2          # a luminaire's position doubt kept clear of the border (a rough room's guess, at most)
NOVELTY_WEIGHT = 1.5       # one fresh viewpoint (a footprint from every earlier frame) is worth this many luminaires


@dataclass(frozen=True)
class NextSpot:
    """The next place to take a frame from: the rig's floor position and heading (the servo's),
    room frame; the luminaire it is chosen for, the pinned neighbour that links it, and all the
    luminaires a frame there sees."""
    x_m: float
    y_m: float
    heading_deg: float
    target: str
    partner: str | None
    in_view: tuple[str, ...]

    def describe(self) -> str:
        return f"go to x {self.x_m:.2f} y {self.y_m:.2f} m, heading {self.heading_deg:.0f}°"


def next_spot(ids: list[str], positions_m: np.ndarray, sigmas_m: np.ndarray, frames_xy: np.ndarray,
              camera: CameraModel, camera_height_m: float, pinned_m: float,
              diameter_m: float = 0.15) -> NextSpot | None:
    """The next spot for a frame, or None when every luminaire is pinned to `pinned_m`.

    `sigmas_m`: each luminaire's worst-direction sigma (inf for one never seen); `frames_xy`: the
    floor positions of the frames so far, (F, 2), possibly empty."""
    positions_m, sigmas_m = np.asarray(positions_m, float), np.asarray(sigmas_m, float)
    loose = sigmas_m > pinned_m
    if not loose.any():
        return None
    target = int(np.argmax(np.where(loose, sigmas_m, -1.0)))
    partner = _partner(positions_m, loose, target)
    reach = _footprint_half_m(camera, positions_m[:, 2].mean() - camera_height_m)
    centre = positions_m[target, :2] if partner is None else (positions_m[target, :2] + positions_m[partner, :2]) / 2
    spots, headings = _candidates(centre, reach)
    doubt = np.minimum(sigmas_m, DOUBT_CAP_M)
    seen = _in_view(positions_m, doubt, spots, headings, camera, camera_height_m, diameter_m)   # (S, H, L)
    score = _score(seen, loose, spots, np.asarray(frames_xy, float).reshape(-1, 2), reach)
    must = seen[:, :, target] & (seen[:, :, partner] if partner is not None else True)
    if not must.any():
        must = seen[:, :, target]
    score = np.where(must, score, -np.inf)
    s, h = (int(i) for i in np.unravel_index(int(np.argmax(score)), score.shape))
    if not np.isfinite(score[s, h]):       # nothing frames the target whole: stand right under it
        s, h = int(np.argmin(np.linalg.norm(spots - positions_m[target, :2], axis=1))), 0
    return NextSpot(float(spots[s, 0]), float(spots[s, 1]), float(headings[h]), ids[target],
                    ids[partner] if partner is not None else None,
                    tuple(ids[i] for i in np.flatnonzero(seen[s, h])))


def _partner(positions_m: np.ndarray, loose: np.ndarray, target: int) -> int | None:
    """The pinned luminaire nearest the target; with none pinned yet, its nearest neighbour."""
    distance = np.linalg.norm(positions_m[:, :2] - positions_m[target, :2], axis=1)
    distance[target] = np.inf
    if (~loose).any():
        distance = np.where(loose, np.inf, distance)
    return int(np.argmin(distance)) if np.isfinite(distance).any() else None


def _footprint_half_m(camera: CameraModel, depth_m: float) -> float:
    """Half the shorter side of the ceiling patch the camera sees from `depth_m` below it."""
    return float(depth_m * min(camera.width / camera.matrix[0, 0], camera.height / camera.matrix[1, 1]) / 2)


def _candidates(centre: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.linspace(-reach, reach, 2 * GRID_STEPS + 1)
    grid = np.array([(centre[0] + dx, centre[1] + dy) for dx in offsets for dy in offsets])
    return grid, np.arange(0.0, 360.0, HEADING_STEP_DEG)


def _in_view(positions_m, doubt_m, spots, headings, camera: CameraModel, camera_height_m: float, diameter_m: float):
    """(S, H, L): luminaire l wholly inside the frame taken at spot s, heading h (a level mount),
    wherever within its doubt it really is."""
    rotations = np.array([Pose.upward([0, 0, 0], float(h)).rotation for h in headings])       # (H, 3, 3)
    rel = positions_m[None, :, :] - np.c_[spots, np.full(len(spots), camera_height_m)][:, None, :]  # (S, L, 3)
    cam = np.einsum("hij,slj->shli", rotations, rel)                                              # (S, H, L, 3)
    flat = cam.reshape(-1, 1, 3)
    px, _ = cv2.projectPoints(flat, np.zeros(3), np.zeros(3), camera.matrix, camera.distortion)
    px = px.reshape(cam.shape[:-1] + (2,))
    depth = cam[..., 2]
    radius = (diameter_m / 2 + doubt_m) * camera.matrix[0, 0] / np.maximum(depth, 1e-6) + EDGE_MARGIN_PX
    return ((depth > 0) & (px[..., 0] >= radius) & (px[..., 1] >= radius)
            & (px[..., 0] <= camera.width - radius) & (px[..., 1] <= camera.height - radius))


def _score(seen: np.ndarray, loose: np.ndarray, spots: np.ndarray, frames_xy: np.ndarray, reach: float):
    """Loose luminaires in view, a pinned one to link through, and how far from every earlier frame."""
    gain = seen[..., loose].sum(axis=-1) + seen[..., ~loose].any(axis=-1)
    if not len(frames_xy):
        return gain.astype(float)
    nearest = np.linalg.norm(spots[:, None, :] - frames_xy[None, :, :], axis=2).min(axis=1)
    return gain + NOVELTY_WEIGHT * np.minimum(nearest / reach, 1.0)[:, None]
