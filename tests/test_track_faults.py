"""`vlp-rig track` under faults: a killed recording keeps its poses and reads back, a full target
stops the record in one line while the stream goes on, a stalled stdout holds up nothing, SIGTERM
ends the stream as `ctl stop` does, and the summary is JSON. tests/track_stress.py gives the figures."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rig.cli import main
from rig.service import client as ctl_client
from rig.service.poses import subscribe
from rig.track.outlet import QueuedLines
from rig.track.stream import TrackStats

REPO = Path(__file__).resolve().parents[1]
SIM = ["--sim", "--binning", "4", "--fps", "10"]          # 820x616 frames: quick to render, located

pytest.importorskip("mcap")
from rig.track.record import McapRecorder, read_recording, recover  # noqa: E402


def _pose(n: int) -> dict:
    return {"frame": n, "sensor_timestamp_ns": 10**9 + n * 100_000_000, "ok": True, "position_m": [1.6, 1.0, 0.25],
            "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0], "covariance": np.eye(6).tolist(),
            "truth": {"position_m": [1.6, 1.0, 0.25], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]}}


def test_a_recording_its_writer_never_closed_reads_back_to_its_last_chunk(tmp_path):
    path = tmp_path / "killed.mcap"
    recorder = McapRecorder(path, flush_every=10, flush_every_s=3600)   # a chunk every 5 poses (pose + truth)
    for n in range(23):
        recorder(_pose(n))
    # as a kill -9 leaves it: no summary, no footer, the last 3 poses still in the writer
    recording = read_recording(path)
    assert not recording.finished and "unfinished" in recording.problem
    assert recording.count("/vlp/pose") == recording.count("/vlp/truth") == 20
    assert [m.log_time for _, c, m in recording.messages if c.topic == "/vlp/pose"] == \
        [10**9 + n * 100_000_000 for n in range(20)]
    out = tmp_path / "recovered.mcap"
    recover(path, out)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with out.open("rb") as f:                 # a seeking reader, as Foxglove's, opens the recovered file
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().statistics.channel_message_counts == {1: 20, 2: 20}
        positions = [m.pose.pose.position.x for _, c, _, m in reader.iter_decoded_messages() if c.topic == "/vlp/pose"]
    assert positions == [1.6] * 20


def test_recover_says_what_it_read_and_where_it_wrote(tmp_path, capsys):
    path = tmp_path / "k.mcap"
    recorder = McapRecorder(path, flush_every=4, flush_every_s=3600)
    for n in range(5):
        recorder(_pose(n))
    assert main(["track", "--recover", str(path)]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"{path}: 4 poses and 4 truths over 0.30 s read (it ends inside a record at byte")
    assert err.rstrip().endswith(f"written to {tmp_path / 'k.recovered.mcap'}")
    assert read_recording(tmp_path / "k.recovered.mcap").finished
    recorder.close()
    assert main(["track", "--recover", str(path)]) == 0
    assert "a finished recording; nothing to recover" in capsys.readouterr().err
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    assert main(["track", "--recover", str(tmp_path / "junk.mcap")]) == 2
    assert "junk.mcap: not an MCAP file" in capsys.readouterr().err


class _StalledStream:
    """A stdout whose reader has stopped reading: every write blocks until `release`."""

    def __init__(self):
        self.release = threading.Event()
        self.written: list[str] = []

    def write(self, text: str) -> None:
        self.release.wait()
        self.written.append(text)

    def flush(self) -> None:
        pass


def test_a_stalled_stdout_loses_its_oldest_lines_and_holds_up_nobody():
    stream = _StalledStream()
    lines = QueuedLines(stream, depth=8)
    for n in range(100):                      # returns at once each time, the reader stalled
        lines({"frame": n})
    assert lines.lost >= 100 - 8 - 1
    lines.close(stall_s=0.1)                  # the reader takes nothing: the rest is given up
    assert lines.sent == 0 and lines.lost == 100 - 1      # all but the one in the blocked write
    stream.release.set()


def test_stdout_lines_all_reach_a_reader_that_keeps_reading():
    stream = _StalledStream()
    stream.release.set()
    lines = QueuedLines(stream, depth=8)
    for n in range(5):
        lines({"frame": n})
    lines.close()
    assert [json.loads(t)["frame"] for t in stream.written] == [0, 1, 2, 3, 4] and lines.lost == 0


def test_a_summary_with_nothing_to_measure_is_json():
    doc = TrackStats(received=1, located=1).to_json()
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc
    assert doc["rate_hz"] is None and doc["latency_ms_p50"] is None


def _track(*args, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rig", "track", *SIM, *args], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)}, **popen)


def _summary(stderr: str) -> dict:
    return json.loads([line for line in stderr.splitlines() if line.startswith("track: {")][-1][7:])


def _stalled_pipe() -> tuple[int, int]:
    import fcntl
    read_end, write_end = os.pipe()
    fcntl.fcntl(write_end, getattr(fcntl, "F_SETPIPE_SZ", 1031), 4096)     # a few lines fill it
    return read_end, write_end


@pytest.mark.slow
def test_a_stalled_stdout_leaves_the_subscribers_and_the_record_running_and_ctl_stop_stops(tmp_path):
    sock, out = tmp_path / "s.sock", tmp_path / "r.mcap"
    read_end, write_end = _stalled_pipe()
    proc = _track("--duration", "120", "--socket", str(sock), "--record", str(out), stdout=write_end,
                  stderr=subprocess.PIPE, text=True)
    os.close(write_end)
    try:
        deadline = time.monotonic() + 300
        while not sock.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        poses = subscribe(sock, timeout_s=300)
        got = [next(poses) for _ in range(25)]           # far more than the pipe holds
        status = ctl_client.request(sock, {"cmd": "status"})["status"]
        asked = time.monotonic()
        assert ctl_client.request(sock, {"cmd": "stop"})["status"]["state"] == "stopping"
        err = proc.communicate(timeout=60)[1]
        stopped_after_s = time.monotonic() - asked
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(read_end)
    assert proc.returncode == 0 and stopped_after_s < 5      # the figure is in tests/track_stress.py
    assert [m["frame"] for m in got] == sorted(m["frame"] for m in got)
    assert status["received"] >= status["located"] >= 25 and status["stdout_lost"] >= 0
    summary = _summary(err)
    assert summary["stdout_lost"] > 0 and summary["located"] >= 25
    recording = read_recording(out)
    assert recording.finished and recording.count("/vlp/pose") == summary["fixes"] == summary["recorded"]


@pytest.mark.slow
def test_sigterm_ends_track_as_ctl_stop_does(tmp_path):
    out = tmp_path / "r.mcap"
    proc = _track("--duration", "120", "--record", str(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline()                       # the stream is on
    proc.send_signal(signal.SIGTERM)
    rest, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    printed = [json.loads(line) for line in [first, *rest.splitlines()]]
    recording = read_recording(out)
    assert recording.finished
    assert recording.count("/vlp/pose") == sum(p["ok"] for p in printed) == _summary(err)["fixes"]


@pytest.mark.slow
def test_a_killed_recording_keeps_all_but_its_last_half_second(tmp_path):
    out = tmp_path / "k.mcap"
    proc = _track("--duration", "120", "--record", str(out), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                  text=True)
    printed = []
    while len([p for p in printed if p["ok"]]) < 8:
        printed.append(json.loads(proc.stdout.readline()))
    time.sleep(1.0)
    proc.kill()
    printed += [json.loads(line) for line in proc.communicate(timeout=60)[0].splitlines()]
    recording = read_recording(out)
    assert not recording.finished
    stamps = [m.log_time for _, c, m in recording.messages if c.topic == "/vlp/pose"]
    fixes = [p["sensor_timestamp_ns"] for p in printed if p["ok"]]
    assert stamps == fixes[:len(stamps)] and len(stamps) >= 1
    lost_s = (fixes[-1] - stamps[-1]) * 1e-9
    assert lost_s <= 1.0, f"{len(fixes) - len(stamps)} poses ({lost_s:.2f} s) lost"


@pytest.mark.slow
def test_a_full_target_stops_the_record_in_one_line_and_the_stream_goes_on(tmp_path):
    """A file size limit (RLIMIT_FSIZE) fails the writes as a full disk does, past 6 kB."""
    out = tmp_path / "full.mcap"

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (6000, 6000))
    proc = _track("--duration", "6", "--record", str(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                  preexec_fn=limit)
    printed, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    stopped = [line for line in err.splitlines() if "recording stopped" in line]
    assert len(stopped) == 1 and "File too large" in stopped[0] and "Traceback" not in err
    summary = _summary(err)
    assert summary["record_error"] == "File too large"
    fixes = [json.loads(line) for line in printed.splitlines() if json.loads(line)["ok"]]
    assert len(fixes) == summary["fixes"] > summary["recorded"]        # the stream went on past the record
    kept = read_recording(out)
    assert 1 <= kept.count("/vlp/pose") <= summary["recorded"] and out.stat().st_size <= 6000


def test_ctl_subscribe_waits_as_long_as_it_is_told(tmp_path, capsys):
    from rig.service.poses import PoseHub
    from rig.service.server import CtlServer

    hub = PoseHub()
    server = CtlServer(tmp_path / "run" / "s.sock", lambda request: {"ok": True, "status": {}}, hub=hub)
    server.start()
    try:
        started = time.monotonic()
        assert main(["ctl", "--socket", str(server.path), "subscribe", "--wait", "0.5"]) == 2
        assert 0.5 <= time.monotonic() - started < 30
        assert "no pose from" in capsys.readouterr().err
        publisher = threading.Timer(1.0, lambda: hub.publish({"frame": 7}))   # a pose later than 0.5 s
        publisher.start()
        assert main(["ctl", "--socket", str(server.path), "subscribe", "--wait", "0", "--count", "1"]) == 0
        assert json.loads(capsys.readouterr().out)["frame"] == 7
        assert main(["ctl", "--socket", str(server.path), "subscribe", "--wait", "-1"]) == 2
        assert "--wait -1: give seconds" in capsys.readouterr().err
    finally:
        server.close()


def test_a_command_run_by_hand_serves_in_a_folder_of_its_own_not_the_services(tmp_path, monkeypatch, caplog):
    from rig.service import runtime

    service = tmp_path / "run" / "vlp-rig" / "ctl.sock"
    monkeypatch.setattr(runtime, "SERVICE_SOCKET", service)
    (tmp_path / "user").mkdir()
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "user"))
    with caplog.at_level("WARNING", logger="rig.service"):
        chosen = runtime.serving_socket(service)
    assert chosen == tmp_path / "user" / "vlp-rig" / "ctl.sock"
    assert [m for m in caplog.messages if "serving the control socket on" in m] == [
        f"{service.parent} does not exist (the vlp-rig service creates it); serving the control socket on "
        f"{chosen} instead (`vlp-rig ctl` finds it there)"]
    assert not (tmp_path / "run").exists()
    assert runtime.client_socket(service) == service          # nothing serves on the fallback yet
    chosen.parent.mkdir()
    chosen.touch()
    assert runtime.client_socket(service) == chosen
    service.parent.mkdir(parents=True)                         # the service's folder: used as it is
    assert runtime.serving_socket(service) == service
    assert runtime.serving_socket(tmp_path / "mine.sock") == tmp_path / "mine.sock"
