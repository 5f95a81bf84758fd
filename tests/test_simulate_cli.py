"""`vlp-rig simulate`: files named like the rig's captures, readable raw, and consistent truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rawpy
import tifffile

from rig.cli import main
from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.model.points import servo_angles


@pytest.mark.slow
def test_simulate_writes_frames_truth_room_and_camera(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--points", "6,19", "--step", "160", "--limit", "2"]) == 0
    assert "wrote 2 frames (3280x2464)" in capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert names == ["VLP_6_1.dng", "VLP_6_1.tiff", "VLP_6_2.dng", "VLP_6_2.tiff",
                     "camera.yaml", "room.toml", "truth.jsonl"]
    assert Room.load(out / "room.toml").leds == Room.load().leds
    assert CameraModel.load(out / "camera.yaml").size == (3280, 2464)

    truth = [json.loads(line) for line in (out / "truth.jsonl").read_text().splitlines()]
    assert [t["image"] for t in truth] == ["VLP_6_1.tiff", "VLP_6_2.tiff"]
    assert truth[0]["position_m"] == pytest.approx([1.623, 1.010, 0.256])
    assert truth[1]["servo_deg"] == 160.0
    led = truth[0]["leds"][0]
    assert set(led) >= {"id", "center_px", "bbox", "visible_fraction"}

    rgb = tifffile.imread(out / "VLP_6_1.tiff")
    assert rgb.shape == (2464, 3280, 3) and rgb.dtype == np.uint16
    u, v = (int(round(c)) for c in led["center_px"])
    assert rgb[v - 40:v + 40, u - 40:u + 40].max() > 20000          # the LED is there...
    assert np.median(rgb[:200, :200]) < 2000                         # ...on a dark ceiling
    with rawpy.imread(str(out / "VLP_6_1.dng")) as raw:
        pattern = "".join(raw.color_desc.decode()[i] for i in raw.raw_pattern.ravel())
        assert pattern == "BGGR"
        assert raw.raw_image.shape == (2464, 3280)
        assert raw.white_level == 1023 and list(raw.black_level_per_channel) == [64] * 4


def test_a_full_turn_at_2_degrees_is_161_shots():
    angles = servo_angles(2.0)
    assert len(angles) == 161 and angles[-1] == 320.0
    assert len(servo_angles(40.0)) == 9


@pytest.mark.slow
def test_poses_from_a_file(tmp_path):
    poses = tmp_path / "poses.jsonl"
    poses.write_text('{"point": "A", "position_m": [1.2, 1.0, 0.5], "servo_deg": 10, "tilt_x_deg": 5}\n'
                     '{"point": "A", "position_m": [1.3, 1.0, 0.5]}\n')
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--poses", str(poses), "--no-dng", "--format", "png"]) == 0
    truth = [json.loads(line) for line in (out / "truth.jsonl").read_text().splitlines()]
    assert [t["image"] for t in truth] == ["VLP_A_1.png", "VLP_A_2.png"]
    assert truth[1]["position_m"] == pytest.approx([1.3, 1.0, 0.5])
    assert not list(out.glob("*.dng"))


@pytest.mark.slow                  # a full-resolution render through the ISP
def test_simulate_a_scenario_writes_its_delivered_frames_and_a_camera_that_fits_them(tmp_path, capsys):
    import cv2

    from rig.vision.locator import Locator

    out = tmp_path / "crop"
    assert main(["simulate", "--scenario", "centred-crop", "--count", "1", "--seed", "4", "--out", str(out)]) == 0
    assert "wrote 1 centred-crop frames" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["VLP_centred-crop_1.png", "camera.yaml", "room.toml", "truth.jsonl"]
    image = cv2.imread(str(out / "VLP_centred-crop_1.png"), cv2.IMREAD_UNCHANGED)
    camera = CameraModel.load(out / "camera.yaml")
    assert image.shape == (2464, 3264, 3) and image.dtype == np.uint8 and camera.size == (3264, 2464)
    truth = json.loads((out / "truth.jsonl").read_text())
    result = Locator(Room.load(out / "room.toml"), camera).locate_file(out / truth["image"])
    if result.ok:                               # truth is in the cut frame's pixels and pose
        assert np.hypot(*np.subtract(result.position_m, truth["position_m"])[:2]) < 0.05
    shown = [led for led in truth["leds"] if led["visible_fraction"] >= 0.999]
    assert shown
    for led in shown:
        x0, y0, x1, y1 = led["bbox"]
        assert 0 <= x0 < x1 <= 3264 and 0 <= y0 < y1 <= 2464


def test_simulate_scenario_refuses_unknown_names(tmp_path, capsys):
    assert main(["simulate", "--scenario", "nope", "--count", "1", "--out", str(tmp_path / "x")]) == 2
    assert "--scenario nope" in capsys.readouterr().err
