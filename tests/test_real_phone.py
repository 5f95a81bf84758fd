"""Real phone frames: the Luxapose test rig's two Lumia 1020 JPEGs (`../shared/real/lumia/`, beside
the repository; the tests skip without them) locate with the room and camera files shipped beside
them, stored as they are and turned every way.

Both show the five bare LEDs 2.46 m up as glows: a clipped core, light falling off over ~100 px,
stripes across. `x_0_y_1.27.jpg` was taken with the phone on the floor at x = 0, y = 1.27 cm;
`small_blob.jpg` from a phone held up and tilted (no known position).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.cli import main
from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.vision.frames import load_file
from rig.vision.locator import Locator

LUMIA = Path(__file__).resolve().parents[1] / "../shared/real/lumia"
ROOM, CAMERA = LUMIA / "room.toml", LUMIA / "camera.yaml"
FIVE = {"F2000", "F2500", "F3000", "F3500", "F4000"}
SPOT = np.array([0.0, 0.0127])             # x = 0, y = 1.27 cm (x mirrored: 0 either way)

pytestmark = pytest.mark.skipif(not (LUMIA / "x_0_y_1.27.jpg").is_file(),
                                reason="the real Lumia frames are not beside the repository")


def _locate(capsys, image):
    assert main(["locate", "--json", "--room", str(ROOM), "--camera", str(CAMERA), str(image)]) == 0
    out, _ = capsys.readouterr()
    return json.loads(out.strip().splitlines()[-1])


def test_the_phone_on_the_floor_is_located_near_its_spot_with_an_honest_sigma(capsys):
    doc = _locate(capsys, LUMIA / "x_0_y_1.27.jpg")
    assert doc["ok"], doc["reason"]
    assert {led["id"] for led in doc["leds"]} == FIVE
    error = np.linalg.norm(np.subtract(doc["position_m"][:2], SPOT))
    assert error < 0.035                   # 2.7 cm; the target is 2 cm (docs/benchmarks.md)
    assert error < 2 * doc["position_sigma_m"]
    assert 0.0 <= doc["position_m"][2] < 0.05      # the camera a centimetre above the floor
    assert "turned_deg" not in doc and doc["exif_orientation"] == 1


def test_the_tilted_phone_is_located_below_the_leds(capsys):
    doc = _locate(capsys, LUMIA / "small_blob.jpg")
    assert doc["ok"], doc["reason"]
    assert {led["id"] for led in doc["leds"]} == FIVE
    assert 1.0 < doc["position_m"][2] < 2.4


@pytest.mark.slow
@pytest.mark.parametrize("name", ["x_0_y_1.27", "small_blob"])
def test_the_frames_turned_every_way_give_the_same_ids_and_position(name, tmp_path):
    """Stored turned (PNG and TIFF written rotated, no tag): the odd turns from the stripes, the
    same luminaires at the same stored pixels, the same position within a millimetre (the
    principal point is the frame's centre and there is no distortion, so a half turn moves
    nothing that the fix can tell: the note says the heading may be off by 180°)."""
    locator = Locator(Room.load(ROOM), CameraModel.load(CAMERA))
    stored = np.asarray(load_file(LUMIA / f"{name}.jpg").data)
    plain = locator.locate_file(LUMIA / f"{name}.jpg")
    assert plain.ok, plain.reason
    for k, suffix in ((1, ".png"), (2, ".tiff"), (3, ".png")):
        path = tmp_path / f"turned{k}{suffix}"
        assert cv2.imwrite(str(path), np.ascontiguousarray(np.rot90(stored, k)))
        turned = locator.locate_file(path)
        assert turned.ok, turned.reason
        assert {led.id for led in turned.leds} == {led.id for led in plain.leds} == FIVE
        assert np.linalg.norm(np.subtract(turned.position_m, plain.position_m)) < 0.001
        if k % 2:
            assert turned.turned_deg in (90, 270)
            assert any("heading may be off by 180°" in note for note in turned.notes)
        # the centres are on the stored grid: where the turned file shows each luminaire
        h, w = stored.shape[:2]
        ours = {led.id: led.center_px for led in plain.leds}
        for led in turned.leds:
            x, y = ours[led.id]
            expected = {1: (y, w - 1 - x), 2: (w - 1 - x, h - 1 - y), 3: (h - 1 - y, x)}[k]
            assert led.center_px == pytest.approx(expected, abs=1.0)
