"""The simulated camera is coupled to the rig: the servo's measured angle turns the rendered scene."""

from __future__ import annotations

import numpy as np
import pytest

from rig.config import defaults
from rig.wiring import open_camera
from rig.imaging.raw import read_dng_bayer
from rig.model.pose import Pose
from rig.sim.render import Simulator

QUICK = {"sim": {"binning": 4}}


def _lit(frame, x: float, y: float, r: int = 4) -> float:
    xi, yi = int(round(x)), int(round(y))
    return float(frame.bayer[yi - r:yi + r, xi - r:xi + r].mean())


def test_the_servo_angle_turns_the_rendered_scene(room):
    angle = {"deg": 0.0}
    cfg = defaults().with_overrides(QUICK)
    cam = open_camera(cfg, lambda: angle["deg"])
    position = cfg.sim.position_m
    expected = {}
    for deg in (0.0, 57.0):
        angle["deg"] = deg
        frame = cam.capture()
        # An independent projection of the same pose says where each LED must appear.
        truth = Simulator(room, cam.camera).render(Pose.upward(position, deg)).leds
        expected[deg] = {led.id: led.center_px for led in truth if led.visible_fraction == 1}
        assert len(expected[deg]) >= 3, f"too few whole luminaires at {deg}°"
        assert frame.metadata["SimServoAngle"] == deg
        for led_id, (x, y) in expected[deg].items():
            assert _lit(frame, x, y) > 64 + 60, f"{led_id} not lit at {deg}°"
    moved = [np.hypot(*np.subtract(expected[0.0][k], expected[57.0][k])) for k in expected[0.0] if k in expected[57.0]]
    assert moved and min(moved) > 20, "turning the servo must move the LEDs in the image"


def test_the_sim_camera_reads_the_real_sim_servo():
    from rig.devices.servo import open_servo

    with open_servo(backend="sim", reply_timeout_s=1.0) as servo:
        cam = open_camera(defaults().with_overrides(QUICK), servo)
        measured = servo.move_to(40.0)
        frame = cam.capture()
    assert frame.metadata["SimServoAngle"] == pytest.approx(measured)
    expected = Pose.upward(defaults().sim.position_m, measured).rpy_deg
    assert frame.metadata["SimPose"]["rpy_deg"] == pytest.approx(list(expected), abs=1e-6)


def test_raw_frame_carries_mosaic_levels_metadata_and_dng():
    cfg = defaults().with_overrides({**QUICK, "camera": {"exposure_us": 300.0, "analogue_gain": 2.0}})
    frame = open_camera(cfg).capture()
    assert frame.bayer.shape == (616, 820) and frame.bayer.dtype == np.uint16
    assert (frame.pattern, frame.black_level, frame.white_level) == ("BGGR", 64, 1023)
    # Exposure is whole rows of the (binned) row time, and reported like picamera2 does.
    row = open_camera(cfg).camera.row_time_us
    assert frame.metadata["ExposureTimeExact"] == pytest.approx(round(300 / row) * row)
    assert frame.metadata["AnalogueGain"] == 2.0
    assert frame.metadata["SensorBlackLevels"] == [4096] * 4
    mosaic, pattern, black, white = read_dng_bayer(frame.dng)
    assert (pattern, black, white) == ("BGGR", 64, 1023) and np.array_equal(mosaic, frame.bayer)


def test_exposure_below_the_sensor_minimum_is_refused():
    from rig.devices.base import CameraError

    with pytest.raises(CameraError, match="below the simulated sensor's minimum"):
        open_camera(defaults().with_overrides({"camera": {"exposure_us": 9.0}}))


def test_a_still_rig_streams_every_frame_at_the_rate_asked_in_the_binned_mode(room, camera):
    """Rendering is slower than a frame, so a rig standing still plays a loop of frames rendered
    at its pose: a reader that keeps up gets every frame of the sensor clock, in the binned
    mode's size and row time (the IMX219's binned rows take a full line time)."""
    from rig.devices.camera.sim import SimCamera

    sim = SimCamera(room, camera, [1.623, 1.010, 0.256], binning=4)
    stream = sim.stream(binning=8, fps=10.0)
    frames = [next(stream) for _ in range(12)]        # the first comes once the loop is rendered
    stream.close()
    stamps = [f.metadata["SensorTimestamp"] for f in frames]
    gaps = [(b - a) / 100e6 for a, b in zip(stamps, stamps[1:])]
    assert all(g == pytest.approx(round(g), abs=1e-6) and g >= 1 for g in gaps)
    assert sum(gaps) <= 13, f"frames missed by a reader that keeps up: {gaps}"   # a loaded machine may miss one
    assert all(f.bayer.shape == (camera.height // 8, camera.width // 8) for f in frames)
    assert frames[0].metadata["RowTime"] == camera.row_time_us and frames[0].dng is None
    # four distinct renders in turn, then the loop again (frame n is render n mod 4)
    index = [round((t - stamps[0]) / 100e6) for t in stamps]
    assert all(np.array_equal(f.bayer, frames[0].bayer) == (n % 4 == 0) for f, n in zip(frames, index))
    sim.close()


def test_a_turning_rig_renders_its_stream_afresh(room, camera):
    from rig.devices.camera.sim import SimCamera

    angle = {"deg": 0.0}
    sim = SimCamera(room, camera, [1.623, 1.010, 0.256], lambda: angle["deg"], binning=8)
    stream = sim.stream(binning=8, fps=40.0)
    before = next(stream)
    angle["deg"] = 90.0
    after = next(stream)
    stream.close()
    assert before.metadata["SimServoAngle"] == 0.0 and after.metadata["SimServoAngle"] == 90.0
    sim.close()
