"""The shipped LED-ID model: it loads with onnxruntime, describes itself and meets its model card."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest

from rig.errors import ConfigError
from rig.vision.classifier import LedClassifier, OnnxIdClassifier
from rig.learn.report import classification_report, confusion_matrix, normalise_rows
from rig.learn.synth import simulate_crops
from rig.model.camera import CameraModel
from rig.model.pose import Pose
from rig.model.room import Room

MODEL = Path(__file__).resolve().parents[1] / "models" / "led_id_small.onnx"


@pytest.fixture(scope="module")
def model():
    return LedClassifier(MODEL)


def test_model_file_describes_itself_and_fits_the_pi(model):
    assert MODEL.stat().st_size <= 1_000_000
    room = Room.load()
    assert model.classes == [led.id for led in room.leds]
    assert model.frequencies_hz == [led.frequency_hz for led in room.leds]
    assert model.input_size == 150
    assert model.version and model.metadata["arch"] == "small"
    card = (MODEL.parent / "README.md").read_text()
    assert MODEL.name in card and model.recipe in card
    # the fixed-time recipe: its window's span is in the file and on the card
    assert model.recipe == "gray-rows-minmax-v1" and model.span_us == pytest.approx(3400.0)
    assert "3,400 µs" in card


@pytest.mark.slow
def test_model_names_simulated_leds_whole_and_cut(model):
    test = simulate_crops(Room.load(), CameraModel.load(), 20, seed=12345, exposures_us=(None, 9.0), cut_share=0.5)
    pred = model.predict(test.for_recipe(model.recipe, model.span_us)).argmax(1)
    ok = pred == test.labels
    assert test.cut.sum() >= 60
    assert ok.mean() >= 0.995, f"{(~ok).sum()} of {len(ok)} wrong"
    assert ok[test.cut].mean() >= 0.99


def test_classifier_votes_in_the_locator(model):
    from rig.sim.render import Simulator
    from rig.vision.locator import Locator

    room, camera = Room.load(), CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    pose = Pose.upward([2.123, 1.260, 0.256], 100.0)
    frame = Simulator(room, camera).render(pose, seed=4)
    for replaces in (False, True):
        locator = Locator(room, camera, classifier=OnnxIdClassifier(model, room, replaces_physics=replaces))
        result = locator.locate_image(frame.demosaic())
        assert result.ok, result.reason
        truth = {led.id for led in frame.leds if led.visible_fraction > 0.5}
        assert {led.id for led in result.leds} >= truth - {led.id for led in frame.leds if led.visible_fraction < 0.9}
        assert np.linalg.norm(np.array(result.position_m) - pose.position) < 0.02


def test_a_model_without_its_metadata_is_refused(tmp_path):
    bare = onnx.load(str(MODEL))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    with pytest.raises(ConfigError, match="metadata lacks"):
        LedClassifier(tmp_path / "bare.onnx")
    wrong = onnx.load(str(MODEL))
    for prop in wrong.metadata_props:
        if prop.key == "names":
            prop.value = json.dumps(["LED13", "LED7"])
    onnx.save(wrong, str(tmp_path / "wrong.onnx"))
    with pytest.raises(ConfigError, match="outputs but 2 names"):
        LedClassifier(tmp_path / "wrong.onnx")


def test_classification_report_and_normalised_confusion():
    y_true = [0, 0, 0, 1, 1, 2]
    y_pred = [0, 0, 1, 1, 1, 2]
    text, summary = classification_report(y_true, y_pred, ["LED13", "LED7", "LED11"])
    assert summary["accuracy"] == pytest.approx(5 / 6)
    assert summary["per_class"]["LED13"]["recall"] == pytest.approx(2 / 3)
    assert summary["per_class"]["LED7"]["precision"] == pytest.approx(2 / 3)
    assert "LED11" in text and "macro avg" in text
    norm = normalise_rows(confusion_matrix(y_true, y_pred, 3))
    np.testing.assert_allclose(norm, [[2 / 3, 1 / 3, 0], [0, 1, 0], [0, 0, 1]])


@pytest.mark.slow
def test_label_with_the_model_names_the_leds_as_the_truth(tmp_path):
    from rig.cli import main
    from rig.sim.dataset import DatasetWriter
    from rig.sim.shots import ShotSpec
    from rig.sim.render import Simulator

    camera = CameraModel.load()
    camera = camera.scaled_to(camera.width // 2, camera.height // 2)
    sim = Simulator(Room.load(), camera)
    writer = DatasetWriter(tmp_path / "captures", sim, write_dng=False, image_format="png")
    truth = {}
    for n, (pos, servo) in enumerate([([1.873, 1.010, 0.256], 20.0), ([2.373, 1.509, 0.256], 200.0)]):
        frame = sim.render(Pose.upward(pos, servo), seed=n)
        writer.write(ShotSpec("7", n + 1, Pose.upward(pos, servo), servo), frame)
        truth[f"VLP_7_{n + 1}"] = frame.leds
    out = tmp_path / "dataset"
    assert main(["label", str(tmp_path / "captures"), "--out", str(out), "--model", str(MODEL), "--no-flips"]) == 0
    names = (out / "classes.txt").read_text().split()
    checked = 0
    for stem, leds in truth.items():
        lines = next(out.glob(f"labels/*/{stem}.txt")).read_text().splitlines()
        found = {}
        for line in lines:
            cls, cx, cy, w, h = line.split()
            found[names[int(cls)]] = (float(cx) * camera.width, float(cy) * camera.height)
        for led in leds:
            if led.visible_fraction >= 0.4:
                x0, y0, x1, y1 = led.bbox
                assert led.id in found, (stem, led.id)
                assert abs(found[led.id][0] - (x0 + x1 + 1) / 2) < 4 and abs(found[led.id][1] - (y0 + y1 + 1) / 2) < 4
                checked += 1
    assert checked >= 6


def tiny_model(path, recipe: str, span_us):
    """A valid 8-class ONNX classifier of 150x150 crops (its answers do not matter here)."""
    from onnx import TensorProto, helper

    names = [led.id for led in Room.load().leds]
    weights = helper.make_tensor("w", TensorProto.FLOAT, [1, 8], list(np.linspace(0, 1, 8)))
    graph = helper.make_graph(
        [helper.make_node("GlobalAveragePool", ["crops"], ["pooled"]),
         helper.make_node("Flatten", ["pooled"], ["flat"]),
         helper.make_node("MatMul", ["flat", "w"], ["logits"]),
         helper.make_node("Softmax", ["logits"], ["probabilities"], axis=1)],
        "tiny", [helper.make_tensor_value_info("crops", TensorProto.FLOAT, ["n", 1, 150, 150])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["n", 8])], [weights])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    meta = {"names": json.dumps(names), "imgsz": "150", "preprocess": recipe, "version": "test"}
    if span_us is not None:
        meta["crop_span_us"] = str(span_us)
    for key, value in meta.items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(path))
    return path


def stripe_period(crop: np.ndarray) -> float:
    column = crop[:, 70:80].mean(axis=1) > 0.5
    rises = np.flatnonzero(column[1:] & ~column[:-1])
    return float(np.diff(rises).mean())


def test_fixed_time_model_crops_by_its_span_and_the_image_row_time(tmp_path):
    from rig.vision.crops import ROWS_RECIPE

    for span in (None, "-5", "soon"):
        with pytest.raises(ConfigError, match="crop_span_us"):
            LedClassifier(tiny_model(tmp_path / "nospan.onnx", ROWS_RECIPE, span))
    camera = CameraModel.load()                      # 18.904 µs per row at 3280 x 2464
    clf = LedClassifier(tiny_model(tmp_path / "rows.onnx", ROWS_RECIPE, 200 * camera.row_time_us), camera=camera)
    assert clf.span_us == pytest.approx(200 * camera.row_time_us)
    yy, xx = np.mgrid[:camera.height, :1000]
    stripes = ((yy // 6) % 2 == 0) * 800.0           # 12-row stripes of one LED
    full = (((xx - 500) ** 2 + (yy - 1200) ** 2 <= 80 ** 2) * stripes).astype(np.float32)
    binned = cv2.resize(full, (500, camera.height // 2), interpolation=cv2.INTER_AREA)   # 2x2 binning
    # 200 rows of the full frame, 100 of the binned one: the same stripes in the crop
    period_full = stripe_period(clf.crop(full, (420, 1120, 580, 1280)))
    period_binned = stripe_period(clf.crop(binned, (210, 560, 290, 640)))
    assert period_full == pytest.approx(12 * 150 / 200, abs=0.3)
    assert period_binned == pytest.approx(period_full, abs=0.3)
    # a camera whose rows take twice as long spans half the rows: the stripes look twice as long
    slow = LedClassifier(tmp_path / "rows.onnx", camera=camera.with_timing(row_time_us=2 * camera.row_time_us))
    assert stripe_period(slow.crop(full, (420, 1120, 580, 1280))) == pytest.approx(2 * period_full, abs=0.6)
    assert len(clf.classify(full, [(420, 1120, 580, 1280)])) == 1


@pytest.mark.slow
def test_judging_the_shipped_model_takes_50_crops_per_led_and_says_how_far_it_has_got(capsys):
    from rig.cli import main

    assert main(["train", "--simulate", "0", "--evaluate", "builtin:led_id_small", "--no-decoder"]) == 0
    captured = capsys.readouterr()
    leds = len(Room.load().leds)
    assert f"CNN: 100.00 % of {50 * leds} (0 wrong)" in captured.out
    assert f"train: simulating crops: {50 * leds}/{50 * leds} crops, " in captured.err
    assert "left" in captured.err.splitlines()[0]
