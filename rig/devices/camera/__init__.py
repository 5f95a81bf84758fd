"""Camera backends behind `rig.devices.base.Camera`, chosen by `[camera] backend` in rig.toml.

`open_camera(backend, servo=..., **keys)` takes the backend's name and plain keywords, as the
servo and the display do (`rig.wiring` turns a config into them). `sim` renders frames with the
simulator from the rig's state; `picamera2` drives the IMX219 through picamera2/libcamera on the
Pi. Both are registered, with their simulated twins, in `rig.devices.registry.CAMERA`; each
backend's module, and picamera2 itself, is imported only when that backend is opened.
"""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator

from rig.devices import registry
from rig.devices.base import Camera, Servo


def open_camera(backend: str = "sim", *, servo: Servo | Callable[[], float] | None = None, **keys) -> Camera:
    """Open the camera backend `backend` with these keywords (see `open_sim`, `open_picamera2`).

    `servo` couples the simulated camera to the rig: a Servo (its measured angle is read at each
    capture) or a callable returning degrees; the picamera2 camera turns with the real servo and
    ignores it.
    """
    return registry.backend("camera", backend).open(servo=servo, **keys)


def open_sim(*, servo=None, room=None, camera=None, position_m=(1.623, 1.010, 0.256), home_deg: float = 0.0,
             exposure_us: float = 0.0, analogue_gain: float = 1.0, binning: int = 1, seed: int = 0,
             points: dict | None = None, height_m: float = 0.256, board=None) -> Camera:
    """The simulated camera: `room` and `camera` (models; default the embedded thesis ones) seen
    from `position_m` at the servo's angle (without one, `home_deg`), `points` the floor points a
    session can stand at (default the thesis grid), `board` a Checkerboard held up instead of the
    room."""
    from rig.devices.camera.sim import SimCamera
    from rig.model.camera import CameraModel
    from rig.model.points import load_points
    from rig.model.room import Room

    if servo is None:
        servo = lambda: float(home_deg)  # noqa: E731 - a fixed angle stands in for the absent servo
    return SimCamera(room or Room.load(), camera or CameraModel.load(), list(position_m), servo,
                     exposure_us=exposure_us, analogue_gain=analogue_gain, binning=binning, seed=seed,
                     points=points if points is not None else load_points("thesis"), height_m=height_m,
                     board=board)


def open_picamera2(*, servo=None, camera_index: int = 0, exposure_us: float = 0.0, analogue_gain: float = 1.0,
                   picamera2_module=None) -> Camera:
    """The IMX219 through picamera2 (`servo` turns the real rig: nothing to couple here);
    `picamera2_module` replaces `import picamera2` (tests pass the twin)."""
    from rig.devices.camera.picamera2_backend import Picamera2Camera

    return Picamera2Camera(camera_index, exposure_us=exposure_us, analogue_gain=analogue_gain,
                           module=picamera2_module)


@contextlib.contextmanager
def sim_rig(**keys) -> Iterator[tuple]:
    """(camera, twin): the sim camera is its own twin (the simulator, steered by the angle)."""
    with open_sim(**{"binning": 8, **keys}) as camera:
        yield camera, camera


@contextlib.contextmanager
def picamera2_rig(**keys) -> Iterator[tuple]:
    """(camera, twin): the picamera2 backend on `picamera2_twin`, a faithful IMX219 stand-in."""
    from rig.devices.camera import picamera2_twin

    picamera2_twin.RIG.reset()
    try:
        with open_picamera2(picamera2_module=picamera2_twin, **keys) as camera:
            yield camera, picamera2_twin.RIG
    finally:
        picamera2_twin.RIG.reset()


__all__ = ["open_camera"]
