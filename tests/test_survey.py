"""`vlp-rig survey check`: an LED taped 3 cm from where the room file says is found and corrected.

The simulator renders the thesis room as it really is; the room file given to the check has
LED7 moved by 3 cm (2.0 cm in x, -2.24 cm in y). The check must flag LED7 alone and put it back
within 5 mm, from captures at the thesis grid's known floor points with unknown rotations
(free poses) or with the truth poses (fixed).
"""

from __future__ import annotations

import json
import re
from dataclasses import replace

import cv2
import numpy as np
import pytest

from rig.calib.survey import Sighting, Station, SurveyError, check_survey, rotation_from_bearings
from rig.cli import main
from rig.model.pose import Pose, rot_x, rot_z
from rig.model.room import Room
from rig.sim.shots import grid_shots
from rig.sim.render import Simulator

SHIFT = (0.020, -0.0224, 0.0)       # 3.0 cm


def _displaced(room: Room, led_id: str = "LED7") -> Room:
    return room.with_leds(replace(led, position_m=tuple(np.add(led.position_m, SHIFT))) if led.id == led_id
                          else led for led in room.leds)


def _stations(room, camera, rng, centre_noise_px=0.3, position_noise_m=0.002, tilt_deg=1.0, step=80.0):
    """Captures at the thesis grid, the rig tilted a little; centres are projections plus noise."""
    sim = Simulator(room, camera)
    stations, truths = [], []
    for shot in grid_shots(step):
        pose = Pose.upward(shot.pose.position, shot.servo_deg, *rng.normal(0, tilt_deg, 2))
        sightings = []
        for led in room.leds:
            if pose.to_camera(led.position[None])[0, 2] <= 0:
                continue
            px = sim.project(pose, led.position[None])[0] + rng.normal(0, centre_noise_px, 2)
            if 0 <= px[0] < camera.width and 0 <= px[1] < camera.height:
                sightings.append(Sighting(led.id, (float(px[0]), float(px[1]))))
        known = shot.pose.position + rng.normal(0, position_noise_m, 3)
        stations.append(Station(shot.stem, known, None, sightings))
        truths.append(pose)
    return stations, truths


@pytest.mark.slow
def test_a_displaced_led_is_found_and_corrected_with_free_poses(room, half_camera, rng):
    stations, _ = _stations(room, half_camera, rng)
    result = check_survey(_displaced(room), half_camera, stations, mode="free")
    assert [led.id for led in result.flagged] == ["LED7"]
    led7 = next(led for led in result.leds if led.id == "LED7")
    assert led7.distance_m == pytest.approx(0.03, abs=0.005)
    corrected = result.corrected_room(_displaced(room))
    errors = np.linalg.norm(corrected.positions - room.positions, axis=1)
    assert errors[[led.id for led in room.leds].index("LED7")] < 0.005
    # Only the flagged LED is moved; the others keep their surveyed values exactly.
    untouched = [i for i, led in enumerate(room.leds) if led.id != "LED7"]
    assert np.array_equal(corrected.positions[untouched], _displaced(room).positions[untouched])
    assert result.rms_px < 1.0


def test_fixed_truth_poses_put_every_led_within_millimetres(room, half_camera, rng):
    stations, truths = _stations(room, half_camera, rng, position_noise_m=0.0)
    stations = [replace(st, position_m=pose.position, rotation=pose.rotation) for st, pose in zip(stations, truths)]
    result = check_survey(_displaced(room), half_camera, stations, mode="fixed")
    assert [led.id for led in result.flagged] == ["LED7"]
    assert sorted(led.id for led in result.leds) == sorted(led.id for led in room.leds)
    for led in result.leds:
        error = np.linalg.norm(led.estimate_m - room.by_id(led.id).position)
        # LEDs at the grid's edge are seen by few captures, far off-axis: looser, but within 4 sigma.
        assert error < (0.002 if led.stations >= 20 else 0.005)
        assert error < 4 * np.linalg.norm(led.std_m) + 0.0005


@pytest.mark.slow
def test_a_correct_room_file_passes(room, half_camera, rng):
    stations, _ = _stations(room, half_camera, rng)
    result = check_survey(room, half_camera, stations)
    assert result.flagged == []
    assert sorted(led.id for led in result.leds) == sorted(led.id for led in room.leds)
    assert all(led.distance_m < (0.003 if led.stations >= 20 else 0.006) for led in result.leds)


@pytest.mark.slow
def test_a_misidentified_led_in_one_capture_does_not_move_the_fit(room, half_camera, rng):
    stations, _ = _stations(room, half_camera, rng)
    victim = next(st for st in stations if {"LED8", "LED12"} <= {s.led_id for s in st.sightings}
                  and len(st.sightings) >= 4)
    for s in victim.sightings:           # swap two IDs in one frame
        s.led_id = {"LED8": "LED12", "LED12": "LED8"}.get(s.led_id, s.led_id)
    result = check_survey(room, half_camera, stations)
    assert result.flagged == []
    assert result.rejected_sightings >= 2


def test_too_few_captures_is_an_error(room, half_camera, rng):
    stations, _ = _stations(room, half_camera, rng)
    with pytest.raises(SurveyError, match="usable capture"):
        check_survey(room, half_camera, stations[:1])


def test_rotation_from_bearings_recovers_a_rotation(rng):
    rotation = rot_x(7.0) @ rot_z(123.0)
    directions = rng.normal(size=(3, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    assert rotation_from_bearings(directions @ rotation.T, directions) == pytest.approx(rotation, abs=1e-9)


@pytest.fixture(scope="module")
def capture_folder(tmp_path_factory, half_camera):
    """24 rendered captures (12 grid points, servo at 0° and 320°), named as the rig names them."""
    room = Room.load()
    folder = tmp_path_factory.mktemp("captures")
    sim = Simulator(room, half_camera)
    lines = []
    for n, shot in enumerate(grid_shots(320.0)):
        frame = sim.render(shot.pose, seed=n)
        grey = frame.demosaic().mean(axis=2).astype(np.uint16)
        cv2.imwrite(str(folder / f"{shot.stem}.png"), grey)
        lines.append(json.dumps(frame.truth_json(f"{shot.stem}.png")))
    (folder / "truth.jsonl").write_text("\n".join(lines) + "\n")
    half_camera.save(folder / "camera.yaml")
    _displaced(room).save(folder / "room_wrong.toml")
    return folder


@pytest.mark.slow
def test_cli_finds_the_led_in_rendered_captures_and_writes_a_corrected_room(capture_folder, room, tmp_path, capsys):
    """The whole path a user runs: images at known grid points -> LED detections -> corrected room."""
    out = tmp_path / "room_fixed.toml"
    code = main(["survey", "check", str(capture_folder / "room_wrong.toml"), str(capture_folder),
                 "--camera", str(capture_folder / "camera.yaml"), "--write-room", str(out)])
    text = capsys.readouterr().out
    assert code == 1                       # something disagrees
    found = re.search(r"than 1 cm off: LED7 by (\d+\.\d) cm", text)
    assert found and float(found.group(1)) == pytest.approx(3.0, abs=0.5), text
    fixed = Room.load(out)
    assert np.linalg.norm(fixed.by_id("LED7").position - room.by_id("LED7").position) < 0.005


@pytest.mark.slow
def test_cli_with_truth_poses_and_centres_as_json(capture_folder, room, capsys):
    code = main(["survey", "check", str(capture_folder / "room_wrong.toml"), str(capture_folder),
                 "--camera", str(capture_folder / "camera.yaml"), "--truth", str(capture_folder / "truth.jsonl"),
                 "--poses", "fixed", "--centres", "truth", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 1
    flagged = [led for led in doc["leds"] if led["flagged"]]
    assert [led["id"] for led in flagged] == ["LED7"]
    assert flagged[0]["distance_cm"] == pytest.approx(3.0, abs=0.5)
    assert doc["captures"] == 24


def test_cli_refuses_captures_not_named_after_a_grid_point(tmp_path, capsys):
    image = tmp_path / "photo.png"
    cv2.imwrite(str(image), np.zeros((16, 16), np.uint8))
    assert main(["survey", "check", "--centres", "vision", str(tmp_path / "nothing.toml"), str(image)]) == 2
    assert "nothing.toml" in capsys.readouterr().err
    Room.load().save(tmp_path / "room.toml")
    assert main(["survey", "check", str(tmp_path / "room.toml"), str(image)]) == 2
    assert "VLP_<Point>_<Iteration>" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_reads_floor_points_from_a_json_file_and_names_a_bad_one(capture_folder, tmp_path, capsys):
    bad = tmp_path / "points.json"
    bad.write_text("[1, 2, 3]")
    assert main(["survey", "check", str(capture_folder / "room_wrong.toml"), str(capture_folder),
                 "--points", str(bad)]) == 2
    assert "points.json" in capsys.readouterr().err
    unknown = tmp_path / "other.json"
    unknown.write_text(json.dumps({"A1": [1.0, 1.0, 0.0]}))
    assert main(["survey", "check", str(capture_folder / "room_wrong.toml"), str(capture_folder),
                 "--points", str(unknown)]) == 2
    assert "is not among A1" in capsys.readouterr().err


# --- a check that measured nothing says so ---------------------------------------------------

@pytest.mark.slow
def test_captures_at_one_point_only_are_too_uncertain_to_vouch_for_the_room(room, half_camera, rng):
    """One session at one floor point: the LEDs' depths are barely known (the user saw ±30-40 cm)."""
    from rig.calib.survey import survey_doubts

    stations, _ = _stations(room, half_camera, rng, step=40.0)
    one_point = [st for st in stations if st.name.startswith("VLP_6_")]
    result = check_survey(room, half_camera, one_point)
    doubts = survey_doubts(result, 0.01)
    assert any("known only to" in d for d in doubts), doubts


@pytest.mark.slow
def test_an_led_no_capture_saw_twice_leaves_the_check_inconclusive(room, half_camera, rng):
    from rig.calib.survey import survey_doubts

    stations, _ = _stations(room, half_camera, rng)
    seen_once = False
    for st in stations:
        if any(s.led_id == "LED3" for s in st.sightings) and not seen_once:
            seen_once = True
            continue
        st.sightings = [s for s in st.sightings if s.led_id != "LED3"]
    doubts = survey_doubts(check_survey(room, half_camera, stations), 0.01)
    assert any("not estimated" in d and "LED3" in d for d in doubts), doubts


@pytest.mark.slow
def test_a_complete_check_has_no_doubts(room, half_camera, rng):
    from rig.calib.survey import survey_doubts

    stations, _ = _stations(room, half_camera, rng)
    assert survey_doubts(check_survey(room, half_camera, stations), 0.01) == []


@pytest.mark.slow
def test_captures_that_do_not_fit_the_room_make_the_check_fail(room, half_camera, rng):
    """Most sightings outliers (here: the IDs scrambled in every capture)."""
    from rig.calib.survey import survey_doubts

    stations, _ = _stations(room, half_camera, rng)
    ids = [led.id for led in room.leds]
    for st in stations:
        for s in st.sightings:
            s.led_id = ids[(ids.index(s.led_id) + 3) % len(ids)]
    result = check_survey(room, half_camera, stations)
    assert any("outliers" in d for d in survey_doubts(result, 0.01))


@pytest.mark.slow
def test_cli_at_one_point_fails_with_the_reason(capture_folder, room, tmp_path, capsys):
    """`survey check` on the captures of one floor point: not "every LED is within 1 cm"."""
    one = tmp_path / "one"
    one.mkdir()
    for f in capture_folder.glob("VLP_6_*.png"):
        (one / f.name).write_bytes(f.read_bytes())
    for f in capture_folder.glob("VLP_7_*.png"):
        (one / f.name).write_bytes(f.read_bytes())
    code = main(["survey", "check", str(capture_folder / "room_wrong.toml"), str(one),
                 "--camera", str(capture_folder / "camera.yaml")])
    text = capsys.readouterr().out
    assert code == 1
    assert "not checked:" in text and "every LED is within" not in text


@pytest.mark.slow
def test_cli_takes_the_camera_file_beside_the_captures(capture_folder, room, capsys):
    """No --camera: the captures' own camera.yaml is used, as `locate` does."""
    main(["survey", "check", str(capture_folder / "room_wrong.toml"), str(capture_folder), "--truth",
          str(capture_folder / "truth.jsonl"), "--poses", "fixed", "--centres", "truth", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert doc["camera"] == str(capture_folder / "camera.yaml")


def test_a_plan_drawn_from_below_is_told_and_checked_when_declared(room, half_camera, rng):
    """Room and floor points surveyed looking up (x mirrored): undeclared, the check says the
    captures fit only the mirror image and how to fix the file; declared, the file passes."""
    from rig.model.room import MIRROR_X
    stations, _ = _stations(room, half_camera, rng)
    drawn = [replace(st, position_m=MIRROR_X @ st.position_m) for st in stations]   # floor points too
    declared = room.mirrored()
    undeclared = Room(declared.leds, "drawn.toml")
    told = check_survey(undeclared, half_camera, drawn)
    assert "mirror image" in told.handedness and "add `surveyed_from_below = true`" in told.handedness
    result = check_survey(declared, half_camera, drawn)
    assert result.handedness == "" and result.flagged == [] and result.rms_px < 1.0
    assert sorted(led.id for led in result.leds) == sorted(led.id for led in room.leds)
    for led in result.leds:                    # reported in the file's (mirrored) coordinates
        assert np.linalg.norm(led.estimate_m - declared.by_id(led.id).position) < 0.006
