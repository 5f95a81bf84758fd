"""Servo backends, chosen by name (rig.toml `[servo] backend`) and imported only when chosen.

`open_servo(cfg.servo)` or `open_servo(backend="sim", port=...)` returns a `rig.devices.base.Servo`:
- `sim`: a simulated DRS-0101 started in-process on a pty, driven by the real `herkulex` code;
- `herkulex`: a DRS-0101 on the Pi's own UART (or any pyserial URL);
- `herkulex-bridge`: a DRS-0101 behind the Arduino Uno bridge (USB serial, framed protocol);
- `dynamixel`: a ROBOTIS Protocol 2.0 servo (e.g. XL430) through dynamixel-sdk.
"""

from __future__ import annotations

import importlib
from typing import Any

from rig.devices.base import Servo

BACKENDS = {
    "sim": "rig.devices.servo.backends:open_sim",
    "herkulex": "rig.devices.servo.backends:open_herkulex",
    "herkulex-bridge": "rig.devices.servo.backends:open_herkulex_bridge",
    "dynamixel": "rig.devices.servo.backends:open_dynamixel",
}


def servo_settings(settings: Any = None, **overrides) -> dict[str, Any]:
    """The [servo] keys with defaults, from a Config, its servo section, a dict, plus overrides."""
    from rig.config import SCHEMA

    values = {key: spec.default for key, spec in SCHEMA["servo"].items()}
    if settings is not None:
        section = getattr(settings, "servo", settings)
        if isinstance(section, dict):
            given = section
        else:
            given = {k: v for k, v in vars(section).items() if not k.startswith("_")}
        values.update(given)
    values.update({k: v for k, v in overrides.items() if v is not None})
    return values


def open_servo(settings: Any = None, **overrides) -> Servo:
    """Open the servo a config describes; keyword arguments override single keys."""
    values = servo_settings(settings, **overrides)
    backend = values["backend"]
    if backend not in BACKENDS:
        from rig.errors import ConfigError
        raise ConfigError(f"[servo] backend: {backend!r} is not one of {', '.join(BACKENDS)}")
    module_name, func_name = BACKENDS[backend].split(":")
    return getattr(importlib.import_module(module_name), func_name)(values)
