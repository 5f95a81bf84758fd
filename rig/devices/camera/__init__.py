"""Camera backends behind `rig.devices.base.Camera`, chosen by `[camera] backend` in rig.toml.

`sim` renders frames with the simulator from the rig's state; `picamera2` drives the IMX219
through picamera2/libcamera on the Pi. Each backend's module, and picamera2 itself, is imported
only when that backend is opened.
"""

from __future__ import annotations

from typing import Callable

from rig.config import CAMERA_BACKENDS, Config, load_room_and_camera
from rig.devices.base import Camera, Servo
from rig.errors import ConfigError


def open_camera(cfg: Config, servo: Servo | Callable[[], float] | None = None, *,
                backend: str | None = None, picamera2_module=None) -> Camera:
    """Open the camera a config describes.

    `servo` couples the simulated camera to the rig: a Servo (its measured angle is read at each
    capture) or a callable returning degrees; without one the simulated rig stands at
    `[servo] home_deg`. `picamera2_module` replaces `import picamera2` (tests pass a fake).
    """
    name = backend or cfg.camera.backend
    if name not in CAMERA_BACKENDS:
        raise ConfigError(f"unknown camera backend {name!r}; expected one of {', '.join(CAMERA_BACKENDS)}")
    if name == "sim":
        from rig.devices.camera.sim import SimCamera

        room, camera = load_room_and_camera(cfg)
        if servo is None:
            home = float(cfg.servo.home_deg)
            servo = lambda: home  # noqa: E731 - a fixed angle stands in for the absent servo
        return SimCamera(room, camera, cfg.sim.position_m, servo, exposure_us=cfg.camera.exposure_us,
                         analogue_gain=cfg.camera.analogue_gain, binning=cfg.sim.binning, seed=cfg.sim.seed)
    from rig.devices.camera.picamera2_backend import Picamera2Camera

    return Picamera2Camera(cfg.camera.camera_index, exposure_us=cfg.camera.exposure_us,
                           analogue_gain=cfg.camera.analogue_gain, module=picamera2_module)


__all__ = ["open_camera"]
