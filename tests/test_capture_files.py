"""Raw frames to files: the Bayer order and white balance a frame carries decide the TIFF's colours;
`vlp-rig camera capture` writes DNG + TIFF + sidecar from a fresh clone with the sim backend."""

from __future__ import annotations

import json

import numpy as np
import pytest
import tifffile

from rig.capture.files import encode_frame, write_frame
from rig.cli import main
from rig.devices.base import RawFrame
from rig.imaging.raw import read_dng_bayer


def _mosaic_lit_at(site: tuple[int, int], level: int = 600, size: int = 64) -> np.ndarray:
    """A flat black mosaic with one of the four 2x2 sites bright."""
    bayer = np.full((size, size), 64, dtype=np.uint16)
    bayer[site[0]::2, site[1]::2] = level
    return bayer


def _mean_rgb(tiff: bytes) -> np.ndarray:
    import io
    rgb = tifffile.imread(io.BytesIO(tiff))
    assert rgb.dtype == np.uint16 and rgb.shape[2] == 3
    return rgb[8:-8, 8:-8].reshape(-1, 3).mean(axis=0)


@pytest.mark.parametrize("pattern, colour", [("RGGB", 0), ("BGGR", 2)])
def test_the_frames_bayer_order_decides_the_colour(pattern, colour):
    # The same bright top-left site is red in an RGGB frame and blue in a BGGR one.
    frame = RawFrame(_mosaic_lit_at((0, 0)), pattern, 64, 1023, {"ColourGains": (1.0, 1.0)})
    encoded = encode_frame(frame)
    rgb = _mean_rgb(encoded.tiff)
    assert int(np.argmax(rgb)) == colour, rgb
    assert read_dng_bayer(encoded.dng)[1] == pattern


def test_white_balance_comes_from_the_metadata():
    grey = np.full((64, 64), 400, dtype=np.uint16)
    plain = _mean_rgb(encode_frame(RawFrame(grey, "BGGR", 64, 1023, {"ColourGains": (1.0, 1.0)})).tiff)
    warm = _mean_rgb(encode_frame(RawFrame(grey, "BGGR", 64, 1023, {"ColourGains": (2.0, 1.0)})).tiff)
    assert warm[0] / warm[1] == pytest.approx(2 * plain[0] / plain[1], rel=0.05)
    assert warm[2] / warm[1] == pytest.approx(plain[2] / plain[1], rel=0.05)


def test_write_frame_puts_whole_files_and_the_sidecar_last(tmp_path, monkeypatch):
    import rig.capture.files as files

    order = []
    real = files.atomic_write
    monkeypatch.setattr(files, "atomic_write", lambda path, data: (order.append(path.name), real(path, data)))
    frame = RawFrame(_mosaic_lit_at((1, 1)), "BGGR", 64, 1023, {"ExposureTime": 75})
    sizes = write_frame(tmp_path, "VLP_6_1", encode_frame(frame), {"iteration": 1})
    assert order == ["VLP_6_1.dng", "VLP_6_1.tiff", "VLP_6_1.json"]
    assert {p.name: p.stat().st_size for p in tmp_path.iterdir()} == sizes
    assert json.loads((tmp_path / "VLP_6_1.json").read_text()) == {"iteration": 1}


@pytest.fixture
def quick_config(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text("[sim]\nbinning = 4\n")
    return str(path)


def test_camera_capture_writes_dng_tiff_and_sidecar(tmp_path, quick_config, capsys):
    assert main(["camera", "capture", str(tmp_path / "shot"), "--config", quick_config, "--angle", "30"]) == 0
    rgb = tifffile.imread(tmp_path / "shot.tiff")
    assert rgb.shape == (616, 820, 3) and rgb.dtype == np.uint16
    mosaic, pattern, black, _ = read_dng_bayer((tmp_path / "shot.dng").read_bytes())
    assert mosaic.shape == (616, 820) and pattern == "BGGR" and black == 64
    side = json.loads((tmp_path / "shot.json").read_text())
    assert side["backend"] == "sim" and side["bayer_pattern"] == "BGGR" and side["exposure_us"] == pytest.approx(75.616)
    assert side["sim_truth"]["pose"]["position_m"] == [1.623, 1.01, 0.256]
    assert side["files"] == {"tiff": "shot.tiff", "dng": "shot.dng"}
    assert "shot.tiff" in capsys.readouterr().out


def test_camera_info_lists_modes_limits_and_the_configured_format(quick_config, capsys):
    assert main(["camera", "info", "--config", quick_config, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["raw_format"]["bayer_order"] == "BGGR" and info["raw_format"]["size"] == [820, 616]
    assert info["sensor_modes"] and "ExposureTime" in info["controls"]
    assert main(["camera", "info", "--config", quick_config]) == 0
    out = capsys.readouterr().out
    assert "Bayer order BGGR" in out
    # the mode the captures use and the binned one `track` streams, each said
    assert "820x616  21.19 fps  exposure from 75.616 µs  <- capture, session, run (the configured raw size)" in out
    assert "410x308  41.85 fps  exposure from 75.616 µs  <- track (--binning 2, its default)" in out


def test_picamera2_backend_off_the_pi_says_how_to_install_it(capsys):
    import importlib.util

    if importlib.util.find_spec("picamera2") is not None:
        pytest.skip("picamera2 is installed here")
    assert main(["camera", "info", "--backend", "picamera2"]) == 2
    assert "sudo apt install python3-picamera2" in capsys.readouterr().err


def test_camera_capture_into_a_folder_names_the_frame_by_time(tmp_path, quick_config):
    assert main(["camera", "capture", str(tmp_path), "--config", quick_config, "--no-dng"]) == 0
    (tiff,) = tmp_path.glob("capture_*.tiff")
    assert tiff.with_suffix(".json").exists() and not list(tmp_path.glob("*.dng"))
