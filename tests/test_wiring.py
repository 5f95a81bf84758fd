"""One wiring point: every command that runs sessions gets the same devices and session settings.

`[capture] save_workers` once reached `vlp-rig session` but not `vlp-rig run` or `vlp-rig demo`;
here each command runs on a config that asks for two savers, and the session it builds has two.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from rig import wiring
from rig.capture.session import SessionRunner
from rig.cli import main as cli_main
from rig.config import defaults
from rig.daemon.demo import demo_config
from rig.daemon.notify import Notifier
from rig.daemon.run import Daemon, config_for_run


@pytest.fixture
def runners(monkeypatch):
    """Every SessionRunner built while the test runs."""
    built: list[SessionRunner] = []
    original = SessionRunner.__init__

    def record(self, *args, **kwargs):
        original(self, *args, **kwargs)
        built.append(self)

    monkeypatch.setattr(SessionRunner, "__init__", record)
    return built


def _daemon_runner(cfg) -> SessionRunner:
    daemon = Daemon(cfg, notifier=Notifier(None))
    thread = threading.Thread(target=daemon.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 60
        while daemon.runner is None and time.monotonic() < deadline:
            assert not daemon.troubles, daemon.troubles
            time.sleep(0.05)
        assert daemon.runner is not None, "the daemon never opened its devices"
        return daemon.runner
    finally:
        daemon.request_stop()
        thread.join(60)


def _rig_toml(tmp_path: Path) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(f"""
[capture]
data_dir = "{tmp_path / 'data'}"
write_dng = false
save_workers = 2
[servo]
settle_s = 0.0
[sim]
binning = 8
[daemon]
socket = "{tmp_path / 'run' / 'ctl.sock'}"
device_retry_s = 0.2
""")
    return path


def test_vlp_rig_run_honours_save_workers(tmp_path):
    cfg = config_for_run(str(_rig_toml(tmp_path)), sim=True)
    runner = _daemon_runner(cfg)
    assert runner.save_workers == 2
    assert runner.settle_s == 0.0 and runner.write_dng is False
    assert runner.data_dir == tmp_path / "data"


def test_vlp_rig_demo_honours_save_workers(tmp_path):
    cfg = demo_config(tmp_path / "out", tmp_path / "ctl.sock", binning=8, write_dng=False, save_workers=2)
    assert _daemon_runner(cfg).save_workers == 2


@pytest.mark.slow
def test_vlp_rig_session_honours_save_workers(tmp_path, runners, capsys):
    assert cli_main(["session", "--config", str(_rig_toml(tmp_path)), "--point", "7", "--step", "160"]) == 0
    assert [r.save_workers for r in runners] == [2]
    assert sorted(p.name for p in (tmp_path / "data").glob("point_*/VLP_7_*.tiff")) == \
        ["VLP_7_1.tiff", "VLP_7_2.tiff", "VLP_7_3.tiff"]


def test_a_session_servo_leaves_settling_to_the_session_and_a_servo_by_hand_settles_itself():
    cfg = defaults().with_overrides({"servo": {"settle_s": 0.3}})
    with wiring.open_servo(cfg) as for_session:
        assert for_session.settle_s == 0.0
    with wiring.open_servo(cfg, for_session=False) as by_hand:
        assert by_hand.settle_s == 0.3


def test_binning_and_no_dng_exist_wherever_frames_are_made():
    """run, session, demo, simulate and camera capture all take --binning and --no-dng."""
    from rig.cli import build_parser

    for argv in (["run"], ["session"], ["demo", "--out", "x"], ["simulate", "--out", "x"], ["camera", "capture", "x"]):
        args = build_parser(argv).parse_args(argv + ["--binning", "4", "--no-dng"])
        assert args.binning == 4 and args.no_dng, argv
    cfg = config_for_run(None, sim=True, binning=4, no_dng=True)
    assert cfg.sim.binning == 4 and cfg.capture.write_dng is False
