"""The realistic simulator: non-ideal OOK against closed forms, luminaire appearance against the real
thesis frame, the phone/ISP path, centred crops and mirrored surveys."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.model.pose import Pose
from rig.model.room import Led, Room
from rig.sim import SceneOptions, Simulator
from rig.sim import scenarios as sc
from rig.sim.appearance import BareLed, IdealDiffuser, RingLuminaire
from rig.sim.isp import IspModel, centred_crop, develop, tone_curve
from rig.sim.measure import disc_stats, glow_stats
from rig.sim.ook import OokModel, trapezoid_on_time_until
from rig.sim.render import camera_window
from rig.sim.sensor import on_fraction
from rig.vision.locator import Locator

REAL_FRAME = Path(__file__).resolve().parents[1] / ".." / "shared" / "real" / "thesis" / "VLP_11_8.tiff"
H = 2.71 - 0.256


def trapezoid(t, f, duty, phase, rise, fall):
    """The wave itself, sampled: the reference for the closed-form integral."""
    period = 1 / f
    u = ((f * t + phase) % 1.0) * period
    high = duty * period - 0.5 * (rise + fall)
    return np.select([u < rise, u < rise + high, u < rise + high + fall],
                     [u / rise, 1.0, 1 - (u - rise - high) / fall], 0.0)


# --- OOK ------------------------------------------------------------------------------------

def test_ook_without_edges_is_the_ideal_square_wave():
    rows = np.arange(300)
    for duty in (0.3, 0.5, 0.7):
        ideal = on_fraction(rows, 18.904e-6, 75.6e-6, 2500.0, duty, 0.37)
        assert np.allclose(OokModel().on_fraction(rows, 18.904e-6, 75.6e-6, 2500.0, duty, 0.37), ideal, atol=1e-12)


@pytest.mark.parametrize("duty,exposure_us", [(0.3, 9.0), (0.5, 75.6), (0.7, 30.0)])
def test_trapezoid_exposure_matches_numerical_integration(duty, exposure_us):
    rows, rt, exp = np.arange(60), 18.904e-6, exposure_us * 1e-6
    exact = OokModel(30, 20).on_fraction(rows, rt, exp, 3000.0, duty, 0.21)
    t = np.linspace(0, exp, 40001)
    numeric = [np.trapezoid(trapezoid(r * rt + t, 3000.0, duty, 0.21, 30e-6, 20e-6), t) / exp for r in rows]
    assert np.allclose(exact, numeric, atol=1e-5)


def test_trapezoid_mean_light_is_the_duty_cycle():
    # whole periods in one exposure: every row sees exactly the duty, edges or not
    assert np.allclose(OokModel(30, 30).on_fraction(np.arange(100), 18.9e-6, 2e-3, 2000.0, 0.37, 0.5), 0.37)
    cum = trapezoid_on_time_until(np.array([0.0, 1.0]), 1500.0, 0.62, 0.0, 40e-6, 25e-6)
    assert cum[1] - cum[0] == pytest.approx(0.62, rel=1e-9)


def test_edges_ramp_over_rise_time_in_a_short_exposure():
    # 0.1 µs exposure, 1 µs rows: each row samples the wave; a 30 µs rise spans 30 rows linearly.
    frac = OokModel(30, 30).on_fraction(np.arange(400), 1e-6, 1e-7, 1000.0, 0.5, 0.0)
    assert frac[:30] == pytest.approx((np.arange(30) + 0.05) / 30, abs=1e-6)
    assert frac[30:].min() == pytest.approx(1.0)                      # on from 30 µs to 485 µs


def test_impossible_duty_for_the_edges_is_refused():
    with pytest.raises(ValueError, match="edges"):
        OokModel(300, 300).on_fraction(np.arange(3), 18.9e-6, 9e-6, 4500.0, 0.3, 0.0)


def test_each_luminaire_keeps_its_duty_and_clock():
    ook = OokModel(duty_range=(0.3, 0.7), frequency_error=0.003, seed=4)
    draws = {led: ook.for_led(led) for led in ("LED7", "LED8", "LED11")}
    assert draws == {led: ook.for_led(led) for led in draws}
    assert len({d for d, _ in draws.values()}) == 3
    assert all(0.3 <= d <= 0.7 and abs(e) <= 0.003 for d, e in draws.values())


def _green_rows(bayer, led, black=64):
    x0, y0, x1, y1 = (int(v) for v in led.bbox)
    cx = (x0 + x1) // 2
    win = bayer[y0 + 6:y1 - 6, cx - 20:cx + 20].astype(float) - black
    green = (np.add.outer(np.arange(y0 + 6, y1 - 6), np.arange(cx - 20, cx + 20)) % 2) == 1
    return np.array([row[g].mean() for row, g in zip(win, green)])


def test_rendered_stripes_show_the_duty_and_the_true_frequency(half_camera):
    room = Room((Led("A", 2000.0, (1.0, 1.0, 2.71), 0.6),))      # a big disc: ~24 stripe periods
    scene = SceneOptions(ambient_level=0.0, diffuser_falloff=0.0, ook=OokModel(30, 30, (0.3, 0.3), 0.003, seed=0))
    frame = Simulator(room, half_camera, scene=scene).render(Pose.upward([1.0, 1.0, 0.256]), seed=2)
    (led,) = frame.leds
    assert led.duty == pytest.approx(0.3) and abs(led.true_frequency_hz / 2000.0 - 1) <= 0.003
    profile = _green_rows(frame.bayer, led)
    period = 1 / (led.true_frequency_hz * half_camera.row_time_us * 1e-6)
    whole = int(len(profile) // period * period)
    # mean light over whole periods / the on level = duty (the 1.2 % falloff to the chord is flat)
    assert profile[:whole].mean() / np.percentile(profile, 98) == pytest.approx(0.3, abs=0.03)
    r = np.arange(len(profile))
    periods = np.linspace(0.9 * period, 1.1 * period, 2001)
    power = np.abs(np.exp(-2j * np.pi * np.outer(1 / periods, r)) @ (profile - profile.mean()))
    assert periods[np.argmax(power)] == pytest.approx(period, rel=0.001)
    nominal = 1 / (2000.0 * half_camera.row_time_us * 1e-6)              # this clock is 0.29 % off
    assert abs(periods[np.argmax(power)] / nominal - 1) > 0.002


def test_ideal_appearance_through_the_new_path_draws_the_old_disc(half_camera, room):
    pose = Pose.upward([1.623, 1.010, 0.256], servo_deg=40)
    old = Simulator(room, half_camera).render(pose, seed=3)
    new = Simulator(room, half_camera, scene=SceneOptions(appearance=IdealDiffuser(), ook=OokModel())).render(pose, seed=3)
    assert [l.center_px for l in old.leds] == [l.center_px for l in new.leds]
    diff = np.abs(old.bayer.astype(int) - new.bayer.astype(int))
    assert diff.max() <= 1 and diff.mean() < 1e-3


# --- appearance -----------------------------------------------------------------------------

# measure.disc_stats on the real frame's LED7, LED8 and LED14 (see RingLuminaire), widened by the
# spread a different stripe phase and noise give a render.
REAL_BOUNDS = {"diameter_px": (140, 152), "plateau": (178, 200), "face_over_plateau": (0.32, 0.48),
               "outer_p90_over_face": (1.12, 1.5), "plateau_fraction": (0.10, 0.22),
               "stripe_contrast": (0.97, 1.0), "rim_10_50_px": (3.0, 8.0), "face_noise": (3.5, 6.5)}
REAL_DISCS = {"LED7": ((1242.0, 432.5), 1500.0), "LED8": ((1980.5, 1969.0), 4000.0)}


def _ring_render(centre_3264, freq, seed, half=140):
    """A RingLuminaire where the real frame shows a disc, through the centred-crop scenario's
    camera, sensor and ISP, rendered in a window of the 3280 frame only (the same pixels)."""
    cam = sc.thesis_camera().with_timing(18.904, 9.0)
    led_pos = np.array([1.0, 1.0, 2.71])
    target = np.array([centre_3264[0] + 8, centre_3264[1]])
    probe = Simulator(Room((Led("A", freq, tuple(led_pos), 0.15),)), cam)
    xy = led_pos[:2] - (target - [cam.cx, cam.cy]) * H / cam.fx
    for _ in range(6):
        pose = Pose.upward([xy[0], xy[1], 0.256])
        xy = xy + (probe.project(pose, led_pos[None])[0] - target) * H / cam.fx
    x0, y0 = int(target[0]) - half, int(target[1]) - half
    scene = SceneOptions(peak_level=0.2, ambient_level=0.0005, appearance=RingLuminaire(), ook=sc.REAL_OOK)
    sim = Simulator(Room((Led("LED7", freq, tuple(led_pos), 0.15),)), camera_window(cam, x0, y0, 2 * half, 2 * half),
                    sc.THESIS_HIGH_GAIN, scene)
    image = develop(sim.render(pose, seed=seed).demosaic(), sc.THESIS_ISP)
    return disc_stats(image[:, :, 1], (target[0] - x0, target[1] - y0))


@pytest.mark.parametrize("name", list(REAL_DISCS))
def test_ring_luminaire_disc_measures_like_the_real_frame(name):
    centre, freq = REAL_DISCS[name]
    stats = _ring_render(centre, freq, seed=5)
    for key, (lo, hi) in REAL_BOUNDS.items():
        assert lo <= stats[key] <= hi, f"{key} {stats[key]:.3f} outside the real frame's {lo}-{hi}"


def test_the_bounds_hold_for_the_real_frame():
    if not REAL_FRAME.exists():
        pytest.skip("the real thesis frame is not beside the repository")
    green = cv2.imread(str(REAL_FRAME), cv2.IMREAD_UNCHANGED)[:, :, 1]
    for centre, _ in REAL_DISCS.values():
        stats = disc_stats(green, centre)
        for key, (lo, hi) in REAL_BOUNDS.items():
            assert lo <= stats[key] <= hi, f"real {key} {stats[key]:.3f} outside {lo}-{hi}"


def test_ideal_diffuser_is_not_the_real_luminaire():
    # the appearance test can fail: the old ideal disc has no hotspot and the wrong diameter
    cam = sc.thesis_camera().with_timing(18.904, 9.0)
    win = camera_window(cam, 1500, 1100, 280, 280)
    pose = Pose.upward([1.0 - (1640 - cam.cx) * H / cam.fx, 1.0 - (1240 - cam.cy) * H / cam.fy, 0.256])
    frame = Simulator(Room((Led("A", 1500.0, (1.0, 1.0, 2.71), 0.15),)), win, sc.THESIS_HIGH_GAIN,
                      SceneOptions(peak_level=0.2, ambient_level=0.0005)).render(pose, seed=1)
    stats = disc_stats(develop(frame.demosaic(), sc.THESIS_ISP)[:, :, 1], (140, 140))
    lo, hi = REAL_BOUNDS["diameter_px"]
    assert not lo <= stats["diameter_px"] <= hi
    assert not REAL_BOUNDS["face_over_plateau"][0] <= stats["face_over_plateau"] <= REAL_BOUNDS["face_over_plateau"][1]


def test_hotspot_is_recessed_so_it_shifts_towards_the_image_centre(half_camera):
    scene = SceneOptions(modulated=False, ambient_level=0.0, peak_level=0.2, appearance=RingLuminaire())
    sim = Simulator(Room((Led("A", 1.0, (1.0, 1.0, 2.71), 0.15),)), half_camera, scene=scene)
    frame = sim.render(Pose.upward([1.0 - 0.5, 1.0, 0.256]), seed=1)     # LED 0.5 m off-axis in +x
    (led,) = frame.leds
    core = frame.bayer >= 1023
    ys, xs = np.nonzero(core)
    shift = xs.mean() - led.center_px[0]
    off_axis_px = led.center_px[0] - half_camera.cx
    assert shift < 0 and abs(shift) == pytest.approx(off_axis_px * 0.045 / (H + 0.045), rel=0.25)


def test_bare_led_core_saturates_and_blooms(half_camera):
    scene = SceneOptions(modulated=False, ambient_level=0.0, peak_level=0.5, blur_sigma_px=1.0,
                         appearance=BareLed(bloom_fraction=0.06, bloom_sigma_px=8.0))
    frame = Simulator(Room((Led("A", 1.0, (1.0, 1.0, 2.71), 0.05),)), half_camera, scene=scene).render(
        Pose.upward([1.0, 1.0, 0.256]), seed=1)
    (led,) = frame.leds
    u, v = (int(round(c)) for c in led.center_px)
    r = half_camera.fx * 0.025 / H
    assert (frame.bayer[v - 3:v + 3, u - 3:u + 3] == 1023).all()          # saturated core
    ring = frame.bayer[v, int(u + r + 6):int(u + r + 10)].astype(float) - 64
    far = frame.bayer[v, int(u + r + 60):int(u + r + 64)].astype(float) - 64
    assert ring.mean() > 8 and abs(far.mean()) < 3                        # a halo, that fades


# --- ISP, crops, mirrored surveys -----------------------------------------------------------

def test_tone_curve_is_srgb_like_and_maps_white():
    x = np.linspace(0, 1, 1001)
    y = tone_curve(x, 2.2, 0.72)
    assert y[0] == 0 and y[-1] == pytest.approx(0.72) and np.all(np.diff(y) > 0)
    assert tone_curve(np.array([0.18]), 2.2, 1.0)[0] == pytest.approx(1.055 * 0.18 ** (1 / 2.2) - 0.055)


def test_phone_jpeg_has_half_resolution_chroma():
    rgb16 = np.zeros((64, 64, 3), np.uint16)
    rgb16[:, 0::2, 0] = 40000                       # red and blue columns, one pixel wide
    rgb16[:, 1::2, 2] = 40000
    sub = develop(rgb16, IspModel(jpeg_quality=95, chroma_420=True)).astype(float)
    full = develop(rgb16, IspModel(jpeg_quality=95, chroma_420=False)).astype(float)
    column_contrast = lambda im: np.abs(im[8:56, 9:55:2, 0] - im[8:56, 10:56:2, 0]).mean()
    assert column_contrast(full) > 100 and column_contrast(sub) < 0.5 * column_contrast(full)


def test_sharpening_overshoots_an_edge():
    rgb16 = np.zeros((32, 32, 3), np.uint16)
    rgb16[:, 16:] = 20000
    plain = develop(rgb16, IspModel())
    sharp = develop(rgb16, IspModel(sharpen_amount=0.8))
    assert sharp[:, 16:19].max() > plain.max() and sharp[:, 13:16].min() == 0


def test_centred_crop_moves_the_truth_by_the_border(camera):
    cut = sc.cropped_camera(camera, 3264, 2464)
    assert (cut.width, cut.height) == (3264, 2464) and cut.cx == pytest.approx(camera.cx - 8)
    pose = Pose.upward([1.623, 1.260, 0.256], servo_deg=30)
    points = np.array([[1.523, 0.485, 2.71], [2.713, 2.081, 2.71]])
    assert np.allclose(Simulator(Room.load(), cut).project(pose, points),
                       Simulator(Room.load(), camera).project(pose, points) - [8, 0], atol=1e-9)
    image = np.arange(20 * 30).reshape(20, 30)
    assert (centred_crop(image, 26, 20) == image[:, 2:28]).all()
    with pytest.raises(ValueError, match="border"):
        centred_crop(image, 25, 20)


def test_mirrored_survey_is_the_room_seen_from_below(room):
    scenario = sc.build("mirrored-survey", quick=True)
    told, real = scenario.locator_room, scenario.room
    assert told.positions == pytest.approx(room.positions)
    assert real.positions == pytest.approx(room.positions * [-1, 1, 1])
    truth = Simulator(real, sc.thesis_camera())
    assert all(sum(truth._led_truth(led, s.pose, 0.0) is not None for led in real.leds) >= 3 for s in scenario.shots)


def test_phone_rig_matches_the_issue_description():
    scenario = sc.build("phone-bare-leds", quick=True)
    cam, room = scenario.camera, scenario.room
    assert (cam.width, cam.height, cam.row_time_us, cam.exposure_us) == (7712, 4352, 21.0, 60.0)
    assert sorted(room.frequencies) == [2000.0, 2500.0, 3000.0, 3500.0, 4000.0]
    sim = Simulator(room, cam)
    for shot in scenario.shots:
        truths = [sim._led_truth(led, shot.pose, 0.0) for led in room.leds]
        assert all(t is not None and t.visible_fraction == 1.0 for t in truths)
        assert all(100 < t.bbox[2] - t.bbox[0] < 125 for t in truths)   # ~115 px across


@pytest.mark.slow
@pytest.mark.parametrize("name,size", [("centred-crop", (2464, 3264, 3)), ("phone-bare-leds", (4352, 7712, 3)),
                                       ("thesis-ring", None)])
def test_new_scenarios_deliver_what_the_locator_reads(name, size):
    scenario = sc.build(name, quick=True)
    frame = scenario.render(0)
    image = scenario.deliver(frame)
    truth = scenario.truth_json(frame, f"x.{scenario.image_suffix}")
    if size is None:
        assert image is None and frame.bayer.shape == (2464, 3280)
        return
    assert image.shape == size and image.dtype == np.uint8
    assert truth["leds"]
    for led in truth["leds"]:
        x0, y0, x1, y1 = led["bbox"]
        assert -0.5 <= x0 and x1 <= size[1] - 0.5
    if name == "centred-crop":
        full = {l["id"]: l["center_px"] for l in frame.truth_json("x")["leds"]}
        for led in truth["leds"]:
            assert led["center_px"][0] == pytest.approx(full[led["id"]][0] - 8, abs=1e-3)


# --- files as the cameras write them --------------------------------------------------------

def _jpeg_luma_sampling(data: bytes) -> int:
    """The luma component's sampling-factor byte of a baseline JPEG's SOF0 (0x22: 4:2:0)."""
    at = data.index(b"\xff\xc0")
    return data[at + 11]


def test_write_scenario_gives_cut_tiffs_and_phone_jpegs(tmp_path, half_camera, room):
    from rig.sim.dataset import read_truth, write_scenario

    shots = sc.grid_shots(160.0, ["11"])[:1]
    scene = SceneOptions(peak_level=0.2, appearance=RingLuminaire(), ook=sc.REAL_OOK)
    cut = sc.Scenario("cut", "", room, half_camera, shots, scene, delivery="isp", isp=sc.THESIS_ISP,
                      crop=(1632, 1232))
    assert write_scenario(cut, tmp_path / "cut") == 1
    image = cv2.imread(str(tmp_path / "cut" / "VLP_11_1.tiff"), cv2.IMREAD_UNCHANGED)
    assert image.shape == (1232, 1632, 3) and image.dtype == np.uint8
    assert "image_width: 1640" in (tmp_path / "cut" / "camera.yaml").read_text()   # the sensor's camera
    (truth,) = read_truth(tmp_path / "cut")
    full = {l.id: l.center_px for l in cut.render(0).leds}
    assert truth["leds"] and all(l["center_px"][0] == pytest.approx(full[l["id"]][0] - 4, abs=1e-3)
                                 for l in truth["leds"])

    phone = sc.Scenario("phone", "", room, half_camera, shots, scene, delivery="isp", isp=sc.PHONE_ISP)
    write_scenario(phone, tmp_path / "phone")
    data = (tmp_path / "phone" / "VLP_11_1.jpg").read_bytes()
    assert data[:2] == b"\xff\xd8" and _jpeg_luma_sampling(data) == 0x22


def test_write_scenario_gives_the_locator_the_surveyed_room(tmp_path):
    from rig.sim.dataset import write_scenario

    scenario = sc.build("mirrored-survey", quick=True)
    scenario.shots = scenario.shots[:0]
    write_scenario(scenario, tmp_path)
    assert Room.load(tmp_path / "room.toml").positions == pytest.approx(scenario.locator_room.positions)
    assert (tmp_path / "truth.jsonl").read_text() == ""


@pytest.mark.slow
def test_simulate_cli_writes_a_scenario(tmp_path, capsys):
    from rig.cli import main

    assert main(["simulate", "--scenario", "thesis-ring", "--quick", "--limit", "1", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "VLP_R_1.dng").exists() and (tmp_path / "VLP_R_1.tiff").exists()
    assert main(["simulate", "--scenario", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err


def test_bloom_moves_light_without_adding_any(half_camera):
    room = Room((Led("A", 1.0, (1.0, 1.0, 2.71), 0.05),))
    totals = []
    for bloom in (0.0, 0.3):
        scene = SceneOptions(modulated=False, ambient_level=0.0, peak_level=0.9,
                             appearance=BareLed(core_gain=1.0, bloom_fraction=bloom, bloom_sigma_px=10.0))
        frame = Simulator(room, half_camera, scene=scene).render(Pose.upward([1.0, 1.0, 0.256]), seed=1)
        u, v = (int(c) for c in frame.leds[0].center_px)
        window = frame.bayer[v - 80:v + 80, u - 80:u + 80].astype(float) - 64   # +-5 halo sigmas
        assert window.max() < 1023 - 64                                   # nothing clipped
        totals.append(window.sum())
    assert totals[1] == pytest.approx(totals[0], rel=0.01)


# measure.glow_stats on the real Lumia frame x_0_y_1.27.jpg's five bare LEDs (green, 8-bit), the
# ranges a rendered bare LED must fall in (widths in px at 250, 128, 32 and 8 of 255; the share
# of its lit pixels at half its peak). One LED's core barely clips (3 px at 250): not a bound.
REAL_GLOW = {"width_250_px": (20, 36), "width_128_px": (37, 49), "width_32_px": (70, 92),
             "width_8_px": (100, 132), "half_peak_share": (0.10, 0.18)}


@pytest.fixture(scope="module")
def phone_portrait_frame():
    scenario = sc.build("phone-portrait", quick=True)
    frame = scenario.render(0)
    return scenario, frame


@pytest.mark.slow
def test_the_rendered_bare_leds_look_like_the_real_phone_frames(phone_portrait_frame):
    scenario, frame = phone_portrait_frame
    turned = scenario.deliver(frame)
    image = np.rot90(turned, -scenario.stored_turn(frame))            # back to the sensor's grid
    measured = 0
    for led in frame.leds:
        x, y = led.center_px
        if not (150 < x < image.shape[1] - 150 and 150 < y < image.shape[0] - 150):
            continue
        stats = glow_stats(image[:, :, 1], (x, y))
        for key, (low, high) in REAL_GLOW.items():
            assert low <= stats[key] <= high, (led.id, key, stats[key])
        measured += 1
    assert measured >= 3


@pytest.mark.slow
def test_a_portrait_phone_frame_locates_with_its_centres_on_the_stored_grid(phone_portrait_frame):
    scenario, frame = phone_portrait_frame
    image = scenario.deliver(frame)
    assert image.shape[:2] == (7712, 4352)                               # stored portrait
    truth = scenario.truth_json(frame, "x.jpg")
    res = Locator(scenario.locator_room, scenario.locator_camera).locate_image(image)
    assert res.ok, res.reason
    assert res.turned_deg in (90, 270)
    assert np.linalg.norm(np.subtract(res.position_m, truth["position_m"])) < 0.02
    where = {led["id"]: led["center_px"] for led in truth["leds"]}
    for fix in res.leds:
        assert np.hypot(*np.subtract(fix.center_px, where[fix.id])) < 3.0
