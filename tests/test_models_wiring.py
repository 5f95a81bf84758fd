"""Learned models wired into positioning: `locate --model/--id-mode/--yolo`, rig.toml
[positioning] model/id_mode/yolo, the session's and daemon's locator, and eval's latency figures.

Frames are simulated at half resolution with ground truth; the YOLO detector is a tiny ONNX graph
that outputs the simulator's true boxes, so the pose it yields is checked exactly.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import onnx
import pytest
from onnx_graphs import truth_box_detector

from rig import config
from rig.cli import main
from rig.errors import ConfigError
from rig.model.pose import Pose
from rig.sim import Simulator
from rig.sim.dataset import DatasetWriter
from rig.sim.shots import ShotSpec
from rig.vision.locator_choice import MODELS_DIR, make_locator, resolve_model

SHIPPED = MODELS_DIR / "led_id_small.onnx"
STAND = [1.623, 1.010, 0.256]


@pytest.fixture(scope="module")
def frames(room, half_camera):
    """Two simulated frames (servo 40° and 120°) with their truth."""
    sim = Simulator(room, half_camera)
    return [(angle, sim.render(Pose.upward(STAND, angle), seed=n)) for n, angle in ((2, 40.0), (10, 120.0))]


@pytest.fixture(scope="module")
def sim_folder(tmp_path_factory, room, half_camera, frames):
    out = tmp_path_factory.mktemp("captures")
    writer = DatasetWriter(out, Simulator(room, half_camera), write_dng=False)
    for n, (angle, frame) in zip((2, 10), frames):
        writer.write(ShotSpec("6", n, frame.pose, angle), frame)
    return out


def truth_of(folder) -> dict:
    lines = (folder / "truth.jsonl").read_text().splitlines()
    return {json.loads(line)["image"]: json.loads(line) for line in lines}


def locate_json(capsys, *args) -> list[dict]:
    assert main(["locate", "--json", *args]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def assert_true_fix(doc: dict, truth: dict) -> None:
    assert doc["ok"], doc.get("reason")
    assert np.linalg.norm(np.subtract(doc["position_m"], truth["position_m"])) < 0.01
    seen = {led["id"] for led in truth["leds"] if led["visible_fraction"] > 0.5}
    assert {led["id"] for led in doc["leds"]} == seen


def renamed_model(tmp_path, swap: tuple[str, str]):
    """The shipped CNN with two of its class names swapped: a model that is wrong about two LEDs."""
    model = onnx.load(str(SHIPPED))
    for prop in model.metadata_props:
        if prop.key == "names":
            names = json.loads(prop.value)
            i, j = names.index(swap[0]), names.index(swap[1])
            names[i], names[j] = names[j], names[i]
            prop.value = json.dumps(names)
    path = tmp_path / "swapped.onnx"
    onnx.save(model, str(path))
    return path


# --- locate --model / --id-mode ------------------------------------------------------------------

@pytest.mark.slow
def test_locate_with_the_shipped_cnn_voting_gives_the_true_ids_and_pose(sim_folder, capsys):
    truth = truth_of(sim_folder)
    docs = locate_json(capsys, "--model", "builtin:led_id_small", "--timings", str(sim_folder))
    assert [d["image"] for d in docs] == ["VLP_6_2.tiff", "VLP_6_10.tiff"]
    for doc in docs:
        assert_true_fix(doc, truth[doc["image"]])
        assert {"detect", "decode", "centre", "pose"} <= set(doc["timings_ms"])


def test_the_cnn_replacing_the_decoder_still_yields_the_pose(sim_folder, capsys):
    truth = truth_of(sim_folder)
    docs = locate_json(capsys, "--model", str(SHIPPED), "--id-mode", "replace", str(sim_folder))
    assert [d["image"] for d in docs] == ["VLP_6_2.tiff", "VLP_6_10.tiff"]
    for doc in docs:
        assert_true_fix(doc, truth[doc["image"]])


def test_replace_mode_names_the_leds_by_the_model_alone(tmp_path, room, camera, frames):
    """A model wrong about LED13 and LED4 (not in view at 40°): replacing the decoder, its mistake
    shows in the IDs; voting, the two disagree on that luminaire and it is left out."""
    angle, frame = frames[0]
    visible = {led.id for led in frame.leds if led.visible_fraction > 0.5}
    assert "LED13" in visible and "LED4" not in visible
    swapped = renamed_model(tmp_path, ("LED13", "LED4"))
    replaced = make_locator(room, camera, model=swapped, id_mode="replace").locate_bayer(frame.bayer, "BGGR", 64)
    ids = {led.id for led in replaced.leds + replaced.dropped}
    assert "LED4" in ids and "LED13" not in ids
    voted = make_locator(room, camera, model=swapped, id_mode="vote").locate_bayer(frame.bayer, "BGGR", 64)
    assert not {"LED4", "LED13"} & {led.id for led in voted.leds + voted.dropped}
    assert any("decoder says LED13, the classifier disagrees" in why for why in voted.rejected)


def test_unusable_models_are_errors_that_name_the_file(tmp_path, sim_folder, room, frames, capsys):
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    detector = truth_box_detector(tmp_path / "detector.onnx", frames[0][1], room)
    cases = [(["--model", str(tmp_path / "absent.onnx")], "absent.onnx: no such model file"),
             (["--model", str(tmp_path / "junk.onnx")], "junk.onnx: not a loadable ONNX model"),
             (["--model", str(detector)], "detector.onnx: a YOLO detector"),
             (["--yolo", str(SHIPPED)], "led_id_small.onnx: an LED-ID classifier"),
             (["--model", "builtin:nope"], "builtin:nope: no shipped model nope.onnx")]
    for flags, message in cases:
        assert main(["locate", "--json", *flags, str(sim_folder)]) == 2, flags
        out, err = capsys.readouterr()
        assert out == "" and message in err, (flags, err)


def test_a_frame_the_model_cannot_use_is_a_line_with_ok_false(tmp_path, sim_folder, capsys):
    (tmp_path / "VLP_6_3.tiff").write_bytes(b"II*\x00 not really a tiff")
    shutil.copy(sim_folder / "VLP_6_2.tiff", tmp_path)
    docs = locate_json(capsys, "--model", "builtin:led_id_small", "--room", str(sim_folder / "room.toml"),
                       "--camera", str(sim_folder / "camera.yaml"), str(tmp_path))
    assert [(d["image"], d["ok"]) for d in docs] == [("VLP_6_2.tiff", True), ("VLP_6_3.tiff", False)]
    assert "VLP_6_3.tiff" in docs[1]["reason"]


# --- locate --yolo -------------------------------------------------------------------------------

def test_locate_with_a_yolo_detector_gives_the_pose(tmp_path, sim_folder, room, frames, capsys):
    angle, frame = frames[1]
    detector = truth_box_detector(tmp_path / "truth.onnx", frame, room)
    docs = locate_json(capsys, "--yolo", str(detector), "--timings", str(sim_folder / "VLP_6_10.tiff"))
    assert docs[0]["ok"], docs[0]["reason"]
    assert np.linalg.norm(np.subtract(docs[0]["position_m"], frame.pose.position)) < 0.03
    assert {"load", "detect", "measure", "centre", "pose"} == set(docs[0]["timings_ms"])
    assert "position_sigma_m" in docs[0]                  # the ROI path's covariance
    thesis = locate_json(capsys, "--yolo", str(detector), "--yolo-centres", "box", "--timings",
                         str(sim_folder / "VLP_6_10.tiff"))
    assert thesis[0]["ok"], thesis[0]["reason"]
    assert np.linalg.norm(np.subtract(thesis[0]["position_m"], frame.pose.position)) < 0.03
    assert {"load", "detect", "pose"} == set(thesis[0]["timings_ms"])
    assert main(["locate", "--yolo", str(detector), "--kalman", str(sim_folder)]) == 2
    assert "--kalman" in capsys.readouterr().err


# --- rig.toml [positioning] ----------------------------------------------------------------------

def write_config(tmp_path, positioning: str):
    path = tmp_path / "rig.toml"
    path.write_text(f"[sim]\nbinning = 2\n\n[positioning]\nenabled = true\n{positioning}\n")
    return path


def test_positioning_keys_are_validated_by_name(tmp_path):
    with pytest.raises(ConfigError, match=r"\[positioning\] id_mode: 'majority' is not one of vote, replace"):
        config.load(write_config(tmp_path, 'id_mode = "majority"'))
    with pytest.raises(ConfigError, match=r"\[positioning\] model: expected str"):
        config.load(write_config(tmp_path, "model = 3"))
    cfg = config.defaults()
    assert (cfg.positioning.model, cfg.positioning.id_mode, cfg.positioning.yolo) == ("", "vote", "")


def test_config_model_is_relative_to_the_config_file(tmp_path, room, camera):
    from rig.wiring import locator_from_config

    (tmp_path / "models").mkdir()
    shutil.copy(SHIPPED, tmp_path / "models" / "mine.onnx")
    locator = locator_from_config(config.load(write_config(tmp_path, 'model = "models/mine.onnx"\nid_mode = "replace"')))
    assert locator.classifier.model.path == tmp_path / "models" / "mine.onnx"
    assert locator.classifier.replaces_physics is True
    assert locator_from_config(config.load(write_config(tmp_path, 'model = "builtin:led_id_small"'))
                               ).classifier.replaces_physics is False
    with pytest.raises(ConfigError, match=r"rig.toml: \[positioning\]: .*gone.onnx: no such model file"):
        locator_from_config(config.load(write_config(tmp_path, 'model = "gone.onnx"')))
    with pytest.raises(ConfigError, match="choose one"):
        locator_from_config(config.load(write_config(tmp_path, 'model = "models/mine.onnx"\nyolo = "y.onnx"')))
    assert resolve_model("builtin:led_id_small") == SHIPPED


def test_locate_follows_the_config_and_its_flags_win(tmp_path, sim_folder, room, frames, capsys):
    truth_box_detector(tmp_path / "det.onnx", frames[1][1], room)   # the file the config names
    cfg = write_config(tmp_path, 'yolo = "det.onnx"')
    image = str(sim_folder / "VLP_6_10.tiff")
    room_camera = ["--room", str(sim_folder / "room.toml"), "--camera", str(sim_folder / "camera.yaml")]
    by_config = locate_json(capsys, "--config", str(cfg), "--timings", *room_camera, image)[0]
    assert by_config["ok"] and "detect" in by_config["timings_ms"]                       # the YOLO path
    assert "decode" not in by_config["timings_ms"] and "measure" in by_config["timings_ms"]  # its outlines
    thesis_cfg = write_config(tmp_path, 'yolo = "det.onnx"\nyolo_centres = "box"')
    by_box = locate_json(capsys, "--config", str(thesis_cfg), "--timings", *room_camera, image)[0]
    assert by_box["ok"] and set(by_box["timings_ms"]) == {"load", "detect", "pose"}        # box centres
    by_flag = locate_json(capsys, "--config", str(cfg), "--timings", "--model", "builtin:led_id_small",
                          *room_camera, image)[0]
    assert by_flag["ok"] and "decode" in by_flag["timings_ms"]                            # ROI + CNN


# --- the session and the daemon -----------------------------------------------------------------

@pytest.mark.slow
def test_daemon_devices_locate_every_frame_with_the_configured_cnn(tmp_path):
    from rig.capture.session import SessionRunner, SessionState
    from rig.wiring import open_rig_devices

    cfg = config.load(write_config(tmp_path, 'model = "builtin:led_id_small"\nid_mode = "replace"'))
    servo, camera, locator = open_rig_devices(cfg)
    try:
        assert locator.classifier.replaces_physics
        runner = SessionRunner(tmp_path / "data", camera, servo, settle_s=0.0, min_free_mb=1.0, locator=locator)
        folder = runner.start("17", 160)
        assert runner.wait(60) and runner.state == SessionState.DONE
    finally:
        servo.close()
    for i in (1, 2, 3):
        side = json.loads((folder / f"VLP_17_{i}.json").read_text())
        assert side["pose"]["ok"], side["pose"]
        error = np.linalg.norm(np.subtract(side["pose"]["position_m"], side["sim_truth"]["pose"]["position_m"]))
        assert error < 0.03, f"image {i}: {error * 100:.1f} cm off"


def test_the_yolo_locator_takes_the_sessions_raw_mosaic(tmp_path, room, camera, frames):
    angle, frame = frames[1]
    detector = truth_box_detector(tmp_path / "truth.onnx", frame, room)
    result = make_locator(room, camera, yolo=detector).locate_bayer(frame.bayer, "BGGR", 64)
    assert result.ok, result.reason
    assert np.linalg.norm(np.subtract(result.position_m, frame.pose.position)) < 0.03
    assert list(result.timings) == ["demosaic", "detect", "measure", "centre", "pose"]
    assert result.covariance is not None
    thesis = make_locator(room, camera, yolo=detector, yolo_centres="box").locate_bayer(frame.bayer, "BGGR", 64)
    assert thesis.ok and list(thesis.timings) == ["demosaic", "detect", "pose"]


# --- eval's latency figures from locate --timings ---------------------------------------------------

@pytest.mark.slow
def test_eval_draws_the_latency_figures_from_locate_timings(tmp_path, sim_folder, capsys):
    docs = locate_json(capsys, "--model", "builtin:led_id_small", "--timings", str(sim_folder))
    results = tmp_path / "results.jsonl"
    results.write_text("".join(json.dumps(d) + "\n" for d in docs))
    out = tmp_path / "eval"
    assert main(["eval", str(results), "--truth", str(sim_folder / "truth.jsonl"), "--out", str(out)]) == 0
    assert "detection + ID: mean" in capsys.readouterr().out
    for name in ("fig5_7_latency_detection", "fig5_8_latency_pose"):
        data = (out / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name
    summary = json.loads((out / "summary.json").read_text())
    detection = [sum(v for k, v in d["timings_ms"].items() if k in ("detect", "decode", "centre")) for d in docs]
    assert summary["detection_ms"]["mean"] == pytest.approx(np.mean(detection), abs=0.02)   # load left out
    assert summary["pose_ms"]["mean"] == pytest.approx(np.mean([d["timings_ms"]["pose"] for d in docs]), abs=0.01)
