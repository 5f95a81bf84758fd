"""`vlp-rig survey solve`: the room surveyed from a walk, without a tape.

Walks are simulated with ground truth (rig.sim.survey_walk): projected centres with the
Locator's centre noise for the solver's own tests, rendered frames located by the pipeline for the
command's. The rough room file given is the truth tens of centimetres off; the scale comes from
the luminaires' mean height, measured to ±2 mm.
"""

from __future__ import annotations

import json
import re
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from rig.calib.selfsurvey import (HeightReference, SelfSurveyError, SolveOptions, WalkFrame, moved_by,
                                  normalised_errors, rigid_xy_fit, solve_self_survey, surveyed_room)
from rig.calib.survey import Sighting
from rig.cli import main
from rig.imaging.raw import tiff_bytes
from rig.model.pose import Pose
from rig.model.room import Led, Room
from rig.sim import survey_walk as sw
from rig.sim.render import Simulator

HEIGHT = 0.256


def _walk(room, camera, rng, count, x_range=None, y_range=None, point="W"):
    xr, yr = sw.footprint(room, 0.2)
    shots = sw.walk_shots(rng, count, x_range or xr, y_range or yr, HEIGHT, point=point)
    frames = [WalkFrame(s.stem, [Sighting(i, c) for i, c in sw.projected_sightings(room, camera, s.pose, rng)],
                        camera.size) for s in shots]
    return frames, shots


def _options(room, rng, **kw):
    measured = float(room.positions[:, 2].mean() + rng.normal(0, 0.002))
    return SolveOptions(HEIGHT, heights=(HeightReference(measured),), **kw)


def _errors(result, truth):
    return np.linalg.norm(moved_by(lambda p: rigid_xy_fit(p, truth))(result.positions) - truth, axis=1)


def test_a_walk_recovers_the_thesis_room_with_honest_sigmas(room, half_camera, rng):
    frames, _ = _walk(room, half_camera, rng, 30)
    result = solve_self_survey(sw.rough_room(room, rng), half_camera, frames, _options(room, rng))
    errors = _errors(result, room.positions)
    assert errors.max() < 0.01                       # every luminaire, heights included, within 1 cm
    assert 0.3 < normalised_errors(result, room.positions).mean() < 3
    assert not result.outliers and not result.dropped_frames
    assert all(f.rms_px < 1.0 for f in result.used_frames)


def test_heights_are_estimated_where_the_ceiling_is_not_flat(room, half_camera, rng):
    raised = room.with_leds(replace(led, position_m=(*led.position_m[:2], led.position_m[2] + 0.20))
                            if led.id in ("LED8", "LED12") else led for led in room.leds)
    frames, _ = _walk(raised, half_camera, rng, 30)
    result = solve_self_survey(sw.rough_room(raised, rng), half_camera, frames, _options(raised, rng))
    assert _errors(result, raised.positions).max() < 0.01
    heights = {led.id: led.position_m[2] for led in result.leds}
    assert heights["LED8"] - heights["LED7"] == pytest.approx(0.20, abs=0.01)


def test_wrong_ids_are_left_out_and_reported(room, half_camera, rng):
    frames, _ = _walk(room, half_camera, rng, 30)
    # two sightings named as another luminaire, as a decoder's mistake would
    wrong = []
    for frame in (frames[3], frames[17]):
        s = frame.sightings[0]
        other = next(led.id for led in room.leds if led.id not in {x.led_id for x in frame.sightings})
        frame.sightings[0] = Sighting(other, s.center_px)
        wrong.append((frame.name, other))
    result = solve_self_survey(sw.rough_room(room, rng), half_camera, frames, _options(room, rng))
    assert sorted((o.frame, o.led_id) for o in result.outliers) == sorted(wrong)
    assert _errors(result, room.positions).max() < 0.01
    reports = {f.name: f for f in result.frames}
    assert all(reports[name].outliers == [led_id] for name, led_id in wrong)


def test_origin_and_x_axis_define_the_frame(room, half_camera, rng):
    frames, _ = _walk(room, half_camera, rng, 30)
    result = solve_self_survey(sw.rough_room(room, rng), half_camera, frames,
                               _options(room, rng, origin="LED13", x_axis="LED7"))
    by_id = {led.id: led.position_m for led in result.leds}
    assert by_id["LED13"][:2] == pytest.approx([0, 0], abs=1e-9)
    assert by_id["LED7"][1] == pytest.approx(0, abs=1e-9) and by_id["LED7"][0] > 1
    # the thesis's LED13 -> LED7 runs along its x already: the frame is the truth shifted
    truth = room.positions - [*room.by_id("LED13").position_m[:2], 0]
    assert np.abs(result.positions - truth).max() < 0.01
    assert "origin under LED13" in result.frame_definition


def test_a_walk_that_never_links_two_groups_is_refused_naming_them(half_camera, rng):
    big = sw.big_room()
    left, _ = _walk(big, half_camera, rng, 25, (0.3, 3.2), (0.3, 7.7))
    right, _ = _walk(big, half_camera, rng, 25, (6.8, 9.7), (0.3, 7.7), point="V")
    with pytest.raises(SelfSurveyError) as refused:
        solve_self_survey(sw.rough_room(big, rng), half_camera, left + right, _options(big, rng))
    message = str(refused.value)
    assert "do not connect" in message and "group 1:" in message and "group 2:" in message
    named = [set(ids.split(", ")) for ids in re.findall(r"group \d+: ([^;]+)", message)]
    assert len(named) == 2 and not named[0] & named[1]
    west, east = sorted(named, key=lambda g: "L01" not in g)
    assert {"L01", "L09", "L41"} <= west and {"L08", "L16", "L48"} <= east


def test_nothing_to_fix_the_scale_is_refused(room, half_camera, rng):
    frames, _ = _walk(room, half_camera, rng, 10)
    with pytest.raises(SelfSurveyError, match="nothing fixes the scale"):
        solve_self_survey(room, half_camera, frames, SolveOptions(HEIGHT))


def test_a_luminaire_seen_from_one_place_only_is_refused(room, half_camera, rng):
    frames, _ = _walk(room, half_camera, rng, 30)
    for frame in frames[1:]:
        frame.sightings = [s for s in frame.sightings if s.led_id != "LED14"]
    seen = [f for f in frames if any(s.led_id == "LED14" for s in f.sightings)]
    if not seen:
        pytest.skip("the walk's first frame did not see LED14")
    with pytest.raises(SelfSurveyError, match="LED14"):
        solve_self_survey(sw.rough_room(room, rng), half_camera, frames, _options(room, rng))


def test_the_room_file_keeps_sigmas_and_how_it_was_surveyed(room, half_camera, rng, tmp_path):
    frames, _ = _walk(room, half_camera, rng, 30)
    result = solve_self_survey(sw.rough_room(room, rng), half_camera, frames, _options(room, rng))
    written = surveyed_room(result, room, ["walk/VLP_W_1.tiff"], HEIGHT)
    path = tmp_path / "room.toml"
    path.write_text(written.dumps())
    loaded = Room.load(path)
    assert [led.id for led in loaded.leds] == [led.id for led in room.leds]
    assert all(led.sigma_m is not None and 0 < max(led.sigma_m) < 0.01 for led in loaded.leds)
    doc = tomllib.loads(path.read_text())
    assert doc["survey"]["captures"] == ["walk/VLP_W_1.tiff"] and "aligned" in doc["survey"]["frame"]
    path.write_text(path.read_text().replace("sigma_m = [", "sigma_m = [-1, ", 1))
    with pytest.raises(Exception, match="sigma_m"):
        Room.load(path)


# --- the command ------------------------------------------------------------------------------

def _rendered_walk(folder, room, camera, rng, count):
    folder.mkdir()
    (folder / "camera.yaml").write_text(camera.dumps())
    sim = Simulator(room, camera)
    xr, yr = sw.footprint(room, 0.2)
    shots = sw.walk_shots(rng, count, xr, yr, HEIGHT)
    for shot in shots:
        (folder / f"{shot.stem}.tiff").write_bytes(tiff_bytes(sim.render(shot.pose, seed=shot.iteration).demosaic()))
    return shots


@pytest.mark.slow
def test_survey_solve_writes_a_room_that_locate_then_uses(room, half_camera, rng, tmp_path, capsys):
    walk = tmp_path / "walk"
    _rendered_walk(walk, room, half_camera, rng, 14)
    rough = tmp_path / "rough.toml"
    rough.write_text(sw.rough_room(room, rng).dumps())
    out, picture = tmp_path / "room.toml", tmp_path / "ceiling.png"
    args = ["survey", "solve", str(walk), "--like", str(rough), "--out", str(out), "--camera-height", "0.256",
            "--ceiling-height", "2.71", "--origin", "LED13", "--x-axis", "LED7"]
    try:
        import matplotlib  # noqa: F401   (optional: the dev extra)
        args += ["--map", str(picture), "--previous", str(rough)]
    except ImportError:
        picture = None
    assert main(args) == 0
    printed = capsys.readouterr().out
    used = int(printed.split(" of 14 frames used")[0].split()[-1])
    assert used >= 12 and f"wrote {out}" in printed
    solved = Room.load(out)
    truth = room.positions - [*room.by_id("LED13").position_m[:2], 0]
    assert np.abs(solved.positions - truth).max() < 0.01
    if picture is not None:
        assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a fresh frame located with the surveyed room lands where it truly is (in that frame)
    fresh = tmp_path / "fresh"
    shots = _rendered_walk(fresh, room, half_camera, np.random.default_rng(7), 1)
    assert main(["locate", "--json", "--room", str(out), str(fresh)]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["ok"], line
    expected = shots[0].pose.position - [*room.by_id("LED13").position_m[:2], 0]
    assert np.linalg.norm(np.array(line["position_m"]) - expected) < 0.02


@pytest.mark.parametrize("extra, message", [
    (["--like", "builtin:thesis", "--camera-height", "0.256", "--ceiling-height", "2.71"], "no such capture"),
    (["--like", "builtin:thesis", "--camera-height", "0.256", "--led-height", "LED7"], "ID=METRES"),
    (["--like", "builtin:thesis", "--camera-height", "3", "--ceiling-height", "2.71"], "above the camera"),
])
def test_bad_arguments_are_one_line_errors(extra, message, tmp_path, capsys):
    assert main(["survey", "solve", str(tmp_path / "missing.tiff"), "--out", str(tmp_path / "o.toml"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o.toml").exists()


def test_a_track_recording_alone_is_refused_saying_why(tmp_path, capsys):
    record = tmp_path / "walk.mcap"
    record.write_bytes(b"\x89MCAP0\r\n")
    assert main(["survey", "solve", str(record), "--like", "builtin:thesis", "--out", str(tmp_path / "o.toml"),
                 "--camera-height", "0.256", "--ceiling-height", "2.71"]) == 2
    err = capsys.readouterr().err.strip()
    assert "poses only" in err and len(err.splitlines()) == 1


def test_walk_guidance_pins_luminaires_as_frames_come_in(room, half_camera, rng):
    from rig.calib.selfsurvey import walk_progress

    frames, _ = _walk(room, half_camera, rng, 30)
    rough, options = sw.rough_room(room, rng), _options(room, rng)
    early = walk_progress(rough, half_camera, frames[:2], options)
    assert early.why and not early.pinned and early.next_led in [led.id for led in room.leds]
    done = walk_progress(rough, half_camera, frames, options)
    assert not done.why and sorted(done.pinned) == sorted(led.id for led in room.leds) and done.next_led is None


def _frames_at(room, camera, rng, spots):
    """Frames taken where a person put the rig for each (x, y, heading): a few cm and degrees off."""
    frames = []
    for n, (x, y, heading) in enumerate(spots):
        where = [x + rng.normal(0, 0.03), y + rng.normal(0, 0.03), HEIGHT + rng.normal(0, sw.HEIGHT_SIGMA_M)]
        pose = Pose.upward(where, heading + rng.normal(0, 3), *rng.normal(0, sw.TILT_SIGMA_DEG, 2))
        frames.append(WalkFrame(f"VLP_G_{n + 1}", [Sighting(i, c) for i, c in sw.projected_sightings(room, camera, pose, rng)],
                                camera.size))
    return frames


def _grid_room() -> Room:
    """12 luminaires 1.2 m apart over 4.8 x 3.6 m: more than one frame sees."""
    return Room(tuple(Led(f"L{n + 1:02d}", 1000.0 + 500 * n, (0.6 + 1.2 * (n % 4), 0.6 + 1.2 * (n // 4), 2.70), 0.15)
                      for n in range(12)), "<grid>")


def _pinned_all(progress) -> bool:
    return not progress.why and not progress.loose


@pytest.mark.slow
def test_following_the_walk_guidance_pins_every_luminaire_in_fewer_frames_than_random_positions(half_camera):
    from rig.calib.selfsurvey import walk_progress

    room, rng = _grid_room(), np.random.default_rng(3)
    rough, options = sw.rough_room(room, rng), _options(room, rng)
    xr, yr = sw.footprint(room, 0.2)
    frames = _frames_at(room, half_camera, rng, [(rng.uniform(*xr), rng.uniform(*yr), 0.0)])
    while not _pinned_all(progress := walk_progress(rough, half_camera, frames, options)) and len(frames) < 30:
        assert progress.spot.target == progress.next_led or progress.why
        frames += _frames_at(room, half_camera, rng, [(progress.spot.x_m, progress.spot.y_m, progress.spot.heading_deg)])
    guided = len(frames)
    assert guided < 15
    for seed in (1, 2, 3):
        rng = np.random.default_rng(seed)
        spots = [(rng.uniform(*xr), rng.uniform(*yr), rng.uniform(0, 360)) for _ in range(guided)]
        progress = walk_progress(rough, half_camera, _frames_at(room, half_camera, rng, spots), options)
        assert not _pinned_all(progress), f"{guided} frames at random positions pinned them all too"


def test_the_next_spot_frames_the_loosest_luminaire_with_a_pinned_neighbour(half_camera):
    from rig.calib.walk_guide import next_spot

    room = _grid_room()
    ids = [led.id for led in room.leds]
    sigmas = np.full(len(ids), 0.003)
    sigmas[ids.index("L12")] = 0.04
    spot = next_spot(ids, room.positions, sigmas, np.empty((0, 2)), half_camera, HEIGHT, 0.01)
    assert spot.target == "L12" and spot.partner in ("L08", "L11") and {"L12", spot.partner} <= set(spot.in_view)
    pose = Pose.upward([spot.x_m, spot.y_m, HEIGHT], spot.heading_deg)
    seen = {i for i, _ in sw.projected_sightings(room, half_camera, pose, np.random.default_rng(0), 0.0)}
    assert set(spot.in_view) <= seen
    assert next_spot(ids, room.positions, np.full(len(ids), 0.003), np.empty((0, 2)), half_camera, HEIGHT, 0.01) is None


def test_the_next_spot_moves_away_from_where_frames_were_taken(half_camera):
    from rig.calib.walk_guide import next_spot

    room = _grid_room()
    ids = [led.id for led in room.leds]
    sigmas = np.full(len(ids), 0.003)
    sigmas[ids.index("L06")] = 0.02
    first = next_spot(ids, room.positions, sigmas, np.empty((0, 2)), half_camera, HEIGHT, 0.01)
    second = next_spot(ids, room.positions, sigmas, np.array([[first.x_m, first.y_m]]), half_camera, HEIGHT, 0.01)
    assert np.hypot(second.x_m - first.x_m, second.y_m - first.y_m) > 0.3 and "L06" in second.in_view


def test_the_touchscreen_survey_page_shows_the_walk_guidance(room, half_camera, rng):
    from rig.calib.selfsurvey import walk_progress
    from rig.calib.solve_cli import survey_view
    from rig.devices.display.base import ScreenView
    from rig.devices.display.sim import SimDisplay
    from rig.protocols.nextion_spec import GUI

    frames, _ = _walk(room, half_camera, rng, 30)
    rough, options = sw.rough_room(room, rng), _options(room, rng)
    progress = walk_progress(rough, half_camera, frames[:12], options)
    display = SimDisplay()
    try:
        display.start(lambda command: None)
        display.show(ScreenView(survey=survey_view("VLP_W_12.tiff", progress, [], len(room.leds))))
        assert display.flush(10.0)
        emu = display.emulator
        assert emu.page == "survey"
        pinned = display.shows("survey.t_pinned")
        assert pinned == f"{len(progress.pinned)}/8 pinned +-1 cm"
        if progress.spot is not None:
            x, y = re.search(r"go to x (-?[\d.]+) y (-?[\d.]+) m, heading (\d+) deg", display.shows("survey.t_next")).groups()[:2]
            assert (float(x), float(y)) == (round(progress.spot.x_m, 2), round(progress.spot.y_m, 2))
        else:
            assert display.shows("survey.t_next") == "all pinned: run survey solve"
        assert display.shows("survey.t_sframe") == "VLP_W_12.tiff: 12 frame(s)"
        assert [e for e in emu.errors if e[0]] == [] and all(GUI.check_instruction(c) is None for c in emu.commands if c)
    finally:
        display.close()


@pytest.mark.slow
def test_survey_walk_with_a_display_prints_the_next_floor_position(tmp_path, room, half_camera, rng, capsys):
    walk = tmp_path / "walk"
    _rendered_walk(walk, room, half_camera, rng, 3)
    rough = tmp_path / "rough.toml"
    rough.write_text(sw.rough_room(room, rng).dumps())
    assert main(["survey", "walk", str(walk), "--like", str(rough), "--camera-height", "0.256",
                 "--ceiling-height", "2.71", "--display", "sim"]) == 0
    out = capsys.readouterr()
    lines = out.out.strip().splitlines()
    assert len(lines) == 3 and all(re.search(r"go to x -?[\d.]+ y -?[\d.]+ m, heading \d+°", line) for line in lines[1:]), lines
    assert "did not take" not in out.err
