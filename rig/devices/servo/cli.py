"""`vlp-rig servo`: the servo by hand, for a person at the rig.

`status`, `move DEG`, `step DEG`, `home`, `torque on|off`, `baud RATE`. Each prints the measured
angle and any fault in plain words. `baud RATE` (HerkuleX) writes the servo's UART rate to its
EEPROM, reads it back, reboots it and reconnects at the new rate (through the bridge, whose
firmware drives the servo at a fixed rate, it says which firmware to flash instead). Exit codes: 0 ok, 3 the servo reports a fault, 4 it timed out or did not
answer, 2 any other error (bad config, port that will not open or is held by the service or
another program, angle outside the limits). A held port is named before anything is opened.
"""

from __future__ import annotations

import argparse
import sys

from rig.devices.registry import names as backend_names
from rig.devices.base import ServoFault, ServoStatus, ServoTimeout
from rig.protocols.herkulex import BAUD_RATES
from rig.text import number

REBOOT_S = 0.5        # the servo's reboot, before it is asked anything at its new rate
RECONNECT_S = 3.0     # how long a rebooted servo is given to answer at its new rate

EXIT_FAULT = 3
EXIT_TIMEOUT = 4


def register(sub) -> None:
    p = sub.add_parser("servo", help="query or turn the servo by hand")
    _add_options(p, argparse.SUPPRESS)
    p.set_defaults(config=None, backend=None, port=None, timeout=None, baudrate=None, func=run)
    # The same options after the action too (`vlp-rig servo move 90 --backend sim`).
    common = argparse.ArgumentParser(add_help=False)
    _add_options(common, argparse.SUPPRESS)
    action = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    action.add_parser("status", parents=[common], help="angle, motion, torque and faults")
    move = action.add_parser("move", parents=[common], help="turn to an absolute angle (° from centre)")
    move.add_argument("degrees", type=float)
    step = action.add_parser("step", parents=[common], help="turn by an angle relative to where it is")
    step.add_argument("degrees", type=float)
    action.add_parser("home", parents=[common], help="turn to [servo] home_deg")
    torque = action.add_parser("torque", parents=[common], help="switch the motor's torque")
    torque.add_argument("state", choices=("on", "off"))
    baud = action.add_parser("baud", parents=[common],
                             help="set a HerkuleX servo's own UART rate (EEPROM), check it, reboot, reconnect")
    baud.add_argument("rate", type=int, choices=sorted(BAUD_RATES.values()), metavar="RATE")


def _add_options(parser, default) -> None:
    parser.add_argument("--config", default=default, help="rig.toml; default: the embedded simulated rig")
    parser.add_argument("--backend", default=default, choices=backend_names("servo"), help="override [servo] backend")
    parser.add_argument("--port", default=default, help="override [servo] port (device path or pyserial URL)")
    parser.add_argument("--timeout", default=default, type=float, help="override [servo] timeout_s (s)")
    parser.add_argument("--baudrate", default=default, type=int, help="override [servo] baudrate (the servo's UART)")


def describe(status: ServoStatus) -> str:
    motion = "moving" if status.moving else "in position" if status.in_position else "stopped"
    torque = "torque on" if status.torque_on else "torque off"
    faults = f"; FAULT: {', '.join(status.faults)}" if status.faults else ""
    return f"servo at {number(status.angle_deg, 2)}° ({motion}, {torque}){faults}"


def run(args) -> int:
    from rig import config as rigconfig
    from rig.wiring import open_servo

    cfg = rigconfig.load(args.config)
    overrides = {"backend": args.backend, "port": args.port, "timeout_s": args.timeout, "baudrate": args.baudrate}
    cfg = cfg.with_overrides({"servo": {k: v for k, v in overrides.items() if v is not None}})
    busy = _port_busy(cfg.servo)
    if busy:                       # said before the port is opened: opening an Uno resets it
        print(f"servo: {busy}", file=sys.stderr)
        return 2
    servo = None
    try:
        servo = open_servo(cfg, for_session=False)   # by hand, the servo settles itself
        if args.action == "baud":
            return _change_baud(servo, cfg, args.rate)
        return _act(servo, args, cfg.servo.home_deg)
    except ServoFault as exc:
        print(f"servo fault: {', '.join(exc.faults) or exc}: {exc}", file=sys.stderr)
        _print_status(servo)
        return EXIT_FAULT
    except ServoTimeout as exc:
        print(f"servo timeout: {exc}", file=sys.stderr)
        _print_status(servo)
        return EXIT_TIMEOUT
    finally:
        if servo is not None:
            servo.close()


def _port_busy(section) -> str | None:
    """Why the configured servo port cannot be used now (the service or another program holds it)."""
    if section.backend == "sim":
        return None
    from rig.devices.holders import serial_busy
    from rig.devices.servo.backends import DEFAULT_PORTS

    return serial_busy(section.port or DEFAULT_PORTS[section.backend])


def _act(servo, args, home_deg: float) -> int:
    if args.action == "torque":
        servo.set_torque(args.state == "on")
    elif args.action in ("move", "step", "home"):
        before = servo.status()
        target = {"move": lambda: args.degrees, "home": lambda: home_deg,
                  "step": lambda: before.angle_deg + args.degrees}[args.action]()
        measured = servo.move_to(target)      # also turns the torque on, to hold it there
        if args.action == "home" and _was_there(before, target):
            print(f"already home at {number(measured, 2)}° (home_deg {number(home_deg, 2)}°): no move")
        else:
            print(_arrival(measured, target, servo))
    status = servo.status()
    print(describe(status))
    return EXIT_FAULT if status.faults else 0


def _margin_deg(servo) -> float:
    """How far from its goal the servo counts as arrived: a HerkuleX's own in-position margin
    (RAM 44), otherwise the configured tolerance."""
    from rig.protocols.herkulex import DEG_PER_COUNT

    counts = getattr(servo, "in_position_margin", None)
    return counts * DEG_PER_COUNT if counts is not None else servo.tolerance_deg


def _was_there(status: ServoStatus, target: float) -> bool:
    """At rest within a count of `target` before the move (the smallest step a servo makes)."""
    from rig.protocols.herkulex import DEG_PER_COUNT

    return not status.moving and abs(status.angle_deg - target) <= DEG_PER_COUNT + 1e-9


def _arrival(measured: float, target: float, servo) -> str:
    """'moved to 89.67° (commanded 90.00°, within the servo's margin of ±0.98°)': a servo rests
    where its position loop stops, which may be short of the goal by less than its margin."""
    if round(measured, 2) == round(target, 2):
        return f"moved to {number(measured, 2)}°"
    return (f"moved to {number(measured, 2)}° (commanded {number(target, 2)}°, within the servo's margin "
            f"of ±{number(_margin_deg(servo), 2)}°)")


def _change_baud(servo, cfg, rate: int) -> int:
    """Write, read back, reboot; then find the servo again at the new rate."""
    import time

    from rig.wiring import open_servo

    if not hasattr(servo, "write_uart_baud"):
        print(f"servo: `baud` is for HerkuleX servos, not [servo] backend = {cfg.servo.backend}", file=sys.stderr)
        return 2
    servo.write_uart_baud(rate)
    servo.close()
    print(f"servo EEPROM now holds {rate} baud (read back); rebooted")
    if cfg.servo.backend == "herkulex-bridge":
        print(f"the bridge firmware drives the servo at a fixed rate: flash one built with servo_baud = {rate} "
              "(arduino/protocol/bridge.toml), set [servo] baudrate to match, then `vlp-rig servo status`")
        return 0
    time.sleep(REBOOT_S)
    deadline = time.monotonic() + RECONNECT_S
    while True:
        try:
            with open_servo(cfg, for_session=False, baudrate=rate) as again:
                print(describe(again.status()))
            print(f"servo answers at {rate} baud: set [servo] baudrate = {rate} in the rig.toml")
            return 0
        except ServoTimeout:
            if time.monotonic() >= deadline:
                raise ServoTimeout(f"the servo does not answer at {rate} baud after its reboot") from None


def _print_status(servo) -> None:
    if servo is None:
        return
    try:
        print(describe(servo.status()))
    except (ServoTimeout, ServoFault, OSError):     # OSError: the port is closed (after `baud`)
        pass
