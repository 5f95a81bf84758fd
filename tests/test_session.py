"""Capture sessions on the simulated rig: files on disk, faults with plain reasons, stop, resume.

The rig is the real simulated DRS-0101 (its packet protocol on a pty) and the sim camera coupled
to it, rendering small (binned 8x) frames so a full turn takes seconds.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import rawpy
import tifffile

from rig.capture.layout import MANIFEST_FILE, SESSION_FILE
from rig.capture.request import validate_request
from rig.capture.session import SessionRunner, SessionState, SessionError, plan_angles
from rig.config import defaults
from rig.devices.servo.sim_drs0101 import ARRIVAL_DEG
from rig.devices.base import CameraError
from rig.wiring import open_camera
from rig.devices.servo import open_servo
from rig.model.pose import Pose

REPO = Path(__file__).resolve().parents[1]
QUICK = {"sim": {"binning": 8}}


# The session does the settling; a generous reply timeout keeps a loaded CI machine from
# looking like a dead servo.
SIM_SERVO = {"backend": "sim", "settle_s": 0.0, "reply_timeout_s": 1.0}


@pytest.fixture
def rig():
    servo = open_servo(**SIM_SERVO)
    camera = open_camera(defaults().with_overrides(QUICK), servo)
    yield servo, camera
    servo.close()


def _runner(tmp_path, rig, **kwargs) -> SessionRunner:
    servo, camera = rig
    kwargs.setdefault("settle_s", 0.0)
    kwargs.setdefault("min_free_mb", 1.0)
    return SessionRunner(tmp_path / "data", kwargs.pop("camera", camera), servo, **kwargs)


def _manifest(folder: Path) -> list[dict]:
    text = (folder / MANIFEST_FILE).read_text()
    return [json.loads(line) for line in text.splitlines()]


def _assert_whole(folder: Path, point: str, iterations) -> None:
    """Every listed frame's TIFF, DNG and sidecar open and agree; nothing half-written remains."""
    for i in iterations:
        stem = folder / f"VLP_{point}_{i}"
        assert tifffile.imread(f"{stem}.tiff").shape == (308, 410, 3)
        with rawpy.imread(f"{stem}.dng") as raw:
            assert raw.raw_image_visible.shape == (308, 410)
        assert json.loads(Path(f"{stem}.json").read_text())["iteration"] == i
    assert not list(folder.glob(".*.tmp"))


def test_validate_request_explains_bad_entries():
    assert validate_request(" 06 ", "2") == ("6", 2.0)
    assert validate_request(17, 2.5) == ("17", 2.5)
    for point, step, message in [("", "2", "enter the point number"), ("six", "2", "whole number"),
                                 ("6", "", "enter the step"), ("6", "x", "number of degrees"),
                                 ("6", "0", "more than 0°"), ("6", "-3", "more than 0°"),
                                 ("6", "321", "at most 320°"), ("6", "nan", "more than 0°"), ("-1", "2", "between 0")]:
        with pytest.raises(ValueError, match=message):
            validate_request(point, step)


def test_a_full_turn_is_161_images_for_2_degrees_from_the_lower_limit():
    angles = plan_angles(2.0, (-159.575, 159.25))        # the DRS-0101's factory limits
    assert len(angles) == 161 and angles[0] == -159.575 and angles[1] == pytest.approx(-157.575)
    assert angles[-1] == 159.25                           # 160.425 clamped to the limit
    with pytest.raises(SessionError, match="too little for a 320° turn"):
        plan_angles(2.0, (-90, 90))


@pytest.mark.slow
def test_a_session_writes_every_frame_with_sidecar_and_manifest(tmp_path, rig):
    updates = []
    runner = _runner(tmp_path, rig, on_update=updates.append)
    folder = runner.start("6", 80)
    assert runner.wait(60) and runner.state == SessionState.DONE and runner.reason == ""
    assert runner.progress == (5, 5)
    entries = _manifest(folder)
    assert [e["iteration"] for e in entries] == [1, 2, 3, 4, 5]
    _assert_whole(folder, "6", range(1, 6))
    lower, upper = rig[0].limits_deg
    for i in range(1, 6):
        side = json.loads((folder / f"VLP_6_{i}.json").read_text())
        assert side["point"] == "6" and side["total"] == 5 and side["software"].startswith("vlp-rig ")
        assert side["servo_commanded_deg"] == pytest.approx(min(lower + (i - 1) * 80, upper), abs=1e-3)
        assert abs(side["servo_measured_deg"] - side["servo_commanded_deg"]) <= ARRIVAL_DEG      # within the servo's own in-position margin
        assert side["exposure_us"] and side["analogue_gain"] == 1.0 and side["sensor_timestamp_ns"] > 0
        assert side["camera"] == "imx219 (simulated)" and "pose" not in side
        # Physically coupled: the rendered pose is the measured servo angle.
        rendered = Pose.from_json(side["sim_truth"]["pose"])
        assert rendered.angle_to(Pose.upward(rendered.position, side["servo_measured_deg"])) < 1e-3
    assert json.loads((folder / SESSION_FILE).read_text())["state"] == "done"
    assert [u.state for u in updates][0] == SessionState.RUNNING and updates[-1].state == SessionState.DONE
    assert [u.iteration for u in updates if u.last_file][-1] == 5 and updates[-1].last_file == "VLP_6_5.tiff"
    assert runner.pending() is None


@pytest.mark.slow
def test_stop_finishes_the_frame_in_hand_and_resume_completes_without_duplicates(tmp_path, rig):
    runner = _runner(tmp_path, rig)
    runner.on_update = lambda u: runner.stop() if u.iteration == 2 else None
    folder = runner.start("7", 40)
    assert runner.wait(60) and runner.state == SessionState.STANDBY and runner.reason == ""
    done, total = runner.progress
    assert 2 <= done < total == 9
    pending = runner.pending()
    assert pending.folder == folder and pending.state == "stopped" and pending.done == done
    before = {p.name: p.stat().st_mtime_ns for p in folder.glob("VLP_7_*")}
    assert before
    runner.on_update = None
    assert runner.resume() == folder
    assert runner.wait(60) and runner.state == SessionState.DONE
    assert [e["iteration"] for e in _manifest(folder)] == list(range(1, 10))
    _assert_whole(folder, "7", range(1, 10))
    assert all(folder.joinpath(n).stat().st_mtime_ns == t for n, t in before.items()), "a frame was rewritten"


def test_a_servo_fault_stops_the_session_with_the_fault_named(tmp_path, rig):
    servo, _ = rig
    runner = _runner(tmp_path, rig)
    runner.on_update = lambda u: servo.twin.inject_fault("overload") if u.iteration == 2 else None
    folder = runner.start("8", 40)
    assert runner.wait(60) and runner.state == SessionState.ERROR
    assert "servo fault (overload)" in runner.reason and "of 9" in runner.reason
    written = [e["iteration"] for e in _manifest(folder)]
    assert written == list(range(1, len(written) + 1)) and 2 <= len(written) < 9
    _assert_whole(folder, "8", written)
    session = json.loads((folder / SESSION_FILE).read_text())
    assert session["state"] == "error" and "overload" in session["reason"]
    assert runner.last_update.reason == runner.reason and runner.last_update.state == SessionState.ERROR
    assert runner.pending().state == "error"


class _FailingCamera:
    """The sim camera until its n-th capture, which fails as a camera does."""

    def __init__(self, camera, fail_at: int):
        self.camera, self.fail_at, self.count = camera, fail_at, 0

    def info(self):
        return self.camera.info()

    def capture(self):
        self.count += 1
        if self.count == self.fail_at:
            raise CameraError("no frame from the camera within 5 s")
        return self.camera.capture()


def test_a_camera_error_stops_the_session_keeping_what_was_written(tmp_path, rig):
    runner = _runner(tmp_path, rig, camera=_FailingCamera(rig[1], fail_at=3))
    folder = runner.start("9", 80)
    assert runner.wait(60) and runner.state == SessionState.ERROR
    assert runner.reason == "camera error at image 3 of 5: no frame from the camera within 5 s"
    assert [e["iteration"] for e in _manifest(folder)] == [1, 2]
    _assert_whole(folder, "9", [1, 2])
    assert not (folder / "VLP_9_3.tiff").exists()


def test_a_full_disk_is_checked_before_each_frame(tmp_path, rig, monkeypatch):
    import shutil

    real, calls = shutil.disk_usage, []

    def usage(path):
        calls.append(path)
        total, used, free = real(path)
        return shutil._ntuple_diskusage(total, used, free if len(calls) <= 2 else 50_000_000)

    monkeypatch.setattr(shutil, "disk_usage", usage)
    runner = _runner(tmp_path, rig, min_free_mb=200)
    folder = runner.start("11", 80)
    assert runner.wait(60) and runner.state == SessionState.ERROR
    assert runner.reason.startswith("disk full: 50 MB free in ") and "200 MB needed for image 3 of 5" in runner.reason
    assert [e["iteration"] for e in _manifest(folder)] == [1, 2]
    _assert_whole(folder, "11", [1, 2])


@pytest.mark.slow
def test_a_disk_that_fills_while_writing(tmp_path, rig, monkeypatch):
    import rig.capture.files as files

    real = files.atomic_write

    def atomic_write(path, data):
        if path.name == "VLP_12_3.tiff":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data)

    monkeypatch.setattr(files, "atomic_write", atomic_write)
    runner = _runner(tmp_path, rig)
    folder = runner.start("12", 80)
    assert runner.wait(60) and runner.state == SessionState.ERROR
    assert runner.reason == "disk full while writing VLP_12_3: No space left on device"
    assert [e["iteration"] for e in _manifest(folder)] == [1, 2]
    _assert_whole(folder, "12", [1, 2])


@pytest.mark.slow
def test_resume_redoes_frames_without_a_manifest_line_and_cuts_a_torn_one(tmp_path, rig):
    runner = _runner(tmp_path, rig)
    folder = runner.start("13", 80)
    assert runner.wait(60) and runner.state == SessionState.DONE
    # A power cut: frames 4 and 5 are on disk but only 1-3 have whole lines; line 4 is torn.
    lines = (folder / MANIFEST_FILE).read_text().splitlines(keepends=True)
    (folder / MANIFEST_FILE).write_text("".join(lines[:3]) + lines[3][:25])
    (folder / ".VLP_13_5.tiff.tmp").write_bytes(b"half a frame")
    (folder / "VLP_13_5.tiff").write_bytes(b"truncated")
    session = json.loads((folder / SESSION_FILE).read_text())
    (folder / SESSION_FILE).write_text(json.dumps({**session, "state": "running"}))
    pending = runner.pending()
    assert (pending.done, pending.total, pending.state) == (3, 5, "running")
    kept = {p.name: p.stat().st_mtime_ns for p in folder.glob("VLP_13_[123].*")}
    runner.resume()
    assert runner.wait(60) and runner.state == SessionState.DONE
    assert [e["iteration"] for e in _manifest(folder)] == [1, 2, 3, 4, 5]
    _assert_whole(folder, "13", range(1, 6))
    assert {p.name: p.stat().st_mtime_ns for p in folder.glob("VLP_13_[123].*")} == kept


@pytest.mark.slow
def test_one_session_at_a_time_and_a_new_one_abandons_the_unfinished(tmp_path, rig):
    runner = _runner(tmp_path, rig)
    gate = threading.Event()
    runner.on_update = lambda u: gate.wait(10) if u.iteration == 1 else None
    first = runner.start("14", 40)
    with pytest.raises(SessionError, match="already running"):
        runner.start("14", 40)
    runner.stop()
    gate.set()
    assert runner.wait(60) and runner.pending().folder == first
    runner.on_update = None
    second = runner.start("14", 160)
    assert runner.wait(60) and runner.state == SessionState.DONE and second != first
    assert json.loads((first / SESSION_FILE).read_text())["state"] == "abandoned"
    assert runner.pending() is None
    with pytest.raises(SessionError, match="no unfinished session"):
        runner.resume()


class _Locator:
    """Stands in for rig.vision.Locator: reports the pose the simulator rendered."""

    def __init__(self):
        self.calls = []

    def locate_bayer(self, bayer, pattern, black_level):
        self.calls.append((bayer.shape, pattern, black_level))
        outer = self

        class Result:
            ok = True
            position_m = [1.62, 1.01, 0.256]
            rpy_deg = [0.0, 0.0, float(len(outer.calls))]

            def to_json(self, name):
                return {"image": name, "ok": True, "position_m": self.position_m, "rpy_deg": self.rpy_deg}
        return Result()


@pytest.mark.slow
def test_positioning_puts_the_pose_in_the_sidecar_and_the_update(tmp_path, rig):
    locator, updates = _Locator(), []
    runner = _runner(tmp_path, rig, locator=locator, on_update=updates.append)
    folder = runner.start("16", 160)
    assert runner.wait(60) and runner.state == SessionState.DONE
    assert locator.calls == [((308, 410), "BGGR", 64)] * 3
    side = json.loads((folder / "VLP_16_2.json").read_text())
    assert side["pose"] == {"image": "VLP_16_2.tiff", "ok": True, "position_m": [1.62, 1.01, 0.256],
                            "rpy_deg": [0.0, 0.0, 2.0]}
    assert updates[-1].pose["rpy_deg"] == [0.0, 0.0, 3.0]


# --- kill -9 mid-session, then resume in another process -------------------------------------------

_CHILD = textwrap.dedent("""
    import sys, time
    from rig.capture.session import SessionRunner
    from rig.config import defaults
    from rig.wiring import open_camera
    from rig.devices.servo import open_servo
    servo = open_servo(backend="sim", settle_s=0.0, reply_timeout_s=1.0)
    camera = open_camera(defaults().with_overrides({"sim": {"binning": 8}}), servo)
    runner = SessionRunner(sys.argv[1], camera, servo, settle_s=0.0, min_free_mb=1.0)
    print(runner.start("6", 40), flush=True)
    runner.wait()
    time.sleep(60)
""")


@pytest.mark.slow
@pytest.mark.parametrize("kill_after_lines, extra_delay_s", [(2, 0.0), (4, 0.13)])
def test_kill_9_mid_session_then_resume_loses_and_duplicates_nothing(tmp_path, kill_after_lines, extra_delay_s):
    data = tmp_path / "data"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(data)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        folder = Path(child.stdout.readline().strip())
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            manifest = folder / MANIFEST_FILE
            if manifest.exists() and manifest.read_text().count("\n") >= kill_after_lines:
                break
            time.sleep(0.005)
        time.sleep(extra_delay_s)
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(10)
    survivors = {e["iteration"]: e for e in _manifest(folder)}
    assert kill_after_lines <= len(survivors) < 9, "the kill must land mid-session"
    before = {name: folder.joinpath(name).stat().st_mtime_ns for e in survivors.values() for name in e["files"]}

    servo = open_servo(**SIM_SERVO)
    try:
        runner = SessionRunner(data, open_camera(defaults().with_overrides(QUICK), servo), servo,
                               settle_s=0.0, min_free_mb=1.0)
        pending = runner.pending()
        assert pending.folder == folder and pending.state == "running" and pending.done == len(survivors)
        runner.resume()
        assert runner.wait(60) and runner.state == SessionState.DONE, runner.reason
    finally:
        servo.close()
    iterations = [e["iteration"] for e in _manifest(folder)]
    assert iterations == list(range(1, 10)), "every frame exactly once, in order"
    _assert_whole(folder, "6", range(1, 10))
    assert {n: folder.joinpath(n).stat().st_mtime_ns for n in before} == before, "a finished frame was rewritten"
    assert sorted(p.name for p in folder.glob("VLP_6_*.tiff")) == sorted(f"VLP_6_{i}.tiff" for i in range(1, 10))


@pytest.mark.slow
def test_session_command_runs_a_turn_and_reports_the_time_per_image(tmp_path, capsys):
    from rig.cli import main

    args = ["session", "--sim", "--point", "18", "--step", "160", "--data", str(tmp_path), "--binning", "8"]
    assert main(args + ["--settle", "0"]) == 0
    out = capsys.readouterr()
    assert out.out.startswith("done: 3 of 3 images in ") and "time per image" in out.out
    assert "3/3 VLP_18_3.tiff" in out.err
    (folder,) = tmp_path.glob("point_18_*")
    _assert_whole(folder, "18", [1, 2, 3])
    assert main(["session", "--sim", "--point", "18", "--step", "0", "--data", str(tmp_path)]) == 2
    assert "the step must be more than 0°" in capsys.readouterr().err


@pytest.mark.slow
def test_parallel_savers_record_frames_in_capture_order(tmp_path, rig, monkeypatch):
    import rig.capture.session as session

    real, finished, second_saved = session.encode_frame, [], threading.Event()

    def encode_frame(frame, description=""):
        if description.endswith("VLP_19_1"):
            second_saved.wait(30)             # the first frame is the slowest to save
        encoded = real(frame, description)
        finished.append(description.rsplit("_", 1)[1])
        if description.endswith("VLP_19_2"):
            second_saved.set()
        return encoded

    monkeypatch.setattr(session, "encode_frame", encode_frame)
    runner = _runner(tmp_path, rig, save_workers=3)
    folder = runner.start("19", 160)
    assert runner.wait(60) and runner.state == SessionState.DONE
    assert finished[0] != "1", "the test needs a later frame to finish saving first"
    assert [e["iteration"] for e in _manifest(folder)] == [1, 2, 3]
    _assert_whole(folder, "19", [1, 2, 3])


@pytest.mark.slow
def test_positioning_on_locates_every_frame_with_the_real_pipeline(tmp_path, rig):
    import numpy as np
    from rig.wiring import locator_from_config

    servo, _ = rig
    cfg = defaults().with_overrides({"sim": {"binning": 4}, "positioning": {"enabled": True}})
    updates = []
    runner = SessionRunner(tmp_path, open_camera(cfg, servo), servo, settle_s=0.0, min_free_mb=1.0,
                           locator=locator_from_config(cfg), on_update=updates.append)
    folder = runner.start("17", 160)
    assert runner.wait(60) and runner.state == SessionState.DONE
    for i in (1, 2, 3):
        side = json.loads((folder / f"VLP_17_{i}.json").read_text())
        assert side["pose"]["ok"] and side["pose"]["image"] == f"VLP_17_{i}.tiff"
        error = np.linalg.norm(np.subtract(side["pose"]["position_m"], side["sim_truth"]["pose"]["position_m"]))
        assert error < 0.03, f"image {i}: {error * 100:.1f} cm off"
    assert updates[-1].pose["ok"] and len(updates[-1].pose["leds"]) >= 3


def test_positioning_off_means_no_locator():
    from rig.wiring import locator_from_config

    assert locator_from_config(defaults()) is None


def test_resuming_a_folder_that_is_not_a_session_says_so(tmp_path, rig):
    runner = _runner(tmp_path, rig)
    with pytest.raises(SessionError, match="cannot resume the session in .*nowhere"):
        runner.resume(tmp_path / "nowhere")


def test_an_unexpected_servo_failure_still_ends_in_error(tmp_path, rig):
    servo, camera = rig

    class BrokenServo:
        limits_deg = servo.limits_deg

        def move_to(self, angle, timeout_s=None):
            raise ZeroDivisionError("a bug in a backend")

    runner = SessionRunner(tmp_path, camera, BrokenServo(), settle_s=0.0, min_free_mb=1.0)
    runner.start("9", 160)
    assert runner.wait(10) and runner.state == SessionState.ERROR
    assert runner.reason == "servo error moving to -159.575° for image 1 of 3: ZeroDivisionError: a bug in a backend"


@pytest.mark.parametrize("step", ["1e-6", "0.001", "0.09"])
def test_a_step_below_the_config_bound_is_refused_before_any_plan(step):
    with pytest.raises(ValueError, match=r"at least 0.1° \(\[capture\] step_deg's bound; at most 3201 images"):
        validate_request("6", step)


def test_a_plan_is_never_built_eagerly():
    import tracemalloc
    tracemalloc.start()
    try:
        with pytest.raises(SessionError, match="at most 3201"):
            plan_angles(1e-6, (-159.575, 159.25))         # was a 320-million-angle list (2.1 GB)
        plan = plan_angles(0.1, (-159.575, 159.25))
        assert len(plan) == 3201 and plan[-1] == 159.25
        assert tracemalloc.get_traced_memory()[1] < 64 * 1024
    finally:
        tracemalloc.stop()


def test_a_huge_entry_is_echoed_short():
    with pytest.raises(ValueError) as err:
        validate_request("9" * 5000, "2")
    assert len(str(err.value)) < 100


# --- the simulated rig stands at the floor point typed ---------------------------------------

def _true_position(folder: Path, stem: str) -> list[float]:
    return json.loads((folder / f"{stem}.json").read_text())["sim_truth"]["pose"]["position_m"]


@pytest.mark.slow
def test_a_simulated_session_renders_at_the_floor_point_typed(tmp_path, capsys):
    """`session --sim --point 13`: frames named VLP_13_* show the room from point 13."""
    from rig.cli import main
    from rig.model.points import THESIS_POINTS

    args = ["session", "--sim", "--point", "13", "--step", "320", "--data", str(tmp_path), "--binning", "8"]
    assert main(args + ["--settle", "0", "--no-dng"]) == 0
    (folder,) = tmp_path.glob("point_13_*")
    x, y, z = THESIS_POINTS["13"]
    assert _true_position(folder, "VLP_13_1") == pytest.approx([x, y, z + 0.256], abs=1e-9)


def test_a_user_points_table_places_the_simulated_rig_and_an_unknown_point_is_refused(tmp_path):
    points = tmp_path / "points.json"
    points.write_text(json.dumps({"21": [0.5, 0.75, 0.1]}))
    cfg = defaults().with_overrides({**QUICK, "sim": {"binning": 8, "points": str(points), "height_m": 0.3}})
    servo = open_servo(**SIM_SERVO)
    try:
        camera = open_camera(cfg, servo)
        runner = SessionRunner(tmp_path / "data", camera, servo, settle_s=0.0, min_free_mb=1.0,
                               place_rig=camera.stand_at)
        with pytest.raises(SessionError, match="cannot stand at floor point 42.*points table"):
            runner.start("42", 320)
        assert not list((tmp_path / "data").glob("point_42_*"))
    finally:
        servo.close()
    camera = open_camera(cfg)
    camera.stand_at("21")
    assert camera.capture().metadata["SimPose"]["position_m"] == pytest.approx([0.5, 0.75, 0.4])


@pytest.mark.slow
def test_session_stopped_by_ctrl_c_exits_non_zero_and_says_how_to_resume(tmp_path):
    data = tmp_path / "data"
    child = subprocess.Popen([sys.executable, "-m", "rig", "session", "--sim", "--point", "6", "--step", "2",
                              "--binning", "8", "--no-dng", "--settle", "0", "--data", str(data)],
                             cwd=REPO, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + 120
        while not list(data.glob("point_6_*/VLP_6_1.json")):
            assert time.monotonic() < deadline and child.poll() is None, "no image was taken"
            time.sleep(0.05)
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=60)
    finally:
        child.kill()
    assert child.returncode == 130
    assert f"resume it with: vlp-rig session --resume --data {data} --sim --binning 8 --no-dng" in err
    assert "Traceback" not in err
    (folder,) = data.glob("point_6_*")
    assert not list(folder.glob("VLP_6_*.dng"))


def test_the_sidecar_keeps_the_exposure_as_applied(tmp_path, rig):
    """The simulated sensor applies 4 rows of 18.904 µs: 75.616 µs, not libcamera's whole 75."""
    runner = _runner(tmp_path, rig)
    folder = runner.start("6", 320)
    assert runner.wait(60) and runner.state == SessionState.DONE, runner.reason
    sidecar = json.loads((folder / "VLP_6_1.json").read_text())
    assert sidecar["exposure_us"] == pytest.approx(rig[1].exposure_us) and sidecar["exposure_us"] % 1 != 0
