"""The picamera2 backend against a fake picamera2 that behaves like an IMX219 on a Pi.

The fake (rig/devices/camera/picamera2_twin.py, the backend's registered twin) renders its frames with the simulator, pads the raw stride with
junk, applies controls two frames late and refuses what the real library refuses; these tests
check what a user of the backend would see: the mosaic, its order and levels, the DNG, the
exposure that reached the sensor, and plain-word errors.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rig.config import defaults
from rig.devices.base import CameraError
from rig.imaging.raw import read_dng_bayer
from rig.model.pose import Pose

@pytest.fixture
def fake_picamera2(monkeypatch):
    """The twin, installed as `picamera2` so the backend's own `import picamera2` finds it."""
    module = importlib.import_module("rig.devices.camera.picamera2_twin")
    monkeypatch.setitem(sys.modules, "picamera2", module)
    module.RIG.reset()
    yield module
    module.RIG.reset()


@pytest.fixture
def backend(fake_picamera2):
    from rig.devices.camera.picamera2_backend import Picamera2Camera
    return Picamera2Camera


def test_importing_rig_and_the_sim_camera_never_imports_picamera2():
    code = ("import sys, rig, rig.cli, rig.wiring as w, rig.config as k; rig.cli.build_parser(); "
            "cam = w.open_camera(k.defaults().with_overrides({'sim': {'binning': 8}})); cam.capture(); "
            "print('picamera2' in sys.modules, 'libcamera' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.slow
def test_full_resolution_unpacked_raw_at_minimum_exposure(backend):
    with backend(0) as cam:
        info = cam.info()
        frame = cam.capture()
    raw = info["raw_format"]
    assert raw["format"] == "SBGGR10" and raw["size"] == [3280, 2464] and raw["bit_depth"] == 10
    assert raw["stride"] > 3280 * 2, "the fake pads the stride, so cropping is exercised"
    # Auto-exposure would have given 30000 µs: the manual minimum reached the sensor.
    assert info["exposure_us"] == 75 and frame.metadata["ExposureTime"] == 75
    assert frame.metadata["AnalogueGain"] == pytest.approx(1.0)
    assert frame.bayer.shape == (2464, 3280) and frame.bayer.dtype == np.uint16
    assert frame.bayer.max() <= 1023, "stride padding (0xA5A5) leaked into the mosaic"
    assert (frame.pattern, frame.black_level, frame.white_level) == ("BGGR", 64, 1023)
    assert abs(np.median(frame.bayer) - 64) <= 2          # a dark room at 75 µs: black level
    # The DNG picamera2 wrote holds the same mosaic, order and levels.
    mosaic, pattern, black, white = read_dng_bayer(frame.dng)
    assert (pattern, black, white) == ("BGGR", 64, 1023)
    assert np.array_equal(mosaic, frame.bayer)


@pytest.mark.slow
def test_frames_show_the_scene_the_fake_camera_looks_at(backend, fake_picamera2, room, camera):
    from rig.sim.render import Simulator

    pose = Pose.upward([1.873, 1.260, 0.256], 35.0)
    fake_picamera2.RIG.pose = lambda: pose
    with backend(0) as cam:
        frame = cam.capture()
    truth = Simulator(room, camera.with_timing(exposure_us=75.0)).render(pose).leds
    whole = [led for led in truth if led.visible_fraction == 1]
    assert len(whole) >= 3
    for led in whole:
        x, y = (int(round(v)) for v in led.center_px)
        patch = frame.bayer[y - 20:y + 20, x - 20:x + 20].astype(float)
        assert patch.mean() > 64 + 40, f"{led.id} is not lit at its projected centre"


@pytest.mark.slow
def test_bayer_order_comes_from_the_configured_format(backend, fake_picamera2, monkeypatch):
    grbg = [(f.replace("RGGB", "GRBG"), size, fps) for f, size, fps in fake_picamera2._MODES]
    monkeypatch.setattr(fake_picamera2, "_MODES", grbg)          # another sensor, rotated 180°
    with backend(0) as cam:
        assert cam.info()["raw_format"]["bayer_order"] == "GBRG"
        frame = cam.capture()
    assert frame.pattern == "GBRG"
    assert read_dng_bayer(frame.dng)[1] == "GBRG"


def test_exposure_that_never_applies_is_an_error(backend, fake_picamera2):
    fake_picamera2.RIG.ignore_manual_exposure = True
    with pytest.raises(CameraError, match=r"did not apply the manual exposure: asked 75 µs.*30000"):
        backend(0, apply_frames=4)
    assert fake_picamera2.RIG.opened == [], "a failed start must release the camera"


def test_configured_exposure_and_gain_are_applied_and_checked(backend):
    with backend(0, exposure_us=300, analogue_gain=2.0) as cam:
        info = cam.info()
    assert abs(info["exposure_us"] - 300) < 19          # whole lines of 18.9 µs
    assert info["analogue_gain"] == pytest.approx(2.0, rel=0.01)


@pytest.mark.parametrize("kwargs, message", [
    ({"exposure_us": 10}, r"exposure 10 µs is outside the camera's 75\.\.11766829 µs"),
    ({"analogue_gain": 20}, r"analogue gain 20 is outside"),
])
def test_settings_outside_the_limits_are_refused(backend, kwargs, message):
    with pytest.raises(CameraError, match=message):
        backend(0, **kwargs)


def test_missing_camera_and_busy_camera(backend, fake_picamera2):
    fake_picamera2.RIG.cameras = 0
    with pytest.raises(CameraError, match="no camera number 0"):
        backend(0)
    fake_picamera2.RIG.cameras = 1
    with backend(0):
        with pytest.raises(CameraError, match="cannot open camera 0"):
            backend(0)


def test_a_camera_that_stops_delivering_frames(backend, fake_picamera2):
    with backend(0, capture_timeout_s=0.05) as cam:
        fake_picamera2.RIG.fail_after_frames = 0
        with pytest.raises(CameraError, match="no frame from the camera within 0.05 s"):
            cam.capture()


def test_open_camera_picks_the_backend_from_the_config(fake_picamera2):
    from rig.wiring import open_camera

    cfg = defaults().with_overrides({"camera": {"backend": "picamera2"}})
    cam = open_camera(cfg, picamera2_module=fake_picamera2)
    assert cam.info()["backend"] == "picamera2"
    cam.close()
    cam.close()                                        # safe twice
    assert fake_picamera2.RIG.opened == []


# --- the fake refuses what the real picamera2 refuses ----------------------------------------------

def test_fake_refuses_misuse(fake_picamera2):
    cam = fake_picamera2.Picamera2(0)
    with pytest.raises(ValueError, match="Bad key 'sise'"):
        cam.create_still_configuration(raw={"sise": (1, 2)})
    config = cam.create_still_configuration(raw={"format": "SBGGR10", "size": cam.sensor_resolution})
    with pytest.raises(RuntimeError, match="has not been configured"):
        cam.start()
    cam.configure(config)
    with pytest.raises(RuntimeError, match="not started"):
        cam.capture_request()
    with pytest.raises(RuntimeError, match="Control ExposureTme is not advertised"):
        cam.set_controls({"ExposureTme": 100})
    with pytest.raises(RuntimeError, match="ExposureTime 10 is outside"):
        cam.set_controls({"ExposureTime": 10})
    cam.start()
    with pytest.raises(RuntimeError, match="must be stopped before configuring"):
        cam.configure(config)
    request = cam.capture_request(flush=True)
    assert request.get_metadata()["ExposureTime"] == 30000      # auto-exposure until told otherwise
    request.release()
    with pytest.raises(RuntimeError, match="released"):
        request.make_array("raw")
    with pytest.raises(RuntimeError, match="negative ref_count"):
        request.release()
    held = cam.capture_request()                 # a still configuration has one buffer
    with pytest.raises(RuntimeError, match="buffers are held"):
        cam.capture_request()
    held.release()
    cam.close()


def test_fake_applies_controls_a_few_frames_late_and_packs_csi2p(fake_picamera2):
    cam = fake_picamera2.Picamera2(0)
    cam.configure(cam.create_still_configuration(raw={"size": (1640, 1232)}, buffer_count=2))
    assert cam.camera_configuration()["raw"]["format"] == "SBGGR10_CSI2P"
    cam.start()
    cam.set_controls({"AeEnable": False, "ExposureTime": 1000})
    seen = []
    for _ in range(5):
        request = cam.capture_request()
        seen.append(request.get_metadata()["ExposureTime"])
        if len(seen) == 1:
            packed = request.make_array("raw")
        request.release()
    assert seen[0] == 30000 and seen[-1] == int(53 * 18.904)
    assert packed.shape[1] >= 1640 * 5 // 4 and packed.dtype == np.uint8
    cam.close()


@pytest.mark.slow
def test_a_frame_whose_exposure_drifted_is_refused(backend, fake_picamera2):
    with backend(0) as cam:
        fake_picamera2.RIG.ignore_manual_exposure = True      # the IPA took over again
        with pytest.raises(CameraError, match=r"the frame's exposure is 30000 µs .* not the 75 µs"):
            cam.capture()


@pytest.mark.slow
def test_a_session_on_the_picamera2_backend_writes_full_resolution_frames(backend, fake_picamera2, tmp_path):
    import json

    from rig.capture.session import SessionRunner, SessionState
    from rig.devices.servo import open_servo

    with open_servo(backend="sim", settle_s=0.0, reply_timeout_s=1.0) as servo:
        position = defaults().sim.position_m
        fake_picamera2.RIG.pose = lambda: Pose.upward(position, servo.status().angle_deg)
        with backend(0) as cam:
            runner = SessionRunner(tmp_path, cam, servo, settle_s=0.0, min_free_mb=1.0)
            folder = runner.start("6", 320)
            assert runner.wait(120) and runner.state == SessionState.DONE, runner.reason
    for i in (1, 2):
        side = json.loads((folder / f"VLP_6_{i}.json").read_text())
        assert side["camera"] == "imx219" and side["exposure_us"] == 75 and side["bayer_pattern"] == "BGGR"
        assert (side["width"], side["height"]) == (3280, 2464)
        mosaic, pattern, _, _ = read_dng_bayer((folder / f"VLP_6_{i}.dng").read_bytes())
        assert mosaic.shape == (2464, 3280) and pattern == "BGGR"


def test_manual_exposure_also_with_libcamera_05_mode_controls(backend, fake_picamera2):
    fake_picamera2.RIG.mode_controls = True            # AeEnable alone would leave auto-exposure on
    with backend(0) as cam:
        assert cam.info()["exposure_us"] == 75


# --- what the real stack does that the rig must survive (issue: the real rig) ----------------------

def _closes_within(cam, seconds: float = 10.0) -> bool:   # the fake's stuck stop() gives up at 60 s
    import threading

    closer = threading.Thread(target=cam.close, daemon=True)
    closer.start()
    closer.join(seconds)
    return not closer.is_alive()


def test_a_capture_timeout_does_not_hang_close(backend, fake_picamera2):
    cam = backend(0, capture_timeout_s=0.05)
    fake_picamera2.RIG.fail_after_frames = cam._cam._frames_delivered      # the cable falls out
    with pytest.raises(CameraError, match="no frame from the camera"):
        cam.capture()
    assert _closes_within(cam), "close() waits for ever behind the timed-out capture job"
    assert fake_picamera2.RIG.opened == [], "the camera was not released"


def test_the_camera_works_again_after_timeouts_once_frames_return(backend, fake_picamera2):
    with backend(0, capture_timeout_s=0.05) as cam:
        fake_picamera2.RIG.fail_after_frames = cam._cam._frames_delivered
        for _ in range(2):                 # two glitches: each would strand one of the two buffers
            with pytest.raises(CameraError, match="no frame"):
                cam.capture()
        fake_picamera2.RIG.fail_after_frames = None
        assert cam.capture().bayer.shape == (2464, 3280)


@pytest.mark.parametrize("asked", [9.1, 10.5, 3.3])
def test_a_gain_between_gain_codes_is_accepted_as_libcamera_rounds_it(backend, asked):
    code = int(256 - 256 / asked)                   # CamHelperImx219::gainCode truncates
    with backend(0, analogue_gain=asked) as cam:
        frame = cam.capture()
        assert cam.info()["analogue_gain"] == pytest.approx(256 / (256 - code))
    assert frame.metadata["AnalogueGain"] == pytest.approx(256 / (256 - code))


def test_sensor_modes_are_native_rggb_and_the_rotation_delivers_bggr(backend, fake_picamera2):
    with backend(0) as cam:
        info = cam.info()
    assert {m["format"][:5] for m in info["sensor_modes"]} == {"SRGGB"}
    assert info["properties"]["Rotation"] == 180 and info["raw_format"]["bayer_order"] == "BGGR"
    fake_picamera2.RIG.rotation = 0                 # a module mounted the other way up
    with backend(0) as cam:
        assert cam.capture().pattern == "RGGB"


def test_pi5_unpacked_raw_is_16_bit_and_keeps_its_levels(backend, fake_picamera2):
    fake_picamera2.RIG.platform = "pisp"
    with backend(0) as cam:
        info = cam.info()
        frame = cam.capture()
    assert info["raw_format"]["format"] == "SBGGR16" and info["raw_format"]["bit_depth"] == 16
    assert (frame.pattern, frame.black_level, frame.white_level) == ("BGGR", 64 << 6, 65535)
    assert abs(np.median(frame.bayer) - (64 << 6)) <= 2 << 6
    mosaic, pattern, black, white = read_dng_bayer(frame.dng)
    assert (pattern, black, white) == ("BGGR", 4096, 65535) and np.array_equal(mosaic, frame.bayer)


def test_pi5_compressed_raw_is_named_and_refused_in_plain_words(backend):
    from rig.devices.camera.picamera2_backend import check_unpacked, parse_raw_format

    assert parse_raw_format("BGGR_PISP_COMP1") == ("BGGR", 16, "PISP_COMP1")
    assert parse_raw_format("BGGR16_PISP_COMP1") == ("BGGR", 16, "PISP_COMP1")   # before libcamera's rename
    assert parse_raw_format("SBGGR16") == ("BGGR", 16, None)
    with pytest.raises(CameraError, match="not a Bayer format"):
        parse_raw_format("SBGGR_CSI2P")
    with pytest.raises(CameraError, match=r"PiSP-compressed raw BGGR_PISP_COMP1.*SRGGB10 was asked for"):
        check_unpacked("BGGR_PISP_COMP1", "SRGGB10")
    with pytest.raises(CameraError, match=r"packed raw SBGGR10_CSI2P"):
        check_unpacked("SBGGR10_CSI2P", "SRGGB10")


def test_the_pi5_twin_names_compressed_raw_as_picamera2_does(fake_picamera2):
    fake_picamera2.RIG.platform = "pisp"
    with fake_picamera2.Picamera2(0) as cam:
        with pytest.raises(RuntimeError, match="Unrecognised raw format BGGR16_PISP_COMP1"):
            cam.configure(cam.create_still_configuration(raw={"format": "BGGR16_PISP_COMP1"}))
        cam.configure(cam.create_still_configuration(raw={"format": "SRGGB10_CSI2P", "size": (3280, 2464)}))
        assert cam.camera_configuration()["raw"]["format"] == "BGGR_PISP_COMP1"


@pytest.mark.slow
def test_pi5_frames_end_to_end_dng_tiff_and_pose(backend, fake_picamera2, room, camera, tmp_path):
    import io

    import tifffile

    from rig.capture.files import encode_frame
    from rig.vision.locator import Locator

    fake_picamera2.RIG.platform = "pisp"
    truth = Pose.upward([1.873, 1.260, 0.256], 35.0)
    fake_picamera2.RIG.pose = lambda: truth
    with backend(0) as cam:
        frame = cam.capture()
    encoded = encode_frame(frame, "pi5.dng")
    rgb = tifffile.imread(io.BytesIO(encoded.tiff))
    assert rgb.shape == (2464, 3280, 3) and rgb.dtype == np.uint16 and rgb.max() > 1023
    (tmp_path / "pi5.dng").write_bytes(encoded.dng)
    (tmp_path / "pi5.tiff").write_bytes(encoded.tiff)
    locator = Locator(room, camera.with_timing(exposure_us=float(frame.metadata["ExposureTime"])))
    for result in (locator.locate_bayer(frame.bayer, frame.pattern, frame.black_level),
                   locator.locate_file(tmp_path / "pi5.dng"), locator.locate_file(tmp_path / "pi5.tiff")):
        assert result.pose is not None, result.reason
        assert np.linalg.norm(np.subtract(result.pose.position, truth.position)) < 0.05


def test_a_pypi_pidng_that_picamera2_cannot_call_is_refused_at_start(backend, fake_picamera2):
    fake_picamera2.RIG.dng_model_argument = True     # picamera2 passing the model; PyPI pidng 4.0.9 installed
    with pytest.raises(CameraError, match=r"PiDNG .* cannot write picamera2's DNGs.*python3-pidng"):
        backend(0)
    assert fake_picamera2.RIG.opened == []


def test_the_pi_install_never_pulls_pypi_pidng():
    import tomllib

    root = Path(__file__).parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    assert not [d for d in project["dependencies"] if d.lower().startswith("pidng")], \
        "a base dependency on PyPI's pidng shadows the apt python3-pidng picamera2 needs"
    assert any(d.startswith("pidng") for d in project["optional-dependencies"]["dng"])
    install = (root / "systemd" / "install.sh").read_text()
    assert "python3-pidng" in install and '--only-binary "$COMPILED" "$SRC"\n' in install   # no [dng] extra


def test_dng_writing_without_pidng_says_how_to_get_it(monkeypatch):
    from rig.errors import ImageError
    from rig.imaging.raw import dng_bytes

    monkeypatch.setitem(sys.modules, "pidng.core", None)
    with pytest.raises(ImageError, match=r"needs PiDNG.*python3-pidng.*vlp-rig\[dng\]"):
        dng_bytes(np.zeros((4, 4), np.uint16), "BGGR", 64, 1023)


@pytest.mark.parametrize("loop_batch, oldest_age_frames", [(1, 0), (3, 2)])
def test_under_load_the_newest_request_is_not_always_the_newest_frame(fake_picamera2, loop_batch,
                                                                      oldest_age_frames):
    """picamera2 runs a waiting capture before it trims its completed requests: when its event loop
    takes several frames a pass, a waiting capture_request gets the oldest of them."""
    from rig.model.clock import sensor_clock_ns

    frame_us = 50_000
    fake_picamera2.RIG.loop_batch = loop_batch
    with fake_picamera2.Picamera2(0) as cam:
        cam.configure(cam.create_video_configuration(raw={"format": "SRGGB10", "size": (640, 480)},
                                                     controls={"FrameDurationLimits": (frame_us, frame_us)}))
        cam.start()
        ages = []
        for _ in range(4):
            request = cam.capture_request()
            md = request.get_metadata()
            started_ns = md["SensorTimestamp"] - 1000 * md["ExposureTime"]
            ages.append((sensor_clock_ns() - started_ns) / 1e3 / frame_us)
            request.release()
    # an age counts from the frame's start, so a frame handed over as it completes is 1 frame old
    assert max(ages) == pytest.approx(1 + oldest_age_frames, abs=0.5)


@pytest.fixture
def broken_picamera2(tmp_path, monkeypatch):
    """A `picamera2` whose import fails as it does with a pip numpy 2 shadowing apt's 1.24."""
    package = tmp_path / "broken" / "picamera2"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(
        'raise ValueError("numpy.dtype size changed, may indicate binary incompatibility. '
        'Expected 96 from C header, got 88 from PyObject")\n')
    monkeypatch.syspath_prepend(str(package.parent))
    monkeypatch.delitem(sys.modules, "picamera2", raising=False)
    return package


def test_a_numpy_abi_break_at_the_picamera2_import_names_the_fix(broken_picamera2):
    from rig.devices.base import InstallError
    from rig.devices.camera.picamera2_backend import Picamera2Camera

    with pytest.raises(InstallError, match=r"picamera2 cannot be imported with numpy .*dtype size changed.*"
                                           r"pip numpy shadows the apt numpy.*pip uninstall numpy") as caught:
        Picamera2Camera(0)
    assert caught.value.retry is False


def test_the_daemon_shows_a_broken_install_once_and_stops_retrying(broken_picamera2, tmp_path):
    from tests.test_daemon import Rig, rig_config

    attempts = []

    def devices(cfg):
        attempts.append(1)
        return open_rig_devices_with_picamera2(cfg)

    rig = Rig(rig_config(tmp_path), open_devices=devices, ready=False)
    try:
        status = rig.wait_for(lambda s: s["reason"].startswith("install:"))
        assert status["state"] == "error" and "pip uninstall numpy" in status["reason"]
        assert "not retried" in status["reason"]
        seen = len(attempts)
        deadline = time.monotonic() + 1.0     # five retry periods of 0.2 s: none may open again
        while time.monotonic() < deadline:
            rig.status()
        assert len(attempts) == seen == 1
    finally:
        rig.stop()


def open_rig_devices_with_picamera2(cfg):
    from rig.wiring import open_rig_devices

    return open_rig_devices(cfg.with_overrides({"camera": {"backend": "picamera2"}}))
