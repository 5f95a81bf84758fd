"""A real rig's files are not exact: the locator must still fix a pose when the room survey is
off by a few millimetres, and still refuse a wrong ID, which is off by a luminaire spacing."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rig.model.pose import Pose
from rig.sim import Simulator
from rig.vision import Locator


def taped(room, rng, sigma_m=0.004):
    return room.with_leds(replace(led, position_m=tuple(float(v) for v in led.position + rng.normal(0, sigma_m, 3)))
                          for led in room.leds)


def test_a_few_millimetres_of_survey_error_still_gives_a_centimetre_fix(room, half_camera):
    pose = Pose.upward([1.873, 1.260, 0.256], servo_deg=25.0)
    frame = Simulator(room, half_camera).render(pose, seed=11)
    result = Locator(taped(room, np.random.default_rng(2)), half_camera).locate_bayer(frame.bayer)
    assert result.ok, result.reason
    assert len(result.leds) == len(frame.leds)
    assert np.linalg.norm(np.asarray(result.position_m) - pose.position) < 0.03


def test_a_swapped_pair_of_leds_in_the_room_file_is_dropped(room, half_camera):
    pose = Pose.upward([1.623, 1.010, 0.256], servo_deg=0.0)
    frame = Simulator(room, half_camera).render(pose, seed=12)
    a, b = room.by_id("LED13"), room.by_id("LED8")
    swapped = room.with_leds(replace(led, position_m=b.position_m) if led.id == a.id else
                             replace(led, position_m=a.position_m) if led.id == b.id else led
                             for led in taped(room, np.random.default_rng(3)).leds)
    result = Locator(swapped, half_camera).locate_bayer(frame.bayer)
    assert result.ok, result.reason           # six good LEDs of eight still agree...
    assert {"LED13", "LED8"}.isdisjoint(led.id for led in result.leds)   # ...the swapped two do not
    assert np.linalg.norm(np.asarray(result.position_m) - pose.position) < 0.04


def test_four_leds_and_a_survey_error_do_not_give_a_steep_wrong_pose():
    """Four LEDs, two of them close together, surveyed to a few mm: a pose tilted 48° and 1.3 m
    up fits their centres better than the true one. The outlines tell them apart, also when the
    solve jumps to that minimum after the centres were refined (it once came out as the fix)."""
    from rig.sim.scenarios import build

    scenario = build("survey-error", seed=1)
    locator = Locator(scenario.locator_room, scenario.locator_camera, max_tilt_deg=scenario.mount_tilt_deg,
                      **scenario.told_uncertainty)
    for index in (1, 8):
        frame = scenario.render(index)
        result = locator.locate_bayer(frame.bayer, frame.sensor.pattern, frame.sensor.black_level)
        assert result.ok, result.reason
        assert len(result.leds) == 4
        assert np.linalg.norm(np.asarray(result.position_m) - frame.pose.position) < 0.03
        assert abs(result.rpy_deg[0]) < 3 and abs(result.rpy_deg[1]) < 3
