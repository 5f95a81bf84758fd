"""The pose stage: identified, outlined luminaires to the camera's pose, or the reason there is none.

`PoseStage.solve` is the full pipeline's: for three luminaires or more not on one line, the robust
PnP search (rig.vision.pnp) whose candidates the outlines tell apart, then each outline re-fitted
on its luminaire's plane under the pose (`refine_centres`) and the pose solved again (twice where
the border cuts a disc); for two, or a line, the outline pose (rig.vision.outline_pose).
`PoseStage.solve_from_prior` is a stream's fast path (rig.vision.tracking): the outlines re-fitted
under a predicted pose, then Levenberg-Marquardt from it on all luminaires. Both end in `finish`:
the luminaires used and dropped, the outline check (`outline_cost`), the covariance and the
uncertainty limit. Poses are solved in the room's right-handed frame and reported in the file's
(`in_file_frame`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rig.model.camera import CameraModel
from rig.model.pose import Pose, xyz
from rig.model.room import MIRROR_KEY, MIRROR_X, Room
from rig.stats import median
from rig.vision import centre as ctr
from rig.vision.centre_stage import OutlinedLed, led_fixes
from rig.vision.outline_pose import solve_from_outlines
from rig.vision.pnp import PoseSolution, collinear, refine_from, reprojection, solve_pose
from rig.vision.results import LedFix, LocateResult
from rig.vision.uncertainty import centre_sigma_px, outline_residual_parts, pose_covariance, position_sigma_m

# The outline check's limit, from its cost on right and wrong poses. Right poses: at most 0.019 on
# the real thesis frame, 0.015 on realistic renders (ring/hotspot downlights, the thesis's stored
# 8-bit crops, phone JPEGs of blooming bare LEDs; P3P's right solutions 0.017), 0.035 on the
# ideal renderer's blooming 40 mm LEDs. Wrong poses (P3P's other solutions, > 10 cm away): 0.10-0.46
# in the median, 0.007-0.067 at the 5th percentile, 0.18 and more on the real frame. They overlap
# only in the wrong poses' low tail, which the 3x ratio between candidates (pnp) handles.
MAX_OUTLINE_COST = 0.05
# Glows (a phone's bare LEDs, centre.is_glow) carry little shape: their row edges follow the
# stripes and JPEG noise. The right (only) poses of the two real phone frames show 0.04-0.11 and
# 0.12-0.25 per glow (relative to its own radius), 0.068 and 0.215 in the mean; no wrong pose of
# a glow has been measured, so the limit stays above every right pose seen, and the outlines
# still choose between candidates (pnp: 3x, or 1.5x with the mount's prior).
GLOW_OUTLINE_LIMIT = 0.35
# A right pose's outline cost is at least its discs' edge noise over their radius (each back-projected
# outline's rms about its circle): a small disc's ~2 % (40 mm LEDs at 2.5 m, small-leds) against
# 0.1 % on the thesis's 150 mm ones. The limit stays this many times above that noise floor.
NOISE_OUTLINE_FACTOR = 3.0
RESOLVE_JUMP_M = 0.02         # a re-solve moving the pose farther than this has jumped
OUTLINE_MAX_SIGMA_M = 0.05     # an outline pose (two luminaires, a line) less certain than this is no pose
MIN_RESIDUAL_LIMIT_PX = 1.5    # the consistency limit's floor, for short focal lengths
CUT_DISC_LIMIT = 0.12          # a cut disc's first, plain-circle centre may be off by this share of its radius


def residual_limit_px(consistency_rad: float, fx: float) -> float:
    """How far a luminaire may reproject from its centre and still agree with the others: room
    surveys and calibrations are good to a few mm at ceiling distance (5 mrad ~ 12 mm at 2.5 m),
    a wrong ID is off by a luminaire spacing (0.2 m and more)."""
    return max(MIN_RESIDUAL_LIMIT_PX, consistency_rad * fx)


def radius_spread(ratios) -> float:
    """How much the luminaires' relative radii disagree (standard deviation over mean)."""
    return float(np.std(ratios) / np.mean(ratios)) if len(ratios) >= 2 else 0.0


def outline_cost(errors, ratios) -> float:
    """The outline check's cost: the mean relative circle-fit error of the back-projected
    outlines plus the spread of their relative radii (one common scale of the room's diameters
    is allowed: a lit face smaller than its housing); infinite with no outline to judge. Pass
    no ratios where the sizes are no constraint (`sizes_count`)."""
    return (float(np.mean(errors)) if errors else float("inf")) + radius_spread(ratios)


def sizes_count(outlined: list[OutlinedLed]) -> bool:
    """Whether the outlines' sizes may judge a pose: not when a luminaire is a glow, whose
    apparent size follows its brightness (a real phone's five bare LEDs of one make read 61-85 %
    of their diameter), not the LED's."""
    return not any(f.glow for f in outlined)


def outline_limit(outlined: list[OutlinedLed], limit: float) -> float:
    """The outline check's limit for these luminaires: GLOW_OUTLINE_LIMIT where one is a glow;
    else `limit`, raised to NOISE_OUTLINE_FACTOR times what the discs' edge noise alone costs
    (edge_noise_over_radius: a small disc carries little shape), at most GLOW_OUTLINE_LIMIT."""
    if any(f.glow for f in outlined):
        return max(limit, GLOW_OUTLINE_LIMIT)
    return max(limit, min(GLOW_OUTLINE_LIMIT, NOISE_OUTLINE_FACTOR * edge_noise_over_radius(outlined)))


def edge_noise_over_radius(outlined: list[OutlinedLed]) -> float:
    """The outline cost that a right pose shows from edge noise alone: the whole discs' mean
    edge scatter relative to their radius (0 with none whole)."""
    whole = [f.edge_noise_px / f.radius_px for f in outlined if not f.cut and f.radius_px > 0]
    return float(np.mean(whole)) if whole else 0.0


def pose_outline_cost(outlined: list[OutlinedLed], pose: Pose, camera: CameraModel) -> float:
    """`outline_cost` of the outlines back-projected under `pose` (the PnP search's verifier)."""
    errors, ratios = [], []
    for f in outlined:
        fit = ctr.refine_on_plane(f.ideal, camera.matrix, pose, f.led.position_m[2])
        if fit is None:
            return float("inf")
        _, radius, rms = fit
        errors.append(rms / _judged_radius(f, radius))
        if not f.cut:
            ratios.append(radius / (0.5 * f.led.diameter_m))
    return outline_cost(errors, ratios if sizes_count(outlined) else [])


def _judged_radius(f: OutlinedLed, fitted_m: float) -> float:
    """The radius an outline's error is relative to: the room's, or a glow's own (its size is
    not the LED's)."""
    return fitted_m if f.glow and fitted_m > 0 else 0.5 * f.led.diameter_m


def back_projected(outlined: list[OutlinedLed], matrix: np.ndarray, pose: Pose) -> list[np.ndarray]:
    """Each outline back-projected onto its luminaire's plane (ctr.back_project), all in one call."""
    sizes = [len(f.ideal) for f in outlined]
    points = np.concatenate([f.ideal for f in outlined]) if outlined else np.empty((0, 2))
    heights = np.repeat([float(f.led.position_m[2]) for f in outlined], sizes)
    return np.split(ctr.back_project(points, matrix, pose, heights), np.cumsum(sizes)[:-1])


def in_file_frame(pose: Pose, room: Room) -> Pose:
    """A pose solved in the room's right-handed frame, in the file's own coordinates: for a room
    surveyed from below, position x negated, and the rotation of the mirrored camera (M R M),
    which is a rotation again (the image seen in a mirror)."""
    if not room.surveyed_from_below:
        return pose
    return Pose(MIRROR_X @ pose.rotation @ MIRROR_X, MIRROR_X @ pose.position)


def covariance_in_file_frame(cov: np.ndarray | None, room: Room) -> np.ndarray | None:
    """The covariance of a pose solved in the right-handed frame, in the file's coordinates: x
    negated, and a turn about x stays one while turns about y and z change sign (M w, det M = -1)."""
    if cov is None or not room.surveyed_from_below:
        return cov
    flip = np.diag([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0])
    return flip @ cov @ flip


@dataclass(frozen=True)
class PoseStage:
    """The pose stage's limits (the Locator's options, see rig.vision.locator.Locator).

    reference_width: the camera file's width (the intrinsics' sigmas scale with the frame)."""
    room: Room
    reference_width: int
    max_tilt_deg: float = 60.0
    max_outline_cost: float = MAX_OUTLINE_COST
    consistency_rad: float = 5e-3
    max_position_sigma_m: float | None = None
    survey_sigma_m: float = 0.0
    intrinsics_sigma_px: tuple = (0.0, 0.0, 0.0, 0.0)

    def residual_limits(self, outlined: list[OutlinedLed], camera: CameraModel, loose: bool = False) -> list[float]:
        """Each luminaire's consistency limit (residual_limit_px); `loose`: a disc cut by the
        border may be off by CUT_DISC_LIMIT of its radius, its plain circle being biased."""
        threshold = residual_limit_px(self.consistency_rad, camera.fx)
        return [max(threshold, CUT_DISC_LIMIT * f.radius_px) if loose and f.cut else threshold for f in outlined]

    # --- the full pipeline's solve -----------------------------------------------------------

    def solve(self, outlined: list[OutlinedLed], camera: CameraModel, rejected: list[str]) -> LocateResult:
        """The pose of the outlined luminaires (see the module); `rejected` gets the reasons the
        pose leaves some out."""
        if len(outlined) < 3 or collinear(np.array([f.led.position for f in outlined])):
            return self.solve_from_outlines(outlined, camera, rejected)
        # A circle fitted to part of an outline is biased: discs cut by the border count with a
        # loose limit until a first pose has let their outlines be fitted on their own planes.
        sol = self.search(outlined, camera, loose=True)
        cost, detail = float("inf"), ""
        for _ in range(2 if any(f.cut for f in outlined) else 1):
            if sol.pose is None:
                break
            cost, detail = self.refine_centres(outlined, sol, camera)
            checked, sol = sol.pose, self.search(outlined, camera)
            if sol.pose is not None and np.linalg.norm(sol.pose.position - checked.position) > RESOLVE_JUMP_M:
                # refined centres move a pose by millimetres: a jump is another minimum of the
                # solve, which the outlines have not judged yet
                cost = pose_outline_cost([f for f, ok in zip(outlined, sol.inliers) if ok], sol.pose, camera)
                detail = (f"the re-solved pose is {100 * np.linalg.norm(sol.pose.position - checked.position):.0f} cm "
                          f"from the one the outlines fitted")
        return self.finish(outlined, sol, camera, cost, detail, rejected)

    def search(self, outlined: list[OutlinedLed], camera: CameraModel, loose: bool = False) -> PoseSolution:
        """Robust PnP over the luminaires' centres, its candidates judged by their outlines."""
        obj = np.array([f.led.position for f in outlined])
        img = np.array([f.centre for f in outlined])
        return solve_pose(obj, img, camera.matrix, max_residual_px=self.residual_limits(outlined, camera, loose),
                          max_tilt_deg=self.max_tilt_deg,
                          verify=lambda pose: pose_outline_cost(outlined, pose, camera),
                          max_cost=outline_limit(outlined, self.max_outline_cost),
                          height_band=self.room.camera_height_m)

    # --- a stream's fast path ----------------------------------------------------------------

    def solve_from_prior(self, outlined: list[OutlinedLed], camera: CameraModel, predicted: Pose,
                         max_jump_m: float) -> LocateResult | str:
        """The pose from a prediction (a stream's, rig.vision.tracking): the outlines re-fitted on
        their planes under `predicted`, LM from it on every luminaire in place of the search, the
        same limits, outline check and covariance as `solve`. A LocateResult, or why the full
        pipeline must locate the frame instead."""
        if len(outlined) < 4:
            return f"{len(outlined)} luminaires identified; the fast path needs 4"
        obj = np.array([f.led.position for f in outlined])
        if collinear(obj):
            return "the luminaires lie on one line"
        # The prediction is as good a pose for re-fitting the outlines on their planes as the full
        # pipeline's first solve (better, where discs cut by the border bias that one): one pass.
        start = PoseSolution(predicted, np.ones(len(outlined), bool), np.zeros(len(outlined)), 0.0)
        cost, detail = self.refine_centres(outlined, start, camera)
        sol = refine_from(predicted, obj, np.array([f.centre for f in outlined]), camera.matrix,
                          max_residual_px=residual_limit_px(self.consistency_rad, camera.fx),
                          max_tilt_deg=self.max_tilt_deg, height_band=self.room.camera_height_m)
        if sol is None:
            return "a luminaire is off the pose predicted, or the pose is outside the mounting band"
        if cost > outline_limit(outlined, self.max_outline_cost):
            return f"outline check failed ({detail})"
        if np.linalg.norm(sol.found_pose().position - predicted.position) > max_jump_m:
            return "the pose is far from the prediction"
        result = self.finish(outlined, sol, camera, cost, detail, [])
        return result if result.ok else result.reason

    # --- the steps both share ----------------------------------------------------------------

    def finish(self, outlined: list[OutlinedLed], sol: PoseSolution, camera: CameraModel, cost: float,
               detail: str, rejected: list[str]) -> LocateResult:
        """A solution's result: each luminaire used or dropped (with its residual), then the
        refusal of a failed solve (its mirror hint or candidates), of outlines that do not fit
        the pose (`cost` against max_outline_cost, `detail` saying what is farthest off), or of
        a pose too uncertain (`pose_result`)."""
        leds_out = []
        used_ids = {f.led.id for f, ok in zip(outlined, sol.inliers) if ok} if sol.ok else set()
        best: dict[str, OutlinedLed] = {}      # without a pose: the likeliest disc of each ID
        for f in sorted(outlined, key=lambda f: -f.score):
            best.setdefault(f.led.id, f)
        for i, (f, fix) in enumerate(zip(outlined, led_fixes(outlined, camera))):
            where = f"({fix.center_px[0]:.0f}, {fix.center_px[1]:.0f})"
            if sol.ok:
                fix.residual_px = float(sol.residuals_px[i])
                fix.used = bool(sol.inliers[i])
                if not fix.used and f.led.id in used_ids:
                    # one disc per ID: the one the pose rests on; the other is no LED of the room
                    rejected.append(f"a second disc at {f.led.id}'s frequency at {where}, "
                                    f"{fix.residual_px:.1f} px off the pose: a reflection or a glint, unassigned")
                    continue
                if not fix.used:
                    rejected.append(f"{f.led.id}: inconsistent with the others "
                                    f"({fix.residual_px:.1f} px off), dropped")
            elif best[f.led.id] is not f:
                rejected.append(f"a second disc at {f.led.id}'s frequency at {where} (score {f.score:.2f} against "
                                f"{best[f.led.id].score:.2f}): a reflection or a glint, unassigned")
                continue
            leds_out.append(fix)
        if not sol.ok:
            reason = self.mirror_hint(outlined, camera) or sol.reason
            if sol.candidates:
                where = " and ".join("(" + ", ".join(f"{v:.3f}" for v in in_file_frame(p, self.room).position) + ") m"
                                     for p in sol.candidates)
                reason = f"{reason}; candidates {where}"
            return LocateResult(False, reason, leds=leds_out)
        used = [f for f, ok in zip(outlined, sol.inliers) if ok]
        limit = outline_limit(used, self.max_outline_cost)
        if cost > limit:
            noise = edge_noise_over_radius(used)
            why = f", {NOISE_OUTLINE_FACTOR:g}x their edge noise of {100 * noise:.1f} % of the radius" * (
                limit > self.max_outline_cost and not any(f.glow for f in used))
            return LocateResult(False, f"the luminaires' outlines do not fit the pose (cost {cost:.3f} > "
                                       f"{limit:.3g}{why}): {detail}", leds=leds_out)
        return self.pose_result(outlined, sol, camera, leds_out)

    def pose_result(self, outlined: list[OutlinedLed], sol: PoseSolution, camera: CameraModel,
                    leds_out: list[LedFix]) -> LocateResult:
        """The fix of a consistent pose solution: its covariance from the inliers' centres, or
        the refusal of a pose too uncertain."""
        used = [f for f, ok in zip(outlined, sol.inliers) if ok]
        scale = camera.width / self.reference_width
        cov = pose_covariance([f.led.position for f in used], sol.found_pose(), camera.matrix, [f.sigma_px for f in used],
                              survey_sigma_m=self.survey_sigma_m,
                              intrinsics_sigma_px=[scale * v for v in self.intrinsics_sigma_px],
                              residuals_px=sol.residuals_px[sol.inliers], shared_errors=True)
        refusal = self.uncertainty_refusal(cov)
        if refusal:
            return LocateResult(False, refusal, leds=leds_out)
        pose = in_file_frame(sol.found_pose(), self.room)
        return LocateResult(True, "", xyz(pose.position), pose.rpy_deg,
                            pose.rotation.copy(), [x for x in leds_out if x.used], sol.rms_px,
                            dropped=[x for x in leds_out if not x.used],
                            covariance=covariance_in_file_frame(cov, self.room))

    def refine_centres(self, outlined: list[OutlinedLed], sol: PoseSolution, camera: CameraModel) -> tuple[float, str]:
        """Re-fit every outline on its luminaire's plane under the solution's pose (a cut disc
        with the radius the whole ones show), moving each centre and its sigma there; returns
        how far the inliers' outlines are from circles of the room's diameters (outline_cost),
        and in words what is farthest off."""
        planes = back_projected(outlined, camera.matrix, sol.found_pose())
        free = {i: ctr.circle_on_plane(planes[i]) for i, f in enumerate(outlined) if not f.cut}
        ratios = [free[i][1] / (0.5 * outlined[i].led.diameter_m) for i in free
                  if free[i] is not None and sol.inliers[i]]
        scale = median(ratios) if ratios else 1.0
        errors, named, moved = [], [], []
        for i, f in enumerate(outlined):
            fit = free.get(i)
            if i not in free:
                fit = ctr.circle_on_plane(planes[i], scale * 0.5 * f.led.diameter_m)
            if fit is None:
                if sol.inliers[i]:
                    errors.append(float("inf"))
                    named.append(f"{f.led.id}'s outline does not meet its plane")
                continue
            (x, y), radius_m, rms = fit
            noise_m, shape_m = rms, 0.0         # a cut disc's arc cannot tell its shape from its centre
            if not f.cut:
                noise_m, shape_m = outline_residual_parts(planes[i], (x, y), radius_m)
            to_px = f.radius_px / max(radius_m, 1e-9)
            f.sigma_px = centre_sigma_px(noise_m * to_px, len(f.ideal), f.fraction, f.cut, shape_px=shape_m * to_px)
            if sol.inliers[i]:
                errors.append(rms / _judged_radius(f, radius_m))
                named.append(f"{f.led.id}'s outline is {100 * errors[-1]:.0f} % of its radius from a circle "
                             f"on its plane")
            moved.append((f, (x, y, f.led.position_m[2])))
        moved = [(f, where) for f, where in moved if not f.glow]   # a glow keeps its centre of light
        if moved:                              # the centres found on the planes, back in the image
            centres = reprojection(sol.found_pose(), np.array([where for _, where in moved]), camera.matrix)
            for (f, _), centre in zip(moved, centres):
                f.centre = centre
        if not sizes_count(outlined):
            ratios = []
        spread = radius_spread(ratios)
        cost = outline_cost(errors, ratios)
        detail = named[int(np.argmax(errors))] if errors else "no outline to check"
        if errors and spread > max(errors):
            sizes = ", ".join(f"{outlined[i].led.id} {100 * free[i][1] / (0.5 * outlined[i].led.diameter_m):.0f} %"
                              for i in free if free[i] is not None and sol.inliers[i])
            detail = f"the luminaires' sizes disagree by {100 * spread:.0f} % (radius against the room file: {sizes})"
        return cost, detail

    # --- two luminaires, or a line -----------------------------------------------------------

    def solve_from_outlines(self, outlined: list[OutlinedLed], camera: CameraModel, rejected: list[str]) -> LocateResult:
        """Two luminaires, or all on one line: the outlines and the mounting fix the pose
        (rig.vision.outline_pose), or the reason they do not."""
        best: dict[str, OutlinedLed] = {}
        for f in sorted(outlined, key=lambda f: -f.score):
            if f.led.id in best:
                rejected.append(f"a second region decoded as {f.led.id}; dropped")
            else:
                best[f.led.id] = f
        used = list(best.values())
        leds_out = led_fixes(used, camera)
        what = f"{len(used)} identified LED(s)" if len(used) < 3 else f"the {len(used)} identified LEDs lie on one line"
        if len(used) < 2:
            return LocateResult(False, f"{what}; a pose needs 3, or 2 whose outlines fix it", leds=leds_out)
        sol = solve_from_outlines([f.led.position for f in used], [0.5 * f.led.diameter_m for f in used],
                                  [f.ideal for f in used], camera.matrix, max_tilt_deg=self.max_tilt_deg,
                                  max_rms_rel=self.max_outline_cost)
        if sol.pose is None or sol.residuals_px is None:
            return LocateResult(False, f"{what}, the pose rests on their outlines: {sol.reason}", leds=leds_out)
        refusal = self.uncertainty_refusal(sol.covariance, OUTLINE_MAX_SIGMA_M)
        if refusal:
            return LocateResult(False, f"{what}, the pose rests on their outlines: {refusal}", leds=leds_out)
        for f, fix, residual in zip(used, leds_out, sol.residuals_px):
            f.centre = ctr.project_ideal(f.led.position, camera.matrix, sol.pose)
            c = ctr.distort_px(f.centre[None], camera.matrix, camera.distortion)[0]
            fix.center_px, fix.residual_px, fix.used = (float(c[0]), float(c[1])), float(residual), True
        pose = in_file_frame(sol.pose, self.room)
        return LocateResult(True, "", xyz(pose.position), pose.rpy_deg, pose.rotation.copy(),
                            leds_out, sol.rms_px, covariance=covariance_in_file_frame(sol.covariance, self.room))

    # --- refusals ----------------------------------------------------------------------------

    def uncertainty_refusal(self, cov: np.ndarray | None, undetermined_m: float | None = None) -> str:
        """Why a pose with covariance `cov` is no fix (empty when it is one): singular, less
        certain than `undetermined_m`, or than max_position_sigma_m."""
        if cov is None:
            return "the luminaires used do not determine the pose (singular covariance)"
        sigma = position_sigma_m(cov)
        if undetermined_m is not None and sigma > undetermined_m:
            return f"the pose is not determined (position uncertainty {sigma:.3g} m)"
        if self.max_position_sigma_m is not None and sigma > self.max_position_sigma_m:
            return (f"position uncertainty {sigma:.4g} m exceeds the limit "
                    f"{self.max_position_sigma_m:g} m ([positioning] max_position_sigma_m)")
        return ""

    def mirror_hint(self, outlined: list[OutlinedLed], camera: CameraModel) -> str:
        """When 4+ LEDs agree on no pose, but would in the mirror image of the room: say so, and
        how to fix the room file. Empty when the mirror does not help either."""
        if len(outlined) < 4 or len({f.index for f in outlined}) < 4:
            return ""
        mirror = self.room.right_handed().mirrored()
        flipped = [replace(f, led=mirror.leds[f.index], centre=f.centre.copy()) for f in outlined]
        sol = solve_pose(np.array([f.led.position for f in flipped]), np.array([f.centre for f in flipped]),
                         camera.matrix, max_residual_px=self.residual_limits(flipped, camera, loose=True),
                         max_tilt_deg=self.max_tilt_deg)
        if not sol.ok or sol.inliers.sum() < 4:
            return ""
        if self.room.surveyed_from_below:
            fix = f"remove `{MIRROR_KEY} = true` from it"
        else:
            fix = f"add `{MIRROR_KEY} = true` at its top (x as seen looking up at the ceiling)"
        twin = self.room.builtin_twin()
        if twin:
            fix += f", or use `--room {twin}`: the same LEDs, declared so"
        return (f"the {int(sol.inliers.sum())} LEDs fit only the mirror image (x -> -x) of the room file "
                f"{self.room.source}: it looks {'not ' if self.room.surveyed_from_below else ''}surveyed "
                f"seen from below; {fix}")
