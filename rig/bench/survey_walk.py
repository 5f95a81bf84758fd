"""`vlp-rig bench --scenario survey-walk`: the self-survey against the truth.

Three cases, each from a simulated walk (rig.sim.survey_walk) with the camera height known to
±2 mm, the mount level to ~0.3°, the luminaires' mean height measured once to ±2 mm (the scale),
a rough room file tens of centimetres off as the start, and 1 % of the sightings given a wrong ID:

- thesis room, 40 frames, rendered (ring/hotspot downlights, non-ideal keying, the 2x2-binned
  1640x1232 mode) and located by the Locator with the rough room: the luminaires' error after
  turning and shifting the solution onto the truth in x, y (median, p95, max; heights included),
  the normalised error of their sigmas (1: honest), and the pose error of fresh frames located
  with the true room, the self-surveyed room and a tape survey 1-3 cm off;
- a room of 48 luminaires over 10 x 8 m with a raised end, 120 frames of projected centres with
  the centre noise the Locator measures (rendering 120 frames takes too long for a bench): the
  error and the solve's CPU time;
- a walk in two parts of that room that no frame links: it must be refused, naming the groups.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from rig.calib.selfsurvey import (HeightReference, SelfSurveyError, SolveOptions, WalkFrame, moved_by,
                                  normalised_errors, rigid_xy_fit, solve_self_survey, surveyed_room, xyz)
from rig.calib.survey import Sighting
from rig.calib.walk_frames import usable_fixes
from rig.evaluation import pose_errors
from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.sim import survey_walk as sw
from rig.stats import summary_stats

NAME = "survey-walk"
CAMERA_HEIGHT_M = 0.256
WRONG_ID_RATE = 0.01
BINNED = (1640, 1232)


def run(seed: int = 0, quick: bool = False, progress=None) -> dict:
    """Every case's figures (one summary, as the bench prints it)."""
    rng = np.random.default_rng(seed + 2025)
    return {"scenario": NAME, "thesis": thesis_case(rng, 16 if quick else 40, 6 if quick else 20, progress),
            "big_room": big_room_case(rng, 60 if quick else 120), "disconnected": disconnected_case(rng)}


def _options(room: Room, rng) -> SolveOptions:
    measured = float(room.positions[:, 2].mean() + rng.normal(0, 0.002))
    return SolveOptions(CAMERA_HEIGHT_M, heights=(HeightReference(measured, None, 0.002),))


def _scores(result, room: Room) -> dict:
    truth = room.positions
    onto = moved_by(lambda p: rigid_xy_fit(p, truth))
    error = np.linalg.norm(onto(result.positions) - truth, axis=1)
    return {"luminaire_error_m": summary_stats(error), "height_error_m": summary_stats(
                np.abs(onto(result.positions)[:, 2] - truth[:, 2])),
            "nees": float(np.mean(normalised_errors(result, truth))), "rms_px": result.rms_px,
            "frames_used": len(result.used_frames), "frames_dropped": len(result.dropped_frames),
            "outliers": len(result.outliers)}


def thesis_case(rng, walk: int, fresh: int, progress=None) -> dict:
    from rig.sim.scenarios import build
    from rig.vision.locator import Locator

    realistic = build("thesis-ring", quick=True)
    room, camera = realistic.room, realistic.camera.scaled_to(*BINNED)
    rough = sw.rough_room(room, rng)
    xr, yr = sw.footprint(room, 0.2)
    locator = Locator(rough, camera)
    frames, swapped = [], 0
    ids = [led.id for led in room.leds]
    for shot, frame in _rendered(realistic, room, camera, sw.walk_shots(rng, walk, xr, yr, CAMERA_HEIGHT_M), progress):
        found = locator.locate_bayer(frame.bayer, frame.sensor.pattern, frame.sensor.black_level)
        fixes = usable_fixes(found)
        seen, n = sw.with_wrong_ids([(f.id, f.center_px) for f in fixes], ids, rng, WRONG_ID_RATE)
        swapped += n
        frames.append(WalkFrame(shot.stem, [Sighting(i, tuple(c)) for i, c in seen], camera.size,
                                sigmas_px=[f.sigma_px for f in fixes]))
    started = time.process_time()
    result = solve_self_survey(rough, camera, frames, _options(room, rng))
    cpu = time.process_time() - started
    surveyed = surveyed_room(result, rough, [], CAMERA_HEIGHT_M)
    onto = moved_by(lambda p: rigid_xy_fit(p, room.positions))
    aligned = surveyed.with_leds(replace(led, position_m=xyz(p))
                                 for led, p in zip(surveyed.leds, onto(surveyed.positions)))
    rooms = {"true": room, "self-surveyed": aligned, "tape 1-3 cm": sw.taped_room(room, rng)}
    fresh_shots = sw.walk_shots(rng, fresh, xr, yr, CAMERA_HEIGHT_M, point="F")
    poses = _fresh_errors(realistic, room, camera, rooms, fresh_shots, progress)
    return {"frames": walk, "wrong_ids": swapped, "solve_cpu_s": cpu, **_scores(result, room), "fresh": poses,
            "rendered": f"{camera.width}x{camera.height} (2x2 binned), ring/hotspot downlights, located by the Locator"}


def _rendered(realistic, room, camera, shots, progress):
    from rig.sim.render import Simulator

    sim = Simulator(room, camera, scene=realistic.scene)
    for shot in shots:
        yield shot, sim.render(shot.pose, seed=shot.iteration)
        if progress is not None:
            progress()


def _fresh_errors(realistic, room, camera, rooms: dict, shots, progress) -> dict:
    from rig.vision.locator import Locator

    # the tape's room is declared as well known as it is (2 cm a luminaire), as a user would, or its
    # luminaires fail the pose's consistency test (5 mrad, ~1.2 cm at the ceiling)
    locators = {name: Locator(r, camera) for name, r in rooms.items()}
    locators["tape 1-3 cm"] = Locator(rooms["tape 1-3 cm"], camera, survey_sigma_m=0.02, consistency_rad=0.015)
    errors: dict[str, list[float]] = {name: [] for name in rooms}
    fixes = {name: 0 for name in rooms}
    for shot, frame in _rendered(realistic, room, camera, shots, progress):
        for name, locator in locators.items():
            found = locator.locate_bayer(frame.bayer, frame.sensor.pattern, frame.sensor.black_level)
            if found.ok:
                fixes[name] += 1
                errors[name].append(pose_errors(found.position_m, shot.pose.position)["error_3d_m"])
    return {name: {"fixes": fixes[name], "frames": len(shots), "error_3d_m": summary_stats(errors[name])}
            for name in rooms}


def _projected_frames(room: Room, camera: CameraModel, rng, shots, wrong_rate: float) -> list[WalkFrame]:
    ids = [led.id for led in room.leds]
    frames = []
    for shot in shots:
        seen, _ = sw.with_wrong_ids(sw.projected_sightings(room, camera, shot.pose, rng), ids, rng, wrong_rate)
        frames.append(WalkFrame(shot.stem, [Sighting(i, c) for i, c in seen], camera.size))
    return frames


def big_room_case(rng, walk: int) -> dict:
    room, camera = sw.big_room(), CameraModel.load().scaled_to(*BINNED)
    frames = _projected_frames(room, camera, rng, sw.walk_shots(rng, walk, (0.3, 9.7), (0.3, 7.7), CAMERA_HEIGHT_M),
                               WRONG_ID_RATE)
    started = time.process_time()
    try:
        result = solve_self_survey(sw.rough_room(room, rng), camera, frames, _options(room, rng))
    except SelfSurveyError as exc:
        return {"frames": walk, "refused": str(exc), "solve_cpu_s": time.process_time() - started}
    return {"frames": walk, "solve_cpu_s": time.process_time() - started, **_scores(result, room),
            "centres": f"projected, {sw.CENTRE_NOISE_PX} px noise per coordinate (not rendered)"}


def disconnected_case(rng) -> dict:
    """A walk under the two ends of the big room only: refused, the groups named."""
    room, camera = sw.big_room(), CameraModel.load().scaled_to(*BINNED)
    shots = (sw.walk_shots(rng, 30, (0.3, 3.2), (0.3, 7.7), CAMERA_HEIGHT_M)
             + sw.walk_shots(rng, 30, (6.8, 9.7), (0.3, 7.7), CAMERA_HEIGHT_M, point="V"))
    try:
        solve_self_survey(sw.rough_room(room, rng), camera, _projected_frames(room, camera, rng, shots, 0.0),
                          _options(room, rng))
    except SelfSurveyError as exc:
        return {"refused": True, "reason": str(exc)}
    return {"refused": False, "reason": "solved a walk that never links its two ends"}


def format_summary(s: dict) -> str:
    t, b, d = s["thesis"], s["big_room"], s["disconnected"]
    lines = [f"== {NAME}: the self-survey (survey solve) against the truth",
             f"   thesis room, {t['frames']} frames rendered ({t['rendered']}), {t['wrong_ids']} wrong ID(s) "
             f"put in, {t['frames_used']} frames used, {t['outliers']} sighting(s) left out, RMS {t['rms_px']:.2f} px, "
             f"solved in {t['solve_cpu_s']:.1f} s CPU",
             "   " + _error_line("luminaire error (3D, after aligning x, y, turn)", t["luminaire_error_m"])
             + f"; normalised error {t['nees']:.2f} (1 = honest sigma)"]
    for name, f in t["fresh"].items():
        lines.append(f"   fresh frames with the {name} room: {f['fixes']} of {f['frames']} located, "
                     + _error_line("pose error 3D", f["error_3d_m"]))
    if "refused" in b:
        lines.append(f"   48 luminaires, 10 x 8 m, {b['frames']} frames: REFUSED ({b['solve_cpu_s']:.1f} s): {b['refused']}")
    else:
        lines.append(f"   48 luminaires, 10 x 8 m (raised end), {b['frames']} frames of {b['centres']}: "
                     f"solved in {b['solve_cpu_s']:.1f} s CPU, {b['outliers']} sighting(s) left out, "
                     + _error_line("luminaire error", b["luminaire_error_m"]) + f"; normalised error {b['nees']:.2f}")
    lines.append(f"   a walk that never links the room's two ends: {'refused' if d['refused'] else 'NOT refused'}: "
                 f"{d['reason']}")
    return "\n".join(lines)


def _error_line(label: str, stats: dict) -> str:
    if not stats or stats.get("median") != stats.get("median"):
        return f"{label} n/a"
    return (f"{label} median {100 * stats['median']:.2f} cm, p95 {100 * stats['p95']:.2f} cm, "
            f"max {100 * stats['max']:.2f} cm")
