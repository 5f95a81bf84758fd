"""`vlp-rig locate` on a folder (JSON lines, natural order, failures as lines) and `vlp-rig bench --quick`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.cli import main
from rig.imaging.raw import tiff_bytes
from rig.model.pose import Pose
from rig.sim import Simulator
from rig.sim.dataset import DatasetWriter
from rig.sim.shots import ShotSpec


@pytest.fixture(scope="module")
def sim_folder(tmp_path_factory, room, half_camera):
    """A simulated capture folder (half resolution for speed), plus a corrupt and a black frame."""
    out = tmp_path_factory.mktemp("captures")
    sim = Simulator(room, half_camera)
    writer = DatasetWriter(out, sim, write_dng=False)
    for n, angle in ((2, 40.0), (10, 120.0)):
        shot = ShotSpec("6", n, Pose.upward([1.623, 1.010, 0.256], angle), angle)
        writer.write(shot, sim.render(shot.pose, seed=n))
    (out / "VLP_6_3.tiff").write_bytes(b"II*\x00 not really a tiff")
    (out / "VLP_6_4.tiff").write_bytes(tiff_bytes(np.zeros((1232, 1640, 3), np.uint16)))
    return out


def test_locate_json_lines_for_a_folder(sim_folder, capsys):
    assert main(["locate", "--json", str(sim_folder)]) == 0
    out, err = capsys.readouterr()
    docs = [json.loads(line) for line in out.splitlines()]
    assert [d["image"] for d in docs] == ["VLP_6_2.tiff", "VLP_6_3.tiff", "VLP_6_4.tiff", "VLP_6_10.tiff"]
    truth = {json.loads(line)["image"]: json.loads(line) for line in (sim_folder / "truth.jsonl").read_text().splitlines()}
    for doc in (docs[0], docs[3]):
        assert doc["ok"] is True
        assert set(doc) - {"rejected"} == {"image", "path", "ok", "position_m", "rpy_deg", "leds",
                                           "reprojection_rms_px", "elapsed_ms", "row_time_us", "covariance",
                                           "position_sigma_m"}
        assert doc["path"] == str(sim_folder / doc["image"])
        assert np.linalg.norm(np.subtract(doc["position_m"], truth[doc["image"]]["position_m"])) < 0.01
        assert {led["id"] for led in doc["leds"]} <= {led["id"] for led in truth[doc["image"]]["leds"]}
    assert docs[1]["ok"] is False and "VLP_6_3.tiff" in docs[1]["reason"]
    assert docs[2]["ok"] is False and "0 identified" in docs[2]["reason"]


def test_locate_human_output_and_missing_room_file(sim_folder, capsys):
    assert main(["locate", str(sim_folder / "VLP_6_2.tiff")]) == 0
    out, _ = capsys.readouterr()
    assert out.startswith("VLP_6_2.tiff: x 1.62")
    assert main(["locate", "--room", str(sim_folder / "nope.toml"), str(sim_folder)]) == 2


@pytest.mark.slow
def test_bench_compare_prints_the_readmes_table_and_its_progress(capsys):
    assert main(["bench", "--compare", "--quick", "--scenario", "thesis-grid", "--tiff-frames", "0"]) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert lines[0] == "thesis-grid: 3 frames, the same for every path"
    assert lines[2] == "| path | IDs right | fixes | 2D error mean / median / p95 | gross | CPU ms |"
    rows = [line.split(" | ") for line in lines[4:9]]
    assert [r[0] for r in rows] == ["| ROI + frequency decoder (default)", "| ROI + decoder + CNN vote",
                                    "| ROI + CNN replacing the decoder",
                                    "| detector + box centres to PnP: the thesis's way",
                                    "| detector + the outlines inside its boxes"]
    assert rows[0][1:3] == ["100.0 %", "100.0 %"] and rows[0][4] == "0"
    assert err.startswith("bench --compare: 1/3 frames, ") and "bench --compare: 3/3 frames, " in err


@pytest.mark.slow
def test_bench_quick_smoke(capsys):
    assert main(["bench", "--quick", "--scenario", "thesis-grid", "--tiff-frames", "1"]) == 0
    out, _ = capsys.readouterr()
    assert "== thesis-grid: 3 frames" in out
    assert "fix rate 100.0 % of >= 3 shown" in out and "gross (> 10 cm) 0" in out
    assert "TIFF: decode only" in out


def _tiff_bomb(path, side=16384):
    """A small compressed TIFF declaring side x side 16-bit pixels (512 MiB for 16384)."""
    import tifffile
    tile = np.zeros((256, 256), np.uint16)
    tiles = (tile for _ in range((side // 256) ** 2))
    tifffile.imwrite(path, tiles, shape=(side, side), dtype=np.uint16, tile=(256, 256), compression="zlib")
    return path


def test_an_image_declaring_too_many_pixels_is_a_failed_line_and_the_batch_goes_on(sim_folder, tmp_path, capsys):
    import os
    import shutil
    bomb = _tiff_bomb(tmp_path / "VLP_6_1.tiff")
    assert bomb.stat().st_size < 4 << 20
    shutil.copy(sim_folder / "VLP_6_2.tiff", tmp_path / "VLP_6_2.tiff")
    fifo = tmp_path / "fifo" / "VLP_6_3.tiff"
    fifo.parent.mkdir()
    os.mkfifo(fifo)                                  # would block a reader for ever
    assert main(["locate", "--json", str(bomb), str(tmp_path / "VLP_6_2.tiff"), str(fifo)]) == 0
    docs = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [d["image"] for d in docs] == ["VLP_6_1.tiff", "VLP_6_2.tiff", "VLP_6_3.tiff"]
    assert docs[0]["ok"] is False and "declares 512 MiB of pixels" in docs[0]["reason"]
    assert docs[1]["ok"] is True
    assert docs[2]["ok"] is False and "not a regular file" in docs[2]["reason"]


def test_a_folder_scan_names_the_fifos_and_symlink_loops_it_skips(sim_folder, tmp_path, capsys, caplog):
    import os
    import shutil
    shutil.copy(sim_folder / "VLP_6_2.tiff", tmp_path / "VLP_6_2.tiff")
    os.mkfifo(tmp_path / "VLP_6_3.tiff")
    os.symlink("VLP_6_10.tiff", tmp_path / "VLP_6_10.tiff")     # points at itself
    os.symlink("gone.tiff", tmp_path / "VLP_6_11.tiff")
    (tmp_path / "VLP_6_12.png").mkdir()
    with caplog.at_level("WARNING", logger="rig.vision"):
        assert main(["locate", "--json", str(tmp_path)]) == 0
    docs = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [d["image"] for d in docs] == ["VLP_6_2.tiff"] and docs[0]["ok"]
    [warning] = [m for m in caplog.messages if "skipped" in m]
    assert warning == (f"{tmp_path}: skipped 4 entries named as images that cannot be read as files: "
                       "VLP_6_3.tiff (a FIFO), VLP_6_10.tiff (a symlink loop), VLP_6_11.tiff (a broken symlink), "
                       "VLP_6_12.png (a folder)")


def test_a_device_file_is_refused_not_read(capsys):
    assert main(["locate", "--json", "/dev/zero"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is False and "not a regular file" in doc["reason"]


def test_out_of_memory_on_one_image_is_a_failed_line(sim_folder, capsys, monkeypatch):
    from rig.vision import locator as locator_module
    real = locator_module.load_file

    def load(path):
        if path.name == "VLP_6_2.tiff":
            raise MemoryError
        return real(path)

    monkeypatch.setattr(locator_module, "load_file", load)
    assert main(["locate", "--json", str(sim_folder / "VLP_6_2.tiff"), str(sim_folder / "VLP_6_10.tiff")]) == 0
    docs = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert docs[0]["ok"] is False and "out of memory" in docs[0]["reason"]
    assert docs[1]["ok"] is True


BATCH_UNDER_A_MEMORY_CAP = """
import resource, sys
cap = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
from rig.cli import main
sys.exit(main(["locate", "--json", *sys.argv[2:]]))
"""


def test_a_decompression_bomb_under_a_memory_cap_leaves_the_good_frame_located(sim_folder, tmp_path):
    """The reproducer: a batch of three under a 1.2 GB address-space cap; every image a line."""
    import os
    import subprocess
    import sys
    bomb = _tiff_bomb(tmp_path / "bomb.tiff", side=28672)          # 1.53 GiB declared
    files = [str(bomb), str(sim_folder / "VLP_6_2.tiff"), str(sim_folder / "VLP_6_3.tiff")]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    probe = subprocess.run([sys.executable, "-c", BATCH_UNDER_A_MEMORY_CAP, str(2 << 30), files[1]],
                           capture_output=True, text=True, env=env, timeout=300)
    if probe.returncode != 0:
        pytest.skip(f"locate does not run under a 2 GiB address-space cap here: {probe.stderr[-300:]}")
    run = subprocess.run([sys.executable, "-c", BATCH_UNDER_A_MEMORY_CAP, str(1200 << 20), *files],
                         capture_output=True, text=True, env=env, timeout=300)
    docs = [json.loads(line) for line in run.stdout.splitlines()]
    assert run.returncode == 0, run.stderr[-2000:]
    assert [d["ok"] for d in docs] == [False, True, False]
    assert "declares" in docs[0]["reason"]
