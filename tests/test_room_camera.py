"""Room and camera files: the embedded defaults, round trips, scaling and the promised errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rig import config as rigconfig
from rig.cli import main
from rig.errors import ConfigError, ImageError
from rig.model.camera import CameraModel
from rig.model.room import Room, frequency_resolution_hz


def test_embedded_room_is_table_4_4(room):
    assert [led.id for led in room.leds] == ["LED13", "LED7", "LED11", "LED4", "LED14", "LED8", "LED12", "LED3"]
    assert room.by_id("LED13").position_m == (0.330, 0.485, 2.710)
    assert room.by_id("LED3").position_m == (2.908, 2.085, 2.710)
    assert sorted(room.frequencies) == [1000 + 500 * i for i in range(8)]
    assert all(led.diameter_m == 0.150 for led in room.leds)


def test_room_round_trip(tmp_path, room):
    room.save(tmp_path / "room.toml")
    again = Room.load(tmp_path / "room.toml")
    assert again.leds == room.leds


def test_a_height_band_survives_a_round_trip(tmp_path, room):
    banded = Room(room.leds, room.source, camera_height_m=(0.2, 0.35))
    banded.save(tmp_path / "room.toml")
    assert Room.load(tmp_path / "room.toml").camera_height_m == (0.2, 0.35)
    assert Room.load(None).camera_height_m is None


@pytest.mark.parametrize("text, message", [
    ("", r"no \[\[led\]\] entries"),
    ("[[led]]\nid='A'\nfrequency_hz=1000\nposition_m=[0,0,2]\n", r"led\[0\].diameter_m: missing"),
    ("[[led]]\nid='A'\nfrequency_hz=1000\nposition_m=[0,0]\ndiameter_m=0.1\n", "three numbers"),
    ("[[led]]\nid='A'\nfrequency_hz=-5\nposition_m=[0,0,2]\ndiameter_m=0.1\n", "outside"),
    ("[[led]]\nid='A'\nfrequency_hz=1000\nposition_m=[0,0,2]\ndiameter_m=0.1\ncolour='red'\n", "unknown key"),
    ("[[led]]\nid='A'\nfrequency_hz='1k'\nposition_m=[0,0,2]\ndiameter_m=0.1\n", "expected a number"),
    ("[[led]]\nid='A'\nfrequency_hz=1000\nposition_m=[0,0,2]\ndiameter_m=0.1\n"
     "[[led]]\nid='A'\nfrequency_hz=2000\nposition_m=[1,0,2]\ndiameter_m=0.1\n", "more than once"),
    ("[[led]]\nid='A'\nfrequency_hz=1000\nposition_m=[0,0,2]\ndiameter_m=0.1\n"
     "[[led]]\nid='B'\nfrequency_hz=1000\nposition_m=[1,0,2]\ndiameter_m=0.1\n", "more than one led"),
    ("led = " + "[" * 5000 + "]" * 5000, "nested more than 8 deep"),
    ("[[led]]\nid='A'\nfrequency_hz=1000\ndiameter_m=0.1\nposition_m=" + "[" * 9 + "0" + "]" * 9,
     "nested more than 8 deep"),
    ("[[led]\n", "not valid TOML"),
    ("camera_height_m = [0.5, 0.2]\n[[led]]\nid='A'\nfrequency_hz=1000\nposition_m=[0,0,2]\ndiameter_m=0.1\n",
     r"camera_height_m: expected \[lo, hi\]"),
    ("camera_height_m = 0.3\n[[led]]\nid='A'\nfrequency_hz=1000\nposition_m=[0,0,2]\ndiameter_m=0.1\n",
     r"camera_height_m: expected \[lo, hi\]"),
])
def test_bad_room_files(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as err:
        Room.load(path)
    assert str(path) in str(err.value)


def _room_toml(frequencies) -> str:
    return "".join(f"[[led]]\nid = 'L{i}'\nfrequency_hz = {f!r}\nposition_m = [{i % 100 * 0.2:.1f}, "
                   f"{i // 100 * 0.2:.1f}, 2.7]\ndiameter_m = 0.15\n" for i, f in enumerate(frequencies))


@pytest.mark.slow
def test_a_large_room_with_repeated_frequencies_is_refused_naming_the_first_of_them():
    frequencies = [1000.0 + 50 * i for i in range(10_000)]
    frequencies[5000:5030] = frequencies[:30]               # 30 frequencies used twice
    with pytest.raises(ConfigError, match=r"\[1000.0, 1050.0, .*, 1450.0\] and 20 more Hz used by more than one"):
        Room.parse(_room_toml(frequencies), "big.toml")


def test_frequencies_the_camera_cannot_tell_apart_are_refused_with_the_pair_and_the_limit(tmp_path, camera, capsys):
    near = tmp_path / "near.toml"
    near.write_text(_room_toml([1000, 1000.001, 2000]))
    limit = frequency_resolution_hz(camera.row_time_us, camera.height)
    assert limit == pytest.approx(1 / (2464 * 18.904e-6))      # one cycle over the 46.6 ms readout
    with pytest.raises(ConfigError, match=r"L0 \(1000 Hz\) and L1 \(1000.001 Hz\) are 0.001 Hz apart; "
                                          r"no frame of .* tells frequencies closer than 21.5 Hz apart"):
        rigconfig.resolve_room_and_camera(rigconfig.defaults(), room_path=near)
    cv2.imwrite(str(tmp_path / "frame.png"), np.zeros((8, 8), np.uint8))
    assert main(["locate", "--room", str(near), str(tmp_path / "frame.png")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "0.001 Hz apart" in err
    far = tmp_path / "far.toml"
    far.write_text(_room_toml([1000, 1000 + 1.01 * limit]))
    assert len(rigconfig.resolve_room_and_camera(rigconfig.defaults(), room_path=far)[0].leds) == 2


def test_camera_defaults_are_the_thesis_calibration(camera):
    assert (camera.width, camera.height) == (3280, 2464)
    half = camera.scaled_to(1640, 1232)
    assert half.fx == pytest.approx(1288.6255, abs=1e-3)
    assert half.fy == pytest.approx(1290.6448, abs=1e-3)
    assert list(camera.distortion) == [0.2172, -0.6233, -0.0008, -0.0004, 0.5242]
    assert camera.row_time_us == pytest.approx(3448 / 182.4, rel=1e-3)


def test_camera_file_is_what_cv2_filestorage_reads(tmp_path, camera):
    path = tmp_path / "camera.yaml"
    camera.save(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("camera_matrix").mat(), camera.matrix)
    assert fs.getNode("distortion_coefficients").mat().shape == (1, 5)
    assert int(fs.getNode("image_width").real()) == 3280
    fs.release()
    again = CameraModel.load(path)
    assert np.allclose(again.matrix, camera.matrix) and again.row_time_us == camera.row_time_us


def test_a_plain_opencv_calibration_file_loads(tmp_path):
    path = tmp_path / "cal.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.array([[1000.0, 0, 640], [0, 1000, 360], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.release()
    cam = CameraModel.load(path)
    assert cam.row_time_us is None and cam.fx == 1000


def test_binning_scales_intrinsics_about_pixel_centres_and_row_time(camera):
    half = camera.scaled_to(1640, 1232)
    assert half.cx == pytest.approx((camera.cx + 0.5) / 2 - 0.5)
    assert half.row_time_us == pytest.approx(2 * camera.row_time_us)
    assert half.exposure_us == camera.exposure_us
    # A point projects to the same place, halved, in both models.
    pt = np.array([[[0.3, -0.2, 2.4]]])
    full_px = cv2.projectPoints(pt, np.zeros(3), np.zeros(3), camera.matrix, camera.distortion)[0].ravel()
    half_px = cv2.projectPoints(pt, np.zeros(3), np.zeros(3), half.matrix, half.distortion)[0].ravel()
    assert np.allclose((full_px + 0.5) / 2 - 0.5, half_px)


def test_other_aspect_ratio_is_a_clear_error(camera):
    with pytest.raises(ImageError, match="1632x1632.*3280x2464"):
        camera.scaled_to(1632, 1632)


@pytest.mark.parametrize("body, message", [
    ("image_width: 100\n", "missing key"),
    ("camera_matrix: !!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: d\n   data: [1., 0., 0., 1.]\n"
     "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [0., 0., 0., 0., 0.]\n"
     "image_width: 100\nimage_height: 100\n", "expected 3x3"),
    ("camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [1., 0., 5., 0., 1., 5., 0., 0., 1.]\n"
     "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 3\n   dt: d\n   data: [0., 0., 0.]\n"
     "image_width: 100\nimage_height: 100\n", "3 values"),
    ("camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [1., 0., 5., 0., 1., 5., 0., 0., 1.]\n"
     "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [0., 0., 0., 0., 0.]\n"
     "image_width: 100\nimage_height: 100\nrow_time_us: -3\n", "row_time_us"),
    ("camera_matrix: [1, 2\n", "not an OpenCV FileStorage"),
    ("camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [1., 0., 5., 0., 1., 5., 0., 0., 1.]\n"
     "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [0., 0., 0., 0., 0.]\n"
     "image_width: 100\nimage_height: 100\nfocal: 3\n", "unknown key"),
])
def test_bad_camera_files(tmp_path, body, message):
    path = tmp_path / "cam.yaml"
    path.write_text("%YAML:1.0\n---\n" + body)
    with pytest.raises(ConfigError, match=message) as err:
        CameraModel.load(path)
    assert str(path) in str(err.value)


def test_a_centred_border_shifts_the_principal_point(camera):
    """Converters write the IMX219's 3280x2464 frame as 3264x2464: a centred 8-px border."""
    cropped = camera.scaled_to(3264, 2464)
    assert cropped.border_px == (8.0, 0.0) and cropped.bordered
    assert cropped.cx == pytest.approx(camera.cx - 8) and cropped.fx == camera.fx
    assert cropped.row_time_us == camera.row_time_us
    assert "8 px left and right" in cropped.describe_border()
    # A point projects to the same sensor pixel, 8 px to the left in the cropped image.
    pt = np.array([[[0.3, -0.2, 2.4]]])
    full_px = cv2.projectPoints(pt, np.zeros(3), np.zeros(3), camera.matrix, camera.distortion)[0].ravel()
    crop_px = cv2.projectPoints(pt, np.zeros(3), np.zeros(3), cropped.matrix, cropped.distortion)[0].ravel()
    assert np.allclose(full_px - [8, 0], crop_px)
    binned = camera.scaled_to(1632, 1232)           # binned, then cropped the same way
    assert binned.border_px == (4.0, 0.0) and binned.row_time_us == pytest.approx(2 * camera.row_time_us)


def test_embedded_camera_is_the_thesis_calibration_of_its_own_frames():
    thesis = CameraModel.thesis_frames()
    assert thesis.size == (3264, 2464) and not thesis.bordered
    # the README's restatement of the 1632x1632 letterbox
    assert (thesis.fx, thesis.fy) == (pytest.approx(2577.25, abs=0.01), pytest.approx(2581.29, abs=0.01))
    assert (thesis.cx, thesis.cy) == (pytest.approx(1626.59, abs=0.01), pytest.approx(1239.51, abs=0.01))
    sensor = CameraModel.load()
    assert sensor.size == (3280, 2464) and not sensor.bordered and sensor.cx == pytest.approx(thesis.cx + 8)
    assert np.allclose(sensor.scaled_to(3264, 2464).matrix, thesis.matrix)
