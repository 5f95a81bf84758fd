"""The shipped luminaire detector (models/led_detector.onnx) and its export: no training here.

The model's accuracy targets are measured by `vlp-rig bench --yolo builtin:led_detector` (see
models/README.md); these tests check what a user relies on: the file loads as a YOLOv8 export
with its metadata, `locate --yolo builtin:led_detector` takes it, and on a few freshly simulated
frames it boxes and names the luminaires and the pose comes out near the truth.
"""

from __future__ import annotations

import ast
import json

import numpy as np
import pytest

pytest.importorskip("onnxruntime")

from rig.model.room import Room
from rig.sim import scenarios as sc
from rig.bench.locate import box_iou
from rig.vision.locator_choice import MODELS_DIR, load_yolo, resolve_model
from rig.vision.onnx import YOLO, open_model
from rig.vision.yolo import YoloDetector, guess_layout
from rig.vision.yolo_locate import YoloLocator

SHIPPED = MODELS_DIR / "led_detector.onnx"
needs_model = pytest.mark.skipif(not SHIPPED.is_file(), reason="models/led_detector.onnx not in this checkout")


@needs_model
def test_shipped_detector_is_a_yolov8_export_of_the_thesis_room():
    model = open_model(resolve_model("builtin:led_detector"))
    assert model.kind == YOLO
    meta = model.metadata
    names = ast.literal_eval(meta["names"])             # Ultralytics writes a dict literal
    assert [names[i] for i in range(len(names))] == [led.id for led in Room.load().leds]
    h, w = ast.literal_eval(meta["imgsz"])
    assert model.input_shape == [1, 3, h, w] and int(meta["stride"]) == 16 and meta["task"] == "detect"
    assert meta["batch"] == "1" and int(meta["parameters"]) < 200_000
    assert model.output_shape == [1, 4 + len(names), (h // 16) * (w // 16)]
    assert guess_layout(model.output_shape, len(names)) == "v8"
    assert SHIPPED.stat().st_size <= 5 * 1024 * 1024


@pytest.mark.slow                  # full-resolution renders
@needs_model
@pytest.mark.parametrize("name, index, locates", [("thesis-grid", 0, True), ("thesis-grid", 7, True),
                                                  ("centred-crop", 1, False)])
def test_shipped_detector_boxes_names_and_locates_simulated_frames(name, index, locates):
    """Every whole luminaire boxed and named; on the ideal-diffuser grid the pose within 10 cm
    (ring luminaires' box centres are looser: the model card gives their fix rate)."""
    scenario = sc.build(name)
    frame = scenario.render(index)
    image = scenario.deliver(frame)
    truth = scenario.truth_json(frame, "frame")
    camera = scenario.locator_camera
    if scenario.crop:                                  # the cut 8-bit frame: its own camera window
        camera = sc.cropped_camera(camera, *scenario.crop)
    locator = YoloLocator(load_yolo(SHIPPED, scenario.locator_room), scenario.locator_room, camera)
    if image is None:
        result = locator.locate_bayer(frame.bayer, frame.sensor.pattern, frame.sensor.black_level)
    else:
        result = locator.locate_image(image)
    found = list(result.leds) + list(result.dropped)
    whole = [led for led in truth["leds"] if led["visible_fraction"] >= 0.999]
    assert len(whole) >= 3
    for led in whole:
        best = max(found, key=lambda f: box_iou(f.bbox, led["bbox"]))
        assert box_iou(best.bbox, led["bbox"]) >= 0.5 and best.id == led["id"], led["id"]
    if not locates:
        return
    assert result.ok, result.reason
    assert np.hypot(*(np.subtract(result.position_m, truth["position_m"])[:2])) < 0.10


def test_export_metadata_round_trips_through_the_yolo_reader(tmp_path):
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from rig.learn.detector import TinyDetector, export

    torch.manual_seed(0)
    names = [led.id for led in Room.load().leds]
    path = tmp_path / "det.onnx"
    export(TinyDetector(len(names)), path, names, (96, 128), {"train_frames": "0"})
    detector = YoloDetector(path)
    assert detector.names == names and detector.input_size == (96, 128)
    meta = detector.onnx.metadata
    assert json.loads(meta["widths"]) and meta["train_frames"] == "0" and meta["stride"] == "16" and meta["batch"] == "1"
    out = detector.onnx.run(detector.preprocess(np.zeros((60, 80), np.uint8))[0])
    assert out.shape == (1, 4 + len(names), 6 * 8)
    assert ((out[0, 4:] >= 0) & (out[0, 4:] <= 1)).all()          # sigmoid scores, as YOLOv8
    assert load_yolo(path, Room.load()) is not None                # `locate --yolo` takes it



@pytest.mark.parametrize("label, says", [
    ("0 nan 0.5 0.1 0.1", "a.txt:2: box nan 0.5 0.1 0.1 is not four finite numbers in [0, 1]"),
    ("0 0.5 0.5 0.1 inf", "a.txt:2: box 0.5 0.5 0.1 inf is not four finite numbers in [0, 1]"),
    ("0 0.5 0.5 1.5 0.1", "is not four finite numbers in [0, 1]"),
    ("3 0.5 0.5 0.1 0.1", "a.txt:2: class 3 is not in classes.txt (0-1)"),
    ("0 0.5 0.5", "a.txt:2: expected 'class cx cy w h', got 3 fields"),
    ("x 0.5 0.5 0.1 0.1", "expected an integer class and four numbers"),
])
def test_a_label_line_that_is_not_a_box_is_refused_naming_its_line(label, says):
    from rig.errors import ConfigError
    from rig.learn.labels import parse_yolo_text

    with pytest.raises(ConfigError) as caught:
        parse_yolo_text(f"1 0.5 0.5 0.2 0.2\n{label}\n", "labels/train/a.txt", classes=2)
    assert says in str(caught.value)
    cls, boxes = parse_yolo_text("1 0.5 0.5 0.2 0.2\n\n0 0.25 0.75 0.1 0.1\n", "ok.txt", classes=2)
    assert cls.tolist() == [1, 0] and boxes.tolist() == [[0.5, 0.5, 0.2, 0.2], [0.25, 0.75, 0.1, 0.1]]


def test_train_detector_refuses_nan_labels_before_training(tmp_path, capsys):
    pytest.importorskip("torch")
    import cv2

    from rig.cli import main

    (tmp_path / "classes.txt").write_text("LED13\nLED7\n")
    for sub in ("images/train", "labels/train"):
        (tmp_path / sub).mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "images/train/a.png"), np.zeros((48, 64), np.uint8))
    (tmp_path / "labels/train/a.txt").write_text("1 0.5 0.5 0.2 0.2\n0 nan 0.5 0.1 0.1\n")
    out = tmp_path / "det.onnx"
    assert main(["train-detector", str(tmp_path), "--out", str(out), "--imgsz", "64x64", "--epochs", "1"]) == 2
    err = capsys.readouterr().err
    assert "a.txt:2: box nan 0.5 0.1 0.1 is not four finite numbers" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
