"""The one place a validated rig.toml becomes devices, a `Locator` and a `SessionRunner`.

Every command that drives the rig (`vlp-rig run`, `demo`, `session`, `servo`, `camera`, `track`,
`calibrate --from-rig`, the capture timing) opens its devices here, so each rule is decided once:
- a config becomes the plain keywords each device opener takes (`servo_keywords`,
  `camera_keywords`): no device reads the config, and the simulated camera gets its room,
  camera model, floor points and scene as objects;
- the simulated rig is carried to a session's floor point (`place_rig`); a real one is carried
  there by hand;
- a servo that a session drives does not settle itself: the session waits `[servo] settle_s`
  after each move (a servo moved by hand settles itself instead);
- the simulated servo's twin shares the CPU with the whole rig, so a session gives its replies
  at least a second;
- the session's saver count, free-disk floor, DNG choice and move timeout come from `[capture]`
  and `[servo]`;
- positioning (`[positioning]`) is the locator `rig.vision.locator_choice` builds, or None when off;
  `track`'s stream locator takes the same keys.
Backends, the pipeline and onnxruntime are imported only when a command opens them.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Callable, NamedTuple

from rig.config import Config, load_room_and_camera
from rig.errors import ConfigError

log = logging.getLogger("rig.wiring")

SIM_SESSION_REPLY_S = 1.0       # the simulated servo's reply timeout under a whole running rig


def servo_keywords(cfg: Config, **overrides) -> dict:
    """The backend and the keywords `rig.devices.servo.open_servo` takes, from `[servo]`;
    overrides win (None: keep the config's)."""
    from rig.devices.servo import KEYS

    keys = {key: cfg.get("servo", key) for key in ("backend", *KEYS)}
    keys.update({k: v for k, v in overrides.items() if v is not None})
    return keys


def open_servo(cfg: Config, *, for_session: bool = True, **overrides):
    """The servo `[servo]` names. For a session it leaves the settling to the session."""
    from rig.devices.servo import open_servo as open_backend

    settings = dict(overrides)
    if for_session:
        settings.setdefault("settle_s", 0.0)
        if cfg.servo.backend == "sim":
            settings.setdefault("reply_timeout_s", max(cfg.servo.reply_timeout_s, SIM_SESSION_REPLY_S))
    keys = servo_keywords(cfg, **settings)
    return open_backend(keys.pop("backend"), **keys)


def camera_keywords(cfg: Config, backend: str | None = None) -> dict:
    """The keywords `rig.devices.camera.open_camera` takes for `backend` (default `[camera]
    backend`): `[camera]`'s exposure, gain and index; for the simulated camera also the room and
    camera files, `[sensor]` timing and `[sim]` (where it stands, the floor points, the scene)."""
    backend = backend or cfg.camera.backend
    keys = {"exposure_us": cfg.camera.exposure_us, "analogue_gain": cfg.camera.analogue_gain}
    if backend != "sim":
        return {**keys, "camera_index": cfg.camera.camera_index}
    from rig.model.points import load_points

    room, camera = load_room_and_camera(cfg)
    board = None
    if cfg.sim.scene == "checkerboard":
        from rig.model.board import Checkerboard
        board = Checkerboard.parse(cfg.sim.board, cfg.sim.board_square_mm)
    points = load_points(cfg.path_of("sim", "points") if cfg.sim.points != "thesis" else "thesis")
    return {**keys, "room": room, "camera": camera, "position_m": cfg.sim.position_m,
            "home_deg": cfg.servo.home_deg, "binning": cfg.sim.binning, "seed": cfg.sim.seed,
            "points": points, "height_m": cfg.sim.height_m, "board": board}


def open_camera(cfg: Config, servo=None, *, backend: str | None = None, **options):
    """The camera `[camera]` names (or `backend`); `servo` (a Servo or a callable giving degrees)
    turns the simulated one. Options (`picamera2_module`) go to the backend as they are."""
    from rig.devices.camera import open_camera as open_backend

    backend = backend or cfg.camera.backend
    return open_backend(backend, servo=servo, **camera_keywords(cfg, backend), **options)


def open_display(cfg: Config):
    """The touchscreen `[display]` names; nothing is opened until its start()."""
    from rig.devices.display import open_display as open_backend

    return open_backend(cfg.display.backend, port=cfg.display.port, baudrate=cfg.display.baudrate)


def locator_from_config(cfg: Config, room=None, camera=None):
    """The positioning pipeline when `[positioning] enabled`, else None (rig.vision loaded lazily):
    with the LED-ID classifier (`model`, `id_mode`) or the YOLO detector (`yolo`) it names."""
    if not cfg.positioning.enabled:
        return None
    try:
        from rig.vision.locator_choice import locator_for_config
    except ImportError as exc:
        raise ConfigError(f"{cfg.source}: [positioning] enabled, but the positioning pipeline "
                          f"(rig.vision) cannot be loaded: {exc}") from exc
    if room is None or camera is None:
        room, camera = load_room_and_camera(cfg)
    try:
        return locator_for_config(cfg, room, camera)
    except ImportError as exc:           # onnxruntime missing for a model the config names
        raise ConfigError(f"{cfg.source}: [positioning] names a model, but onnxruntime cannot be loaded: {exc}") from exc
    except ConfigError as exc:
        raise ConfigError(f"{cfg.source}: [positioning]: {exc}") from exc


def stream_locator(cfg: Config, room, camera):
    """The Locator `vlp-rig track` streams through: the ROI pipeline with `[positioning]`'s
    mounting tilt, fix-uncertainty limit, sigma keys and LED-ID classifier (`enabled` is for
    sessions: a stream always locates). The stream's fast path needs the ROI pipeline, so a
    `yolo` detector is named in a warning and not used."""
    from rig.vision.locator_choice import choice_for_config, make_locator

    choice = choice_for_config(cfg)
    if choice.pop("yolo") is not None:
        log.warning("%s: [positioning] yolo is not used by track (the stream follows the ROI pipeline)", cfg.source)
    choice.pop("yolo_centres")
    try:
        return make_locator(room, camera, **choice)
    except ImportError as exc:           # onnxruntime missing for a model the config names
        raise ConfigError(f"{cfg.source}: [positioning] names a model, but onnxruntime cannot be loaded: {exc}") from exc


class RigDevices(NamedTuple):
    """What a session runs on: the servo, the camera it turns, and positioning (None when off)."""
    servo: Any
    camera: Any
    locator: Any = None


def open_rig_devices(cfg: Config) -> RigDevices:
    """The devices for sessions: the servo, the camera it turns, and positioning."""
    servo = open_servo(cfg)
    try:
        camera = open_camera(cfg, servo)
        locator = locator_from_config(cfg)
    except BaseException:
        servo.close()
        raise
    return RigDevices(servo, camera, locator)


def session_runner(cfg: Config, camera, servo, locator=None, *,
                   on_update: Callable | None = None, data_dir: str | Path | None = None, **options):
    """A `SessionRunner` on these devices with every session setting the config holds; `options`
    (the watchdog's `progress` and deadlines, the lock's `holder`) go to it as they are."""
    from rig.capture.session import SessionRunner

    data = data_dir or cfg.path_of("capture", "data_dir") or Path("captures")
    # The simulated rig renders from the session's floor point; a real one is carried there.
    place_rig = getattr(camera, "stand_at", None) if cfg.camera.backend == "sim" else None
    return SessionRunner(data, camera, servo, settle_s=cfg.servo.settle_s, place_rig=place_rig,
                         min_free_mb=cfg.capture.min_free_mb, write_dng=cfg.capture.write_dng,
                         locator=locator, on_update=on_update, move_timeout_s=cfg.servo.timeout_s,
                         save_workers=cfg.capture.save_workers, **options)
