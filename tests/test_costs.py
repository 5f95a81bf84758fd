"""Costs said before they are spent: `session`, `demo` and `track --sim` say the disk or memory
they will take first, and refuse, with the flag to change and nothing written, when it will not fit."""

from __future__ import annotations

import pytest

from rig.cli import main


@pytest.fixture
def small_disk(monkeypatch):
    """A disk with 5 MB free (the one the tests run on has gigabytes)."""
    monkeypatch.setattr("rig.costs.free_disk", lambda folder: 5_000_000)


def test_a_session_says_its_disk_first_and_a_full_turn_that_does_not_fit_is_refused(tmp_path, capsys, small_disk):
    data = tmp_path / "captures"
    code = main(["session", "--sim", "--point", "6", "--step", "2", "--data", str(data)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip() == (f"vlp-rig session: error: --step: 161 images of 3280x2464 need up to 10.4 GB and "
                           f"200.0 MB kept free, 5.0 MB free in {data}; a larger --step, --no-dng, or --data on "
                           "another disk")
    assert not list(data.glob("point_*"))


def test_a_session_that_fits_says_so_before_the_first_image(tmp_path, capsys):
    data = tmp_path / "captures"
    assert main(["session", "--sim", "--point", "6", "--step", "160", "--binning", "8", "--no-dng",
                 "--data", str(data)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith(f"session: 3 images of 410x308 at point 6, one every 160°: up to 2.3 MB in {data} (")
    assert err[0].endswith(" free)") and err[2].startswith("1/3 VLP_6_1.tiff")


def test_the_demo_says_its_disk_first_and_refuses_a_disk_that_cannot_hold_it(tmp_path, capsys, small_disk):
    out = tmp_path / "demo-out"
    assert main(["demo", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"vlp-rig demo: error: --out: 9 images of 3280x2464 need up to 581.9 MB, 5.0 MB free in {out}; "
        "--binning 2 or 4, --no-dng, or a folder on another disk")
    assert not out.exists()


def test_the_demo_refuses_a_folder_that_holds_a_simulated_dataset(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--points", "6", "--step", "320", "--binning", "8", "--no-dng"]) == 0
    capsys.readouterr()
    assert main(["demo", "--out", str(out), "--binning", "8"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"vlp-rig demo: error: --out {out}: holds files the demo did not write (VLP_6_1.tiff, VLP_6_2.tiff, "
        "camera.yaml and 2 more); give a new or empty folder")
    assert not list(out.glob("point_*"))


def test_track_sim_says_the_memory_its_renders_hold_and_refuses_more_than_there_is(capsys, monkeypatch):
    monkeypatch.setattr("rig.costs.available_memory", lambda: 100_000_000)
    assert main(["track", "--sim", "--duration", "60", "--fps", "30"]) == 2
    assert capsys.readouterr().err.strip() == (
        "vlp-rig track: error: --duration and --fps: 1800 frames of 1640x1232 need 7.3 GB of memory, "
        "100.0 MB available; a shorter --duration, a lower --fps or --binning 4")


def test_track_sim_says_its_memory_first_and_how_far_its_renders_have_got(capsys):
    assert main(["track", "--sim", "--duration", "0.4", "--fps", "5"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("track: rendering 2 simulated frames (1640x1232) first, then streaming them at 5 fps: "
                             "8.1 MB of memory (")
    assert err[1].startswith("track: rendering: 1/2 frames, ") and err[1].endswith(" left")
    assert err[2].startswith("track: rendering: 2/2 frames, ")
