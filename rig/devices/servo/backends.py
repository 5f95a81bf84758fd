"""The backend constructors `open_servo` dispatches to, each taking the [servo] keys as keywords."""

from __future__ import annotations

from typing import Any

from rig.devices.registry import SERVO
from rig.devices.servo.ports import open_port


def servo_baud(values: dict[str, Any]) -> int:
    """The servo UART rate: [servo] baudrate, or the backend's default where it is 0."""
    from rig.protocols.bridge_spec import SERVO_BAUD

    defaults = {"sim": 115200, "herkulex": 115200, "herkulex-bridge": SERVO_BAUD, "dynamixel": 57600}
    return int(values["baudrate"]) or defaults[values["backend"]]


DEFAULT_PORTS = {name: b.default_port for name, b in SERVO.items() if b.default_port}


def _herkulex_servo(link, values: dict[str, Any], on_close=None, confirm_reads: bool = False, cls=None):
    from rig.devices.servo.herkulex import HerkulexServo

    return (cls or HerkulexServo)(link, servo_id=values["id"], tolerance_deg=values["tolerance_deg"],
                         timeout_s=values["timeout_s"], settle_s=values["settle_s"],
                         speed_dps=values["speed_dps"], reply_timeout_s=values["reply_timeout_s"],
                         confirm_reads=confirm_reads, on_close=on_close)


def open_herkulex(**values: Any):
    from rig.devices.servo.herkulex import DirectLink

    url = values["port"] or DEFAULT_PORTS["herkulex"]
    return _herkulex_servo(DirectLink(open_port(url, servo_baud(values)), url), values)


def open_sim(**values: Any):
    """A simulated DRS-0101 on a pty, driven by the real herkulex backend (a `SimServo`)."""
    from rig.devices.servo.herkulex import DirectLink
    from rig.devices.servo.sim import SimServo
    from rig.devices.servo.sim_drs0101 import SimulatedDRS0101

    twin = SimulatedDRS0101(servo_id=values["id"]).start()
    try:
        link = DirectLink(open_port(twin.port, servo_baud(values)), f"simulated servo on {twin.port}")
        return _herkulex_servo(link, values, on_close=twin.stop, cls=SimServo.bound_to(twin))
    except BaseException:
        twin.stop()
        raise


def open_herkulex_bridge(**values: Any):
    from rig.devices.servo.bridge import BridgeLink

    url = values["port"] or DEFAULT_PORTS["herkulex-bridge"]
    # The USB serial runs at the firmware's host rate; the servo's own rate is the firmware's
    # business, checked against [servo] baudrate in the handshake.
    link = BridgeLink(open_port(url, values["bridge_baudrate"]), url, servo_baud=servo_baud(values))
    # SoftwareSerial on the Uno garbles a few servo replies: confirm every reading.
    return _herkulex_servo(link, values, confirm_reads=True)


def open_dynamixel(**values: Any):
    from rig.devices.servo.dynamixel import DynamixelServo

    url = values["port"] or DEFAULT_PORTS["dynamixel"]
    return DynamixelServo(url, baudrate=servo_baud(values), servo_id=values["id"],
                          tolerance_deg=values["tolerance_deg"], timeout_s=values["timeout_s"],
                          settle_s=values["settle_s"], speed_dps=values["speed_dps"])
