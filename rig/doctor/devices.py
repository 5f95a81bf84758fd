"""Checks of each device, through the backends the rig itself uses, given a port or an opener.

Nothing here moves the servo or changes a setting: the servo is asked for its status (STAT),
the bridge for its handshake, the display for `connect`, the camera for its modes and formats.
A port held by another program is reported with its holder and never opened.
"""

from __future__ import annotations

from typing import Callable

from rig.doctor.report import Check, fail, ok, skip, warn
from rig.errors import DeviceError, RigError

EXPECTED_ROTATION = 180              # the thesis rig's module is mounted rotated: BGGR delivered
MAX_MIN_EXPOSURE_US = 100.0          # the IMX219's 4 lines are ~75 µs; more softens the stripes
FACTORY_SERVO_BAUD = 115_200         # a DRS-0101 from the box
EXPECTED_DISPLAY = "NX3224T028"      # what nextion/gui.toml is laid out for (320x240)
WIRING = "check the servo's 7-12 V supply, TXD/RXD crossed, a common ground and [servo] id (0xFD factory)"


# ---- camera ------------------------------------------------------------------------------

def camera_checks(open_camera: Callable) -> list[Check]:
    """Present, its sensor modes, the raw format delivered, its minimum exposure and Rotation."""
    try:
        camera = open_camera()
    except DeviceError as exc:
        return [fail("camera", str(exc))]
    try:
        info = camera.info()
    finally:
        camera.close()
    return [ok("camera", f"{info.get('model', '?')} through the {info.get('backend', '?')} backend"),
            _modes_check(info), _raw_check(info), _exposure_check(info), _rotation_check(info)]


def _modes_check(info: dict) -> Check:
    modes = [m for m in info.get("sensor_modes", []) if "size" in m]
    if not modes:
        return fail("sensor modes", "the camera lists no raw sensor modes",
                    "check `libcamera-hello --list-cameras`; the camera's driver did not load")
    sizes = sorted({tuple(m["size"]) for m in modes}, key=lambda s: s[0] * s[1])
    return ok("sensor modes", f"{len(modes)}: " + ", ".join(f"{w}x{h}" for w, h in sizes))


def _raw_check(info: dict) -> Check:
    raw = info.get("raw_format", {})
    detail = (f"{raw.get('format')} {raw.get('size', ['?', '?'])[0]}x{raw.get('size', ['?', '?'])[1]}, "
              f"{raw.get('bit_depth')} bits, Bayer {raw.get('bayer_order')}")
    if str(raw.get("format", "")).endswith(("_CSI2P", "_PISP_COMP1")):
        return fail("raw format", f"{detail}: packed or compressed", "vlp-rig reads unpacked raw only")
    return ok("raw format", detail)


def _exposure_check(info: dict) -> Check:
    limits = info.get("controls", {}).get("ExposureTime")
    if not limits:
        return warn("min exposure", "the camera does not say its ExposureTime limits")
    low = float(limits[0])
    if low > MAX_MIN_EXPOSURE_US:
        return warn("min exposure", f"{low:g} µs: the LED stripes are softened over more rows than the "
                                    "IMX219's 4 lines (~75 µs)", "check the kernel's imx219 driver and mode")
    return ok("min exposure", f"{low:g} µs (applied: {info.get('exposure_us')} µs)")


def _rotation_check(info: dict) -> Check:
    rotation = info.get("properties", {}).get("Rotation")
    if rotation is None:
        return skip("rotation", f"the {info.get('backend')} backend reports no Rotation")
    if int(rotation) != EXPECTED_ROTATION:
        return warn("rotation", f"Rotation {rotation}, not the rig's {EXPECTED_ROTATION}: the Bayer order is read "
                                "from the stream, but the image is turned against the room's axes",
                    "mount the module as the rig expects, or recalibrate the camera's orientation")
    return ok("rotation", f"{rotation}° (the module mounted rotated; BGGR delivered)")


# ---- servo: direct HerkuleX link ---------------------------------------------------------------

def probe_order(configured: int) -> list[int]:
    """The other rates a DRS-0101 may run at, its factory 115200 first."""
    from rig.protocols.herkulex import BAUD_RATES

    rates = [FACTORY_SERVO_BAUD, *sorted(set(BAUD_RATES.values()) - {FACTORY_SERVO_BAUD}, key=lambda r: abs(r - configured))]
    return [r for r in rates if r != configured]


def stat_at(port: str, baud: int, servo_id: int, timeout_s: float):
    """The servo's STAT reply at `baud` on a direct link, or None when it stays silent."""
    from rig.devices.base import ServoTimeout
    from rig.devices.servo.herkulex import DirectLink
    from rig.devices.servo.ports import open_port
    from rig.protocols import herkulex as hx

    link = DirectLink(open_port(port, baud), port)
    try:
        return link.exchange(hx.stat(servo_id), True, timeout_s)
    except ServoTimeout:
        return None
    finally:
        link.close()


def servo_direct_checks(port: str, baud: int, servo_id: int, timeout_s: float, *, backend: str = "herkulex") -> list[Check]:
    """Servo contact at the configured rate; silent there, the other rates are probed and the one
    it answers at is named with the command that sets it."""
    busy = _busy(port)
    if busy:
        return [fail("servo contact", busy)]
    try:
        reply = stat_at(port, baud, servo_id, timeout_s)
        if reply is not None:
            return [_servo_status(reply, f"servo 0x{servo_id:02X} answers on {port} at {baud} baud")]
        for rate in probe_order(baud):
            if stat_at(port, rate, servo_id, timeout_s) is not None:
                factory = " (factory)" if rate == FACTORY_SERVO_BAUD else ""
                return [fail("servo contact", f"no answer at {baud} baud on {port}; the servo answers at {rate}{factory}",
                             f"run `vlp-rig servo baud {baud} --backend {backend} --port {port} --baudrate {rate}`, "
                             f"or set [servo] baudrate = {rate}")]
    except RigError as exc:
        return [fail("servo contact", str(exc))]
    return [fail("servo contact", f"servo 0x{servo_id:02X} answers on {port} at no rate a DRS-0101 offers", WIRING)]


def _servo_status(reply, detail: str) -> Check:
    if reply.faults:
        return warn("servo contact", f"{detail}, reporting {', '.join(reply.faults)}",
                    "see `vlp-rig servo status`; an overload or overheating clears once the cause is gone")
    return ok("servo contact", detail)


# ---- servo: behind the Uno bridge ----------------------------------------------------------------

def bridge_checks(port: str, bridge_baud: int, servo_baud: int, servo_id: int, timeout_s: float) -> list[Check]:
    """The bridge's handshake and protocol version, its servo rate against [servo] baudrate, and
    the servo behind it (whose rate the firmware fixes, so nothing can be probed through it)."""
    from rig.devices.base import ServoTimeout
    from rig.devices.servo.bridge import BridgeLink
    from rig.devices.servo.ports import open_port
    from rig.protocols import herkulex as hx
    from rig.protocols.bridge_spec import VERSION

    busy = _busy(port)
    if busy:
        return [fail("bridge", busy)]
    try:
        link = BridgeLink(open_port(port, bridge_baud), port)
    except ServoTimeout as exc:
        return [fail("bridge", str(exc), "flash the firmware: `make -C arduino uno`, then avrdude "
                                         "(docs/usage.md, The Arduino bridge)")]
    except DeviceError as exc:
        return [fail("bridge", str(exc))]
    try:
        info = link.info
        checks = [ok("bridge", f"protocol v{info.version} (this host v{VERSION}), firmware "
                               f"{info.firmware[0]}.{info.firmware[1]} on {port}")]
        fw = info.servo_baud
        if servo_baud and servo_baud != fw:
            checks.append(fail("bridge/servo rate", f"the firmware drives the servo at {fw} baud, [servo] baudrate "
                                                    f"is {servo_baud}",
                               f"set [servo] baudrate = {fw}, or flash a firmware built with servo_baud = {servo_baud}"))
            return checks
        checks.append(ok("bridge/servo rate", f"servo link {fw} baud, as [servo] baudrate"))
        try:
            reply = link.exchange(hx.stat(servo_id), True, timeout_s)
        except ServoTimeout as exc:
            checks.append(fail("servo contact", f"{exc}; a factory DRS-0101 runs at {FACTORY_SERVO_BAUD}",
                               f"flash the 115200 build (`make -C arduino uno-115200`), run `vlp-rig servo baud {fw} "
                               f"--backend herkulex-bridge --baudrate {FACTORY_SERVO_BAUD}`, flash the default build "
                               f"again; if it still is silent, {WIRING}"))
            return checks
        checks.append(_servo_status(reply, f"servo 0x{servo_id:02X} answers behind the bridge at {fw} baud"))
        return checks
    except RigError as exc:        # a damaged or refused reply
        return [*checks, fail("servo contact", str(exc))]
    finally:
        link.close()


def servo_open_checks(open_servo: Callable) -> list[Check]:
    """Any other backend (dynamixel): it opens and reports a status."""
    try:
        with open_servo() as servo:
            status = servo.status()
    except RigError as exc:
        return [fail("servo contact", str(exc))]
    if status.faults:
        return [warn("servo contact", f"at {status.angle_deg:.2f}°, reporting {', '.join(status.faults)}")]
    return [ok("servo contact", f"at {status.angle_deg:.2f}°")]


# ---- display -------------------------------------------------------------------------------

def display_checks(open_display: Callable, where: str, timeout_s: float = 3.0) -> list[Check]:
    """The display answers `connect`, and is the model the GUI is laid out for."""
    try:
        display = open_display()
        display.start(lambda command: None)
    except DeviceError as exc:
        return [fail("display", f"{where}: {exc}")]
    try:
        if not display.wait_connected(timeout_s):
            status = display.status()
            return [fail("display", f"no answer to `connect` on {where} within {timeout_s:g} s "
                                    f"({status.get('last_error') or 'nothing received'})",
                         "check [display] port and baudrate (a factory Nextion runs at 9600), its 5 V supply, "
                         "TX/RX crossed, and that the serial console is off (raspi-config)")]
        model = display.status().get("model", "")
    finally:
        display.close()
    if not model.startswith(EXPECTED_DISPLAY):
        return [warn("display", f"{model or 'an unnamed model'} answers on {where}; the GUI is laid out for "
                                f"{EXPECTED_DISPLAY} (320x240)", "use an NX3224T028, or rebuild nextion/ for this one")]
    return [ok("display", f"{model} answers on {where}")]


def _busy(port: str) -> str | None:
    from rig.devices.holders import serial_busy

    return serial_busy(port)
