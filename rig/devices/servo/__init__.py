"""Servo backends, chosen by name (rig.toml `[servo] backend`) and imported only when chosen.

`open_servo(backend="sim", port=..., settle_s=...)` returns a `rig.devices.base.Servo`: the backend
name and the [servo] keys as plain keywords (`rig.wiring` turns a config into them). The backends
(`sim`, `herkulex`, `herkulex-bridge`, `dynamixel`), their openers and simulated twins are
registered in `rig.devices.registry.SERVO`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from rig.devices import registry
from rig.devices.base import Servo
from rig.errors import ConfigError


@dataclass(frozen=True)
class ServoSettings:
    """The keys a servo backend opens with; the defaults are rig.toml's (a test holds them equal)."""
    port: str = ""                  # pyserial URL or device; empty: the backend's default
    baudrate: int = 0               # the servo's own UART; 0: the backend's default
    bridge_baudrate: int = 115200   # herkulex-bridge: the Uno's USB serial
    id: int = 0xFD
    tolerance_deg: float = 0.65
    timeout_s: float = 5.0
    settle_s: float = 0.2
    speed_dps: float = 200.0
    reply_timeout_s: float = 0.1


KEYS = tuple(f.name for f in fields(ServoSettings))


def open_servo(backend: str = "sim", **keys) -> Servo:
    """Open the servo backend `backend` with these [servo] keys (the others at their defaults)."""
    unknown = sorted(set(keys) - set(KEYS))
    if unknown:
        raise ConfigError(f"servo: unknown setting {unknown[0]!r}; a servo takes {', '.join(KEYS)}")
    values = asdict(ServoSettings(**keys))
    return registry.backend("servo", backend).open(backend=backend, **values)
