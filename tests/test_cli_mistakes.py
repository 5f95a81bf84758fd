"""Every command's common mistakes end in one line naming the file or option, exit 2, no traceback.

Each case is what a user typed (or something close to it): a missing or wrong file, a misspelt
name, an option out of range. A traceback, or a success, is a failure here.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rig.cli import main
from rig.model.camera import CameraModel
from rig.model.room import Room


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """An image, a room TOML, an empty folder, a folder of images without truth, two folders whose
    images share names, and a camera file without a row time."""
    root = tmp_path_factory.mktemp("mistakes")
    image = np.zeros((1232, 1640), np.uint8)
    cv2.imwrite(str(root / "img.png"), image)
    Room.load().save(root / "room.toml")
    (root / "empty").mkdir()
    for name in ("a", "b"):
        (root / name).mkdir()
        cv2.imwrite(str(root / name / "VLP_6_1.png"), image)
    camera = CameraModel.load()
    camera.scaled_to(1640, 1232).save(root / "timed.yaml")
    lines = [line for line in (root / "timed.yaml").read_text().splitlines()
             if not line.startswith(("row_time_us", "exposure_us"))]
    (root / "untimed.yaml").write_text("\n".join(lines) + "\n")
    assert CameraModel.load(root / "untimed.yaml").row_time_us is None
    square = (root / "timed.yaml").read_text().replace("image_width: 1640", "image_width: 1232")
    (root / "square.yaml").write_text(square)
    return root


def _mistakes(r) -> dict[str, tuple[list[str], str]]:
    """name -> (argv, a word the one-line message must contain)."""
    return {
        "config check missing": (["config", "check", str(r / "missing.toml")], "missing.toml"),
        "simulate unknown point": (["simulate", "--out", str(r / "s"), "--points", "10"], "--points"),
        "simulate step 0": (["simulate", "--out", str(r / "s"), "--step", "0"], "--step"),
        "simulate missing room": (["simulate", "--out", str(r / "s"), "--room", str(r / "nope.toml")], "nope.toml"),
        "locate missing image": (["locate", str(r / "nothere.tiff")], "nothere.tiff"),
        "locate empty folder": (["locate", str(r / "empty")], "empty"),
        "locate a room file": (["locate", str(r / "room.toml")], "room.toml: not an image"),
        "locate misspelt flag": (["locate", "--jsn", str(r / "img.png")], "(did you mean --json?)"),
        "calibrate camera misspelt flag": (["calibrate", "camera", str(r / "img.png"), "--board", "9x6",
                                            "--square-mm", "30", "--out", str(r / "c.yaml"), "--fixk3"],
                                           "--fixk3 (did you mean --fix-k3?)"),
        "locate camera without row time": (["locate", str(r / "img.png"), "--camera", str(r / "untimed.yaml")],
                                           "row_time_us"),
        "locate camera of another shape": (["locate", str(r / "img.png"), "--camera", str(r / "square.yaml")],
                                           "camera file"),
        "locate missing model": (["locate", str(r / "img.png"), "--model", str(r / "m.onnx")], "m.onnx"),
        "bench misspelt scenario": (["bench", "--scenario", "thesis-grd"], "--scenario"),
        "calibrate camera bad board": (["calibrate", "camera", str(r / "img.png"), "--board", "9", "--square-mm", "30",
                                        "--out", str(r / "c.yaml")], "9"),
        "calibrate rowtime missing": (["calibrate", "rowtime", str(r / "led.dng"), "--led-frequency", "2500"], "led.dng"),
        "calibrate rowtime frequency 0": (["calibrate", "rowtime", str(r / "img.png"), "--led-frequency", "0"],
                                          "--led-frequency"),
        "survey check missing room": (["survey", "check", str(r / "nope.toml"), str(r / "a")], "nope.toml"),
        "crops missing folder": (["crops", str(r / "nope"), "--out", str(r / "o1")], "nope"),
        "crops unknown led": (["crops", str(r / "a"), "--led", "LED99", "--out", str(r / "o2")], "LED99"),
        "label shared names": (["label", str(r / "a"), str(r / "b"), "--out", str(r / "o3")], "VLP_6_1"),
        "label unknown builtin": (["label", str(r / "a"), "--out", str(r / "o4"), "--model", "builtin:nothere"],
                                  "builtin:nothere"),
        "train unwritable out": (["train", "--simulate", "5", "--out", str(r / "no" / "dir" / "m.onnx")], "m.onnx"),
        "train missing model": (["train", "--simulate", "0", "--evaluate", str(r / "m.onnx")], "m.onnx"),
        "eval missing file": (["eval", str(r / "results.jsonl")], "results.jsonl"),
        "eval an image": (["eval", str(r / "img.png"), "--truth", str(r / "truth.jsonl")], "img.png"),
        "eval a toml": (["eval", str(r / "room.toml")], "room.toml"),
        "eval folder without truth": (["eval", str(r / "a"), "--out", str(r / "e")], "truth"),
        "eval missing truth": (["eval", str(r / "a"), "--truth", str(r / "truth.jsonl")], "truth.jsonl"),
        "session step 0": (["session", "--sim", "--point", "6", "--step", "0", "--data", str(r / "d")], "step"),
        "session unknown sim point": (["session", "--sim", "--point", "42", "--step", "160", "--binning", "8",
                                       "--data", str(r / "d")], "42"),
        "run missing config": (["run", "--config", str(r / "rig.toml")], "rig.toml"),
        "camera capture into a missing folder": (["camera", "capture", str(r / "no" / "dir" / "shot")], "no such folder"),
        "servo move out of range": (["servo", "move", "400", "--backend", "sim"], "400"),
        "demo binning 0": (["demo", "--out", str(r / "demo"), "--binning", "0"], "binning"),
    }


@pytest.mark.parametrize("name", sorted(_mistakes(__import__("pathlib").Path("."))))
def test_a_common_mistake_gives_one_line_and_exit_2(name, files, capsys):
    argv, word = _mistakes(files)[name]
    try:
        code = main(argv)
    except SystemExit as exc:            # argparse's own usage errors
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code == 2, (code, err)
    message = [line for line in err.splitlines() if "error" in line]
    assert message and word in message[-1], err


def test_a_misspelt_flag_shows_the_subcommands_usage_not_the_top_levels(files, capsys):
    with pytest.raises(SystemExit) as exit:
        main(["servo", "move", "10", "--backend", "sim", "--timout", "2"])
    err = capsys.readouterr().err
    assert exit.value.code == 2
    assert err.startswith("usage: vlp-rig servo move ")
    assert err.splitlines()[-1] == ("vlp-rig servo move: error: unrecognized arguments: --timout "
                                    "(did you mean --timeout?) 2")


def test_a_session_folder_without_images_and_a_results_file_of_no_lines(files, tmp_path, capsys):
    (tmp_path / "results.jsonl").write_text("\n")
    assert main(["eval", str(tmp_path / "results.jsonl"), "--truth", str(tmp_path)]) == 2
    assert "no locate results" in capsys.readouterr().err
    (tmp_path / "truth.jsonl").write_text(json.dumps({"image": "x.tiff"}) + "\n")
    (tmp_path / "r.jsonl").write_text(json.dumps({"image": "x.tiff", "ok": False}) + "\n")
    assert main(["eval", str(tmp_path / "r.jsonl"), "--truth", str(tmp_path / "truth.jsonl")]) == 2
    assert "truth.jsonl:1: not a truth line" in capsys.readouterr().err


def test_frames_that_merely_cannot_be_located_leave_the_batch_at_0(files, capsys):
    assert main(["locate", str(files / "img.png"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ok"] is False


def test_train_without_torch_says_so_before_simulating_anything(tmp_path, capsys, monkeypatch):
    import importlib.util

    from rig.learn import id_benchmark

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a))

    def simulated_sets(*args, **kwargs):
        raise AssertionError("crops were simulated before torch was checked")

    monkeypatch.setattr(id_benchmark, "simulated_sets", simulated_sets)
    assert main(["train", "--simulate", "800", "--out", str(tmp_path / "m.onnx")]) == 2
    assert "training needs torch" in capsys.readouterr().err
