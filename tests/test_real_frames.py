"""Real photographs: the thesis rig's own frame locates with files a user writes from its README.

`../shared/real/thesis/VLP_11_8.tiff` (beside the repository; the test skips without it): floor
point 11 (1.623, 1.260) m, camera 0.256 m up, LED7, LED11 (cut by the border), LED8 and LED14 in
view; 3264x2464, stripes showing 18.9 µs rows; Table 4.4 fits it only mirrored (surveyed seen from
below). The camera file is the thesis calibration restated for 3264x2464 as the README gives it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig.cli import main
from rig.model.room import Room

FRAME = Path(__file__).resolve().parents[1] / "../shared/real/thesis/VLP_11_8.tiff"
POINT_11 = np.array([1.623, 1.260, 0.256])
IN_VIEW = {"LED7", "LED11", "LED8", "LED14"}

pytestmark = pytest.mark.skipif(not FRAME.is_file(), reason="the real thesis frame is not beside the repository")

CAMERA_YAML = """%YAML:1.0
---
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 2577.25, 0., 1626.59, 0., 2581.29, 1239.51, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.2172, -0.6233, -0.0008, -0.0004, 0.5242 ]
image_width: 3264
image_height: 2464
row_time_us: {row_time}
"""


def _files(tmp_path, row_time=18.9, mirrored=True):
    camera = tmp_path / "camera.yaml"
    camera.write_text(CAMERA_YAML.format(row_time=row_time))
    room = tmp_path / "room.toml"
    table = Room.load()                                    # Table 4.4, as a user would type it
    text = table.dumps()
    room.write_text(("surveyed_from_below = true\n" if mirrored else "") + text)
    return room, camera


def _locate(capsys, *args):
    assert main(["locate", "--json", *map(str, args), str(FRAME)]) == 0
    out, err = capsys.readouterr()
    return json.loads(out.strip().splitlines()[-1]), err


def test_the_thesis_frame_locates_from_files_written_from_its_readme(tmp_path, capsys):
    room, camera = _files(tmp_path)
    doc, _ = _locate(capsys, "--room", room, "--camera", camera)
    assert doc["ok"], doc["reason"]
    assert {led["id"] for led in doc["leds"]} == IN_VIEW
    error = np.linalg.norm(np.subtract(doc["position_m"], POINT_11))
    assert error <= 0.07
    # its centres reproject ~1.4 px off, more than their outlines' noise: the covariance widens
    # to the error the survey and calibration leave, not millimetres
    assert error < 2 * doc["position_sigma_m"] < 0.3
    assert doc["row_time_us"] == pytest.approx(18.9, rel=0.01)
    assert "notes" not in doc


def test_the_thesis_frame_with_the_shipped_room_and_the_embedded_camera(capsys, caplog):
    """3264 px wide against the sensor's 3280: used with the principal point shifted, and said."""
    doc, _ = _locate(capsys, "--room", "builtin:thesis-from-below")
    assert doc["ok"], doc["reason"]
    assert {led["id"] for led in doc["leds"]} == IN_VIEW
    assert np.linalg.norm(np.subtract(doc["position_m"], POINT_11)) <= 0.07
    assert doc["border_px"] == [8.0, 0.0]
    assert any("centred border of 8 px" in note for note in doc["notes"])
    assert any("centred border of 8 px" in r.getMessage() for r in caplog.records)


def test_the_thesiss_quoted_18_us_rows_are_corrected_by_the_frame(tmp_path, capsys):
    room, camera = _files(tmp_path, row_time=18.0)
    doc, _ = _locate(capsys, "--room", room, "--camera", camera)
    assert doc["ok"], doc["reason"]
    assert {led["id"] for led in doc["leds"]} == IN_VIEW
    assert doc["row_time_us"] == pytest.approx(18.9, rel=0.01)
    assert any("says 18.000 µs" in note for note in doc["notes"])


def test_table_4_4_as_printed_is_told_to_declare_its_handedness(tmp_path, capsys):
    room, camera = _files(tmp_path, mirrored=False)
    doc, _ = _locate(capsys, "--room", room, "--camera", camera)
    assert doc["ok"] is False
    assert "mirror image" in doc["reason"] and "surveyed_from_below = true" in doc["reason"]


def test_the_embedded_room_points_to_the_builtin_declared_survey(capsys):
    doc, _ = _locate(capsys)
    assert doc["ok"] is False
    assert "builtin:thesis-from-below" in doc["reason"]


def test_bench_real_runs_the_known_real_frames(capsys):
    from rig.bench.real import run_real
    results = run_real(FRAME.parents[1])
    thesis = next(r for r in results if r.frame.image == "thesis/VLP_11_8.tiff")
    assert thesis.found and thesis.passed, thesis.reason


def test_the_shipped_detector_locates_the_thesis_frame_through_the_outlines_in_its_boxes(capsys):
    """`locate --yolo builtin:led_detector` names all four (LED11 cut by the left border) and, with
    the outlines measured in its boxes, gives the ROI path's pose within a centimetre; box centres
    alone (the thesis's way) leave the cut LED11 out and cannot tell three luminaires' poses apart."""
    pytest.importorskip("onnxruntime")
    roi, _ = _locate(capsys, "--room", "builtin:thesis-from-below")
    doc, _ = _locate(capsys, "--room", "builtin:thesis-from-below", "--yolo", "builtin:led_detector")
    assert doc["ok"], doc["reason"]
    assert {led["id"] for led in doc["leds"]} == IN_VIEW
    assert np.linalg.norm(np.subtract(doc["position_m"], roi["position_m"])) < 0.01
    assert "covariance" in doc
    thesis, _ = _locate(capsys, "--room", "builtin:thesis-from-below", "--yolo", "builtin:led_detector",
                        "--yolo-centres", "box")
    assert not thesis["ok"]


@pytest.mark.slow
def test_bench_real_runs_only_the_real_frames(capsys):
    assert main(["bench", "--real", str(FRAME.parents[1])]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("== real frames: ") and "thesis/VLP_11_8.tiff: PASS" in out
    assert out.count("== ") == 1 and "track" not in out     # no simulated scenario, no stream bench
    assert "bench finished in" in err


def test_plain_locate_says_what_the_frame_showed_and_the_error_against_the_known_point(capsys):
    assert main(["locate", "--room", "builtin:thesis-from-below", str(FRAME)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("VLP_11_8.tiff: x 1.6") and "4 LEDs" in lines[0]
    assert lines[1].startswith("  rows 18.9") and lines[1].endswith(" µs, as the stripes show them")
    assert lines[2].startswith("  border: 3264x2464 image used as the calibrated frame") and "8 px left and right" in lines[2]
    assert lines[3] == ("  room builtin:thesis-from-below: surveyed from below (surveyed_from_below = true): "
                        "x mirrored, the pose in the file's own coordinates")
    known = lines[4]
    assert known.startswith("  known point (thesis/VLP_11_8.tiff in rig/data/real_frames.toml): "
                            "(1.623, 1.260, 0.256) m, ") and known.endswith(" cm from this pose (target 7 cm)")
    assert float(known.split("m, ")[1].split(" cm")[0]) < 7
