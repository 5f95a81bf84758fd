"""rig.toml: one file that describes a rig, validated when it is read.

Every key has a type, a unit where it has one, and bounds; unknown sections and keys are rejected
by name, and every error names the file and the key (the Klipper habit). With no file at all the
embedded defaults below describe the simulated thesis rig, so every command works out of the box.
Paths in the file are relative to the file's own folder.
"""

from __future__ import annotations

import grp
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.devices import registry
from rig.errors import ConfigError
from rig.model.text_files import parse_toml, read_text_file


@dataclass(frozen=True)
class Key:
    """One configuration key: its type, default, bounds and the unit it is given in."""
    kind: type
    default: Any
    unit: str = ""
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    help: str = ""


# The registry is a declaration (names, keys, ports; no device code), a layer below the config.
SERVO_BACKENDS = registry.names("servo")
CAMERA_BACKENDS = registry.names("camera")
DISPLAY_BACKENDS = registry.names("display")

SCHEMA: dict[str, dict[str, Key]] = {
    "room": {
        "file": Key(str, "", help="room TOML; empty: the embedded thesis room"),
    },
    "camera": {
        "file": Key(str, "", help="camera YAML; empty: the embedded thesis calibration"),
        "backend": Key(str, "sim", choices=CAMERA_BACKENDS),
        "exposure_us": Key(float, 0.0, "µs", 0, 1e6, help="0: the sensor's minimum"),
        "analogue_gain": Key(float, 1.0, "", 1.0, 16.0),
        "camera_index": Key(int, 0, "", 0, 8),
    },
    "sensor": {
        "row_time_us": Key(float, 0.0, "µs", 0, 1e4, help="0: from the camera file"),
        "exposure_us": Key(float, 0.0, "µs", 0, 1e6, help="0: from the camera file"),
    },
    "servo": {
        "backend": Key(str, "sim", choices=SERVO_BACKENDS),
        "port": Key(str, "", help="pyserial URL or device; empty: the backend's default"),
        "baudrate": Key(int, 0, "baud", 0, 4_000_000,
                        help="the servo's own UART; 0: the backend's default (herkulex 115200, the DRS-0101's "
                             "factory rate; herkulex-bridge the firmware's servo_baud, 57600; dynamixel 57600)"),
        "bridge_baudrate": Key(int, 115200, "baud", 1200, 4_000_000,
                               help="herkulex-bridge only: the Uno's USB serial (the firmware's host_baud)"),
        "id": Key(int, 0xFD, "", 0, 253),
        "tolerance_deg": Key(float, 0.65, "°", 0.01, 10),
        "timeout_s": Key(float, 5.0, "s", 0.1, 120),
        "settle_s": Key(float, 0.2, "s", 0, 10),
        "home_deg": Key(float, 0.0, "°", -160, 160),
        "speed_dps": Key(float, 200.0, "°/s", 1, 2000, help="speed the servo is driven (and simulated) at"),
        "reply_timeout_s": Key(float, 0.1, "s", 0.005, 2.0, help="wait for each servo reply before retrying"),
    },
    "display": {
        "backend": Key(str, "sim", choices=DISPLAY_BACKENDS),
        "port": Key(str, "", help="pyserial URL or device; empty: the backend's default"),
        "baudrate": Key(int, 9600, "baud", 2400, 921600),
    },
    "capture": {
        "data_dir": Key(str, "captures", help="where sessions are written"),
        "step_deg": Key(float, 2.0, "°", 0.1, 320),
        "min_free_mb": Key(float, 200.0, "MB", 0, 1e7),
        "write_dng": Key(bool, True),
        "save_workers": Key(int, 1, "", 1, 8, help="frames saved in parallel while the rig moves on"),
    },
    "positioning": {
        "enabled": Key(bool, False, help="locate every frame as it is saved: poses on the touchscreen, to "
                                         "`ctl subscribe` and in the sidecars; `run --sim` and `demo` turn it on "
                                         "unless the file sets it"),
        "model": Key(str, "", help="LED-ID classifier ONNX (path, or builtin:led_id_small); empty: frequency decoder only"),
        "id_mode": Key(str, "vote", choices=("vote", "replace"),
                       help="the classifier votes with the frequency decoder, or replaces it"),
        "yolo": Key(str, "", help="YOLO detector ONNX: boxes name the LEDs instead of ROI + decoder; empty: off"),
        "yolo_centres": Key(str, "outline", choices=("outline", "box"),
                            help="with yolo: each luminaire's image is the outline measured in its box "
                                 "(the ROI path's centres, checks and covariance) or the box centre (the thesis's way)"),
        "max_tilt_deg": Key(float, 60.0, "°", 1, 89,
                            help="how far from straight up the camera can look; a level rig (the thesis's) "
                                 "can say 10, which rules out the far-tilted twin of a planar pose"),
        "max_position_sigma_m": Key(float, 0.0, "m", 0, 100,
                                    help="refuse a fix whose position uncertainty (sigma, 3D) exceeds this; 0: no limit"),
        "survey_sigma_m": Key(float, 0.0, "m", 0, 1, help="how well the room file knows each LED's position "
                              "(per axis), added to every fix's covariance"),
        "focal_sigma_px": Key(float, 0.0, "px", 0, 1000, help="the camera file's focal length uncertainty (fx, fy)"),
        "principal_point_sigma_px": Key(float, 0.0, "px", 0, 1000,
                                        help="the camera file's principal point uncertainty (cx, cy)"),
    },
    "sim": {
        "position_m": Key(list, [1.623, 1.010, 0.256], "m", help="where the simulated rig stands until a session starts"),
        "points": Key(str, "thesis", help="floor points a session can start at: thesis (the grid) or a JSON file {point: [x, y, z]}"),
        "height_m": Key(float, 0.256, "m", 0.0, 10.0, help="the simulated camera above the floor point of a session"),
        "scene": Key(str, "room", choices=("room", "checkerboard"),
                     help="what the sim camera sees: the room's luminaires, or a checkerboard held up (calibrate camera --from-rig)"),
        "board": Key(str, "9x6", help="the simulated checkerboard's inner corners COLSxROWS"),
        "board_square_mm": Key(float, 30.0, "mm", 1.0, 500.0, help="the simulated checkerboard's square side"),
        "seed": Key(int, 0, "", 0, 2**32 - 1),
        "binning": Key(int, 1, "", 1, 8, help="the sim camera renders the camera file's size / binning (quick runs)"),
    },
    "daemon": {
        "socket": Key(str, "/run/vlp-rig/ctl.sock"),
        "socket_group": Key(str, "", help="group allowed to use the socket (0660, folder 0750); empty: owner only (0600, 0700)"),
        "device_retry_s": Key(float, 5.0, "s", 0.1, 3600, help="how often to retry a device that cannot be opened"),
    },
}


class Config:
    """Validated configuration: `cfg.section.key`, plus `path_of` for path keys."""

    # the sections of SCHEMA, set in __init__ (declared for the type checker; a test holds them equal)
    room: _Section
    camera: _Section
    sensor: _Section
    servo: _Section
    display: _Section
    capture: _Section
    positioning: _Section
    sim: _Section
    daemon: _Section

    def __init__(self, values: dict[str, dict[str, Any]], source: str, base_dir: Path,
                 given: frozenset[tuple[str, str]] = frozenset()):
        self._values = values
        self.source = source
        self.base_dir = base_dir
        self._given = given
        for name, section in values.items():
            setattr(self, name, _Section(name, section))

    def path_of(self, section: str, key: str) -> Path | None:
        """A path key resolved against the config file's folder; None where empty."""
        value = self._values[section][key]
        if not value:
            return None
        path = Path(value).expanduser()
        return path if path.is_absolute() else self.base_dir / path

    def get(self, section: str, key: str) -> Any:
        return self._values[section][key]

    def given(self, section: str, key: str) -> bool:
        """Whether the file (or a command-line override) set this key, rather than its default."""
        return (section, key) in self._given

    def with_overrides(self, overrides: dict[str, dict[str, Any]]) -> "Config":
        """A copy with some keys replaced (command-line flags), validated like the file."""
        merged = {s: dict(v) for s, v in self._values.items()}
        for section, keys in overrides.items():
            for key, value in keys.items():
                merged[section][key] = _check(section, key, value, f"{self.source} (override)")
        _check_ports(merged, f"{self.source} (override)")
        given = self._given | {(section, key) for section, keys in overrides.items() for key in keys}
        return Config(merged, self.source, self.base_dir, given)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        return {s: dict(v) for s, v in self._values.items()}


class _Section:
    def __init__(self, name: str, values: dict[str, Any]):
        self.__dict__.update(values)
        self._name = name

    def __getattr__(self, key: str) -> Any:
        # only reached for a key the section lacks (the keys are set in __init__): the type
        # checker learns that a key's value is Any; self is not read (unpickling calls this early)
        raise AttributeError(key)

    def __repr__(self) -> str:
        return f"<[{self._name}] {dict((k, v) for k, v in self.__dict__.items() if k != '_name')}>"


DEFAULT_SOURCE = "<embedded defaults>"


def defaults() -> Config:
    """The embedded default rig: everything simulated, the thesis room and camera."""
    return Config({s: {k: key.default for k, key in keys.items()} for s, keys in SCHEMA.items()},
                  DEFAULT_SOURCE, Path.cwd())


def load(path: str | Path | None = None) -> Config:
    """Read and validate a rig.toml; None gives the embedded defaults."""
    if path is None:
        return defaults()
    path = Path(path)
    return parse(read_text_file(path, "config"), str(path), path.parent)


def parse(text: str, source: str = "<rig.toml>", base_dir: Path | None = None) -> Config:
    doc = parse_toml(text, source)
    values = {s: {k: key.default for k, key in keys.items()} for s, keys in SCHEMA.items()}
    for section, table in doc.items():
        if section not in SCHEMA:
            raise ConfigError(f"{source}: unknown section [{section}]; known: {', '.join(SCHEMA)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {section}: expected a [{section}] table")
        for key, value in table.items():
            values[section][key] = _check(section, key, value, source)
    _check_ports(values, source)
    given = frozenset((section, key) for section, table in doc.items() for key in table)
    return Config(values, source, base_dir or Path.cwd(), given)


def serial_ports_in_use(values: dict[str, dict[str, Any]]) -> dict[str, str]:
    """{"[servo] port": device, "[display] port": device} for the devices that open a serial
    port, each the configured one or its backend's default."""
    used = {}
    for kind in ("servo", "display"):
        section = values[kind]
        default = registry.backend(kind, section["backend"]).default_port
        if default:
            used[f"[{kind}] port"] = section["port"] or default
    return used


def _check_ports(values: dict[str, dict[str, Any]], source: str) -> None:
    """Two devices on one serial port would garble each other: refuse the config."""
    import os

    used = serial_ports_in_use(values)
    seen: dict[str, str] = {}
    for key, port in used.items():
        real = os.path.realpath(port) if port.startswith("/") else port
        if real in seen:
            raise ConfigError(f"{source}: {seen[real]} and {key} are both {port}: two devices cannot share "
                              "one serial port (the Pi's /dev/serial0 is the default of both the herkulex "
                              "servo and the nextion display; wire one to another port and name it)")
        seen[real] = key


def _of_kind(value: Any, kind: type) -> bool:
    """Whether a value is of a key's kind; a bool is no number here, as in TOML. (A function, not
    an isinstance in _check: there mypy would narrow the value to `object`.)"""
    return isinstance(value, kind) and (kind is bool or not isinstance(value, bool))


def _check(section: str, key: str, value: Any, source: str) -> Any:
    where = f"{source}: [{section}] {key}"
    spec = SCHEMA[section].get(key)
    if spec is None:
        raise ConfigError(f"{where}: unknown key; [{section}] takes {', '.join(SCHEMA[section])}")
    if spec.kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not _of_kind(value, spec.kind):
        raise ConfigError(f"{where}: expected {spec.kind.__name__}, got {type(value).__name__} {value!r}")
    if spec.kind is float and not math.isfinite(value):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    unit = f" {spec.unit}" if spec.unit else ""
    if spec.min is not None and value < spec.min or spec.max is not None and value > spec.max:
        raise ConfigError(f"{where}: {value}{unit} is outside [{spec.min}, {spec.max}]{unit}")
    if spec.choices is not None and value not in spec.choices:
        raise ConfigError(f"{where}: {value!r} is not one of {', '.join(spec.choices)}")
    if spec.kind is list:
        default = spec.default
        if len(value) != len(default) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"{where}: expected {len(default)} numbers{unit}, got {value!r}")
        value = [float(v) for v in value]
        if not all(math.isfinite(v) for v in value):
            raise ConfigError(f"{where}: must be finite numbers, got {value!r}")
    return value


def positioning_summary(cfg: Config) -> str:
    """One line saying whether the rig locates its frames, and with what; or how to turn it on."""
    pos = cfg.positioning
    where = "" if cfg.source == DEFAULT_SOURCE else f" in {cfg.source}"
    if not pos.enabled:
        return (f"positioning off ([positioning] enabled = false{where}): frames are saved, not located; "
                "set enabled = true to see poses")
    how = (f"YOLO detector {pos.yolo}" if pos.yolo else
           f"ROI + frequency decoder, LED-ID classifier {pos.model} ({pos.id_mode})" if pos.model else
           "ROI + frequency decoder")
    return f"positioning on: every frame is located as it is saved ({how})"


def check_host(cfg: Config) -> None:
    """What only this machine can tell (run by `config check` and the daemon): the socket's group exists."""
    group = cfg.daemon.socket_group
    if group:
        try:
            grp.getgrnam(group)
        except KeyError:
            raise ConfigError(f"{cfg.source}: [daemon] socket_group: no group named {group!r} on this "
                              f"machine (create it with groupadd, or leave the key empty)") from None


def load_room_and_camera(cfg: Config):
    """The room and camera a config names, the camera's timing overridden by [sensor]; a room
    whose frequencies the camera cannot tell apart is refused."""
    from rig.model.camera import CameraModel
    from rig.model.room import Room, check_separable

    room = _named_by(cfg, "room", Room.load)
    camera = _named_by(cfg, "camera", CameraModel.load)
    camera = camera.with_timing(cfg.sensor.row_time_us or None, cfg.sensor.exposure_us or None)
    check_separable(room, camera.row_time_us, camera.height, camera.source)
    return room, camera


def _named_by(cfg: Config, section: str, loader):
    """Load the file `[section] file` names; its errors also name the config and the key."""
    path = cfg.path_of(section, "file")
    try:
        return loader(path)
    except ConfigError as exc:
        if path is None or cfg.source == DEFAULT_SOURCE:
            raise
        raise ConfigError(f"{cfg.source}: [{section}] file: {exc}") from exc


def resolve_room_and_camera(cfg: Config, room_path=None, camera_path=None, beside=None):
    """The room and camera a command uses, by precedence: an explicit --room/--camera file, then
    a rig.toml the user gave, then a room.toml/camera.yaml in the folder `beside` the images
    (simulated and captured folders carry them), then the embedded thesis room and camera."""
    from rig.model.camera import CameraModel
    from rig.model.room import Room, check_separable

    room, camera = load_room_and_camera(cfg)
    beside = Path(beside) if beside is not None and cfg.source == DEFAULT_SOURCE else None
    if room_path:
        room = Room.load(room_path)
    elif beside is not None and (beside / "room.toml").is_file():
        room = Room.load(beside / "room.toml")
    if camera_path:
        camera = CameraModel.load(camera_path)
    elif beside is not None and (beside / "camera.yaml").is_file():
        camera = CameraModel.load(beside / "camera.yaml")
    check_separable(room, camera.row_time_us, camera.height, camera.source)
    return room, camera


def example_toml() -> str:
    """Every section and key with its default, unit, bounds and meaning, as a commented rig.toml."""
    lines = ["# rig.toml: every key with its default. Generated by `vlp-rig config example`.", ""]
    for section, keys in SCHEMA.items():
        lines.append(f"[{section}]")
        for name, key in keys.items():
            value = _toml_value(key.default)
            notes = [key.unit] if key.unit else []
            if key.min is not None or key.max is not None:
                notes.append(f"[{key.min}, {key.max}]")
            if key.choices:
                notes.append(" | ".join(key.choices))
            if key.help:
                notes.append(key.help)
            comment = f"  # {'; '.join(notes)}" if notes else ""
            lines.append(f"{name} = {value}{comment}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value) -> str:
    import tomli_w
    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()
