"""rig.toml loading: defaults, validation, and errors that name the file and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig import config
from rig.errors import ConfigError


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def test_no_config_gives_the_simulated_thesis_rig():
    cfg = config.load(None)
    assert cfg.servo.backend == "sim" and cfg.camera.backend == "sim"
    room, camera = config.load_room_and_camera(cfg)
    assert len(room.leds) == 8
    assert (camera.width, camera.height) == (3280, 2464)


def test_every_section_is_declared_and_a_missing_key_is_an_attribute_error():
    cfg = config.load(None)
    assert set(config.SCHEMA) and set(config.Config.__annotations__) == set(config.SCHEMA)
    assert all(getattr(cfg, name).__dict__ for name in config.SCHEMA)
    with pytest.raises(AttributeError, match="no_such_key"):
        _ = cfg.camera.no_such_key
    assert getattr(cfg.camera, "no_such_key", "absent") == "absent"


def test_values_are_read_and_ints_become_floats(tmp_path):
    cfg = config.load(write(tmp_path, "[capture]\nstep_deg = 4\n[servo]\nbackend = 'herkulex-bridge'\n"))
    assert cfg.capture.step_deg == 4.0 and isinstance(cfg.capture.step_deg, float)
    assert cfg.servo.backend == "herkulex-bridge"
    assert cfg.servo.baudrate == 0 and cfg.servo.bridge_baudrate == 115200  # untouched keys keep their defaults


@pytest.mark.parametrize("text, words", [
    ("[servos]\nport = 'x'\n", ["rig.toml", "unknown section [servos]"]),
    ("[servo]\nspeed = 3\n", ["rig.toml", "[servo] speed", "unknown key"]),
    ("[servo]\nbaudrate = 'fast'\n", ["[servo] baudrate", "expected int"]),
    ("[capture]\nstep_deg = 400\n", ["[capture] step_deg", "outside", "°"]),
    ("[capture]\nstep_deg = -1\n", ["[capture] step_deg", "outside"]),
    ("[servo]\nbackend = 'stepper'\n", ["[servo] backend", "not one of", "herkulex-bridge"]),
    ("[positioning]\nenabled = 1\n", ["[positioning] enabled", "expected bool"]),
    ("[servo]\nid = true\n", ["[servo] id", "expected int"]),
    ("[sim]\nposition_m = [1, 2]\n", ["[sim] position_m", "3 numbers"]),
    ("[servo\n", ["rig.toml", "not valid TOML"]),
    ("[sim]\nposition_m = " + "[" * 5000 + "]" * 5000 + "\n", ["rig.toml", "nested more than 8 deep"]),
    ("[servo]\n" + "a." * 3000 + "b = 1\n", ["rig.toml", "nested more than 8 deep"]),
])
def test_bad_config_names_file_and_key(tmp_path, text, words):
    with pytest.raises(ConfigError) as err:
        config.load(write(tmp_path, text))
    for word in words:
        assert word in str(err.value)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        config.load(tmp_path / "absent.toml")


def test_paths_are_relative_to_the_config_file(tmp_path, room):
    (tmp_path / "rooms").mkdir()
    room.save(tmp_path / "rooms" / "lab.toml")
    cfg = config.load(write(tmp_path, "[room]\nfile = 'rooms/lab.toml'\n"))
    loaded, _ = config.load_room_and_camera(cfg)
    assert loaded.source == str(tmp_path / "rooms" / "lab.toml")


def test_a_bad_room_file_named_by_the_config_is_reported_with_its_own_path(tmp_path):
    (tmp_path / "room.toml").write_text("[[led]]\nid = 'A'\n")
    cfg = config.load(write(tmp_path, "[room]\nfile = 'room.toml'\n"))
    with pytest.raises(ConfigError, match=r"room.toml: led\[0\].frequency_hz: missing"):
        config.load_room_and_camera(cfg)


def test_sensor_section_overrides_camera_timing(tmp_path):
    cfg = config.load(write(tmp_path, "[sensor]\nrow_time_us = 18.0\nexposure_us = 9\n"))
    _, camera = config.load_room_and_camera(cfg)
    assert camera.row_time_us == 18.0 and camera.exposure_us == 9.0


def test_overrides_are_validated_like_the_file():
    cfg = config.defaults().with_overrides({"servo": {"backend": "dynamixel"}})
    assert cfg.servo.backend == "dynamixel"
    with pytest.raises(ConfigError, match=r"\[servo\] backend"):
        config.defaults().with_overrides({"servo": {"backend": "nope"}})


def test_shipped_example_is_current_and_valid():
    example = Path(config.__file__).parent / "data" / "rig.example.toml"
    assert example.read_text().strip() == config.example_toml().strip(), \
        "regenerate with: vlp-rig config example > rig/data/rig.example.toml"
    parsed = config.parse(example.read_text(), str(example))
    assert parsed.as_dict() == config.defaults().as_dict()


def test_two_devices_on_one_serial_port_are_refused():
    text = '[servo]\nbackend = "herkulex"\n[display]\nbackend = "nextion"\n'
    with pytest.raises(ConfigError, match=r"rig.toml: \[servo\] port and \[display\] port are both /dev/serial0"):
        config.parse(text, "rig.toml")
    same = '[servo]\nbackend = "herkulex-bridge"\nport = "/dev/ttyACM0"\n[display]\nbackend = "nextion"\nport = "/dev/ttyACM0"\n'
    with pytest.raises(ConfigError, match="both /dev/ttyACM0"):
        config.parse(same, "rig.toml")
    fine = config.parse(text + 'port = "/dev/ttyUSB1"\n', "rig.toml")
    assert fine.display.port == "/dev/ttyUSB1"
    with pytest.raises(ConfigError, match="share one serial port"):
        fine.with_overrides({"display": {"port": "/dev/serial0"}})


# ---- every file error is one line naming the file and the key, exit 2 --------------------------

BINARY = bytes(range(256)) * 4
LATIN1 = "# Büro im Erdgeschoß\n".encode("latin-1")


def config_check(path, capsys) -> tuple[int, str]:
    from rig.cli import main
    code = main(["config", "check", str(path)])
    return code, capsys.readouterr().err.strip()


@pytest.mark.parametrize("what", ["config", "room", "camera"])
@pytest.mark.parametrize("content", [BINARY, LATIN1], ids=["binary", "latin-1"])
def test_a_file_that_is_not_utf8_text_is_one_clear_line(tmp_path, capsys, what, content):
    from rig.model.camera import CameraModel
    rig_toml = tmp_path / "rig.toml"
    if what == "config":
        rig_toml.write_bytes(content + b"[capture]\nstep_deg = 2.0\n")
        bad = rig_toml
    else:
        bad = tmp_path / ("room.toml" if what == "room" else "camera.yaml")
        good = CameraModel.load().dumps() if what == "camera" else ""
        bad.write_bytes(content + good.encode())
        rig_toml.write_text(f"[{what}]\nfile = '{bad.name}'\n")
    code, err = config_check(rig_toml, capsys)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"{bad}: not a text file" in err
    if what != "config":
        assert f"{rig_toml}: [{what}] file:" in err


@pytest.mark.parametrize("body, words", [
    ("", "holds nothing"),
    ("- 1\n- 2\n", "holds a list"),
    ("[1, 2, 3]\n", "holds a list"),
])
def test_an_empty_or_list_camera_file_is_one_clear_line(tmp_path, capsys, body, words):
    (tmp_path / "camera.yaml").write_text(body)
    rig_toml = tmp_path / "rig.toml"
    rig_toml.write_text("[camera]\nfile = 'camera.yaml'\n")
    code, err = config_check(rig_toml, capsys)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"[camera] file: {tmp_path / 'camera.yaml'}: {words}" in err


def test_a_nan_position_is_refused_by_config_check(tmp_path, capsys):
    rig_toml = write(tmp_path, "[sim]\nposition_m = [1.0, nan, 0.25]\n")
    code, err = config_check(rig_toml, capsys)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"{rig_toml}: [sim] position_m: must be finite" in err


def test_a_socket_group_that_does_not_exist_is_refused_by_config_check(tmp_path, capsys):
    rig_toml = write(tmp_path, "[daemon]\nsocket_group = 'no-such-group-vlp'\n")
    code, err = config_check(rig_toml, capsys)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"{rig_toml}: [daemon] socket_group: no group named 'no-such-group-vlp'" in err


def test_a_fifo_given_as_the_config_is_refused_without_blocking(tmp_path, capsys):
    import os
    fifo = tmp_path / "rig.toml"
    os.mkfifo(fifo)
    code, err = config_check(fifo, capsys)
    assert code == 2 and f"{fifo}: not a regular file" in err


def test_the_simulated_rig_locates_its_frames_and_a_real_config_says_whether_it_does(tmp_path, capsys):
    from rig.cli import main
    from rig.daemon.run import config_for_run

    assert config_for_run(None).positioning.enabled                  # `vlp-rig run`: the simulated rig
    quiet = tmp_path / "rig.toml"
    quiet.write_text('[capture]\ndata_dir = "captures"\n')
    assert config_for_run(str(quiet), sim=True).positioning.enabled  # `run --sim` with a file silent on it
    assert not config_for_run(str(quiet)).positioning.enabled        # a real rig: off unless it says
    off = tmp_path / "off.toml"
    off.write_text("[positioning]\nenabled = false\n")
    assert not config_for_run(str(off), sim=True).positioning.enabled   # what the file says wins
    assert main(["config", "check", str(quiet)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == (
        f"positioning off ([positioning] enabled = false in {quiet}): frames are saved, not located; "
        "set enabled = true to see poses")
    (tmp_path / "on.toml").write_text('[positioning]\nenabled = true\nmodel = "builtin:led_id_small"\n')
    assert main(["config", "check", str(tmp_path / "on.toml")]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == (
        "positioning on: every frame is located as it is saved (ROI + frequency decoder, LED-ID classifier "
        "builtin:led_id_small (vote))")
