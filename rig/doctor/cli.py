"""`vlp-rig doctor [--config rig.toml] [--sim] [--json]`: every check, one line each, and an exit
code by the worst (0 all ok, 1 a warning, 2 a failure).

The checks follow the chain a frame takes: the computer (OS, Python, numpy, picamera2, the
camera overlay), the person's groups, the disk, the service, then each device the config names.
While the service runs it holds the devices, so their checks are skipped rather than opened
under it. `--sim` swaps every backend for its simulated twin.
"""

from __future__ import annotations

import json
import platform
import struct
import sys
from pathlib import Path

from rig import config as rigconfig
from rig.doctor import devices, host
from rig.doctor.report import Check, as_json, exit_code, line, skip


def register(sub) -> None:
    p = sub.add_parser("doctor", help="check the install and every device, each with its fix",
                       description="Walk the chain from the OS to each device the config names; one line per "
                                   "check (ok, warn or fail, with the fix). Exit 0, 1 or 2 by the worst check.")
    p.add_argument("--config", help="rig.toml (default: the embedded simulated rig)")
    p.add_argument("--sim", action="store_true", help="check the simulated twins instead of the configured devices")
    p.add_argument("--json", action="store_true", help="one JSON object: every check and the worst level")
    p.set_defaults(func=run)


def run(args) -> int:
    cfg = rigconfig.load(args.config)
    if args.sim:
        cfg = cfg.with_overrides({kind: {"backend": "sim"} for kind in ("servo", "camera", "display")})
    checks = gather(cfg)
    if args.json:
        print(json.dumps(as_json(checks)))
    else:
        for check in checks:
            print(line(check))
        counts = {level: sum(c.level == level for c in checks) for level in ("ok", "warn", "fail")}
        print(f"doctor: {counts['ok']} ok, {counts['warn']} warnings, {counts['fail']} failures")
    return exit_code(checks)


def gather(cfg, service=None) -> list[Check]:
    """Every check for this config; `service` (a holders.ServiceState) defaults to systemctl's."""
    from rig.devices.holders import service_state

    service = service or service_state()
    checks = host_checks(cfg)
    checks.append(host.service_check(service))
    if service.running and _uses_hardware(cfg):
        return checks + [skip(name, "not opened: the running service holds it") for name in _device_names(cfg)]
    return checks + camera_checks(cfg) + servo_checks(cfg) + display_checks(cfg)


def host_checks(cfg) -> list[Check]:
    board = host.is_raspberry_pi()
    checks = [host.platform_check(release=host.os_release(), board=board, machine=platform.machine(),
                                  pointer_bits=struct.calcsize("P") * 8, python=sys.version_info[:2]),
              host.numpy_abi_check()]
    if cfg.camera.backend == "picamera2":
        from rig.devices.camera.picamera2_backend import _import_picamera2

        checks.append(host.picamera2_check(_import_picamera2))
        if board:
            checks.append(host.camera_overlay_check())
    else:
        checks.append(skip("picamera2", f"[camera] backend is {cfg.camera.backend}"))
    user, member_of = host.current_groups()
    checks.append(host.groups_check(needed_groups(cfg), member_of, user))
    checks.append(host.disk_check(Path(cfg.path_of("capture", "data_dir") or "captures"), cfg.capture.min_free_mb))
    return checks


def needed_groups(cfg) -> dict[str, str]:
    needed = {}
    if cfg.camera.backend == "picamera2":
        needed["video"] = "the camera"
    if cfg.servo.backend != "sim" or cfg.display.backend == "nextion":
        needed["dialout"] = "the serial ports"
    if cfg.daemon.socket_group:
        needed[cfg.daemon.socket_group] = "`vlp-rig ctl` on the service's socket"
    return needed


def camera_checks(cfg) -> list[Check]:
    from rig.wiring import open_camera

    return devices.camera_checks(lambda: open_camera(cfg))


def servo_checks(cfg) -> list[Check]:
    from rig.devices.servo.backends import DEFAULT_PORTS, servo_baud
    from rig.wiring import servo_keywords

    values = servo_keywords(cfg)
    backend, timeout = values["backend"], values["reply_timeout_s"]
    if backend == "sim":
        from rig.devices.servo.sim_drs0101 import SimulatedDRS0101

        with SimulatedDRS0101(servo_id=values["id"]) as twin:
            return devices.servo_direct_checks(twin.port, servo_baud(values), values["id"], timeout, backend="sim")
    port = values["port"] or DEFAULT_PORTS[backend]
    if backend == "herkulex":
        return devices.servo_direct_checks(port, servo_baud(values), values["id"], timeout)
    if backend == "herkulex-bridge":
        return devices.bridge_checks(port, values["bridge_baudrate"], servo_baud(values), values["id"], timeout)
    from rig.wiring import open_servo

    return devices.servo_open_checks(lambda: open_servo(cfg, for_session=False))


def display_checks(cfg) -> list[Check]:
    from rig.devices.display import DEFAULT_PORT
    from rig.devices.holders import serial_busy
    from rig.wiring import open_display

    backend = cfg.display.backend
    if backend == "none":
        return [skip("display", "[display] backend is none (headless)")]
    if backend == "sim":
        return devices.display_checks(lambda: open_display(cfg), "the emulated display")
    port = cfg.display.port or DEFAULT_PORT
    busy = serial_busy(port)
    if busy:
        return [devices.fail("display", busy)]
    return devices.display_checks(lambda: open_display(cfg), f"{port} at {cfg.display.baudrate} baud")


def _uses_hardware(cfg) -> bool:
    return (cfg.camera.backend != "sim" or cfg.servo.backend != "sim"
            or cfg.display.backend not in ("sim", "none"))


def _device_names(cfg) -> list[str]:
    return ["camera", "servo contact", "display"]
