"""The positioning pipeline on simulated frames with ground truth: IDs, centres, pose, failures."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rig.imaging.raw import dng_bytes, tiff_bytes
from rig.model.pose import Pose
from rig.model.room import Led, Room
from rig.sim import Distractor, SceneOptions, Simulator
from rig.sim.sensor import on_fraction
from rig.vision import (ConstantVelocityFilter, FrequencyDecoder, Locator, RowProfile, estimate_frequency,
                        solve_pose)
from rig.vision.pnp import reprojection

EASY_POSE = Pose.upward([1.623, 1.010, 0.256], 30.0)


@pytest.fixture(scope="module")
def full_frame(room, camera):
    return Simulator(room, camera).render(EASY_POSE, seed=3)


@pytest.fixture(scope="module")
def half_frame(room, half_camera):
    return Simulator(room, half_camera).render(Pose.upward([2.123, 1.260, 0.256], 200.0), seed=4)


def _truth(frame):
    return {led.id: led for led in frame.leds}


def test_easy_full_frame_gives_right_ids_subpixel_centres_and_centimetre_pose(room, camera, full_frame):
    res = Locator(room, camera).locate_bayer(full_frame.bayer, "BGGR", 64)
    assert res.ok, res.reason
    truth = _truth(full_frame)
    whole = {i for i, t in truth.items() if t.visible_fraction > 0.99}
    assert whole <= {led.id for led in res.leds}
    for led in res.leds:
        assert led.id in truth
        assert abs(led.frequency_hz - truth[led.id].frequency_hz) < 0.02 * truth[led.id].frequency_hz
        err = np.hypot(*(np.array(led.center_px) - truth[led.id].center_px))
        assert err < 0.4, (led.id, err)
    assert np.linalg.norm(np.array(res.position_m) - EASY_POSE.position) < 0.01
    assert np.allclose(res.rpy_deg, EASY_POSE.rpy_deg, atol=0.2)
    assert np.allclose(res.rotation, EASY_POSE.rotation, atol=3e-3)
    assert res.reprojection_rms_px < 0.5
    assert set(res.timings) == {"detect", "decode", "centre", "pose"}


def test_binned_frame_uses_the_full_resolution_camera_file(room, camera, half_frame):
    """A 2x2-binned frame with the 3280x2464 camera file: intrinsics and row time scale."""
    res = Locator(room, camera).locate_bayer(half_frame.bayer, "BGGR", 64)
    assert res.ok, res.reason
    assert np.linalg.norm(np.array(res.position_m) - half_frame.pose.position) < 0.01
    truth = _truth(half_frame)
    assert all(led.id in truth for led in res.leds) and len(res.leds) >= 4


@pytest.mark.parametrize("kind", ["tiff", "dng", "png8", "jpeg"])
def test_files_of_every_format_locate(tmp_path, room, half_camera, half_frame, kind):
    import cv2
    rgb = half_frame.demosaic()
    if kind == "tiff":
        path = tmp_path / "f.tiff"
        path.write_bytes(tiff_bytes(rgb))
    elif kind == "dng":
        path = tmp_path / "f.dng"
        path.write_bytes(dng_bytes(half_frame.bayer, "BGGR", 64, 1023))
    else:
        path = tmp_path / ("f.png" if kind == "png8" else "f.jpg")
        cv2.imwrite(str(path), (rgb >> 8).astype(np.uint8)[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
    res = Locator(room, half_camera).locate_file(path)
    assert res.ok, res.reason
    assert np.linalg.norm(np.array(res.position_m) - half_frame.pose.position) < 0.01
    assert "load" in res.timings


def test_grey_image_locates(room, half_camera, half_frame):
    grey = half_frame.demosaic().mean(axis=2).astype(np.uint16)
    res = Locator(room, half_camera).locate_image(grey)
    assert res.ok, res.reason
    assert np.linalg.norm(np.array(res.position_m) - half_frame.pose.position) < 0.01


# --- frequency decoding ----------------------------------------------------------------------

def _profile(freq_hz, rows=160, row_time_us=18.904, exposure_us=75.6, duty=0.5, phase=0.3, noise=0.0, seed=0):
    r = np.arange(500, 500 + rows, dtype=float)
    chord = 100 * np.sqrt(np.clip(1 - ((r - r.mean()) / (rows / 2)) ** 2, 0.05, 1))
    values = 600 * on_fraction(r, row_time_us * 1e-6, exposure_us * 1e-6, freq_hz, duty, phase)
    values *= 1 - 0.2 * ((r - r.mean()) / rows) ** 2           # diffuser falloff, vignetting
    values += np.random.default_rng(seed).normal(0, noise, rows)
    return RowProfile(r, values, chord, row_time_us * 1e-6)


@pytest.mark.parametrize("freq", [1000.0, 2500.0, 4500.0, 8750.0])
def test_frequency_is_measured_to_a_fraction_of_a_percent(freq):
    est = estimate_frequency(_profile(freq, noise=2.0), 700, 11000)
    assert abs(est.frequency_hz - freq) < 0.006 * freq
    assert est.sigma_hz < 60


def test_decoder_matches_and_rejects(room):
    decoder = FrequencyDecoder(room)
    led7 = room.frequencies.tolist().index(1500)
    got = decoder.decode(_profile(1500, duty=0.3))            # square wave, strong harmonics
    assert got.best == led7 and got.score > 0.9
    unmatched = decoder.decode(_profile(1750))                # halfway between two IDs
    assert unmatched.best == -1 and "matches no LED" in unmatched.reason
    steady = decoder.decode(_profile(1500, exposure_us=1e6 / 1500 * 3))   # stripes integrate away
    assert steady.best == -1 and "not modulated" in steady.reason


def test_close_frequencies_250_hz_apart_on_a_third_of_a_disc():
    room = Room(tuple(Led(f"L{i}", 1000.0 + 250 * i, (i, 0, 2.7), 0.15) for i in range(32)), "<test>")
    decoder = FrequencyDecoder(room)
    for i in (4, 13, 27):
        got = decoder.decode(_profile(room.leds[i].frequency_hz, rows=70, noise=2.0, seed=i))
        assert got.best in (i, -1)                            # rejected is allowed, wrong is not
    assert decoder.decode(_profile(room.leds[13].frequency_hz, rows=160, noise=2.0)).best == 13


# --- pose ---------------------------------------------------------------------------------

def _correspondences(room, camera, pose):
    obj = room.positions
    return obj, reprojection(pose, obj, camera.matrix)


def test_misidentified_led_is_dropped_and_pose_stays_right(room, camera):
    pose = Pose.upward([1.9, 1.2, 0.256], 45.0)
    obj, img = _correspondences(room, camera, pose)
    img = img + np.random.default_rng(1).normal(0, 0.2, img.shape)
    wrong = obj.copy()
    wrong[2] = obj[5]                                          # LED11 labelled as LED8's position
    sol = solve_pose(wrong, img, camera.matrix, max_residual_px=3.0)
    assert sol.ok
    assert not sol.inliers[2] and sol.inliers.sum() == len(obj) - 1
    assert np.linalg.norm(sol.pose.position - pose.position) < 0.005


def test_four_leds_with_one_wrong_give_no_pose(room, camera):
    pose = Pose.upward([1.9, 1.2, 0.256], 45.0)
    obj, img = _correspondences(room, camera, pose)
    obj, img = obj[:4].copy(), img[:4]
    obj[1] = room.positions[6]
    sol = solve_pose(obj, img, camera.matrix, max_residual_px=3.0)
    assert not sol.ok and "consistent" in sol.reason


class _SwapOne:
    """A learned classifier stand-in that mislabels one luminaire (replaces the physics)."""
    replaces_physics = True

    def __init__(self, room, swap_from, swap_to):
        self.decoder = FrequencyDecoder(room)
        self.ids = [led.id for led in room.leds]
        self.swap = (self.ids.index(swap_from), self.ids.index(swap_to))

    def scores(self, crop, profile, crop_row_time_s=None):
        s = self.decoder.scores(crop, profile)
        if np.argmax(s) == self.swap[0]:
            s = s[[self.swap[1] if i == self.swap[0] else self.swap[0] if i == self.swap[1] else i
                   for i in range(len(s))]]
        return s


def test_locator_catches_a_misidentified_led_from_the_classifier(room, camera, full_frame):
    res = Locator(room, camera, classifier=_SwapOne(room, "LED7", "LED3")).locate_bayer(full_frame.bayer)
    assert res.ok, res.reason
    assert "LED3" not in {led.id for led in res.leds}
    assert any(led.id == "LED3" for led in res.dropped)
    assert np.linalg.norm(np.array(res.position_m) - EASY_POSE.position) < 0.01


# --- failures -----------------------------------------------------------------------------

def test_black_frame_wrong_size_and_too_few_leds_fail_with_reasons(room, half_camera, half_frame):
    loc = Locator(room, half_camera)
    black = loc.locate_bayer(np.full((1232, 1640), 64, np.uint16))
    assert not black.ok and "0 identified" in black.reason
    wrong = loc.locate_image(np.zeros((480, 500), np.uint8))
    assert not wrong.ok and "500x480" in wrong.reason
    one = Locator(room.with_leds(room.leds[:1]), half_camera)
    frame = Simulator(one.room, half_camera).render(Pose.upward([1.0, 0.6, 0.256], 0.0), seed=1)
    res = one.locate_bayer(frame.bayer)
    assert len(frame.leds) == 1 and not res.ok and "1 identified" in res.reason
    assert len(res.leds) == 1


def test_corrupt_and_missing_files_fail_with_reasons(tmp_path, room, half_camera):
    bad = tmp_path / "bad.tiff"
    bad.write_bytes(b"II*\x00" + b"\x13" * 100)
    loc = Locator(room, half_camera)
    assert not loc.locate_file(bad).ok and "bad.tiff" in loc.locate_file(bad).reason
    assert not loc.locate_file(tmp_path / "none.png").ok


def test_lamps_and_glare_are_not_leds(room, half_camera):
    lamps = (Distractor("lamp", 0.7, position_m=(2.1, 1.3, 2.71), diameter_m=0.2),
             Distractor("glare", 0.5, center_px=(300.0, 900.0), sigma_px=40.0))
    pose = Pose.upward([2.123, 1.260, 0.256], 0.0)
    frame = Simulator(room, half_camera, scene=SceneOptions(distractors=lamps)).render(pose, seed=2)
    res = Locator(room, half_camera).locate_bayer(frame.bayer)
    assert res.ok, res.reason
    truth = _truth(frame)
    for led in res.leds + res.dropped:
        assert np.hypot(*(np.array(led.center_px) - truth[led.id].center_px)) < 1.0
    assert any("not modulated" in why for why in res.rejected)


def test_json_line_schema(room, camera, full_frame):
    res = Locator(room, camera).locate_bayer(full_frame.bayer)
    doc = res.to_json("VLP_6_1.tiff")
    # design.md's keys, in its order; fields added since come after them
    assert list(doc)[:7] == ["image", "ok", "position_m", "rpy_deg", "leds", "reprojection_rms_px", "elapsed_ms"]
    assert doc["row_time_us"] == pytest.approx(camera.row_time_us, rel=2e-3)
    assert "notes" not in doc and "border_px" not in doc
    assert list(doc)[-2:] == ["covariance", "position_sigma_m"]
    assert set(doc["leds"][0]) == {"id", "center_px", "frequency_hz", "score"}
    fail = Locator(room, camera).locate_image(np.zeros((10, 10), np.uint8)).to_json("x.png")
    assert fail["ok"] is False and fail["reason"] and "position_m" not in fail


def test_kalman_smooths_and_gates_jumps():
    rng = np.random.default_rng(0)
    kf = ConstantVelocityFilter(measurement_sigma_m=0.01)
    dt = 0.05                                                  # 20 frames per second
    truth = np.array([[0.2 * dt * t, 1.0, 0.25] for t in range(40)])
    noisy = truth + rng.normal(0, 0.01, truth.shape)
    out = np.array([kf.update(p, dt * t)[0] for t, p in enumerate(noisy)])
    assert np.abs(out[20:] - truth[20:]).mean() < 0.8 * np.abs(noisy[20:] - truth[20:]).mean()
    _, accepted = kf.update(truth[-1] + [0.5, 0, 0], 40 * dt)
    assert not accepted
    kf.update(truth[-1] + [0.5, 0, 0], 41 * dt)
    moved, accepted = kf.update(truth[-1] + [0.5, 0, 0], 42 * dt)      # the third time: it moved
    assert accepted and np.allclose(moved, truth[-1] + [0.5, 0, 0])


def test_two_luminaires_195_mm_apart_stay_two_regions(room, half_camera):
    """LED11 and LED4 are 0.195 m apart: stacked in the image by a 90° servo turn."""
    from rig.vision import DetectorSettings, FrameView, detect_regions
    pose = Pose.upward([2.81, 0.60, 0.256], 90.0)
    frame = Simulator(room, half_camera).render(pose, seed=5)
    truth = _truth(frame)
    assert {"LED11", "LED4"} <= set(truth)
    view = FrameView(frame.bayer, pattern="BGGR", black_level=64)
    regions, _ = detect_regions(view, DetectorSettings.for_room(room, half_camera))
    for led_id in ("LED11", "LED4"):
        inside = [r for r in regions if r.bbox[0] <= truth[led_id].center_px[0] < r.bbox[2]
                  and r.bbox[1] <= truth[led_id].center_px[1] < r.bbox[3]]
        assert len(inside) == 1
        other = "LED4" if led_id == "LED11" else "LED11"
        x0, y0, x1, y1 = inside[0].bbox
        assert not (x0 <= truth[other].center_px[0] < x1 and y0 <= truth[other].center_px[1] < y1)
    res = Locator(room, half_camera).locate_bayer(frame.bayer)
    assert res.ok and {"LED11", "LED4"} <= {led.id for led in res.leds}


def test_disc_cut_by_the_border_is_centred_from_its_true_edge(room, camera):
    sim = Simulator(room, camera)
    rng = np.random.default_rng(7)
    while True:                                        # a pose with one LED 45-80 % in the frame
        pose = Pose.upward([rng.uniform(1.4, 2.6), rng.uniform(0.8, 1.7), 0.256], rng.uniform(0, 320))
        truths = [sim._led_truth(led, pose, 0.0) for led in room.leds]
        cut = [t for t in truths if t is not None and 0.45 < t.visible_fraction < 0.8]
        if cut and sum(t is not None and t.visible_fraction > 0.99 for t in truths) >= 4:
            break
    frame = sim.render(pose, seed=8)
    res = Locator(room, camera).locate_bayer(frame.bayer)
    assert res.ok, res.reason
    fixes = {led.id: led for led in res.leds}
    target = cut[0]
    assert target.id in fixes
    assert np.hypot(*(np.array(fixes[target.id].center_px) - target.center_px)) < 1.0
    assert np.linalg.norm(np.array(res.position_m) - pose.position) < 0.01


def test_two_regions_with_one_id_the_consistent_one_is_kept(room, camera, full_frame):
    """As a reflection would: LED7's region is named LED8 while LED8 itself is in view."""
    truth = _truth(full_frame)
    assert {"LED7", "LED8"} <= set(truth)
    res = Locator(room, camera, classifier=_SwapOne(room, "LED7", "LED8")).locate_bayer(full_frame.bayer)
    assert res.ok, res.reason
    used = {led.id: led for led in res.leds}
    assert np.hypot(*(np.array(used["LED8"].center_px) - truth["LED8"].center_px)) < 0.5
    # one disc per ID: the other is no LED of the room, reported as what it looks like
    assert "LED8" not in [led.id for led in res.dropped]
    assert any("a second disc at LED8's frequency" in why and "unassigned" in why for why in res.rejected)
    assert np.linalg.norm(np.array(res.position_m) - EASY_POSE.position) < 0.01


def test_row_time_comes_from_the_frame_when_the_file_is_a_few_percent_off(room, half_camera, half_frame):
    """The thesis quotes 18 µs rows; its frames show 18.9. All luminaires share one row time."""
    told = half_camera.with_timing(row_time_us=half_camera.row_time_us * 18.0 / 18.904)
    res = Locator(room, told).locate_bayer(half_frame.bayer, "BGGR", 64)
    assert res.ok, res.reason
    assert res.row_time_us == pytest.approx(half_camera.row_time_us, rel=2e-3)
    assert any("µs rows" in note and "+5.0 %" in note for note in res.notes)
    truth = _truth(half_frame)
    assert all(led.id in truth for led in res.leds) and len(res.leds) >= 4
    for led in res.leds:                       # frequencies as the frame's row time gives them
        assert led.frequency_hz == pytest.approx(truth[led.id].frequency_hz, rel=0.01)
    same = Locator(room, half_camera).locate_bayer(half_frame.bayer, "BGGR", 64)
    assert same.notes == [] and same.row_time_us == pytest.approx(half_camera.row_time_us, rel=2e-3)


def test_one_luminaire_keeps_the_camera_files_row_time(room):
    decoder = FrequencyDecoder(room)
    from rig.vision.decode import FrequencyEstimate
    one = FrequencyEstimate(1575.0, 5.0, 0.8, 0.9, 300)          # LED7 seen with 5 % slow rows
    assert decoder.common_scale([one]) == 1.0
    two = FrequencyEstimate(4200.0, 8.0, 0.8, 0.9, 300)          # and LED8 with the same factor
    assert decoder.common_scale([one, two]) == pytest.approx(1.05, rel=2e-3)


def test_a_room_surveyed_from_below_locates_in_its_own_coordinates(room, half_camera, half_frame):
    """A plan drawn looking up at the ceiling is the room mirrored (x -> -x); declared, the
    pose comes out in the file's coordinates; undeclared, the reason says how to fix the file."""
    from rig.model.room import MIRROR_X
    drawn = room.mirrored()                                     # x negated, declared from below
    assert drawn.surveyed_from_below and Room.parse(drawn.dumps()).surveyed_from_below
    res = Locator(drawn, half_camera).locate_bayer(half_frame.bayer, "BGGR", 64)
    assert res.ok, res.reason
    assert np.linalg.norm(np.array(res.position_m) - MIRROR_X @ half_frame.pose.position) < 0.01
    undeclared = Room(drawn.leds, "drawn.toml")
    res = Locator(undeclared, half_camera).locate_bayer(half_frame.bayer, "BGGR", 64)
    assert not res.ok
    assert "mirror image" in res.reason and "drawn.toml" in res.reason
    assert "add `surveyed_from_below = true`" in res.reason
    wrongly = Room(room.leds, "room.toml", surveyed_from_below=True)
    res = Locator(wrongly, half_camera).locate_bayer(half_frame.bayer, "BGGR", 64)
    assert not res.ok and "remove `surveyed_from_below = true`" in res.reason


def _planar_narrow_view():
    """Five coplanar LEDs 0.2 m apart, 2.46 m up, seen 0.6 m off-axis by a phone (f 5400 px):
    IPPE's twin pose, 1.1 m away and tilted 25°, reprojects within the consistency limit."""
    f = 5400.0
    matrix = np.array([[f, 0, 3856], [0, f, 2176], [0, 0, 1.0]])
    h = 0.1
    obj = np.array([[1 - h, 1 - h, 2.46], [1 + h, 1 - h, 2.46], [1 + h, 1 + h, 2.46], [1 - h, 1 + h, 2.46],
                    [1.0, 1.0, 2.46]])
    truth = Pose.upward([1.6, 1.0, 0.0], 30.0, 3.0, 0.0)
    return obj, reprojection(truth, obj, matrix), matrix, truth


def test_planar_twin_without_evidence_is_ambiguous_with_both_candidates():
    from rig.vision.pnp import solve_pose
    obj, img, matrix, truth = _planar_narrow_view()
    sol = solve_pose(obj, img, matrix, max_residual_px=27.0)
    assert not sol.ok and sol.reason.startswith("ambiguous")
    assert len(sol.candidates) == 2
    assert min(np.linalg.norm(c.position - truth.position) for c in sol.candidates) < 0.01


def test_planar_twin_is_decided_by_the_mounting_tilt_or_the_outlines():
    from rig.vision.pnp import solve_pose
    obj, img, matrix, truth = _planar_narrow_view()
    level = solve_pose(obj, img, matrix, max_residual_px=27.0, max_tilt_deg=10.0)   # a level rig
    assert level.ok and np.linalg.norm(level.pose.position - truth.position) < 0.01

    def outlines(pose):           # stands in for the outline check: circles only under the truth
        return 0.01 if np.linalg.norm(pose.position - truth.position) < 0.05 else 0.2
    chosen = solve_pose(obj, img, matrix, max_residual_px=27.0, verify=outlines, max_cost=0.05)
    assert chosen.ok and np.linalg.norm(chosen.pose.position - truth.position) < 0.01
    undecided = solve_pose(obj, img, matrix, max_residual_px=27.0, verify=lambda pose: 0.03, max_cost=0.05)
    assert not undecided.ok and "ambiguous" in undecided.reason and "outline costs" in undecided.reason


def _three_led_view(room, camera):
    """LED7, LED8 and LED14 seen from a camera 0.256 m up, tilted 5°: P3P gives four poses that
    place those three centres alike, the others 0.7-1.8 m up."""
    obj = np.array([room.by_id(name).position for name in ("LED7", "LED8", "LED14")])
    truth = Pose.upward([1.05, 1.35, 0.256], 20.0, 5.0, 0.0)
    return obj, reprojection(truth, obj, camera.matrix), truth


def test_the_rooms_height_band_chooses_among_p3p_candidates_the_outlines_cannot_tell_apart(room, camera):
    obj, img, truth = _three_led_view(room, camera)
    undecided = solve_pose(obj, img, camera.matrix, max_residual_px=3.0, verify=lambda pose: 0.03, max_cost=0.05)
    assert not undecided.ok and "plausible poses" in undecided.reason
    banded = solve_pose(obj, img, camera.matrix, max_residual_px=3.0, verify=lambda pose: 0.03, max_cost=0.05,
                        height_band=(0.1, 0.5))
    assert banded.ok and np.linalg.norm(banded.pose.position - truth.position) < 1e-3
    outside = solve_pose(obj, img, camera.matrix, max_residual_px=3.0, height_band=(2.0, 2.5))
    assert not outside.ok and "outside the room's camera_height_m [2, 2.5] m" in outside.reason
    assert "0.26" in outside.reason


def test_a_coplanar_twin_outside_the_height_band_loses():
    obj, img, matrix, truth = _planar_narrow_view()     # the twin 3 cm below the floor
    sol = solve_pose(obj, img, matrix, max_residual_px=27.0, height_band=(-0.01, 0.5))
    assert sol.ok and np.linalg.norm(sol.pose.position - truth.position) < 0.01


def test_a_room_files_height_band_keeps_the_fix_inside_it_and_refuses_one_outside(tmp_path, room, full_frame, camera):
    def located(band: str):
        path = tmp_path / "room.toml"
        path.write_text(band + "\n" + room.dumps())
        return Locator(Room.load(path), camera).locate_bayer(full_frame.bayer, "BGGR", 64)
    inside = located("camera_height_m = [0.2, 0.3]")
    assert inside.ok and np.linalg.norm(np.array(inside.position_m) - EASY_POSE.position) < 0.01
    outside = located("camera_height_m = [1.0, 1.5]")
    assert not outside.ok
    assert "outside the room's camera_height_m [1, 1.5] m" in outside.reason and "0.26" in outside.reason


@pytest.fixture(scope="module")
def small_led_frame(camera):
    """The thesis layout of 40 mm LEDs, blooming (the small-leds scenario's look): discs whose
    edge noise alone is about 2 % of their radius."""
    from rig.sim.scenarios import small_led_room
    room = small_led_room()
    return room, Simulator(room, camera, scene=SceneOptions(peak_level=1.6, blur_sigma_px=2.5)).render(EASY_POSE, seed=3)


def test_the_outline_limit_grows_with_a_small_discs_edge_noise(small_led_frame, camera):
    room, frame = small_led_frame
    # a limit of 0.02 is below the 3 % these discs' edges alone put on the right pose's outlines
    res = Locator(room, camera, max_outline_cost=0.02).locate_bayer(frame.bayer, "BGGR", 64)
    assert res.ok, res.reason
    assert np.linalg.norm(np.array(res.position_m) - EASY_POSE.position) < 0.01
    # a diameter 20 % wrong in the room file is still refused, the noise named beside the limit
    wrong = room.with_leds([replace(led, diameter_m=0.048) if led.id == "LED13" else led for led in room.leds])
    res = Locator(wrong, camera).locate_bayer(frame.bayer, "BGGR", 64)
    assert not res.ok and "outlines do not fit the pose" in res.reason
    assert "3x their edge noise of 2." in res.reason
