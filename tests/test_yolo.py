"""YOLO ONNX detection: tiny ONNX graphs with known outputs check layouts, coordinates and NMS exactly."""

from __future__ import annotations

import numpy as np
import pytest
from onnx_graphs import constant_model, truth_box_detector, truth_box_rows, v8_output

from rig.errors import ConfigError
from rig.vision.yolo import Letterbox, YoloDetector, decode, letterbox, nms, parse_names


def test_v8_layout_nms_per_class_and_letterbox_mapping(tmp_path):
    # image 32x64 into a 64x64 input: scale 1, 16 px of grey above and below
    rows = [
        [20, 30, 10, 8, 0.10, 0.90],   # A: LED7, kept
        [21, 30, 10, 8, 0.00, 0.80],   # B: IoU with A = 0.82 > 0.45, same class: suppressed
        [20, 31, 10, 8, 0.70, 0.05],   # C: overlaps A but another class: kept
        [50, 40, 6, 6, 0.30, 0.20],    # D: best score 0.30 < 0.35: dropped
        [26, 30, 10, 8, 0.00, 0.50],   # E: IoU with A = 0.25 <= 0.45: kept
    ]
    path = constant_model(tmp_path / "v8.onnx", v8_output(rows),
                          metadata={"names": "{0: 'LED13', 1: 'LED7'}", "imgsz": "[64, 64]"})
    det = YoloDetector(path)
    assert det.names == ["LED13", "LED7"]
    found = det.detect(np.zeros((32, 64), np.uint16))
    assert [(d.led_id, round(d.score, 6)) for d in found] == [("LED7", 0.9), ("LED13", 0.7), ("LED7", 0.5)]
    np.testing.assert_allclose(found[0].bbox, (15, 10, 25, 18), atol=1e-5)   # y shifted by the 16 px pad
    np.testing.assert_allclose(found[1].bbox, (15, 11, 25, 19), atol=1e-5)
    np.testing.assert_allclose(found[2].bbox, (21, 10, 31, 18), atol=1e-5)


def test_v5_layout_scores_are_objectness_times_class(tmp_path):
    rows = np.array([
        [32, 32, 8, 8, 0.5, 0.6, 0.1],    # 0.30: below the confidence threshold
        [10, 20, 4, 6, 0.9, 0.1, 0.5],    # 0.45 for class 1: kept
        [40, 20, 4, 4, 1.0, 0.36, 0.0],   # 0.36 for class 0: kept
    ], np.float32)[None]
    path = constant_model(tmp_path / "v5.onnx", rows)
    det = YoloDetector(path, names=["LED3", "LED4"])
    # image 128x256 into 64x64: scale 0.25, 16 px pad on top
    found = det.detect(np.zeros((128, 256, 3), np.uint8))
    assert [(d.led_id, round(d.score, 6)) for d in found] == [("LED4", 0.45), ("LED3", 0.36)]
    np.testing.assert_allclose(found[0].bbox, (32, 4, 48, 28), atol=1e-4)   # (y - 16) / 0.25
    np.testing.assert_allclose(found[1].bbox, (152, 8, 168, 24), atol=1e-4)


def test_boxes_are_clipped_to_the_image(tmp_path):
    path = constant_model(tmp_path / "edge.onnx", v8_output([[2, 20, 10, 10, 0.9]]), input_hw=(32, 32))
    found = YoloDetector(path, names=["LED13"]).detect(np.zeros((32, 32), np.uint8))
    assert found[0].bbox == (0.0, 15.0, 7.0, 25.0)


def test_layouts_are_told_apart_by_class_count():
    # 6 rows x 6 columns is ambiguous by shape alone; the class count settles it
    table = np.zeros((6, 6), np.float32)
    anchor = [5, 5, 2, 2, 0.9, 0.9]
    table[0, :] = anchor       # read as v5 (1 class): the first row is an anchor, score 0.9 x 0.9
    table[:, 0] = anchor       # read as v8 (2 classes): the first column is one, score 0.9
    boxes, scores, classes = decode(table[None], n_classes=1)
    assert len(scores) == 1 and scores[0] == pytest.approx(0.81)
    boxes, scores, classes = decode(table[None], n_classes=2)     # v8 with 2 classes: columns
    assert len(scores) == 1 and scores[0] == pytest.approx(0.9) and classes[0] == 0


def test_nms_keeps_best_of_each_cluster():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60], [0, 0, 10, 10]], float)
    scores = np.array([0.6, 0.9, 0.5, 0.7])
    classes = np.array([0, 0, 0, 1])
    assert nms(boxes, scores, classes).tolist() == [1, 3, 2]
    assert nms(boxes, scores, classes, iou=0.7).tolist() == [1, 3, 0, 2]   # IoU(0,1) = 0.68


def test_letterbox_pads_grey_and_maps_back():
    img = np.full((50, 100, 3), 7, np.uint8)
    boxed, box = letterbox(img, (64, 64))
    assert box == Letterbox(0.64, 0, 16)
    assert boxed[:16].max() == 114 and boxed[16:48].max() == 7 and boxed[48:].min() == 114
    np.testing.assert_allclose(box.to_image(np.array([[0, 16, 64, 48]])), [[0, 0, 100, 50]])


def test_names_parse_from_json_or_ultralytics_dict():
    assert parse_names('["LED13", "LED7"]') == ["LED13", "LED7"]
    assert parse_names("{1: 'LED7', 0: 'LED13'}") == ["LED13", "LED7"]
    with pytest.raises(ValueError):
        parse_names("__import__('os')")


def test_missing_or_broken_model_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such model"):
        YoloDetector(tmp_path / "absent.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    with pytest.raises(ConfigError, match="not a loadable"):
        YoloDetector(tmp_path / "junk.onnx")


def test_yolo_locator_turns_boxes_into_the_pose(tmp_path):
    """A detector that outputs the simulator's true boxes (v8 layout) must give the true pose."""
    from rig.vision.yolo_locate import YoloLocator
    from rig.model.camera import CameraModel
    from rig.model.pose import Pose
    from rig.model.room import Room
    from rig.sim.render import SceneOptions, Simulator

    room, camera = Room.load(), CameraModel.load()
    camera = camera.scaled_to(camera.width // 4, camera.height // 4)
    pose = Pose.upward([1.873, 1.260, 0.256], 30.0)
    frame = Simulator(room, camera, scene=SceneOptions(modulated=False)).render(pose, seed=1)
    path = truth_box_detector(tmp_path / "truth.onnx", frame, room)
    result = YoloLocator(YoloDetector(path), room, camera).locate_image(frame.demosaic())
    assert result.ok, result.reason
    assert len(result.leds) >= 4
    assert np.linalg.norm(np.array(result.position_m) - pose.position) < 0.03


@pytest.fixture(scope="module")
def grid_frame():
    """A half-resolution frame from the thesis grid (4 whole luminaires: LED7, LED8, LED12, LED3)."""
    from rig.model.camera import CameraModel
    from rig.model.pose import Pose
    from rig.model.room import Room
    from rig.sim.render import Simulator

    room, camera = Room.load(), CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    pose = Pose.upward([1.873, 1.260, 0.256], 30.0)
    return room, camera, pose, Simulator(room, camera).render(pose, seed=1)


def _detector_of(path, frame, room, ids):
    """A detector that boxes only the luminaires `ids`, at their true boxes."""
    rows = [row for led, row in zip(frame.leds, truth_box_rows(frame, room)) if led.id in ids]
    names = str(dict(enumerate(led.id for led in room.leds)))
    return YoloDetector(constant_model(path, v8_output(rows), input_hw=(640, 640), metadata={"names": names}))


@pytest.mark.parametrize("ids", [("LED7", "LED8", "LED12"), ("LED7", "LED12")])
def test_outlines_in_the_boxes_fix_what_box_centres_cannot(tmp_path, grid_frame, ids):
    """Three boxes give P3P poses box centres cannot tell apart, two give none; the outlines
    measured inside the same boxes give the true pose, with its covariance, and each luminaire
    keeps the detector's box."""
    from rig.vision.yolo_locate import YoloLocator

    room, camera, pose, frame = grid_frame
    detector = _detector_of(tmp_path / "three.onnx", frame, room, ids)
    mosaic = (frame.bayer, frame.sensor.pattern, frame.sensor.black_level)
    thesis = YoloLocator(detector, room, camera, centres="box").locate_bayer(*mosaic)
    assert not thesis.ok and thesis.covariance is None
    result = YoloLocator(detector, room, camera).locate_bayer(*mosaic)
    assert result.ok, result.reason
    assert sorted(f.id for f in result.leds) == sorted(ids)
    assert np.linalg.norm(np.array(result.position_m) - pose.position) < 0.03
    assert result.covariance is not None and result.covariance.shape == (6, 6)
    truth = {led.id: led.bbox for led in frame.leds}
    for fix in result.leds:
        assert max(abs(a - (b + 0.5)) for a, b in zip(fix.bbox, truth[fix.id])) <= 2


def test_a_box_with_no_disc_in_it_is_reported_not_used(tmp_path, grid_frame):
    """A box on the dark ceiling is no luminaire: the pose comes from the others, the box stays in
    the result (what the detector found) with the reason it was not used."""
    from rig.vision.yolo_locate import YoloLocator

    room, camera, pose, frame = grid_frame
    rows = [row for led, row in zip(frame.leds, truth_box_rows(frame, room)) if led.id in ("LED7", "LED8", "LED12")]
    ghost = [60.0, 300.0, 20.0, 20.0] + [0.0] * len(room.leds)
    ghost[4 + [led.id for led in room.leds].index("LED3")] = 0.8
    names = str(dict(enumerate(led.id for led in room.leds)))
    detector = YoloDetector(constant_model(tmp_path / "ghost.onnx", v8_output(rows + [ghost]), input_hw=(640, 640),
                                           metadata={"names": names}))
    result = YoloLocator(detector, room, camera).locate_bayer(frame.bayer, frame.sensor.pattern,
                                                              frame.sensor.black_level)
    assert result.ok, result.reason
    assert "LED3" in [f.id for f in result.dropped] and "LED3" not in [f.id for f in result.leds]
    assert any(r.startswith("LED3") for r in result.rejected)
