"""One disc per ID and evidence of modulation: what a frame's extra lights are called, and why."""

from __future__ import annotations

import numpy as np

from rig.model.pose import Pose
from rig.model.room import Led, Room
from rig.sim import Distractor, SceneOptions, Simulator
from rig.vision import FrequencyDecoder, Locator, RowProfile
from rig.vision.assign import assign_ids
from rig.vision.decode import FrequencyEstimate

EASY_POSE = Pose.upward([1.623, 1.010, 0.256], 30.0)


def test_a_second_disc_much_less_likely_at_an_id_stays_unassigned():
    kept, losers = assign_ids([np.array([0.98, 0.0]), np.array([0.7, 0.0]), np.array([0.0, 0.9])])
    assert kept == [0, 2]
    assert losers[1][0] == 0 and losers[1][1] > 2.0


def test_two_discs_alike_at_an_id_both_go_on_for_the_pose_to_decide():
    kept, losers = assign_ids([np.array([0.97, 0.0]), np.array([0.98, 0.0])])
    assert sorted(kept) == [0, 1] and not losers


def test_a_disc_below_the_decision_threshold_takes_no_id():
    kept, losers = assign_ids([np.array([0.5, 0.1])])
    assert kept == [] and 0 not in losers


def _flat_profile(rows: int = 200) -> RowProfile:
    return RowProfile(np.arange(rows, dtype=float), np.full(rows, 100.0), np.full(rows, 40.0), 18.9e-6)


def test_a_modulated_light_14_percent_off_its_nearest_id_is_none_with_the_figures(room):
    decoder = FrequencyDecoder(room.with_leds([led for led in room.leds if led.frequency_hz in (2000, 4000)]))
    window = FrequencyEstimate(1718.0, 6.0, 0.8, 0.7, 200, peak_ratio=300.0)
    got = decoder.decode(_flat_profile(), estimate=window)
    assert got.best == -1
    assert "-14.1 % off" in got.reason and "limit 2.9 sigma" in got.reason


def test_the_frames_row_time_uncertainty_widens_the_band():
    """The same reading 3.5 % off is its LED when the frame's row time is known to 1 %, none at 0."""
    room = Room([Led("A", 2000.0, (0.0, 0.0, 2.0), 0.15), Led("B", 4000.0, (1.0, 0.0, 2.0), 0.15)])
    decoder = FrequencyDecoder(room)
    reading = FrequencyEstimate(2070.0, 2.0, 0.8, 0.7, 200, peak_ratio=300.0)
    assert decoder.decode(_flat_profile(), estimate=reading).best == -1
    assert decoder.decode(_flat_profile(), estimate=reading, scale_sigma=0.01).best == 0


def test_a_steady_light_is_not_modulated_and_says_which_test_failed(room):
    got = FrequencyDecoder(room).decode(_flat_profile())
    assert got.best == -1
    assert got.reason.startswith("not modulated: peak ")
    assert "needs" in got.reason and "depth" in got.reason


def test_a_glint_at_an_leds_frequency_and_a_window_are_rejected_and_the_led_named_once(room, camera):
    """A reflection of LED8 (the same blink, dimmer, elsewhere on the ceiling) and an unmodulated
    lit window: LED8 is named once, at its own disc; both extras are in `rejected`, each with why."""
    window = Distractor("lamp", 0.6, position_m=(2.4, 1.6, 2.71), diameter_m=0.25)
    frame = Simulator(room, camera, scene=SceneOptions(distractors=(window,))).render(EASY_POSE, seed=3)
    led8 = room.by_id("LED8")
    moved = room.with_leds([Led("LED8", led8.frequency_hz, (led8.position_m[0] + 0.55, led8.position_m[1] - 0.35,
                                                                   led8.position_m[2]), led8.diameter_m)])
    glint = Simulator(moved, camera, scene=SceneOptions(peak_level=0.45, ambient_level=0.0)).render(EASY_POSE, seed=5)
    assert glint.leds, "the glint must be in view"
    black = frame.sensor.black_level
    bayer = np.clip(frame.bayer.astype(np.int64) + glint.bayer.astype(np.int64) - black, 0,
                    np.iinfo(frame.bayer.dtype).max).astype(frame.bayer.dtype)
    res = Locator(room, camera).locate_bayer(bayer, frame.sensor.pattern, black)
    assert res.ok, res.reason
    names = [led.id for led in res.leds + res.dropped]
    assert names.count("LED8") == 1
    truth = {led.id: led for led in frame.leds}
    led8_fix = next(led for led in res.leds + res.dropped if led.id == "LED8")
    assert np.hypot(*(np.array(led8_fix.center_px) - truth["LED8"].center_px)) < 1.0
    assert any("a second disc at LED8's frequency" in why and "unassigned" in why for why in res.rejected)
    assert any(why.split(": ", 1)[1].startswith("not modulated: peak") for why in res.rejected if ": " in why)
    assert np.linalg.norm(np.array(res.position_m) - EASY_POSE.position) < 0.01


class _UnsureOf:
    """A classifier stand-in (replacing the physics) that calls LED7's disc LED8, unsure (0.7)."""
    replaces_physics = True

    def __init__(self, room):
        self.decoder = FrequencyDecoder(room)
        self.ids = [led.id for led in room.leds]

    def scores(self, crop, profile, crop_row_time_s=None):
        s = self.decoder.scores(crop, profile)
        if np.argmax(s) == self.ids.index("LED7"):
            s = np.zeros_like(s)
            s[self.ids.index("LED8")] = 0.7
        return s


def test_a_second_disc_less_likely_at_an_id_is_rejected_before_the_pose_with_its_scores(room, camera):
    frame = Simulator(room, camera).render(EASY_POSE, seed=3)
    assert {"LED7", "LED8"} <= {led.id for led in frame.leds}
    res = Locator(room, camera, classifier=_UnsureOf(room)).locate_bayer(frame.bayer)
    assert res.ok, res.reason
    assert [led.id for led in res.leds + res.dropped].count("LED8") == 1
    why = next(w for w in res.rejected if "a second disc at LED8's frequency" in w)
    assert "score 0.70 against" in why and "nats less likely" in why and "unassigned" in why
    assert np.linalg.norm(np.array(res.position_m) - EASY_POSE.position) < 0.01
