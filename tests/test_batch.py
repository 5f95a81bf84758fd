"""Batches across processes and a Dask cluster: `locate --jobs 2` and `--scheduler` print the
serial run's lines, in the same order (timing fields aside), with and without the stream filter;
a worker that dies costs its file one `ok: false` line, workers end with their parent, `--jobs`
is capped at the CPUs, and a scheduler address that is wrong is one line within the time limit."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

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
REPO = Path(__file__).resolve().parents[1]


class _Faulty:
    """A locator whose worker process dies (SIGKILL) on the file named `fatal`, and that takes
    `slow_s` over every file but the one named `quick`."""

    def __init__(self, locator, fatal: str, quick: str, slow_s: float):
        self.locator, self.fatal, self.quick, self.slow_s = locator, fatal, quick, slow_s

    def locate_file(self, path, timestamp_s=None):
        if Path(path).name == self.fatal:
            os.kill(os.getpid(), signal.SIGKILL)
        if Path(path).name != self.quick:
            time.sleep(self.slow_s)
        return self.locator.locate_file(path, timestamp_s)


@dataclass(frozen=True)
class FaultySpec(batch.LocatorSpec):
    """A LocatorSpec whose workers build a _Faulty locator (the workers import this module)."""
    fatal: str = ""
    quick: str = ""
    slow_s: float = 0.0

    def build(self):
        return _Faulty(super().build(), self.fatal, self.quick, self.slow_s)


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


def _without_timing(result) -> dict:
    doc = result.to_json("frame")
    for key in TIMING_FIELDS:
        doc.pop(key, None)
    return doc


def test_a_worker_that_dies_costs_its_file_one_line_and_the_batch_goes_on(walk_folder, room, half_camera):
    paths = sorted(walk_folder.glob("*.tiff"))
    serial = [_without_timing(batch.LocatorSpec(room, half_camera).build().locate_file(p)) for p in paths]
    spec = FaultySpec(room, half_camera, fatal="VLP_7_2.tiff")
    results = [_without_timing(r) for r in batch.locate_in_processes(spec, paths, 2)]
    assert len(results) == len(paths) == 5
    assert results[1]["ok"] is False
    assert results[1]["reason"] == "VLP_7_2.tiff: the worker process locating it died (killed by SIGKILL)"
    assert results[:1] + results[2:] == serial[:1] + serial[2:]


def test_jobs_beyond_the_cpus_are_capped_with_a_note(walk_folder, capsys, caplog):
    serial = _lines(capsys, ["locate", "--json", str(walk_folder)])
    with caplog.at_level("WARNING", logger="rig.vision"):
        wide = _lines(capsys, ["locate", "--json", "--jobs", "999", str(walk_folder)])
    cpus = batch.usable_cpus()
    assert f"--jobs 999: this machine gives this process {cpus} CPU" in caplog.text
    assert f"using {cpus} worker processes" in caplog.text
    assert wide == serial


def _alive(pid: int) -> bool:
    """Running, not a zombie waiting to be reaped."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_the_workers_end_when_their_parent_is_killed(walk_folder, tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(f"""
import multiprocessing, os, signal, sys
sys.path.insert(0, {str(REPO / "tests")!r})
from pathlib import Path
from rig.model.camera import CameraModel
from rig.model.room import Room
from rig.vision import batch
from test_batch import FaultySpec
if __name__ == "__main__":         # the workers import this file as their parent's main module
    camera = CameraModel.load()
    spec = FaultySpec(Room.load(), camera.scaled_to(camera.width // 2, camera.height // 2),
                      quick="VLP_7_1.tiff", slow_s=600)
    results = batch.locate_in_processes(spec, sorted(Path({str(walk_folder)!r}).glob("*.tiff")), 2)
    next(results)        # the first file, quick: one worker is idle, the other 600 s into the second
    print(" ".join(str(p.pid) for p in multiprocessing.active_children() if p.name == "vlp-rig-locate"), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    pids = [int(p) for p in proc.stdout.readline().split()]     # not to the pipe's end: orphans hold it
    assert proc.wait(timeout=300) == -signal.SIGKILL
    assert len(pids) == 2
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in pids), "workers outlived their parent"


@pytest.mark.parametrize("address, says", [
    ("garbage://x", "unknown scheme 'garbage'"),
    ("tcp://127.0.0.1", "missing port"),
    ("tcp://:8786", "no host"),
    ("tcp://127.0.0.1:99999", "outside 1-65535"),
])
def test_a_malformed_scheduler_address_is_one_line(walk_folder, capsys, address, says):
    pytest.importorskip("distributed")
    assert main(["locate", "--json", "--scheduler", address, str(walk_folder)]) == 2
    out = capsys.readouterr()
    assert out.out == "" and says in out.err and len(out.err.strip().splitlines()) == 1


@pytest.fixture
def silent_server():
    """A TCP port that accepts connections and never says a word (as an HTTP server does to a
    client that waits for the server to speak first)."""
    server = socket.create_server(("127.0.0.1", 0))
    held = []
    threading.Thread(target=lambda: held.extend(iter(lambda: server.accept()[0], None)), daemon=True).start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    server.close()


def test_a_scheduler_address_where_nothing_answers_fails_within_the_limit(silent_server):
    pytest.importorskip("distributed")
    started = time.monotonic()
    with pytest.raises(ConfigError, match="no Dask scheduler answered within 2 s"):
        batch.connect(silent_server, timeout_s=1, limit_s=2)
    assert time.monotonic() - started < 4
