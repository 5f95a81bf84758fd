"""Batches across processes and a Dask cluster: `locate --jobs 2` and `--scheduler` print the
serial run's lines, in the same order (timing fields aside), with and without the stream filter."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.cli import main
from rig.errors import ConfigError
from rig.model.pose import Pose
from rig.sim import Simulator
from rig.sim.dataset import DatasetWriter
from rig.sim.shots import ShotSpec
from rig.vision import batch

TIMING_FIELDS = ("elapsed_ms", "timings_ms")


@pytest.fixture(scope="module")
def walk_folder(tmp_path_factory, room, half_camera):
    """Five binned frames along a short walk, plus one that is not an image."""
    out = tmp_path_factory.mktemp("walk")
    sim = Simulator(room, half_camera)
    writer = DatasetWriter(out, sim, write_dng=False)
    for n in range(1, 6):
        pose = Pose.upward([1.50 + 0.03 * n, 1.00 + 0.01 * n, 0.25], 30.0 * n)
        shot = ShotSpec("7", n, pose, 30.0 * n)
        writer.write(shot, sim.render(shot.pose, seed=n))
    (out / "VLP_7_3.tiff").unlink()
    (out / "VLP_7_3.tiff").write_bytes(b"II*\x00 cut short")
    return out


def _lines(capsys, argv) -> list[dict]:
    assert main(argv) == 0
    docs = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    for doc in docs:
        for key in TIMING_FIELDS:
            doc.pop(key, None)
    return docs


@pytest.mark.parametrize("kalman", [[], ["--kalman"]], ids=["single", "kalman"])
def test_jobs_2_prints_the_serial_lines_in_order(walk_folder, capsys, kalman):
    serial = _lines(capsys, ["locate", "--json", *kalman, str(walk_folder)])
    parallel = _lines(capsys, ["locate", "--json", "--jobs", "2", *kalman, str(walk_folder)])
    assert [d["image"] for d in serial] == [f"VLP_7_{n}.tiff" for n in range(1, 6)]
    assert sum(d["ok"] for d in serial) == 4 and "VLP_7_3.tiff" in serial[2]["reason"]
    assert parallel == serial


def test_jobs_must_be_positive(walk_folder, capsys):
    assert main(["locate", "--json", "--jobs", "0", str(walk_folder)]) == 2
    assert "--jobs 0" in capsys.readouterr().err


@pytest.fixture(scope="module")
def dask_scheduler():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  worker_dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def test_dask_cluster_prints_the_serial_lines_in_order(walk_folder, capsys, dask_scheduler):
    serial = _lines(capsys, ["locate", "--json", "--kalman", str(walk_folder)])
    clustered = _lines(capsys, ["locate", "--json", "--kalman", "--scheduler", dask_scheduler, str(walk_folder)])
    assert clustered == serial
    assert np.isfinite(clustered[0]["position_m"]).all()


def test_unreachable_scheduler_is_a_clear_error():
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError, match="cannot reach the Dask scheduler"):
        batch.connect("tcp://127.0.0.1:9", timeout_s=2)
