"""The one place a validated rig.toml becomes devices, a `Locator` and a `SessionRunner`.

Every command that drives the rig (`vlp-rig run`, `demo`, `session`, `servo`, `camera`,
`calibrate --from-rig`, the capture timing) opens its devices here, so each rule is decided once:
- a servo that a session drives does not settle itself: the session waits `[servo] settle_s`
  after each move (a servo moved by hand settles itself instead);
- the simulated servo's twin shares the CPU with the whole rig, so a session gives its replies
  at least a second;
- the session's saver count, free-disk floor, DNG choice and move timeout come from `[capture]`
  and `[servo]`;
- positioning (`[positioning]`) is the locator `rig.vision.locator_choice` builds, or None when off.
Backends, the pipeline and onnxruntime are imported only when a command opens them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from rig.config import Config, load_room_and_camera
from rig.errors import ConfigError

SIM_SESSION_REPLY_S = 1.0       # the simulated servo's reply timeout under a whole running rig


def open_servo(cfg: Config, *, for_session: bool = True, **overrides):
    """The servo `[servo]` names. For a session it leaves the settling to the session."""
    from rig.devices.servo import open_servo as open_backend

    settings = dict(overrides)
    if for_session:
        settings.setdefault("settle_s", 0.0)
        if cfg.servo.backend == "sim":
            settings.setdefault("reply_timeout_s", max(cfg.servo.reply_timeout_s, SIM_SESSION_REPLY_S))
    return open_backend(cfg, **settings)


def open_camera(cfg: Config, servo=None, **options):
    """The camera `[camera]` names; `servo` (a Servo or a callable giving degrees) turns the
    simulated one. Options go to `rig.devices.camera.open_camera` (`backend`, `picamera2_module`)."""
    from rig.devices.camera import open_camera as open_backend

    return open_backend(cfg, servo, **options)


def open_display(cfg: Config):
    """The touchscreen `[display]` names; nothing is opened until its start()."""
    from rig.devices.display import open_display as open_backend

    return open_backend(cfg.display.backend, cfg.display.port, cfg.display.baudrate)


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


def open_rig_devices(cfg: Config) -> tuple:
    """(servo, camera, locator) for sessions: the servo, the camera it turns, and positioning."""
    servo = open_servo(cfg)
    try:
        camera = open_camera(cfg, servo)
        locator = locator_from_config(cfg)
    except BaseException:
        servo.close()
        raise
    return servo, camera, locator


def session_runner(cfg: Config, camera, servo, locator=None, *,
                   on_update: Callable | None = None, data_dir: str | Path | None = None, **options):
    """A `SessionRunner` on these devices with every session setting the config holds; `options`
    (the watchdog's `progress` and deadlines, the lock's `holder`) go to it as they are."""
    from rig.capture.session import SessionRunner

    data = data_dir or cfg.path_of("capture", "data_dir") or Path("captures")
    return SessionRunner(data, camera, servo, settle_s=cfg.servo.settle_s,
                         min_free_mb=cfg.capture.min_free_mb, write_dng=cfg.capture.write_dng,
                         locator=locator, on_update=on_update, move_timeout_s=cfg.servo.timeout_s,
                         save_workers=cfg.capture.save_workers, **options)
