"""Every device backend, registered in one shape: name, opener, simulated twin, config keys, port.

The config's allowed `backend` values and the CLI's `--backend` choices come from here, and a
test runs the shared behaviour suite of each device kind on every registered backend against
its twin, so a backend registered without a twin fails the suite. Openers and twins are named
as "module:function" and imported only when called: this module imports nothing of the rig, so
it sits below the configuration (which reads its names and ports); only the devices and the
layers above call `open`/`open_twin`.

- opener(**keys) opens the backend from plain keywords, the same shape for every kind: the
  servo's [servo] keys; the display's port and baudrate; the camera's exposure, gain and index,
  and for the simulated one the room, camera model, servo and scene (`rig.wiring` turns a
  config into these keywords, so no device reads the config).
- default_port is the serial port a backend opens where `[kind] port` is empty (the config
  refuses two devices on one port, so it must know them without opening anything).
- twin(**settings) is a context manager yielding (device, twin): the real backend code opened on
  the simulated hardware at the far end (a pty, a fake library), which the suite can steer.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Backend:
    kind: str                    # "servo", "camera" or "display"
    name: str                    # the value of `[kind] backend`
    opener: str                  # "module:function"
    twin: str                    # "module:function", a context manager yielding (device, twin)
    keys: tuple[str, ...]        # the [kind] keys the backend reads
    summary: str = ""
    default_port: str = ""       # the serial port it opens where none is configured; "": none

    def open(self, **keys):
        return _resolve(self.opener)(**keys)

    def open_twin(self, **settings):
        return _resolve(self.twin)(**settings)


def _resolve(target: str) -> Callable:
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


_SERVO_KEYS = ("port", "baudrate", "id", "tolerance_deg", "timeout_s", "settle_s", "speed_dps", "reply_timeout_s")
_SERVO = "rig.devices.servo.backends"
_SERVO_TWINS = "rig.devices.servo.twins"

SERVO = {b.name: b for b in (
    Backend("servo", "sim", f"{_SERVO}:open_sim", f"{_SERVO_TWINS}:sim_rig", _SERVO_KEYS,
            "a simulated DRS-0101 on a pty, driven by the real herkulex code"),
    Backend("servo", "herkulex-bridge", f"{_SERVO}:open_herkulex_bridge", f"{_SERVO_TWINS}:bridge_rig",
            _SERVO_KEYS + ("bridge_baudrate",),
            "a DRS-0101 behind the Arduino Uno bridge (USB serial, framed protocol)", "/dev/ttyACM0"),
    Backend("servo", "herkulex", f"{_SERVO}:open_herkulex", f"{_SERVO_TWINS}:herkulex_rig", _SERVO_KEYS,
            "a DRS-0101 on the Pi's own UART (or any pyserial URL)", "/dev/serial0"),
    Backend("servo", "dynamixel", f"{_SERVO}:open_dynamixel", f"{_SERVO_TWINS}:dynamixel_rig", _SERVO_KEYS,
            "a ROBOTIS Protocol 2.0 servo (e.g. XL430) through dynamixel-sdk", "/dev/ttyUSB0"),
)}

_CAMERA_KEYS = ("exposure_us", "analogue_gain", "camera_index")
CAMERA = {b.name: b for b in (
    Backend("camera", "sim", "rig.devices.camera:open_sim", "rig.devices.camera:sim_rig", _CAMERA_KEYS,
            "frames rendered by the simulator at the servo's measured angle"),
    Backend("camera", "picamera2", "rig.devices.camera:open_picamera2", "rig.devices.camera:picamera2_rig",
            _CAMERA_KEYS, "the IMX219 through picamera2/libcamera on the Pi"),
)}

_DISPLAY_KEYS = ("port", "baudrate")
DISPLAY = {b.name: b for b in (
    Backend("display", "sim", "rig.devices.display:open_sim", "rig.devices.display:sim_rig", (),
            "the Nextion driver against an emulated NX3224T028 on a pty"),
    Backend("display", "nextion", "rig.devices.display:open_nextion", "rig.devices.display:nextion_rig",
            _DISPLAY_KEYS, "a Nextion touchscreen on a serial port",
            "/dev/serial0"),      # the Pi's GPIO UART, where the thesis rig wires the Nextion
    Backend("display", "none", "rig.devices.display:open_none", "rig.devices.display:none_rig", (),
            "headless: nothing shown, no touches"),
)}

REGISTRY: dict[str, dict[str, Backend]] = {"servo": SERVO, "camera": CAMERA, "display": DISPLAY}


def names(kind: str) -> tuple[str, ...]:
    """The backend names of one device kind, in registration order (the first is the default)."""
    return tuple(REGISTRY[kind])


def backend(kind: str, name: str) -> Backend:
    """The registered backend, or a ConfigError naming the choices."""
    try:
        return REGISTRY[kind][name]
    except KeyError:
        from rig.errors import ConfigError
        raise ConfigError(f"[{kind}] backend: {name!r} is not one of {', '.join(REGISTRY[kind])}") from None
