"""Inside one detected region: the disc's support, its row profile, its outline and its centre.

Rows of a rolling-shutter frame are one instant each, so a luminaire's image is its still image
with every row scaled by that row's on-fraction. `measure_region` finds the disc's support (lit
pixels with the dark stripes closed vertically), reads the row profile for the frequency decoder,
and finds the outline: on every well-lit row, where the brightness crosses half of that row's plateau,
interpolated to sub-pixel. Crossings that touch the image border are not outline and are dropped, so a disc
cut by the border is fitted on its true edge only.

Centres: the outline points are undistorted to an ideal pinhole image and fitted with a circle
for a first estimate. The perspective image of a disc's centre is not the centre of its outline
ellipse, so once a pose is known `refine_on_plane` back-projects the outline onto the luminaire's
own plane (room Z = its height), fits a circle there (radius free, or fixed from the room's
diameter for a cut disc) and projects that circle's centre: exact up to the pose's error, which
enters only to second order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rig.model.camera import undistort_points
from rig.model.pose import Pose
from rig.stats import median
from rig.vision.decode import RowProfile
from rig.vision.detect import DetectorSettings, Region
from rig.vision.frames import FrameView

EDGE_FRACTION = 0.5     # an edge is where a row crosses this fraction of its level just inside
EDGE_BAND = 0.06        # "just inside": this fraction of the diameter from the support's edge
EDGE_BAND_CUT = 0.1     # the same for a disc cut by the image border
GLOW_PLATEAU = 0.2      # a disc with fewer of its lit pixels at half its peak has no plateau
GLOW_ROUGHNESS = 0.04   # ... and a glow's row edges are farther than this share of its radius off a circle
_UNDISTORT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)


@dataclass
class RegionMeasurement:
    """Everything measured inside one region; outline filled in by `find_outline`."""
    region: Region
    origin: tuple[int, int]            # full-resolution pixel of crop[0, 0]
    scale: int                         # full-resolution pixels per crop pixel
    crop: np.ndarray                   # grey, background removed, float32
    support: np.ndarray                # bool, the disc with its dark stripes closed
    profile: RowProfile | None         # None when measured without it (measure_region)
    outline: np.ndarray | None = None  # (n, 2) full-resolution pixel coordinates
    support_area_px: float = 0.0
    lit_threshold: float = 0.0         # crop pixels above this are lit (before the stripes are closed)
    first_row: int = 0                 # the support's rows in the crop: first_row + i, i < len(chord_left)
    chord_left: np.ndarray | None = None    # per support row, its first and last support column
    chord_right: np.ndarray | None = None
    background: float = 0.0            # the frame's dark level, removed from the crop

    def to_full(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        s = self.scale
        return np.stack([self.origin[0] + (xs + 0.5) * s - 0.5, self.origin[1] + (ys + 0.5) * s - 0.5], 1)


def is_glow(m: RegionMeasurement, circle_rms_px: float, radius_px: float) -> bool:
    """Whether a luminaire is a glow rather than a disc: no plateau (under GLOW_PLATEAU of its lit
    pixels reach half its peak) and row edges that are no circle (the first circle fit's rms over
    GLOW_ROUGHNESS of its radius). A phone's bare LED is one: a clipped core 30 px across whose
    light falls off over its whole 100 px, so each row's edge is where that row's stripe level
    crosses, not where a rim is (the outline is 4-13 % of its radius off a circle). Downlights
    with a rim, real (the thesis frame: 2 %) or rendered (at most 3.5 %), are discs."""
    if radius_px <= 0 or circle_rms_px <= GLOW_ROUGHNESS * radius_px:
        return False                           # a circle: a disc, whatever its face
    lit = m.crop[m.support]
    return lit.size > 0 and float(np.mean(lit >= 0.5 * float(lit.max()))) < GLOW_PLATEAU


def centre_of_light(m: RegionMeasurement, view: FrameView) -> np.ndarray:
    """The brightness-weighted centroid (full-resolution pixels) of a luminaire's light, over a
    window twice its region centred on it (twice: the first window's centroid re-centres the
    second). Stripes scale whole rows and average out over a glow several stripes tall; pixels
    under half the support's threshold (the background's noise) do not count."""
    x0, y0, x1, y1 = m.region.bbox
    half = max(x1 - x0, y1 - y0)
    centre = np.array([0.5 * (x0 + x1 - 1), 0.5 * (y0 + y1 - 1)])
    floor = 0.5 * m.lit_threshold
    for _ in range(2):
        left, top = max(int(centre[0]) - half, 0), max(int(centre[1]) - half, 0)
        right, bottom = min(int(centre[0]) + half, view.width), min(int(centre[1]) + half, view.height)
        crop = view.crop(left, top, right, bottom, 1) - np.float32(m.background)
        weights = np.maximum(crop - np.float32(floor), 0).astype(np.float64)
        total = weights.sum()
        if total <= 0:
            break
        centre = np.array([left + weights.sum(axis=0) @ np.arange(crop.shape[1]) / total,
                           top + weights.sum(axis=1) @ np.arange(crop.shape[0]) / total])
    return centre


def fine_scale(settings: DetectorSettings, view: FrameView) -> int:
    """Crop resolution: as coarse as keeps the nominal luminaire >= 60 px across (max 4)."""
    scale = 1
    while scale * 2 <= min(4, settings.coarse_factor) and settings.nominal_diameter_px / (scale * 2) >= 60:
        scale *= 2
    return scale


def measure_region(view: FrameView, region: Region, settings: DetectorSettings, background: float,
                   row_time_s: float, with_profile: bool = True) -> RegionMeasurement | None:
    """Support and row profile of one region; None when nothing disc-like is inside.
    with_profile False: the support alone (profile None), for a disc whose ID is not read."""
    scale = fine_scale(settings, view)
    x0, y0, x1, y1 = region.bbox
    crop = view.crop(x0, y0, x1, y1, scale)
    crop -= np.float32(background)             # in place: the crop is this call's own array
    if crop.size == 0 or min(crop.shape) < 3:
        return None
    peak = float(cv2.blur(crop, (3, 3)).max())     # robust to a hot pixel
    if peak <= 0:
        return None
    threshold = support_threshold(crop, peak)
    lit = (crop > threshold).astype(np.uint8)
    close_rows = max(3, int(math.ceil(settings.gap_rows / scale)) | 1)
    lit = cv2.morphologyEx(lit, cv2.MORPH_CLOSE, np.ones((close_rows, 1), np.uint8))
    # The labels alone, areas counted here: OpenCV's statistics cost several times the labelling.
    count, labels = cv2.connectedComponents(lit, connectivity=8)
    if count < 2:
        return None
    areas = np.bincount(labels.ravel(), minlength=count)
    biggest = 1 + int(np.argmax(areas[1:]))
    support = labels == biggest
    rows = np.flatnonzero(support.any(axis=1))
    chords = support[rows[0]:rows[-1] + 1]     # a connected component's rows are contiguous
    first = np.argmax(chords, axis=1)
    last = support.shape[1] - 1 - np.argmax(chords[:, ::-1], axis=1)
    left, right = first, last + 1
    inner = (right - left) > 4                 # keep clear of the rim where rows are short
    left = np.where(inner, left + 1, left)
    right = np.where(inner, right - 1, right)
    if not with_profile:
        profile = None
        if rows.size * scale < 8:              # as _row_profile: too few rows to be a disc
            return None
    else:
        profile = _row_profile(view, rows, left, right, (x0, y0), scale, row_time_s)
        if profile is None:
            return None
    area = float(areas[biggest]) * scale * scale
    return RegionMeasurement(region, (x0, y0), scale, crop, support, profile, support_area_px=area,
                             lit_threshold=threshold, first_row=int(rows[0]), chord_left=first, chord_right=last,
                             background=float(background))


def support_threshold(crop: np.ndarray, peak: float) -> float:
    """A quarter of the disc's typical lit level: the median of the pixels above a tenth of the
    peak. On an even disc that is the plateau (a quarter of it, as ever); on a real luminaire
    with a saturated hotspot or a bright ring it is the dim face, which must stay inside."""
    lit = crop[::2, ::2]                       # every fourth pixel is plenty for a median
    lit = lit[lit > 0.1 * peak]
    typical = median(lit) if lit.size else peak
    return 0.25 * min(peak, typical)


def _row_profile(view, rows, left, right, origin, scale, row_time_s) -> RowProfile | None:
    x0, y0 = origin
    if scale == 1:                             # the crop's rows are the sensor's (and inside it)
        full_rows, l_full, r_full = y0 + rows, x0 + left, x0 + right
    else:
        full_rows = (y0 + rows[:, None] * scale + np.arange(scale)[None, :]).reshape(-1)
        keep = full_rows < view.height
        l_full = np.repeat(x0 + left * scale, scale)[keep]
        r_full = np.repeat(x0 + right * scale, scale)[keep]
        full_rows = full_rows[keep]
    if full_rows.size < 8:
        return None
    # Rows of the support are contiguous; read them as one block.
    first, last = int(full_rows[0]), int(full_rows[-1])
    if last - first + 1 != full_rows.size:
        order = np.arange(first, last + 1)
        lf = np.interp(order, full_rows, l_full).astype(int)
        rf = np.interp(order, full_rows, r_full).astype(int)
        full_rows, l_full, r_full = order, lf, rf
    values, counts = view.row_means(first, l_full, np.minimum(r_full, view.width))
    good = counts > 0
    return RowProfile(full_rows[good].astype(np.float64), values[good].astype(np.float64),
                      counts[good].astype(np.float64), row_time_s)


def find_outline(m: RegionMeasurement, view: FrameView) -> np.ndarray:
    """Sub-pixel outline points (n, 2) in full-resolution pixels, border crossings excluded.

    Each row is one instant, so each row is the still disc scaled by its on-fraction. Real
    luminaires are not even: a saturated hotspot, rings of the LED board, a brighter rim, one
    side dimmer than the other. So each edge of each row is found against its own level: the
    brightest value just inside the support on that side (within 6 % of the diameter), and
    the edge is where the row, coming from outside, first crosses half of it. Edges too dim
    against the disc's usual edge level (dark stripes, rows cut short) are skipped.
    """
    s = m.scale
    near = _dilate_cols(m.support, 2)
    smooth = cv2.blur(m.crop, (3, 1))          # along rows only
    empty = np.empty((0, 2))
    w = near.shape[1]
    if m.chord_left is not None:               # the support's rows and chords, measured already
        rows = m.first_row + np.arange(len(m.chord_left))
        # the dilation by 2 columns moves each chord's ends 2 out, within the crop
        left_edge, right_edge = np.maximum(m.chord_left - 2, 0), np.minimum(m.chord_right + 2, w - 1)
    else:
        rows = np.flatnonzero(near.any(axis=1))
    if rows.size < 3:
        m.outline = empty
        return m.outline
    sub = near[rows[0]:rows[-1] + 1]           # the support's rows are contiguous, and so are these
    if m.chord_left is None:
        left_edge = np.argmax(sub, axis=1)
        right_edge = w - 1 - np.argmax(sub[:, ::-1], axis=1)
    chord = right_edge - left_edge + 1
    # A disc cut by the border is fitted with its radius fixed: its edges are read deeper inside,
    # where a soft rim has reached its plateau, so that radius fits them.
    depth = EDGE_BAND_CUT if m.region.touches_border else EDGE_BAND
    band = max(2, int(round(depth * max(chord.max(), rows.size))))   # a cut disc: its height
    vals = smooth[rows[0]:rows[-1] + 1]
    # Both sides at once: rows 0..n-1 are the left edges (walking right), n..2n-1 the right ones.
    n = rows.size
    edges = np.concatenate([left_edge, right_edge])
    signs = np.ones(2 * n, np.int64)
    signs[n:] = -1
    row_of = np.tile(np.arange(n), 2)
    levels = _band_max(vals, edges, signs, band, sub, row_of)
    # A side that reaches the crop's edge is the image border, not the disc's edge.
    levels[:n][left_edge == 0] = -np.inf
    levels[n:][right_edge == w - 1] = -np.inf
    measured = np.isfinite(levels)
    finite = levels[measured]
    usual = float(np.partition(finite, int(0.9 * (finite.size - 1)))[int(0.9 * (finite.size - 1))]) if finite.size else 0.0
    if usual <= 0:
        m.outline = empty
        return m.outline
    thr = EDGE_FRACTION * levels
    ok = measured & (levels >= 0.35 * usual)
    ok[:n] &= chord >= 3
    ok[n:] &= chord >= 3
    # From outside in: the first pixel at or above the threshold within the band.
    xs = _edge_crossings(m.crop[rows[0]:rows[-1] + 1], edges, signs, band + 2, thr, ok, row_of)
    good = np.isfinite(xs)
    pts = m.to_full(xs[good], (rows[0] + row_of[good]).astype(np.float64))
    margin = 1.5 * s
    inside = ((pts[:, 0] > margin) & (pts[:, 0] < view.width - 1 - margin)
              & (pts[:, 1] > margin) & (pts[:, 1] < view.height - 1 - margin))
    m.outline = pts[inside]
    return m.outline


def _band_max(vals, edge, sign, band, inside, row_of) -> np.ndarray:
    """Per edge, the brightest of the `band` pixels from `edge` inward (direction `sign`) in row
    `row_of` that are inside the support; -inf where none is."""
    w = vals.shape[1]
    cols = np.minimum(np.maximum(edge[:, None] + sign[:, None] * np.arange(band)[None, :], 0), w - 1)
    flat = row_of[:, None] * w + cols          # indices into the (contiguous) rows, read flat
    return np.where(inside.ravel()[flat], vals.ravel()[flat], -np.inf).max(axis=1)


def _edge_crossings(demod, edge, sign, reach, thr, ok, row_of) -> np.ndarray:
    """Per edge, the sub-pixel column where row `row_of`, walking inward from 2 px outside
    `edge` (direction `sign`), first reaches `thr`; nan where it does not or `ok` is false."""
    w = demod.shape[1]
    start = edge - 2 * sign
    cols = start[:, None] + sign[:, None] * np.arange(reach + 2)[None, :]
    vals = demod.ravel()[row_of[:, None] * w + np.minimum(np.maximum(cols, 0), w - 1)]
    vals[(cols < 0) | (cols >= w)] = -np.inf
    above = vals >= thr[:, None]
    k = np.argmax(above, axis=1)
    out = np.full(len(edge), np.nan)
    idx = np.flatnonzero(above.any(axis=1) & ok & (k >= 1))
    if idx.size == 0:
        return out
    hi = vals[idx, k[idx]]
    lo = vals[idx, k[idx] - 1]
    fine = np.isfinite(lo) & (lo < thr[idx])
    idx, hi, lo = idx[fine], hi[fine], lo[fine]
    frac = (thr[idx] - lo) / np.maximum(hi - lo, 1e-9)
    out[idx] = cols[idx, k[idx] - 1] + sign[idx] * frac
    return out


def prune_outline(points: np.ndarray, sigmas: float = 3.0, floor_px: float = 0.75) -> np.ndarray:
    """The outline without its stray points (a ring of the LED board, a hotspot's edge, a
    reflection): those farther than `sigmas` robust sigmas (at least `floor_px`) from an ellipse
    fitted to the rest, twice. An ellipse, because a tilted disc's outline is one."""
    pts = np.asarray(points, np.float64)
    keep = np.ones(len(pts), bool)
    for _ in range(2):
        if keep.sum() < 8:
            break
        dist = _ellipse_distance(pts, pts[keep])
        if dist is None:
            break
        sigma = 1.4826 * median(np.abs(dist[keep]))
        new = np.abs(dist) <= max(sigmas * sigma, floor_px)
        if new.sum() < 8 or np.array_equal(new, keep):
            keep = new if new.sum() >= 8 else keep
            break
        keep = new
    return pts[keep]


def _ellipse_distance(points: np.ndarray, fit_points: np.ndarray) -> np.ndarray | None:
    """Approximate signed distance (px) of each point from the ellipse fitted to `fit_points`."""
    try:
        (cx, cy), (d1, d2), angle = cv2.fitEllipseDirect(fit_points.astype(np.float32))
    except cv2.error:
        return None
    a, b = 0.5 * d1, 0.5 * d2
    if not (a > 1 and b > 1 and np.isfinite(a + b)):
        return None
    t = np.radians(angle)
    d = points - [cx, cy]
    u = d[:, 0] * np.cos(t) + d[:, 1] * np.sin(t)
    v = -d[:, 0] * np.sin(t) + d[:, 1] * np.cos(t)
    r = np.hypot(u / a, v / b)
    return (r - 1.0) * np.hypot(u, v) / np.maximum(r, 1e-9)


def _dilate_cols(mask: np.ndarray, n: int) -> np.ndarray:
    return cv2.dilate(mask.astype(np.uint8), np.ones((1, 2 * n + 1), np.uint8)).astype(bool)


# --- geometry -------------------------------------------------------------------------------

def undistort_px(points: np.ndarray, matrix: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Image pixels -> pixels of the ideal (distortion-free) pinhole camera with the same matrix."""
    if len(points) == 0:
        return np.empty((0, 2))
    out = undistort_points(np.asarray(points, np.float64).reshape(-1, 1, 2), matrix, distortion,
                           np.eye(3), matrix, _UNDISTORT)
    return out.reshape(-1, 2)


def distort_px(points: np.ndarray, matrix: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Ideal pinhole pixels -> image pixels (inverse of undistort_px)."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    norm = (pts - matrix[:2, 2]) / np.array([matrix[0, 0], matrix[1, 1]])
    obj = np.concatenate([norm, np.ones((len(pts), 1))], 1).reshape(-1, 1, 3)
    out, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), matrix, distortion)
    return out.reshape(-1, 2)


def fit_circle(points: np.ndarray, radius: float | None = None, iterations: int = 6):
    """Least-squares circle (cx, cy, r, rms); None with fewer than 5 points.

    Free radius: the algebraic (Kasa) fit, whose bias (~noise^2 / r) is negligible for outlines
    measured to a fraction of a pixel. Fixed radius (a disc cut by the border): Gauss-Newton on
    the distances to a circle of that radius, from the algebraic centre.
    """
    pts = np.asarray(points, np.float64)
    if len(pts) < 5:
        return None
    mean = pts.sum(axis=0) / len(pts)
    p = pts - mean
    sq = np.einsum("ij,ij->i", p, p)
    # normal equations of [2x 2y 1] . [cx cy k] = x^2 + y^2, written out (3x3, symmetric), their
    # sums taken as two small products: the outline's scatter matrix and its moments of sq
    (sxx, sxy), (_, syy) = (p.T @ p).tolist()
    bx, by = (p.T @ sq).tolist()
    sx, sy = p.sum(axis=0).tolist()
    sol = _solve3_floats(4 * sxx, 4 * sxy, 2 * sx, 4 * sxy, 4 * syy, 2 * sy, 2 * sx, 2 * sy, float(len(p)),
                         2 * bx, 2 * by, float(sq.sum()))
    if sol is None:
        return None
    cx, cy = sol[0], sol[1]
    if radius is None:
        r = math.sqrt(max(sol[2] + cx * cx + cy * cy, 1e-12))
    else:
        r = float(radius)
        z = p[:, 0] + 1j * p[:, 1]              # the points as complex numbers: fewer array steps
        n = float(len(z))
        for _ in range(iterations):
            d = z - complex(cx, cy)
            dist = np.maximum(np.abs(d), 1e-12)
            u = d / dist                        # unit vectors from the centre; d res / d c = -u
            res = dist - r
            # sum u u^T from sum u^2 (|u| = 1): ux^2 = (1 + Re u^2) / 2, ux uy = Im u^2 / 2
            square = complex(np.dot(u, u))
            a11, a12, a22 = 0.5 * (n + square.real), 0.5 * square.imag, 0.5 * (n - square.real)
            moment = complex(np.dot(u, res))
            b1, b2 = moment.real, moment.imag
            det = a11 * a22 - a12 * a12
            if det <= 1e-12:
                break
            step_x, step_y = (a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det
            cx, cy = cx + step_x, cy + step_y
            if max(abs(step_x), abs(step_y)) < 1e-7 * r:
                break
    dx, dy = p[:, 0] - cx, p[:, 1] - cy
    res = np.sqrt(dx * dx + dy * dy) - r
    return float(cx + mean[0]), float(cy + mean[1]), float(abs(r)), float(math.sqrt(float(res @ res) / len(res)))


def _solve3_floats(a0, a1, a2, a3, a4, a5, a6, a7, a8, b0, b1, b2):
    """A 3x3 linear system (its nine entries row by row, then the right-hand side) by Cramer's
    rule in plain floats: numpy's solver costs more than the whole fit at this size."""

    def det(m0, m1, m2, m3, m4, m5, m6, m7, m8):
        return m0 * (m4 * m8 - m5 * m7) - m1 * (m3 * m8 - m5 * m6) + m2 * (m3 * m7 - m4 * m6)

    d = det(a0, a1, a2, a3, a4, a5, a6, a7, a8)
    if abs(d) < 1e-300:
        return None
    return [det(b0, a1, a2, b1, a4, a5, b2, a7, a8) / d,
            det(a0, b0, a2, a3, b1, a5, a6, b2, a8) / d,
            det(a0, a1, b0, a3, a4, b1, a6, a7, b2) / d]


def back_project(points_ideal: np.ndarray, matrix: np.ndarray, pose: Pose, z_plane) -> np.ndarray:
    """Ideal pixels (n, 2) -> where their rays meet the room plane Z = z_plane, (n, 2) X, Y
    (z_plane: one height, or one per point)."""
    pts = np.asarray(points_ideal, np.float64)
    y = (pts[:, 1] - matrix[1, 2]) / matrix[1, 1]
    x = (pts[:, 0] - matrix[0, 2] - matrix[0, 1] * y) / matrix[0, 0]
    rays = np.stack([x, y, np.ones(len(pts))], 1)
    dirs = rays @ pose.rotation                     # rotation.T applied to each ray
    lam = (z_plane - pose.position[2]) / dirs[:, 2]
    return pose.position[:2] + lam[:, None] * dirs[:, :2]


def refine_on_plane(points_ideal: np.ndarray, matrix: np.ndarray, pose: Pose, z_plane: float,
                    radius_m: float | None = None):
    """The luminaire's centre on its own plane from its outline: ((X, Y), radius_m, rms_m)."""
    return circle_on_plane(back_project(points_ideal, matrix, pose, z_plane), radius_m)


def circle_on_plane(plane: np.ndarray, radius_m: float | None = None):
    """refine_on_plane from the outline already back-projected (`back_project`): for a caller
    that needs the plane points too."""
    if not np.all(np.isfinite(plane)):
        return None
    fit = fit_circle(plane, radius_m)
    if fit is None:
        return None
    cx, cy, r, rms = fit
    return (cx, cy), r, rms


def project_ideal(point_room: np.ndarray, matrix: np.ndarray, pose: Pose) -> np.ndarray:
    cam = pose.to_camera(np.asarray(point_room, np.float64).reshape(1, 3))[0]
    uvw = matrix @ cam
    return uvw[:2] / uvw[2]
