"""`vlp-rig demo`: the simulated rig end to end, at a quarter of the resolution to keep it quick."""

from __future__ import annotations

import json

import pytest

from rig.cli import main as cli_main


@pytest.mark.slow
def test_demo_captures_locates_and_summarises(tmp_path, capsys):
    out = tmp_path / "demo-out"
    assert cli_main(["demo", "--out", str(out), "--binning", "4", "--no-dng"]) == 0
    printed = capsys.readouterr().out
    assert "screen: typed point 6 and step 40 deg, pressed Start" in printed
    assert "screen: 'done', image 9 of 9, progress 100%, pose 'x 1.6" in printed   # the last pose, on screen
    summary = json.loads((out / "summary.json").read_text())
    folder = out / summary["folder"].rsplit("/", 1)[1]
    assert sorted(p.name for p in folder.glob("VLP_*.tiff")) == sorted(f"VLP_6_{i}.tiff" for i in range(1, 10))
    assert summary["frames"] == 9 and summary["fixes"] >= 8
    # The simulator's truth is known exactly; positioning must land within a few centimetres.
    assert summary["error_3d_m"]["mean"] < 0.03 and summary["rpy_error_deg"]["max"] < 2.0
    assert "3D position error: mean" in printed and "per image (mean): move" in printed
    assert "time per image:" in printed and summary["seconds_per_image"] > 0
    sidecar = json.loads((folder / "VLP_6_5.json").read_text())
    assert sidecar["pose"]["ok"] and "sim_truth" in sidecar


@pytest.mark.slow
def test_demo_at_another_point_renders_there_and_replaces_its_previous_output(tmp_path, capsys):
    """`demo --point 13` twice: the frames show point 13, and the second run replaces the first."""
    from rig.model.points import THESIS_POINTS

    out = tmp_path / "demo-out"
    args = ["demo", "--out", str(out), "--point", "13", "--step", "160", "--binning", "4", "--no-dng"]
    assert cli_main(args) == 0
    assert cli_main(args) == 0
    assert "removed the previous demo's 1 session folder(s)" in capsys.readouterr().out
    (folder,) = out.glob("point_13_*")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fixes"] == 3 and summary["error_3d_m"]["max"] < 0.05
    x, y, z = THESIS_POINTS["13"]
    truth = json.loads((folder / "VLP_13_1.json").read_text())["sim_truth"]["pose"]["position_m"]
    assert truth[:2] == [x, y]


@pytest.mark.slow
def test_the_demo_says_its_disk_first_and_never_waits_in_silence_for_an_image(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("rig.daemon.demo.PLAIN_EVERY_S", 0.2)      # a binned frame is quicker than 5 s
    out = tmp_path / "demo-out"
    assert cli_main(["demo", "--out", str(out), "--step", "160", "--binning", "8", "--no-dng"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith(f"demo: 3 images of 410x308 at point 6: up to 2.3 MB in {out} (")
    assert any(line.endswith("image 1/3 under way (turn, capture, save, locate)") for line in printed)
