"""The daemon in-process, with simulated servo and camera and the emulated touchscreen.

Each test acts as a person does (types on the screen, presses buttons, or uses `vlp-rig ctl`)
and checks what they would see: the screen's components, the ctl answer, the files on disk.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
import time
from pathlib import Path

import pytest

from rig.cli import main as cli_main
from rig.config import defaults
from rig.daemon import ctl
from rig.service import client as ctl_client
from rig.service import server as ctl_server
from rig.daemon.notify import Notifier
from rig.daemon.run import Daemon
from rig.service.poses import subscribe
from rig.wiring import open_rig_devices
from rig.devices.base import CameraError
from rig.errors import DeviceError


def rig_config(tmp_path: Path, **extra):
    overrides = {
        "capture": {"data_dir": str(tmp_path / "data"), "write_dng": False},
        "daemon": {"socket": str(tmp_path / "run" / "ctl.sock"), "device_retry_s": 0.2},
        "display": {"backend": "sim"},
        "servo": {"settle_s": 0.0},
        "sim": {"binning": 8},      # 410x308 frames: the session logic, not the pixels, is under test
    }
    for section, keys in extra.items():
        overrides.setdefault(section, {}).update(keys)
    return defaults().with_overrides(overrides)


class Rig:
    """A running daemon and the emulated screen in front of it."""

    def __init__(self, cfg, open_devices=None, notifier=None, ready=True, deadlines=None):
        self.daemon = Daemon(cfg, open_devices=open_devices, notifier=notifier or Notifier(None),
                             deadlines=deadlines)
        self.screen = self.daemon.display
        self.thread = threading.Thread(target=self.daemon.run, kwargs={"install_signals": False}, daemon=True)
        self.thread.start()
        assert self.daemon.started.wait(20), "daemon did not start"
        self.socket = cfg.daemon.socket
        if ready:   # the devices open in a worker; a person waits for "standby" on the screen
            self.wait_for(lambda s: s["reason"] != "opening the devices", timeout=30)

    def status(self) -> dict:
        return ctl_client.request(self.socket, {"cmd": "status"})["status"]

    def wait_for(self, predicate, timeout=60.0, what="condition") -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            status = self.status()
            if predicate(status):
                return status
            time.sleep(0.05)
        raise AssertionError(f"{what} not reached; status: {self.status()}")

    def shows(self, name, attr="txt"):
        return self.screen.shows(name, attr)

    def wait_screen(self, name, expected, attr="txt", timeout=30.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.shows(name, attr) == expected:
                return
            time.sleep(0.02)
        raise AssertionError(f"{name}.{attr} shows {self.shows(name, attr)!r}, not {expected!r}")

    def wait_page(self, page, timeout=30.0):
        self.screen.emulator.wait_for_page(page, timeout)

    def type_and_start(self, point, step):
        self.screen.enter("n_point", point)
        self.screen.enter("n_step", step)
        self.screen.press("b_start")

    def stop(self):
        self.daemon.request_stop()
        self.thread.join(60)
        assert not self.thread.is_alive()


@pytest.fixture
def rig(tmp_path):
    r = Rig(rig_config(tmp_path))
    yield r
    r.stop()


def manifest_iterations(data_dir: Path) -> list[int]:
    lines = []
    for manifest in data_dir.glob("point_*/manifest.jsonl"):
        lines += [json.loads(line)["iteration"] for line in manifest.read_text().splitlines() if line.strip()]
    return sorted(lines)


def on_screen(text: str, name: str) -> str:
    """`text` as component `name` shows it: degree signs spelled out, cut to its txt_maxl."""
    from rig.protocols.nextion import quote
    from rig.protocols.nextion_spec import GUI
    literal = quote(text.replace("°", " deg"), GUI.component(name).txt_maxl)
    return literal[1:-1].replace('\\"', '"')


def assert_screen_accepted_everything(screen):
    emu = screen.emulator
    assert [e for e in emu.errors if e[0]] == []
    assert [p for p in (screen.spec.check_instruction(c) for c in emu.commands) if p] == []


@pytest.mark.slow
def test_touches_drive_a_whole_session(rig, tmp_path):
    rig.wait_screen("main.t_status", "standby")
    rig.type_and_start(6, 40)
    status = rig.wait_for(lambda s: s["state"] == "done", what="session done")
    assert (status["done"], status["total"], status["point"]) == (9, 9, "6")
    rig.wait_screen("main.t_msg", "done: 9 images")    # the driver writes the message after the rest
    assert rig.shows("main.t_status") == "done"
    assert rig.shows("main.n_image", "val") == 9 and rig.shows("main.n_total", "val") == 9
    assert rig.shows("main.j_progress", "val") == 100
    folder = Path(status["folder"])
    assert sorted(p.name for p in folder.glob("*.tiff")) == sorted(f"VLP_6_{i}.tiff" for i in range(1, 10))
    assert manifest_iterations(tmp_path / "data") == list(range(1, 10))
    assert_screen_accepted_everything(rig.screen)


def test_the_daemon_logs_one_line_per_image(rig, caplog):
    import logging

    caplog.set_level(logging.INFO, logger="rig.daemon")
    rig.wait_screen("main.t_status", "standby")
    rig.type_and_start(6, 160)
    rig.wait_for(lambda s: s["state"] == "done", what="session done")
    lines = [r.getMessage() for r in caplog.records if " image " in r.getMessage()]
    assert [line.split(" (")[0] for line in lines] == [f"point 6 image {i}/3 VLP_6_{i}.tiff" for i in (1, 2, 3)]


@pytest.mark.parametrize("point, step, message", [
    (0, 40, "enter the point number"),
    (6, 0, "the step must be more than 0° and at most 320°, not 0°"),
    (6, 400, "the step must be more than 0° and at most 320°, not 400°"),
    (6, "fast", "the step must be a number of degrees, not 'fast'"),
])
def test_bad_entries_give_a_message_and_change_nothing(rig, tmp_path, point, step, message):
    rig.type_and_start(point, step)
    rig.wait_screen("main.t_msg", on_screen(message, "main.t_msg"))
    status = rig.status()
    assert status["state"] == "standby" and status["message"] == message
    assert rig.shows("main.t_status") == "standby"
    assert not list((tmp_path / "data").glob("point_*"))


@pytest.mark.slow
def test_ctl_requests_are_validated_like_the_screen(rig, tmp_path, capsys):
    code = cli_main(["ctl", "--socket", rig.socket, "start", "--point", "six", "--step", "40"])
    assert code == 1
    assert "the point must be a whole number, not 'six'" in capsys.readouterr().err
    assert rig.status()["state"] == "standby" and not list((tmp_path / "data").glob("point_*"))
    assert cli_main(["ctl", "--socket", rig.socket, "start", "--point", "7", "--step", "160"]) == 0
    rig.wait_for(lambda s: s["state"] == "done" and s["total"] == 3)
    capsys.readouterr()
    assert cli_main(["ctl", "--socket", rig.socket, "status"]) == 0
    assert "state: done" in capsys.readouterr().out
    answer = ctl_client.request(rig.socket, {"cmd": "reboot"})
    assert not answer["ok"] and "unknown request" in answer["error"]


@pytest.mark.slow
def test_ctl_start_answers_with_the_session_it_started_and_status_json_after_the_action(rig, tmp_path, capsys):
    assert cli_main(["ctl", "--socket", rig.socket, "start", "--point", "7", "--step", "160"]) == 0
    rig.wait_for(lambda s: s["state"] == "done" and s["point"] == "7")
    capsys.readouterr()
    assert cli_main(["ctl", "--socket", rig.socket, "start", "--point", "8", "--step", "160", "--json"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["status"]["point"] == "8" and "point_8_" in answer["status"]["folder"]
    assert answer["status"]["message"].startswith("started point 8")
    rig.wait_for(lambda s: s["state"] == "done" and s["point"] == "8")
    capsys.readouterr()
    assert cli_main(["ctl", "--socket", rig.socket, "status", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"]["state"] == "done"
    # the simulated rig stood at point 8 of the thesis grid for them
    from rig.model.points import THESIS_POINTS
    sidecar = json.loads((Path(answer["status"]["folder"]) / "VLP_8_1.json").read_text())
    x, y, z = THESIS_POINTS["8"]
    assert sidecar["sim_truth"]["pose"]["position_m"] == pytest.approx([x, y, z + 0.256])


@pytest.mark.slow
def test_stop_keeps_what_was_written_and_start_again_resumes(rig, tmp_path):
    rig.type_and_start(7, 20)        # 17 images
    rig.wait_for(lambda s: s["done"] >= 2)
    rig.screen.press("b_stop")
    status = rig.wait_for(lambda s: s["state"] == "standby" and s["total"] == 17)
    written = manifest_iterations(tmp_path / "data")
    assert written == list(range(1, len(written) + 1)) and len(written) < 17
    assert status["pending"]["done"] == len(written)
    rig.wait_screen("main.t_msg", f"stopped after image {len(written)}")
    rig.type_and_start(7, 20)        # the same point and step: carry on, not from scratch
    rig.wait_screen("main.t_msg", f"resumed point 7 at image {len(written) + 1} of 17")
    rig.wait_for(lambda s: s["state"] == "done")
    assert manifest_iterations(tmp_path / "data") == list(range(1, 18))
    assert len(list((tmp_path / "data").glob("point_*"))) == 1


class FlakyCamera:
    """Wraps a camera; from capture `fail_at` on, fails as an unplugged camera does, and calls
    `on_capture(n)` after the n-th frame."""

    def __init__(self, camera, fail_at: int, on_capture=None):
        self.camera, self.fail_at, self.count, self.on_capture = camera, fail_at, 0, on_capture

    def capture(self):
        self.count += 1
        if self.count >= self.fail_at:
            raise CameraError("camera not found (unplugged?)")
        frame = self.camera.capture()
        if self.on_capture:
            self.on_capture(self.count)   # after the frame: what happens next hits the next image
        return frame

    def __getattr__(self, name):
        return getattr(self.camera, name)


@pytest.mark.slow
def test_camera_unplugged_mid_session_is_an_error_on_screen_and_in_ctl(tmp_path):
    opened = []

    def devices(cfg):
        servo, camera, locator = open_rig_devices(cfg)
        opened.append(servo)
        return servo, FlakyCamera(camera, fail_at=3) if len(opened) == 1 else camera, locator

    rig = Rig(rig_config(tmp_path), open_devices=devices)
    try:
        rig.type_and_start(6, 40)
        status = rig.wait_for(lambda s: s["state"] == "error")
        assert status["reason"] == "camera error at image 3 of 9: camera not found (unplugged?)"
        rig.wait_screen("fault.t_reason", on_screen(status["reason"], "fault.t_reason"))
        rig.wait_page("fault")
        assert rig.shows("main.t_status") == on_screen("error: " + status["reason"], "main.t_status")
        assert manifest_iterations(tmp_path / "data") == [1, 2]   # everything written stays
        rig.screen.press("b_ok", page="fault")
        rig.wait_for(lambda s: s["state"] == "standby")
        rig.wait_page("main")
        rig.type_and_start(6, 40)    # freshly opened devices: the session carries on
        rig.wait_for(lambda s: s["state"] == "done")
        assert manifest_iterations(tmp_path / "data") == list(range(1, 10))
    finally:
        rig.stop()


@pytest.mark.slow
def test_servo_fault_mid_session_is_an_error_with_its_name(tmp_path):
    def devices(cfg):
        servo, camera, locator = open_rig_devices(cfg)
        inject = lambda n: servo.twin.inject_fault("overload") if n == 2 else None  # noqa: E731
        return servo, FlakyCamera(camera, fail_at=10**6, on_capture=inject), locator

    rig = Rig(rig_config(tmp_path), open_devices=devices)
    try:
        rig.type_and_start(6, 40)
        status = rig.wait_for(lambda s: s["state"] == "error")
        assert "servo fault" in status["reason"] and "overload" in status["reason"]
        assert "for image 3 of 9" in status["reason"]
        rig.wait_screen("fault.t_reason", on_screen(status["reason"], "fault.t_reason"))
        assert manifest_iterations(tmp_path / "data") == [1, 2]
    finally:
        rig.stop()


@pytest.mark.slow
def test_servo_that_stops_answering_is_an_error(tmp_path):
    def devices(cfg):
        servo, camera, locator = open_rig_devices(cfg)

        def cut_wire(n):
            if n == 1:
                servo.twin.muted = True
        return servo, FlakyCamera(camera, fail_at=10**6, on_capture=cut_wire), locator

    rig = Rig(rig_config(tmp_path, servo={"timeout_s": 2.0}), open_devices=devices)
    try:
        rig.type_and_start(6, 40)
        status = rig.wait_for(lambda s: s["state"] == "error", timeout=60)
        assert "servo" in status["reason"] and "image 2 of 9" in status["reason"]
        rig.wait_screen("main.t_status", on_screen("error: " + status["reason"], "main.t_status"))
        rig.wait_screen("fault.t_reason", on_screen(status["reason"], "fault.t_reason"))
    finally:
        rig.stop()


@pytest.mark.slow
def test_a_missing_device_at_start_is_a_named_error_until_it_appears(tmp_path):
    attempts = []
    plugged = threading.Event()

    def devices(cfg):
        attempts.append(time.monotonic())
        if not plugged.is_set():
            raise DeviceError("servo: cannot open /dev/ttyACM0: No such file or directory")
        return open_rig_devices(cfg)

    rig = Rig(rig_config(tmp_path), open_devices=devices, ready=False)
    try:
        status = rig.wait_for(lambda s: s["state"] == "error")
        assert status["reason"] == "servo: cannot open /dev/ttyACM0: No such file or directory"
        rig.wait_screen("fault.t_reason", on_screen(status["reason"], "fault.t_reason"))
        answer = ctl_client.request(rig.socket, {"cmd": "start", "point": "6", "step": "40"})
        assert not answer["ok"] and answer["error"] == f"the rig is not ready: {status['reason']}"
        rig.wait_for(lambda s: len(attempts) >= 3 and s["state"] == "error")   # retried, still missing
        plugged.set()
        rig.wait_for(lambda s: s["state"] == "standby" and s["reason"] == "")  # and it is back
        rig.wait_page("main")
        assert ctl_client.request(rig.socket, {"cmd": "start", "point": "6", "step": "160"})["ok"]
    finally:
        rig.stop()


def test_a_full_disk_stops_the_session_with_the_reason(tmp_path):
    rig = Rig(rig_config(tmp_path, capture={"min_free_mb": 9e6}))
    try:
        rig.type_and_start(6, 40)
        status = rig.wait_for(lambda s: s["state"] == "error")
        assert status["reason"].startswith("disk full:") and "needed for image 1 of 9" in status["reason"]
        rig.wait_screen("fault.t_reason", on_screen(status["reason"], "fault.t_reason"))
    finally:
        rig.stop()


@pytest.mark.slow
def test_stop_signal_finishes_the_image_and_the_restart_resumes(tmp_path):
    cfg = rig_config(tmp_path)
    first = Rig(cfg)
    first.type_and_start(6, 40)
    first.wait_for(lambda s: s["done"] >= 2)
    first.stop()                                   # as SIGTERM does
    written = manifest_iterations(tmp_path / "data")
    assert 2 <= len(written) < 9 and written == list(range(1, len(written) + 1))
    folder = next((tmp_path / "data").glob("point_*"))
    assert {p.stem for p in folder.glob("VLP_*.tiff")} == {f"VLP_6_{i}" for i in written}
    second = Rig(cfg)                              # systemd starts it again
    try:
        second.wait_for(lambda s: s["state"] == "done")
        assert manifest_iterations(tmp_path / "data") == list(range(1, 10))
        assert len(list(folder.glob("VLP_*.tiff"))) == 9
    finally:
        second.stop()


def test_socket_keeps_other_users_out(rig, tmp_path):
    path = Path(rig.socket)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    if os.geteuid() != 0:
        pytest.skip("checking another user's access needs root to become that user")
    pid = os.fork()
    if pid == 0:   # the child becomes nobody and tries to connect
        code = 1
        try:
            os.setgid(65534)
            os.setuid(65534)
            s = socket.socket(socket.AF_UNIX)
            try:
                s.connect(str(path))
                code = 3
            except PermissionError:
                code = 0
        finally:
            os._exit(code)
    _, result = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(result) == 0, "another user could connect"


def test_socket_group_mode(tmp_path):
    import grp
    group = grp.getgrgid(os.getgid()).gr_name
    rig = Rig(rig_config(tmp_path, daemon={"socket_group": group}))
    try:
        path = Path(rig.socket)
        assert stat.S_IMODE(path.stat().st_mode) == 0o660 and path.stat().st_gid == os.getgid()
        assert stat.S_IMODE(path.parent.stat().st_mode) == 0o750
    finally:
        rig.stop()


def test_a_second_daemon_on_the_same_socket_is_refused(rig, tmp_path):
    from rig.errors import ConfigError
    with pytest.raises(ConfigError, match="another vlp-rig daemon is listening"):
        ctl_server.CtlServer(rig.socket, lambda r: {}).start()


def test_watchdog_ready_status_and_stopping_are_notified(tmp_path):
    path = tmp_path / "notify"
    sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sink.bind(str(path))
    sink.settimeout(10)
    try:
        notifier = Notifier.from_env({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"})
        rig = Rig(rig_config(tmp_path), notifier=notifier)
        got = []
        while sum(m == "WATCHDOG=1" for m in got) < 3:
            got.append(sink.recv(4096).decode())
        rig.stop()
        while "STOPPING=1" not in " ".join(got):
            got.append(sink.recv(4096).decode())
        assert got[0].startswith("READY=1\nSTATUS=")
        assert any(m.startswith("STATUS=standby") for m in got)
        assert got.index("WATCHDOG=1") > 0
    finally:
        sink.close()


@pytest.mark.slow
def test_a_missing_touchscreen_leaves_the_rig_usable_headless(tmp_path):
    """The display's port is absent: the daemon says so in ctl status and still takes requests."""
    from rig.daemon.run import Daemon
    cfg = rig_config(tmp_path, display={"backend": "nextion", "port": str(tmp_path / "ttyNONE")})
    daemon = Daemon(cfg, notifier=Notifier(None))
    thread = threading.Thread(target=daemon.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    try:
        assert daemon.started.wait(20)
        deadline = time.monotonic() + 20
        while True:
            status = ctl_client.request(cfg.daemon.socket, {"cmd": "status"})["status"]
            if status["display"]["last_error"] and status["reason"] != "opening the devices" or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert status["display"]["connected"] is False
        assert f"cannot reach the display at {tmp_path / 'ttyNONE'}" in status["display"]["last_error"]
        assert "display: nextion, not connected (cannot reach the display" in ctl.describe(status)
        assert ctl_client.request(cfg.daemon.socket, {"cmd": "start", "point": "8", "step": "160"})["ok"]
        deadline = time.monotonic() + 60
        while ctl_client.request(cfg.daemon.socket, {"cmd": "status"})["status"]["state"] != "done":
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        daemon.request_stop()
        thread.join(60)


# ---- the watchdog sees a stuck worker ---------------------------------------------------------

class PingCounter(Notifier):
    """systemd's side of the watchdog: counts the pings (every 0.1 s while the daemon is healthy)."""

    def __init__(self):
        super().__init__(None, watchdog_usec=200_000)
        self.pings = 0

    def watchdog(self) -> bool:
        self.pings += 1
        return True

    def wait_for_pings(self, more: int, timeout: float = 30.0) -> None:
        target = self.pings + more
        deadline = time.monotonic() + timeout
        while self.pings < target:
            assert time.monotonic() < deadline, "the watchdog is not pinged"
            time.sleep(0.02)

    def assert_silent(self, for_s: float = 1.0) -> None:
        before = self.pings
        time.sleep(for_s)               # ten ping intervals with no ping
        assert self.pings == before, "the watchdog is still pinged"


def wait_daemon_state(daemon, predicate, timeout=30.0):
    """The daemon's own state, read directly: with a stuck control socket ctl cannot ask."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = daemon.state()
        if predicate(*state):
            return state
        time.sleep(0.02)
    raise AssertionError(f"not reached; daemon state {daemon.state()}")


def test_a_hung_device_worker_is_a_named_fault_and_the_watchdog_stops(tmp_path):
    release = threading.Event()

    def devices(cfg):
        release.wait(60)               # a camera open that never returns (until released)
        return open_rig_devices(cfg)

    pings = PingCounter()
    rig = Rig(rig_config(tmp_path), open_devices=devices, notifier=pings, ready=False,
              deadlines={"devices": 0.5})
    try:
        status = rig.wait_for(lambda s: s["reason"].startswith("stuck:"))
        assert status["state"] == "error"
        assert "the device worker has made no progress for" in status["reason"]
        assert "(opening the devices)" in status["reason"]
        rig.wait_screen("fault.t_reason", on_screen(status["reason"], "fault.t_reason"))
        pings.assert_silent()
        release.set()                  # it comes back before systemd gives up: the fault clears
        rig.wait_for(lambda s: s["state"] == "standby" and s["reason"] == "")
        pings.wait_for_pings(3)
    finally:
        release.set()
        rig.stop()


class StuckLocator:
    """A positioning step that hangs inside a saver thread until released."""

    def __init__(self):
        self.release = threading.Event()

    def locate_bayer(self, *args):
        self.release.wait(60)
        raise RuntimeError("no pose")


def test_a_hung_saver_is_a_named_fault_and_the_watchdog_stops(tmp_path):
    locator = StuckLocator()

    def devices(cfg):
        servo, camera, _ = open_rig_devices(cfg)
        return servo, camera, locator

    pings = PingCounter()
    rig = Rig(rig_config(tmp_path), open_devices=devices, notifier=pings, deadlines={"save": 0.5})
    try:
        rig.type_and_start(6, 160)
        status = rig.wait_for(lambda s: s["reason"].startswith("stuck:"))
        assert "the session's saver has made no progress for" in status["reason"]
        assert "(saving VLP_6_1)" in status["reason"]
        pings.assert_silent()
        locator.release.set()
        rig.wait_for(lambda s: s["state"] == "done")
        pings.wait_for_pings(3)
        assert manifest_iterations(tmp_path / "data") == [1, 2, 3]
    finally:
        locator.release.set()
        rig.stop()


def test_a_stalled_control_socket_is_a_named_fault_and_the_watchdog_stops(tmp_path):
    pings = PingCounter()
    rig = Rig(rig_config(tmp_path), notifier=pings, deadlines={"control socket": 1.0})
    server = rig.daemon.ctl
    release = threading.Event()
    original = server._drop_idle
    server._drop_idle = lambda selector: (release.wait(60), original(selector))   # the loop hangs
    try:
        _, reason = wait_daemon_state(rig.daemon, lambda state, why: why.startswith("stuck:"))
        assert "the control socket's accepting thread has made no progress" in reason
        pings.assert_silent()
        release.set()
        wait_daemon_state(rig.daemon, lambda state, why: state == "standby")
        pings.wait_for_pings(3)
        assert rig.status()["state"] == "standby"
    finally:
        release.set()
        rig.stop()


def test_a_servo_port_that_disappears_mid_session_is_named_and_the_devices_are_retried(tmp_path, caplog):
    opened = []

    def devices(cfg):
        servo, camera, locator = open_rig_devices(cfg)
        opened.append(servo)
        if len(opened) == 1:           # the first servo's USB cable comes out after image 2
            unplug = lambda n: servo.twin.stop() if n == 2 else None  # noqa: E731
            return servo, FlakyCamera(camera, fail_at=10**6, on_capture=unplug), locator
        return servo, camera, locator

    rig = Rig(rig_config(tmp_path), open_devices=devices)
    try:
        rig.type_and_start(6, 40)
        status = rig.wait_for(lambda s: s["state"] == "error")
        assert "servo port simulated servo on /dev/" in status["reason"] and "disappeared" in status["reason"]
        assert "image 3 of 9" in status["reason"]
        assert not [r for r in caplog.records if r.exc_info], "a traceback in the log"
        rig.wait_for(lambda s: len(opened) >= 2 and s["reason"] != "opening the devices")
        rig.wait_page("fault")
        rig.screen.press("b_ok", page="fault")
        rig.wait_for(lambda s: s["state"] == "standby")
        rig.wait_page("main")
        rig.type_and_start(6, 40)      # reopened: the session carries on
        rig.wait_for(lambda s: s["state"] == "done")
        assert manifest_iterations(tmp_path / "data") == list(range(1, 10))
    finally:
        rig.stop()


def test_a_second_daemon_on_the_same_data_folder_is_refused_with_the_first_ones_pid(rig, tmp_path):
    from rig.capture.layout import FolderInUse
    other = rig_config(tmp_path, daemon={"socket": str(tmp_path / "other" / "ctl.sock")})
    with pytest.raises(FolderInUse, match=rf"data folder .* is in use by vlp-rig run \(PID {os.getpid()}\)"):
        Daemon(other, notifier=Notifier(None)).run(install_signals=False)
    assert rig.status()["state"] == "standby"


@pytest.mark.parametrize("step", ["1e-6", "0.001"])
def test_ctl_start_with_a_tiny_step_is_refused_at_once_and_plans_nothing(rig, tmp_path, step, capsys):
    code = cli_main(["ctl", "--socket", str(rig.socket), "start", "--point", "6", "--step", step])
    assert code == 1
    assert "refused: the step must be at least 0.1°" in capsys.readouterr().err
    assert not list((tmp_path / "data").glob("point_*"))          # no session folder, no plan
    assert rig.status()["state"] == "standby"


def test_a_deeply_nested_request_to_the_daemon_gets_an_error_answer(rig):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(20)
    sock.connect(str(rig.socket))
    try:
        sock.sendall(b'{"cmd": "start", "point": ' + b"[" * 1900 + b"]" * 1900 + b', "step": "2"}\n')
        answer = json.loads(sock.recv(65536))
    finally:
        sock.close()
    assert answer["ok"] is False and "nested deeper" in answer["error"]
    assert rig.status()["state"] == "standby"


@pytest.mark.slow
def test_socket_subscribers_get_each_located_image_of_a_session(tmp_path):
    r = Rig(rig_config(tmp_path, positioning={"enabled": True}, sim={"binning": 2}))
    try:
        received = []

        def read():
            for pose in subscribe(r.socket, timeout_s=120):
                received.append(pose)
                if len(received) == 3:
                    return
        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        deadline = time.monotonic() + 30
        while r.daemon.poses.subscribers == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert ctl_client.request(r.socket, {"cmd": "start", "point": "6", "step": "160"})["ok"]
        r.wait_for(lambda s: s["state"] == "done", timeout=300, what="session done")
        reader.join(60)
    finally:
        r.stop()
    assert [(p["source"], p["image"]) for p in received] == [("session", f"VLP_6_{i}.tiff") for i in (1, 2, 3)]
    assert all(p["ok"] and len(p["position_m"]) == 3 for p in received)


# --- a new user's first minutes: the rig opening, a Start meanwhile, poses that will not come -----

def _held_devices():
    """A device opener held until released: the rig stays "opening the devices" until then."""
    release = threading.Event()

    def devices(cfg):
        release.wait(60)
        return open_rig_devices(cfg)
    return devices, release


def test_the_screen_says_opening_devices_and_a_start_pressed_meanwhile_begins_when_ready(tmp_path):
    devices, release = _held_devices()
    rig = Rig(rig_config(tmp_path), open_devices=devices, ready=False)
    try:
        rig.wait_screen("main.t_status", "opening devices...")
        rig.type_and_start(6, 160)
        rig.wait_screen("main.t_msg", "opening devices...: point 6 starts when the rig is ready")
        assert rig.status()["state"] == "standby" and not list((tmp_path / "data").glob("point_*"))
        release.set()
        status = rig.wait_for(lambda s: s["state"] == "done", what="the waiting Start's session done")
        assert (status["point"], status["total"]) == ("6", 3)
    finally:
        release.set()
        rig.stop()


def test_a_start_waiting_for_devices_that_fail_says_why_it_did_not_begin(tmp_path):
    release = threading.Event()

    def devices(cfg):
        release.wait(60)
        raise DeviceError("servo: cannot open /dev/ttyACM0: No such file or directory")

    rig = Rig(rig_config(tmp_path, daemon={"device_retry_s": 30}), open_devices=devices, ready=False)
    try:
        rig.wait_screen("main.t_status", "opening devices...")
        rig.type_and_start(6, 40)
        rig.wait_for(lambda s: s["message"].startswith("opening devices...: point 6"), what="the Start kept")
        release.set()
        status = rig.wait_for(lambda s: s["message"].startswith("point 6 not started: "), what="why not")
        assert status["message"] == "point 6 not started: servo: cannot open /dev/ttyACM0: No such file or directory"
        assert status["state"] == "error" and not list((tmp_path / "data").glob("point_*"))
    finally:
        release.set()
        rig.stop()


def test_ctl_start_waits_while_the_rig_opens_its_devices(tmp_path, capsys):
    devices, release = _held_devices()
    rig = Rig(rig_config(tmp_path), open_devices=devices, ready=False)
    codes = []
    try:
        client = threading.Thread(target=lambda: codes.append(cli_main(
            ["ctl", "--socket", rig.socket, "start", "--point", "6", "--step", "160"])))
        client.start()
        rig.wait_for(lambda s: s["message"] == "the rig is not ready: opening the devices", what="a refused start")
        release.set()
        client.join(60)
        assert codes == [0]
        captured = capsys.readouterr()
        assert "vlp-rig ctl start: the rig is opening its devices; waiting up to 30 s (--wait)" in captured.err
        assert "state: running (point 6, step 160 deg)" in captured.out
        rig.wait_for(lambda s: s["state"] == "done", what="session done")
    finally:
        release.set()
        rig.stop()


def test_ctl_start_gives_up_after_its_wait_naming_why(tmp_path, capsys):
    devices, release = _held_devices()
    rig = Rig(rig_config(tmp_path), open_devices=devices, ready=False)
    try:
        started = time.monotonic()
        code = cli_main(["ctl", "--socket", rig.socket, "start", "--point", "6", "--step", "160", "--wait", "0.5"])
        assert code == 1 and 0.5 <= time.monotonic() - started < 10
        assert capsys.readouterr().err.splitlines()[-1] == (
            "vlp-rig ctl start: refused: the rig is not ready: opening the devices")
    finally:
        release.set()
        rig.stop()


def test_ctl_subscribe_to_a_daemon_that_does_not_locate_says_so_at_once(rig, capsys):
    started = time.monotonic()
    assert cli_main(["ctl", "--socket", rig.socket, "subscribe"]) == 1
    assert time.monotonic() - started < 10
    assert capsys.readouterr().err.strip() == (
        "vlp-rig ctl subscribe: no pose will come: positioning off ([positioning] enabled = false): frames are "
        "saved, not located; set enabled = true to see poses, and restart the daemon")
