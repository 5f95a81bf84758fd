"""Self-survey: every luminaire's position from frames taken wherever the rig stood (no I/O).

The luminaires are named in each frame by their blink frequencies, so a walk under the ceiling
gives named image centres from unknown floor positions at unknown headings. A bundle adjustment
then finds every luminaire's 3D position and every frame's pose together.

What fixes what (the gauge):
- the camera's height above the floor (a constant of the rig, every frame's z held to it within
  its sigma) fixes the floor and the vertical;
- the scale is NOT fixed by the camera height: frames all at one height see exactly the same
  images of a ceiling scaled about the camera plane (luminaires twice as far up and twice as far
  apart). One length fixes it: the luminaires' height above the floor measured once
  (`HeightReference`, a laser distance meter), or frames at known floor points;
- the origin and the direction of x are the user's choice: two named luminaires (origin, x axis)
  or a rigid fit (x, y and turn) to a rough room file.

Steps: each frame is placed in 2D from its luminaires (level mount, known heights), frames are
chained through the luminaires they share (2D Kabsch on two or more shared ones), groups that no
frame links are refused by name; then one robust joint adjustment (scipy least_squares, sparse
Jacobian, soft-L1), sightings off by more than OUTLIER_PX dropped and reported (wrong IDs), a
plain pass for the covariance, and the frame defined. Heights are estimated per luminaire.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from itertools import combinations

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csr_matrix, identity
from scipy.sparse.linalg import spsolve
from scipy.spatial.transform import Rotation

from rig.calib.survey import OUTLIER_PX, PIXEL_SIGMA, ROBUST_SCALE, Sighting
from rig.calib.walk_guide import NextSpot, next_spot
from rig.errors import RigError
from rig.model.camera import CameraModel
from rig.model.pose import Pose
from rig.model.room import Room

log = logging.getLogger("rig.calib")

GAUGE_SIGMA_M = 0.1        # a weak pull of each luminaire's x, y to its start: holds the free x, y, turn
LINK_TOLERANCE_M = 0.05    # shared luminaires agreeing within this, plus LINK_TOLERANCE_SHARE of their
LINK_TOLERANCE_SHARE = 0.1  # offset from the camera (the start assumes the heights), chain a frame
ROUGH_LIMIT_M = 0.9        # a first sighting this far from the rough room's guess is taken for a wrong ID
MAX_SIGMA_M = 0.05         # a luminaire known worse than this along some direction is undetermined
FIRST_ROBUST_SCALE = 40.0  # in sigmas (20 px): the first pass's robust scale, while the start is rough
MOSTLY_WRONG = 0.5         # a frame with more of its sightings outlying than this is dropped
_UNDISTORT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)


class SelfSurveyError(RigError):
    """The frames cannot determine the room: why, in words."""


@dataclass
class WalkFrame:
    """One frame of the walk: what it saw, and its floor point where one was measured."""
    name: str
    sightings: list[Sighting]
    image_size: tuple[int, int] | None = None      # (w, h) of the image the centres are in
    known_position_m: np.ndarray | None = None     # optical centre at a known floor point
    known_sigma_m: float = 0.003
    sigmas_px: list[float] | None = None           # each sighting's centre noise (the Locator's), if known


@dataclass(frozen=True)
class HeightReference:
    """A measured height above the floor: of one luminaire (led_id) or of them all on average."""
    height_m: float
    led_id: str | None = None
    sigma_m: float = 0.002

    def describe(self) -> str:
        what = self.led_id or "the luminaires (mean)"
        return f"{what} {self.height_m:.4f} m above the floor (±{1000 * self.sigma_m:g} mm)"


@dataclass
class SolveOptions:
    camera_height_m: float
    camera_height_sigma_m: float = 0.002
    tilt_sigma_deg: float = 1.0        # the level mount: how far a frame's camera may lean
    heights: tuple[HeightReference, ...] = ()
    origin: str | None = None          # this luminaire at x = y = 0 ...
    x_axis: str | None = None          # ... and this one on the +x axis; None: aligned to the rough room
    outlier_px: float = OUTLIER_PX
    max_sigma_m: float = MAX_SIGMA_M


@dataclass
class SolvedLed:
    id: str
    position_m: np.ndarray
    sigma_m: np.ndarray              # 1-sigma per axis (x, y, z) in the defined frame
    frames: int                      # frames whose sightings of it were used


@dataclass
class FrameReport:
    name: str
    used: bool
    reason: str = ""                 # why it was dropped
    rms_px: float = float("nan")
    position_m: np.ndarray | None = None
    heading_deg: float = float("nan")
    leds: list[str] = field(default_factory=list)       # the luminaires it linked
    outliers: list[str] = field(default_factory=list)   # its sightings left out (wrong IDs?)


@dataclass
class Outlier:
    frame: str
    led_id: str
    error_px: float


@dataclass
class SelfSurvey:
    leds: list[SolvedLed]
    frames: list[FrameReport]
    outliers: list[Outlier]
    rms_px: float
    frame_definition: str
    scale: str
    covariance: np.ndarray           # (3L, 3L) of the luminaires' positions, defined frame

    @property
    def used_frames(self) -> list[FrameReport]:
        return [f for f in self.frames if f.used]

    @property
    def dropped_frames(self) -> list[FrameReport]:
        return [f for f in self.frames if not f.used]

    @property
    def positions(self) -> np.ndarray:
        return np.array([led.position_m for led in self.leds])


# --- observations ---------------------------------------------------------------------------

@dataclass
class _Observed:
    frame: int
    led: int
    ideal: np.ndarray                # undistorted normalised coordinates
    sigma_px: float = float("nan")   # its centre's noise as measured, where known


def _normalised(frames: list[WalkFrame], camera: CameraModel, index: dict[str, int]):
    """Each frame's sightings of the room's luminaires, undistorted; frames with fewer than two
    are reported and left out."""
    kept: list[WalkFrame] = []
    reports: dict[str, FrameReport] = {}
    observed: list[_Observed] = []
    for frame in frames:
        sigmas = frame.sigmas_px or [float("nan")] * len(frame.sightings)
        known = [(s, sd) for s, sd in zip(frame.sightings, sigmas) if s.led_id in index]
        if len(known) < 2:
            reports[frame.name] = FrameReport(frame.name, False, f"saw {len(known)} luminaire(s) of the room file; "
                                                                 "two or more are needed")
            continue
        cam = camera if frame.image_size in (None, camera.size) else camera.scaled_to(*frame.image_size)
        px = np.array([s.center_px for s, _ in known], np.float64).reshape(-1, 1, 2)
        ideal = cv2.undistortPoints(px, cam.matrix, cam.distortion, R=np.eye(3), P=np.eye(3),
                                    criteria=_UNDISTORT).reshape(-1, 2)
        k = len(kept)
        kept.append(frame)
        observed += [_Observed(k, index[s.led_id], xy, sd) for (s, sd), xy in zip(known, ideal)]
    return kept, reports, observed


# --- the start: frames placed in 2D and chained -------------------------------------------------

def _kabsch_2d(local: np.ndarray, room: np.ndarray) -> tuple[np.ndarray, float]:
    """(translation, angle) best mapping local 2D points onto room points."""
    lc, rc = local.mean(axis=0), room.mean(axis=0)
    h = (local - lc).T @ (room - rc)
    angle = float(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))
    rot = _rot2(angle)
    return rc - rot @ lc, angle


def _rot2(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _chain(frames, observed, rough_xy: np.ndarray, depth_m: np.ndarray):
    """Place frames in 2D one at a time, each on luminaires already placed that it shares (two or
    more agreeing, within LINK_TOLERANCE_M and a share of their offset). A luminaire is first
    leaned on once two frames agree where it is: one placed by a single sighting may be a wrong
    ID. Once three luminaires are confirmed, a sighting that puts a luminaire more than
    ROUGH_LIMIT_M from where the rough room file (fitted onto them) says is not taken: a wrong ID
    seen first would place its luminaire a spacing or more away. Returns the groups: each a dict
    with the frames' (centre, heading) and the luminaires' 2D positions."""
    by_frame: dict[int, dict[int, np.ndarray | None]] = {}
    for ob in observed:
        # the frame's own luminaire offsets, level camera: (Z - H) times the ideal coordinates;
        # an ID seen twice in one frame (a reflection, a wrong ID) links nothing
        entry = by_frame.setdefault(ob.frame, {})
        entry[ob.led] = None if ob.led in entry else depth_m[ob.led] * ob.ideal
    local = {k: {led: q for led, q in v.items() if q is not None} for k, v in by_frame.items()}
    waiting = {k for k, v in local.items() if len(v) >= 2}
    groups = []
    # the order of trust: three confirmed luminaires, two, then two of any
    stages = ((3, True), (2, True), (2, False))
    while waiting:
        seed = max(waiting, key=lambda k: (len(local[k]), -k))
        placed_frames = {seed: (np.zeros(2), 0.0)}
        places = {led: [q.copy(), q.copy()] for led, q in local[seed].items()}   # the seed vouches
        waiting.discard(seed)
        stage, refined = 0, False
        while True:
            need, confirmed_only = stages[stage]
            anchors = {led: _place(xy) for led, xy in places.items()
                       if (_confirmed(xy) if confirmed_only else _undisputed(xy))}
            expected = _rough_in_chain(places, rough_xy)
            grew = False
            for k in sorted(waiting, key=lambda k: -len(set(local[k]) & set(anchors))):
                link = _link(local[k], anchors, need)
                if link is None:
                    continue
                t, angle, disagree = link
                for led, q in local[k].items():
                    xy = t + _rot2(angle) @ q
                    if led not in disagree and (expected is None or np.linalg.norm(xy - expected[led]) <= ROUGH_LIMIT_M):
                        places.setdefault(led, []).append(xy)
                placed_frames[k] = (t, angle)
                waiting.discard(k)
                grew = True
            if grew:
                stage, refined = 0, False
            elif not refined:
                # stuck: the chain's drift, not a gap, may keep the rest from agreeing: all placed
                # frames adjusted at once in 2D, then the rest tried again
                placed_frames, places, _ = _adjust_2d(placed_frames, local, places, seed)
                refined = True
            elif stage + 1 < len(stages):
                stage, refined = stage + 1, False
            else:
                break
        placed_frames, places, suspect = _adjust_2d(placed_frames, local, places, seed)
        # the sightings the 2D start could not fit (a wrong ID, most often) sit out the first passes
        suspect |= {(k, led) for k in placed_frames for led in local[k]
                    if led not in places or not _close(placed_frames[k], local[k][led], places[led])}
        groups.append({"frames": placed_frames, "leds": {led: _place(xy) for led, xy in places.items()},
                       "suspect": suspect})
    return groups


def _rough_in_chain(places: dict, rough_xy: np.ndarray) -> np.ndarray | None:
    """Where the rough room puts each luminaire in the chain's frame (fitted robustly onto the
    confirmed ones), or None before three are confirmed."""
    confirmed = [led for led, xy in places.items() if _confirmed(xy)]
    if len(confirmed) < 3:
        return None
    chain = np.array([_place(places[led]) for led in confirmed])
    rough = rough_xy[confirmed]
    use = np.ones(len(confirmed), bool)
    for _ in range(3):
        t, angle = _kabsch_2d(rough[use], chain[use])
        misfit = np.linalg.norm(rough @ _rot2(angle).T + t - chain, axis=1)
        keep = misfit <= max(0.05, 3 * float(np.median(misfit)))
        if keep.sum() < 3 or np.array_equal(keep, use):
            break
        use = keep
    return rough_xy @ _rot2(angle).T + t


def _close(pose, q: np.ndarray, estimates: list) -> bool:
    t, angle = pose
    limit = LINK_TOLERANCE_M + LINK_TOLERANCE_SHARE * np.linalg.norm(q)
    return bool(np.linalg.norm(t + _rot2(angle) @ q - _place(estimates)) <= limit)


def _cluster(estimates: list) -> np.ndarray:
    """The estimates that agree with the most others (within LINK_TOLERANCE_M): a luminaire
    placed once from a wrong ID sits apart from where the rest put it."""
    points = np.array(estimates)
    close = np.linalg.norm(points[:, None] - points[None], axis=2) <= LINK_TOLERANCE_M
    return points[close[int(np.argmax(close.sum(axis=1)))]]


def _place(estimates: list) -> np.ndarray:
    return _cluster(estimates).mean(axis=0)


def _confirmed(estimates: list) -> bool:
    """Two or more frames agree where the luminaire is."""
    return len(_cluster(estimates)) >= 2


def _undisputed(estimates: list) -> bool:
    """Placed once, or confirmed: not two frames that disagree and none that settles it."""
    return len(estimates) == 1 or _confirmed(estimates)


def _adjust_2d(placed_frames: dict, local: dict, places: dict, seed: int, rounds: int = 6):
    """All placed frames and their luminaires in 2D at once: each frame a turn and shift, linear
    least squares in (cos, sin, shift) with the scale held at 1 about the last solution and the
    seed frame holding the gauge, reweighted (Cauchy, at the link tolerance) so that a wrong ID
    pulls neither its frame nor its luminaire. Returns the frames' poses, the luminaires'
    estimates and the sightings that stay off by more than the tolerance."""
    frames = sorted(placed_frames)
    leds = sorted(places)
    f_col = {k: 4 * n for n, k in enumerate(frames)}
    l_col = {led: 4 * len(frames) + 2 * n for n, led in enumerate(leds)}
    pairs = [(k, led) for k in frames for led in local[k] if led in places]
    limit = LINK_TOLERANCE_M + LINK_TOLERANCE_SHARE * np.array([np.linalg.norm(local[k][led]) for k, led in pairs])
    # a faint pull to where the chain put everything keeps what loses all its sightings in place
    x = np.concatenate([np.r_[np.cos(placed_frames[k][1]), np.sin(placed_frames[k][1]), placed_frames[k][0]]
                        for k in frames] + [_place(places[led]) for led in leds])
    weights = np.array([1.0 if _close(placed_frames[k], local[k][led], places[led]) else 0.01 for k, led in pairs])
    for _ in range(rounds):
        x = _solve_2d(x, pairs, weights, local, f_col, l_col, seed, frames)
        misfit = np.array([np.linalg.norm(_similarity(x[f_col[k]:f_col[k] + 4], local[k][led])
                                          - x[l_col[led]:l_col[led] + 2]) for k, led in pairs])
        weights = 1.0 / (1.0 + (misfit / limit) ** 2)
    keep = misfit <= limit
    poses = {k: (x[f_col[k] + 2:f_col[k] + 4], float(np.arctan2(x[f_col[k] + 1], x[f_col[k]]))) for k in frames}
    kept: dict[int, list] = {}
    for (k, led), ok in zip(pairs, keep):
        if ok:
            kept.setdefault(led, []).append(_similarity(x[f_col[k]:f_col[k] + 4], local[k][led]))
    rejected = {pair for pair, ok in zip(pairs, keep) if not ok}
    return poses, {led: kept.get(led, [x[l_col[led]:l_col[led] + 2]]) for led in leds}, rejected


def _solve_2d(x0, pairs, weights, local, f_col, l_col, seed, frames) -> np.ndarray:
    """One weighted linear solve of _adjust_2d about x0."""
    rows, cols, vals = [], [], []
    for j, ((k, led), w) in enumerate(zip(pairs, np.sqrt(weights))):
        (qx, qy), c, lc = local[k][led], f_col[k], l_col[led]
        # x = a qx - b qy + tx - X = 0 ; y = b qx + a qy + ty - Y = 0
        rows += [2 * j] * 4 + [2 * j + 1] * 4
        cols += [c, c + 1, c + 2, lc, c, c + 1, c + 3, lc + 1]
        vals += [w * v for v in (qx, -qy, 1.0, -1.0, qy, qx, 1.0, -1.0)]
    n = 2 * len(pairs)
    c = f_col[seed]
    rows += [n, n + 1, n + 2, n + 3]          # the seed frame holds the gauge
    cols += [c, c + 1, c + 2, c + 3]
    vals += [1e3] * 4
    rhs = np.zeros(n + 4 + len(frames))
    rhs[n] = 1e3
    for m, k in enumerate(frames):            # each frame's scale held at 1 (linearised)
        a0, b0 = x0[f_col[k]:f_col[k] + 2] / np.hypot(*x0[f_col[k]:f_col[k] + 2])
        rows += [n + 4 + m] * 2
        cols += [f_col[k], f_col[k] + 1]
        vals += [10 * a0, 10 * b0]
        rhs[n + 4 + m] = 10.0
    a = coo_matrix((vals, (rows, cols)), shape=(len(rhs), len(x0))).tocsr()
    faint = 1e-3 * identity(len(x0), format="csr")
    return spsolve((a.T @ a + faint.T @ faint).tocsc(), a.T @ rhs + faint.T @ (faint @ x0))


def _similarity(params: np.ndarray, q: np.ndarray) -> np.ndarray:
    a, b, tx, ty = params
    return np.array([a * q[0] - b * q[1] + tx, b * q[0] + a * q[1] + ty])


def _link(frame_local: dict, anchors: dict, need: int = 2):
    """The frame's 2D pose on the luminaires placed so far and the shared ones it rests on, or
    None when fewer than two of them agree. The pair that most others agree with wins (a wrong
    ID among them is left out)."""
    shared = [led for led in frame_local if led in anchors]
    if len(shared) < need:
        return None
    local = np.array([frame_local[led] for led in shared])
    room = np.array([anchors[led] for led in shared])
    best = None
    for pair in combinations(range(len(shared)), 2):
        t, angle = _kabsch_2d(local[list(pair)], room[list(pair)])
        limit = LINK_TOLERANCE_M + LINK_TOLERANCE_SHARE * np.linalg.norm(local, axis=1)
        agree = np.linalg.norm(local @ _rot2(angle).T + t - room, axis=1) <= limit
        if agree.sum() >= need and (best is None or agree.sum() > best.sum()):
            best = agree
    if best is None:
        return None
    t, angle = _kabsch_2d(local[best], room[best])
    return t, angle, {led for led, ok in zip(shared, best) if not ok}


# --- the adjustment --------------------------------------------------------------------------

@dataclass
class _Problem:
    frame_index: np.ndarray          # per observation
    led_index: np.ndarray
    ideal: np.ndarray                # (M, 2)
    rotations0: np.ndarray           # (F, 3, 3) room -> camera at the start
    gauge_xy: np.ndarray             # (L, 2): the weak pull's anchor
    camera_height: float
    camera_height_sigma: float
    tilt_sigma: float                # rad: the level mount, give or take the floor
    known: list                      # (frame, position, sigma)
    heights: list                    # (led index or None, height, sigma)
    focal: np.ndarray
    pixel_sigma: float = PIXEL_SIGMA  # each centre coordinate's noise: assumed, then measured
    relative: np.ndarray | None = None   # (M,) each centre's noise relative to the others (1: alike)

    @property
    def n_leds(self) -> int:
        return len(self.gauge_xy)

    @property
    def n_frames(self) -> int:
        return len(self.rotations0)

    def with_observations(self, keep: np.ndarray) -> "_Problem":
        return replace(self, frame_index=self.frame_index[keep], led_index=self.led_index[keep],
                       ideal=self.ideal[keep], relative=None if self.relative is None else self.relative[keep])

    @property
    def centre_sigma(self) -> np.ndarray:
        """(M, 1) each centre coordinate's noise, pixels."""
        rel = np.ones(len(self.ideal)) if self.relative is None else self.relative
        return (self.pixel_sigma * rel)[:, None]

    def unpack(self, x: np.ndarray):
        n, f = 3 * self.n_leds, self.n_frames
        leds = x[:n].reshape(-1, 3)
        rotations = Rotation.from_rotvec(x[n:n + 3 * f].reshape(-1, 3)).as_matrix() @ self.rotations0
        centres = x[n + 3 * f:].reshape(-1, 3)
        return leds, rotations, centres

    def _in_camera(self, x: np.ndarray):
        leds, rotations, centres = self.unpack(x)
        cam = np.einsum("nij,nj->ni", rotations[self.frame_index], leds[self.led_index] - centres[self.frame_index])
        cam[:, 2] = np.where(cam[:, 2] > 1e-6, cam[:, 2], 1e-6)
        return cam, leds, rotations, centres

    def reprojection(self, x: np.ndarray) -> np.ndarray:
        """(M, 2) image errors in pixels."""
        cam = self._in_camera(x)[0]
        return (cam[:, :2] / cam[:, 2:] - self.ideal) * self.focal

    def residuals(self, x: np.ndarray) -> np.ndarray:
        cam, leds, rotations, centres = self._in_camera(x)
        parts = [((cam[:, :2] / cam[:, 2:] - self.ideal) * self.focal / self.centre_sigma).ravel(),
                 (centres[:, 2] - self.camera_height) / self.camera_height_sigma,
                 (rotations[:, 2, :2] / self.tilt_sigma).ravel(),    # the optical axis' lean
                 ((leds[:, :2] - self.gauge_xy) / GAUGE_SIGMA_M).ravel()]
        parts += [(centres[k] - p) / s for k, p, s in self.known]
        parts += [np.atleast_1d((leds[:, 2].mean() if i is None else leds[i, 2]) - h) / s for i, h, s in self.heights]
        return np.concatenate(parts)

    def jacobian(self, x: np.ndarray) -> csr_matrix:
        """The residuals' Jacobian, analytic and sparse (each image coordinate: 9 unknowns)."""
        cam, leds, rotations, centres = self._in_camera(x)
        n_led, f, m = 3 * self.n_leds, self.n_frames, len(self.ideal)
        rot_col, pos_col = n_led, n_led + 3 * f
        w = x[n_led:n_led + 3 * f].reshape(-1, 3)
        left = _left_jacobians(w)                                   # d rotation / d rotvec
        inv_z = 1.0 / cam[:, 2]
        d_proj = np.zeros((m, 2, 3))                                # d (u, v) / d p, pixels
        d_proj[:, 0, 0] = inv_z
        d_proj[:, 1, 1] = inv_z
        d_proj[:, :, 2] = -cam[:, :2] * inv_z[:, None] ** 2
        d_proj *= self.focal[None, :, None] / self.centre_sigma[:, :, None]
        rot = rotations[self.frame_index]
        d_led = d_proj @ rot
        d_rot = -d_proj @ _skew(cam) @ left[self.frame_index]
        rows, cols, vals = [], [], []

        def add(r, c, v):
            rows.append(np.asarray(r).ravel())
            cols.append(np.asarray(c).ravel())
            vals.append(np.asarray(v, float).ravel())
        obs_rows = np.repeat((2 * np.arange(m)[:, None] + np.arange(2))[:, :, None], 3, axis=2)
        three = np.arange(3)
        for block, base, index in ((d_led, 0, self.led_index), (d_rot, rot_col, self.frame_index),
                                   (-d_led, pos_col, self.frame_index)):
            add(obs_rows, np.broadcast_to((base + 3 * index[:, None] + three)[:, None, :], (m, 2, 3)), block)
        row = 2 * m
        add(row + np.arange(f), pos_col + 3 * np.arange(f) + 2, np.full(f, 1 / self.camera_height_sigma))
        row += f
        # the optical axis' x, y (rotation's third row): d/da = (R[1,:2], -R[0,:2], 0), a = J_l dw
        d_axis = np.zeros((f, 2, 3))
        d_axis[:, :, 0] = rotations[:, 1, :2]
        d_axis[:, :, 1] = -rotations[:, 0, :2]
        d_axis = d_axis @ left / self.tilt_sigma
        add(np.repeat((row + 2 * np.arange(f)[:, None] + np.arange(2))[:, :, None], 3, axis=2),
            np.broadcast_to((rot_col + 3 * np.arange(f)[:, None] + three)[:, None, :], (f, 2, 3)), d_axis)
        row += 2 * f
        led_xy = (3 * np.arange(self.n_leds)[:, None] + np.arange(2)).ravel()
        add(row + np.arange(len(led_xy)), led_xy, np.full(len(led_xy), 1 / GAUGE_SIGMA_M))
        row += len(led_xy)
        for k, _, sigma in self.known:
            add(row + three, pos_col + 3 * k + three, np.full(3, 1 / sigma))
            row += 3
        for i, _, sigma in self.heights:
            z_cols = 3 * np.arange(self.n_leds) + 2 if i is None else np.array([3 * i + 2])
            add(np.full(len(z_cols), row), z_cols, np.full(len(z_cols), 1 / (sigma * len(z_cols))))
            row += 1
        return coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(row, n_led + 6 * f)).tocsr()


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def _left_jacobians(w: np.ndarray) -> np.ndarray:
    """SO(3)'s left Jacobian at each rotation vector: Exp(w + d) = Exp(J d) Exp(w) to first order."""
    theta = np.linalg.norm(w, axis=1)[:, None, None]
    small = theta < 1e-8
    t = np.where(small, 1.0, theta)
    k = _skew(w)
    a = np.where(small, 0.5, (1 - np.cos(t)) / t ** 2)
    b = np.where(small, 1 / 6, (t - np.sin(t)) / t ** 3)
    return np.eye(3) + a * k + b * (k @ k)


def _fit(problem: _Problem, start: np.ndarray, loss: str, f_scale: float = ROBUST_SCALE):
    # x_scale: a centimetre, or a hundredth of a radian, is a typical correction from the start;
    # past a relative gain of 1e-7 the steps only crawl along the weakly held x, y and turn
    return least_squares(problem.residuals, start, jac=problem.jacobian, method="trf", loss=loss,
                         f_scale=f_scale, x_scale=0.01, xtol=1e-7, ftol=1e-7, max_nfev=100)


def _measured_pixel_sigma(problem: _Problem, x: np.ndarray) -> float:
    """The centres' noise as the fit's residuals show it (per coordinate, px): the residuals'
    sum of squares over their degrees of freedom, each prior taking up the one it pins."""
    unknowns = 3 * problem.n_leds + 6 * problem.n_frames - 3          # x, y and the turn: the pull's
    pinned = 3 * problem.n_frames + 3 * len(problem.known) + len(problem.heights)   # height, lean
    dof = 2 * len(problem.ideal) - (unknowns - pinned)
    if dof < 5:
        return problem.pixel_sigma
    rel = np.ones(len(problem.ideal)) if problem.relative is None else problem.relative
    return max(float(np.sqrt(np.sum((problem.reprojection(x) / rel[:, None]) ** 2) / dof)), 0.01)


def _covariance(fit) -> np.ndarray:
    """Parameter covariance from the Jacobian at the solution (the rows already weighted by
    the measured centre noise and the priors' sigmas)."""
    jac = fit.jac.toarray() if hasattr(fit.jac, "toarray") else np.asarray(fit.jac)
    return np.linalg.pinv(jac.T @ jac)


# --- the frame --------------------------------------------------------------------------------

def rigid_xy_fit(moving: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, float]:
    """(translation, angle) of the turn about z and shift in x, y that best maps moving's x, y
    onto target's (least squares; z untouched)."""
    return _kabsch_2d(moving[:, :2], target[:, :2])


def apply_xy(points: np.ndarray, t: np.ndarray, angle: float) -> np.ndarray:
    out = points.copy()
    out[:, :2] = points[:, :2] @ _rot2(angle).T + t
    return out


def align_to(estimates: np.ndarray, target: np.ndarray, use: np.ndarray | None = None) -> np.ndarray:
    """The estimates turned and shifted in x, y onto `target` (least squares over `use`)."""
    use = np.ones(len(estimates), bool) if use is None else use
    t, angle = rigid_xy_fit(estimates[use], target[use])
    return apply_xy(estimates, t, angle)


def _robust_alignment(estimates: np.ndarray, rough: np.ndarray) -> np.ndarray:
    """The luminaires that a rough room agrees with (within 3x the median misfit, 5 cm at
    least): a sketch that misplaces one luminaire badly does not turn the whole room."""
    use = np.ones(len(estimates), bool)
    for _ in range(4):
        misfit = np.linalg.norm((align_to(estimates, rough, use) - rough)[:, :2], axis=1)
        keep = misfit <= max(0.05, 3 * float(np.median(misfit)))
        if keep.sum() < 2 or np.array_equal(keep, use):
            break
        use = keep
    return use


def define_frame(estimates: np.ndarray, ids: list[str], rough: np.ndarray, options: SolveOptions):
    """(motion, description): motion(luminaires) is the (translation, angle) in x, y that puts
    them in the user's frame, a smooth function of every estimate."""
    if options.origin:
        o, a = ids.index(options.origin), ids.index(str(options.x_axis))

        def by_leds(points):
            d = points[a, :2] - points[o, :2]
            angle = -float(np.arctan2(d[1], d[0]))
            return -_rot2(angle) @ points[o, :2], angle
        return by_leds, f"origin under {options.origin} (x = y = 0), +x toward {options.x_axis}, z up from the floor"
    use = _robust_alignment(estimates, rough)
    left = [i for i, ok in zip(ids, use) if not ok]

    def to_rough(points):
        return rigid_xy_fit(points[use], rough[use])
    note = f" ({', '.join(left)} left out: too far from where it says)" if left else ""
    return to_rough, f"aligned (x, y and turn) to the rough room file's luminaires{note}, z up from the floor"


def moved_by(motion):
    """The points of the luminaires, moved by the motion they define."""
    return lambda points: apply_xy(points, *motion(points))


def transformed_covariance(transform, estimates: np.ndarray, cov: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """The covariance of transform(estimates): its Jacobian by central differences (the frame's
    definition is a smooth function of every estimate; the free turn and shift drop out)."""
    base = estimates.ravel()
    jac = np.empty((base.size, base.size))
    for j in range(base.size):
        d = np.zeros_like(base)
        d[j] = step
        jac[:, j] = (transform((base + d).reshape(-1, 3)) - transform((base - d).reshape(-1, 3))).ravel() / (2 * step)
    return jac @ cov @ jac.T


# --- the whole solve --------------------------------------------------------------------------

def solve_self_survey(rough: Room, camera: CameraModel, frames: list[WalkFrame], options: SolveOptions) -> SelfSurvey:
    """Every luminaire of `rough` (IDs, frequencies; positions only a first guess) from `frames`."""
    room = rough.right_handed()
    ids = [led.id for led in room.leds]
    index = {led_id: i for i, led_id in enumerate(ids)}
    _check_options(options, index, frames)
    kept, reports, observed = _normalised(frames, camera, index)
    heights = [(None if h.led_id is None else index[h.led_id], h.height_m, h.sigma_m) for h in options.heights]
    depth = _start_depths(room, options) - options.camera_height_m
    groups = _chain(kept, observed, room.positions[:, :2], depth)
    _refuse_gaps(groups, ids)
    group = groups[0]
    for k in range(len(kept)):
        if k not in group["frames"]:
            reports[kept[k].name] = FrameReport(kept[k].name, False, "shares fewer than two luminaires that agree "
                                                                     "with the other frames")
    in_group = sorted(group["frames"])
    problem, start = _build(kept, in_group, observed, group, depth, room, camera, options, heights)
    suspect = np.array([(in_group[f], l) in group["suspect"] for f, l in zip(problem.frame_index, problem.led_index)])
    fit, problem, outliers, dropped = _adjust(problem, start, options.outlier_px, kept, in_group, ids, suspect)
    for k, why in dropped.items():
        reports[kept[k].name] = FrameReport(kept[k].name, False, why)
    leds, rotations, centres = problem.unpack(fit.x)
    cov = _covariance(fit)[: 3 * len(ids), : 3 * len(ids)]
    motion, definition = define_frame(leds, ids, room.positions, options)
    defined = moved_by(motion)(leds)
    cov = transformed_covariance(moved_by(motion), leds, cov)
    _refuse_undetermined(problem, defined, cov, ids, options.max_sigma_m)
    return _result(kept, in_group, problem, fit, defined, cov, rotations, centres, motion(leds),
                   ids, outliers, reports, frames, definition, options)


def _check_options(options: SolveOptions, index: dict, frames: list[WalkFrame]) -> None:
    for name, value in (("origin", options.origin), ("x axis", options.x_axis)):
        if value is not None and value not in index:
            raise SelfSurveyError(f"the {name} {value!r} is not a luminaire of the room file ({', '.join(index)})")
    if (options.origin is None) != (options.x_axis is None):
        raise SelfSurveyError("give the origin and the x axis together (two luminaires), or neither")
    if options.origin is not None and options.origin == options.x_axis:
        raise SelfSurveyError(f"the origin and the x axis are both {options.origin}: name two luminaires")
    for h in options.heights:
        if h.led_id is not None and h.led_id not in index:
            raise SelfSurveyError(f"height of {h.led_id!r}: not a luminaire of the room file")
    known = [f.known_position_m for f in frames if f.known_position_m is not None]
    spread = len(known) >= 2 and np.ptp(np.array(known)[:, :2], axis=0).max() > 0.1
    if not options.heights and not spread:
        raise SelfSurveyError("nothing fixes the scale: frames taken at one camera height see the same images of "
                              "a ceiling twice as high and twice as wide; measure the luminaires' height above the "
                              "floor once (a laser distance meter) and give it, or add frames at known floor points")


def _start_depths(room: Room, options: SolveOptions) -> np.ndarray:
    """Each luminaire's starting height: the measured ones, else the measured mean, else the
    rough file's."""
    z = room.positions[:, 2].copy()
    for h in options.heights:
        if h.led_id is None:
            z[:] = h.height_m
    for h in options.heights:
        if h.led_id is not None:
            z[[led.id for led in room.leds].index(h.led_id)] = h.height_m
    return z


def _refuse_gaps(groups, ids: list[str]) -> None:
    """Refuse groups of luminaires that no frame links to the first (naming them), and
    luminaires never seen or never linked. Frames of later groups whose luminaires all belong to
    the first are no gap: they are dropped (their sightings disagree)."""
    if not groups:
        raise SelfSurveyError("no frame saw two or more luminaires of the room file")
    first = set(groups[0]["leds"])
    apart: list[list[int]] = []
    for g in groups[1:]:
        extra = set(g["leds"]) - first
        if extra and not any(extra <= set(other) for other in apart):
            apart.append(sorted(g["leds"]))
    if apart:
        listed = "; ".join(f"group {k + 1}: {', '.join(n)}" for k, n in
                           enumerate([[ids[i] for i in sorted(first)]] + [[ids[i] for i in n] for n in apart]))
        raise SelfSurveyError(f"the frames do not connect every luminaire: {listed}; no frame sees two luminaires "
                              "of one group and two of another; take frames between them")
    missing = [led_id for i, led_id in enumerate(ids) if i not in first]
    if missing:
        raise SelfSurveyError(f"the frames do not place every luminaire of the room file: {', '.join(missing)} "
                              "never seen with two others that are placed; take frames that see them with their "
                              "neighbours")


def _build(kept, in_group, observed, group, depth, room, camera, options, heights):
    local = {k: n for n, k in enumerate(in_group)}
    obs = [ob for ob in observed if ob.frame in local]
    leds0 = np.column_stack([np.array([group["leds"][i] for i in range(len(room.leds))]),
                             depth + options.camera_height_m])
    rotations, centres = [], []
    for k in in_group:
        t, angle = group["frames"][k]
        rotations.append(Pose.upward([0, 0, 0], np.degrees(angle)).rotation)
        centres.append([t[0], t[1], options.camera_height_m])
    known = [(local[k], np.asarray(kept[k].known_position_m, float), kept[k].known_sigma_m)
             for k in in_group if kept[k].known_position_m is not None]
    if known:
        # frames at known points: the start moved onto them, so the pull holds the same place
        t, angle = rigid_xy_fit(np.array([centres[n] for n, _, _ in known]), np.array([p for _, p, _ in known]))
        leds0 = apply_xy(leds0, t, angle)
        centres = apply_xy(np.array(centres), t, angle)
        turn = Pose.upward([0, 0, 0], np.degrees(angle)).rotation
        rotations = [r @ turn for r in rotations]
    problem = _Problem(np.array([local[ob.frame] for ob in obs]), np.array([ob.led for ob in obs]),
                       np.array([ob.ideal for ob in obs]), np.array(rotations), leds0[:, :2].copy(),
                       options.camera_height_m, options.camera_height_sigma_m, np.radians(options.tilt_sigma_deg),
                       known, heights,
                       np.array([camera.fx, camera.fy]), relative=_relative_sigmas([ob.sigma_px for ob in obs]))
    start = np.concatenate([leds0.ravel(), np.zeros(3 * len(in_group)), np.asarray(centres, float).ravel()])
    return problem, start


def _relative_sigmas(sigmas: list[float]) -> np.ndarray | None:
    """Each centre's measured noise over the median's (the Locator's outline fits: a rougher rim
    or a shorter outline weighs less); None where none was measured. The scale itself is
    measured from the residuals (_measured_pixel_sigma)."""
    values = np.array(sigmas, float)
    known = np.isfinite(values) & (values > 0)
    if not known.any():
        return None
    rel = np.where(known, values, np.median(values[known])) / np.median(values[known])
    return np.clip(rel, 0.3, 10.0)


def _adjust(problem: _Problem, start, outlier_px: float, kept, in_group, ids, suspect: np.ndarray):
    """Robust passes, outlying sightings out (a frame mostly outlying goes whole), plain pass."""
    # From the start's errors (centimetres: tens of pixels) a tight robust scale would treat
    # every sighting as an outlier and crawl; a wide one first brings the geometry in.
    trusted = problem.with_observations(~suspect)
    robust = _fit(trusted, _fit(trusted, start, "soft_l1", FIRST_ROBUST_SCALE).x, "soft_l1")
    error = np.linalg.norm(problem.reprojection(robust.x), axis=1)        # every sighting, suspects too
    bad = error > outlier_px
    dropped = {}
    for n, k in enumerate(in_group):
        mine = problem.frame_index == n
        share = bad[mine].mean()
        if share > MOSTLY_WRONG:
            dropped[k] = f"{bad[mine].sum()} of {mine.sum()} sightings fit no common pose (moved, or wrong IDs?)"
            bad |= mine
    outliers = [Outlier(kept[in_group[problem.frame_index[j]]].name, ids[problem.led_index[j]], float(error[j]))
                for j in np.flatnonzero(bad) if in_group[problem.frame_index[j]] not in dropped]
    if outliers:
        log.info("%d sighting(s) off by more than %.1f px left out (wrong IDs?)", len(outliers), outlier_px)
    problem = problem.with_observations(~bad)
    # a frame left with fewer than two sightings only drifts: its pose rests on nothing
    counts = np.bincount(problem.frame_index, minlength=problem.n_frames)
    for n in map(int, np.flatnonzero(counts < 2)):
        dropped.setdefault(in_group[n], "fewer than two of its sightings fit the others")
    # the plain pass weighs the centres by the noise they show, so the priors keep their own weight
    problem.pixel_sigma = _measured_pixel_sigma(problem, robust.x)
    return _fit(problem, robust.x, "linear"), problem, outliers, dropped


def _refuse_undetermined(problem: _Problem, defined: np.ndarray, cov: np.ndarray, ids: list[str],
                         limit: float) -> None:
    frames_per_led = [len(set(problem.frame_index[problem.led_index == i])) for i in range(len(ids))]
    once = [ids[i] for i, n in enumerate(frames_per_led) if n < 2]
    if once:
        raise SelfSurveyError(f"seen from fewer than two places, so their heights are undetermined: {', '.join(once)}; "
                              "take frames that see them from elsewhere")
    vague = []
    for i, led_id in enumerate(ids):
        values, vectors = np.linalg.eigh(cov[3 * i:3 * i + 3, 3 * i:3 * i + 3])
        if np.sqrt(max(values[-1], 0)) > limit:
            d = vectors[:, -1] * np.sign(vectors[np.argmax(np.abs(vectors[:, -1])), -1])
            vague.append(f"{led_id} (±{100 * np.sqrt(values[-1]):.0f} cm along "
                         f"[{', '.join(f'{v:.2f}' for v in d)}])")
    if vague:
        raise SelfSurveyError(f"the geometry leaves a direction undetermined for {', '.join(vague)}: take frames "
                              "that see those luminaires from further to each side")


def _result(kept, in_group, problem, fit, defined, cov, rotations, centres, motion, ids,
            outliers, reports, frames, definition, options) -> SelfSurvey:
    sigma = np.sqrt(np.maximum(np.diag(cov), 0)).reshape(-1, 3)
    error = np.linalg.norm(problem.reprojection(fit.x), axis=1)
    solved = [SolvedLed(led_id, defined[i], sigma[i], len(set(problem.frame_index[problem.led_index == i])))
              for i, led_id in enumerate(ids)]
    # the frames' centres and headings go through the same definition as the luminaires
    placed, ahead = apply_xy(centres, *motion), apply_xy(centres + rotations[:, 0, :], *motion)
    dropped_names = {r for r, rep in reports.items() if not rep.used}
    bad_by_frame: dict[str, list[str]] = {}
    for o in outliers:
        bad_by_frame.setdefault(o.frame, []).append(o.led_id)
    for n, k in enumerate(in_group):
        name = kept[k].name
        if name in dropped_names:
            continue
        mine = problem.frame_index == n
        d = ahead[n] - placed[n]
        reports[name] = FrameReport(name, True, "", float(np.sqrt(np.mean(error[mine] ** 2))), placed[n],
                                    float(np.degrees(np.arctan2(d[1], d[0]))),
                                    [ids[i] for i in problem.led_index[mine]], bad_by_frame.get(name, []))
    rms = float(np.sqrt(np.mean(error ** 2))) if error.size else float("nan")
    scale = "; ".join(h.describe() for h in options.heights) or "frames at known floor points"
    return SelfSurvey(solved, [reports[f.name] for f in frames if f.name in reports], outliers, rms, definition,
                      scale, cov)


def normalised_errors(result: SelfSurvey, truth: np.ndarray) -> np.ndarray:
    """Each luminaire's error squared over its covariance, per degree of freedom (1: honest σ),
    after turning and shifting the estimates onto the truth in x, y."""
    estimates = result.positions
    onto_truth = moved_by(lambda p: rigid_xy_fit(p, truth))
    aligned = onto_truth(estimates)
    cov = transformed_covariance(onto_truth, estimates, result.covariance)
    out = []
    for i in range(len(estimates)):
        e = aligned[i] - truth[i]
        out.append(float(e @ np.linalg.pinv(cov[3 * i:3 * i + 3, 3 * i:3 * i + 3]) @ e) / 3)
    return np.array(out)


def xyz(values) -> tuple[float, float, float]:
    """Three numbers as a room file's plain floats."""
    x, y, z = (float(v) for v in values)
    return x, y, z


def surveyed_room(result: SelfSurvey, rough: Room, sources: list[str], camera_height_m: float) -> Room:
    """The room file's content: the rough room's IDs, frequencies and diameters at the surveyed
    positions with their sigmas, and a [survey] table saying how they were found."""
    solved = {led.id: led for led in result.leds}
    leds = [replace(led, position_m=xyz(solved[led.id].position_m), sigma_m=xyz(solved[led.id].sigma_m))
            for led in rough.leds]
    survey = {"method": "vlp-rig survey solve (self-survey by bundle adjustment)",
              "frame": result.frame_definition, "scale": result.scale,
              "camera_height_m": camera_height_m, "frames_used": len(result.used_frames),
              "frames_dropped": len(result.dropped_frames), "outlier_sightings": len(result.outliers),
              "reprojection_rms_px": round(result.rms_px, 4), "rough_room": rough.source, "captures": list(sources)}
    return Room(tuple(leds), "<self-survey>", False, survey)


PINNED_M = 0.01        # a luminaire known to this (1-sigma, its worst direction) is pinned


@dataclass
class WalkProgress:
    """How far a walk has got: what the frames so far pin, and where to go next."""
    frames: int
    pinned: list[str]
    loose: list[tuple[str, float]]      # (ID, sigma of its worst direction, m)
    unseen: list[str]
    why: str = ""                       # why nothing can be solved yet
    next_led: str | None = None          # the luminaire to stand under (or beside) next
    spot: NextSpot | None = None         # where to stand for it: floor position and heading


def walk_progress(rough: Room, camera: CameraModel, frames: list[WalkFrame], options: SolveOptions,
                  pinned_m: float = PINNED_M) -> WalkProgress:
    """The self-survey of the frames so far, as guidance: the luminaires pinned to `pinned_m`,
    those still loose, those never seen, and the one to take frames of next (never seen first,
    then the loosest)."""
    seen = {s.led_id for f in frames for s in f.sightings}
    unseen = [led.id for led in rough.leds if led.id not in seen]
    ids = [led.id for led in rough.leds]
    try:
        result = solve_self_survey(rough, camera, frames, options)
    except SelfSurveyError as exc:
        counts = {led.id: sum(any(s.led_id == led.id for s in f.sightings) for f in frames) for led in rough.leds}
        target = unseen[0] if unseen else min(counts, key=lambda led_id: counts[led_id])
        sigmas = [np.inf if i in unseen else UNSOLVED_SIGMA_M / (1 + counts[i]) for i in ids]
        spot = next_spot(ids, rough.positions, np.array(sigmas), np.empty((0, 2)), camera,
                         options.camera_height_m, pinned_m, _diameter(rough))
        return WalkProgress(len(frames), [], [], unseen, str(exc), target, spot)
    worst = {led.id: float(np.sqrt(np.linalg.eigvalsh(result.covariance[3 * i:3 * i + 3, 3 * i:3 * i + 3]).max()))
             for i, led in enumerate(result.leds)}
    pinned = [i for i, s in worst.items() if s <= pinned_m]
    loose = sorted(((i, s) for i, s in worst.items() if s > pinned_m), key=lambda item: -item[1])
    floor = np.array([f.position_m[:2] for f in result.used_frames if f.position_m is not None]).reshape(-1, 2)
    spot = next_spot([led.id for led in result.leds], result.positions, np.array(list(worst.values())), floor,
                     camera, options.camera_height_m, pinned_m, _diameter(rough))
    return WalkProgress(len(frames), pinned, loose, unseen, "", loose[0][0] if loose else None, spot)


UNSOLVED_SIGMA_M = 1.0     # a luminaire seen but not solved yet: loose, the fewer its frames the looser


def _diameter(room: Room) -> float:
    return float(max(led.diameter_m for led in room.leds))
