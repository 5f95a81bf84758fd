"""`vlp-rig track`: the newest frame wins (drops counted), `track --sim` streams poses near the
truth to a control-socket subscriber, and an MCAP recording opens with the mcap reader with ROS 2's
pose schemas."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rig.model.clock import sensor_clock_ns
from rig.cli import main
from rig.service import client as ctl_client
from rig.service.poses import subscribe
from rig.sim.trajectory import thesis_loop
from rig.track.sources import SimTrajectory, binned_mode
from rig.track.stream import LatestFrame, StreamFrame, Tracker
from rig.vision.locator import Locator

REPO = Path(__file__).resolve().parents[1]


def _frame(n: int) -> StreamFrame:
    return StreamFrame(n, np.zeros((4, 4), np.uint16), "BGGR", 64, sensor_clock_ns())


def test_latest_frame_keeps_only_the_newest_and_counts_the_rest():
    slot = LatestFrame()
    for n in range(5):
        slot.put(_frame(n))
    assert slot.take().index == 4
    assert (slot.received, slot.dropped) == (5, 4)
    slot.close()
    assert slot.take() is None


def test_binned_mode_keeps_the_sensor_row_time(camera):
    binned = binned_mode(camera, 2)
    assert (binned.width, binned.height) == (camera.width // 2, camera.height // 2)
    assert binned.row_time_us == camera.row_time_us
    assert binned.fx == pytest.approx(camera.fx / 2)


@pytest.fixture(scope="module")
def robot_frames(room, camera):
    """Six binned frames of a robot at 0.5 m/s, played at 200 fps: faster than any locator here."""
    return SimTrajectory(room, binned_mode(camera, 2), thesis_loop(0.5), fps=200.0, duration_s=0.03, seed=3)


def test_a_stream_faster_than_the_locator_drops_frames_and_never_queues(room, camera, robot_frames):
    messages = []
    tracker = Tracker(Locator(room, binned_mode(camera, 2)), [messages.append], frame_period_s=1 / 200)
    stats = tracker.run(robot_frames.frames())
    # every frame is received, or missed by a late reader as a camera's would be, and counted
    assert stats.received + stats.camera_dropped == len(robot_frames) == 6
    assert stats.located + stats.dropped == stats.received and stats.dropped >= 1
    assert [m["frame"] for m in messages] == sorted(m["frame"] for m in messages)
    assert messages[-1]["dropped"] == stats.dropped and messages[-1]["frame"] == 5   # the newest is located
    for m in messages:
        assert m["ok"], m.get("reason")
        assert np.linalg.norm(np.subtract(m["fix_position_m"], m["truth"]["position_m"])) < 0.02
        assert set(m) >= {"sensor_timestamp_ns", "position_m", "quaternion_xyzw", "leds", "latency_ms"}
        assert m["latency_ms"] > 0


def test_a_simulated_stream_too_big_to_render_first_is_refused_with_what_it_needs(room, camera):
    from rig.errors import ConfigError

    binned = binned_mode(camera, 2)
    with pytest.raises(ConfigError, match=r"--sim: 1800 frames of 1640x1232 need 7.3 GB to render first, more than "
                                          r"the 1.0 GB this machine can spare now \(at most 247 frames\)"):
        SimTrajectory(room, binned, thesis_loop(0.5), fps=30, duration_s=60, max_bytes=10**9)


def test_a_simulated_stream_says_the_memory_it_needs_before_rendering(room, camera, caplog):
    with caplog.at_level("WARNING", logger="rig.track"):
        sim = SimTrajectory(room, binned_mode(camera, 8), thesis_loop(0.5), fps=20, duration_s=0.1)
    assert len(sim) == 2
    assert caplog.messages[0] == "rendering 2 simulated frames of 410x308 first (505.1 kB in memory)"


def _summary(stderr: str) -> dict:
    """The stream's summary line `track: {...}` that vlp-rig track ends with on stderr."""
    return json.loads([line for line in stderr.splitlines() if line.startswith("track: {")][-1][7:])


def _wait_for(predicate, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        time.sleep(0.05)


def test_track_sim_streams_poses_to_a_socket_subscriber(tmp_path):
    sock = tmp_path / "run" / "ctl.sock"
    proc = subprocess.Popen([sys.executable, "-m", "rig", "track", "--sim", "--duration", "1.6", "--fps", "5",
                             "--socket", str(sock)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    try:
        _wait_for(lambda: sock.exists() or proc.poll() is not None)
        assert proc.poll() is None, proc.stderr.read().decode()
        assert ctl_client.request(sock, {"cmd": "status"})["status"]["state"] == "tracking"
        received = []
        reader = threading.Thread(target=lambda: received.extend(subscribe(sock, timeout_s=120)), daemon=True)
        reader.start()
        out, err = proc.communicate(timeout=300)
        reader.join(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err.decode()
    printed = [json.loads(line) for line in out.decode().splitlines()]
    assert received and [m["frame"] for m in received] == [m["frame"] for m in printed][-len(received):]
    fixes = [m for m in received if m["ok"]]
    assert fixes and len(fixes) >= len(received) - 1
    for m in fixes:
        assert np.linalg.norm(np.subtract(m["position_m"], m["truth"]["position_m"])) < 0.05
    summary = _summary(err.decode())
    assert summary["received"] + summary["camera_dropped"] == 8


def test_mcap_recording_opens_with_ros2_pose_schemas(tmp_path, capsys):
    mcap_reader = pytest.importorskip("mcap.reader")
    decoder = pytest.importorskip("mcap_ros2.decoder")
    out = tmp_path / "run.mcap"
    assert main(["track", "--sim", "--duration", "0.6", "--fps", "5", "--record", str(out)]) == 0
    printed = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    with out.open("rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[decoder.DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: (summary.schemas[c.schema_id].name, c.message_encoding) for c in summary.channels.values()}
        decoded = [(ch.topic, msg.log_time, m) for _, ch, msg, m in reader.iter_decoded_messages()]
    assert schemas == {"/vlp/pose": ("geometry_msgs/msg/PoseWithCovarianceStamped", "cdr"),
                       "/vlp/truth": ("geometry_msgs/msg/PoseStamped", "cdr")}
    poses = [(t, m) for topic, t, m in decoded if topic == "/vlp/pose"]
    fixes = [p for p in printed if p["ok"]]
    assert len(poses) == len(fixes) >= 1
    for (t, m), doc in zip(poses, fixes):
        assert t == doc["sensor_timestamp_ns"] and m.header.frame_id == "room"
        p = m.pose.pose.position
        assert [p.x, p.y, p.z] == pytest.approx(doc["position_m"])
        assert len(m.pose.covariance) == 36
    assert len([1 for topic, _, _ in decoded if topic == "/vlp/truth"]) == len(printed)


@pytest.mark.slow
def test_bench_reports_the_track_rate_latency_and_errors(capsys):
    assert main(["bench", "--scenario", "track", "--quick", "--json"]) == 0
    [line] = capsys.readouterr().out.splitlines()
    s = json.loads(line)
    assert s["scenario"] == "track" and s["frames"] == 15 and s["size"] == [1640, 1232]
    assert s["stream"]["received"] + s["stream"]["camera_dropped"] == 15 and s["stream"]["located"] + s["stream"]["dropped"] == s["stream"]["received"]
    assert s["frame_cpu_ms"]["median"] > 0 and s["stream"]["latency_ms_p95"] >= s["stream"]["latency_ms_p50"]
    assert s["error_unfiltered_m"]["p95"] < 0.02 and s["error_filtered_m"]["p95"] < 0.02


# --- the camera's video stream --------------------------------------------------------------

@pytest.fixture
def twin(monkeypatch):
    """picamera2's twin installed as `picamera2`, as the backend's own import finds it."""
    from rig.devices.camera import picamera2_twin
    monkeypatch.setitem(sys.modules, "picamera2", picamera2_twin)
    picamera2_twin.RIG.reset()
    yield picamera2_twin
    picamera2_twin.RIG.reset()


def _gaps_in_frames(stamps, period_ns):
    """Each gap between sensor timestamps as a number of frame periods (a float)."""
    return [(b - a) / period_ns for a, b in zip(stamps, stamps[1:])]


def test_picamera2_streams_the_binned_mode_at_the_frame_duration_asked(twin):
    from rig.devices.camera.picamera2_backend import Picamera2Camera

    with Picamera2Camera(0) as cam:
        stream = cam.stream(binning=2, fps=10.0)
        frames = [next(stream) for _ in range(3)]
        video = cam._cam.camera_configuration()
        stream.close()
        assert cam._cam.camera_configuration()["raw"]["size"] == (3280, 2464), "the still mode is back"
        assert cam.capture().bayer.shape == (2464, 3280)
    assert video["use_case"] == "video" and video["raw"]["format"] == "SBGGR10"
    assert video["raw"]["size"] == (1640, 1232) and video["controls"]["FrameDurationLimits"] == (100000, 100000)
    for frame in frames:
        assert frame.bayer.shape == (1232, 1640) and frame.bayer.max() <= 1023 and frame.pattern == "BGGR"
        assert frame.metadata["FrameDuration"] == 100000 and frame.metadata["ExposureTime"] == 75
        assert frame.dng is None
    stamps = [f.metadata["SensorTimestamp"] for f in frames]
    for gap in _gaps_in_frames(stamps, 100_000_000):
        assert gap >= 1 and gap == pytest.approx(round(gap), abs=1e-4), "timestamps step by whole frames"


def test_picamera2_refuses_a_rate_the_binned_mode_cannot_run(twin):
    from rig.devices.base import CameraError
    from rig.devices.camera.picamera2_backend import Picamera2Camera

    with Picamera2Camera(0) as cam:
        with pytest.raises(CameraError, match="at most 41.85 fps"):
            next(cam.stream(binning=2, fps=60.0))
        with pytest.raises(CameraError, match="no 1093x821 mode"):
            next(cam.stream(binning=3, fps=10.0))


def test_a_consumer_slower_than_the_camera_gets_the_newest_frame_and_the_misses_counted(room, camera):
    """The simulated camera streams on a sensor clock like the picamera2 backend: a consumer
    that takes three frame periods per frame sees every third or so, the rest counted."""
    from rig.devices.camera.sim import SimCamera
    from rig.track.sources import camera_frames

    period_s = 0.05
    sim = SimCamera(room, camera, [1.623, 1.010, 0.256], binning=8)
    frames = []                # (frame, when the consumer asked for the next one)
    for frame in camera_frames(sim, binning=8, fps=1 / period_s):
        # a consumer busy for three frame periods after the frame began
        while sensor_clock_ns() < frame.sensor_ns + 3 * period_s * 1e9:
            time.sleep(0.005)
        frames.append((frame, sensor_clock_ns()))
        if len(frames) == 5:
            break
    sim.close()
    stamps = [f.sensor_ns for f, _ in frames]
    gaps = _gaps_in_frames(stamps, period_s * 1e9)
    assert all(g == pytest.approx(round(g), abs=1e-3) and g >= 3 for g in gaps), gaps
    # every frame the sensor took is either delivered or counted as missed
    assert sum(f.missed for f, _ in frames) == round((stamps[-1] - stamps[0]) / (period_s * 1e9)) - 4
    assert all(f.missed >= 2 for f, _ in frames[1:])
    # the newest: the frame delivered began less than a period before the consumer asked for it
    for (f, _), (_, asked_ns) in zip(frames[1:], frames):
        began_ns = f.sensor_ns - sim.exposure_us * 1e3
        assert asked_ns - period_s * 1e9 < began_ns < asked_ns + period_s * 1e9


@pytest.mark.slow
def test_track_streams_the_picamera2_binned_mode_and_locates_its_frames(twin, tmp_path, capsys):
    """Until two poses have come (however long a loaded machine takes), then `ctl stop`."""
    rig_toml = tmp_path / "rig.toml"
    rig_toml.write_text('[camera]\nbackend = "picamera2"\n')
    sock = tmp_path / "s.sock"
    exit_code = []
    run = threading.Thread(target=lambda: exit_code.append(main(["track", "--config", str(rig_toml), "--socket",
                                                                  str(sock), "--fps", "10"])), daemon=True)
    run.start()
    _wait_for(lambda: sock.exists() or not run.is_alive())
    poses_seen = subscribe(sock, timeout_s=120)
    for _ in range(2):
        next(poses_seen)
    poses_seen.close()
    assert ctl_client.request(sock, {"cmd": "stop"})["ok"]
    run.join(timeout=60)
    assert exit_code == [0]
    out = capsys.readouterr()
    poses = [json.loads(line) for line in out.out.splitlines()]
    stats = _summary(out.err)
    assert len(poses) >= 2 and all(p["ok"] for p in poses)
    for p in poses:   # the twin's camera stands at (1.623, 1.010, 0.256) in the thesis room
        assert p["position_m"] == pytest.approx([1.623, 1.010, 0.256], abs=0.02)
    stamps = [p["sensor_timestamp_ns"] for p in poses]
    assert all(g >= 1 and g == pytest.approx(round(g), abs=1e-4) for g in _gaps_in_frames(stamps, 100_000_000))
    # rendering a frame here takes longer than the 100 ms frame: the camera's misses are counted
    assert stats["camera_dropped"] >= 1 and stats["received"] == stats["located"] + stats["dropped"]


def test_the_simulated_camera_streams_buffers_and_keeps_dngs_for_stills(room, camera):
    """A video stream hands over raw buffers: no DNG is encoded per streamed frame, while a
    still capture still comes with its DNG."""
    from rig.devices.camera.sim import SimCamera

    sim = SimCamera(room, camera, [1.623, 1.010, 0.256], binning=8)
    frames = sim.stream(binning=8, fps=100.0)
    streamed = [next(frames) for _ in range(2)]
    frames.close()
    assert all(f.dng is None and f.bayer.shape == (camera.height // 8, camera.width // 8) for f in streamed)
    still = sim.capture()
    assert still.dng is not None and still.dng[:4] in (b"II*\x00", b"MM\x00*")
    sim.close()


def test_track_honours_the_configs_positioning_keys(tmp_path, capsys):
    """`track --config`: [positioning] max_position_sigma_m turns every fix the stream would
    give into a refusal that names the key; without it the same frames are located."""
    run = ["track", "--sim", "--duration", "0.2", "--fps", "5"]
    assert main(run) == 0
    free = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(free) == 1 and all(m["ok"] for m in free)
    rig_toml = tmp_path / "rig.toml"
    rig_toml.write_text("[positioning]\nmax_position_sigma_m = 0.000001\n")
    assert main(run + ["--config", str(rig_toml)]) == 0
    limited = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [m["frame"] for m in limited] == [m["frame"] for m in free]
    assert not any(m["ok"] for m in limited)
    assert all("[positioning] max_position_sigma_m" in m["reason"] for m in limited)
